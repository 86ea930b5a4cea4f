include(GNUInstallDirs)
configure_file(version.h.in ${CMAKE_CURRENT_BINARY_DIR}/parasight_version.h @ONLY)
parasight_add_program(parasight
  SOURCES main.cpp synth.cpp demo.cpp info.cpp factorize.cpp record.cpp sources.cpp track.cpp subscribe.cpp reconstruct.cpp progress.cpp live_run.cpp export.cpp session.cpp render_path.cpp client_connection.cpp calibrate.cpp scale_from.cpp
  LINK parasight_capture parasight_tracking parasight_reconstruction parasight_pipeline parasight_server parasight_io parasight_proto opencv_imgcodecs opencv_videoio CLI11::CLI11)
target_include_directories(parasight PRIVATE ${CMAKE_CURRENT_BINARY_DIR})
install(TARGETS parasight RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# CLI11 is header-only and every subcommand's file includes it and instantiates its templates:
# parse it (and Eigen, protobuf, OpenCV's core) once for the whole program, and compile the
# subcommands in two unity batches (one per core) so that CLI11's code is compiled twice, not 15 times.
set_target_properties(parasight PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 8)
parasight_precompile(parasight <CLI/CLI.hpp> <Eigen/Core> <Eigen/Geometry> <google/protobuf/message.h>
                     <opencv2/core.hpp> <functional> <map> <string> <vector>)
