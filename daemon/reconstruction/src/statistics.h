#pragma once
// Small robust statistics the reconstruction's steps share.

#include <algorithm>
#include <cstddef>
#include <vector>

namespace parasight::reconstruction::detail {

// The upper median (the element at size / 2 once sorted); 0 for no values.
inline double Median(std::vector<double> values) {
  if (values.empty()) return 0.0;
  const auto middle = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), middle, values.end());
  return *middle;
}

}  // namespace parasight::reconstruction::detail
