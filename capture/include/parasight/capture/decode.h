#pragma once
// Turning captured payloads (MJPEG, YUYV, NV12, GREY, BGR/RGB) into the grey image the tracker needs,
// and the colour image only when asked. Decoding never throws and never aborts: a damaged payload is
// reported as kCorrupt with the decoder's reason.

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>

#include <opencv2/core.hpp>

#include "parasight/capture/frame.h"
#include "parasight/common/status.h"

namespace parasight::capture {

struct DecodeOptions {
  bool want_colour = false;
  // Warnings from libjpeg ("premature end of data", "extraneous bytes") mean the image is partly
  // made up; a tracker fed with that sees phantom motion, so by default such frames are corrupt.
  bool accept_jpeg_warnings = false;

  // Every combination of these switches is valid (true); here for the Options contract.
  bool IsValid(std::string* error = nullptr) const;
};

struct DecodedImage {
  cv::Mat grey;    // CV_8UC1
  cv::Mat colour;  // CV_8UC3 BGR when asked, else empty
};

// Decodes one payload of `width` x `height` pixels in `format`. For MJPEG the size comes from the
// JPEG header and must match when width and height are non-zero. `stride` is bytes per row of the
// first plane (0 = tightly packed).
Expected<DecodedImage> DecodePayload(std::span<const std::uint8_t> payload, PixelFormat format,
                                     int width, int height, const DecodeOptions& options,
                                     std::size_t stride = 0);

// The dimensions written in a JPEG's SOF marker, without decoding; kCorrupt when none is found.
struct JpegSize {
  int width = 0;
  int height = 0;
};
Expected<JpegSize> ReadJpegSize(std::span<const std::uint8_t> payload);

// Encodes a grey or BGR image as baseline JPEG (used by tests, benchmarks and recordings of
// synthetic MJPEG streams).
std::vector<std::uint8_t> EncodeJpeg(const cv::Mat& image, int quality = 90);

}  // namespace parasight::capture
