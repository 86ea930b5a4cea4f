# server: sessions, subscribers, listeners, socket activation, back-pressure, auth. Messages only.
find_package(PkgConfig REQUIRED)
pkg_check_modules(libsystemd REQUIRED IMPORTED_TARGET libsystemd)
parasight_add_layer_library(server parasight_server
  SOURCES src/server.cpp
  LINK parasight_common parasight_proto Threads::Threads PkgConfig::libsystemd)
