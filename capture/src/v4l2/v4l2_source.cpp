#include "parasight/capture/v4l2/v4l2_source.h"

#include <fcntl.h>
#include <linux/videodev2.h>
#include <sys/mman.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <limits>
#include <span>
#include <thread>

namespace parasight::capture::v4l2 {
namespace {

std::string FourccText(std::uint32_t fourcc) {
  std::string text(4, ' ');
  for (int i = 0; i < 4; ++i) text[i] = static_cast<char>((fourcc >> (8 * i)) & 0xff);
  return text;
}

PixelFormat FromFourcc(std::uint32_t fourcc) {
  switch (fourcc) {
    case V4L2_PIX_FMT_MJPEG:
    case V4L2_PIX_FMT_JPEG: return PixelFormat::kMjpeg;
    case V4L2_PIX_FMT_YUYV: return PixelFormat::kYuyv;
    case V4L2_PIX_FMT_GREY: return PixelFormat::kGrey;
    case V4L2_PIX_FMT_NV12: return PixelFormat::kNv12;
    case V4L2_PIX_FMT_BGR24: return PixelFormat::kBgr24;
    case V4L2_PIX_FMT_RGB24: return PixelFormat::kRgb24;
    default: return PixelFormat::kUnknown;
  }
}

std::uint32_t ToFourcc(PixelFormat format) {
  switch (format) {
    case PixelFormat::kMjpeg: return V4L2_PIX_FMT_MJPEG;
    case PixelFormat::kYuyv: return V4L2_PIX_FMT_YUYV;
    case PixelFormat::kGrey: return V4L2_PIX_FMT_GREY;
    case PixelFormat::kNv12: return V4L2_PIX_FMT_NV12;
    case PixelFormat::kBgr24: return V4L2_PIX_FMT_BGR24;
    case PixelFormat::kRgb24: return V4L2_PIX_FMT_RGB24;
    case PixelFormat::kUnknown: break;
  }
  return 0;
}

bool IsDeviceGone(int error) { return error == ENODEV || error == EIO || error == ENXIO; }

// Why open() of a video node failed, in the terms a user can act on.
Status OpenError(const std::string& node, int error) {
  if (error == ENOENT || error == ENODEV) return NotFound(node + ": " + ErrnoMessage(error));
  if (error == EBUSY) return Status(StatusCode::kUnavailable, node + " is busy (in use by another program)");
  return Status(StatusCode::kUnavailable, "cannot open " + node + ": " + ErrnoMessage(error) +
                                              (error == EACCES ? " (is the user in the video group?)" : ""));
}

std::string ControlName(const char* name) {
  std::string out;
  for (const char* c = name; *c != '\0'; ++c) {
    const char ch = *c;
    if (ch == ' ' || ch == ',' || ch == '-' || ch == '/') {
      if (!out.empty() && out.back() != '_') out += '_';
    } else if (ch != '(' && ch != ')') {
      out += static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
    }
  }
  while (!out.empty() && out.back() == '_') out.pop_back();
  return out;
}

std::vector<double> FrameRates(DeviceIo& io, int fd, std::uint32_t fourcc, int width,
                               int height) {
  std::vector<double> rates;
  v4l2_frmivalenum interval{};
  interval.pixel_format = fourcc;
  interval.width = static_cast<std::uint32_t>(width);
  interval.height = static_cast<std::uint32_t>(height);
  for (interval.index = 0; io.Ioctl(fd, VIDIOC_ENUM_FRAMEINTERVALS, &interval) == 0;
       ++interval.index) {
    if (interval.type == V4L2_FRMIVAL_TYPE_DISCRETE) {
      if (interval.discrete.numerator > 0) {
        rates.push_back(static_cast<double>(interval.discrete.denominator) /
                        interval.discrete.numerator);
      }
    } else {  // stepwise or continuous: report the range's ends
      if (interval.stepwise.min.numerator > 0) {
        rates.push_back(static_cast<double>(interval.stepwise.min.denominator) /
                        interval.stepwise.min.numerator);
      }
      if (interval.stepwise.max.numerator > 0) {
        rates.push_back(static_cast<double>(interval.stepwise.max.denominator) /
                        interval.stepwise.max.numerator);
      }
      break;
    }
  }
  std::sort(rates.begin(), rates.end(), std::greater<>());
  return rates;
}

Expected<DeviceDescription> DescribeOpen(DeviceIo& io, int fd, const std::string& node) {
  DeviceDescription description;
  description.node = node;
  v4l2_capability capability{};
  if (io.Ioctl(fd, VIDIOC_QUERYCAP, &capability) != 0) {
    const int error = errno;
    if (IsDeviceGone(error)) return Status(StatusCode::kDeviceLost, node + ": " + ErrnoMessage(error));
    return Unsupported(node + " is not a V4L2 device (VIDIOC_QUERYCAP: " + ErrnoMessage(error) + ")");
  }
  description.card = reinterpret_cast<const char*>(capability.card);
  description.driver = reinterpret_cast<const char*>(capability.driver);
  description.bus = reinterpret_cast<const char*>(capability.bus_info);
  const std::uint32_t caps = (capability.capabilities & V4L2_CAP_DEVICE_CAPS) != 0
                                 ? capability.device_caps
                                 : capability.capabilities;
  if ((caps & V4L2_CAP_VIDEO_CAPTURE) == 0) {
    return Unsupported(node + " (" + description.card +
                       ") is not a video capture node (UVC cameras also have metadata nodes; "
                       "try the node next to it)");
  }
  if ((caps & V4L2_CAP_STREAMING) == 0) {
    return Unsupported(node + " (" + description.card + ") does not support mmap streaming");
  }

  v4l2_fmtdesc format{};
  format.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  for (format.index = 0; io.Ioctl(fd, VIDIOC_ENUM_FMT, &format) == 0; ++format.index) {
    const PixelFormat ours = FromFourcc(format.pixelformat);
    if (ours == PixelFormat::kUnknown) {
      description.other_formats.push_back(FourccText(format.pixelformat));
      continue;
    }
    v4l2_frmsizeenum size{};
    size.pixel_format = format.pixelformat;
    for (size.index = 0; io.Ioctl(fd, VIDIOC_ENUM_FRAMESIZES, &size) == 0; ++size.index) {
      if (size.type == V4L2_FRMSIZE_TYPE_DISCRETE) {
        FormatDescription entry;
        entry.format = ours;
        entry.width = static_cast<int>(size.discrete.width);
        entry.height = static_cast<int>(size.discrete.height);
        entry.frame_rates = FrameRates(io, fd, format.pixelformat, entry.width, entry.height);
        description.formats.push_back(entry);
      } else {
        // Stepwise sizes (common on CSI bridges): offer the usual sizes inside the range.
        static constexpr int kCommon[][2] = {{320, 240}, {640, 480}, {1280, 720}, {1920, 1080}};
        for (const auto& common : kCommon) {
          const auto w = static_cast<std::uint32_t>(common[0]);
          const auto h = static_cast<std::uint32_t>(common[1]);
          if (w < size.stepwise.min_width || w > size.stepwise.max_width ||
              h < size.stepwise.min_height || h > size.stepwise.max_height) {
            continue;
          }
          FormatDescription entry;
          entry.format = ours;
          entry.width = common[0];
          entry.height = common[1];
          entry.frame_rates = FrameRates(io, fd, format.pixelformat, entry.width, entry.height);
          description.formats.push_back(entry);
        }
        break;
      }
    }
  }

  v4l2_queryctrl control{};
  control.id = V4L2_CTRL_FLAG_NEXT_CTRL;
  while (io.Ioctl(fd, VIDIOC_QUERYCTRL, &control) == 0) {
    const bool usable = (control.flags & (V4L2_CTRL_FLAG_DISABLED | V4L2_CTRL_FLAG_INACTIVE)) == 0 &&
                        (control.type == V4L2_CTRL_TYPE_INTEGER ||
                         control.type == V4L2_CTRL_TYPE_BOOLEAN ||
                         control.type == V4L2_CTRL_TYPE_MENU);
    if (usable) {
      ControlDescription entry;
      entry.name = ControlName(reinterpret_cast<const char*>(control.name));
      entry.minimum = control.minimum;
      entry.maximum = control.maximum;
      entry.step = control.step;
      entry.default_value = control.default_value;
      v4l2_control value{};
      value.id = control.id;
      entry.current_value = io.Ioctl(fd, VIDIOC_G_CTRL, &value) == 0 ? value.value
                                                                      : control.default_value;
      description.controls.push_back(entry);
    }
    control.id |= V4L2_CTRL_FLAG_NEXT_CTRL;
  }
  return description;
}

}  // namespace

Expected<V4l2SourceOptions> V4l2SourceOptions::FromUri(const SourceUri& uri) {
  V4l2SourceOptions options;
  for (const auto& [key, value] : uri.params()) {
    static const std::set<std::string> kKnown = {"width",  "height", "fps",    "format",   "buffers",
                                                 "latest", "colour", "reopen", "rescan_ms"};
    if (key.rfind("control.", 0) == 0) {
      char* end = nullptr;
      const long long number = std::strtoll(value.c_str(), &end, 10);
      if (value.empty() || *end != '\0') {
        return InvalidArgument("v4l2 URI: " + key + " needs an integer value, got '" + value + "'");
      }
      options.controls[key.substr(8)] = number;
    } else if (kKnown.count(key) == 0) {
      return InvalidArgument("v4l2 URI: unknown parameter '" + key +
                             "' (known: width, height, fps, format, buffers, latest, colour, "
                             "reopen, rescan_ms, control.NAME)");
    }
  }
  options.path = uri.path();
  if (options.path.empty()) return InvalidArgument("v4l2 URI needs a device path: v4l2:/dev/video0");
  auto width = uri.GetInt("width", 0);
  auto height = uri.GetInt("height", 0);
  auto fps = uri.GetDouble("fps", 0);
  auto buffers = uri.GetInt("buffers", 3);
  auto latest = uri.GetBool("latest", true);
  auto colour = uri.GetBool("colour", false);
  auto reopen = uri.GetBool("reopen", true);
  auto rescan = uri.GetInt("rescan_ms", 500);
  for (const Status* s : {&width.status(), &height.status(), &fps.status(), &buffers.status(),
                          &latest.status(), &colour.status(), &reopen.status(), &rescan.status()}) {
    if (!s->ok()) return *s;
  }
  if (*width < 0 || *height < 0 || (*width == 0) != (*height == 0)) {
    return InvalidArgument("v4l2 URI: give both width and height (positive), or neither");
  }
  if (*buffers < 2 || *buffers > 32) return InvalidArgument("v4l2 URI: buffers must be 2..32");
  if (*fps < 0) return InvalidArgument("v4l2 URI: fps must be positive");
  if (*rescan < 10) return InvalidArgument("v4l2 URI: rescan_ms must be at least 10");
  options.width = static_cast<int>(*width);
  options.height = static_cast<int>(*height);
  options.fps = *fps;
  options.buffers = static_cast<int>(*buffers);
  options.latest_only = *latest;
  options.colour = *colour;
  options.reopen = *reopen;
  options.rescan_interval = std::chrono::milliseconds(*rescan);
  const std::string format = uri.GetString("format", "auto");
  if (format == "mjpeg" || format == "mjpg") {
    options.format = PixelFormat::kMjpeg;
  } else if (format == "yuyv") {
    options.format = PixelFormat::kYuyv;
  } else if (format == "grey" || format == "gray") {
    options.format = PixelFormat::kGrey;
  } else if (format == "nv12") {
    options.format = PixelFormat::kNv12;
  } else if (format != "auto") {
    return InvalidArgument("v4l2 URI: format must be auto, mjpeg, yuyv, grey or nv12, not '" +
                           format + "'");
  }
  return options;
}

Expected<DeviceDescription> DescribeDevice(DeviceIo& io, const std::string& path) {
  const std::string node = io.ResolvePath(path);
  if (node.empty()) return NotFound(path + " does not exist (is the camera plugged in?)");
  const int fd = io.Open(node, O_RDWR | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) return OpenError(node, errno);
  Expected<DeviceDescription> description = DescribeOpen(io, fd, node);
  io.Close(fd);
  return description;
}

Expected<FormatDescription> ChooseFormat(const std::vector<FormatDescription>& offered, int width,
                                         int height, PixelFormat forced) {
  std::vector<FormatDescription> candidates;
  for (const FormatDescription& f : offered) {
    if (forced == PixelFormat::kUnknown || f.format == forced) candidates.push_back(f);
  }
  if (candidates.empty()) {
    return Unsupported(std::string("the device does not offer ") +
                       (forced == PixelFormat::kUnknown ? "any format parasight can decode"
                                                        : PixelFormatName(forced)));
  }
  const int want_width = width > 0 ? width : 640;
  const int want_height = height > 0 ? height : 480;
  // The size: exact when offered, else the nearest by area (ties: the larger).
  auto distance = [&](const FormatDescription& f) {
    return std::abs(std::log(static_cast<double>(f.width) * f.height /
                             (static_cast<double>(want_width) * want_height)));
  };
  const FormatDescription* best_size = &candidates.front();
  for (const FormatDescription& f : candidates) {
    if (f.width == want_width && f.height == want_height) {
      best_size = &f;
      break;
    }
    if (distance(f) < distance(*best_size) - 1e-12) best_size = &f;
  }
  const int w = best_size->width;
  const int h = best_size->height;
  if ((width > 0 || height > 0) && (w != width || h != height) && forced != PixelFormat::kUnknown) {
    // The user asked for a size the device lacks in that format: say so rather than surprise.
    return Unsupported(std::string("the device offers no ") + PixelFormatName(forced) + " at " +
                       std::to_string(width) + "x" + std::to_string(height));
  }
  // The format at that size: MJPEG where raw formats would exceed USB 2 bandwidth.
  const bool large = w * h >= 1280 * 720;
  std::vector<PixelFormat> order = {PixelFormat::kYuyv, PixelFormat::kGrey, PixelFormat::kNv12,
                                    PixelFormat::kMjpeg, PixelFormat::kBgr24, PixelFormat::kRgb24};
  if (large) order = {PixelFormat::kMjpeg, PixelFormat::kYuyv, PixelFormat::kGrey,
                      PixelFormat::kNv12, PixelFormat::kBgr24, PixelFormat::kRgb24};
  for (PixelFormat format : order) {
    for (const FormatDescription& f : candidates) {
      if (f.format == format && f.width == w && f.height == h) return f;
    }
  }
  return *best_size;
}

V4l2Source::V4l2Source(V4l2SourceOptions options, std::shared_ptr<DeviceIo> io,
                       std::shared_ptr<HotplugMonitor> hotplug, std::string uri)
    : options_(std::move(options)), io_(std::move(io)), hotplug_(std::move(hotplug)),
      uri_(std::move(uri)) {}

V4l2Source::~V4l2Source() { ReleaseDevice(); }

Status V4l2Source::OpenDevice() {
  const std::string node = io_->ResolvePath(options_.path);
  if (node.empty()) return NotFound(options_.path + " does not exist (is the camera plugged in?)");
  fd_ = io_->Open(node, O_RDWR | O_NONBLOCK | O_CLOEXEC);
  if (fd_ < 0) return OpenError(node, errno);
  Expected<DeviceDescription> description = DescribeOpen(*io_, fd_, node);
  if (!description.ok()) {
    ReleaseDevice();
    return description.status();
  }
  description_ = std::move(*description);
  if (Status s = Negotiate(); !s.ok()) {
    ReleaseDevice();
    return s;
  }
  state_ = State::kOpen;
  return Status::Ok();
}

Status V4l2Source::Open() {
  if (state_ != State::kClosed) return Status::Ok();
  return OpenDevice();
}

Status V4l2Source::Negotiate() {
  Expected<FormatDescription> choice =
      ChooseFormat(description_.formats, options_.width, options_.height, options_.format);
  if (!choice.ok()) {
    std::string others;
    for (const std::string& f : description_.other_formats) others += " " + f;
    return Status(choice.status().code(), description_.node + ": " + choice.status().message() +
                                              (others.empty() ? "" : " (it offers:" + others + ")"));
  }
  v4l2_format format{};
  format.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  format.fmt.pix.width = static_cast<std::uint32_t>(choice->width);
  format.fmt.pix.height = static_cast<std::uint32_t>(choice->height);
  format.fmt.pix.pixelformat = ToFourcc(choice->format);
  format.fmt.pix.field = V4L2_FIELD_NONE;
  if (io_->Ioctl(fd_, VIDIOC_S_FMT, &format) != 0) {
    const int error = errno;
    if (IsDeviceGone(error)) return Status(StatusCode::kDeviceLost, description_.node + ": " + ErrnoMessage(error));
    if (error == EBUSY) return Status(StatusCode::kUnavailable, description_.node + " is streaming for another program");
    return Unsupported(description_.node + ": VIDIOC_S_FMT refused " + PixelFormatName(choice->format) +
                       " " + std::to_string(choice->width) + "x" + std::to_string(choice->height) +
                       ": " + ErrnoMessage(error));
  }
  // Drivers adjust what they cannot do; believe what comes back.
  negotiated_ = *choice;
  negotiated_.format = FromFourcc(format.fmt.pix.pixelformat);
  negotiated_.width = static_cast<int>(format.fmt.pix.width);
  negotiated_.height = static_cast<int>(format.fmt.pix.height);
  if (negotiated_.format == PixelFormat::kUnknown) {
    return Unsupported(description_.node + ": the driver switched to " +
                       FourccText(format.fmt.pix.pixelformat) + ", which parasight cannot decode");
  }
  bytes_per_line_ = negotiated_.format == PixelFormat::kMjpeg ? 0 : format.fmt.pix.bytesperline;

  for (const auto& [name, value] : options_.controls) {
    v4l2_queryctrl query{};
    bool found = false;
    query.id = V4L2_CTRL_FLAG_NEXT_CTRL;
    while (io_->Ioctl(fd_, VIDIOC_QUERYCTRL, &query) == 0) {
      if (ControlName(reinterpret_cast<const char*>(query.name)) == name) {
        found = true;
        break;
      }
      query.id |= V4L2_CTRL_FLAG_NEXT_CTRL;
    }
    if (!found) return InvalidArgument(description_.node + " has no control named '" + name + "'");
    if (value < query.minimum || value > query.maximum) {
      return InvalidArgument("control " + name + "=" + std::to_string(value) + " is outside " +
                             std::to_string(query.minimum) + ".." + std::to_string(query.maximum));
    }
    v4l2_control control{};
    control.id = query.id & ~V4L2_CTRL_FLAG_NEXT_CTRL;
    control.value = static_cast<std::int32_t>(value);
    if (io_->Ioctl(fd_, VIDIOC_S_CTRL, &control) != 0) {
      return InvalidArgument("cannot set control " + name + ": " + ErrnoMessage(errno));
    }
  }

  frame_rate_ = negotiated_.frame_rates.empty() ? 0.0 : negotiated_.frame_rates.front();
  v4l2_streamparm parm{};
  parm.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (options_.fps > 0) {
    parm.parm.capture.timeperframe.numerator = 1000;
    parm.parm.capture.timeperframe.denominator = static_cast<std::uint32_t>(std::lround(options_.fps * 1000));
    io_->Ioctl(fd_, VIDIOC_S_PARM, &parm);  // best effort: not every driver can set the rate
  }
  if (io_->Ioctl(fd_, VIDIOC_G_PARM, &parm) == 0 &&
      parm.parm.capture.timeperframe.numerator > 0) {
    frame_rate_ = static_cast<double>(parm.parm.capture.timeperframe.denominator) /
                  parm.parm.capture.timeperframe.numerator;
  }
  return Status::Ok();
}

Status V4l2Source::StartStreaming() {
  v4l2_requestbuffers request{};
  request.count = static_cast<std::uint32_t>(options_.buffers);
  request.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  request.memory = V4L2_MEMORY_MMAP;
  if (io_->Ioctl(fd_, VIDIOC_REQBUFS, &request) != 0) {
    const int error = errno;
    if (IsDeviceGone(error)) return Lost("VIDIOC_REQBUFS", error);
    return Status(StatusCode::kUnavailable, description_.node + ": VIDIOC_REQBUFS: " + ErrnoMessage(error));
  }
  if (request.count < 2) {
    return Status(StatusCode::kUnavailable, description_.node + ": the driver gave fewer than 2 buffers");
  }
  buffers_.assign(request.count, Buffer{});
  for (std::uint32_t i = 0; i < request.count; ++i) {
    v4l2_buffer buffer{};
    buffer.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
    buffer.memory = V4L2_MEMORY_MMAP;
    buffer.index = i;
    if (io_->Ioctl(fd_, VIDIOC_QUERYBUF, &buffer) != 0) return Lost("VIDIOC_QUERYBUF", errno);
    void* address = io_->Mmap(buffer.length, PROT_READ | PROT_WRITE, MAP_SHARED, fd_,
                              static_cast<off_t>(buffer.m.offset));
    if (address == MAP_FAILED) return Lost("mmap", errno);
    buffers_[i] = {address, buffer.length};
    if (io_->Ioctl(fd_, VIDIOC_QBUF, &buffer) != 0) return Lost("VIDIOC_QBUF", errno);
  }
  v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  if (io_->Ioctl(fd_, VIDIOC_STREAMON, &type) != 0) return Lost("VIDIOC_STREAMON", errno);
  state_ = State::kStreaming;
  have_sequence_ = false;
  pending_new_segment_ = true;
  ++stats_.segments;
  return Status::Ok();
}

void V4l2Source::ReleaseDevice() {
  if (fd_ >= 0) {
    if (state_ == State::kStreaming) {
      v4l2_buf_type type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      io_->Ioctl(fd_, VIDIOC_STREAMOFF, &type);
    }
    for (const Buffer& b : buffers_) {
      if (b.address != nullptr) io_->Munmap(b.address, b.length);
    }
    buffers_.clear();
    if (state_ == State::kStreaming || state_ == State::kOpen) {
      v4l2_requestbuffers request{};
      request.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      request.memory = V4L2_MEMORY_MMAP;
      io_->Ioctl(fd_, VIDIOC_REQBUFS, &request);  // count 0 frees the driver's buffers
    }
    io_->Close(fd_);
    fd_ = -1;
  }
  buffers_.clear();
  if (state_ != State::kLost) state_ = State::kClosed;
}

Status V4l2Source::Lost(const std::string& during, int error) {
  if (!IsDeviceGone(error)) {
    return Status(StatusCode::kUnavailable, description_.node + ": " + during + ": " + ErrnoMessage(error));
  }
  state_ = State::kLost;  // ReleaseDevice keeps kLost
  ReleaseDevice();
  ++stats_.device_lost;
  last_reopen_attempt_ = std::chrono::steady_clock::now();
  if (hotplug_) seen_hotplug_generation_ = hotplug_->generation();
  reported_lost_ = true;
  return Status(StatusCode::kDeviceLost, description_.node + " (" + options_.path +
                                             ") went away during " + during + ": " +
                                             ErrnoMessage(error) + " (unplugged?)");
}

Status V4l2Source::Start() {
  want_streaming_ = true;
  if (state_ == State::kStreaming) return Status::Ok();
  if (state_ == State::kClosed) {
    if (Status s = OpenDevice(); !s.ok()) return s;
  }
  if (state_ == State::kLost) return Status(StatusCode::kDeviceLost, options_.path + " is not present");
  return StartStreaming();
}

Status V4l2Source::Stop() {
  want_streaming_ = false;
  ReleaseDevice();
  state_ = State::kClosed;
  return Status::Ok();
}

Expected<Frame> V4l2Source::TryReopen(std::chrono::steady_clock::time_point deadline) {
  if (!options_.reopen) {
    return Status(StatusCode::kDeviceLost, options_.path + " is gone and reopen=0");
  }
  while (true) {
    const auto now = std::chrono::steady_clock::now();
    bool changed = false;
    if (hotplug_ && hotplug_->generation() != seen_hotplug_generation_) changed = true;
    if (changed || now - last_reopen_attempt_ >= options_.rescan_interval) {
      if (hotplug_) seen_hotplug_generation_ = hotplug_->generation();
      last_reopen_attempt_ = now;
      state_ = State::kClosed;
      Status opened = OpenDevice();
      if (opened.ok()) opened = StartStreaming();
      if (opened.ok()) return Status(StatusCode::kUnavailable, "reopened");  // caller reads on
      if (state_ != State::kLost) {
        ReleaseDevice();
        state_ = State::kLost;
      }
    }
    if (now >= deadline) {
      return Status(StatusCode::kTimeout, "waiting for " + options_.path + " to come back");
    }
    const auto wait = std::min(std::chrono::duration_cast<std::chrono::milliseconds>(deadline - now),
                               options_.rescan_interval);
    if (hotplug_) {
      hotplug_->WaitForChange(seen_hotplug_generation_, std::max(wait, std::chrono::milliseconds(1)));
    } else {
      std::this_thread::sleep_for(std::max(wait, std::chrono::milliseconds(1)));
    }
  }
}

Expected<Frame> V4l2Source::Dequeue(bool* got_buffer) {
  *got_buffer = false;
  v4l2_buffer buffer{};
  buffer.type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  buffer.memory = V4L2_MEMORY_MMAP;
  if (io_->Ioctl(fd_, VIDIOC_DQBUF, &buffer) != 0) {
    const int error = errno;
    if (error == EAGAIN) return Status(StatusCode::kUnavailable, "no buffer ready");
    return Lost("VIDIOC_DQBUF", error);
  }
  *got_buffer = true;
  if (buffer.index >= buffers_.size()) return Internal("driver returned buffer index out of range");
  const Buffer& mapped = buffers_[buffer.index];
  const std::size_t used = std::min<std::size_t>(buffer.bytesused, mapped.length);
  // Copy out and give the buffer straight back: the driver never runs short, and latency stays at
  // the one buffer being filled.
  auto payload = std::make_shared<std::vector<std::uint8_t>>(
      static_cast<const std::uint8_t*>(mapped.address),
      static_cast<const std::uint8_t*>(mapped.address) + used);
  const bool driver_error = (buffer.flags & V4L2_BUF_FLAG_ERROR) != 0;
  if (io_->Ioctl(fd_, VIDIOC_QBUF, &buffer) != 0) return Lost("VIDIOC_QBUF", errno);

  if (have_sequence_ && buffer.sequence > last_sequence_ + 1) {
    const std::uint32_t gap = buffer.sequence - last_sequence_ - 1;
    pending_dropped_ += gap;
    stats_.dropped += gap;
  }
  have_sequence_ = true;
  last_sequence_ = buffer.sequence;

  Frame frame;
  frame.sequence = buffer.sequence;
  frame.device_time = DeviceTime::FromNanoseconds(std::int64_t{buffer.timestamp.tv_sec} * 1000000000 +
                                 std::int64_t{buffer.timestamp.tv_usec} * 1000);
  frame.received = SteadyClock::now();
  frame.format = negotiated_.format;
  frame.width = negotiated_.width;
  frame.height = negotiated_.height;
  if (driver_error || used == 0) {
    return Corrupt(driver_error ? "the driver flagged the buffer as damaged" : "empty buffer");
  }
  DecodeOptions decode;
  decode.want_colour = options_.colour;
  Expected<DecodedImage> image = DecodePayload(*payload, negotiated_.format, negotiated_.width,
                                               negotiated_.height, decode, bytes_per_line_);
  if (!image.ok()) return image.status();
  frame.grey = std::move(image->grey);
  frame.colour = std::move(image->colour);
  frame.payload = std::move(payload);
  frame.payload_stride = bytes_per_line_;
  return frame;
}

Expected<Frame> V4l2Source::Next(std::chrono::milliseconds timeout) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  if (!want_streaming_) return FailedPrecondition("Next() before Start()");
  while (true) {
    if (state_ == State::kLost) {
      Expected<Frame> reopened = TryReopen(deadline);
      if (state_ != State::kStreaming) return reopened.status();
    }
    const auto now = std::chrono::steady_clock::now();
    const int wait_ms = static_cast<int>(std::max<std::int64_t>(
        0, std::chrono::duration_cast<std::chrono::milliseconds>(deadline - now).count()));
    pollfd descriptor{fd_, POLLIN, 0};
    const int ready = io_->Poll(&descriptor, 1, wait_ms);
    if (ready < 0) {
      if (errno == EINTR) continue;
      return Lost("poll", errno);
    }
    if (ready == 0) {
      return Status(StatusCode::kTimeout, description_.node + ": no frame within " +
                                              std::to_string(timeout.count()) + " ms");
    }
    if ((descriptor.revents & (POLLERR | POLLHUP | POLLNVAL)) != 0 &&
        (descriptor.revents & POLLIN) == 0) {
      // A vanished device reports POLLERR; DQBUF then says ENODEV, which is what we report.
      bool got = false;
      Expected<Frame> attempt = Dequeue(&got);
      if (state_ == State::kLost) return attempt.status();
      if (!got) return Lost("poll", ENODEV);
    }
    bool got_buffer = false;
    Expected<Frame> frame = Dequeue(&got_buffer);
    if (state_ == State::kLost) return frame.status();
    if (!got_buffer) continue;  // spurious wakeup (EAGAIN)
    if (!frame.ok()) {
      if (frame.status().code() == StatusCode::kCorrupt) {
        ++stats_.corrupt;
        ++stats_.dropped;
        ++pending_dropped_;
        continue;
      }
      return frame.status();
    }
    if (options_.latest_only) {
      // Newer frames already waiting make this one stale: drop it and take the newest.
      pollfd again{fd_, POLLIN, 0};
      if (io_->Poll(&again, 1, 0) == 1 && (again.revents & POLLIN) != 0) {
        ++stats_.dropped;
        ++pending_dropped_;
        continue;
      }
    }
    frame->id = FrameId(static_cast<std::uint64_t>(next_frame_id_++));
    frame->flags.dropped_before = pending_dropped_;
    frame->flags.new_segment = pending_new_segment_;
    pending_dropped_ = 0;
    pending_new_segment_ = false;
    ++stats_.delivered;
    return frame;
  }
}

SourceInfo V4l2Source::Info() const {
  SourceInfo info;
  info.uri = uri_.empty() ? "v4l2:" + options_.path : uri_;
  info.backend = "v4l2";
  info.name = description_.card.empty() ? options_.path
                                        : description_.card + " (" + description_.node + ", " +
                                              description_.driver + ", " + description_.bus + ")";
  info.format = negotiated_.format;
  info.width = negotiated_.width;
  info.height = negotiated_.height;
  info.frame_rate = frame_rate_;
  info.live = true;
  info.formats = description_.formats;
  info.controls = description_.controls;
  return info;
}

}  // namespace parasight::capture::v4l2
