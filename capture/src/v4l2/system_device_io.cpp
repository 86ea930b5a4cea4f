#include <fcntl.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <filesystem>
#include <system_error>

#include "parasight/capture/v4l2/device_io.h"

namespace parasight::capture::v4l2 {
namespace {

class SystemIo final : public DeviceIo {
 public:
  int Open(const std::string& path, int flags) override { return ::open(path.c_str(), flags); }
  int Close(int fd) override { return ::close(fd); }
  int Ioctl(int fd, unsigned long request, void* argument) override {
    int result;
    do {
      result = ::ioctl(fd, request, argument);
    } while (result == -1 && errno == EINTR);
    return result;
  }
  void* Mmap(std::size_t length, int protection, int flags, int fd, off_t offset) override {
    return ::mmap(nullptr, length, protection, flags, fd, offset);
  }
  int Munmap(void* address, std::size_t length) override { return ::munmap(address, length); }
  int Poll(pollfd* fds, nfds_t count, int timeout_ms) override {
    return ::poll(fds, count, timeout_ms);  // EINTR is handled by the caller's deadline loop
  }
  std::vector<std::string> ListDeviceNodes() override {
    std::vector<std::string> nodes;
    std::error_code error;
    for (const auto& entry : std::filesystem::directory_iterator("/dev", error)) {
      const std::string name = entry.path().filename().string();
      if (name.rfind("video", 0) == 0 && name.size() > 5) nodes.push_back(entry.path().string());
    }
    // Natural order: video2 before video10.
    std::sort(nodes.begin(), nodes.end(), [](const std::string& a, const std::string& b) {
      return a.size() != b.size() ? a.size() < b.size() : a < b;
    });
    return nodes;
  }
  std::string ResolvePath(const std::string& path) override {
    std::error_code error;
    const std::filesystem::path resolved = std::filesystem::canonical(path, error);
    return error ? std::string() : resolved.string();
  }
};

}  // namespace

std::shared_ptr<DeviceIo> SystemDeviceIo() { return std::make_shared<SystemIo>(); }

}  // namespace parasight::capture::v4l2
