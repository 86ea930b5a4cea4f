#pragma once
// The browser's way in (DESIGN.md "viewer"): an HTTP listener that serves the viewer's static files
// and, on any path, a WebSocket (subprotocol "parasight.v1") that carries exactly the daemon's
// protocol: one parasight.v1.Envelope per binary WebSocket message, the same Hello/Welcome,
// Subscribe, ControlRequest and back-pressure rules as a Unix or TCP client.
//
// Each WebSocket is bridged to one end of a socketpair whose other end the Server serves like any
// client (`adopt`), so there is one implementation of the protocol, not two: the bridge only moves
// whole messages between the two framings (a WebSocket message <-> a varint length and the bytes).
// The bridge never buffers without bound: while more than `max_pending_bytes` wait for a slow
// browser it stops reading the daemon's side, the socketpair fills, and the Server's own rules for a
// slow subscriber apply (latest-wins poses and tracks, snapshots instead of missed deltas).
//
// HTTP and WebSocket parsing is libwebsockets' (Debian's libwebsockets 4.1); it runs on its own
// thread. Listening sockets are bound by the caller (the Server, or systemd), so port 0 and socket
// activation work as for the other listeners.

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "parasight/common/status.h"

namespace parasight::server {

struct WebListener {
  int fd = -1;             // a bound, listening TCP socket; the gateway owns it from Start() on
  std::string address;     // for logs, e.g. "http:127.0.0.1:7301"
  bool require_token = true;  // Hello must carry the TCP token (any listener not on loopback)
};

struct WebGatewayOptions {
  // The viewer's files (index.html, viewer.js, parasight.proto); empty: only the WebSocket is served.
  std::string web_root;
  std::size_t max_message_bytes = 16u << 20;  // one message from a browser
  // Bytes waiting for one browser (or for the daemon) before the other side stops being read.
  std::size_t max_pending_bytes = 1u << 20;
  std::function<void(const std::string&)> log;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct WebGatewayStats {
  std::uint64_t connections = 0;     // WebSockets ever opened
  std::uint64_t open = 0;            // open now
  std::uint64_t refused = 0;         // closed for a text frame, an oversized message or no bridge
  std::uint64_t messages_to_browser = 0;
  std::uint64_t messages_from_browser = 0;
  std::uint64_t bytes_to_browser = 0;
};

class WebGateway {
 public:
  // Hands one end of a new socketpair to the protocol server, as a client that must (or need not)
  // show the token, named `peer` in its logs. The callee owns the descriptor from then on.
  using Adopt = std::function<Status(int fd, bool require_token, const std::string& peer)>;

  // Starts serving the listeners. kInvalidArgument for a web_root that is not a folder with an
  // index.html; kInternal when libwebsockets cannot start.
  static Expected<std::unique_ptr<WebGateway>> Start(std::vector<WebListener> listeners, WebGatewayOptions options,
                                                     Adopt adopt);
  ~WebGateway();  // closes every WebSocket and listener
  WebGateway(const WebGateway&) = delete;
  WebGateway& operator=(const WebGateway&) = delete;

  WebGatewayStats Stats() const;

  struct Impl;

 private:
  explicit WebGateway(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace parasight::server
