# server: sessions, subscribers, listeners, socket activation, back-pressure, auth. Messages only.
find_package(PkgConfig REQUIRED)
pkg_check_modules(libsystemd REQUIRED IMPORTED_TARGET libsystemd)
pkg_check_modules(libwebsockets REQUIRED IMPORTED_TARGET libwebsockets)
parasight_add_layer_library(server parasight_server
  SOURCES src/server.cpp src/web_gateway.cpp
  LINK parasight_common parasight_proto Threads::Threads PkgConfig::libsystemd PkgConfig::libwebsockets)
# Each file's Impl holds types from its own anonymous namespace (fine alone, -Wsubobject-linkage
# when a unity build pastes the two together).
set_source_files_properties(src/server.cpp src/web_gateway.cpp PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
