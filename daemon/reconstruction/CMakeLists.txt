# reconstruction: observations with confidences -> factorization, normalization, pasting,
find_package(Ceres REQUIRED)
# refinement. Knows nothing of images, devices or sockets; the only layer that links Ceres.
parasight_add_layer_library(reconstruction parasight_reconstruction
  SOURCES
    src/low_rank.cpp
    src/measurement_block.cpp
    src/paraperspective.cpp
    src/factorizer.cpp
    src/resection.cpp
    src/similarity.cpp
    src/reprojection.cpp
    src/refiner.cpp
    src/block_steps.cpp
    src/track_merging.cpp
    src/windowed.cpp
    src/mapper.cpp
    src/loop_closure.cpp
    src/segments.cpp
    src/live_points.cpp
    src/keyframes.cpp
    src/rotation_focal.cpp
    src/rotation_only.cpp
    src/view_control.cpp
    src/camera_path.cpp
    src/projective.cpp
    src/metric_scale.cpp
  LINK parasight_common Ceres::ceres)
# Dense linear algebra dominates; let GCC vectorize it (in the sanitizer build too, where Eigen's
# kernels at -O1 make the reconstruction suites 20 times slower).
target_compile_options(parasight_reconstruction PRIVATE -O3)
# In the sanitizer build this library keeps AddressSanitizer but not UBSan: UBSan's checks on Eigen's
# templates double its compile time (the five largest files take 2.5 minutes each), and its numeric
# code is what ASan and the plain build's tests already cover.
if(PARASIGHT_SANITIZE MATCHES "undefined")
  target_compile_options(parasight_reconstruction PRIVATE -fno-sanitize=undefined)
endif()
parasight_precompile(parasight_reconstruction <Eigen/Dense> <algorithm> <string> <vector>)
