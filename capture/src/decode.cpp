#include "parasight/capture/decode.h"

#include <csetjmp>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include <jpeglib.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace parasight::capture {
namespace {

// libjpeg reports fatal errors through error_exit, which must not return: we longjmp back to the
// decode call. Nothing with a destructor lives between setjmp and the libjpeg calls.
struct JpegErrorManager {
  jpeg_error_mgr base;
  std::jmp_buf jump;
  int warnings = 0;
  char message[JMSG_LENGTH_MAX];
};

void OnJpegError(j_common_ptr info) {
  auto* manager = reinterpret_cast<JpegErrorManager*>(info->err);
  (*info->err->format_message)(info, manager->message);
  std::longjmp(manager->jump, 1);
}

void OnJpegMessage(j_common_ptr info, int level) {
  auto* manager = reinterpret_cast<JpegErrorManager*>(info->err);
  if (level < 0) {  // a warning: corrupt data that libjpeg papered over
    if (manager->warnings++ == 0) (*info->err->format_message)(info, manager->message);
  }
}

// Returns false with `error` filled on failure. `grey` and `colour` are allocated by the caller
// once the size is known (through the callback-free two-pass structure below).
bool DecodeJpegInto(const std::uint8_t* data, std::size_t size, bool colour, cv::Mat* out,
                    int* warnings, std::string* error) {
  jpeg_decompress_struct info;
  JpegErrorManager manager;
  info.err = jpeg_std_error(&manager.base);
  manager.base.error_exit = OnJpegError;
  manager.base.emit_message = OnJpegMessage;
  manager.message[0] = '\0';
  if (setjmp(manager.jump) != 0) {
    *error = manager.message;
    jpeg_destroy_decompress(&info);
    return false;
  }
  jpeg_create_decompress(&info);
  jpeg_mem_src(&info, data, static_cast<unsigned long>(size));
  jpeg_read_header(&info, TRUE);
  info.out_color_space = colour ? JCS_EXT_BGR : JCS_GRAYSCALE;
  jpeg_start_decompress(&info);
  const int type = colour ? CV_8UC3 : CV_8UC1;
  if (out->rows != static_cast<int>(info.output_height) ||
      out->cols != static_cast<int>(info.output_width) || out->type() != type) {
    // Allocation cannot longjmp; cv::Mat's destructor is not skipped because `out` outlives us.
    out->create(static_cast<int>(info.output_height), static_cast<int>(info.output_width), type);
  }
  while (info.output_scanline < info.output_height) {
    JSAMPROW row = out->ptr<std::uint8_t>(static_cast<int>(info.output_scanline));
    jpeg_read_scanlines(&info, &row, 1);
  }
  jpeg_finish_decompress(&info);
  jpeg_destroy_decompress(&info);
  *warnings = manager.warnings;
  if (manager.warnings > 0) *error = manager.message;
  return true;
}

std::size_t RowStep(std::size_t stride) {
  return stride == 0 ? static_cast<std::size_t>(cv::Mat::AUTO_STEP) : stride;
}

Status SizeMismatch(const char* what, int width, int height, int expected_width,
                    int expected_height) {
  return Corrupt(std::string(what) + " payload is " + std::to_string(width) + "x" +
                 std::to_string(height) + ", the stream was negotiated at " +
                 std::to_string(expected_width) + "x" + std::to_string(expected_height));
}

}  // namespace

Expected<JpegSize> ReadJpegSize(std::span<const std::uint8_t> payload) {
  if (payload.size() < 4 || payload[0] != 0xFF || payload[1] != 0xD8) {
    return Corrupt("no JPEG start-of-image marker");
  }
  std::size_t i = 2;
  while (i + 4 <= payload.size()) {
    if (payload[i] != 0xFF) return Corrupt("JPEG marker expected at byte " + std::to_string(i));
    const std::uint8_t marker = payload[i + 1];
    if (marker == 0xFF) {  // fill byte
      ++i;
      continue;
    }
    const std::size_t length = (static_cast<std::size_t>(payload[i + 2]) << 8) | payload[i + 3];
    const bool start_of_frame = marker >= 0xC0 && marker <= 0xCF && marker != 0xC4 &&
                                marker != 0xC8 && marker != 0xCC;
    if (start_of_frame) {
      if (i + 9 > payload.size()) break;
      JpegSize size;
      size.height = (payload[i + 5] << 8) | payload[i + 6];
      size.width = (payload[i + 7] << 8) | payload[i + 8];
      return size;
    }
    if (marker == 0xDA) break;  // start of scan before any frame header
    i += 2 + length;
  }
  return Corrupt("no JPEG frame header (SOF) before the image data");
}

