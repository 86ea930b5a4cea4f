// parasight subscribe: what a running parasightd streams, as JSON lines.

#include <netdb.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <map>
#include <sstream>
#include <string>

#include <google/protobuf/util/json_util.h>

#include "commands.h"
#include "parasight/proto/framing.h"
#include "parasight_version.h"

namespace parasight::cli {
namespace {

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

}  // namespace

Runner RegisterSubscribe(CLI::App& app) {
  struct Args {
    std::string socket;
    std::string tcp;
    std::string token;
    std::string streams = "poses,tracks,map,stats,events";
    std::int64_t count = 0;
    double idle_seconds = 10;
    std::uint32_t decimation = 1;
  };
  auto args = std::make_shared<Args>();
  CLI::App* sub = app.add_subcommand(
      "subscribe",
      "Connect to a running parasightd and print what it streams as JSON lines, one per message\n"
      "(the parasight.v1.Envelope in protobuf's JSON mapping, field names as in the .proto).");
  auto* socket = sub->add_option("--socket", args->socket, "the daemon's Unix socket");
  auto* tcp = sub->add_option("--tcp", args->tcp, "HOST:PORT of a TCP listener (needs --token)");
  socket->excludes(tcp);
  sub->add_option("--token", args->token, "token for TCP listeners");
  sub->add_option("--streams", args->streams, "comma-separated: poses, tracks, map, stats, events")->capture_default_str();
  sub->add_option("--count,-n", args->count, "exit after N streamed messages (0 = until the daemon closes)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--idle", args->idle_seconds, "exit 0 after this many seconds without a message")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--decimation", args->decimation, "every n-th pose and track batch")->check(CLI::Range(1, 10000));
  return [args] {
    if (args->socket.empty() && args->tcp.empty()) {
      std::fprintf(stderr, "parasight subscribe: give --socket PATH or --tcp HOST:PORT\n");
      return kExitUsage;
    }
    v1::Envelope subscribe;
    std::istringstream names(args->streams);
    for (std::string name; std::getline(names, name, ',');) {
      static const std::map<std::string, v1::Stream> kStreams = {{"poses", v1::STREAM_POSES}, {"tracks", v1::STREAM_TRACKS},
                                                                 {"map", v1::STREAM_MAP},     {"stats", v1::STREAM_STATS},
                                                                 {"events", v1::STREAM_EVENTS}};
      auto it = kStreams.find(name);
      if (it == kStreams.end()) {
        std::fprintf(stderr, "parasight subscribe: unknown stream '%s' (poses, tracks, map, stats, events)\n", name.c_str());
        return kExitUsage;
      }
      subscribe.mutable_subscribe()->add_streams(it->second);
    }
    subscribe.mutable_subscribe()->set_decimation(args->decimation);
    Expected<int> fd = Connect(args->socket, args->tcp);
    if (!fd.ok()) {
      std::fprintf(stderr, "parasight subscribe: %s\n", fd.status().message().c_str());
      return fd.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
    }
    v1::Envelope hello;
    hello.mutable_hello()->mutable_version()->set_major(proto::kProtocolMajor);
    hello.mutable_hello()->mutable_version()->set_minor(proto::kProtocolMinor);
    hello.mutable_hello()->set_client_name(std::string("parasight subscribe ") + PARASIGHT_VERSION);
    hello.mutable_hello()->set_token(args->token);
    proto::MessageDecoder decoder;
    v1::Envelope message;
    if (Status s = proto::WriteEnvelope(*fd, hello); !s.ok()) {
      std::fprintf(stderr, "parasight subscribe: %s\n", s.ToString().c_str());
      return kExitFailure;
    }
    if (Status s = proto::ReadEnvelope(*fd, &decoder, &message, 5000); !s.ok() || !message.has_welcome()) {
      std::fprintf(stderr, "parasight subscribe: the daemon refused: %s\n",
                   message.has_error() ? message.error().message().c_str() : s.ToString().c_str());
      ::close(*fd);
      return kExitFailure;
    }
    (void)proto::WriteEnvelope(*fd, subscribe);
    google::protobuf::util::JsonPrintOptions json;
    json.preserve_proto_field_names = true;
    std::string line;
    std::int64_t printed = 0;
    int result = kExitOk;
    while (args->count == 0 || printed < args->count) {
      const Status s = proto::ReadEnvelope(*fd, &decoder, &message, static_cast<int>(args->idle_seconds * 1000));
      if (!s.ok()) {
        if (s.code() != StatusCode::kEndOfStream && s.code() != StatusCode::kTimeout) {
          std::fprintf(stderr, "parasight subscribe: %s\n", s.ToString().c_str());
          result = kExitFailure;
        }
        break;
      }
      line.clear();
      (void)google::protobuf::util::MessageToJsonString(message, &line, json);
      std::fwrite(line.data(), 1, line.size(), stdout);
      std::fputc('\n', stdout);
      std::fflush(stdout);
      if (message.has_error()) {
        result = kExitFailure;
        break;
      }
      ++printed;
    }
    ::close(*fd);
    return result;
  };
}

}  // namespace parasight::cli
