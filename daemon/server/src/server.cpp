#include "parasight/server/server.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <grp.h>
#include <malloc.h>
#include <netdb.h>
#include <netinet/in.h>
#include <sys/epoll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <systemd/sd-daemon.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <algorithm>
#include <array>
#include <chrono>
#include <deque>
#include <map>
#include <optional>
#include <set>

#include "parasight/proto/framing.h"
#include "parasight/proto/validate.h"
#include "parasight/server/web_gateway.h"

namespace parasight::server {
namespace {

// Poses plus track batches held between the pipeline and the server thread: two seconds at 30 fps.
constexpr std::size_t kInboxFrameMessages = 120;

// Constant-time comparison, so a token cannot be guessed byte by byte from response times.
// (Only the length can leak, which a token of fixed length does not mind.)
bool SameToken(const std::string& given, const std::string& expected) {
  if (expected.empty() || given.size() != expected.size()) return false;
  unsigned char difference = 0;
  for (std::size_t i = 0; i < given.size(); ++i) difference |= static_cast<unsigned char>(given[i] ^ expected[i]);
  return difference == 0;
}

struct Listener {
  int fd = -1;
  bool tcp = false;
  std::string address;    // as listening() reports it
  std::string unix_path;  // to unlink when we created it
  dev_t unix_device = 0;  // ... and only while it is still the socket we bound (same inode)
  ino_t unix_inode = 0;
};

std::string SecondsText(double seconds) {
  char text[32];
  std::snprintf(text, sizeof(text), "%g s", seconds);
  return text;
}

struct Client {
  int fd = -1;
  bool tcp = false;
  std::string peer;
  proto::MessageDecoder decoder;
  bool greeted = false;
  bool closing = false;
  std::set<int> streams;
  std::uint32_t decimation = 1;
  std::uint64_t pose_count = 0, track_count = 0;
  // The born, lost and resumed ids of the track batches decimation skipped since the last one
  // delivered: they go out with the next one, so a decimating client still sees every event.
  v1::TrackBatch skipped_events;
  std::string out;
  std::size_t out_offset = 0;
  bool want_write = false;
  std::optional<std::string> pending_pose, pending_tracks;
  // Preview byte budget (a token bucket refilled at max_preview_bytes_per_second, one second deep).
  double preview_budget = 0;
  std::chrono::steady_clock::time_point preview_refilled = std::chrono::steady_clock::now();
  std::uint64_t map_version = 0;  // the map version this client holds
  bool need_snapshot = false;
  // Where each unsent pose or track batch ends in `out`, and their total size: whether a client
  // keeps up is judged by its backlog of frame messages, not by a large map delta or snapshot that
  // happens to sit in its buffer (a delta can be 100 KB; poses are 200 bytes at 30 per second).
  std::deque<std::pair<std::size_t, std::size_t>> frame_message_ends;
  std::size_t frame_bytes_unsent = 0;

  std::chrono::steady_clock::time_point connected = std::chrono::steady_clock::now();

  explicit Client(std::size_t max_message_bytes) : decoder(max_message_bytes) {}
  std::size_t buffered() const { return out.size() - out_offset; }
  void AppendFrameMessage(const std::string& bytes) {
    out += bytes;
    frame_message_ends.emplace_back(out.size(), bytes.size());
    frame_bytes_unsent += bytes.size();
  }
  // After out_offset moved on, or out was cleared (offset 0, nothing pending).
  void ForgetSentFrameMessages() {
    while (!frame_message_ends.empty() && (out.empty() || frame_message_ends.front().first <= out_offset)) {
      frame_bytes_unsent -= frame_message_ends.front().second;
      frame_message_ends.pop_front();
    }
  }
  bool Subscribed(v1::Stream s) const { return streams.count(s) != 0; }
};

std::string Serialize(const v1::Envelope& e) {
  std::string bytes;
  (void)proto::AppendDelimited(e, &bytes, std::size_t{1} << 30);
  return bytes;
}

}  // namespace

struct Server::Impl {
  ServerOptions options;
  ControlHandler control;
  SnapshotProvider snapshot;
  int epoll_fd = -1;
  int wake_fd = -1;
  std::vector<Listener> listeners;
  std::map<int, Client> clients;
  std::thread thread;
  std::atomic<bool> stop{false};

  // The inbox: what the pipeline published since the loop last looked.
  std::mutex inbox_mutex;
  // options.token (SIGHUP), session_id and source_uri (a new session) change while the loop reads them.
  std::mutex options_mutex;
  // Poses and track batches in publishing order. The pipeline and this thread are decoupled by
  // this short queue so a late wake-up of the server thread loses nothing; only a client that does
  // not keep up gets latest-wins (see Offer).
  std::deque<v1::Envelope> inbox_frames;
  std::deque<v1::MapDelta> inbox_deltas;
  std::optional<v1::Stats> inbox_stats;
  std::optional<v1::Preview> inbox_preview;
  std::atomic<int> preview_subscribers{0};  // greeted clients subscribed to STREAM_PREVIEW (loop writes)
  std::deque<v1::Event> inbox_events;
  std::uint64_t inbox_superseded = 0;
  bool inbox_map_replaced = false;  // ResetMap(): every map subscriber starts again from a snapshot
  struct Adopted {
    int fd;
    bool tcp;
    std::string peer;
  };
  std::vector<Adopted> adopt;  // connected sockets handed in by AdoptClient()
  std::vector<WebListener> web_listeners;  // bound, until the gateway takes them
  std::vector<std::string> web_addresses;
  std::unique_ptr<WebGateway> gateway;  // http: listeners

