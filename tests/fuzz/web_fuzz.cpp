// libFuzzer target for the browser's way in (server/web_gateway.h): fuzzed bytes sent to a real
// http: listener over loopback TCP, either as the whole HTTP request (the handshake's parsing) or,
// after a valid WebSocket handshake, as the WebSocket stream (frames, masks, fragments, close,
// and whatever Envelopes the bridge hands to the protocol server). libwebsockets is Debian's (not
// instrumented): coverage guides through the bridge and the server; the sanitizers watch both.
// Each input ends with the client's half-close, so the server answers and hangs up at once.
// Built by `scripts/dev fuzz` (clang).

#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>

#include "parasight/server/server.h"

namespace {

parasight::server::Server* TheServer(int* port) {
  static std::unique_ptr<parasight::server::Server> server;
  static int bound = -1;
  if (!server) {
    const std::filesystem::path root = std::filesystem::temp_directory_path() / ("parasight-web-fuzz-" + std::to_string(::getpid()));
    std::filesystem::create_directories(root);
    std::ofstream(root / "index.html") << "<title>viewer</title>";
    parasight::server::ServerOptions options;
    options.listen = {"http:127.0.0.1:0"};
    options.socket_activation = false;
    options.web_root = root.string();
    options.max_clients = 64;
    options.log = [](const std::string&) {};
    auto started = parasight::server::Server::Start(options);
    if (!started.ok()) {
      std::fprintf(stderr, "cannot start the server: %s\n", started.status().ToString().c_str());
      std::abort();
    }
    server = std::move(*started);
    for (const std::string& a : server->listening()) {
      if (a.rfind("http:", 0) == 0) bound = std::stoi(a.substr(a.rfind(':') + 1));
    }
  }
  *port = bound;
  return server.get();
}

void Drain(int fd, int budget_ms) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(budget_ms);
  char buffer[8192];
  while (std::chrono::steady_clock::now() < end) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 5) <= 0) continue;
    if (::read(fd, buffer, sizeof(buffer)) <= 0) return;  // the server hung up
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  int port = -1;
  TheServer(&port);
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(static_cast<std::uint16_t>(port));
  to.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&to), sizeof(to)) != 0) {
    ::close(fd);
    return 0;
  }
  std::string bytes;
  if (data[0] & 1) {
    // A valid handshake, then the fuzzed bytes as the WebSocket stream.
    bytes =
        "GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
        "Sec-WebSocket-Protocol: parasight.v1\r\n\r\n";
  }
  bytes.append(reinterpret_cast<const char*>(data + 1), size - 1);
  (void)::send(fd, bytes.data(), bytes.size(), MSG_NOSIGNAL);
  ::shutdown(fd, SHUT_WR);
  Drain(fd, 200);
  ::close(fd);
  return 0;
}
