#pragma once
// Where tests find ../shared/data (DESIGN.md "Ground truth"): beside the source tree.

#include <cstdlib>
#include <filesystem>
#include <string>

namespace parasight::testing {

// The path of `relative` under ../shared/data, or empty when the folder is absent.
inline std::string SharedDataPath(const std::string& relative) {
  const char* root = std::getenv("PARASIGHT_SOURCE_DIR");
  const std::filesystem::path base =
      std::filesystem::path(root != nullptr ? root : ".") / ".." / "shared" / "data" / relative;
  std::error_code error;
  return std::filesystem::exists(base, error) ? base.lexically_normal().string() : std::string();
}

}  // namespace parasight::testing
