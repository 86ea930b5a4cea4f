#pragma once
// Framing of parasight.v1.Envelope messages on a byte stream: a base-128 varint length, then the
// serialized message, as protobuf's delimited functions write it (proto/parasight.proto, top).
//
// MessageDecoder is incremental, for non-blocking sockets: feed it whatever read() returned and take
// out the complete messages. It never allocates more than the limit for one message plus what was fed,
// and a length prefix above the limit or a malformed prefix is reported as soon as the prefix is seen,
// before the payload arrives.

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "parasight.pb.h"
#include "parasight/common/status.h"

namespace parasight::proto {

inline constexpr std::size_t kDefaultMaxMessageBytes = 16u << 20;
inline constexpr std::uint32_t kProtocolMajor = 1;
inline constexpr std::uint32_t kProtocolMinor = 0;

// Appends the length prefix and the message to `out`. kInvalidArgument when the message is larger
// than `max_message_bytes` (the peer would refuse it).
Status AppendDelimited(const v1::Envelope& message, std::string* out,
                       std::size_t max_message_bytes = kDefaultMaxMessageBytes);

class MessageDecoder {
 public:
  explicit MessageDecoder(std::size_t max_message_bytes = kDefaultMaxMessageBytes)
      : max_message_bytes_(max_message_bytes) {}

  void Feed(std::string_view bytes);
  // true and `out` filled when a whole message was buffered; false when more bytes are needed;
  // kInvalidArgument for a prefix above the limit, kCorrupt for a malformed prefix or payload. After
  // an error the stream cannot be resynchronised: the connection should be closed.
  Expected<bool> Next(v1::Envelope* out);

  std::size_t buffered() const { return buffer_.size() - consumed_; }
  std::size_t max_message_bytes() const { return max_message_bytes_; }
  // Raises or lowers the limit for the messages still to come (a server allows more after Hello).
  void set_max_message_bytes(std::size_t bytes) { max_message_bytes_ = bytes; }

 private:
  std::size_t max_message_bytes_;
  std::string buffer_;
  std::size_t consumed_ = 0;
  bool failed_ = false;
};

// Blocking helpers on a file descriptor (clients, tests): the whole message is written, retrying
// short writes and EINTR; ReadEnvelope waits up to `timeout_ms` (-1: forever) for a whole message.
Status WriteEnvelope(int fd, const v1::Envelope& message);
// kEndOfStream when the peer closed the connection cleanly between messages; kTimeout.
Status ReadEnvelope(int fd, MessageDecoder* decoder, v1::Envelope* out, int timeout_ms = -1);

// Short names for logs and JSON output: "hello", "frame_pose", ...
std::string_view MessageKind(const v1::Envelope& message);

}  // namespace parasight::proto
