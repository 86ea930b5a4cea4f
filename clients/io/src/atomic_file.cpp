#include "parasight/io/atomic_file.h"

#include <fstream>
#include <sstream>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <system_error>

namespace parasight::io {
namespace {

Status ErrnoStatus(const std::string& what, int error) {
  return Status(error == ENOENT ? StatusCode::kNotFound : StatusCode::kUnavailable, what + ": " + ErrnoMessage(error));
}

}  // namespace

unsigned CurrentUmask() {
  // umask(2) can only be read by setting it, which races with other threads creating files.
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("Umask:", 0) == 0) return static_cast<unsigned>(std::stoul(line.substr(6), nullptr, 8));
  }
  return 022;
}

Status WriteFileAtomically(const std::string& path, std::string_view content, unsigned permissions) {
  const std::filesystem::path target(path);
  const std::filesystem::path dir = target.has_parent_path() ? target.parent_path() : ".";
  std::string tmp = (dir / ("." + target.filename().string() + ".tmpXXXXXX")).string();
  const int fd = ::mkstemp(tmp.data());
  if (fd < 0) return ErrnoStatus("cannot create a temporary file in " + dir.string(), errno);
  const char* data = content.data();
  std::size_t left = content.size();
  while (left > 0) {
    const ssize_t n = ::write(fd, data, left);
    if (n < 0) {
      if (errno == EINTR) continue;
      const int error = errno;
      ::close(fd);
      ::unlink(tmp.c_str());
      return ErrnoStatus("cannot write " + path, error);
    }
    data += n;
    left -= static_cast<std::size_t>(n);
  }
  // mkstemp makes 0600 files whatever the umask; give the file what open(2) would have.
  ::fchmod(fd, static_cast<mode_t>(permissions & 0777 & ~CurrentUmask()));
  if (::fsync(fd) != 0) {
    const int error = errno;
    ::close(fd);
    ::unlink(tmp.c_str());
    return ErrnoStatus("cannot fsync " + path, error);
  }
  ::close(fd);
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const int error = errno;
    ::unlink(tmp.c_str());
    return ErrnoStatus("cannot rename into " + path, error);
  }
  // The rename is durable only once the directory entry is.
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
  return Status::Ok();
}

Status EnsureDirectory(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::exists(path, ec)) {
    if (!std::filesystem::is_directory(path, ec)) {
      return InvalidArgument(path + " exists and is not a directory");
    }
    return Status::Ok();
  }
  std::filesystem::create_directories(path, ec);
  if (ec) return Status(StatusCode::kUnavailable, "cannot create directory " + path + ": " + ec.message());
  return Status::Ok();
}

Expected<std::string> ReadWholeFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot read " + path);
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) return Internal("error reading " + path);
  return text.str();
}

}  // namespace parasight::io
