include(GNUInstallDirs)
add_subdirectory(reconstruction)
add_subdirectory(tracking)
add_subdirectory(server)
add_subdirectory(pipeline)

find_package(yaml-cpp REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(libsystemd REQUIRED IMPORTED_TARGET libsystemd)
parasight_add_program(parasightd
  SOURCES main.cpp
  LINK parasight_pipeline parasight_server parasight_capture parasight_io yaml-cpp CLI11::CLI11 PkgConfig::libsystemd)
target_include_directories(parasightd PRIVATE ${PROJECT_BINARY_DIR}/clients/parasight)
install(TARGETS parasightd RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
