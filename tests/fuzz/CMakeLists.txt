# libFuzzer targets; only with clang and -DPARASIGHT_FUZZ=ON (scripts/dev fuzz).
add_executable(fuzz_framing framing_fuzz.cpp)
target_link_libraries(fuzz_framing PRIVATE parasight_proto)
target_compile_options(fuzz_framing PRIVATE -fsanitize=fuzzer,address,undefined)
target_link_options(fuzz_framing PRIVATE -fsanitize=fuzzer,address,undefined)

add_executable(fuzz_web web_fuzz.cpp)
target_link_libraries(fuzz_web PRIVATE parasight_server)
target_compile_options(fuzz_web PRIVATE -fsanitize=fuzzer,address,undefined)
target_link_options(fuzz_web PRIVATE -fsanitize=fuzzer,address,undefined)

add_executable(fuzz_server server_fuzz.cpp)
target_link_libraries(fuzz_server PRIVATE parasight_server)
target_compile_options(fuzz_server PRIVATE -fsanitize=fuzzer,address,undefined)
target_link_options(fuzz_server PRIVATE -fsanitize=fuzzer,address,undefined)
