include(GNUInstallDirs)
add_subdirectory(reconstruction)
add_subdirectory(tracking)
add_subdirectory(server)
add_subdirectory(pipeline)

find_package(yaml-cpp REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(libsystemd REQUIRED IMPORTED_TARGET libsystemd)
# The daemon's session handling (a library so tests can drive it over socketpair()).
add_library(parasightd_sessions STATIC sessions.cpp)
target_include_directories(parasightd_sessions PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(parasightd_sessions PUBLIC parasight_pipeline parasight_server parasight_capture parasight_io)
parasight_warnings(parasightd_sessions)
set_target_properties(parasightd_sessions PROPERTIES PARASIGHT_LAYER programs)
set_property(GLOBAL APPEND PROPERTY PARASIGHT_LAYER_TARGETS parasightd_sessions)

parasight_add_program(parasightd
  SOURCES main.cpp
  LINK parasightd_sessions parasight_pipeline parasight_server parasight_capture parasight_io yaml-cpp CLI11::CLI11 PkgConfig::libsystemd)
target_include_directories(parasightd PRIVATE ${PROJECT_BINARY_DIR}/clients/parasight)
install(TARGETS parasightd RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
parasight_precompile(parasightd_sessions <Eigen/Core> <Eigen/Geometry> <google/protobuf/message.h> <string> <vector>)
