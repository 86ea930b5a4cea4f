include(GNUInstallDirs)
configure_file(version.h.in ${CMAKE_CURRENT_BINARY_DIR}/parasight_version.h @ONLY)
parasight_add_program(parasight
  SOURCES main.cpp synth.cpp demo.cpp info.cpp factorize.cpp record.cpp sources.cpp track.cpp subscribe.cpp reconstruct.cpp progress.cpp live_run.cpp export.cpp session.cpp client_connection.cpp
  LINK parasight_capture parasight_tracking parasight_reconstruction parasight_pipeline parasight_io parasight_proto opencv_imgcodecs CLI11::CLI11)
target_include_directories(parasight PRIVATE ${CMAKE_CURRENT_BINARY_DIR})
install(TARGETS parasight RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
