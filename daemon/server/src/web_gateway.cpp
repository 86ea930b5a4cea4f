#include "parasight/server/web_gateway.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <deque>
#include <map>
#include <mutex>
#include <thread>

#include <libwebsockets.h>

namespace parasight::server {
namespace {

constexpr const char* kProtocolName = "parasight.v1";
constexpr const char* kBridgeProtocol = "parasight-bridge";
constexpr const char* kListenerProtocol = "parasight-listener";
constexpr std::size_t kWriteChunk = 64u << 10;

void AppendVarint(std::uint64_t value, std::string* out) {
  while (value >= 0x80) {
    out->push_back(static_cast<char>((value & 0x7f) | 0x80));
    value >>= 7;
  }
  out->push_back(static_cast<char>(value));
}

// One WebSocket and its socketpair end. Lives until both sides have closed.
struct Session {
  lws* ws = nullptr;
  lws* bridge = nullptr;
  std::string peer;
  std::string from_browser;  // the message being received
  std::string to_daemon;     // framed messages not yet written to the socketpair
  std::size_t to_daemon_sent = 0;
  std::string from_daemon;   // bytes read from the socketpair, not yet a whole message
  std::deque<std::string> to_browser;  // whole messages, each with LWS_PRE bytes of headroom
  std::size_t to_browser_bytes = 0;
  bool bridge_reading = true;
  bool ws_reading = true;
  bool daemon_closed = false;
};

}  // namespace

struct WebGateway::Impl {
  WebGatewayOptions options;
  Adopt adopt;
  std::vector<WebListener> listeners;
  std::vector<int> token_ports;  // local ports of listeners that require the token
  lws_context* context = nullptr;
  lws_vhost* vhost = nullptr;
  lws_http_mount mount{};
  lws_protocol_vhost_options proto_mime{};
  std::thread thread;
  std::atomic<bool> stop{false};
  std::map<Session*, std::unique_ptr<Session>> sessions;  // service thread only
  mutable std::mutex stats_mutex;
  WebGatewayStats stats;

  void Log(const std::string& line) const {
    if (options.log) {
      options.log(line);
    } else {
      std::fprintf(stderr, "parasightd: %s\n", line.c_str());
    }
  }
  template <typename F>
  void Count(F&& f) {
    std::lock_guard lock(stats_mutex);
    f(stats);
  }

  bool RequiresToken(lws* wsi) const {
    sockaddr_storage local{};
    socklen_t length = sizeof(local);
    if (::getsockname(lws_get_socket_fd(wsi), reinterpret_cast<sockaddr*>(&local), &length) != 0) return true;
    int port = -1;
    if (local.ss_family == AF_INET) port = ntohs(reinterpret_cast<const sockaddr_in*>(&local)->sin_port);
    if (local.ss_family == AF_INET6) port = ntohs(reinterpret_cast<const sockaddr_in6*>(&local)->sin6_port);
    for (int p : token_ports) {
      if (p == port) return true;
    }
    return false;
  }

  void Forget(Session* s) {
    sessions.erase(s);
    Count([](WebGatewayStats& st) { --st.open; });
  }