  mutable std::mutex stats_mutex;
  ServerStats stats;
  std::size_t released_bytes = 0;  // client buffer capacity freed since the last malloc_trim

  void Log(const std::string& line) const {
    if (options.log) {
      options.log(line);
    } else {
      std::fprintf(stderr, "parasightd: %s\n", line.c_str());
    }
  }

  void Wake() const {
    const std::uint64_t one = 1;
    (void)!::write(wake_fd, &one, sizeof(one));
  }

  Status Watch(int fd, std::uint32_t events) const {
    epoll_event event{};
    event.events = events;
    event.data.fd = fd;
    if (::epoll_ctl(epoll_fd, EPOLL_CTL_ADD, fd, &event) != 0) return Internal("epoll_ctl: " + ErrnoMessage(errno));
    return Status::Ok();
  }

  // Whether a server answers on the Unix socket at `path` (a live one, not a stale file).
  static bool SomeoneListensOn(const std::string& path) {
    const int probe = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (probe < 0) return false;
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
    const bool answered = ::connect(probe, reinterpret_cast<sockaddr*>(&address), sizeof(address)) == 0 ||
                          errno == EAGAIN;  // a full backlog still means a live listener
    ::close(probe);
    return answered;
  }

  Status AddUnixListener(const std::string& path) {
    if (path.empty()) return InvalidArgument("unix listener needs a path (unix:PATH)");
    if (path.size() >= sizeof(sockaddr_un::sun_path)) return InvalidArgument("unix socket path too long: " + path);
    struct stat existing{};
    if (::lstat(path.c_str(), &existing) == 0) {
      if (!S_ISSOCK(existing.st_mode)) return InvalidArgument(path + " exists and is not a socket; refusing to replace it");
      // Replace only a stale socket from a previous run: a live one belongs to a running server.
      if (SomeoneListensOn(path)) {
        return Status(StatusCode::kUnavailable, "unix:" + path + ": another server is listening there");
      }
      ::unlink(path.c_str());
    }
    const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    if (fd < 0) return Internal("socket: " + ErrnoMessage(errno));
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
    // Bind with a restrictive umask so that the socket never exists with looser permissions.
    const mode_t old_mask = ::umask(0177);
    const int bound = ::bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address));
    const int bind_error = errno;
    ::umask(old_mask);
    if (bound != 0) {
      ::close(fd);
      return Status(StatusCode::kUnavailable, "cannot bind " + path + ": " + ErrnoMessage(bind_error));
    }
    if (!options.unix_group.empty()) {
      group* g = ::getgrnam(options.unix_group.c_str());
      if (g == nullptr || ::chown(path.c_str(), static_cast<uid_t>(-1), g->gr_gid) != 0) {
        ::close(fd);
        ::unlink(path.c_str());
        return InvalidArgument("cannot give " + path + " to group '" + options.unix_group + "'");
      }
    }
    if (::chmod(path.c_str(), options.unix_mode) != 0 || ::listen(fd, 64) != 0) {
      const int error = errno;
      ::close(fd);
      ::unlink(path.c_str());
      return Internal("cannot set up " + path + ": " + ErrnoMessage(error));
    }
    struct stat created{};
    (void)::lstat(path.c_str(), &created);
    listeners.push_back({fd, false, "unix:" + path, path, created.st_dev, created.st_ino});
    return Watch(fd, EPOLLIN);
  }

  // Binds a listening TCP socket for HOST:PORT (what tcp: and http: listeners take). `scheme` names
  // it in errors and in the returned address, e.g. "tcp:127.0.0.1:40211" for a port-0 request.
  struct BoundTcp {
    int fd = -1;
    std::string address;
    bool loopback = false;
  };
  static Expected<BoundTcp> BindTcp(const std::string& scheme, const std::string& host_port) {
    const auto colon = host_port.rfind(':');
    if (colon == std::string::npos) return InvalidArgument(scheme + " listener needs HOST:PORT, got '" + host_port + "'");
    std::string host = host_port.substr(0, colon);
    const std::string port = host_port.substr(colon + 1);
    // getaddrinfo would take 99999 and wrap it to 16 bits: check the range first.
    char* end = nullptr;
    const long number = std::strtol(port.c_str(), &end, 10);
    if (port.empty() || *end != '\0' || number < 0 || number > 65535) {
      return InvalidArgument(scheme + " listener " + host_port + ": the port must be a number from 0 to 65535");
    }
    if (host.size() >= 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
    addrinfo hints{};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
    addrinfo* found = nullptr;
    if (const int e = ::getaddrinfo(host.empty() ? nullptr : host.c_str(), port.c_str(), &hints, &found); e != 0) {
      return InvalidArgument(scheme + " listener " + host_port + ": " + gai_strerror(e));
    }
    Expected<BoundTcp> result = Status(StatusCode::kUnavailable, "cannot bind " + scheme + ":" + host_port);
    for (addrinfo* a = found; a != nullptr; a = a->ai_next) {
      const int fd = ::socket(a->ai_family, a->ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC, a->ai_protocol);
      if (fd < 0) continue;
      const int yes = 1;
      ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
      if (::bind(fd, a->ai_addr, a->ai_addrlen) != 0 || ::listen(fd, 64) != 0) {
        result = Status(StatusCode::kUnavailable, "cannot bind " + scheme + ":" + host_port + ": " + ErrnoMessage(errno));
        ::close(fd);
        continue;
      }
      result = Describe(scheme, fd);
      break;
    }
    ::freeaddrinfo(found);
    return result;
  }

  // The address a bound socket listens on, and whether it is a loopback address.
  static BoundTcp Describe(const std::string& scheme, int fd) {
    sockaddr_storage bound{};
    socklen_t length = sizeof(bound);
    ::getsockname(fd, reinterpret_cast<sockaddr*>(&bound), &length);
    char text[INET6_ADDRSTRLEN] = "?";
    int actual_port = 0;
    bool loopback = false;
    if (bound.ss_family == AF_INET) {
      const auto* v4 = reinterpret_cast<const sockaddr_in*>(&bound);
      ::inet_ntop(AF_INET, &v4->sin_addr, text, sizeof(text));
      actual_port = ntohs(v4->sin_port);
      loopback = (ntohl(v4->sin_addr.s_addr) >> 24) == 127;
    } else if (bound.ss_family == AF_INET6) {
      const auto* v6 = reinterpret_cast<const sockaddr_in6*>(&bound);
      ::inet_ntop(AF_INET6, &v6->sin6_addr, text, sizeof(text));
      actual_port = ntohs(v6->sin6_port);
      loopback = IN6_IS_ADDR_LOOPBACK(&v6->sin6_addr);
    }
    const bool v6 = bound.ss_family == AF_INET6;
    return {fd, scheme + ":" + (v6 ? "[" : "") + text + (v6 ? "]" : "") + ":" + std::to_string(actual_port), loopback};
  }

  Status AddTcpListener(const std::string& host_port) {
    if (options.token.empty()) {
      return InvalidArgument("a tcp listener needs a token (clients must present it in Hello)");
    }
    Expected<BoundTcp> bound = BindTcp("tcp", host_port);
    if (!bound.ok()) return bound.status();
    listeners.push_back({bound->fd, true, bound->address, ""});
    return Watch(bound->fd, EPOLLIN);
  }

  // An http: listener goes to the web gateway (started once every listener is bound).
  Status AddWebListener(BoundTcp bound) {
    if (!bound.loopback && options.token.empty()) {
      ::close(bound.fd);
      return InvalidArgument("an http listener off loopback (" + bound.address +
                             ") needs a token (browsers must present it in Hello)");
    }
    web_listeners.push_back({bound.fd, bound.address, !bound.loopback});
    return Status::Ok();
  }

  Status StartGateway() {
    if (web_listeners.empty()) return Status::Ok();
    WebGatewayOptions web;
    web.web_root = options.web_root;
    web.max_message_bytes = options.max_message_bytes;
    web.log = options.log;
    Expected<std::unique_ptr<WebGateway>> started = WebGateway::Start(
        std::move(web_listeners), std::move(web),
        [this](int fd, bool require_token, const std::string& peer) { return Adopt(fd, require_token, peer); });
    web_listeners.clear();
    if (!started.ok()) return started.status();
    gateway = std::move(*started);
    return Status::Ok();
  }

  Status Adopt(int fd, bool tcp, std::string peer) {
    if (::fcntl(fd, F_SETFL, ::fcntl(fd, F_GETFL) | O_NONBLOCK) != 0) return InvalidArgument("not a descriptor");
    // The loop owns the clients: hand the descriptor over through the inbox.
    {
      std::lock_guard lock(inbox_mutex);
      adopt.push_back({fd, tcp, std::move(peer)});
    }
    Wake();
    return Status::Ok();
  }

  // `names`: systemd's FileDescriptorName of each (sd_listen_fds_with_names); "http" marks the
  // viewer's listener, the rest are told apart by their family.
  Status AdoptActivatedSockets(int count, char** names) {
    for (int fd = SD_LISTEN_FDS_START; fd < SD_LISTEN_FDS_START + count; ++fd) {
      ::fcntl(fd, F_SETFL, ::fcntl(fd, F_GETFL) | O_NONBLOCK);
      ::fcntl(fd, F_SETFD, FD_CLOEXEC);
      const bool http = names != nullptr && std::strcmp(names[fd - SD_LISTEN_FDS_START], "http") == 0;
      if (http && sd_is_socket_inet(fd, AF_UNSPEC, SOCK_STREAM, 1, 0) > 0) {
        BoundTcp bound = Describe("http", fd);
        bound.address += " (systemd fd " + std::to_string(fd) + ")";
        if (Status s = AddWebListener(std::move(bound)); !s.ok()) return s;
        continue;
      }
      if (sd_is_socket_unix(fd, SOCK_STREAM, 1, nullptr, 0) > 0) {
        listeners.push_back({fd, false, "unix:(systemd fd " + std::to_string(fd) + ")", ""});
      } else if (sd_is_socket_inet(fd, AF_UNSPEC, SOCK_STREAM, 1, 0) > 0) {
        if (options.token.empty()) return InvalidArgument("systemd passed a TCP socket but no token is configured");
        listeners.push_back({fd, true, "tcp:(systemd fd " + std::to_string(fd) + ")", ""});
      } else {
        return InvalidArgument("systemd passed fd " + std::to_string(fd) + ", which is not a listening stream socket");
      }
      if (Status s = Watch(fd, EPOLLIN); !s.ok()) return s;
    }
    return Status::Ok();
  }

  void AddClient(int fd, bool tcp, const std::string& peer) {
    if (clients.size() >= options.max_clients) {
      {
        std::lock_guard lock(stats_mutex);
        ++stats.over_capacity;
      }
      Log("refusing a connection from " + peer + ": " + std::to_string(clients.size()) + " clients are connected (max_clients)");
      ::close(fd);
      return;
    }
    auto [it, inserted] = clients.try_emplace(fd, options.max_hello_bytes);
    Client& client = it->second;
    client.fd = fd;
    client.tcp = tcp;
    client.peer = peer;
    (void)Watch(fd, EPOLLIN | EPOLLRDHUP);
    std::lock_guard lock(stats_mutex);
    ++stats.accepted;
    stats.clients = clients.size();
  }

  void Accept(const Listener& listener) {
    while (true) {
      const int fd = ::accept4(listener.fd, nullptr, nullptr, SOCK_NONBLOCK | SOCK_CLOEXEC);
      if (fd < 0) {
        if (errno == EAGAIN || errno == EINTR) return;
        Log("accept on " + listener.address + ": " + ErrnoMessage(errno));
        return;
      }
      std::string peer = listener.address;
      if (!listener.tcp) {
        ucred credentials{};
        socklen_t length = sizeof(credentials);
        if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &credentials, &length) == 0) {
          peer = "pid " + std::to_string(credentials.pid) + " uid " + std::to_string(credentials.uid) + " gid " +
                 std::to_string(credentials.gid);
        }
      } else {
        sockaddr_storage address{};
        socklen_t length = sizeof(address);
        char text[INET6_ADDRSTRLEN] = "?";
        if (::getpeername(fd, reinterpret_cast<sockaddr*>(&address), &length) == 0) {
          const void* where = address.ss_family == AF_INET
                                  ? static_cast<const void*>(&reinterpret_cast<sockaddr_in*>(&address)->sin_addr)
                                  : static_cast<const void*>(&reinterpret_cast<sockaddr_in6*>(&address)->sin6_addr);
          ::inet_ntop(address.ss_family, where, text, sizeof(text));
        }
        peer = std::string("tcp ") + text;
      }
      Log("client connected on " + listener.address + " (" + peer + ")");
      AddClient(fd, listener.tcp, peer);
    }
  }

  void CloseClient(int fd, const std::string& why) {
    auto it = clients.find(fd);
    if (it == clients.end()) return;
    Log("client " + it->second.peer + " disconnected: " + why);
    ::epoll_ctl(epoll_fd, EPOLL_CTL_DEL, fd, nullptr);
    ::close(fd);
    released_bytes += it->second.out.capacity();
    clients.erase(it);
    std::lock_guard lock(stats_mutex);
    stats.clients = clients.size();
  }

  // The allocator keeps what departed clients' buffers held (a thousand slow subscribers' 4 MiB
  // each); once a few MiB were freed, hand the free pages back to the system.
  void ReturnFreedMemory() {
    if (released_bytes < (4u << 20)) return;
    released_bytes = 0;
    ::malloc_trim(0);
  }

  void Send(Client& client, const v1::Envelope& message) {
    client.out += Serialize(message);
  }

  // Sends an Error and disconnects this client (only this one).
  void Refuse(Client& client, v1::ErrorCode code, const std::string& message) {
    v1::Envelope e;
    e.mutable_error()->set_code(code);
    e.mutable_error()->set_message(message);
    Send(client, e);
    client.closing = true;
    {
      std::lock_guard lock(stats_mutex);
      ++stats.refused;
    }
    Log("refusing client " + client.peer + ": " + message);
  }

  void Handle(Client& client, const v1::Envelope& message) {
    if (Status s = proto::ValidateFromClient(message); !s.ok()) {
      Refuse(client, v1::ERROR_INVALID_ARGUMENT, s.message());
      return;
    }
    if (!client.greeted) {
      if (!message.has_hello()) {
        Refuse(client, v1::ERROR_PROTOCOL, "the first message must be hello");
        return;
      }
      const v1::Hello& hello = message.hello();
      if (hello.version().major() != proto::kProtocolMajor) {
        Refuse(client, v1::ERROR_VERSION_MISMATCH,
               "this server speaks protocol " + std::to_string(proto::kProtocolMajor) + ", the client " +
                   std::to_string(hello.version().major()));
        return;
      }
      std::string token;
      {
        std::lock_guard lock(options_mutex);
        token = options.token;
      }
      if (client.tcp && !SameToken(hello.token(), token)) {
        Refuse(client, v1::ERROR_UNAUTHENTICATED, "wrong or missing token");
        return;
      }
      client.greeted = true;
      client.decoder.set_max_message_bytes(options.max_message_bytes);
      if (!hello.client_name().empty()) client.peer += " \"" + hello.client_name() + "\"";
      v1::Envelope welcome;
      v1::Welcome* w = welcome.mutable_welcome();
      w->mutable_version()->set_major(proto::kProtocolMajor);
      w->mutable_version()->set_minor(proto::kProtocolMinor);
      w->set_server_name(options.server_name);
      {
        std::lock_guard lock(options_mutex);
        w->set_session_id(options.session_id);
        w->set_source_uri(options.source_uri);
      }
      w->set_max_message_bytes(options.max_message_bytes);
      w->set_map_unit(options.map_unit);
      w->set_scale_source(options.scale_source);
      Send(client, welcome);
      return;
    }
    switch (message.message_case()) {
      case v1::Envelope::kHello:
        Refuse(client, v1::ERROR_PROTOCOL, "hello was already received");
        return;
      case v1::Envelope::kSubscribe: {
        const bool had_map = client.Subscribed(v1::STREAM_MAP);
        client.streams.clear();
        for (int s : message.subscribe().streams()) client.streams.insert(s);
        client.decimation = std::max<std::uint32_t>(1, message.subscribe().decimation());
        if (client.Subscribed(v1::STREAM_MAP) && !had_map) client.need_snapshot = snapshot != nullptr;
        return;
      }
      case v1::Envelope::kControlRequest: {
        const v1::ControlRequest& request = message.control_request();
        v1::Envelope reply;
        if (request.has_get_map_snapshot()) {
          if (!snapshot) {
            v1::Error* e = reply.mutable_error();
            e->set_code(v1::ERROR_UNAVAILABLE);
            e->set_message("no map in this server");
            e->set_request_id(request.request_id());
          } else {
            reply.mutable_control_reply()->set_request_id(request.request_id());
            *reply.mutable_control_reply()->mutable_snapshot() = snapshot();
          }
        } else if (!control) {
          v1::Error* e = reply.mutable_error();
          e->set_code(v1::ERROR_UNAVAILABLE);
          e->set_message("this server takes no control requests");
          e->set_request_id(request.request_id());
        } else {
          v1::Error error;
          v1::ControlReply answer = control(request, &error);
          if (error.code() != v1::ERROR_UNSPECIFIED) {
            error.set_request_id(request.request_id());
            *reply.mutable_error() = error;
          } else {
            answer.set_request_id(request.request_id());
            *reply.mutable_control_reply() = std::move(answer);
          }
        }
        Send(client, reply);
        return;
      }
      default:
        Refuse(client, v1::ERROR_PROTOCOL, "unexpected message");
    }
  }

  // Reads what the client sent; false when it is gone.
  bool Read(Client& client) {
    char chunk[16384];
    while (!client.closing) {
      const ssize_t n = ::read(client.fd, chunk, sizeof(chunk));
      if (n < 0) {
        if (errno == EAGAIN || errno == EINTR) return true;
        return false;
      }
      if (n == 0) return false;
      client.decoder.Feed(std::string_view(chunk, static_cast<std::size_t>(n)));
      v1::Envelope message;
      while (!client.closing) {
        Expected<bool> got = client.decoder.Next(&message);
        if (!got.ok()) {
          const bool too_large = got.status().code() == StatusCode::kInvalidArgument;
          Refuse(client, too_large ? v1::ERROR_MESSAGE_TOO_LARGE : v1::ERROR_MALFORMED, got.status().message());
          break;
        }
        if (!*got) break;
        Handle(client, message);
      }
    }
    return true;
  }

  // Writes as much as the socket takes; false when the client is gone or done.
  bool Flush(Client& client) {
    while (true) {
      if (client.buffered() == 0) {
        // A buffer that grew for a burst is given back rather than kept at its largest.
        if (client.out.capacity() > (1u << 20)) {
          released_bytes += client.out.capacity();
          std::string().swap(client.out);
        }
        client.out.clear();
        client.out_offset = 0;
        client.ForgetSentFrameMessages();
        if (client.closing) return false;
        if (client.need_snapshot && snapshot) {
          v1::Envelope e;
          *e.mutable_map_snapshot() = snapshot();
          client.map_version = e.map_snapshot().version();
          client.need_snapshot = false;
          Send(client, e);
          std::lock_guard lock(stats_mutex);
          ++stats.snapshots_sent;
        }
        if (client.pending_pose) {
          client.AppendFrameMessage(*client.pending_pose);
          client.pending_pose.reset();
        }
        if (client.pending_tracks) {
          client.AppendFrameMessage(*client.pending_tracks);
          client.pending_tracks.reset();
        }
        if (client.out.empty()) break;
      }
      const ssize_t n = ::send(client.fd, client.out.data() + client.out_offset, client.buffered(), MSG_NOSIGNAL);
      if (n < 0) {
        if (errno == EINTR) continue;
        if (errno == EAGAIN) break;
        return false;
      }
      client.out_offset += static_cast<std::size_t>(n);
      client.ForgetSentFrameMessages();
      std::lock_guard lock(stats_mutex);
      stats.bytes_sent += static_cast<std::uint64_t>(n);
    }
    const bool want = client.buffered() > 0;
    if (want != client.want_write) {
      epoll_event event{};
      event.events = EPOLLIN | EPOLLRDHUP | (want ? EPOLLOUT : 0u);
      event.data.fd = client.fd;
      ::epoll_ctl(epoll_fd, EPOLL_CTL_MOD, client.fd, &event);
      client.want_write = want;
    }
    return true;
  }

  static void KeepEvents(const v1::TrackBatch& batch, v1::TrackBatch* kept) {
    // Bounded: a list that would pass 4096 ids stops growing (the later batches' ids of that kind
    // are not kept), so a client asking for every 10000th batch holds no growing list.
    constexpr int kMaxKept = 4096;
    if (kept->born_size() + batch.born_size() <= kMaxKept) kept->mutable_born()->Add(batch.born().begin(), batch.born().end());
    if (kept->lost_size() + batch.lost_size() <= kMaxKept) kept->mutable_lost()->Add(batch.lost().begin(), batch.lost().end());
    if (kept->resumed_size() + batch.resumed_size() <= kMaxKept) {
      kept->mutable_resumed()->Add(batch.resumed().begin(), batch.resumed().end());
    }
  }

  // The batch as this client gets it: with the events of the batches skipped before it, first.
  static std::string WithSkippedEvents(Client& client, const v1::Envelope& frame, const std::string& bytes) {
    v1::TrackBatch& kept = client.skipped_events;
    if (kept.born_size() == 0 && kept.lost_size() == 0 && kept.resumed_size() == 0) return bytes;
    v1::Envelope merged = frame;
    v1::TrackBatch* batch = merged.mutable_track_batch();
    const auto after_kept = [](google::protobuf::RepeatedField<std::uint64_t>* own, google::protobuf::RepeatedField<std::uint64_t>* earlier) {
      earlier->Add(own->begin(), own->end());
      own->Swap(earlier);
    };
    after_kept(batch->mutable_born(), kept.mutable_born());
    after_kept(batch->mutable_lost(), kept.mutable_lost());
    after_kept(batch->mutable_resumed(), kept.mutable_resumed());
    kept.Clear();
    return Serialize(merged);
  }

  // A client whose backlog of poses and track batches is short gets every one in order; one that has
  // fallen behind (or whose whole buffer is full) holds only the newest (latest-wins), sent once its
  // buffer drains. Returns whether an older held message was replaced.
  bool Offer(Client& client, std::optional<std::string>& pending, const std::string& bytes) const {
    if (!pending && client.frame_bytes_unsent <= options.lossless_buffer_bytes &&
        client.buffered() <= options.max_buffered_bytes_per_client) {
      client.AppendFrameMessage(bytes);
      return false;
    }
    const bool replaced = pending.has_value();
    pending = bytes;
    return replaced;
  }

  // Called with inbox_mutex held. Bounded so a stalled server thread cannot grow memory without end.
  template <typename Fill>
  void QueueFrameMessage(Fill fill) {
    if (inbox_frames.size() >= kInboxFrameMessages) {
      inbox_frames.pop_front();
      ++inbox_superseded;
    }
    fill(inbox_frames.emplace_back());
  }

  void DrainInbox() {
    std::deque<v1::Envelope> frames;
    std::deque<v1::MapDelta> deltas;
    std::optional<v1::Stats> latest_stats;
    std::optional<v1::Preview> preview;
    std::deque<v1::Event> events;
    std::uint64_t superseded = 0;
    bool map_replaced = false;
    std::vector<Adopted> adopted;
    {
      std::lock_guard lock(inbox_mutex);
      adopted.swap(adopt);
      frames.swap(inbox_frames);
      deltas.swap(inbox_deltas);
      latest_stats.swap(inbox_stats);
      preview.swap(inbox_preview);
      events.swap(inbox_events);
      std::swap(superseded, inbox_superseded);
      std::swap(map_replaced, inbox_map_replaced);
    }
    if (map_replaced) {
      for (auto& [fd, client] : clients) {
        if (!client.Subscribed(v1::STREAM_MAP)) continue;
        client.map_version = 0;
        client.need_snapshot = snapshot != nullptr;
      }
    }
    for (const Adopted& a : adopted) AddClient(a.fd, a.tcp, a.peer.empty() ? "adopted fd " + std::to_string(a.fd) : a.peer);
    std::vector<std::string> frame_bytes;
    frame_bytes.reserve(frames.size());
    for (const v1::Envelope& e : frames) frame_bytes.push_back(Serialize(e));
    std::vector<std::string> delta_bytes;
    for (const v1::MapDelta& d : deltas) {
      v1::Envelope e;
      *e.mutable_map_delta() = d;
      delta_bytes.push_back(Serialize(e));
    }
    std::string stats_bytes;
    if (latest_stats) {
      v1::Envelope e;
      *e.mutable_stats() = std::move(*latest_stats);
      stats_bytes = Serialize(e);
    }
    std::string events_bytes;
    for (v1::Event& event : events) {
      v1::Envelope e;
      *e.mutable_event() = std::move(event);
      events_bytes += Serialize(e);
    }
    std::string preview_bytes;
    if (preview) {
      v1::Envelope e;
      *e.mutable_preview() = std::move(*preview);
      preview_bytes = Serialize(e);
    }
    std::uint64_t previews_sent = 0, previews_dropped = 0;
    int preview_subscribers_now = 0;
    const auto now = std::chrono::steady_clock::now();
    const std::size_t limit = options.max_buffered_bytes_per_client;
    for (auto& [fd, client] : clients) {
      if (!client.greeted || client.closing) continue;
      if (client.Subscribed(v1::STREAM_PREVIEW)) {
        ++preview_subscribers_now;
        const double rate = static_cast<double>(options.max_preview_bytes_per_second);
        client.preview_budget = std::min(rate, client.preview_budget + rate * std::chrono::duration<double>(now - client.preview_refilled).count());
        client.preview_refilled = now;
        if (!preview_bytes.empty()) {
          // First to go: a client with anything else waiting, or with its byte rate spent, skips it.
          if (client.buffered() == 0 && client.preview_budget >= static_cast<double>(preview_bytes.size())) {
            client.out += preview_bytes;
            client.preview_budget -= static_cast<double>(preview_bytes.size());
            ++previews_sent;
          } else {
            ++previews_dropped;
          }
        }
      }
      for (std::size_t i = 0; i < frames.size(); ++i) {
        if (frames[i].has_frame_pose()) {
          if (client.Subscribed(v1::STREAM_POSES) && client.pose_count++ % client.decimation == 0) {
            superseded += Offer(client, client.pending_pose, frame_bytes[i]);
          }
        } else if (client.Subscribed(v1::STREAM_TRACKS)) {
          if (client.track_count++ % client.decimation == 0) {
            superseded += Offer(client, client.pending_tracks, WithSkippedEvents(client, frames[i], frame_bytes[i]));
          } else {
            KeepEvents(frames[i].track_batch(), &client.skipped_events);
          }
        }
      }
      if (client.Subscribed(v1::STREAM_MAP)) {
        for (std::size_t i = 0; i < deltas.size(); ++i) {
          if (client.need_snapshot) break;
          const v1::MapDelta& d = deltas[i];
          if (d.version() <= client.map_version) continue;  // already in the snapshot it has
          if (d.base_version() != client.map_version || client.buffered() > limit) {
            client.need_snapshot = snapshot != nullptr;  // fell behind: a snapshot once drained
            break;
          }
          client.out += delta_bytes[i];
          client.map_version = d.version();
        }
      }
      if (!stats_bytes.empty() && client.Subscribed(v1::STREAM_STATS) && client.buffered() <= limit) {
        client.out += stats_bytes;
      }
      if (!events_bytes.empty() && client.Subscribed(v1::STREAM_EVENTS) && client.buffered() <= limit) {
        client.out += events_bytes;
      }
    }
    preview_subscribers = preview_subscribers_now;
    std::lock_guard lock(stats_mutex);
    stats.superseded += superseded;
    stats.previews_sent += previews_sent;
    stats.previews_dropped += previews_dropped;
  }

  // Connections that have not sent Hello within the handshake deadline are refused.
  void RefuseSilentStrangers() {
    const auto now = std::chrono::steady_clock::now();
    for (auto& [fd, client] : clients) {
      if (client.greeted || client.closing) continue;
      if (std::chrono::duration<double>(now - client.connected).count() > options.handshake_timeout_s) {
        Refuse(client, v1::ERROR_PROTOCOL, "no hello within " + SecondsText(options.handshake_timeout_s));
      }
    }
  }

  void Loop() {
    while (!stop && Turn(200) >= 0) {
    }
  }

  // One turn of the loop: waits up to `timeout_ms` for sockets or published messages, handles
  // what came, flushes every client. Returns how many events it handled, -1 when epoll failed.
  int Turn(int timeout_ms) {
    std::array<epoll_event, 64> events{};
    const int n = ::epoll_wait(epoll_fd, events.data(), static_cast<int>(events.size()), timeout_ms);
    if (n < 0 && errno != EINTR) {
      Log("epoll_wait: " + ErrnoMessage(errno));
      return -1;
    }
    std::vector<int> gone;
    for (int i = 0; i < n; ++i) {
      const int fd = events[static_cast<std::size_t>(i)].data.fd;
      const std::uint32_t what = events[static_cast<std::size_t>(i)].events;
      if (fd == wake_fd) {
        std::uint64_t count;
        (void)!::read(wake_fd, &count, sizeof(count));
        DrainInbox();
        continue;
      }
      bool is_listener = false;
      for (const Listener& l : listeners) {
        if (l.fd == fd) {
          Accept(l);
          is_listener = true;
        }
      }
      if (is_listener) continue;
      auto it = clients.find(fd);
      if (it == clients.end()) continue;
      Client& client = it->second;
      if ((what & (EPOLLIN | EPOLLRDHUP | EPOLLHUP | EPOLLERR)) != 0 && !Read(client)) {
        gone.push_back(fd);
        continue;
      }
    }
    for (int fd : gone) CloseClient(fd, "connection closed");
    RefuseSilentStrangers();
    std::vector<std::pair<int, bool>> done;
    std::uint64_t buffered = 0;
    for (auto& [fd, client] : clients) {
      const bool refused = client.closing;
      if (!Flush(client)) done.emplace_back(fd, refused);
      buffered += client.buffered();
    }
    for (auto [fd, refused] : done) CloseClient(fd, refused ? "refused" : "connection closed");
    ReturnFreedMemory();
    std::lock_guard lock(stats_mutex);
    stats.buffered_bytes = buffered;
    return std::max(n, 0);
  }

  ~Impl() {
    for (auto& [fd, client] : clients) ::close(fd);
    for (const Listener& l : listeners) {
      ::close(l.fd);
      if (l.unix_path.empty()) continue;
      // Only the socket this server created: another daemon may have replaced a path we lost.
      struct stat now{};
      if (::lstat(l.unix_path.c_str(), &now) == 0 && now.st_dev == l.unix_device && now.st_ino == l.unix_inode) {
        ::unlink(l.unix_path.c_str());
      }
    }
    if (wake_fd >= 0) ::close(wake_fd);
    if (epoll_fd >= 0) ::close(epoll_fd);
  }
};

