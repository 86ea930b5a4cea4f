#pragma once
// A Gaussian image pyramid in float: level 0 is the frame, each further level is blurred and
// halved (cv::pyrDown), so level l pixel (x, y) sits at level 0 pixel (2^l x, 2^l y).

#include <vector>

#include <opencv2/core.hpp>

namespace parasight::tracking {

class ImagePyramid {
 public:
  ImagePyramid() = default;
  // `grey` is CV_8UC1. Levels stop early when a level would be smaller than `min_size` pixels.
  ImagePyramid(const cv::Mat& grey, int levels, int min_size = 24);

  int levels() const { return static_cast<int>(levels_.size()); }
  const cv::Mat& level(int l) const { return levels_[static_cast<std::size_t>(l)]; }  // CV_32FC1
  bool empty() const { return levels_.empty(); }

 private:
  std::vector<cv::Mat> levels_;
};

}  // namespace parasight::tracking
