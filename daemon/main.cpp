// parasightd: reads a camera (or a replay, or the synthetic camera), tracks features, and streams
// tracks, poses and (with the reconstruction stage) the map to clients over parasight.v1.

#include <sys/stat.h>
#include <systemd/sd-daemon.h>

#include <algorithm>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#include <CLI/CLI.hpp>
#include <yaml-cpp/yaml.h>

#include "parasight/common/allocation.h"
#include "parasight/capture/open_source.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/io/web_root.h"
#include "parasight/pipeline/pipeline.h"
#include "parasight/server/server.h"
#include "parasight_version.h"
#include "sessions.h"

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
  std::size_t max_clients = server::ServerOptions{}.max_clients;
  double handshake_timeout_s = server::ServerOptions{}.handshake_timeout_s;
  tracking::TrackerOptions tracker;
  std::string web_root;      // the viewer's files for http: listeners (empty: the installed ones)
  std::string session_dir;   // sessions are written under it (empty: not persisted)
  std::string calibration;   // OpenCV calibration YAML (empty: synthetic truth or a guess)
  bool refine_calibration = false;  // release the calibration's intrinsics in the map's refinements
  bool scale_calibration = false;   // scale a calibration of another size (same aspect) to the source's
  bool map = true;           // reconstruction on
  int window = 0, overlap = 0;  // 0: the pipeline's defaults
  int keyframe_interval = 0;
  double min_track_survival = -1;
  int bootstrap_window = -1;  // -1: the pipeline's default
  // refinement: 0 (or -1 for release_focal_after_blocks) keeps the pipeline's default.
  int block_iterations = 0, local_blocks = 0, local_iterations = 0, final_iterations = 0;
  int release_focal_after_blocks = -1;
  bool start_session = true;  // false: wait for a start_session control request
};

// A configuration value of the wrong type, named by its key (yaml-cpp itself says only "bad
// conversion" and a position).
struct ConfigValueError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

template <typename T>
const char* TypeName() {
  if constexpr (std::is_same_v<T, bool>) return "true or false";
  if constexpr (std::is_same_v<T, int>) return "an integer";
  if constexpr (std::is_same_v<T, double>) return "a number";
  return "a string";
}

// `node` (the value of `key`) as a T, or a ConfigValueError naming the key, what it wants and where.
template <typename T>
T As(const YAML::Node& node, const std::string& key) {
  try {
    return node.as<T>();
  } catch (const YAML::Exception&) {
    const YAML::Mark mark = node.Mark();
    std::string got = node.IsScalar() ? "'" + node.Scalar() + "'" : node.IsSequence() ? "a list" : node.IsMap() ? "a mapping" : "nothing";
    throw ConfigValueError(key + " must be " + TypeName<T>() + ", not " + got + " (line " + std::to_string(mark.line + 1) +
                           ", column " + std::to_string(mark.column + 1) + ")");
  }
}

// 0.8, not std::to_string's 0.800000.
template <typename T>
std::string ShortNumber(T value) {
  std::ostringstream out;
  out << value;
  return out.str();
}

// Reads `key` of `node` into `out` when present, checking it lies in [lo, hi].
template <typename T>
Status ReadInRange(const YAML::Node& node, const std::string& section, const char* key, T lo, T hi, T* out) {
  if (!node[key]) return Status::Ok();
  const T value = As<T>(node[key], section + "." + key);
  if (value < lo || value > hi) {
    return InvalidArgument(section + "." + key + " must be " + ShortNumber(lo) + "-" + ShortNumber(hi) +
                           ", not " + ShortNumber(value));
  }
  *out = value;
  return Status::Ok();
}

