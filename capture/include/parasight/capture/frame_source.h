#pragma once
// FrameSource: the one interface through which every camera, replay and synthetic source is read.
//
// Threading: a FrameSource is bound to one thread (the capture thread); none of its calls are
// thread-safe. Lifecycle: Start() -> Next()... -> Stop(); Start() may be called again after Stop().

#include <chrono>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "parasight/capture/frame.h"
#include "parasight/common/status.h"

namespace parasight::capture {

// One pixel format / size / frame-rate combination a device offers.
struct FormatDescription {
  PixelFormat format = PixelFormat::kUnknown;
  int width = 0;
  int height = 0;
  std::vector<double> frame_rates;  // frames per second; empty when the device does not say
};

// A device control such as exposure, gain or focus.
struct ControlDescription {
  std::string name;
  std::int64_t minimum = 0;
  std::int64_t maximum = 0;
  std::int64_t step = 1;
  std::int64_t default_value = 0;
  std::int64_t current_value = 0;
};

struct SourceInfo {
  std::string uri;          // as given to OpenSource()
  std::string backend;      // "v4l2", "libcamera", "replay", "synthetic"
  std::string name;         // human-readable device or file name
  PixelFormat format = PixelFormat::kUnknown;  // negotiated format
  int width = 0;
  int height = 0;
  double frame_rate = 0.0;  // nominal frames per second; 0 when unknown
  std::optional<std::int64_t> frame_count;  // finite sources only
  bool live = false;        // true: frames arrive on their own clock and may be dropped
  std::vector<FormatDescription> formats;
  std::vector<ControlDescription> controls;
};

// Running counts since the source was opened, across reopenings.
struct SourceStats {
  std::uint64_t delivered = 0;  // frames returned by Next()
  std::uint64_t dropped = 0;    // frames the device produced that never reached Next()'s caller
  std::uint64_t corrupt = 0;    // frames received but not decodable (skipped, also in `dropped`)
  std::uint64_t segments = 0;   // times the stream (re)started: 1 + reconnections
  std::uint64_t device_lost = 0;
};

class FrameSource {
 public:
  virtual ~FrameSource() = default;

  virtual Status Start() = 0;
  // The next frame, or kTimeout when none arrived within `timeout`, kEndOfStream after the last
  // frame of a finite source, kDeviceLost when the device went away.
  virtual Expected<Frame> Next(std::chrono::milliseconds timeout) = 0;
  virtual Status Stop() = 0;
  virtual SourceInfo Info() const = 0;
  virtual SourceStats Stats() const { return {}; }
};

}  // namespace parasight::capture
