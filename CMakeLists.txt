cmake_minimum_required(VERSION 3.25)
project(parasight VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

set(PARASIGHT_SANITIZE "" CACHE STRING "Comma-separated sanitizers, e.g. address,undefined")
option(PARASIGHT_WERROR "Treat warnings in parasight's own code as errors" ON)
option(PARASIGHT_FUZZ "Build the libFuzzer targets (clang only)" OFF)
option(PARASIGHT_TESTS "Build the tests and benchmarks (needs GoogleTest and Google Benchmark)" ON)
# The sanitizer pass (scripts/dev sanitize): -O1 and line tables only, enough for exact ASan/UBSan
# stack traces and quicker to compile than RelWithDebInfo.
# Debug information: line tables by default (-g1: backtraces, sanitizer reports and profiles keep
# file:line), which compiles a third faster than full -g; full for stepping through in a debugger.
set(PARASIGHT_DEBUG_INFO "lines" CACHE STRING "Debug information in RelWithDebInfo builds: lines (-g1) or full (-g)")
set_property(CACHE PARASIGHT_DEBUG_INFO PROPERTY STRINGS lines full)
if(PARASIGHT_DEBUG_INFO STREQUAL "lines")
  set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2 -g1 -DNDEBUG")
elseif(PARASIGHT_DEBUG_INFO STREQUAL "full")
  set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2 -g -DNDEBUG")
else()
  message(FATAL_ERROR "PARASIGHT_DEBUG_INFO must be 'lines' or 'full', not '${PARASIGHT_DEBUG_INFO}'")
endif()
set(CMAKE_CXX_FLAGS_SANITIZE "-O1 -g1" CACHE STRING "Flags of the Sanitize build type")
set(CMAKE_EXE_LINKER_FLAGS_SANITIZE "" CACHE STRING "Linker flags of the Sanitize build type")

list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")
include(Parasight)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCV 4.5 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d OPTIONAL_COMPONENTS aruco)
# ArUco markers (metric scale from a marker, the synthetic marker scene) need OpenCV's contrib
# aruco module (Debian: libopencv-contrib-dev); without it they say so at run time.
if(TARGET opencv_aruco)
  set(PARASIGHT_HAVE_ARUCO ON)
else()
  set(PARASIGHT_HAVE_ARUCO OFF)
  message(STATUS "OpenCV's aruco module was not found: ArUco markers are unavailable in this build")
endif()
find_package(CLI11 REQUIRED)
if(PARASIGHT_TESTS)
  find_package(GTest REQUIRED)
  find_package(benchmark REQUIRED)
endif()
find_package(Threads REQUIRED)

enable_testing()

# Layers, bottom to top (DESIGN.md). Each add_subdirectory defines one layer library through
# parasight_add_layer_library(), which refuses at configure time to link a layer above it.
if(PARASIGHT_FUZZ)
  # Coverage instrumentation (and ASan/UBSan) in every library the fuzz targets reach.
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()
add_subdirectory(common)
add_subdirectory(capture)
add_subdirectory(proto)
add_subdirectory(daemon)
add_subdirectory(clients)
add_subdirectory(systemd)
if(PARASIGHT_TESTS)
  add_subdirectory(tests)
  add_subdirectory(bench)
  # Every GoogleTest executable: what the sanitizer pass builds (scripts/dev sanitize).
  get_property(_suites GLOBAL PROPERTY PARASIGHT_TEST_SUITES)
  add_custom_target(parasight_test_suites DEPENDS ${_suites})
endif()

parasight_write_layer_graph("${CMAKE_BINARY_DIR}/layers.json")
