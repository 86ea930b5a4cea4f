// parasight subscribe: what a running parasightd streams, as JSON lines.

#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <map>
#include <sstream>
#include <string>

#include <google/protobuf/util/json_util.h>

#include "client_connection.h"
#include "commands.h"
#include "parasight/proto/framing.h"
#include "parasight_version.h"

namespace parasight::cli {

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
  sub->add_option("--streams", args->streams, "comma-separated: poses, tracks, map, stats, events, preview")->capture_default_str();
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
                                                                 {"events", v1::STREAM_EVENTS}, {"preview", v1::STREAM_PREVIEW}};
      auto it = kStreams.find(name);
      if (it == kStreams.end()) {
        std::fprintf(stderr, "parasight subscribe: unknown stream '%s' (poses, tracks, map, stats, events, preview)\n", name.c_str());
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
    proto::MessageDecoder decoder;
    v1::Envelope message;
    if (Status s = Greet(*fd, &decoder, "parasight subscribe", args->token); !s.ok()) {
      std::fprintf(stderr, "parasight subscribe: %s\n", s.message().c_str());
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
