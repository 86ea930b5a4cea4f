#include "parasight/capture/recording.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <ctime>
#include <sstream>

namespace parasight::capture {
namespace {

constexpr std::uint32_t kFrameMagic = 0x52465350;  // "PSFR" little-endian

void Put32(std::uint8_t* out, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) out[i] = static_cast<std::uint8_t>(v >> (8 * i));
}
void Put64(std::uint8_t* out, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) out[i] = static_cast<std::uint8_t>(v >> (8 * i));
}
std::uint32_t Get32(const std::uint8_t* in) {
  std::uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v |= static_cast<std::uint32_t>(in[i]) << (8 * i);
  return v;
}
std::uint64_t Get64(const std::uint8_t* in) {
  std::uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= static_cast<std::uint64_t>(in[i]) << (8 * i);
  return v;
}

const std::array<std::uint32_t, 256>& CrcTable() {
  static const std::array<std::uint32_t, 256> table = [] {
    std::array<std::uint32_t, 256> t{};
    for (std::uint32_t i = 0; i < 256; ++i) {
      std::uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  return table;
}

Status WriteAll(int fd, iovec* parts, int count, const std::string& path) {
  while (count > 0) {
    const ssize_t written = ::writev(fd, parts, count);
    if (written < 0) {
      if (errno == EINTR) continue;
      const int error = errno;
      return Status(StatusCode::kUnavailable,
                    "writing " + path + ": " + ErrnoMessage(error) +
                        (error == ENOSPC ? " (disk full; the recording so far stays readable)" : ""));
    }
    auto left = static_cast<std::size_t>(written);
    while (count > 0 && left >= parts->iov_len) {
      left -= parts->iov_len;
      ++parts;
      --count;
    }
    if (count > 0) {
      parts->iov_base = static_cast<std::uint8_t*>(parts->iov_base) + left;
      parts->iov_len -= left;
    }
  }
  return Status::Ok();
}

}  // namespace

std::uint32_t Crc32(std::span<const std::uint8_t> data, std::uint32_t crc) {
  const auto& table = CrcTable();
  crc = ~crc;
  for (std::uint8_t byte : data) crc = table[(crc ^ byte) & 0xff] ^ (crc >> 8);
  return ~crc;
}

bool LooksLikeRecording(const std::string& path) {
  std::FILE* file = std::fopen(path.c_str(), "rb");
  if (file == nullptr) return false;
  char magic[8];
  const bool match = std::fread(magic, 1, 8, file) == 8 && std::memcmp(magic, kRecordingMagic, 8) == 0;
  std::fclose(file);
  return match;
}

RecordingWriter::~RecordingWriter() {
  if (fd_ >= 0) (void)Close();
}

Expected<std::unique_ptr<RecordingWriter>> RecordingWriter::Create(const std::string& path,
                                                                   const SourceInfo& info) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return Status(StatusCode::kUnavailable, "cannot create " + path + ": " + ErrnoMessage(errno));
  std::ostringstream metadata;
  const std::time_t now = std::time(nullptr);
  char created[32];
  std::strftime(created, sizeof(created), "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  metadata << "uri=" << info.uri << "\nbackend=" << info.backend << "\nname=" << info.name
           << "\nformat=" << PixelFormatName(info.format) << "\nwidth=" << info.width
           << "\nheight=" << info.height << "\nframe_rate=" << info.frame_rate
           << "\ncreated=" << created << "\n";
  const std::string text = metadata.str();
  std::uint8_t header[16];
  std::memcpy(header, kRecordingMagic, 8);
  Put32(header + 8, kRecordingVersion);
  Put32(header + 12, static_cast<std::uint32_t>(text.size()));
  iovec parts[2] = {{header, sizeof(header)},
                    {const_cast<char*>(text.data()), text.size()}};
  auto writer = std::unique_ptr<RecordingWriter>(new RecordingWriter(fd, path));
  if (Status s = WriteAll(fd, parts, 2, path); !s.ok()) return s;
  writer->bytes_ = sizeof(header) + text.size();
  return writer;
}

Status RecordingWriter::Append(const Frame& frame) {
  if (fd_ < 0) return FailedPrecondition("recording " + path_ + " is closed");
  PixelFormat format = frame.format;
  std::span<const std::uint8_t> payload;
  std::uint32_t stride = frame.payload_stride;
  std::vector<std::uint8_t> packed;
  if (frame.payload && !frame.payload->empty()) {
    payload = *frame.payload;
  } else {
    if (frame.grey.empty()) return InvalidArgument("frame without an image");
    format = PixelFormat::kGrey;
    stride = 0;
    if (frame.grey.isContinuous()) {
      payload = {frame.grey.ptr<std::uint8_t>(0), frame.grey.total()};
    } else {
      const cv::Mat copy = frame.grey.clone();
      packed.assign(copy.ptr<std::uint8_t>(0), copy.ptr<std::uint8_t>(0) + copy.total());
      payload = packed;
    }
  }
  if (payload.size() > kMaxRecordedPayloadBytes) return InvalidArgument("frame payload too large to record");
  std::uint8_t header[kFrameRecordHeaderBytes];
  Put32(header + 0, kFrameMagic);
  Put32(header + 4, static_cast<std::uint32_t>(payload.size()));
  Put64(header + 8, frame.sequence);
  Put64(header + 16, static_cast<std::uint64_t>(frame.device_time.nanoseconds()));
  Put32(header + 24, static_cast<std::uint32_t>(format));
  Put32(header + 28, static_cast<std::uint32_t>(frame.width));
  Put32(header + 32, static_cast<std::uint32_t>(frame.height));
  Put32(header + 36, stride);
  Put32(header + 40, frame.flags.dropped_before);
  Put32(header + 44, frame.flags.new_segment ? 1u : 0u);
  Put32(header + 48, Crc32(payload));
  iovec parts[2] = {{header, sizeof(header)},
                    {const_cast<std::uint8_t*>(payload.data()), payload.size()}};
  if (Status s = WriteAll(fd_, parts, 2, path_); !s.ok()) {
    // Appending after a partial record would hide everything after it from the reader.
    ::close(fd_);
    fd_ = -1;
    return s;
  }
  ++frames_;
  bytes_ += sizeof(header) + payload.size();
  return Status::Ok();
}

Status RecordingWriter::Close() {
  if (fd_ < 0) return Status::Ok();
  Status result;
  if (::fsync(fd_) != 0) result = Status(StatusCode::kUnavailable, "fsync " + path_ + ": " + ErrnoMessage(errno));
  if (::close(fd_) != 0 && result.ok()) result = Status(StatusCode::kUnavailable, "close " + path_ + ": " + ErrnoMessage(errno));
  fd_ = -1;
  return result;
}

RecordingReader::~RecordingReader() {
  if (file_ != nullptr) std::fclose(file_);
}

Expected<std::unique_ptr<RecordingReader>> RecordingReader::Open(const std::string& path) {
  std::FILE* file = std::fopen(path.c_str(), "rb");
  if (file == nullptr) {
    const int error = errno;
    if (error == ENOENT) return NotFound(path + " does not exist");
    return Status(StatusCode::kUnavailable, "cannot open " + path + ": " + ErrnoMessage(error));
  }
  auto reader = std::unique_ptr<RecordingReader>(new RecordingReader(file));
  std::uint8_t header[16];
  if (std::fread(header, 1, 16, file) != 16 || std::memcmp(header, kRecordingMagic, 8) != 0) {
    return Corrupt(path + " is not a parasight recording (bad magic)");
  }
  const std::uint32_t version = Get32(header + 8);
  if (version != kRecordingVersion) {
    return Unsupported(path + " is recording format version " + std::to_string(version) +
                       "; this build reads version " + std::to_string(kRecordingVersion));
  }
  const std::uint32_t metadata_length = Get32(header + 12);
  if (metadata_length > (1u << 20)) return Corrupt(path + ": implausible header length");
  std::string text(metadata_length, '\0');
  if (std::fread(text.data(), 1, metadata_length, file) != metadata_length) {
    return Corrupt(path + ": header cut short");
  }
  std::istringstream lines(text);
  for (std::string line; std::getline(lines, line);) {
    const auto equals = line.find('=');
    if (equals != std::string::npos) reader->metadata_[line.substr(0, equals)] = line.substr(equals + 1);
  }
  // Index: walk the records, checking each CRC, and stop at the first that is incomplete.
  std::uint64_t offset = 16 + metadata_length;
  struct stat info{};
  fstat(fileno(file), &info);
  const auto file_size = static_cast<std::uint64_t>(info.st_size);
  std::vector<std::uint8_t> payload;
  while (true) {
    std::uint8_t record[kFrameRecordHeaderBytes];
    if (std::fseek(file, static_cast<long>(offset), SEEK_SET) != 0) break;
    const std::size_t got = std::fread(record, 1, sizeof(record), file);
    if (got < sizeof(record)) break;
    if (Get32(record) != kFrameMagic) break;
    const std::uint32_t length = Get32(record + 4);
    if (length > kMaxRecordedPayloadBytes || offset + sizeof(record) + length > file_size) break;
    payload.resize(length);
    if (std::fread(payload.data(), 1, length, file) != length) break;
    if (Crc32(payload) != Get32(record + 48)) {
      // A damaged payload inside an intact record (a bad sector, a flipped bit): skip that frame
      // when the next record starts where this one says it ends; otherwise this is the torn tail.
      const std::uint64_t next = offset + sizeof(record) + length;
      std::uint8_t magic[4];
      const bool next_intact = next == file_size ||
                               (std::fread(magic, 1, 4, file) == 4 && Get32(magic) == kFrameMagic);
      if (!next_intact) break;
      ++reader->damaged_frames_;
      offset = next;
      continue;
    }
    reader->offsets_.push_back(offset);
    offset += sizeof(record) + length;
  }
  reader->truncated_bytes_ = file_size > offset ? file_size - offset : 0;
  return reader;
}

Expected<RecordedFrame> RecordingReader::Read(std::size_t index) {
  if (index >= offsets_.size()) return EndOfStream("recording has " + std::to_string(offsets_.size()) + " frames");
  std::uint8_t record[kFrameRecordHeaderBytes];
  if (std::fseek(file_, static_cast<long>(offsets_[index]), SEEK_SET) != 0 ||
      std::fread(record, 1, sizeof(record), file_) != sizeof(record)) {
    return Corrupt("recording changed while being read");
  }
  RecordedFrame frame;
  const std::uint32_t length = Get32(record + 4);
  frame.sequence = Get64(record + 8);
  frame.device_time = DeviceTime::FromNanoseconds(static_cast<std::int64_t>(Get64(record + 16)));
  const std::uint32_t format = Get32(record + 24);
  if (format > static_cast<std::uint32_t>(PixelFormat::kRgb24)) return Corrupt("unknown pixel format in recording");
  frame.format = static_cast<PixelFormat>(format);
  frame.width = static_cast<int>(Get32(record + 28));
  frame.height = static_cast<int>(Get32(record + 32));
  frame.stride = Get32(record + 36);
  frame.dropped_before = Get32(record + 40);
  frame.new_segment = (Get32(record + 44) & 1u) != 0;
  auto payload = std::make_shared<std::vector<std::uint8_t>>(length);
  if (std::fread(payload->data(), 1, length, file_) != length) return Corrupt("recording changed while being read");
  frame.payload = std::move(payload);
  return frame;
}

}  // namespace parasight::capture
