#include "parasight/proto/framing.h"

#include <poll.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>

namespace parasight::proto {
namespace {

// Reads a varint32 from [data, data + size): the value and the bytes it took; 0 bytes when the
// varint is incomplete; -1 when it is malformed (more than 5 bytes, or above 32 bits).
int ReadVarint32(const unsigned char* data, std::size_t size, std::uint32_t* value) {
  std::uint64_t result = 0;
  for (std::size_t i = 0; i < 5; ++i) {
    if (i >= size) return 0;
    result |= static_cast<std::uint64_t>(data[i] & 0x7f) << (7 * i);
    if ((data[i] & 0x80) == 0) {
      if (result > 0xffffffffu) return -1;
      *value = static_cast<std::uint32_t>(result);
      return static_cast<int>(i + 1);
    }
  }
  return -1;
}

}  // namespace

Status AppendDelimited(const v1::Envelope& message, std::string* out, std::size_t max_message_bytes) {
  const std::size_t size = message.ByteSizeLong();
  if (size > max_message_bytes) {
    return InvalidArgument("message of " + std::to_string(size) + " bytes exceeds the limit of " +
                           std::to_string(max_message_bytes));
  }
  const std::size_t start = out->size();
  const auto prefix = static_cast<std::size_t>(
      google::protobuf::io::CodedOutputStream::VarintSize32(static_cast<std::uint32_t>(size)));
  out->resize(start + prefix + size);
  auto* target = reinterpret_cast<std::uint8_t*>(&(*out)[start]);
  target = google::protobuf::io::CodedOutputStream::WriteVarint32ToArray(static_cast<std::uint32_t>(size), target);
  if (!message.SerializeWithCachedSizesToArray(target)) {
    out->resize(start);
    return Internal("message serialization failed");
  }
  return Status::Ok();
}

void MessageDecoder::Feed(std::string_view bytes) {
  if (failed_) return;
  // Drop what was consumed before growing, so the buffer holds at most one message plus the input.
  if (consumed_ > 0 && consumed_ >= buffer_.size() / 2) {
    buffer_.erase(0, consumed_);
    consumed_ = 0;
  }
  buffer_.append(bytes.data(), bytes.size());
}

Expected<bool> MessageDecoder::Next(v1::Envelope* out) {
  if (failed_) return Corrupt("the stream failed earlier");
  const auto* data = reinterpret_cast<const unsigned char*>(buffer_.data()) + consumed_;
  const std::size_t available = buffer_.size() - consumed_;
  std::uint32_t length = 0;
  const int prefix = ReadVarint32(data, available, &length);
  if (prefix < 0) {
    failed_ = true;
    return Corrupt("malformed length prefix");
  }
  if (prefix == 0) return false;
  if (length > max_message_bytes_) {
    failed_ = true;
    return InvalidArgument("message of " + std::to_string(length) + " bytes exceeds the limit of " +
                           std::to_string(max_message_bytes_));
  }
  if (available - static_cast<std::size_t>(prefix) < length) return false;
  out->Clear();
  if (!out->ParseFromArray(data + prefix, static_cast<int>(length))) {
    failed_ = true;
    return Corrupt("bytes that do not parse as a parasight.v1.Envelope (" + std::to_string(length) + " bytes)");
  }
  consumed_ += static_cast<std::size_t>(prefix) + length;
  if (consumed_ == buffer_.size()) {
    buffer_.clear();
    consumed_ = 0;
  }
  return true;
}

Status WriteEnvelope(int fd, const v1::Envelope& message) {
  std::string bytes;
  if (Status s = AppendDelimited(message, &bytes); !s.ok()) return s;
  std::size_t written = 0;
  while (written < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + written, bytes.size() - written);
    if (n < 0) {
      if (errno == EINTR) continue;
      if (errno == EAGAIN) {
        pollfd p{fd, POLLOUT, 0};
        ::poll(&p, 1, 1000);
        continue;
      }
      return Status(StatusCode::kUnavailable, "write: " + ErrnoMessage(errno));
    }
    written += static_cast<std::size_t>(n);
  }
  return Status::Ok();
}

Status ReadEnvelope(int fd, MessageDecoder* decoder, v1::Envelope* out, int timeout_ms) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms < 0 ? 0 : timeout_ms);
  char chunk[65536];
  while (true) {
    Expected<bool> got = decoder->Next(out);
    if (!got.ok()) return got.status();
    if (*got) return Status::Ok();
    int wait = -1;
    if (timeout_ms >= 0) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) return Status(StatusCode::kTimeout, "no whole message within the timeout");
      wait = static_cast<int>(left.count());
    }
    pollfd p{fd, POLLIN, 0};
    const int ready = ::poll(&p, 1, wait);
    if (ready < 0) {
      if (errno == EINTR) continue;
      return Status(StatusCode::kUnavailable, "poll: " + ErrnoMessage(errno));
    }
    if (ready == 0) continue;  // the deadline check above decides
    const ssize_t n = ::read(fd, chunk, sizeof(chunk));
    if (n < 0) {
      if (errno == EINTR || errno == EAGAIN) continue;
      return Status(StatusCode::kUnavailable, "read: " + ErrnoMessage(errno));
    }
    if (n == 0) {
      if (decoder->buffered() == 0) return EndOfStream("the peer closed the connection");
      return Corrupt("the peer closed the connection in the middle of a message");
    }
    decoder->Feed(std::string_view(chunk, static_cast<std::size_t>(n)));
  }
}

std::string_view MessageKind(const v1::Envelope& message) {
  switch (message.message_case()) {
    case v1::Envelope::kHello: return "hello";
    case v1::Envelope::kWelcome: return "welcome";
    case v1::Envelope::kSubscribe: return "subscribe";
    case v1::Envelope::kFramePose: return "frame_pose";
    case v1::Envelope::kTrackBatch: return "track_batch";
    case v1::Envelope::kMapDelta: return "map_delta";
    case v1::Envelope::kMapSnapshot: return "map_snapshot";
    case v1::Envelope::kStats: return "stats";
    case v1::Envelope::kEvent: return "event";
    case v1::Envelope::kError: return "error";
    case v1::Envelope::kControlRequest: return "control_request";
    case v1::Envelope::kControlReply: return "control_reply";
    case v1::Envelope::kPreview: return "preview";
    case v1::Envelope::MESSAGE_NOT_SET: break;
  }
  return "empty";
}

}  // namespace parasight::proto
