// parasightd: reads a camera (or a replay, or the synthetic camera), tracks features, and streams
// tracks, poses and (with the reconstruction stage) the map to clients over parasight.v1.

#include <sys/stat.h>
#include <systemd/sd-daemon.h>

#include <unistd.h>

#include <atomic>
#include <csignal>
#include <ctime>
#include <optional>
#include <cstdio>
#include <fstream>
#include <map>
#include <set>
#include <string>
#include <thread>

#include <CLI/CLI.hpp>
#include <yaml-cpp/yaml.h>

#include "parasight/capture/open_source.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/io/map_files.h"
#include "parasight/pipeline/pipeline.h"
#include "parasight/pipeline/server_publisher.h"
#include "parasight/server/server.h"
#include "parasight_version.h"

namespace {

using namespace parasight;

volatile std::sig_atomic_t g_stop = 0;
volatile std::sig_atomic_t g_reload = 0;
void OnStop(int) { g_stop = 1; }
void OnReload(int) { g_reload = 1; }

struct Config {
  std::string source = std::string(capture::kDefaultSourceUri);
  std::vector<std::string> listen;
  std::string token;
  mode_t unix_mode = 0660;
  std::string group;
  tracking::TrackerOptions tracker;
  std::string session_dir;   // sessions are written under it (empty: not persisted)
  std::string calibration;   // OpenCV calibration YAML (empty: synthetic truth or a guess)
  bool map = true;           // reconstruction on
  int window = 0, overlap = 0;  // 0: the pipeline's defaults
};

// Reads the YAML configuration; every key is checked, so a typo is an error rather than a default.
Status LoadConfig(const std::string& path, Config* config) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::Exception& e) {
    return InvalidArgument(path + ": " + e.what());
  }
  if (!root.IsMap()) return InvalidArgument(path + ": the configuration must be a mapping of keys to values");
  static const std::set<std::string> kKeys = {"source", "listen", "token", "token_file", "unix_mode", "group",
                                              "tracker", "session_dir", "calibration", "map"};
  try {
    for (const auto& item : root) {
      const std::string key = item.first.as<std::string>();
      if (kKeys.count(key) == 0) {
        return InvalidArgument(path + ": unknown key '" + key +
                               "' (known: source, listen, token, token_file, unix_mode, group, tracker, session_dir, calibration, map)");
      }
    }
    if (root["source"]) config->source = root["source"].as<std::string>();
    if (root["listen"]) {
      config->listen.clear();
      if (root["listen"].IsSequence()) {
        for (const auto& l : root["listen"]) config->listen.push_back(l.as<std::string>());
      } else {
        config->listen.push_back(root["listen"].as<std::string>());
      }
    }
    if (root["token"]) config->token = root["token"].as<std::string>();
    if (root["token_file"]) {
      std::ifstream in(root["token_file"].as<std::string>());
      if (!in) return InvalidArgument(path + ": cannot read token_file " + root["token_file"].as<std::string>());
      std::getline(in, config->token);
    }
    if (root["unix_mode"]) {
      const std::string mode = root["unix_mode"].as<std::string>();
      char* end = nullptr;
      const long value = std::strtol(mode.c_str(), &end, 8);
      if (mode.empty() || *end != '\0' || value < 0 || value > 0777) {
        return InvalidArgument(path + ": unix_mode must be octal like 0660, not '" + mode + "'");
      }
      config->unix_mode = static_cast<mode_t>(value);
    }
    if (root["group"]) config->group = root["group"].as<std::string>();
    if (const YAML::Node t = root["tracker"]) {
      static const std::set<std::string> kTrackerKeys = {"window", "levels", "min_features", "max_features"};
      for (const auto& item : t) {
        if (kTrackerKeys.count(item.first.as<std::string>()) == 0) {
          return InvalidArgument(path + ": unknown tracker key '" + item.first.as<std::string>() +
                                 "' (known: window, levels, min_features, max_features)");
        }
      }
      if (t["window"]) config->tracker.window = t["window"].as<int>();
      if (t["levels"]) config->tracker.pyramid_levels = t["levels"].as<int>();
      if (t["min_features"]) config->tracker.min_features = t["min_features"].as<int>();
      if (t["max_features"]) config->tracker.max_features = t["max_features"].as<int>();
    }
    if (root["session_dir"]) config->session_dir = root["session_dir"].as<std::string>();
    if (root["calibration"]) config->calibration = root["calibration"].as<std::string>();
    if (const YAML::Node m = root["map"]) {
      static const std::set<std::string> kMapKeys = {"enabled", "window", "overlap"};
      for (const auto& item : m) {
        if (kMapKeys.count(item.first.as<std::string>()) == 0) {
          return InvalidArgument(path + ": unknown map key '" + item.first.as<std::string>() + "' (known: enabled, window, overlap)");
        }
      }
      if (m["enabled"]) config->map = m["enabled"].as<bool>();
      if (m["window"]) config->window = m["window"].as<int>();
      if (m["overlap"]) config->overlap = m["overlap"].as<int>();
    }
  } catch (const YAML::Exception& e) {
    return InvalidArgument(path + ": " + e.what());
  }
  if (config->window != 0 && (config->window < 4 || config->window > 200)) return InvalidArgument(path + ": map.window must be 4-200");
  if (config->overlap != 0 && (config->overlap < 1 || config->overlap >= std::max(config->window, 12))) {
    return InvalidArgument(path + ": map.overlap must be at least 1 and smaller than map.window");
  }
  const auto& k = config->tracker;
  if (k.window % 2 == 0 || k.window < 5 || k.window > 31) return InvalidArgument(path + ": tracker.window must be odd, 5-31");
  if (k.pyramid_levels < 1 || k.pyramid_levels > 8) return InvalidArgument(path + ": tracker.levels must be 1-8");
  if (k.min_features < 1 || k.min_features > k.max_features) {
    return InvalidArgument(path + ": tracker.min_features must be between 1 and max_features");
  }
  return Status::Ok();
}