Server::Server(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

Server::~Server() {
  impl_->gateway.reset();  // no more WebSockets handed in
  impl_->stop = true;
  impl_->Wake();
  if (impl_->thread.joinable()) impl_->thread.join();
}

bool ServerOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "server: " + why;
    return false;
  };
  if (max_clients == 0) return fail("max_clients must be at least 1");
  if (!(handshake_timeout_s > 0)) return fail("handshake_timeout_s must be positive");
  if (max_hello_bytes < 256 || max_hello_bytes > max_message_bytes) return fail("max_hello_bytes must be between 256 and max_message_bytes");
  if (max_buffered_bytes_per_client == 0) return fail("max_buffered_bytes_per_client must be positive");
  if ((unix_mode & ~static_cast<mode_t>(0777)) != 0) return fail("unix_mode must be a permission mode (0000-0777)");
  return true;
}

Expected<std::unique_ptr<Server>> Server::Start(ServerOptions options, ControlHandler control,
                                                SnapshotProvider snapshot) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  auto impl = std::make_unique<Impl>();
  impl->options = std::move(options);
  impl->control = std::move(control);
  impl->snapshot = std::move(snapshot);
  impl->epoll_fd = ::epoll_create1(EPOLL_CLOEXEC);
  impl->wake_fd = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
  if (impl->epoll_fd < 0 || impl->wake_fd < 0) return Internal("epoll/eventfd: " + ErrnoMessage(errno));
  if (Status s = impl->Watch(impl->wake_fd, EPOLLIN); !s.ok()) return s;
  char** names = nullptr;
  const int activated = impl->options.socket_activation ? sd_listen_fds_with_names(1, &names) : 0;
  if (activated > 0) {
    Status s = impl->AdoptActivatedSockets(activated, names);
    for (int i = 0; i < activated && names != nullptr; ++i) std::free(names[i]);
    std::free(names);
    if (!s.ok()) return s;
  } else {
    for (const std::string& address : impl->options.listen) {
      Status s;
      if (address.rfind("unix:", 0) == 0) {
        s = impl->AddUnixListener(address.substr(5));
      } else if (address.rfind("tcp:", 0) == 0) {
        s = impl->AddTcpListener(address.substr(4));
      } else if (address.rfind("http:", 0) == 0) {
        Expected<Impl::BoundTcp> bound = Impl::BindTcp("http", address.substr(5));
        s = bound.ok() ? impl->AddWebListener(std::move(*bound)) : bound.status();
      } else {
        s = InvalidArgument("unknown listen address '" + address + "' (use unix:PATH, tcp:HOST:PORT or http:HOST:PORT)");
      }
      if (!s.ok()) return s;
    }
  }
  for (const Listener& l : impl->listeners) impl->Log("listening on " + l.address);
  for (const WebListener& l : impl->web_listeners) impl->web_addresses.push_back(l.address);
  if (Status s = impl->StartGateway(); !s.ok()) return s;
  Impl* raw = impl.get();
  if (impl->options.own_thread) impl->thread = std::thread([raw] { raw->Loop(); });
  return std::unique_ptr<Server>(new Server(std::move(impl)));
}

