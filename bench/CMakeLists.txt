# Benchmarks (Google Benchmark). Each also runs briefly under CTest as bench/<name>, so that a
# benchmark that no longer builds or crashes fails the suite; the figures come from full runs.
function(parasight_add_benchmark name source)
  cmake_parse_arguments(ARG "" "SMOKE_FILTER" "LINK" ${ARGN})
  add_executable(bench_${name} ${source})
  target_link_libraries(bench_${name} PRIVATE ${ARG_LINK} benchmark::benchmark)
  parasight_warnings(bench_${name})
  set(_filter)
  if(ARG_SMOKE_FILTER)
    set(_filter --benchmark_filter=${ARG_SMOKE_FILTER})
  endif()
  add_test(NAME bench/${name} COMMAND bench_${name} --benchmark_min_time=0.01 ${_filter})
  set_tests_properties(bench/${name} PROPERTIES SKIP_RETURN_CODE 77
                       ENVIRONMENT "PARASIGHT_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
endfunction()

parasight_add_benchmark(render render_bench.cpp LINK parasight_capture)
parasight_add_benchmark(capture capture_bench.cpp LINK parasight_capture opencv_imgcodecs opencv_imgproc)
# The aerial-size case takes seconds; under CTest only the 60-frame ones run.
parasight_add_benchmark(factorization factorization_bench.cpp LINK parasight_reconstruction SMOKE_FILTER "/60/")
target_include_directories(bench_factorization PRIVATE ${PROJECT_SOURCE_DIR}/tests/reconstruction)


# Poelman's synthetic protocol: an experiment program (CSV out), smoke-tested with --quick.
add_executable(bench_factorization_protocol factorization_protocol.cpp)
target_link_libraries(bench_factorization_protocol PRIVATE parasight_reconstruction)
target_include_directories(bench_factorization_protocol PRIVATE ${PROJECT_SOURCE_DIR}/tests/reconstruction)
parasight_warnings(bench_factorization_protocol)
add_test(NAME bench/factorization_protocol COMMAND bench_factorization_protocol --quick)
add_executable(bench_projective_protocol projective_protocol.cpp)
target_link_libraries(bench_projective_protocol PRIVATE parasight_reconstruction)
target_include_directories(bench_projective_protocol PRIVATE ${PROJECT_SOURCE_DIR}/tests/reconstruction)
parasight_warnings(bench_projective_protocol)
add_test(NAME bench/projective_protocol COMMAND bench_projective_protocol --quick)

# The tracker against OpenCV's goodFeaturesToTrack + calcOpticalFlowPyrLK on the same frames.
add_executable(bench_tracking_eval tracking_eval.cpp)
target_link_libraries(bench_tracking_eval PRIVATE parasight_tracking parasight_capture opencv_video opencv_imgproc)
target_include_directories(bench_tracking_eval PRIVATE ${PROJECT_SOURCE_DIR}/tests)
parasight_warnings(bench_tracking_eval)
add_test(NAME bench/tracking_eval COMMAND bench_tracking_eval --quick)
set_tests_properties(bench/tracking_eval PROPERTIES ENVIRONMENT "PARASIGHT_SOURCE_DIR=${PROJECT_SOURCE_DIR}")

# The server under load: 64 subscribers (one never reads) against 1, same run.
add_executable(bench_daemon_load daemon_load.cpp)
target_link_libraries(bench_daemon_load PRIVATE parasight_pipeline parasight_server parasight_capture)
parasight_warnings(bench_daemon_load)
add_test(NAME bench/daemon_load COMMAND bench_daemon_load --frames 20 --rounds 1 --subscribers 8)

# Live pose: through-the-lens resection against solvePnP on the same points.
add_executable(bench_resection_eval resection_eval.cpp)
target_link_libraries(bench_resection_eval PRIVATE parasight_reconstruction opencv_calib3d opencv_core)
parasight_warnings(bench_resection_eval)
add_test(NAME bench/resection_eval COMMAND bench_resection_eval --trials 10)

# Long sequences: the dinosaur from its published tracks.
add_executable(bench_reconstruct_eval reconstruct_eval.cpp)
target_link_libraries(bench_reconstruct_eval PRIVATE parasight_reconstruction)
target_include_directories(bench_reconstruct_eval PRIVATE ${PROJECT_SOURCE_DIR}/tests)
parasight_warnings(bench_reconstruct_eval)

# Every benchmark's smoke run is an end-to-end test (label e2e; the sanitizer pass does not build
# them). Timeouts are about three times the measured time (cmake/Parasight.cmake).
get_property(_bench_tests DIRECTORY PROPERTY TESTS)
foreach(_t IN LISTS _bench_tests)
  parasight_test_properties(${_t} e2e 15)
endforeach()
parasight_test_properties(bench/factorization_protocol e2e 60)
parasight_test_properties(bench/projective_protocol e2e 60)
