#include "parasight/tracking/image_pyramid.h"

#include <opencv2/imgproc.hpp>

namespace parasight::tracking {

ImagePyramid::ImagePyramid(const cv::Mat& grey, int levels, int min_size) {
  CV_Assert(grey.type() == CV_8UC1 && levels >= 1);
  cv::Mat base;
  grey.convertTo(base, CV_32F);
  levels_.push_back(base);
  for (int l = 1; l < levels; ++l) {
    const cv::Mat& previous = levels_.back();
    if (previous.cols / 2 < min_size || previous.rows / 2 < min_size) break;
    cv::Mat next;
    cv::pyrDown(previous, next);
    levels_.push_back(next);
  }
}

}  // namespace parasight::tracking
