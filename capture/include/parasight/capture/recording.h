#pragma once
// parasight recordings (`.psrec`): every frame as the source delivered it, MJPEG kept as captured,
// with its original timestamp, so that a replay is bit-identical. The layout is documented in
// docs/recording-format.md; version 1 is described here too:
//
//   file   = file_header frame_record*
//   file_header (little-endian): "PSREC\0\r\n" (8 bytes), u32 version = 1, u32 metadata_length,
//            metadata_length bytes of UTF-8 "key=value\n" lines (uri, backend, name, format,
//            width, height, frame_rate, created)
//   frame_record: u32 magic "PSFR", u32 payload_length, u64 sequence, i64 device_time_ns,
//            u32 format (PixelFormat), u32 width, u32 height, u32 stride, u32 dropped_before,
//            u32 flags (bit 0 new_segment), u32 crc32 (IEEE, of the payload), then the payload.
//
// Each record is written with one write(2) call, so a crash or a full disk leaves at most one
// partial record at the end; the reader stops at the last record whose length and CRC check out.
// A record whose payload fails its CRC but is followed by an intact record is skipped (counted).

#include <cstdint>
#include <cstdio>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "parasight/capture/frame.h"
#include "parasight/capture/frame_source.h"
#include "parasight/common/status.h"

namespace parasight::capture {

inline constexpr char kRecordingMagic[8] = {'P', 'S', 'R', 'E', 'C', '\0', '\r', '\n'};
inline constexpr std::uint32_t kRecordingVersion = 1;
inline constexpr std::size_t kFrameRecordHeaderBytes = 52;
// Larger payloads are treated as damage, not allocated (a 4K BGR frame is 25 MB).
inline constexpr std::uint32_t kMaxRecordedPayloadBytes = 64u << 20;

std::uint32_t Crc32(std::span<const std::uint8_t> data, std::uint32_t crc = 0);

// True when the file starts with the recording magic.
bool LooksLikeRecording(const std::string& path);

class RecordingWriter {
 public:
  ~RecordingWriter();
  RecordingWriter(const RecordingWriter&) = delete;
  RecordingWriter& operator=(const RecordingWriter&) = delete;

  // Creates (truncates) `path` and writes the header describing `info`.
  static Expected<std::unique_ptr<RecordingWriter>> Create(const std::string& path,
                                                           const SourceInfo& info);
  // Appends one frame: its payload when it has one, else its grey image as GREY.
  Status Append(const Frame& frame);
  // fsyncs and closes; also done by the destructor (without reporting errors).
  Status Close();

  std::uint64_t frames_written() const { return frames_; }
  std::uint64_t bytes_written() const { return bytes_; }

 private:
  RecordingWriter(int fd, std::string path) : fd_(fd), path_(std::move(path)) {}
  int fd_ = -1;
  std::string path_;
  std::uint64_t frames_ = 0;
  std::uint64_t bytes_ = 0;
};

struct RecordedFrame {
  std::uint64_t sequence = 0;
  DeviceTime device_time;
  PixelFormat format = PixelFormat::kUnknown;
  int width = 0;
  int height = 0;
  std::uint32_t stride = 0;
  std::uint32_t dropped_before = 0;
  bool new_segment = false;
  std::shared_ptr<const std::vector<std::uint8_t>> payload;
};

// What a replay reads a recording through: a .psrec file (RecordingReader) or an MCAP recording
// (McapRecordingReader, mcap_recording.h).
class RecordedFrameReader {
 public:
  virtual ~RecordedFrameReader() = default;
  // The recording's description of its source: uri, backend, name, format, width, height,
  // frame_rate, created.
  virtual const std::map<std::string, std::string>& metadata() const = 0;
  virtual std::size_t frame_count() const = 0;
  virtual std::uint64_t truncated_bytes() const = 0;
  virtual std::uint64_t damaged_frames() const = 0;
  virtual Expected<RecordedFrame> Read(std::size_t index) = 0;
};

class RecordingReader final : public RecordedFrameReader {
 public:
  ~RecordingReader() override;
  RecordingReader(const RecordingReader&) = delete;
  RecordingReader& operator=(const RecordingReader&) = delete;

  // Opens and indexes the file (one pass over the record headers and CRCs). kCorrupt when the
  // header is damaged; a damaged tail is not an error (see truncated()).
  static Expected<std::unique_ptr<RecordingReader>> Open(const std::string& path);

  const std::map<std::string, std::string>& metadata() const override { return metadata_; }
  std::size_t frame_count() const override { return offsets_.size(); }
  // Bytes after the last complete record (a write cut short); 0 for a clean file.
  std::uint64_t truncated_bytes() const override { return truncated_bytes_; }
  // Whole records whose payload failed its CRC; they are left out of the index.
  std::uint64_t damaged_frames() const override { return damaged_frames_; }
  Expected<RecordedFrame> Read(std::size_t index) override;

 private:
  explicit RecordingReader(std::FILE* file) : file_(file) {}
  std::FILE* file_ = nullptr;
  std::map<std::string, std::string> metadata_;
  std::vector<std::uint64_t> offsets_;
  std::uint64_t truncated_bytes_ = 0;
  std::uint64_t damaged_frames_ = 0;
};

}  // namespace parasight::capture
