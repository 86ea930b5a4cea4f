#include "parasight/capture/preview.h"

#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace parasight::capture {

bool PreviewOptions::IsValid(std::string* error) const {
  if (max_width >= 16 && quality >= 1 && quality <= 100) return true;
  if (error) *error = "preview: max_width must be at least 16 and quality 1..100 (" + std::to_string(max_width) + ", " + std::to_string(quality) + ")";
  return false;
}

Expected<EncodedPreview> EncodePreview(const cv::Mat& grey, const PreviewOptions& options) {
  if (grey.empty()) return InvalidArgument("preview: empty image");
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  cv::Mat small = grey;
  if (grey.cols > options.max_width) {
    const double scale = static_cast<double>(options.max_width) / grey.cols;
    cv::resize(grey, small, cv::Size(options.max_width, std::max(1, static_cast<int>(grey.rows * scale + 0.5))), 0, 0, cv::INTER_AREA);
  }
  std::vector<unsigned char> bytes;
  if (!cv::imencode(".jpg", small, bytes, {cv::IMWRITE_JPEG_QUALITY, options.quality})) {
    return Internal("preview: JPEG encoding failed");
  }
  EncodedPreview out;
  out.jpeg.assign(bytes.begin(), bytes.end());
  out.width = small.cols;
  out.height = small.rows;
  return out;
}

}  // namespace parasight::capture
