#include "live_run.h"

#include <chrono>
#include <cstdio>
#include <mutex>
#include <string>

#include <csignal>
#include <thread>

#include "parasight/capture/open_source.h"
#include "parasight/io/web_root.h"
#include "parasight/pipeline/server_publisher.h"
#include "parasight/reconstruction/windowed.h"
#include "parasight/server/server.h"
#include "progress.h"

namespace parasight::cli {
namespace {

// Keeps everything the pipeline publishes; prints block lines as they come.
class CollectingPublisher final : public pipeline::Publisher {
 public:
  CollectingPublisher(bool print_blocks, bool collect_tracks, pipeline::Publisher* also)
      : print_blocks_(print_blocks), collect_tracks_(collect_tracks), also_(also) {}
  void Pose(v1::FramePose pose) override {
    if (also_ != nullptr) also_->Pose(pose);
    std::lock_guard lock(mutex_);
    poses_.push_back(std::move(pose));
    last_pose_ = std::chrono::steady_clock::now();
  }
  void Tracks(v1::TrackBatch tracks) override {
    if (also_ != nullptr) also_->Tracks(collect_tracks_ ? tracks : std::move(tracks));
    if (!collect_tracks_) return;
    std::lock_guard lock(mutex_);
    tracks_.push_back(std::move(tracks));
  }
  void Stats(v1::Stats stats) override {
    if (also_ != nullptr) also_->Stats(std::move(stats));
  }
  void Event(v1::Event event) override {
    if (also_ != nullptr) also_->Event(event);
    std::lock_guard lock(mutex_);
    if (event.has_block_solved()) {
      const v1::BlockSummary& b = event.block_solved();
      if (print_blocks_) {
        reconstruction::BlockReport report;
        report.accepted = b.accepted();
        report.extended_from_map = b.extended_from_map();
        report.message = b.message();
        if (!b.block_model().empty()) report.block_model = b.block_model();
        std::fprintf(stderr, "\n  block frames %llu-%llu: %s; %u points, factorization %.2f px, %.0f ms\n",
                     static_cast<unsigned long long>(b.first_frame_id()), static_cast<unsigned long long>(b.last_frame_id()),
                     report.Outcome().c_str(), b.points(), b.rms_error_px(), b.solve_ms());
      }
      blocks_.push_back(b);
    } else if (event.has_warning()) {
      warnings_.push_back(event.warning());
    }
  }
  bool WantsPreview() const override { return also_ != nullptr && also_->WantsPreview(); }
  void Preview(v1::Preview preview) override {
    if (also_ != nullptr) also_->Preview(std::move(preview));
  }
  void Map(v1::MapDelta delta, std::shared_ptr<const v1::MapSnapshot> snapshot, bool final) override {
    if (also_ != nullptr) also_->Map(std::move(delta), snapshot, final);
    std::lock_guard lock(mutex_);
    map_ = std::move(snapshot);
  }
  std::size_t poses() const {
    std::lock_guard lock(mutex_);
    return poses_.size();
  }
  void MoveInto(LiveRunResult* r, std::chrono::steady_clock::time_point start) {
    std::lock_guard lock(mutex_);
    if (!poses_.empty()) r->seconds_to_last_pose = std::chrono::duration<double>(last_pose_ - start).count();
    r->poses = std::move(poses_);
    r->tracks = std::move(tracks_);
    r->blocks = std::move(blocks_);
    r->warnings = std::move(warnings_);
    r->map = map_ ? map_ : std::make_shared<const v1::MapSnapshot>();
  }

