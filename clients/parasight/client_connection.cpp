#include "client_connection.h"

#include <netdb.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "parasight_version.h"

namespace parasight::cli {

Expected<int> Connect(const std::string& socket_path, const std::string& tcp) {
  if (!socket_path.empty()) {
    const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    if (socket_path.size() >= sizeof(address.sun_path)) return InvalidArgument("socket path too long");
    std::strncpy(address.sun_path, socket_path.c_str(), sizeof(address.sun_path) - 1);
    if (::connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0) {
      const int error = errno;
      ::close(fd);
      return Status(StatusCode::kUnavailable, "cannot connect to " + socket_path + ": " + ErrnoMessage(error) +
                                                  (error == EACCES ? " (is the user in the socket's group?)" : "") +
                                                  (error == ENOENT || error == ECONNREFUSED ? " (is parasightd running?)" : ""));
    }
    return fd;
  }
  const auto colon = tcp.rfind(':');
  if (colon == std::string::npos) return InvalidArgument("--tcp needs HOST:PORT");
  addrinfo hints{};
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  if (const int e = ::getaddrinfo(tcp.substr(0, colon).c_str(), tcp.substr(colon + 1).c_str(), &hints, &found); e != 0) {
    return InvalidArgument(tcp + ": " + gai_strerror(e));
  }
  int fd = -1;
  for (addrinfo* a = found; a != nullptr && fd < 0; a = a->ai_next) {
    fd = ::socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC, a->ai_protocol);
    if (fd >= 0 && ::connect(fd, a->ai_addr, a->ai_addrlen) != 0) {
      ::close(fd);
      fd = -1;
    }
  }
  ::freeaddrinfo(found);
  if (fd < 0) return Status(StatusCode::kUnavailable, "cannot connect to " + tcp + " (is parasightd listening there?)");
  return fd;
}

Status Greet(int fd, proto::MessageDecoder* decoder, const std::string& client_name, const std::string& token) {
  v1::Envelope hello;
  hello.mutable_hello()->mutable_version()->set_major(proto::kProtocolMajor);
  hello.mutable_hello()->mutable_version()->set_minor(proto::kProtocolMinor);
  hello.mutable_hello()->set_client_name(client_name + " " + PARASIGHT_VERSION);
  hello.mutable_hello()->set_token(token);
  if (Status s = proto::WriteEnvelope(fd, hello); !s.ok()) return s;
  v1::Envelope answer;
  if (Status s = proto::ReadEnvelope(fd, decoder, &answer, 5000); !s.ok() || !answer.has_welcome()) {
    return Status(StatusCode::kUnavailable,
                  "the daemon refused: " + (answer.has_error() ? answer.error().message() : s.ToString()));
  }
  return Status::Ok();
}

Expected<v1::ControlReply> Ask(int fd, proto::MessageDecoder* decoder, v1::ControlRequest request, std::uint64_t request_id,
                               int timeout_ms, const std::function<void(const v1::Envelope&)>& on_other) {
  v1::Envelope envelope;
  *envelope.mutable_control_request() = std::move(request);
  envelope.mutable_control_request()->set_request_id(request_id);
  if (Status s = proto::WriteEnvelope(fd, envelope); !s.ok()) return s;
  while (true) {
    v1::Envelope reply;
    if (Status s = proto::ReadEnvelope(fd, decoder, &reply, timeout_ms); !s.ok()) return s;
    if (reply.has_error() && reply.error().request_id() == request_id) {
      return Status(reply.error().code() == v1::ERROR_INVALID_ARGUMENT ? StatusCode::kInvalidArgument : StatusCode::kUnavailable,
                    reply.error().message());
    }
    if (reply.has_control_reply() && reply.control_reply().request_id() == request_id) return reply.control_reply();
    if (on_other) on_other(reply);
  }
}

}  // namespace parasight::cli
