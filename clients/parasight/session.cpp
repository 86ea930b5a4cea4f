// parasight session: control requests to a running parasightd (list its sources, start, stop or
// reset its session), with --wait to return only once the daemon has done it.

#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <string>
#include <vector>

#include "client_connection.h"
#include "commands.h"

namespace parasight::cli {
namespace {

struct SessionArgs {
  std::string action, uri, socket, tcp, token;
  bool wait = false;
  int timeout_s = 300;
};

void PrintSession(const v1::ControlReply::SessionState& s, const char* what) {
  std::printf("session %s %s%s%s\n", s.session_id().empty() ? "(none)" : s.session_id().c_str(), what,
              s.source_uri().empty() ? "" : " on ", s.source_uri().c_str());
}

// Reads events until one names `session` as started (or stopped); false on timeout or a warning
// that the reset's new session could not start.
// `early`: events that arrived before the reply.
bool WaitForEvent(int fd, proto::MessageDecoder* decoder, std::vector<v1::Envelope> early, const std::string& session,
                  bool started, int timeout_s) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(timeout_s);
  std::size_t next_early = 0;
  while (std::chrono::steady_clock::now() < end) {
    v1::Envelope e;
    if (next_early < early.size()) {
      e = early[next_early++];
    } else {
      const Status s = proto::ReadEnvelope(fd, decoder, &e, 1000);
      if (s.code() == StatusCode::kTimeout) continue;
      if (!s.ok()) {
        std::fprintf(stderr, "parasight session: %s\n", s.message().c_str());
        return false;
      }
    }
    if (!e.has_event()) continue;
    const v1::Event& event = e.event();
    if (started && event.session_started() == session) return true;
    if (!started && event.session_stopped() == session) return true;
    if (started && event.has_warning() && event.warning().rfind("reset:", 0) == 0) {
      std::fprintf(stderr, "parasight session: %s\n", event.warning().c_str());
      return false;
    }
  }
  std::fprintf(stderr, "parasight session: no word from the daemon within %d s\n", timeout_s);
  return false;
}

int RunSession(const SessionArgs& args) {
  Expected<int> fd = Connect(args.socket, args.tcp);
  if (!fd.ok()) {
    std::fprintf(stderr, "parasight session: %s\n", fd.status().message().c_str());
    return fd.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
  }
  proto::MessageDecoder decoder;
  if (Status s = Greet(*fd, &decoder, "parasight session", args.token); !s.ok()) {
    std::fprintf(stderr, "parasight session: %s\n", s.message().c_str());
    ::close(*fd);
    return kExitFailure;
  }
  if (args.wait) {  // events first, so the one this request causes cannot be missed
    v1::Envelope subscribe;
    subscribe.mutable_subscribe()->add_streams(v1::STREAM_EVENTS);
    if (Status s = proto::WriteEnvelope(*fd, subscribe); !s.ok()) {
      std::fprintf(stderr, "parasight session: %s\n", s.message().c_str());
      ::close(*fd);
      return kExitFailure;
    }
  }
  v1::ControlRequest request;
  if (args.action == "sources") request.mutable_list_sources();
  if (args.action == "start") request.mutable_start_session()->set_source_uri(args.uri);
  if (args.action == "stop") request.mutable_stop_session();
  if (args.action == "reset") request.mutable_reset();
  std::vector<v1::Envelope> early;
  Expected<v1::ControlReply> reply =
      Ask(*fd, &decoder, std::move(request), 1, 30000, [&](const v1::Envelope& e) { early.push_back(e); });
  if (!reply.ok()) {
    std::fprintf(stderr, "parasight session %s: %s\n", args.action.c_str(), reply.status().message().c_str());
    ::close(*fd);
    return reply.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
  }
  int code = kExitOk;
  if (reply->has_sources()) {
    for (const v1::SourceDescription& d : reply->sources().sources()) {
      std::printf("%-40s %-9s %s%s%s\n", d.uri().c_str(), d.backend().c_str(), d.name().c_str(),
                  d.formats().empty() ? "" : "  ", d.formats().c_str());
    }
  } else if (reply->has_session()) {
    const v1::ControlReply::SessionState& s = reply->session();
    if (args.action == "stop") {
      PrintSession(s, args.wait ? "stopping: solving its final map" : "stopping (its final map is solved and written next)");
      if (args.wait && !s.session_id().empty() && !WaitForEvent(*fd, &decoder, early, s.session_id(), false, args.timeout_s)) code = kExitFailure;
      if (code == kExitOk && args.wait) PrintSession(s, "stopped");
    } else {
      PrintSession(s, args.action == "reset" ? "replaces the dropped one" : "running");
      if (args.wait && args.action == "reset" && !WaitForEvent(*fd, &decoder, early, s.session_id(), true, args.timeout_s)) code = kExitFailure;
      if (code == kExitOk && args.wait && args.action == "reset") PrintSession(s, "running");
    }
  }
  ::close(*fd);
  return code;
}

}  // namespace

Runner RegisterSession(CLI::App& app) {
  auto args = std::make_shared<SessionArgs>();
  CLI::App* sub = app.add_subcommand(
      "session",
      "Control a running parasightd:\n"
      "  sources      the sources it can open (V4L2, libcamera, synthetic), with their URIs\n"
      "  start [URI]  start a session (on URI, default the configured source) when none runs\n"
      "  stop         stop the session; its final map is solved and written (--wait: until done)\n"
      "  reset        drop the session's map and start a new session on the same source");
  sub->add_option("action", args->action, "sources, start, stop or reset")
      ->required()
      ->check(CLI::IsMember({"sources", "start", "stop", "reset"}));
  sub->add_option("uri", args->uri, "for start: the source URI (default: the daemon's configured source)");
  auto* socket = sub->add_option("--socket", args->socket, "the daemon's Unix socket");
  auto* tcp = sub->add_option("--tcp", args->tcp, "HOST:PORT of a TCP listener (needs --token)");
  socket->excludes(tcp);
  sub->add_option("--token", args->token, "token for TCP listeners");
  sub->add_flag("--wait", args->wait, "for stop and reset: return once the daemon says the session stopped (or started)");
  sub->add_option("--timeout", args->timeout_s, "seconds --wait waits")->capture_default_str()->check(CLI::PositiveNumber);
  return [args] {
    if (args->socket.empty() && args->tcp.empty()) {
      std::fprintf(stderr, "parasight session: give --socket PATH or --tcp HOST:PORT\n");
      return kExitUsage;
    }
    if (!args->uri.empty() && args->action != "start") {
      std::fprintf(stderr, "parasight session: only start takes a URI\n");
      return kExitUsage;
    }
    return RunSession(*args);
  };
}

}  // namespace parasight::cli
