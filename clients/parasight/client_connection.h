#pragma once
// Connecting to parasightd (Unix socket or TCP) and the Hello/Welcome exchange, shared by the
// client commands.

#include <cstdint>
#include <functional>
#include <string>

#include "parasight/common/status.h"
#include "parasight/proto/framing.h"

namespace parasight::cli {

// A connected socket; kUnavailable with a hint when nothing listens, kInvalidArgument for a bad address.
Expected<int> Connect(const std::string& socket_path, const std::string& tcp);

// Sends Hello and waits (5 s) for Welcome; the daemon's refusal as the error message.
Status Greet(int fd, proto::MessageDecoder* decoder, const std::string& client_name, const std::string& token);

// Sends `request` with `request_id` and waits for its reply (other messages, e.g. subscribed
// streams, are passed to `on_other` when given, else skipped). The daemon's Error for this request
// becomes the status: kInvalidArgument for ERROR_INVALID_ARGUMENT, kUnavailable otherwise.
Expected<v1::ControlReply> Ask(int fd, proto::MessageDecoder* decoder, v1::ControlRequest request, std::uint64_t request_id,
                               int timeout_ms, const std::function<void(const v1::Envelope&)>& on_other = nullptr);

}  // namespace parasight::cli