int Server::RunOnce(int timeout_ms) {
  if (impl_->options.own_thread) return 0;
  return impl_->Turn(timeout_ms);
}

Status Server::SetToken(std::string token) {
  const bool tcp = std::any_of(impl_->listeners.begin(), impl_->listeners.end(), [](const Listener& l) { return l.tcp; });
  if (tcp && token.empty()) return InvalidArgument("TCP listeners need a token; keeping the current one");
  std::lock_guard lock(impl_->options_mutex);
  impl_->options.token = std::move(token);
  return Status::Ok();
}

void Server::SetSession(std::string session_id, std::string source_uri) {
  std::lock_guard lock(impl_->options_mutex);
  impl_->options.session_id = std::move(session_id);
  impl_->options.source_uri = std::move(source_uri);
}

void Server::ResetMap() {
  {
    std::lock_guard lock(impl_->inbox_mutex);
    impl_->inbox_deltas.clear();  // the old map's: they apply to nothing now
    impl_->inbox_map_replaced = true;
  }
  impl_->Wake();
}

void Server::PublishPose(v1::FramePose pose) {
  {
    std::lock_guard lock(impl_->inbox_mutex);
    impl_->QueueFrameMessage([&](v1::Envelope& e) { *e.mutable_frame_pose() = std::move(pose); });
  }
  impl_->Wake();
}