Expected<DecodedImage> DecodePayload(std::span<const std::uint8_t> payload, PixelFormat format,
                                     int width, int height, const DecodeOptions& options,
                                     std::size_t stride) {
  DecodedImage image;
  if (format == PixelFormat::kMjpeg) {
    // Cheap structural checks first: UVC cameras deliver empty or cut buffers when USB bandwidth
    // runs out, and a missing end-of-image marker is the usual sign.
    Expected<JpegSize> header = ReadJpegSize(payload);
    if (!header.ok()) return header.status();
    if (width > 0 && height > 0 && (header->width != width || header->height != height)) {
      return SizeMismatch("MJPEG", header->width, header->height, width, height);
    }
    std::size_t end = payload.size();
    while (end > 2 && payload[end - 1] == 0x00) --end;  // drivers pad buffers with zeros
    if (end < 4 || payload[end - 2] != 0xFF || payload[end - 1] != 0xD9) {
      return Corrupt("truncated JPEG: no end-of-image marker (" + std::to_string(payload.size()) +
                     " bytes)");
    }
    int warnings = 0;
    std::string error;
    cv::Mat decoded;
    if (!DecodeJpegInto(payload.data(), end, options.want_colour, &decoded, &warnings, &error)) {
      return Corrupt("JPEG decoder: " + error);
    }
    if (warnings > 0 && !options.accept_jpeg_warnings) {
      return Corrupt("JPEG decoder: " + error);
    }
    if (options.want_colour) {
      image.colour = decoded;
      cv::cvtColor(decoded, image.grey, cv::COLOR_BGR2GRAY);
    } else {
      image.grey = decoded;
    }
    return image;
  }

  if (width <= 0 || height <= 0) return InvalidArgument("raw payload without a size");
  auto need = [&](std::size_t bytes_per_row, std::size_t rows, const char* what) -> Status {
    const std::size_t row_stride = stride == 0 ? bytes_per_row : stride;
    if (row_stride < bytes_per_row) return InvalidArgument(std::string(what) + " stride too small");
    const std::size_t needed = row_stride * (rows - 1) + bytes_per_row;
    if (payload.size() < needed) {
      return Corrupt(std::string("truncated ") + what + " frame: " +
                     std::to_string(payload.size()) + " bytes, " + std::to_string(needed) +
                     " needed");
    }
    return Status::Ok();
  };
  auto* data = const_cast<std::uint8_t*>(payload.data());  // wrapped read-only, then cloned
  switch (format) {
    case PixelFormat::kGrey: {
      if (Status s = need(width, height, "GREY"); !s.ok()) return s;
      image.grey = cv::Mat(height, width, CV_8UC1, data, RowStep(stride))
                       .clone();
      if (options.want_colour) cv::cvtColor(image.grey, image.colour, cv::COLOR_GRAY2BGR);
      return image;
    }
    case PixelFormat::kYuyv: {
      if (Status s = need(2 * width, height, "YUYV"); !s.ok()) return s;
      const cv::Mat packed(height, width, CV_8UC2, data, RowStep(stride));
      // Grey is the Y channel: every other byte. No colour conversion unless colour was asked.
      cv::extractChannel(packed, image.grey, 0);
      if (options.want_colour) cv::cvtColor(packed, image.colour, cv::COLOR_YUV2BGR_YUYV);
      return image;
    }
    case PixelFormat::kNv12: {
      const std::size_t row_stride = stride == 0 ? width : stride;
      if (Status s = need(width, height + (height + 1) / 2, "NV12"); !s.ok()) return s;
      image.grey = cv::Mat(height, width, CV_8UC1, data, row_stride).clone();
      if (options.want_colour) {
        const cv::Mat planes(height + height / 2, width, CV_8UC1, data, row_stride);
        cv::cvtColor(planes, image.colour, cv::COLOR_YUV2BGR_NV12);
      }
      return image;
    }
    case PixelFormat::kBgr24:
    case PixelFormat::kRgb24: {
      if (Status s = need(3 * width, height, "RGB"); !s.ok()) return s;
      const cv::Mat packed(height, width, CV_8UC3, data, RowStep(stride));
      const bool bgr = format == PixelFormat::kBgr24;
      cv::cvtColor(packed, image.grey, bgr ? cv::COLOR_BGR2GRAY : cv::COLOR_RGB2GRAY);
      if (options.want_colour) {
        if (bgr) {
          image.colour = packed.clone();
        } else {
          cv::cvtColor(packed, image.colour, cv::COLOR_RGB2BGR);
        }
      }
      return image;
    }
    case PixelFormat::kMjpeg:
    case PixelFormat::kUnknown:
      break;
  }
  return Unsupported(std::string("cannot decode pixel format ") + PixelFormatName(format));
}

std::vector<std::uint8_t> EncodeJpeg(const cv::Mat& image, int quality) {
  std::vector<std::uint8_t> out;
  cv::imencode(".jpg", image, out, {cv::IMWRITE_JPEG_QUALITY, quality});
  return out;
}

bool DecodeOptions::IsValid(std::string*) const { return true; }

}  // namespace parasight::capture
