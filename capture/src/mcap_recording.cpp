#include "parasight/capture/mcap_recording.h"

#include <ctime>
#include <sstream>

#include "foxglove/CompressedImage.pb.h"
#include "foxglove/RawImage.pb.h"
#include "parasight/capture/recorded_frame.pb.h"

namespace parasight::capture {
namespace {

// Foxglove's RawImage encoding of a raw payload, or empty when it has none.
const char* RawImageEncoding(PixelFormat format) {
  switch (format) {
    case PixelFormat::kGrey: return "mono8";
    case PixelFormat::kYuyv: return "yuyv";
    case PixelFormat::kBgr24: return "bgr8";
    case PixelFormat::kRgb24: return "rgb8";
    case PixelFormat::kNv12: return "mono8";  // its luma plane, the first height rows
    default: return "";
  }
}

std::uint32_t BytesPerPixel(PixelFormat format) {
  switch (format) {
    case PixelFormat::kYuyv: return 2;
    case PixelFormat::kBgr24:
    case PixelFormat::kRgb24: return 3;
    default: return 1;
  }
}

}  // namespace

Expected<std::unique_ptr<McapRecordingWriter>> McapRecordingWriter::Create(const std::string& path, const SourceInfo& info) {
  Expected<std::unique_ptr<McapWriter>> writer = McapWriter::Create(path, "", "parasight");
  if (!writer.ok()) return writer.status();
  std::unique_ptr<McapRecordingWriter> out(new McapRecordingWriter(std::move(*writer)));
  const std::time_t now = std::time(nullptr);
  char created[32];
  std::strftime(created, sizeof(created), "%Y-%m-%dT%H:%M:%SZ", std::gmtime(&now));
  std::ostringstream rate;
  rate << info.frame_rate;
  if (Status s = out->writer_->WriteMetadata(kMcapRecordingMetadata, {{"uri", info.uri},
                                                                       {"backend", info.backend},
                                                                       {"name", info.name},
                                                                       {"format", PixelFormatName(info.format)},
                                                                       {"width", std::to_string(info.width)},
                                                                       {"height", std::to_string(info.height)},
                                                                       {"frame_rate", rate.str()},
                                                                       {"created", created}});
      !s.ok()) {
    return s;
  }
  out->frames_channel_ = out->writer_->AddProtobufChannel(kMcapFramesTopic, v1::RecordedFrame::descriptor());
  return out;
}

Status McapRecordingWriter::Append(const Frame& frame) {
  if (!writer_) return FailedPrecondition("the MCAP recording is closed");
  v1::RecordedFrame record;
  PixelFormat format = frame.format;
  std::uint32_t stride = frame.payload_stride;
  if (frame.payload && !frame.payload->empty()) {
    record.set_payload(frame.payload->data(), frame.payload->size());
  } else {
    if (frame.grey.empty()) return InvalidArgument("frame without an image");
    format = PixelFormat::kGrey;
    stride = 0;
    const cv::Mat grey = frame.grey.isContinuous() ? frame.grey : frame.grey.clone();
    record.set_payload(grey.ptr<char>(0), grey.total());
  }
  if (record.payload().size() > kMaxRecordedPayloadBytes) return InvalidArgument("frame payload too large to record");
  record.set_sequence(frame.sequence);
  record.set_device_time_ns(frame.device_time.nanoseconds());
  record.set_pixel_format(PixelFormatName(format));
  record.set_width(static_cast<std::uint32_t>(frame.width));
  record.set_height(static_cast<std::uint32_t>(frame.height));
  record.set_stride(stride);
  record.set_dropped_before(frame.flags.dropped_before);
  record.set_new_segment(frame.flags.new_segment);
  const std::uint64_t time = static_cast<std::uint64_t>(std::max<std::int64_t>(0, frame.device_time.nanoseconds()));
  if (Status s = writer_->WriteMessage(frames_channel_, time, record.SerializeAsString()); !s.ok()) return s;

  // The same frame for viewers.
  if (format == PixelFormat::kMjpeg) {
    foxglove::CompressedImage image;
    SetTimestamp(image.mutable_timestamp(), frame.device_time.nanoseconds());
    image.set_frame_id("camera");
    image.set_format("jpeg");
    image.set_data(record.payload());
    if (!compressed_channel_) compressed_channel_ = writer_->AddProtobufChannel(kMcapCompressedImageTopic, foxglove::CompressedImage::descriptor());
    if (Status s = writer_->WriteMessage(*compressed_channel_, time, image.SerializeAsString()); !s.ok()) return s;
  } else if (*RawImageEncoding(format) != '\0') {
    foxglove::RawImage image;
    SetTimestamp(image.mutable_timestamp(), frame.device_time.nanoseconds());
    image.set_frame_id("camera");
    image.set_width(static_cast<std::uint32_t>(frame.width));
    image.set_height(static_cast<std::uint32_t>(frame.height));
    image.set_encoding(RawImageEncoding(format));
    const std::uint32_t step = stride != 0 ? stride : static_cast<std::uint32_t>(frame.width) * BytesPerPixel(format);
    image.set_step(step);
    const std::size_t rows_bytes = static_cast<std::size_t>(step) * static_cast<std::size_t>(frame.height);
    image.set_data(record.payload().substr(0, std::min(rows_bytes, record.payload().size())));
    if (!raw_channel_) raw_channel_ = writer_->AddProtobufChannel(kMcapImageTopic, foxglove::RawImage::descriptor());
    if (Status s = writer_->WriteMessage(*raw_channel_, time, image.SerializeAsString()); !s.ok()) return s;
  }
  ++frames_;
  return Status::Ok();
}

Status McapRecordingWriter::Close() {
  if (!writer_) return Status::Ok();
  Status s = writer_->Close();
  writer_.reset();
  return s;
}

Expected<std::unique_ptr<McapRecordingReader>> McapRecordingReader::Open(const std::string& path) {
  Expected<std::unique_ptr<McapReader>> reader = McapReader::Open(path);
  if (!reader.ok()) return reader.status();
  bool found = false;
  for (const auto& [id, channel] : (*reader)->channels()) {
    if (channel.topic != kMcapFramesTopic) continue;
    auto schema = (*reader)->schemas().find(channel.schema_id);
    found = schema != (*reader)->schemas().end() && schema->second.name == v1::RecordedFrame::descriptor()->full_name();
  }
  if (!found) {
    return Corrupt(path + " is an MCAP file without parasight frames (no " + std::string(kMcapFramesTopic) + " channel of " +
                   v1::RecordedFrame::descriptor()->full_name() + "; record one with parasight record --format mcap)");
  }
  std::unique_ptr<McapRecordingReader> out(new McapRecordingReader(std::move(*reader)));
  auto meta = out->reader_->metadata().find(kMcapRecordingMetadata);
  if (meta != out->reader_->metadata().end()) out->metadata_ = meta->second;
  out->count_ = out->reader_->MessageCount(kMcapFramesTopic);
  return out;
}

Expected<RecordedFrame> McapRecordingReader::Read(std::size_t index) {
  Expected<McapMessage> message = reader_->ReadMessage(kMcapFramesTopic, index);
  if (!message.ok()) return message.status();
  v1::RecordedFrame record;
  if (!record.ParseFromString(message->data)) return Corrupt("frame " + std::to_string(index) + " of the MCAP recording is damaged");
  RecordedFrame out;
  out.sequence = record.sequence();
  out.device_time = DeviceTime::FromNanoseconds(record.device_time_ns());
  for (PixelFormat f : {PixelFormat::kGrey, PixelFormat::kYuyv, PixelFormat::kNv12, PixelFormat::kMjpeg, PixelFormat::kBgr24,
                        PixelFormat::kRgb24}) {
    if (record.pixel_format() == PixelFormatName(f)) out.format = f;
  }
  if (out.format == PixelFormat::kUnknown) return Corrupt("frame " + std::to_string(index) + " has an unknown pixel format '" + record.pixel_format() + "'");
  out.width = static_cast<int>(record.width());
  out.height = static_cast<int>(record.height());
  out.stride = record.stride();
  out.dropped_before = record.dropped_before();
  out.new_segment = record.new_segment();
  out.payload = std::make_shared<const std::vector<std::uint8_t>>(record.payload().begin(), record.payload().end());
  return out;
}

}  // namespace parasight::capture