void Server::PublishTracks(v1::TrackBatch tracks) {
  {
    std::lock_guard lock(impl_->inbox_mutex);
    impl_->QueueFrameMessage([&](v1::Envelope& e) { *e.mutable_track_batch() = std::move(tracks); });
  }
  impl_->Wake();
}

void Server::PublishMapDelta(v1::MapDelta delta) {
  {
    std::lock_guard lock(impl_->inbox_mutex);
    impl_->inbox_deltas.push_back(std::move(delta));
    // The loop drains often; this bound only matters if it stalls. Subscribers then get a snapshot.
    while (impl_->inbox_deltas.size() > 1024) impl_->inbox_deltas.pop_front();
  }
  impl_->Wake();
}

void Server::PublishStats(v1::Stats stats) {
  {
    std::lock_guard lock(impl_->inbox_mutex);
    impl_->inbox_stats = std::move(stats);
  }
  impl_->Wake();
}

void Server::PublishPreview(v1::Preview preview) {
  {
    std::lock_guard lock(impl_->inbox_mutex);
    impl_->inbox_preview = std::move(preview);
  }
  impl_->Wake();
}

bool Server::WantsPreviews() const { return impl_->preview_subscribers.load() > 0; }

void Server::PublishEvent(v1::Event event) {
  {
    std::lock_guard lock(impl_->inbox_mutex);
    impl_->inbox_events.push_back(std::move(event));
    while (impl_->inbox_events.size() > 256) impl_->inbox_events.pop_front();
  }
  impl_->Wake();
}

Status Server::AdoptClient(int fd, bool require_token, std::string peer) {
  return impl_->Adopt(fd, require_token, std::move(peer));
}

std::vector<std::string> Server::listening() const {
  std::vector<std::string> out;
  for (const Listener& l : impl_->listeners) out.push_back(l.address);
  out.insert(out.end(), impl_->web_addresses.begin(), impl_->web_addresses.end());
  return out;
}

ServerStats Server::Stats() const {
  std::lock_guard lock(impl_->stats_mutex);
  return impl_->stats;
}

}  // namespace parasight::server
