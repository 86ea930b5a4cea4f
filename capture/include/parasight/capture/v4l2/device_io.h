#pragma once
// The system calls the V4L2 backend makes, behind one small interface so that tests can drive the
// backend with a scripted fake that behaves like the kernel (tests/capture/fake_v4l2.h) and the
// real device code is the same code either way.

#include <poll.h>
#include <sys/types.h>

#include <cstddef>
#include <memory>
#include <string>
#include <vector>

namespace parasight::capture::v4l2 {

class DeviceIo {
 public:
  virtual ~DeviceIo() = default;
  // Each call has the semantics of the POSIX call of the same name: -1 (or MAP_FAILED) with errno set.
  virtual int Open(const std::string& path, int flags) = 0;
  virtual int Close(int fd) = 0;
  virtual int Ioctl(int fd, unsigned long request, void* argument) = 0;
  virtual void* Mmap(std::size_t length, int protection, int flags, int fd, off_t offset) = 0;
  virtual int Munmap(void* address, std::size_t length) = 0;
  virtual int Poll(pollfd* fds, nfds_t count, int timeout_ms) = 0;
  // The device nodes to scan for cameras (e.g. /dev/video*), sorted.
  virtual std::vector<std::string> ListDeviceNodes() = 0;
  // What a path such as /dev/v4l/by-id/usb-...-video-index0 currently points at; the path itself
  // when it is not a link, empty when it does not exist.
  virtual std::string ResolvePath(const std::string& path) = 0;
};

// The real kernel interface (open/ioctl/mmap/poll on /dev/video*), retrying EINTR.
std::shared_ptr<DeviceIo> SystemDeviceIo();

}  // namespace parasight::capture::v4l2
