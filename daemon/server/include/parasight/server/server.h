#pragma once
// The parasightd server: one epoll loop on its own thread serving Unix and TCP listeners (or the
// sockets systemd passed in), speaking parasight.v1 (proto/parasight.proto).
//
// Back-pressure: the pipeline publishes without ever blocking. Each subscriber has a bounded output
// buffer; poses and track batches are latest-wins (an unsent one is replaced by the newer one), map
// updates are versioned deltas, and a subscriber that cannot take a delta (its buffer is full, or it
// missed one) is sent a whole snapshot once it has drained. A client that sends garbage, an oversized
// message or a message out of turn gets an Error and is disconnected, alone.
//
// Access: Unix sockets get the configured file mode (and group); the peer's uid/gid/pid are logged
// (SO_PEERCRED). TCP is off unless a tcp: listener is configured, and then Hello must carry the token.

#include <sys/types.h>

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "parasight.pb.h"
#include "parasight/common/status.h"

namespace parasight::server {

struct ServerOptions {
  // "unix:/run/parasightd/parasightd.sock", "tcp:127.0.0.1:7300" (port 0 = any free port) or
  // "http:127.0.0.1:7301": the browser viewer and a WebSocket carrying the same protocol
  // (web_gateway.h); Hello must carry the token there unless the address is on loopback.
  std::vector<std::string> listen;
  // The viewer's static files for http: listeners (empty: only the WebSocket is served).
  std::string web_root;
  // Use the listening sockets systemd passes (LISTEN_FDS) when there are any, instead of `listen`.
  bool socket_activation = true;
  mode_t unix_mode = 0660;
  std::string unix_group;    // chgrp the Unix socket to this group (empty: leave it)
  std::string token;         // required in Hello on TCP connections; TCP listeners need one
  std::size_t max_message_bytes = 16u << 20;          // from clients, once they sent Hello
  // Before Hello a connection is a stranger (a TCP client has not shown its token): its messages
  // may be at most `max_hello_bytes` long, it must send Hello within `handshake_timeout_s`, and no
  // more than `max_clients` connections are held at once (the rest are closed on accept, logged).
  std::size_t max_hello_bytes = 64u << 10;
  double handshake_timeout_s = 5.0;
  std::size_t max_clients = 256;
  std::size_t max_buffered_bytes_per_client = 4u << 20;  // output buffer before messages are held back
  // While a client's unsent poses and track batches come to less than this (and its whole buffer is
  // under max_buffered_bytes_per_client) it gets every one; beyond, only the newest of each
  // (latest-wins), so a slow client sees fresh poses rather than a growing backlog. Map deltas and
  // snapshots in the buffer do not count here: one large delta does not make a client "slow".
  std::size_t lossless_buffer_bytes = 256u << 10;
  // Preview images (STREAM_PREVIEW) a subscriber is sent at most this many bytes of per second, and
  // only while nothing else waits in its buffer: the preview is the first thing a slow client loses.
  std::size_t max_preview_bytes_per_second = 256u << 10;
  std::string server_name = "parasightd";
  std::string session_id;
  std::string source_uri;
  // What Welcome says of the unit of the positions streamed (parasightd: arbitrary, its live maps
  // are not scaled) and how it was fixed.
  v1::MapUnit map_unit = v1::MAP_UNIT_ARBITRARY;
  std::string scale_source;
  // The loop runs on a thread of its own. False: nothing runs until the caller turns the loop with
  // RunOnce() (one thread for everything: the fuzz target uses this so that each input's coverage
  // is its own and runs are repeatable).
  bool own_thread = true;
  // Log lines (connections, refusals); default: stderr.
  std::function<void(const std::string&)> log;

  // False (and `error` says which, when given) for limits a server cannot keep; Start() refuses
  // them. The listen addresses are checked by Start() itself, which must resolve and bind them.
  bool IsValid(std::string* error = nullptr) const;
};

struct ServerStats {
  std::uint64_t clients = 0;           // connected now
  std::uint64_t accepted = 0;          // ever
  std::uint64_t refused = 0;           // disconnected for protocol errors, bad tokens or no Hello in time
  std::uint64_t over_capacity = 0;     // closed on accept: max_clients were connected
  std::uint64_t messages_sent = 0;
  std::uint64_t bytes_sent = 0;
  std::uint64_t superseded = 0;        // poses/track batches replaced before they were sent
  std::uint64_t snapshots_sent = 0;    // to subscribers that fell behind or asked
  std::uint64_t previews_sent = 0;
  std::uint64_t previews_dropped = 0;  // not sent to a subscriber: its buffer was busy or its byte rate spent
  std::uint64_t buffered_bytes = 0;    // across all clients, now
};

class Server {
 public:
  // Answers a client's control request (runs on the server thread; must not block for long).
  using ControlHandler = std::function<v1::ControlReply(const v1::ControlRequest&, v1::Error* error)>;
  // The current map, for snapshots (thread-safe; called on the server thread).
  using SnapshotProvider = std::function<v1::MapSnapshot()>;

  // Binds the listeners and starts the loop. Errors: a listener that cannot be bound, a TCP
  // listener without a token, an unknown listen address.
  static Expected<std::unique_ptr<Server>> Start(ServerOptions options, ControlHandler control = nullptr,
                                                 SnapshotProvider snapshot = nullptr);
  ~Server();  // stops the loop and closes every socket
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  // Thread-safe, never block: hand the message to the loop.
  void PublishPose(v1::FramePose pose);
  void PublishTracks(v1::TrackBatch tracks);
  void PublishMapDelta(v1::MapDelta delta);
  void PublishStats(v1::Stats stats);
  void PublishEvent(v1::Event event);
  // Newest only: a preview not yet taken by the loop is replaced by the next.
  void PublishPreview(v1::Preview preview);
  // Whether any greeted client subscribes to previews (so the pipeline can skip encoding them).
  bool WantsPreviews() const;

  // Replaces the token TCP clients must present from their next Hello on (SIGHUP); connected
  // clients stay. kInvalidArgument for an empty token while TCP listeners exist.
  Status SetToken(std::string token);

  // What Welcome reports from the next Hello on (a new session started).
  void SetSession(std::string session_id, std::string source_uri);
  // The map was replaced (a new session): deltas not yet delivered are dropped, and every map
  // subscriber is sent a snapshot from the provider before the new map's deltas. Call it after the
  // provider returns the new map and before publishing the new map's first delta.
  void ResetMap();

  // Serve an already-connected socket (tests use socketpair(); treated like a Unix-socket peer,
  // or like a TCP peer that must show the token when `require_token`).
  Status AdoptClient(int fd, bool require_token = false, std::string peer = {});
  // What the listeners are bound to, e.g. "tcp:127.0.0.1:40211" for a port-0 request.
  std::vector<std::string> listening() const;
  ServerStats Stats() const;
  // Only with ServerOptions::own_thread false: one turn of the loop on the caller's thread, waiting
  // up to `timeout_ms` for work. Returns the number of events it handled (0: nothing was waiting),
  // -1 when the loop cannot wait any more. With its own thread this does nothing and returns 0.
  int RunOnce(int timeout_ms = 0);

  struct Impl;

 private:
  explicit Server(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace parasight::server