  // A WebSocket was opened: give the Server its protocol end, adopt ours into the service loop.
  bool Open(lws* wsi, Session** slot) {
    char peer[128] = "?";
    lws_get_peer_simple(wsi, peer, sizeof(peer));
    int pair[2];
    if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0, pair) != 0) {
      Log(std::string("web: cannot bridge a WebSocket from ") + peer + ": " + std::strerror(errno));
      return false;
    }
    // Small kernel buffers: the Server's per-client buffer, not the socketpair, is where a slow
    // browser's backlog is held (and replaced latest-wins).
    const int size = 64 << 10;
    for (int fd : pair) {
      ::setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &size, sizeof(size));
      ::setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &size, sizeof(size));
    }
    const bool token = RequiresToken(wsi);
    if (Status st = adopt(pair[0], token, std::string("web ") + peer); !st.ok()) {
      Log(std::string("web: the server did not take the WebSocket from ") + peer + ": " + st.message());
      ::close(pair[0]);
      ::close(pair[1]);
      return false;
    }
    auto session = std::make_unique<Session>();
    session->ws = wsi;
    session->peer = peer;
    lws_sock_file_fd_type fd;
    fd.sockfd = pair[1];
    session->bridge = lws_adopt_descriptor_vhost(vhost, LWS_ADOPT_SOCKET, fd, kBridgeProtocol, nullptr);
    if (session->bridge == nullptr) {
      Log(std::string("web: cannot adopt the bridge for ") + peer);
      ::close(pair[1]);
      return false;
    }
    lws_set_opaque_user_data(session->bridge, session.get());
    *slot = session.get();
    sessions[session.get()] = std::move(session);
    Count([](WebGatewayStats& st) {
      ++st.connections;
      ++st.open;
    });
    return true;
  }

  int OnWebSocket(lws* wsi, lws_callback_reasons reason, void* user, void* in, std::size_t len) {
    auto** slot = static_cast<Session**>(user);
    Session* s = slot != nullptr ? *slot : nullptr;
    switch (reason) {
      case LWS_CALLBACK_ESTABLISHED:
        *slot = nullptr;
        if (!Open(wsi, slot)) {
          Count([](WebGatewayStats& st) { ++st.refused; });
          lws_close_reason(wsi, LWS_CLOSE_STATUS_UNEXPECTED_CONDITION, nullptr, 0);
          return -1;
        }
        return 0;
      case LWS_CALLBACK_RECEIVE: {
        if (s == nullptr) return -1;
        if (!lws_frame_is_binary(wsi)) {
          Log("web: " + s->peer + " sent a text frame; parasight.v1 messages are binary");
          Count([](WebGatewayStats& st) { ++st.refused; });
          static const char why[] = "binary parasight.v1 Envelopes only";
          lws_close_reason(wsi, LWS_CLOSE_STATUS_UNACCEPTABLE_OPCODE, reinterpret_cast<unsigned char*>(const_cast<char*>(why)), sizeof(why) - 1);
          return -1;
        }
        if (s->from_browser.size() + len > options.max_message_bytes) {
          Log("web: " + s->peer + " sent a message over " + std::to_string(options.max_message_bytes) + " bytes");
          Count([](WebGatewayStats& st) { ++st.refused; });
          lws_close_reason(wsi, LWS_CLOSE_STATUS_MESSAGE_TOO_LARGE, nullptr, 0);
          return -1;
        }
        s->from_browser.append(static_cast<const char*>(in), len);
        if (lws_is_final_fragment(wsi) && lws_remaining_packet_payload(wsi) == 0) {
          AppendVarint(s->from_browser.size(), &s->to_daemon);
          s->to_daemon += s->from_browser;
          s->from_browser.clear();
          Count([](WebGatewayStats& st) { ++st.messages_from_browser; });
          if (s->bridge != nullptr) lws_callback_on_writable(s->bridge);
          if (s->to_daemon.size() - s->to_daemon_sent > options.max_pending_bytes && s->ws_reading) {
            s->ws_reading = false;
            lws_rx_flow_control(wsi, 0);
          }
        }
        return 0;
      }
      case LWS_CALLBACK_SERVER_WRITEABLE: {
        if (s == nullptr) return -1;
        if (!s->to_browser.empty()) {
          std::string& m = s->to_browser.front();
          const std::size_t payload = m.size() - LWS_PRE;
          if (lws_write(wsi, reinterpret_cast<unsigned char*>(m.data()) + LWS_PRE, payload, LWS_WRITE_BINARY) < static_cast<int>(payload)) {
            return -1;
          }
          s->to_browser_bytes -= payload;
          Count([payload](WebGatewayStats& st) {
            ++st.messages_to_browser;
            st.bytes_to_browser += payload;
          });
          s->to_browser.pop_front();
          if (!s->bridge_reading && s->bridge != nullptr && s->to_browser_bytes < options.max_pending_bytes / 2) {
            s->bridge_reading = true;
            lws_rx_flow_control(s->bridge, 1);
          }
        }
        if (!s->to_browser.empty()) {
          lws_callback_on_writable(wsi);
        } else if (s->daemon_closed) {
          // The Server closed its end (a refused Hello, a protocol error): its last messages,
          // an Error among them, have been delivered; now close the WebSocket too.
          lws_close_reason(wsi, LWS_CLOSE_STATUS_NORMAL, nullptr, 0);
          return -1;
        }
        return 0;
      }
      case LWS_CALLBACK_CLOSED:
        if (s != nullptr) {
          s->ws = nullptr;
          *slot = nullptr;
          if (s->bridge != nullptr) {
            lws_set_timeout(s->bridge, PENDING_TIMEOUT_KILLED_BY_PARENT, LWS_TO_KILL_ASYNC);
          } else {
            Forget(s);
          }
        }
        return 0;
      default:
        return 0;
    }
  }

  int OnBridge(lws* wsi, lws_callback_reasons reason, void* in, std::size_t len) {
    auto* s = static_cast<Session*>(lws_get_opaque_user_data(wsi));
    switch (reason) {
      case LWS_CALLBACK_RAW_RX: {
        if (s == nullptr || s->ws == nullptr) return 0;
        s->from_daemon.append(static_cast<const char*>(in), len);
        // Split whole messages off the varint-framed stream (the Server frames them; no parsing).
        std::size_t at = 0;
        while (true) {
          std::uint64_t length = 0;
          int shift = 0;
          std::size_t p = at;
          bool whole_prefix = false;
          while (p < s->from_daemon.size() && shift < 64) {
            const auto byte = static_cast<unsigned char>(s->from_daemon[p++]);
            length |= static_cast<std::uint64_t>(byte & 0x7f) << shift;
            shift += 7;
            if ((byte & 0x80) == 0) {
              whole_prefix = true;
              break;
            }
          }
          if (!whole_prefix || s->from_daemon.size() - p < length) break;
          std::string m(LWS_PRE, '\0');
          m.append(s->from_daemon, p, length);
          s->to_browser_bytes += length;
          s->to_browser.push_back(std::move(m));
          at = p + length;
        }
        s->from_daemon.erase(0, at);
        if (!s->to_browser.empty()) lws_callback_on_writable(s->ws);
        if (s->to_browser_bytes > options.max_pending_bytes && s->bridge_reading) {
          s->bridge_reading = false;
          lws_rx_flow_control(wsi, 0);
        }
        return 0;
      }
      case LWS_CALLBACK_RAW_WRITEABLE: {
        if (s == nullptr) return 0;
        const std::size_t left = s->to_daemon.size() - s->to_daemon_sent;
        if (left == 0) return 0;
        const std::size_t n = std::min(left, kWriteChunk);
        if (lws_write(wsi, reinterpret_cast<unsigned char*>(s->to_daemon.data()) + s->to_daemon_sent, n, LWS_WRITE_RAW) < 0) {
          return -1;
        }
        s->to_daemon_sent += n;
        if (s->to_daemon_sent == s->to_daemon.size()) {
          s->to_daemon.clear();
          s->to_daemon_sent = 0;
        } else {
          lws_callback_on_writable(wsi);
        }
        if (!s->ws_reading && s->ws != nullptr && s->to_daemon.size() - s->to_daemon_sent < options.max_pending_bytes / 2) {
          s->ws_reading = true;
          lws_rx_flow_control(s->ws, 1);
        }
        return 0;
      }
      case LWS_CALLBACK_RAW_CLOSE:
        if (s != nullptr) {
          s->bridge = nullptr;
          s->daemon_closed = true;
          if (s->ws != nullptr) {
            lws_callback_on_writable(s->ws);
          } else {
            Forget(s);
          }
        }
        return 0;
      default:
        return 0;
    }
  }

  int OnListener(lws* wsi, lws_callback_reasons reason) {
    if (reason != LWS_CALLBACK_RAW_RX_FILE) return 0;
    const int listen_fd = lws_get_socket_fd(wsi);
    while (true) {
      const int fd = ::accept4(listen_fd, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
      if (fd < 0) break;
      if (lws_adopt_socket_vhost(vhost, fd) == nullptr) ::close(fd);  // lws closes it on failure too
    }
    return 0;
  }

  void Loop() {
    while (!stop.load()) {
      if (lws_service(context, 0) < 0) break;
    }
  }
};

