#include "parasight/io/web_root.h"

#include <unistd.h>

#include <vector>

namespace parasight::io {

std::string FindWebRoot() {
  std::vector<std::string> candidates;
  char self[4096];
  const ssize_t n = ::readlink("/proc/self/exe", self, sizeof(self) - 1);
  if (n > 0) {
    const std::string exe(self, static_cast<std::size_t>(n));
    const auto slash = exe.rfind('/');
    if (slash != std::string::npos) candidates.push_back(exe.substr(0, slash) + "/../share/parasight/web");
  }
  candidates.emplace_back(PARASIGHT_WEB_BUILD_DIR);
  for (const std::string& c : candidates) {
    if (::access((c + "/index.html").c_str(), R_OK) == 0) return c;
  }
  return {};
}

}  // namespace parasight::io
