# File formats shared by the programs (parasight, and later parasightd): TUM trajectories, PLY
# point clouds, OpenCV calibration YAML, maps (protocol snapshots) as session directories. Writes are atomic (temporary file, fsync, rename).
add_library(parasight_io STATIC src/atomic_file.cpp src/formats.cpp src/map_files.cpp src/web_root.cpp)
# The build tree's viewer (clients/web), found when a program runs from build/.
target_compile_definitions(parasight_io PRIVATE PARASIGHT_WEB_BUILD_DIR="${PROJECT_BINARY_DIR}/clients/web/dist")
target_include_directories(parasight_io PUBLIC include)
target_link_libraries(parasight_io PUBLIC parasight_common parasight_proto parasight_capture opencv_core)
parasight_warnings(parasight_io)
set_target_properties(parasight_io PROPERTIES PARASIGHT_LAYER programs)
set_property(GLOBAL APPEND PROPERTY PARASIGHT_LAYER_TARGETS parasight_io)
