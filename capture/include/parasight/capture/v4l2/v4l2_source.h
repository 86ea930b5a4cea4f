#pragma once
// `v4l2:/dev/video0?...` and `v4l2:/dev/v4l/by-id/...`: a Video4Linux2 camera, mmap streaming.
//
// URI parameters (defaults in brackets):
//   width=W height=H [640x480 when offered, else the nearest size]   fps=F [device default]
//   format=auto|mjpeg|yuyv|grey|nv12 [auto: MJPEG at and above 1280x720, otherwise YUYV, GREY or
//          NV12, whichever the device offers at that size, in that order]
//   buffers=N [3]   driver buffers; few buffers = low latency
//   latest=0|1 [1]  deliver only the newest frame when several are waiting (older ones are counted
//                   as dropped): keeps the latency at one frame when the consumer falls behind
//   colour=0|1 [0]  also decode the colour image
//   reopen=0|1 [1]  after the device is lost, keep looking for it (hotplug events and a re-scan
//                   every `rescan_ms` [500]) and continue as a new segment when it returns
//   control.NAME=V  set a device control by name before streaming, e.g. control.gain=10
//                   (names as `parasight info` lists them: lower case, spaces as underscores)

#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "parasight/capture/decode.h"
#include "parasight/capture/frame_source.h"
#include "parasight/capture/hotplug.h"
#include "parasight/capture/source_uri.h"
#include "parasight/capture/v4l2/device_io.h"

namespace parasight::capture::v4l2 {

struct V4l2SourceOptions {
  std::string path;  // /dev/videoN or a stable /dev/v4l/by-id|by-path link
  int width = 0;     // 0: choose (640x480 when offered)
  int height = 0;
  double fps = 0.0;  // 0: device default
  PixelFormat format = PixelFormat::kUnknown;  // kUnknown: choose
  int buffers = 3;
  bool latest_only = true;
  bool colour = false;
  bool reopen = true;
  std::chrono::milliseconds rescan_interval{500};
  std::map<std::string, std::int64_t> controls;

  static Expected<V4l2SourceOptions> FromUri(const SourceUri& uri);
};

// What the device offers, read with ENUM_FMT / ENUM_FRAMESIZES / ENUM_FRAMEINTERVALS / QUERYCTRL.
struct DeviceDescription {
  std::string node;    // the resolved /dev/videoN
  std::string card;    // "HD Pro Webcam C920"
  std::string driver;  // "uvcvideo"
  std::string bus;     // "usb-0000:00:14.0-2"
  std::vector<FormatDescription> formats;  // only the pixel formats we can decode
  std::vector<std::string> other_formats;  // fourccs offered that we cannot decode
  std::vector<ControlDescription> controls;
};

// Queries a node without streaming. kUnsupported for nodes that are not video capture devices
// (UVC cameras also expose metadata nodes).
Expected<DeviceDescription> DescribeDevice(DeviceIo& io, const std::string& path);

// The format and size negotiation rule above, as a pure function so it can be tested directly.
Expected<FormatDescription> ChooseFormat(const std::vector<FormatDescription>& offered,
                                         int width, int height, PixelFormat forced);

class V4l2Source final : public FrameSource {
 public:
  V4l2Source(V4l2SourceOptions options, std::shared_ptr<DeviceIo> io,
             std::shared_ptr<HotplugMonitor> hotplug, std::string uri = "");
  ~V4l2Source() override;
  V4l2Source(const V4l2Source&) = delete;
  V4l2Source& operator=(const V4l2Source&) = delete;

  // Opens and negotiates; kNotFound for a missing device, kUnsupported for a device that offers
  // nothing we can decode. Called by OpenSource so that errors show before Start().
  Status Open();

  Status Start() override;
  Expected<Frame> Next(std::chrono::milliseconds timeout) override;
  Status Stop() override;
  SourceInfo Info() const override;
  SourceStats Stats() const override { return stats_; }

 private:
  struct Buffer {
    void* address = nullptr;
    std::size_t length = 0;
  };
  enum class State { kClosed, kOpen, kStreaming, kLost };

  Status OpenDevice();
  Status Negotiate();
  Status StartStreaming();
  void ReleaseDevice();
  Status Lost(const std::string& during, int error);
  Expected<Frame> TryReopen(std::chrono::steady_clock::time_point deadline);
  // One dequeued buffer turned into a frame, or kCorrupt (counted, skipped by the caller).
  Expected<Frame> Dequeue(bool* got_buffer);

  V4l2SourceOptions options_;
  std::shared_ptr<DeviceIo> io_;
  std::shared_ptr<HotplugMonitor> hotplug_;
  std::string uri_;
  State state_ = State::kClosed;
  bool want_streaming_ = false;
  int fd_ = -1;
  DeviceDescription description_;
  FormatDescription negotiated_;
  double frame_rate_ = 0.0;
  std::uint32_t bytes_per_line_ = 0;
  std::vector<Buffer> buffers_;
  bool have_sequence_ = false;
  std::uint32_t last_sequence_ = 0;
  std::uint32_t pending_dropped_ = 0;  // skipped frames to report on the next delivered one
  bool pending_new_segment_ = false;
  std::int64_t next_frame_id_ = 0;
  std::uint64_t seen_hotplug_generation_ = 0;
  std::chrono::steady_clock::time_point last_reopen_attempt_{};
  bool reported_lost_ = false;
  SourceStats stats_;
};

}  // namespace parasight::capture::v4l2
