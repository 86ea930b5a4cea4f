// libFuzzer target for the server's event loop itself (issue: not only the framing decoder): three
// clients on socketpairs adopted by an in-process Server, the fuzzed bytes dealt out among them in
// pieces (each piece's first byte picks the client and whether it half-closes), interleaved with
// publishing, so greetings, subscriptions, control requests, garbage and disconnects of several
// connections meet in one loop. A Hello is offered first to two of them so that the input reaches
// past the handshake. The loop is turned on this thread (ServerOptions::own_thread false) until it
// has nothing left to do after each piece, so an input's coverage is its own and a crash replays.
// Built by `scripts/dev fuzz` (clang).

#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <string>

#include <google/protobuf/stubs/logging.h>

#include "parasight/proto/framing.h"
#include "parasight/server/server.h"

namespace {

parasight::server::Server* TheServer() {
  static std::unique_ptr<parasight::server::Server> server;
  if (!server) {
    // Clients may send strings that are not UTF-8; protobuf's log line for each costs more than the run.
    google::protobuf::SetLogHandler(nullptr);
    parasight::server::ServerOptions options;
    options.socket_activation = false;
    options.log = [](const std::string&) {};
    options.handshake_timeout_s = 0.5;
    options.own_thread = false;
    auto control = [](const parasight::v1::ControlRequest& request, parasight::v1::Error* error) {
      parasight::v1::ControlReply reply;
      reply.set_request_id(request.request_id());
      if (!request.has_get_map_snapshot()) {
        error->set_code(parasight::v1::ERROR_UNAVAILABLE);
        error->set_message("fuzz");
      }
      return reply;
    };
    auto started = parasight::server::Server::Start(options, control, [] { return parasight::v1::MapSnapshot(); });
    if (!started.ok()) {
      std::fprintf(stderr, "cannot start the server: %s\n", started.status().ToString().c_str());
      std::abort();
    }
    server = std::move(*started);
  }
  return server.get();
}

// Turns the loop until nothing is waiting: every byte sent so far has been read and answered.
void Settle(parasight::server::Server* server) {
  for (int turn = 0; turn < 64 && server->RunOnce(0) > 0; ++turn) {
  }
}

void Drain(int fd) {
  static char buffer[65536];  // static: ASan would poison and unpoison 64 KiB of stack on every call
  pollfd p{fd, POLLIN, 0};
  while (::poll(&p, 1, 0) > 0 && (p.revents & POLLIN)) {
    if (::read(fd, buffer, sizeof(buffer)) <= 0) return;
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  parasight::server::Server* server = TheServer();
  std::array<int, 3> fds{-1, -1, -1};
  for (int& fd : fds) {
    int pair[2];
    if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0, pair) != 0) return 0;
    fd = pair[0];
    (void)server->AdoptClient(pair[1], false, "fuzz");
  }
  Settle(server);
  parasight::v1::Envelope hello;
  hello.mutable_hello()->mutable_version()->set_major(parasight::proto::kProtocolMajor);
  hello.mutable_hello()->set_client_name("fuzz");
  std::string greeting;
  (void)parasight::proto::AppendDelimited(hello, &greeting);
  for (int i = 0; i < 2; ++i) (void)::send(fds[static_cast<std::size_t>(i)], greeting.data(), greeting.size(), MSG_NOSIGNAL);
  std::size_t at = 0;
  std::uint64_t frame = 0;
  while (at < size) {
    const std::uint8_t control = data[at++];
    const std::size_t client = control % 3;
    const std::size_t length = std::min<std::size_t>(size - at, 1 + (control >> 3));
    (void)::send(fds[client], data + at, length, MSG_NOSIGNAL);
    at += length;
    if (control & 4) ::shutdown(fds[client], SHUT_WR);
    parasight::v1::FramePose pose;
    pose.set_frame_id(frame++);
    server->PublishPose(pose);
    Settle(server);
    for (int fd : fds) Drain(fd);
  }
  for (int fd : fds) {
    Drain(fd);
    ::close(fd);
  }
  Settle(server);
  return 0;
}
