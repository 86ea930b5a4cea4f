#pragma once
// A scripted fake of the kernel's V4L2 interface, faithful where the backend depends on it:
// format enumeration and S_FMT adjustment, the mmap buffer queue (QBUF/DQBUF ownership, EINVAL on
// misuse, EBUSY while streaming), non-blocking DQBUF with EAGAIN, poll(), monotonic timestamps and
// sequence numbers (frames that arrive while no buffer is queued are dropped, as the kernel does),
// controls, and unplugging: ENODEV on every call of the old file descriptor, POLLERR, the node gone
// until a replug (which may bring the camera back under another /dev/videoN, as udev does).

#include <linux/videodev2.h>

#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <mutex>
#include <set>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "parasight/capture/v4l2/device_io.h"

namespace parasight::testing {

struct FakeSize {
  int width = 0;
  int height = 0;
  std::vector<double> fps = {30.0};
};

struct FakeFormat {
  std::uint32_t fourcc = V4L2_PIX_FMT_YUYV;
  std::string description;
  std::vector<FakeSize> sizes;
};

struct FakeControl {
  std::uint32_t id = 0;
  std::string name;  // as the driver spells it, e.g. "Exposure, Absolute"
  std::int32_t minimum = 0, maximum = 255, step = 1, default_value = 128, value = 128;
};

// What happens to one frame the fake produces, in production order (index 0 = first frame).
struct FrameScript {
  std::uint32_t sequence_gap = 0;  // frames the "sensor" skipped before this one
  std::size_t truncate_to = 0;     // cut the payload (0 = whole)
  bool garbage = false;            // overwrite the entropy-coded middle with noise
  bool error_flag = false;         // V4L2_BUF_FLAG_ERROR
};

struct FakeCameraConfig {
  std::string card = "Fake UVC Camera";
  std::string driver = "uvcvideo";
  std::string bus = "usb-0000:00:14.0-2";
  std::uint32_t device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
  std::vector<FakeFormat> formats;
  std::vector<FakeControl> controls;
  // A typical webcam: YUYV up to 640x480, MJPEG up to 1280x720, an exposure and a gain control.
  static FakeCameraConfig TypicalWebcam();
};

class FakeV4l2 final : public capture::v4l2::DeviceIo {
 public:
  // The camera appears at `node`, and `stable_link` (if given) resolves to it while plugged in.
  FakeV4l2(FakeCameraConfig config, std::string node = "/dev/video0", std::string stable_link = "");

  // --- the DeviceIo interface (the kernel side) ---
  int Open(const std::string& path, int flags) override;
  int Close(int fd) override;
  int Ioctl(int fd, unsigned long request, void* argument) override;
  void* Mmap(std::size_t length, int protection, int flags, int fd, off_t offset) override;
  int Munmap(void* address, std::size_t length) override;
  int Poll(pollfd* fds, nfds_t count, int timeout_ms) override;
  std::vector<std::string> ListDeviceNodes() override;
  std::string ResolvePath(const std::string& path) override;

  // --- the test's controls (the world side) ---
  // Scripts frames by production index; unscripted frames are clean.
  void Script(std::size_t frame_index, FrameScript script) { scripts_[frame_index] = script; }
  // Poll() normally produces one frame when a buffer is queued; while silent it produces none and
  // sleeps for its timeout like a stalled camera.
  void SetSilent(bool silent) { silent_ = silent; }
  // Produces `count` frames now (filling queued buffers in order; none queued = dropped).
  void Produce(int count);
  // The next `count` DQBUFs return EAGAIN although poll() said readable (spurious wakeups).
  void InjectEagain(int count) { eagain_ = count; }
  void Unplug();
  // The camera returns, possibly under a new node; frames restart at sequence 0.
  void Replug(const std::string& node = "");

  // The grey image of frame `index`: raw formats carry it exactly, MJPEG carries its JPEG.
  static cv::Mat Pattern(int width, int height, std::size_t index);

  // --- what happened ---
  std::size_t frames_produced() const { return produced_; }
  std::size_t frames_dropped_by_kernel() const { return kernel_dropped_; }
  int open_fds() const { return static_cast<int>(fds_.size()); }
  std::size_t mapped_buffers() const { return mapped_.size(); }
  bool streaming() const { return streaming_; }
  const v4l2_pix_format& format() const { return format_; }
  std::uint32_t requested_buffers() const { return static_cast<std::uint32_t>(buffers_.size()); }
  int control_value(const std::string& name) const;

 private:
  struct Buffer {
    std::vector<std::uint8_t> memory;
    std::uint32_t bytesused = 0;
    std::uint32_t sequence = 0;
    std::uint32_t flags = 0;
    timeval timestamp{};
    bool queued = false;
    bool done = false;
  };
  std::vector<std::uint8_t> MakePayload(std::size_t index) const;
  int Fail(int error) {
    errno = error;
    return -1;
  }
  void ApplyFormat(v4l2_pix_format* pix) const;
  std::size_t SizeImage(const v4l2_pix_format& pix) const;

  FakeCameraConfig config_;
  std::string node_;
  std::string stable_link_;
  bool plugged_ = true;
  int next_fd_ = 100;
  std::set<int> fds_;
  std::set<int> dead_fds_;  // opened before an unplug
  int streaming_fd_ = -1;
  bool streaming_ = false;
  v4l2_pix_format format_{};
  double fps_ = 30.0;
  std::vector<Buffer> buffers_;
  std::deque<std::uint32_t> queued_order_;
  std::deque<std::uint32_t> done_order_;
  std::set<void*> mapped_;
  std::map<std::size_t, FrameScript> scripts_;
  std::size_t produced_ = 0;
  std::size_t kernel_dropped_ = 0;
  std::uint32_t sequence_ = 0;
  bool silent_ = false;
  int eagain_ = 0;
};

}  // namespace parasight::testing