namespace {

WebGateway::Impl* ImplOf(lws* wsi) {
  return static_cast<WebGateway::Impl*>(lws_context_user(lws_get_context(wsi)));
}

int WebSocketCallback(lws* wsi, lws_callback_reasons reason, void* user, void* in, std::size_t len) {
  switch (reason) {
    case LWS_CALLBACK_ESTABLISHED:
    case LWS_CALLBACK_RECEIVE:
    case LWS_CALLBACK_SERVER_WRITEABLE:
    case LWS_CALLBACK_CLOSED:
      return ImplOf(wsi)->OnWebSocket(wsi, reason, user, in, len);
    default:
      // HTTP requests (the static files are served by the mount) and everything else.
      return lws_callback_http_dummy(wsi, reason, user, in, len);
  }
}

int BridgeCallback(lws* wsi, lws_callback_reasons reason, void* /*user*/, void* in, std::size_t len) {
  return ImplOf(wsi)->OnBridge(wsi, reason, in, len);
}

int ListenerCallback(lws* wsi, lws_callback_reasons reason, void* /*user*/, void* /*in*/, std::size_t /*len*/) {
  return ImplOf(wsi)->OnListener(wsi, reason);
}

const lws_protocols kProtocols[] = {
    // First: a WebSocket that names no subprotocol gets this one.
    {kProtocolName, WebSocketCallback, sizeof(Session*), 64u << 10, 0, nullptr, 0},
    {kBridgeProtocol, BridgeCallback, 0, 64u << 10, 0, nullptr, 0},
    {kListenerProtocol, ListenerCallback, 0, 0, 0, nullptr, 0},
    {nullptr, nullptr, 0, 0, 0, nullptr, 0}};

void LwsLog(int level, const char* line) {
  std::fprintf(stderr, "parasightd: libwebsockets%s: %s", level == LLL_ERR ? " error" : "", line);
}

bool IsFolderWithIndex(const std::string& root) {
  struct stat info{};
  return ::stat((root + "/index.html").c_str(), &info) == 0 && S_ISREG(info.st_mode);
}

}  // namespace