// Refuses keys of `node` not in `known`, naming the ones it knows.
Status CheckKeys(const YAML::Node& node, const std::string& where, const std::vector<std::string>& known) {
  if (!node.IsMap()) return InvalidArgument(where + " must be a mapping of keys to values");
  std::vector<std::string> seen;
  for (const auto& item : node) {
    const std::string key = item.first.as<std::string>();
    const std::string named = where == "top-level" ? key : where + "." + key;
    if (std::find(seen.begin(), seen.end(), key) != seen.end()) {
      // yaml-cpp keeps the first and ignores the rest: say so rather than silently take one.
      return InvalidArgument("'" + named + "' is given twice (line " + std::to_string(item.first.Mark().line + 1) + ")");
    }
    seen.push_back(key);
    if (std::find(known.begin(), known.end(), key) != known.end()) continue;
    std::string list;
    for (const std::string& k : known) list += (list.empty() ? "" : ", ") + k;
    return InvalidArgument("unknown " + where + " key '" + key + "' (known: " + list + ")");
  }
  return Status::Ok();
}

// Reads the YAML configuration; every key is checked, so a typo is an error rather than a default.
Status LoadConfig(const std::string& path, Config* config) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::Exception& e) {
    return InvalidArgument(path + ": " + e.what());
  }
  if (!root.IsMap()) return InvalidArgument(path + ": the configuration must be a mapping of keys to values");
  try {
    if (Status s = CheckKeys(root, "top-level", {"source", "listen", "token", "token_file", "unix_mode", "group", "clients", "tracker",
                                                 "session_dir", "calibration", "refine_calibration", "scale_calibration", "start_session", "map",
                                                 "refinement", "web_root"});
        !s.ok()) {
      return InvalidArgument(path + ": " + s.message());
    }
    if (root["source"]) config->source = As<std::string>(root["source"], "source");
    if (root["web_root"]) config->web_root = As<std::string>(root["web_root"], "web_root");
    if (root["listen"]) {
      config->listen.clear();
      if (root["listen"].IsSequence()) {
        for (const auto& l : root["listen"]) config->listen.push_back(As<std::string>(l, "listen"));
      } else {
        config->listen.push_back(As<std::string>(root["listen"], "listen"));
      }
    }
    if (root["token"]) config->token = As<std::string>(root["token"], "token");
    if (root["token_file"]) {
      std::ifstream in(As<std::string>(root["token_file"], "token_file"));
      if (!in) return InvalidArgument(path + ": cannot read token_file " + As<std::string>(root["token_file"], "token_file"));
      std::getline(in, config->token);
    }
    if (root["unix_mode"]) {
      const std::string mode = As<std::string>(root["unix_mode"], "unix_mode");
      char* end = nullptr;
      const long value = std::strtol(mode.c_str(), &end, 8);
      if (mode.empty() || *end != '\0' || value < 0 || value > 0777) {
        return InvalidArgument(path + ": unix_mode must be octal like 0660, not '" + mode + "'");
      }
      config->unix_mode = static_cast<mode_t>(value);
    }
    if (root["group"]) config->group = As<std::string>(root["group"], "group");
    if (const YAML::Node c = root["clients"]) {
      if (Status s = CheckKeys(c, "clients", {"max_clients", "handshake_timeout_s"}); !s.ok()) return InvalidArgument(path + ": " + s.message());
      if (c["max_clients"]) {
        const int n = As<int>(c["max_clients"], "clients.max_clients");
        if (n < 1 || n > 100000) return InvalidArgument(path + ": clients.max_clients must be 1-100000, not " + std::to_string(n));
        config->max_clients = static_cast<std::size_t>(n);
      }
      if (c["handshake_timeout_s"]) {
        const double t = As<double>(c["handshake_timeout_s"], "clients.handshake_timeout_s");
        if (!(t > 0 && t <= 3600)) return InvalidArgument(path + ": clients.handshake_timeout_s must be in (0, 3600] seconds");
        config->handshake_timeout_s = t;
      }
    }
    if (const YAML::Node t = root["tracker"]) {
      if (Status s = CheckKeys(t, "tracker", {"window", "levels", "min_features", "max_features", "align_to_reference"});
          !s.ok()) {
        return InvalidArgument(path + ": " + s.message());
      }
      // The tracker's own limits (TrackerOptions::IsValid, below, checks them together), under the
      // file's key names.
      for (Status s : {ReadInRange(t, "tracker", "window", 5, 31, &config->tracker.window),
                       ReadInRange(t, "tracker", "levels", 1, 8, &config->tracker.pyramid_levels),
                       ReadInRange(t, "tracker", "min_features", 1, 100000, &config->tracker.min_features),
                       ReadInRange(t, "tracker", "max_features", 1, 100000, &config->tracker.max_features)}) {
        if (!s.ok()) return InvalidArgument(path + ": " + s.message());
      }
      if (config->tracker.window % 2 == 0) {
        return InvalidArgument(path +
                               ": tracker.window must be odd (the feature's window is centred on it), not " +
                               std::to_string(config->tracker.window));
      }
      if (config->tracker.min_features > config->tracker.max_features) {
        return InvalidArgument(
            path + ": tracker.min_features (" + std::to_string(config->tracker.min_features) +
            ") must not exceed tracker.max_features (" + std::to_string(config->tracker.max_features) + ")");
      }
      if (t["align_to_reference"]) config->tracker.align_to_reference = As<bool>(t["align_to_reference"], "tracker.align_to_reference");
    }
    if (root["session_dir"]) config->session_dir = As<std::string>(root["session_dir"], "session_dir");
    if (root["calibration"]) config->calibration = As<std::string>(root["calibration"], "calibration");
    if (root["refine_calibration"]) config->refine_calibration = As<bool>(root["refine_calibration"], "refine_calibration");
    if (root["scale_calibration"]) config->scale_calibration = As<bool>(root["scale_calibration"], "scale_calibration");
    if (root["start_session"]) config->start_session = As<bool>(root["start_session"], "start_session");
    if (const YAML::Node m = root["map"]) {
      if (Status s = CheckKeys(m, "map", {"enabled", "window", "overlap", "keyframe_interval", "min_track_survival", "bootstrap_window"}); !s.ok()) {
        return InvalidArgument(path + ": " + s.message());
      }
      if (m["enabled"]) config->map = As<bool>(m["enabled"], "map.enabled");
      if (m["window"]) config->window = As<int>(m["window"], "map.window");
      if (m["overlap"]) config->overlap = As<int>(m["overlap"], "map.overlap");
      for (Status s : {ReadInRange(m, "map", "keyframe_interval", 0, 30, &config->keyframe_interval),
                       ReadInRange(m, "map", "min_track_survival", 0.0, 1.0, &config->min_track_survival),
                       ReadInRange(m, "map", "bootstrap_window", 0, 1000, &config->bootstrap_window)}) {
        if (!s.ok()) return InvalidArgument(path + ": " + s.message());
      }
    }
    if (const YAML::Node r = root["refinement"]) {
      if (Status s = CheckKeys(r, "refinement", {"block_iterations", "local_blocks", "local_iterations", "final_iterations",
                                                 "release_focal_after_blocks"});
          !s.ok()) {
        return InvalidArgument(path + ": " + s.message());
      }
      for (Status s : {ReadInRange(r, "refinement", "block_iterations", 1, 1000, &config->block_iterations),
                       ReadInRange(r, "refinement", "local_blocks", 1, 100, &config->local_blocks),
                       ReadInRange(r, "refinement", "local_iterations", 1, 1000, &config->local_iterations),
                       ReadInRange(r, "refinement", "final_iterations", 1, 1000, &config->final_iterations),
                       ReadInRange(r, "refinement", "release_focal_after_blocks", 0, 1000, &config->release_focal_after_blocks)}) {
        if (!s.ok()) return InvalidArgument(path + ": " + s.message());
      }
    }
  } catch (const ConfigValueError& e) {
    return InvalidArgument(path + ": " + e.what());
  } catch (const YAML::Exception& e) {
    return InvalidArgument(path + ": " + e.what());
  }
  if (config->window != 0 && (config->window < 4 || config->window > 200)) {
    return InvalidArgument(path + ": map.window must be 4-200 keyframes (0: the default), not " +
                           std::to_string(config->window));
  }
  if (config->overlap != 0 && (config->overlap < 1 || config->overlap >= std::max(config->window, 12))) {
    return InvalidArgument(
        path + ": map.overlap must be at least 1 and smaller than map.window (0: the default), not " +
        std::to_string(config->overlap));
  }
  if (std::string why; !config->tracker.IsValid(&why)) return InvalidArgument(path + ": " + why);
  return Status::Ok();
}

