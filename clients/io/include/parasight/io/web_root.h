#pragma once
// Where the browser viewer's files are (index.html, viewer.js, parasight.proto): installed beside the
// program (BIN/../share/parasight/web), else the build tree's (a program run from build/).

#include <string>

namespace parasight::io {

// The first of those folders that has an index.html; empty when neither has (an http: listener
// then serves only its WebSocket).
std::string FindWebRoot();

}  // namespace parasight::io
