# capture: every FrameSource backend and the synthetic renderer. Knows nothing of tracking.
find_package(PkgConfig REQUIRED)
pkg_check_modules(libcamera REQUIRED IMPORTED_TARGET libcamera)
pkg_check_modules(libusb REQUIRED IMPORTED_TARGET libusb-1.0)
pkg_check_modules(libjpeg REQUIRED IMPORTED_TARGET libjpeg)
find_package(Protobuf REQUIRED)

parasight_add_layer_library(capture parasight_capture
  SOURCES
    src/frame.cpp
    src/decode.cpp
    src/preview.cpp
    src/source_uri.cpp
    src/open_source.cpp
    src/list_sources.cpp
    src/hotplug.cpp
    src/recording.cpp
    src/mcap.cpp
    src/mcap_recording.cpp
    src/replay_source.cpp
    src/libcamera_source.cpp
    src/v4l2/system_device_io.cpp
    src/v4l2/v4l2_source.cpp
    src/synthetic_source.cpp
    src/synthetic/scene.cpp
    src/synthetic/camera_path.cpp
    src/synthetic/rasterizer.cpp
    src/synthetic/synthetic_camera.cpp
  LINK parasight_common opencv_core opencv_imgproc opencv_imgcodecs opencv_videoio Threads::Threads
       PkgConfig::libcamera PkgConfig::libusb PkgConfig::libjpeg protobuf::libprotobuf)
if(PARASIGHT_HAVE_ARUCO)
  # The synthetic camera's marker scene draws its ArUco marker with OpenCV's own dictionary.
  target_link_libraries(parasight_capture PRIVATE opencv_aruco)
  set_source_files_properties(src/synthetic/scene.cpp PROPERTIES COMPILE_DEFINITIONS PARASIGHT_HAVE_ARUCO)
endif()
# The schemas of MCAP recordings and exports (capture/proto/).
add_subdirectory(proto)
target_link_libraries(parasight_capture PUBLIC parasight_capture_schemas)
# The rasterizer's inner loops are written to vectorize; -O3 lets GCC do it (about 1.5x).
# (Its own -O3 would not match the target's precompiled header, so it parses its headers itself.)
set_source_files_properties(src/synthetic/rasterizer.cpp PROPERTIES COMPILE_OPTIONS "-O3" SKIP_PRECOMPILE_HEADERS ON)
# libcamera's headers are not clean under our warning set (old-style casts, shadowing).
set_source_files_properties(src/libcamera_source.cpp PROPERTIES COMPILE_OPTIONS
  "-Wno-old-style-cast;-Wno-pedantic;$<IF:$<CXX_COMPILER_ID:GNU>,-Wno-shadow=local,-Wno-shadow-uncaptured-local>")
parasight_precompile(parasight_capture <opencv2/core.hpp> <opencv2/imgproc.hpp> <Eigen/Core> <Eigen/Geometry> <string> <vector>)
