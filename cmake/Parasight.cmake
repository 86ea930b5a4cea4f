# Build helpers shared by every layer: warnings, sanitizers, layer enforcement, one-line tests.

# ---- sanitizers ------------------------------------------------------------------------------
if(PARASIGHT_SANITIZE)
  string(REPLACE "," ";" _ps_sanitizers "${PARASIGHT_SANITIZE}")
  foreach(_s IN LISTS _ps_sanitizers)
    if(NOT _s MATCHES "^(address|undefined|thread|leak)$")
      message(FATAL_ERROR "PARASIGHT_SANITIZE: unknown sanitizer '${_s}' (use address,undefined,thread,leak)")
    endif()
  endforeach()
  add_compile_options(-fsanitize=${PARASIGHT_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=${PARASIGHT_SANITIZE})
endif()

# ---- warnings (our code only; imported targets' headers are SYSTEM) ---------------------------
function(parasight_warnings target)
  get_target_property(_type ${target} TYPE)
  if(_type STREQUAL "INTERFACE_LIBRARY")
    return()
  endif()
  target_compile_options(${target} PRIVATE -Wall -Wextra -Wpedantic -Wnon-virtual-dtor -Wold-style-cast
                                           -Wimplicit-fallthrough)
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    target_compile_options(${target} PRIVATE -Wshadow=local)
    if(PARASIGHT_PCH)
      # GCC 12's middle-end bounds warnings fire inside libstdc++'s std::string once its headers come
      # from a precompiled header, where the system-header suppression no longer applies (GCC bug
      # 105651); ASan checks the real bounds.
      target_compile_options(${target} PRIVATE -Wno-array-bounds -Wno-stringop-overflow -Wno-restrict)
    endif()
  else()  # clang (the fuzzing build) has no -Wshadow=local
    target_compile_options(${target} PRIVATE -Wshadow-uncaptured-local)
  endif()
  if(PARASIGHT_WERROR)
    target_compile_options(${target} PRIVATE -Werror)
  endif()
endfunction()

# ---- precompiled headers ---------------------------------------------------------------------
# The third-party headers a target's sources all parse (Eigen, OpenCV, CLI11, protobuf, GoogleTest),
# compiled once per target instead of once per translation unit. PARASIGHT_PCH=OFF turns them off
# (for example to check that every file includes what it uses).
option(PARASIGHT_PCH "Precompile the heavy third-party headers per target" ON)
function(parasight_precompile target)
  if(PARASIGHT_PCH)
    target_precompile_headers(${target} PRIVATE ${ARGN})
  endif()
endfunction()

# ---- layers ----------------------------------------------------------------------------------
# The table of DESIGN.md: the layers bottom to top, the layers below each that it may link (its
# "must not know about" column rules out the rest: tracking never sees capture, reconstruction
# never sees images), and the third-party libraries each may link. Anything else is a configure
# error, so the layering is enforced by the build.
set(PARASIGHT_LAYERS common capture tracking reconstruction proto server pipeline programs)
set(PARASIGHT_LAYER_DEPS_common "")
set(PARASIGHT_LAYER_DEPS_capture common)
set(PARASIGHT_LAYER_DEPS_tracking common)
set(PARASIGHT_LAYER_DEPS_reconstruction common)
set(PARASIGHT_LAYER_DEPS_proto common)
set(PARASIGHT_LAYER_DEPS_server common proto)
set(PARASIGHT_LAYER_DEPS_pipeline common capture tracking reconstruction proto server)
set(PARASIGHT_LAYER_DEPS_programs common capture tracking reconstruction proto server pipeline programs)
set(PARASIGHT_THIRD_PARTY_common Eigen3::Eigen)
set(PARASIGHT_THIRD_PARTY_capture opencv_core opencv_imgproc opencv_imgcodecs opencv_videoio
                                  Threads::Threads PkgConfig::libcamera PkgConfig::libusb PkgConfig::libjpeg
                                  protobuf::libprotobuf opencv_aruco)
set(PARASIGHT_THIRD_PARTY_tracking opencv_core opencv_imgproc opencv_features2d opencv_calib3d opencv_aruco Threads::Threads)
set(PARASIGHT_THIRD_PARTY_reconstruction Ceres::ceres Threads::Threads)
set(PARASIGHT_THIRD_PARTY_proto protobuf::libprotobuf)
set(PARASIGHT_THIRD_PARTY_server Threads::Threads PkgConfig::libsystemd PkgConfig::libwebsockets)
set(PARASIGHT_THIRD_PARTY_pipeline Threads::Threads)
set(PARASIGHT_THIRD_PARTY_programs "*")
set_property(GLOBAL PROPERTY PARASIGHT_LAYER_TARGETS "")

function(_parasight_layer_index layer out)
  list(FIND PARASIGHT_LAYERS ${layer} _i)
  if(_i LESS 0)
    message(FATAL_ERROR "unknown parasight layer '${layer}' (known: ${PARASIGHT_LAYERS})")
  endif()
  set(${out} ${_i} PARENT_SCOPE)
endfunction()

function(_parasight_check_link layer target dep)
  _parasight_layer_index(${layer} _mine)  # validates the layer name
  if(TARGET ${dep})
    get_target_property(_dep_layer ${dep} PARASIGHT_LAYER)
  else()
    set(_dep_layer "_dep_layer-NOTFOUND")
  endif()
  if(_dep_layer)
    if(NOT _dep_layer STREQUAL layer AND NOT _dep_layer IN_LIST PARASIGHT_LAYER_DEPS_${layer})
      message(FATAL_ERROR "layering: ${target} (layer ${layer}) may not link ${dep} (layer ${_dep_layer}); "
                          "${layer} may link only: ${PARASIGHT_LAYER_DEPS_${layer}} (DESIGN.md)")
    endif()
    return()
  endif()
  set(_allowed ${PARASIGHT_THIRD_PARTY_${layer}})
  if(NOT "*" IN_LIST _allowed AND NOT dep IN_LIST _allowed)
    message(FATAL_ERROR "layering: ${target} (layer ${layer}) may not link '${dep}'; "
                        "allowed third-party libraries for ${layer}: ${_allowed}")
  endif()
endfunction()

# parasight_add_layer_library(<layer> <target> [INTERFACE] [SOURCES ...] [LINK ...])
function(parasight_add_layer_library layer target)
  cmake_parse_arguments(ARG "INTERFACE" "" "SOURCES;LINK" ${ARGN})
  foreach(_dep IN LISTS ARG_LINK)
    _parasight_check_link(${layer} ${target} ${_dep})
  endforeach()
  if(ARG_INTERFACE)
    add_library(${target} INTERFACE)
    target_include_directories(${target} INTERFACE ${CMAKE_CURRENT_SOURCE_DIR}/include)
    target_link_libraries(${target} INTERFACE ${ARG_LINK})
  else()
    add_library(${target} STATIC ${ARG_SOURCES})
    target_include_directories(${target} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                         PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
    target_link_libraries(${target} PUBLIC ${ARG_LINK})
    parasight_warnings(${target})
  endif()
  set_target_properties(${target} PROPERTIES PARASIGHT_LAYER ${layer})
  set_property(GLOBAL APPEND PROPERTY PARASIGHT_LAYER_TARGETS ${target})
endfunction()
define_property(TARGET PROPERTY PARASIGHT_LAYER BRIEF_DOCS "parasight layer" FULL_DOCS "DESIGN.md layer")

# parasight_add_program(<target> SOURCES ... LINK ...): an executable of the programs layer.
function(parasight_add_program target)
  cmake_parse_arguments(ARG "" "OUTPUT_NAME" "SOURCES;LINK" ${ARGN})
  add_executable(${target} ${ARG_SOURCES})
  target_link_libraries(${target} PRIVATE ${ARG_LINK})
  parasight_warnings(${target})
  if(ARG_OUTPUT_NAME)
    set_target_properties(${target} PROPERTIES OUTPUT_NAME ${ARG_OUTPUT_NAME})
  endif()
  set_target_properties(${target} PROPERTIES PARASIGHT_LAYER programs)
  set_property(GLOBAL APPEND PROPERTY PARASIGHT_LAYER_TARGETS ${target})
endfunction()

# Writes, at generate time, every layer target with its layer and direct link libraries, so that
# tests/python/test_layering.py can check the closure against DESIGN.md's table independently.
function(parasight_write_layer_graph path)
  get_property(_targets GLOBAL PROPERTY PARASIGHT_LAYER_TARGETS)
  set(_json "{\n")
  set(_first TRUE)
  foreach(_t IN LISTS _targets)
    get_target_property(_layer ${_t} PARASIGHT_LAYER)
    get_target_property(_type ${_t} TYPE)
    if(_type STREQUAL "INTERFACE_LIBRARY")
      set(_links "$<TARGET_PROPERTY:${_t},INTERFACE_LINK_LIBRARIES>")
    else()
      set(_links "$<TARGET_PROPERTY:${_t},LINK_LIBRARIES>")
    endif()
    if(NOT _first)
      string(APPEND _json ",\n")
    endif()
    set(_first FALSE)
    string(APPEND _json "  \"${_t}\": {\"layer\": \"${_layer}\", \"source_dir\": \"$<TARGET_PROPERTY:${_t},SOURCE_DIR>\", \"links\": \"$<JOIN:${_links},;>\"}")
  endforeach()
  # Imported targets' own dependencies, so the closure follows e.g. opencv_imgcodecs -> opencv_core.
  string(APPEND _json "\n}\n")
  file(GENERATE OUTPUT "${path}" CONTENT "${_json}")
endfunction()

# ---- tests -----------------------------------------------------------------------------------
# CTest labels: unit (a GoogleTest suite that runs in seconds), long (a GoogleTest suite that takes
# a minute or more), e2e (whole programs: the benchmarks' smoke runs). `scripts/dev test unit` runs
# the quick ones; the sanitizer pass runs unit and long.
#
# Timeouts are about three times each test's measured time on the 2-core machine; sanitized code runs
# several times slower, so a sanitized build scales them.
if(PARASIGHT_SANITIZE)
  set(PARASIGHT_TIMEOUT_SCALE 12)
else()
  set(PARASIGHT_TIMEOUT_SCALE 1)
endif()
function(parasight_test_properties test label timeout)
  math(EXPR _t "${timeout} * ${PARASIGHT_TIMEOUT_SCALE}")
  set_tests_properties(${test} PROPERTIES LABELS ${label} TIMEOUT ${_t})
endfunction()

# parasight_add_test(<layer> <name> <source> [LONG] [TIMEOUT seconds] [LINK ...]): one GoogleTest
# executable registered as CTest test "<layer>/<name>"; exit code 77 means "skipped" (no hardware,
# no shared data). TIMEOUT defaults to 10 s (the floor: most suites take well under a second).
function(parasight_add_test layer name source)
  cmake_parse_arguments(ARG "LONG" "TIMEOUT" "LINK" ${ARGN})
  set(_exe test_${layer}_${name})
  add_executable(${_exe} ${source} ${PROJECT_SOURCE_DIR}/tests/support/gtest_main.cpp)
  target_include_directories(${_exe} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
  target_link_libraries(${_exe} PRIVATE ${ARG_LINK} GTest::gtest GTest::gmock)
  parasight_warnings(${_exe})
  if(PARASIGHT_PCH)
    target_precompile_headers(${_exe} REUSE_FROM parasight_test_pch)
  endif()
  add_test(NAME ${layer}/${name} COMMAND ${_exe})
  set_tests_properties(${layer}/${name} PROPERTIES SKIP_RETURN_CODE 77
                       ENVIRONMENT "PARASIGHT_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
  if(NOT ARG_TIMEOUT)
    set(ARG_TIMEOUT 10)
  endif()
  if(ARG_LONG)
    parasight_test_properties(${layer}/${name} long ${ARG_TIMEOUT})
  else()
    parasight_test_properties(${layer}/${name} unit ${ARG_TIMEOUT})
  endif()
  # The slowest suites first (a fresh tree has no timings yet): with two cores, a long suite started
  # last would run alone at the end.
  set_tests_properties(${layer}/${name} PROPERTIES COST ${ARG_TIMEOUT})
  set_property(GLOBAL APPEND PROPERTY PARASIGHT_TEST_SUITES ${_exe})
endfunction()