// What the command line overrides in the file.
struct Overrides {
  std::string source, token, session_dir, calibration, web_root;
  std::vector<std::string> listen;
  bool no_map = false, no_start = false;
};

// The file (if any) with the flags applied.
Status ResolveConfig(const std::string& path, const Overrides& flags, Config* config) {
  if (!path.empty()) {
    if (Status s = LoadConfig(path, config); !s.ok()) return s;
  }
  if (!flags.source.empty()) config->source = flags.source;
  if (!flags.listen.empty()) config->listen = flags.listen;
  if (!flags.token.empty()) config->token = flags.token;
  if (!flags.session_dir.empty()) config->session_dir = flags.session_dir;
  if (!flags.calibration.empty()) config->calibration = flags.calibration;
  if (!flags.web_root.empty()) config->web_root = flags.web_root;
  if (flags.no_map) config->map = false;
  if (flags.no_start) config->start_session = false;
  return Status::Ok();
}

// What a session is started with: the configured source, where sessions go, the pipeline's options
// (reading the calibration file).
Status SessionSettings(const Config& config, daemon::SessionsOptions* out) {
  out->configured_source = config.source;
  out->session_root = config.session_dir;
  pipeline::PipelineOptions& p = out->pipeline;
  p = pipeline::PipelineOptions();
  if (!config.calibration.empty()) {
    Expected<Intrinsics> parsed = io::ReadOpenCvCalibration(config.calibration);
    if (!parsed.ok()) return InvalidArgument(config.calibration + ": " + parsed.status().message());
    p.intrinsics = *parsed;
  }
  p.refine_given_intrinsics = config.refine_calibration;
  p.scale_calibration = config.scale_calibration;
  p.tracker = config.tracker;
  p.reconstruct = config.map;
  if (config.window != 0) p.mapper.windows.window = config.window;
  if (config.overlap != 0) p.mapper.windows.overlap = config.overlap;
  p.keyframe_interval = config.keyframe_interval;
  if (config.min_track_survival >= 0) p.mapper.min_track_survival = config.min_track_survival;
  if (config.bootstrap_window >= 0) p.mapper.bootstrap_window = config.bootstrap_window;
  if (config.block_iterations != 0) p.mapper.windows.block_refinement_iterations = config.block_iterations;
  if (config.local_blocks != 0) p.mapper.local_blocks = config.local_blocks;
  if (config.local_iterations != 0) p.mapper.local_iterations = config.local_iterations;
  if (config.final_iterations != 0) p.mapper.final_iterations = config.final_iterations;
  if (config.release_focal_after_blocks >= 0) p.mapper.release_focal_after_blocks = config.release_focal_after_blocks;
  // Every setting at once, with the reason, before a session is started (the pipeline checks
  // them again when it starts, for its other callers).
  if (std::string why; !p.IsValid(&why)) return InvalidArgument(why);
  return Status::Ok();
}

}  // namespace