 private:
  const bool print_blocks_, collect_tracks_;
  pipeline::Publisher* also_;
  mutable std::mutex mutex_;
  std::vector<v1::FramePose> poses_;
  std::vector<v1::TrackBatch> tracks_;
  std::vector<v1::BlockSummary> blocks_;
  std::vector<std::string> warnings_;
  std::shared_ptr<const v1::MapSnapshot> map_;
  std::chrono::steady_clock::time_point last_pose_;
};

volatile std::sig_atomic_t g_interrupted = 0;
void OnInterrupt(int) { g_interrupted = 1; }

// The viewer's server: the daemon's protocol server with one http: listener, its snapshots from
// the newest map. A port in use falls back to any free port (two demos at once).
Expected<std::unique_ptr<server::Server>> StartViewer(const std::string& listen, pipeline::MapBoard* board, const std::string& source) {
  server::ServerOptions options;
  options.listen = {listen};
  options.socket_activation = false;
  options.web_root = io::FindWebRoot();
  options.server_name = "parasight (in-process)";
  options.session_id = "in-process";
  options.source_uri = source;
  options.log = [](const std::string&) {};  // connections are not the run's news
  auto snapshot = [board] { return *board->Get(); };
  // The viewer's camera control and map requests; sessions belong to parasightd, not to this run.
  auto control = [board](const v1::ControlRequest& request, v1::Error* error) {
    v1::ControlReply reply;
    reply.set_request_id(request.request_id());
    if (request.has_solve_view()) {
      Expected<v1::ControlReply::SolvedView> solved = pipeline::AnswerSolveView(request.solve_view());
      if (solved.ok()) {
        *reply.mutable_solved_view() = std::move(*solved);
      } else {
        error->set_code(v1::ERROR_INVALID_ARGUMENT);
        error->set_message(solved.status().message());
      }
    } else if (request.has_build_camera_path()) {
      Expected<v1::CameraPath> path = pipeline::BuildCameraPath(request.build_camera_path().path());
      if (path.ok()) {
        *reply.mutable_camera_path() = std::move(*path);
      } else {
        error->set_code(v1::ERROR_INVALID_ARGUMENT);
        error->set_message(path.status().message());
      }
    } else if (request.has_get_map_snapshot()) {
      *reply.mutable_snapshot() = *board->Get();
    } else {
      error->set_code(v1::ERROR_UNAVAILABLE);
      error->set_message("this is an in-process run, not parasightd: it has no sessions to start, stop, reset or export");
    }
    return reply;
  };
  Expected<std::unique_ptr<server::Server>> started = server::Server::Start(options, control, snapshot);
  if (!started.ok() && started.status().code() == StatusCode::kUnavailable) {
    const auto colon = listen.rfind(':');
    options.listen = {listen.substr(0, colon) + ":0"};
    started = server::Server::Start(options, control, snapshot);
  }
  return started;
}

}  // namespace

Expected<LiveRunResult> RunLive(const std::string& uri, const LiveRunOptions& options) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(uri);
  if (!source.ok()) return source.status();
  LiveRunResult result;
  result.source = (*source)->Info();
  pipeline::MapBoard board;
  std::unique_ptr<server::Server> viewer;
  std::unique_ptr<pipeline::ServerPublisher> to_viewer;
  if (!options.viewer_listen.empty()) {
    Expected<std::unique_ptr<server::Server>> started = StartViewer(options.viewer_listen, &board, uri);
    if (!started.ok()) return started.status();
    viewer = std::move(*started);
    to_viewer = std::make_unique<pipeline::ServerPublisher>(viewer.get(), &board);
    for (const std::string& address : viewer->listening()) {
      if (address.rfind("http:", 0) == 0) result.viewer_url = "http://" + address.substr(5) + "/";
    }
    std::fprintf(stderr, "%s: watch it in a browser at %s%s\n", options.label.c_str(), result.viewer_url.c_str(),
                 io::FindWebRoot().empty() ? " (the viewer is not built: only its WebSocket is served)" : "");
  }
  CollectingPublisher publisher(options.print_blocks, options.collect_tracks, to_viewer.get());
  pipeline::Pipeline pipeline(std::move(*source), options.pipeline, &publisher);
  const auto start = std::chrono::steady_clock::now();
  if (Status s = pipeline.Start(); !s.ok()) return s;
  Progress progress(options.label, result.source.frame_count);
  while (!pipeline.WaitUntilFinished(std::chrono::milliseconds(250))) {
    const pipeline::PipelineStats s = pipeline.Stats();
    char extra[192];
    const std::string segments = s.map_segments > 1 ? " in " + std::to_string(s.map_segments) + " segments" : "";
    std::snprintf(extra, sizeof extra, "map %llu cameras, %llu points%s; poses %llu tracking, %llu lost",
                  static_cast<unsigned long long>(s.map_cameras), static_cast<unsigned long long>(s.map_points), segments.c_str(),
                  static_cast<unsigned long long>(s.poses_tracking), static_cast<unsigned long long>(s.poses_lost));
    progress.Update(static_cast<std::int64_t>(s.frames_tracked), extra);
  }
  pipeline.Stop();
  result.stats = pipeline.Stats();
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  progress.Finish(static_cast<std::int64_t>(result.stats.frames_tracked), "done");
  publisher.MoveInto(&result, start);
  if (!result.stats.last_error.empty()) result.warnings.push_back(result.stats.last_error);
  if (viewer && options.linger_while_watched && viewer->Stats().clients > 0) {
    std::fprintf(stderr, "%s: the viewer keeps showing the final map while it is open (close it, or Ctrl-C, to end)\n",
                 options.label.c_str());
    auto* previous_int = std::signal(SIGINT, OnInterrupt);
    auto* previous_term = std::signal(SIGTERM, OnInterrupt);
    while (!g_interrupted && viewer->Stats().clients > 0) std::this_thread::sleep_for(std::chrono::milliseconds(200));
    std::signal(SIGINT, previous_int);
    std::signal(SIGTERM, previous_term);
  }
  return result;
}

bool LiveRunOptions::IsValid(std::string* error) const { return pipeline.IsValid(error); }

}  // namespace parasight::cli
