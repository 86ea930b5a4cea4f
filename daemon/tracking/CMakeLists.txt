# tracking: images in, features with confidences out. No devices, no sockets, no Ceres.
parasight_add_layer_library(tracking parasight_tracking
  SOURCES
    src/affine_alignment.cpp
    src/board_calibration.cpp
    src/image_pyramid.cpp
    src/lucas_kanade.cpp
    src/sparse_flow.cpp
    src/feature_detector.cpp
    src/loop_finder.cpp
    src/marker.cpp
    src/reobserver.cpp
    src/tracker.cpp
  LINK parasight_common opencv_core opencv_imgproc opencv_features2d opencv_calib3d)
if(PARASIGHT_HAVE_ARUCO)
  target_link_libraries(parasight_tracking PRIVATE opencv_aruco)
  set_source_files_properties(src/marker.cpp src/board_calibration.cpp PROPERTIES COMPILE_DEFINITIONS PARASIGHT_HAVE_ARUCO)
endif()
# The window loops (bilinear sampling, gradient sums) are written to vectorize.
target_compile_options(parasight_tracking PRIVATE -O3)
parasight_precompile(parasight_tracking <opencv2/core.hpp> <opencv2/imgproc.hpp> <Eigen/Core> <vector>)