int main(int argc, char** argv) {
  parasight::RecycleLargeAllocations();
  CLI::App app{
      "parasightd: reads a camera, tracks features and streams tracks, poses and the map to clients\n"
      "over the parasight.v1 protocol (proto/parasight.proto) on Unix and TCP sockets.\n"
      "Runs one session at a time (started at start-up unless --no-start; clients may stop, reset and\n"
      "start sessions on other sources with control requests, see `parasight session`).\n"
      "Stops cleanly on SIGTERM or SIGINT after solving and writing the final map; SIGHUP re-reads\n"
      "the configuration: a new TCP token at once, the other settings from the next session. Tells\n"
      "systemd READY, STATUS and WATCHDOG."};
  app.footer("Exit codes: 0 done; 1 a runtime failure (a camera, a file, a solver, a source that stopped early);\n"
             "2 a usage or configuration error (an unknown flag or key, a value of the wrong type or out of range).");
  app.set_version_flag("--version", std::string("parasightd ") + PARASIGHT_VERSION);
  std::string config_path, source, token;
  std::vector<std::string> listen;
  bool exit_when_done = false;
  app.add_option("--config,-c", config_path,
                 "YAML configuration (keys: source, listen, token, token_file, unix_mode, group, clients, tracker, session_dir, "
                 "calibration, start_session, map, refinement; see systemd/example.yaml)")
      ->check(CLI::ExistingFile);
  app.add_option("--source,-s", source, "source URI; overrides the configuration (default synthetic:object)");
  app.add_option("--listen,-l", listen,
                 "unix:PATH, tcp:HOST:PORT or http:HOST:PORT (the browser viewer and its WebSocket; a token is needed off "
                 "loopback), repeatable; overrides the configuration");
  app.add_option("--token", token, "token TCP clients must present (overrides the configuration)");
  std::string session_dir, calib, web_root;
  bool no_map = false;
  app.add_option("--web-root", web_root, "the viewer's files served on http: listeners (default: the installed viewer, "
                                         "share/parasight/web beside the program, or the build tree's)");
  app.add_flag("--exit-when-done", exit_when_done, "exit once a finite source (replay, synthetic) has been processed and its final map written");
  app.add_option("--session-dir", session_dir,
                 "write each session's map under DIR/<session id>/ after every solved block (map.pb, points.ply, "
                 "poses.tum, colmap/, session.json; each file replaced atomically)");
  app.add_option("--calib", calib, "OpenCV camera-calibration YAML for the source (default: the synthetic camera's own, "
                                   "otherwise a 50-degree guess refined by the reconstruction)")
      ->check(CLI::ExistingFile);
  bool no_start = false;
  app.add_flag("--no-start", no_start, "serve without a session until a client sends start_session (`parasight session start`)");
  app.add_flag("--no-map", no_map, "track and stream tracks only: no reconstruction, every pose POSE_INITIALISING");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // --help and --version exit 0; every usage error (an unknown flag, a missing file, a value out
    // of range) exits 2, as configuration errors do, instead of CLI11's own numbers (105, 106, ...).
    const int code = app.exit(e);
    return code == 0 ? 0 : 2;
  }
  const Overrides flags{source, token, session_dir, calib, web_root, listen, no_map, no_start};
  Config config;
  daemon::SessionsOptions sessions_options;
  if (Status s = ResolveConfig(config_path, flags, &config); !s.ok() || !(s = SessionSettings(config, &sessions_options)).ok()) {
    std::fprintf(stderr, "parasightd: %s\n", s.message().c_str());
    return 2;
  }
  if (config.listen.empty() && sd_listen_fds(0) <= 0) {
    std::fprintf(stderr, "parasightd: nothing to listen on: give --listen unix:PATH (or run under systemd socket activation)\n");
    return 2;
  }
  server::ServerOptions server_options;
  server_options.listen = config.listen;
  server_options.token = config.token;
  server_options.web_root = config.web_root.empty() ? io::FindWebRoot() : config.web_root;
  server_options.unix_mode = config.unix_mode;
  server_options.unix_group = config.group;
  server_options.max_clients = config.max_clients;
  server_options.handshake_timeout_s = config.handshake_timeout_s;
  server_options.server_name = std::string("parasightd ") + PARASIGHT_VERSION;
  server_options.source_uri = config.source;
  Expected<std::unique_ptr<daemon::Sessions>> sessions = daemon::Sessions::Create(server_options, sessions_options);
  if (!sessions.ok()) {
    std::fprintf(stderr, "parasightd: %s\n", sessions.status().ToString().c_str());
    // A listen address or server setting the configuration got wrong is a configuration error;
    // a socket the system refuses (a path in use, no permission) is a runtime one.
    return sessions.status().code() == StatusCode::kInvalidArgument ? 2 : 1;
  }
  if (config.start_session) {
    Expected<daemon::SessionInfo> started = (*sessions)->StartSession("");
    if (!started.ok()) {
      std::fprintf(stderr, "parasightd: %s\n", started.status().ToString().c_str());
      return started.status().code() == StatusCode::kInvalidArgument ? 2 : 1;
    }
  } else {
    std::fprintf(stderr, "parasightd: no session yet: waiting for a start_session request (`parasight session start`)\n");
  }
  std::signal(SIGTERM, OnStop);
  std::signal(SIGINT, OnStop);
  std::signal(SIGHUP, OnReload);
  std::signal(SIGPIPE, SIG_IGN);
  sd_notify(0, "READY=1");
  std::uint64_t watchdog_usec = 0;
  const bool watchdog = sd_watchdog_enabled(0, &watchdog_usec) > 0;
  auto last_status = std::chrono::steady_clock::now();
  server::Server& server = (*sessions)->server();
  while (g_stop == 0) {
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    if (watchdog) sd_notify(0, "WATCHDOG=1");
    if (g_reload != 0) {
      g_reload = 0;
      // The TCP token changes at once; the source, calibration, tracker, map and session settings
      // apply from the next session (start_session or reset); listeners need a restart.
      Config fresh;
      daemon::SessionsOptions fresh_sessions;
      Status s = config_path.empty() ? Status::Ok() : ResolveConfig(config_path, flags, &fresh);
      if (s.ok() && !config_path.empty()) s = SessionSettings(fresh, &fresh_sessions);
      if (config_path.empty()) {
        std::fprintf(stderr, "parasightd: SIGHUP: no --config file to reload\n");
      } else if (!s.ok()) {
        std::fprintf(stderr, "parasightd: SIGHUP: configuration refused, nothing changed: %s\n", s.message().c_str());
      } else {
        std::string applied = "token unchanged";
        if (fresh.token != config.token) {
          const Status t = server.SetToken(fresh.token);
          applied = t.ok() ? "token replaced" : "token not replaced: " + t.message();
          if (t.ok()) config.token = fresh.token;
        }
        (*sessions)->Reconfigure(fresh_sessions);
        std::fprintf(stderr, "parasightd: SIGHUP: configuration valid; %s; source, calibration, tracker, map and session "
                     "settings apply from the next session (start_session or reset); listeners need a restart\n",
                     applied.c_str());
      }
    }
    const pipeline::PipelineStats stats = (*sessions)->Stats();
    if (std::chrono::steady_clock::now() - last_status > std::chrono::seconds(2)) {
      last_status = std::chrono::steady_clock::now();
      const daemon::SessionInfo current = (*sessions)->Current();
      const std::string status = "STATUS=" + (current.running ? "session " + current.id : std::string("no session")) + ", " +
                                 std::to_string(stats.frames_tracked) + " frames, " +
                                 std::to_string(static_cast<int>(stats.frames_per_second)) + " fps, " +
                                 std::to_string(stats.features_alive) + " features, " +
                                 std::to_string(server.Stats().clients) + " clients";
      sd_notify(0, status.c_str());
    }
    if (exit_when_done && (*sessions)->CurrentSourceFinished()) {
      std::this_thread::sleep_for(std::chrono::milliseconds(500));  // let subscribers drain
      break;
    }
  }
  sd_notify(0, "STOPPING=1");
  (*sessions)->Shutdown();  // the running session's final map is solved and written first
  const server::ServerStats served = server.Stats();
  std::fprintf(stderr,
               "parasightd: served %llu clients (%llu refused), %.1f MB sent, %llu poses/track batches superseded "
               "for slow clients, %llu map snapshots\n",
               static_cast<unsigned long long>(served.accepted), static_cast<unsigned long long>(served.refused),
               static_cast<double>(served.bytes_sent) / 1e6, static_cast<unsigned long long>(served.superseded),
               static_cast<unsigned long long>(served.snapshots_sent));
  return 0;
}
