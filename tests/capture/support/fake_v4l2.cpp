#include "fake_v4l2.h"

#include <poll.h>
#include <sys/mman.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <thread>

#include <opencv2/imgcodecs.hpp>

namespace parasight::testing {

FakeCameraConfig FakeCameraConfig::TypicalWebcam() {
  FakeCameraConfig config;
  config.formats.push_back({V4L2_PIX_FMT_YUYV, "YUYV 4:2:2",
                            {{640, 480, {30, 15}}, {320, 240, {30, 15}}, {1280, 720, {10, 5}}}});
  config.formats.push_back({V4L2_PIX_FMT_MJPEG, "Motion-JPEG",
                            {{640, 480, {30}}, {1280, 720, {30}}, {1920, 1080, {30}}}});
  config.formats.push_back({V4L2_PIX_FMT_H264, "H.264", {{1920, 1080, {30}}}});
  config.controls.push_back({V4L2_CID_GAIN, "Gain", 0, 255, 1, 64, 64});
  config.controls.push_back({V4L2_CID_EXPOSURE_ABSOLUTE, "Exposure Time, Absolute", 3, 2047, 1, 250, 250});
  return config;
}

FakeV4l2::FakeV4l2(FakeCameraConfig config, std::string node, std::string stable_link)
    : config_(std::move(config)), node_(std::move(node)), stable_link_(std::move(stable_link)) {
  // Power-on format: the driver's first format at its first size, as uvcvideo does.
  format_.pixelformat = config_.formats.front().fourcc;
  format_.width = static_cast<std::uint32_t>(config_.formats.front().sizes.front().width);
  format_.height = static_cast<std::uint32_t>(config_.formats.front().sizes.front().height);
  ApplyFormat(&format_);
}

cv::Mat FakeV4l2::Pattern(int width, int height, std::size_t index) {
  cv::Mat image(height, width, CV_8UC1);
  for (int y = 0; y < height; ++y) {
    auto* row = image.ptr<std::uint8_t>(y);
    for (int x = 0; x < width; ++x) {
      // Smooth enough for JPEG, textured enough to tell frames apart.
      const double v = 128 + 60 * std::sin((x + 3.0 * static_cast<double>(index)) * 0.07) +
                       50 * std::cos(y * 0.05 + static_cast<double>(index) * 0.1);
      row[x] = static_cast<std::uint8_t>(std::clamp(v, 0.0, 255.0));
    }
  }
  return image;
}

std::size_t FakeV4l2::SizeImage(const v4l2_pix_format& pix) const {
  switch (pix.pixelformat) {
    case V4L2_PIX_FMT_YUYV: return std::size_t{pix.width} * pix.height * 2;
    case V4L2_PIX_FMT_NV12: return std::size_t{pix.width} * pix.height * 3 / 2;
    default: return std::size_t{pix.width} * pix.height;  // GREY; MJPEG worst case like uvcvideo
  }
}

void FakeV4l2::ApplyFormat(v4l2_pix_format* pix) const {
  const FakeFormat* format = &config_.formats.front();
  for (const FakeFormat& f : config_.formats) {
    if (f.fourcc == pix->pixelformat) format = &f;
  }
  // Nearest offered size, as drivers adjust rather than refuse.
  const FakeSize* best = &format->sizes.front();
  for (const FakeSize& s : format->sizes) {
    const auto d = [&](const FakeSize& c) {
      return std::abs(c.width - static_cast<int>(pix->width)) + std::abs(c.height - static_cast<int>(pix->height));
    };
    if (d(s) < d(*best)) best = &s;
  }
  pix->pixelformat = format->fourcc;
  pix->width = static_cast<std::uint32_t>(best->width);
  pix->height = static_cast<std::uint32_t>(best->height);
  pix->field = V4L2_FIELD_NONE;
  pix->bytesperline = pix->pixelformat == V4L2_PIX_FMT_YUYV ? pix->width * 2
                      : pix->pixelformat == V4L2_PIX_FMT_MJPEG ? 0
                                                               : pix->width;
  pix->sizeimage = static_cast<std::uint32_t>(SizeImage(*pix));
  pix->colorspace = V4L2_COLORSPACE_SRGB;
}

int FakeV4l2::Open(const std::string& path, int /*flags*/) {
  if (!plugged_ || path != node_) return Fail(ENOENT);
  const int fd = next_fd_++;
  fds_.insert(fd);
  return fd;
}

int FakeV4l2::Close(int fd) {
  if (dead_fds_.erase(fd) != 0) return 0;
  if (fds_.erase(fd) == 0) return Fail(EBADF);
  if (fd == streaming_fd_) {  // closing the streaming fd stops streaming and frees buffers
    streaming_ = false;
    streaming_fd_ = -1;
    buffers_.clear();
    queued_order_.clear();
    done_order_.clear();
  }
  return 0;
}

int FakeV4l2::control_value(const std::string& name) const {
  for (const FakeControl& c : config_.controls) {
    if (c.name == name) return c.value;
  }
  return -1;
}

int FakeV4l2::Ioctl(int fd, unsigned long request, void* argument) {
  if (dead_fds_.count(fd) != 0) return Fail(ENODEV);
  if (fds_.count(fd) == 0) return Fail(EBADF);
  switch (request) {
    case VIDIOC_QUERYCAP: {
      auto* cap = static_cast<v4l2_capability*>(argument);
      std::memset(cap, 0, sizeof(*cap));
      std::strncpy(reinterpret_cast<char*>(cap->driver), config_.driver.c_str(), sizeof(cap->driver) - 1);
      std::strncpy(reinterpret_cast<char*>(cap->card), config_.card.c_str(), sizeof(cap->card) - 1);
      std::strncpy(reinterpret_cast<char*>(cap->bus_info), config_.bus.c_str(), sizeof(cap->bus_info) - 1);
      cap->version = 0x060100;
      cap->device_caps = config_.device_caps;
      cap->capabilities = config_.device_caps | V4L2_CAP_DEVICE_CAPS;
      return 0;
    }
    case VIDIOC_ENUM_FMT: {
      auto* desc = static_cast<v4l2_fmtdesc*>(argument);
      if (desc->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return Fail(EINVAL);
      if ((config_.device_caps & V4L2_CAP_VIDEO_CAPTURE) == 0) return Fail(EINVAL);
      if (desc->index >= config_.formats.size()) return Fail(EINVAL);
      const FakeFormat& f = config_.formats[desc->index];
      desc->pixelformat = f.fourcc;
      desc->flags = f.fourcc == V4L2_PIX_FMT_MJPEG || f.fourcc == V4L2_PIX_FMT_H264 ? V4L2_FMT_FLAG_COMPRESSED : 0;
      std::strncpy(reinterpret_cast<char*>(desc->description), f.description.c_str(), sizeof(desc->description) - 1);
      return 0;
    }
    case VIDIOC_ENUM_FRAMESIZES: {
      auto* size = static_cast<v4l2_frmsizeenum*>(argument);
      for (const FakeFormat& f : config_.formats) {
        if (f.fourcc != size->pixel_format) continue;
        if (size->index >= f.sizes.size()) return Fail(EINVAL);
        size->type = V4L2_FRMSIZE_TYPE_DISCRETE;
        size->discrete.width = static_cast<std::uint32_t>(f.sizes[size->index].width);
        size->discrete.height = static_cast<std::uint32_t>(f.sizes[size->index].height);
        return 0;
      }
      return Fail(EINVAL);
    }
    case VIDIOC_ENUM_FRAMEINTERVALS: {
      auto* interval = static_cast<v4l2_frmivalenum*>(argument);
      for (const FakeFormat& f : config_.formats) {
        if (f.fourcc != interval->pixel_format) continue;
        for (const FakeSize& s : f.sizes) {
          if (s.width != static_cast<int>(interval->width) || s.height != static_cast<int>(interval->height)) continue;
          if (interval->index >= s.fps.size()) return Fail(EINVAL);
          interval->type = V4L2_FRMIVAL_TYPE_DISCRETE;
          interval->discrete.numerator = 1000;
          interval->discrete.denominator = static_cast<std::uint32_t>(std::lround(s.fps[interval->index] * 1000));
          return 0;
        }
      }
      return Fail(EINVAL);
    }
    case VIDIOC_G_FMT: {
      auto* format = static_cast<v4l2_format*>(argument);
      if (format->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return Fail(EINVAL);
      format->fmt.pix = format_;
      return 0;
    }
    case VIDIOC_TRY_FMT:
    case VIDIOC_S_FMT: {
      auto* format = static_cast<v4l2_format*>(argument);
      if (format->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return Fail(EINVAL);
      if (request == VIDIOC_S_FMT && (streaming_ || !buffers_.empty())) return Fail(EBUSY);
      ApplyFormat(&format->fmt.pix);
      if (request == VIDIOC_S_FMT) format_ = format->fmt.pix;
      return 0;
    }
    case VIDIOC_G_PARM:
    case VIDIOC_S_PARM: {
      auto* parm = static_cast<v4l2_streamparm*>(argument);
      if (parm->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return Fail(EINVAL);
      if (request == VIDIOC_S_PARM) {
        if (streaming_) return Fail(EBUSY);
        const auto& tpf = parm->parm.capture.timeperframe;
        if (tpf.numerator > 0 && tpf.denominator > 0) {
          const double wanted = static_cast<double>(tpf.denominator) / tpf.numerator;
          // Nearest offered rate at the current size.
          for (const FakeFormat& f : config_.formats) {
            if (f.fourcc != format_.pixelformat) continue;
            for (const FakeSize& s : f.sizes) {
              if (s.width != static_cast<int>(format_.width) || s.height != static_cast<int>(format_.height)) continue;
              fps_ = *std::min_element(s.fps.begin(), s.fps.end(), [&](double a, double b) {
                return std::abs(a - wanted) < std::abs(b - wanted);
              });
            }
          }
        }
      }
      parm->parm.capture.capability = V4L2_CAP_TIMEPERFRAME;
      parm->parm.capture.timeperframe.numerator = 1000;
      parm->parm.capture.timeperframe.denominator = static_cast<std::uint32_t>(std::lround(fps_ * 1000));
      return 0;
    }
    case VIDIOC_REQBUFS: {
      auto* req = static_cast<v4l2_requestbuffers*>(argument);
      if (req->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || req->memory != V4L2_MEMORY_MMAP) return Fail(EINVAL);
      if (streaming_) return Fail(EBUSY);
      if (req->count == 0) {
        if (!mapped_.empty()) return Fail(EBUSY);  // buffers still mapped
        buffers_.clear();
        queued_order_.clear();
        done_order_.clear();
        return 0;
      }
      if (!buffers_.empty()) return Fail(EBUSY);
      req->count = std::clamp<std::uint32_t>(req->count, 2, 32);
      buffers_.assign(req->count, Buffer{});
      for (Buffer& b : buffers_) b.memory.assign(format_.sizeimage, 0);
      streaming_fd_ = fd;
      return 0;
    }
    case VIDIOC_QUERYBUF: {
      auto* buffer = static_cast<v4l2_buffer*>(argument);
      if (buffer->index >= buffers_.size()) return Fail(EINVAL);
      buffer->length = static_cast<std::uint32_t>(buffers_[buffer->index].memory.size());
      buffer->m.offset = buffer->index * 0x100000u;
      buffer->flags = 0;
      return 0;
    }
    case VIDIOC_QBUF: {
      auto* buffer = static_cast<v4l2_buffer*>(argument);
      if (buffer->index >= buffers_.size()) return Fail(EINVAL);
      Buffer& b = buffers_[buffer->index];
      if (b.queued || b.done) return Fail(EINVAL);  // the driver owns it already
      b.queued = true;
      queued_order_.push_back(buffer->index);
      return 0;
    }
    case VIDIOC_DQBUF: {
      auto* buffer = static_cast<v4l2_buffer*>(argument);
      if (!streaming_) return Fail(EINVAL);
      if (eagain_ > 0) {
        --eagain_;
        return Fail(EAGAIN);
      }
      if (done_order_.empty()) return Fail(EAGAIN);  // non-blocking fd
      const std::uint32_t index = done_order_.front();
      done_order_.pop_front();
      Buffer& b = buffers_[index];
      b.done = false;
      buffer->index = index;
      buffer->bytesused = b.bytesused;
      buffer->sequence = b.sequence;
      buffer->timestamp = b.timestamp;
      buffer->flags = b.flags | V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
      buffer->field = V4L2_FIELD_NONE;
      buffer->length = static_cast<std::uint32_t>(b.memory.size());
      return 0;
    }
    case VIDIOC_STREAMON: {
      if (buffers_.empty()) return Fail(EINVAL);
      streaming_ = true;
      streaming_fd_ = fd;
      return 0;
    }
    case VIDIOC_STREAMOFF: {
      streaming_ = false;
      // All buffers return to the application, dequeued.
      for (Buffer& b : buffers_) b.queued = b.done = false;
      queued_order_.clear();
      done_order_.clear();
      return 0;
    }
    case VIDIOC_QUERYCTRL: {
      auto* query = static_cast<v4l2_queryctrl*>(argument);
      const bool next = (query->id & V4L2_CTRL_FLAG_NEXT_CTRL) != 0;
      const std::uint32_t id = query->id & ~V4L2_CTRL_FLAG_NEXT_CTRL;
      const FakeControl* found = nullptr;
      for (const FakeControl& c : config_.controls) {
        if ((next && c.id > id && (!found || c.id < found->id)) || (!next && c.id == id)) found = &c;
      }
      if (!found) return Fail(EINVAL);
      std::memset(query, 0, sizeof(*query));
      query->id = found->id;
      query->type = V4L2_CTRL_TYPE_INTEGER;
      std::strncpy(reinterpret_cast<char*>(query->name), found->name.c_str(), sizeof(query->name) - 1);
      query->minimum = found->minimum;
      query->maximum = found->maximum;
      query->step = found->step;
      query->default_value = found->default_value;
      return 0;
    }
    case VIDIOC_G_CTRL:
    case VIDIOC_S_CTRL: {
      auto* control = static_cast<v4l2_control*>(argument);
      for (FakeControl& c : config_.controls) {
        if (c.id != control->id) continue;
        if (request == VIDIOC_G_CTRL) {
          control->value = c.value;
        } else {
          if (control->value < c.minimum || control->value > c.maximum) return Fail(ERANGE);
          c.value = control->value;
        }
        return 0;
      }
      return Fail(EINVAL);
    }
    default:
      return Fail(ENOTTY);
  }
}

void* FakeV4l2::Mmap(std::size_t length, int /*protection*/, int /*flags*/, int fd, off_t offset) {
  if (dead_fds_.count(fd) != 0) {
    errno = ENODEV;
    return MAP_FAILED;
  }
  const auto index = static_cast<std::size_t>(offset / 0x100000);
  if (fds_.count(fd) == 0 || index >= buffers_.size() || offset % 0x100000 != 0 ||
      length != buffers_[index].memory.size()) {
    errno = EINVAL;
    return MAP_FAILED;
  }
  void* address = buffers_[index].memory.data();
  mapped_.insert(address);
  return address;
}

int FakeV4l2::Munmap(void* address, std::size_t /*length*/) {
  // The kernel keeps the memory alive until unmapped, even after an unplug; so do we (the
  // addresses stay valid because unplugged buffers are kept until REQBUFS 0 or close).
  if (mapped_.erase(address) == 0) return Fail(EINVAL);
  return 0;
}

std::vector<std::uint8_t> FakeV4l2::MakePayload(std::size_t index) const {
  const int w = static_cast<int>(format_.width);
  const int h = static_cast<int>(format_.height);
  const cv::Mat grey = Pattern(w, h, index);
  std::vector<std::uint8_t> out;
  switch (format_.pixelformat) {
    case V4L2_PIX_FMT_MJPEG: {
      cv::imencode(".jpg", grey, out, {cv::IMWRITE_JPEG_QUALITY, 90});
      break;
    }
    case V4L2_PIX_FMT_YUYV: {
      out.resize(std::size_t(w) * h * 2);
      for (int y = 0; y < h; ++y) {
        for (int x = 0; x < w; ++x) {
          out[(std::size_t(y) * w + x) * 2] = grey.at<std::uint8_t>(y, x);
          out[(std::size_t(y) * w + x) * 2 + 1] = 128;
        }
      }
      break;
    }
    case V4L2_PIX_FMT_NV12: {
      out.assign(std::size_t(w) * h * 3 / 2, 128);
      std::memcpy(out.data(), grey.data, std::size_t(w) * h);
      break;
    }
    default:
      out.assign(grey.data, grey.data + std::size_t(w) * h);
  }
  return out;
}

void FakeV4l2::Produce(int count) {
  for (int n = 0; n < count; ++n) {
    const std::size_t index = produced_++;
    FrameScript script;
    if (auto it = scripts_.find(index); it != scripts_.end()) script = it->second;
    sequence_ += script.sequence_gap;
    const std::uint32_t sequence = sequence_++;
    if (queued_order_.empty()) {  // no buffer to fill: the kernel drops the frame
      ++kernel_dropped_;
      continue;
    }
    const std::uint32_t slot = queued_order_.front();
    queued_order_.pop_front();
    Buffer& b = buffers_[slot];
    std::vector<std::uint8_t> payload = MakePayload(index);
    if (script.garbage && payload.size() > 64) {
      for (std::size_t i = payload.size() / 3; i < payload.size() / 3 + 48; ++i) payload[i] = static_cast<std::uint8_t>(i * 37);
    }
    if (script.truncate_to > 0 && script.truncate_to < payload.size()) payload.resize(script.truncate_to);
    const std::size_t used = std::min(payload.size(), b.memory.size());
    std::memcpy(b.memory.data(), payload.data(), used);
    b.bytesused = static_cast<std::uint32_t>(used);
    b.sequence = sequence;
    b.flags = script.error_flag ? V4L2_BUF_FLAG_ERROR : 0;
    const double t = 1000.0 + sequence / fps_;
    b.timestamp.tv_sec = static_cast<time_t>(t);
    b.timestamp.tv_usec = static_cast<suseconds_t>(std::lround((t - std::floor(t)) * 1e6));
    b.queued = false;
    b.done = true;
    done_order_.push_back(slot);
  }
}

int FakeV4l2::Poll(pollfd* fds, nfds_t count, int timeout_ms) {
  int ready = 0;
  for (nfds_t i = 0; i < count; ++i) {
    fds[i].revents = 0;
    if (dead_fds_.count(fds[i].fd) != 0) {
      fds[i].revents = POLLERR | POLLHUP;
      ++ready;
      continue;
    }
    if (fds_.count(fds[i].fd) == 0) {
      fds[i].revents = POLLNVAL;
      ++ready;
      continue;
    }
    if (!streaming_ || fds[i].fd != streaming_fd_) continue;
    if (done_order_.empty() && !silent_ && timeout_ms != 0) Produce(1);
    if (!done_order_.empty()) {
      fds[i].revents = POLLIN | POLLRDNORM;
      ++ready;
    } else if (eagain_ > 0) {
      fds[i].revents = POLLIN;  // spurious: DQBUF will say EAGAIN
      ++ready;
    }
  }
  if (ready == 0 && timeout_ms > 0) std::this_thread::sleep_for(std::chrono::milliseconds(timeout_ms));
  return ready;
}

std::vector<std::string> FakeV4l2::ListDeviceNodes() {
  if (!plugged_) return {};
  return {node_};
}

std::string FakeV4l2::ResolvePath(const std::string& path) {
  if (!plugged_) return {};
  if (path == node_) return node_;
  if (!stable_link_.empty() && path == stable_link_) return node_;
  return {};
}

void FakeV4l2::Unplug() {
  plugged_ = false;
  streaming_ = false;
  // Open descriptors stay allocated but every call on them now fails with ENODEV.
  for (int fd : fds_) dead_fds_.insert(fd);
  fds_.clear();
  streaming_fd_ = -1;
  queued_order_.clear();
  done_order_.clear();
}

void FakeV4l2::Replug(const std::string& node) {
  if (!node.empty()) node_ = node;
  plugged_ = true;
  sequence_ = 0;
  if (mapped_.empty()) buffers_.clear();
}

}  // namespace parasight::testing