WebGateway::WebGateway(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

WebGateway::~WebGateway() {
  impl_->stop = true;
  lws_cancel_service(impl_->context);
  if (impl_->thread.joinable()) impl_->thread.join();
  lws_context_destroy(impl_->context);  // closes the adopted listeners and every connection
}

WebGatewayStats WebGateway::Stats() const {
  std::lock_guard lock(impl_->stats_mutex);
  return impl_->stats;
}

Expected<std::unique_ptr<WebGateway>> WebGateway::Start(std::vector<WebListener> listeners, WebGatewayOptions options,
                                                        Adopt adopt) {
  auto close_all = [&listeners] {
    for (const WebListener& l : listeners) ::close(l.fd);
  };
  if (std::string why; !options.IsValid(&why)) {
    close_all();
    return InvalidArgument(why);
  }
  if (!options.web_root.empty() && !IsFolderWithIndex(options.web_root)) {
    close_all();
    return InvalidArgument("web root " + options.web_root + " has no index.html (build the viewer, or set web_root)");
  }
  if (!adopt) {
    close_all();
    return InvalidArgument("web gateway: no server to hand WebSockets to");
  }
  lws_set_log_level(LLL_ERR, LwsLog);
  auto impl = std::make_unique<Impl>();
  impl->options = std::move(options);
  impl->adopt = std::move(adopt);
  impl->listeners = std::move(listeners);
  for (const WebListener& l : impl->listeners) {
    if (!l.require_token) continue;
    sockaddr_storage local{};
    socklen_t length = sizeof(local);
    if (::getsockname(l.fd, reinterpret_cast<sockaddr*>(&local), &length) != 0) continue;
    if (local.ss_family == AF_INET) impl->token_ports.push_back(ntohs(reinterpret_cast<const sockaddr_in*>(&local)->sin_port));
    if (local.ss_family == AF_INET6) impl->token_ports.push_back(ntohs(reinterpret_cast<const sockaddr_in6*>(&local)->sin6_port));
  }

  lws_context_creation_info info{};
  info.port = CONTEXT_PORT_NO_LISTEN_SERVER;
  info.protocols = kProtocols;
  info.gid = static_cast<gid_t>(-1);
  info.uid = static_cast<uid_t>(-1);
  info.user = impl.get();
  if (!impl->options.web_root.empty()) {
    impl->proto_mime.name = ".proto";
    impl->proto_mime.value = "text/plain";
    impl->mount.mountpoint = "/";
    impl->mount.mountpoint_len = 1;
    impl->mount.origin = impl->options.web_root.c_str();
    impl->mount.def = "index.html";
    impl->mount.origin_protocol = LWSMPRO_FILE;
    impl->mount.extra_mimetypes = &impl->proto_mime;
    info.mounts = &impl->mount;
  }
  impl->context = lws_create_context(&info);
  if (impl->context == nullptr) {
    for (const WebListener& l : impl->listeners) ::close(l.fd);
    return Internal("libwebsockets could not start");
  }
  impl->vhost = lws_get_vhost_by_name(impl->context, "default");
  for (const WebListener& l : impl->listeners) {
    lws_sock_file_fd_type fd;
    fd.filefd = l.fd;
    if (lws_adopt_descriptor_vhost(impl->vhost, LWS_ADOPT_RAW_FILE_DESC, fd, kListenerProtocol, nullptr) == nullptr) {
      lws_context_destroy(impl->context);
      for (const WebListener& w : impl->listeners) ::close(w.fd);
      return Internal("libwebsockets could not watch " + l.address);
    }
    impl->Log("listening on " + l.address + (impl->options.web_root.empty() ? " (WebSocket only)" : " (viewer: " + impl->options.web_root + ")"));
  }
  Impl* raw = impl.get();
  impl->thread = std::thread([raw] { raw->Loop(); });
  return std::unique_ptr<WebGateway>(new WebGateway(std::move(impl)));
}

bool WebGatewayOptions::IsValid(std::string* error) const {
  if (max_message_bytes >= 1024 && max_pending_bytes >= 1024) return true;
  if (error) *error = "web gateway: max_message_bytes and max_pending_bytes must be at least 1024";
  return false;
}

}  // namespace parasight::server
