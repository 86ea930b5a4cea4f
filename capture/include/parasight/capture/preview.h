#pragma once
// Small JPEG previews of camera frames for viewers (STREAM_PREVIEW): scaled down to a width
// (INTER_AREA, which averages rather than aliases) and encoded as baseline grey JPEG.

#include <string>

#include <opencv2/core.hpp>

#include "parasight/common/status.h"

namespace parasight::capture {

struct PreviewOptions {
  int max_width = 320;  // the image is scaled down to at most this width (never up)
  int quality = 70;     // JPEG quality, 1..100

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct EncodedPreview {
  std::string jpeg;
  int width = 0, height = 0;
};

// kInvalidArgument for an empty image or options out of range.
Expected<EncodedPreview> EncodePreview(const cv::Mat& grey, const PreviewOptions& options = {});

}  // namespace parasight::capture
