#pragma once
// Connecting to parasightd (Unix socket or TCP) and the Hello/Welcome exchange, shared by the
// client commands.

#include <string>

#include "parasight/common/status.h"
#include "parasight/proto/framing.h"

namespace parasight::cli {

// A connected socket; kUnavailable with a hint when nothing listens, kInvalidArgument for a bad address.
Expected<int> Connect(const std::string& socket_path, const std::string& tcp);

// Sends Hello and waits (5 s) for Welcome; the daemon's refusal as the error message.
Status Greet(int fd, proto::MessageDecoder* decoder, const std::string& client_name, const std::string& token);

}  // namespace parasight::cli