// A session id that sorts by start time and is unique per process: 20261213-161852-4711.
std::string NewSessionId() {
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char b[64];
  std::strftime(b, sizeof(b), "%Y%m%d-%H%M%S", &tm);
  return std::string(b) + "-" + std::to_string(::getpid());
}

std::string SessionJson(const std::string& id, const std::string& source, const v1::MapSnapshot& map, bool final) {
  char b[512];
  const double fx = map.cameras_size() > 0 ? map.cameras(map.cameras_size() - 1).intrinsics().fx() : 0.0;
  std::snprintf(b, sizeof(b),
                "{\n  \"session_id\": \"%s\",\n  \"map_version\": %llu,\n  \"cameras\": %d,\n  \"points\": %d,\n"
                "  \"focal_px\": %.6g,\n  \"final\": %s,\n  \"source\": ",
                id.c_str(), static_cast<unsigned long long>(map.version()), map.cameras_size(), map.points_size(), fx,
                final ? "true" : "false");
  std::string json = b;
  json += "\"";
  for (char c : source) {
    if (c == '"' || c == '\\') json += '\\';
    json += c;
  }
  return json + "\"\n}\n";
}

// Answers ControlRequests from the newest map; everything else is refused with a reason.
v1::ControlReply AnswerControl(const v1::ControlRequest& request, v1::Error* error, const pipeline::MapBoard& board) {
  v1::ControlReply reply;
  switch (request.request_case()) {
    case v1::ControlRequest::kExport: {
      const v1::ExportFormat format = request.export_().format();
      Expected<std::vector<io::NamedFile>> files = io::MapFiles(*board.Get(), format);
      if (!files.ok()) {
        error->set_code(files.status().code() == StatusCode::kUnavailable ? v1::ERROR_UNAVAILABLE : v1::ERROR_INVALID_ARGUMENT);
        error->set_message(files.status().message());
        return reply;
      }
      reply.mutable_exported()->set_format(format);
      for (io::NamedFile& f : *files) {
        v1::ExportedFile* out = reply.mutable_exported()->add_files();
        out->set_name(f.name);
        out->set_content(std::move(f.content));
      }
      return reply;
    }
    case v1::ControlRequest::kGetMapSnapshot:
      *reply.mutable_snapshot() = *board.Get();
      return reply;
    default:
      error->set_code(v1::ERROR_UNAVAILABLE);
      error->set_message("this parasightd serves one session on its configured source; it answers export and "
                         "get_map_snapshot (list sources with `parasight sources`, restart to change the source)");
      return reply;
  }
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{
      "parasightd: reads a camera, tracks features and streams tracks, poses and the map to clients\n"
      "over the parasight.v1 protocol (proto/parasight.proto) on Unix and TCP sockets.\n"
      "Stops cleanly on SIGTERM or SIGINT after solving and writing the final map; SIGHUP re-reads\n"
      "the configuration and applies a new TCP token; tells systemd READY, STATUS and WATCHDOG."};
  app.set_version_flag("--version", std::string("parasightd ") + PARASIGHT_VERSION);
  std::string config_path, source, token;
  std::vector<std::string> listen;
  bool exit_when_done = false;
  app.add_option("--config,-c", config_path,
                 "YAML configuration (keys: source, listen, token, token_file, unix_mode, group, tracker, session_dir, "
                 "calibration, map; see systemd/example.yaml)")
      ->check(CLI::ExistingFile);
  app.add_option("--source,-s", source, "source URI; overrides the configuration (default synthetic:object)");
  app.add_option("--listen,-l", listen, "unix:PATH or tcp:HOST:PORT, repeatable; overrides the configuration");
  app.add_option("--token", token, "token TCP clients must present (overrides the configuration)");
  std::string session_dir, calib;
  bool no_map = false;
  app.add_flag("--exit-when-done", exit_when_done, "exit once a finite source (replay, synthetic) has been processed and its final map written");
  app.add_option("--session-dir", session_dir,
                 "write each session's map under DIR/<session id>/ after every solved block (map.pb, points.ply, "
                 "poses.tum, colmap/, session.json; each file replaced atomically)");
  app.add_option("--calib", calib, "OpenCV camera-calibration YAML for the source (default: the synthetic camera's own, "
                                   "otherwise a 50-degree guess refined by the reconstruction)")
      ->check(CLI::ExistingFile);
  app.add_flag("--no-map", no_map, "track and stream tracks only: no reconstruction, every pose POSE_INITIALISING");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  Config config;
  if (!config_path.empty()) {
    if (Status s = LoadConfig(config_path, &config); !s.ok()) {
      std::fprintf(stderr, "parasightd: %s\n", s.ToString().c_str());
      return 2;
    }
  }
  if (!source.empty()) config.source = source;
  if (!listen.empty()) config.listen = listen;
  if (!token.empty()) config.token = token;
  if (!session_dir.empty()) config.session_dir = session_dir;
  if (!calib.empty()) config.calibration = calib;
  if (no_map) config.map = false;
  std::optional<Intrinsics> intrinsics;
  if (!config.calibration.empty()) {
    Expected<std::string> yaml = io::ReadWholeFile(config.calibration);
    Expected<Intrinsics> parsed = yaml.ok() ? io::ParseOpenCvCalibration(*yaml) : Expected<Intrinsics>(yaml.status());
    if (!parsed.ok()) {
      std::fprintf(stderr, "parasightd: %s: %s\n", config.calibration.c_str(), parsed.status().message().c_str());
      return 2;
    }
    intrinsics = *parsed;
  }
  const std::string session_id = NewSessionId();
  const std::string session_path = config.session_dir.empty() ? "" : config.session_dir + "/" + session_id;
  if (config.listen.empty() && sd_listen_fds(0) <= 0) {
    std::fprintf(stderr, "parasightd: nothing to listen on: give --listen unix:PATH (or run under systemd socket activation)\n");
    return 2;
  }

  Expected<std::unique_ptr<capture::FrameSource>> opened = capture::OpenSource(config.source);
  if (!opened.ok()) {
    std::fprintf(stderr, "parasightd: %s\n", opened.status().ToString().c_str());
    return opened.status().code() == StatusCode::kInvalidArgument ? 2 : 1;
  }
  server::ServerOptions server_options;
  server_options.listen = config.listen;
  server_options.token = config.token;
  server_options.unix_mode = config.unix_mode;
  server_options.unix_group = config.group;
  server_options.server_name = std::string("parasightd ") + PARASIGHT_VERSION;
  server_options.source_uri = config.source;
  server_options.session_id = session_id;
  pipeline::MapBoard board;
  Expected<std::unique_ptr<server::Server>> server = server::Server::Start(
      server_options,
      [&board](const v1::ControlRequest& request, v1::Error* error) { return AnswerControl(request, error, board); },
      [&board] { return *board.Get(); });
  if (!server.ok()) {
    std::fprintf(stderr, "parasightd: %s\n", server.status().ToString().c_str());
    return 1;
  }
  // The session directory is rewritten after every block (on the recon thread): a crash leaves the
  // map of the last finished block, a clean stop the final one.
  std::atomic<bool> session_write_failed{false};
  pipeline::ServerPublisher publisher(server->get(), &board, [&](const v1::MapSnapshot& map, bool final) {
    if (session_path.empty()) return;
    const Status s = io::WriteSessionDirectory(session_path, map, SessionJson(session_id, config.source, map, final));
    if (!s.ok() && !session_write_failed.exchange(true)) {
      std::fprintf(stderr, "parasightd: cannot write the session directory: %s\n", s.ToString().c_str());
    }
  });
  pipeline::PipelineOptions pipeline_options;
  pipeline_options.tracker = config.tracker;
  pipeline_options.reconstruct = config.map;
  pipeline_options.intrinsics = intrinsics;
  if (config.window != 0) pipeline_options.mapper.windows.window = config.window;
  if (config.overlap != 0) pipeline_options.mapper.windows.overlap = config.overlap;
  if (pipeline_options.mapper.windows.overlap >= pipeline_options.mapper.windows.window) {
    std::fprintf(stderr, "parasightd: map.overlap must be smaller than map.window\n");
    return 2;
  }
  // Created once the source is open, so a daemon that cannot start leaves no empty session behind.
  if (!session_path.empty()) {
    if (Status s = io::EnsureDirectory(session_path); !s.ok()) {
      std::fprintf(stderr, "parasightd: session directory: %s\n", s.ToString().c_str());
      return 1;
    }
  }
  pipeline::Pipeline pipeline(std::move(*opened), pipeline_options, &publisher);
  if (Status s = pipeline.Start(); !s.ok()) {
    std::fprintf(stderr, "parasightd: cannot start %s: %s\n", config.source.c_str(), s.ToString().c_str());
    return 1;
  }
  std::signal(SIGTERM, OnStop);
  std::signal(SIGINT, OnStop);
  std::signal(SIGHUP, OnReload);
  std::signal(SIGPIPE, SIG_IGN);
  sd_notify(0, "READY=1");
  std::fprintf(stderr, "parasightd: serving %s as session %s%s%s\n", config.source.c_str(), session_id.c_str(),
               session_path.empty() ? "" : " in ", session_path.c_str());
  std::uint64_t watchdog_usec = 0;
  const bool watchdog = sd_watchdog_enabled(0, &watchdog_usec) > 0;
  auto last_status = std::chrono::steady_clock::now();
  while (g_stop == 0) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    if (watchdog) sd_notify(0, "WATCHDOG=1");
    if (g_reload != 0) {
      g_reload = 0;
      // What can change while running: the TCP token. The rest needs a restart; say so.
      Config fresh;
      const Status s = config_path.empty() ? Status::Ok() : LoadConfig(config_path, &fresh);
      if (!s.ok()) {
        std::fprintf(stderr, "parasightd: SIGHUP: configuration refused, nothing changed: %s\n", s.ToString().c_str());
      } else if (config_path.empty()) {
        std::fprintf(stderr, "parasightd: SIGHUP: no --config file to reload\n");
      } else {
        std::string applied = "nothing to change";
        if (token.empty() && fresh.token != config.token) {  // a --token flag overrides the file
          const Status t = (*server)->SetToken(fresh.token);
          applied = t.ok() ? "token replaced" : "token not replaced: " + t.message();
          if (t.ok()) config.token = fresh.token;
        }
        std::fprintf(stderr, "parasightd: SIGHUP: configuration valid; %s; source, listeners, tracker, map and session "
                     "settings take effect on restart\n", applied.c_str());
      }
    }
    const pipeline::PipelineStats stats = pipeline.Stats();
    if (std::chrono::steady_clock::now() - last_status > std::chrono::seconds(2)) {
      last_status = std::chrono::steady_clock::now();
      const std::string status = "STATUS=" + std::to_string(stats.frames_tracked) + " frames, " +
                                 std::to_string(static_cast<int>(stats.frames_per_second)) + " fps, " +
                                 std::to_string(stats.features_alive) + " features, " +
                                 std::to_string((*server)->Stats().clients) + " clients";
      sd_notify(0, status.c_str());
    }
    if (stats.finished && exit_when_done) {
      std::this_thread::sleep_for(std::chrono::milliseconds(500));  // let subscribers drain
      break;
    }
  }
  sd_notify(0, "STOPPING=1");
  if (!pipeline.Stats().finished) std::fprintf(stderr, "parasightd: stopping: solving the final map\n");
  pipeline.Stop();  // the recon thread writes the final map before it returns
  const pipeline::PipelineStats stats = pipeline.Stats();
  std::fprintf(stderr,
               "parasightd: stopped after %llu frames (%llu dropped); poses %llu tracking, %llu lost, %llu initialising; "
               "map v%llu: %llu cameras, %llu points, %llu/%llu blocks accepted, focal %.1f px%s%s\n",
               static_cast<unsigned long long>(stats.frames_tracked), static_cast<unsigned long long>(stats.frames_dropped),
               static_cast<unsigned long long>(stats.poses_tracking), static_cast<unsigned long long>(stats.poses_lost),
               static_cast<unsigned long long>(stats.poses_initialising), static_cast<unsigned long long>(stats.map_version),
               static_cast<unsigned long long>(stats.map_cameras), static_cast<unsigned long long>(stats.map_points),
               static_cast<unsigned long long>(stats.blocks_accepted), static_cast<unsigned long long>(stats.blocks_solved),
               stats.focal_px, stats.last_error.empty() ? "" : "; ", stats.last_error.c_str());
  const server::ServerStats served = (*server)->Stats();
  std::fprintf(stderr,
               "parasightd: served %llu clients (%llu refused), %.1f MB sent, %llu poses/track batches superseded "
               "for slow clients, %llu map snapshots\n",
               static_cast<unsigned long long>(served.accepted), static_cast<unsigned long long>(served.refused),
               static_cast<double>(served.bytes_sent) / 1e6, static_cast<unsigned long long>(served.superseded),
               static_cast<unsigned long long>(served.snapshots_sent));
  return 0;
}
