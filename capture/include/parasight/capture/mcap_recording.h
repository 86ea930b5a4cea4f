#pragma once
// parasight recordings in MCAP (`parasight record --format mcap`): the same frames as a .psrec file,
// bit-identical on replay, in a container robotics tools open. The file holds
//   - a metadata record "parasight.recording" describing the source (uri, backend, name, format,
//     width, height, frame_rate, created), as the .psrec header does;
//   - channel "/parasight/frames" (schema parasight.capture.v1.RecordedFrame): every frame as
//     captured, with its sequence number and device timestamp (the message's log time);
//   - the same frame for viewers, frame id "camera": on "/camera/image/compressed" as
//     foxglove.CompressedImage for MJPEG payloads (the JPEG as captured), on "/camera/image" as
//     foxglove.RawImage otherwise (mono8, yuyv, bgr8, rgb8; NV12 as its mono8 luma plane).
// A file cut short (no summary or footer) is read up to its last whole message.

#include <memory>
#include <optional>
#include <string>

#include "parasight/capture/frame_source.h"
#include "parasight/capture/mcap.h"
#include "parasight/capture/recording.h"

namespace parasight::capture {

inline constexpr char kMcapFramesTopic[] = "/parasight/frames";
inline constexpr char kMcapImageTopic[] = "/camera/image";
inline constexpr char kMcapCompressedImageTopic[] = "/camera/image/compressed";
inline constexpr char kMcapRecordingMetadata[] = "parasight.recording";

class McapRecordingWriter {
 public:
  static Expected<std::unique_ptr<McapRecordingWriter>> Create(const std::string& path, const SourceInfo& info);
  // Appends one frame: its payload when it has one, else its grey image as GREY (as .psrec does).
  Status Append(const Frame& frame);
  Status Close();
  std::uint64_t frames_written() const { return frames_; }

 private:
  explicit McapRecordingWriter(std::unique_ptr<McapWriter> writer) : writer_(std::move(writer)) {}
  std::unique_ptr<McapWriter> writer_;
  std::uint16_t frames_channel_ = 0;
  std::optional<std::uint16_t> compressed_channel_, raw_channel_;  // made at the first image of each kind
  std::uint64_t frames_ = 0;
};

class McapRecordingReader final : public RecordedFrameReader {
 public:
  // kCorrupt when the file is not MCAP or has no "/parasight/frames" channel of RecordedFrame.
  static Expected<std::unique_ptr<McapRecordingReader>> Open(const std::string& path);
  const std::map<std::string, std::string>& metadata() const override { return metadata_; }
  std::size_t frame_count() const override { return count_; }
  std::uint64_t truncated_bytes() const override { return reader_->truncated_bytes(); }
  std::uint64_t damaged_frames() const override { return 0; }
  Expected<RecordedFrame> Read(std::size_t index) override;

 private:
  explicit McapRecordingReader(std::unique_ptr<McapReader> reader) : reader_(std::move(reader)) {}
  std::unique_ptr<McapReader> reader_;
  std::map<std::string, std::string> metadata_;
  std::size_t count_ = 0;
};

}  // namespace parasight::capture
