#include "sessions.h"

#include <unistd.h>

#include <cstdio>
#include <ctime>
#include <filesystem>

#include "parasight/capture/open_source.h"
#include "parasight/capture/v4l2/device_io.h"
#include "parasight/common/time.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/io/map_files.h"

namespace parasight::daemon {
namespace {

std::string SessionJson(const SessionInfo& session, const v1::MapSnapshot& map, bool final) {
  char b[512];
  const double fx = map.cameras_size() > 0 ? map.cameras(map.cameras_size() - 1).intrinsics().fx() : 0.0;
  std::snprintf(b, sizeof(b),
                "{\n  \"session_id\": \"%s\",\n  \"map_version\": %llu,\n  \"cameras\": %d,\n  \"points\": %d,\n"
                "  \"focal_px\": %.6g,\n  \"final\": %s,\n  \"source\": ",
                session.id.c_str(), static_cast<unsigned long long>(map.version()), map.cameras_size(),
                map.points_size(), fx, final ? "true" : "false");
  return std::string(b) + io::JsonString(session.source) + "\n}\n";
}

v1::ErrorCode ErrorCodeFor(const Status& s) {
  switch (s.code()) {
    case StatusCode::kInvalidArgument: return v1::ERROR_INVALID_ARGUMENT;
    case StatusCode::kInternal: return v1::ERROR_INTERNAL;
    default: return v1::ERROR_UNAVAILABLE;  // busy, not found, unplugged, unsupported
  }
}

v1::ControlReply SessionReply(const SessionInfo& info) {
  v1::ControlReply reply;
  reply.mutable_session()->set_session_id(info.id);
  reply.mutable_session()->set_running(info.running);
  reply.mutable_session()->set_source_uri(info.source);
  return reply;
}

std::vector<capture::SourceListing> MachineSources() {
  std::shared_ptr<capture::v4l2::DeviceIo> io = capture::v4l2::SystemDeviceIo();
  return capture::ListSources(*io);
}

}  // namespace

struct Sessions::Running {
  SessionInfo info;
  std::unique_ptr<pipeline::ServerPublisher> publisher;
  std::unique_ptr<pipeline::Pipeline> pipeline;
  std::atomic<bool> write_failed{false};
};

Sessions::Sessions(SessionsOptions options) : options_(std::move(options)) {
  if (!options_.log) options_.log = [](const std::string& line) { std::fprintf(stderr, "parasightd: %s\n", line.c_str()); };
  if (!options_.list_sources) options_.list_sources = MachineSources;
}

Expected<std::unique_ptr<Sessions>> Sessions::Create(server::ServerOptions server_options, SessionsOptions options) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  std::unique_ptr<Sessions> sessions(new Sessions(std::move(options)));
  Sessions* raw = sessions.get();
  Expected<std::unique_ptr<server::Server>> server = server::Server::Start(
      std::move(server_options), [raw](const v1::ControlRequest& request, v1::Error* error) { return raw->Answer(request, error); },
      [raw] { return *raw->board_.Get(); });
  if (!server.ok()) return server.status();
  {
    std::lock_guard lock(sessions->mutex_);  // a control request may already be waiting for it
    sessions->server_ = std::move(*server);
  }
  sessions->worker_ = std::thread([raw] { raw->WorkerLoop(); });
  return sessions;
}

Sessions::~Sessions() {
  Shutdown();
  {
    std::lock_guard lock(jobs_mutex_);
    worker_stop_ = true;
  }
  jobs_cv_.notify_all();
  if (worker_.joinable()) worker_.join();
  server_.reset();  // after every pipeline that publishes to it has stopped
}

void Sessions::Log(const std::string& line) const { options_.log(line); }

std::string Sessions::NewSessionId() {
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char b[64];
  std::strftime(b, sizeof(b), "%Y%m%d-%H%M%S", &tm);
  std::string id = std::string(b) + "-" + std::to_string(::getpid());
  // Two sessions in one second (a quick reset) must not share a directory.
  if (++ids_issued_ > 1) id += "-" + std::to_string(ids_issued_);
  return id;
}

void Sessions::PublishSessionEvent(const std::string& started, const std::string& stopped) {
  v1::Event event;
  event.set_wall_time_ns(WallClockNanoseconds());
  if (!started.empty()) event.set_session_started(started);
  if (!stopped.empty()) event.set_session_stopped(stopped);
  server_->PublishEvent(std::move(event));
}

Expected<SessionInfo> Sessions::StartSession(const std::string& uri) {
  std::lock_guard lock(mutex_);
  if (shut_down_) return FailedPrecondition("parasightd is shutting down");
  if (running_) {
    return FailedPrecondition("session " + running_->info.id + " is running on " + running_->info.source +
                              "; stop_session first (or reset for a fresh map on the same source)");
  }
  if (stops_pending_ > 0) {
    return FailedPrecondition("session " + last_.id + " is still solving and writing its final map; start again once "
                              "its session_stopped event arrives");
  }
  return StartLocked(uri);
}

Expected<SessionInfo> Sessions::StartLocked(const std::string& requested, const std::string& id) {
  const std::string uri = requested.empty() ? options_.configured_source : requested;
  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(uri);
  if (!source.ok()) return Status(source.status().code(), uri + ": " + source.status().message());
  auto running = std::make_shared<Running>();
  running->info.id = id.empty() ? NewSessionId() : id;
  running->info.source = uri;
  running->info.running = true;
  if (!options_.session_root.empty()) {
    running->info.directory = options_.session_root + "/" + running->info.id;
    if (Status s = io::EnsureDirectory(running->info.directory); !s.ok()) return s;
  }
  // The session directory is rewritten after every block (on the recon thread): a crash leaves the
  // map of the last finished block, a clean stop the final one.
  Running* r = running.get();
  running->publisher = std::make_unique<pipeline::ServerPublisher>(
      server_.get(), &board_, [this, r](const v1::MapSnapshot& map, bool final) {
        if (r->info.directory.empty()) return;
        const Status s = io::WriteSessionDirectory(r->info.directory, map, SessionJson(r->info, map, final));
        if (!s.ok() && !r->write_failed.exchange(true)) Log("cannot write the session directory: " + s.ToString());
      });
  pipeline::PipelineOptions pipeline_options = options_.pipeline;
  if (uri != options_.configured_source) pipeline_options.intrinsics.reset();  // the calibration is of that camera
  running->pipeline = std::make_unique<pipeline::Pipeline>(std::move(*source), pipeline_options, running->publisher.get());
  if (Status s = running->pipeline->Start(); !s.ok()) {
    running->pipeline.reset();
    if (!running->info.directory.empty()) {
      std::error_code ignored;
      std::filesystem::remove(running->info.directory, ignored);  // only if still empty
    }
    return Status(s.code(), "cannot start " + uri + ": " + s.message());
  }
  // Subscribers hear of the new session first, then get a snapshot of its map (empty now) before
  // its deltas; its first block is seconds away, so nothing of the new map is lost here.
  PublishSessionEvent(running->info.id, "");
  board_.Set(nullptr);
  server_->ResetMap();
  server_->SetSession(running->info.id, uri);
  Log("serving " + uri + " as session " + running->info.id +
      (running->info.directory.empty() ? "" : " in " + running->info.directory));
  last_ = running->info;
  running_ = std::move(running);
  return last_;
}

SessionInfo Sessions::StopSession() {
  std::lock_guard lock(mutex_);
  if (!running_) return last_;
  std::shared_ptr<Running> running = std::move(running_);
  running->info.running = false;
  last_ = running->info;
  ++stops_pending_;
  Log("stopping session " + running->info.id + ": solving the final map");
  Enqueue([this, running] { StopRunning(running, true); });
  return last_;
}

Expected<SessionInfo> Sessions::Reset() {
  std::lock_guard lock(mutex_);
  if (shut_down_) return FailedPrecondition("parasightd is shutting down");
  const std::string uri = running_ ? running_->info.source : (last_.source.empty() ? options_.configured_source : last_.source);
  std::shared_ptr<Running> old = std::move(running_);
  if (old) {
    old->publisher->Mute();  // its last block must not land in the new session's map
    old->info.running = false;
    ++stops_pending_;
    Log("reset: dropping the map of session " + old->info.id);
  }
  // The new session's id is known now; the source is reopened once the old pipeline let go of it
  // (a V4L2 device cannot be negotiated while another stream holds it).
  SessionInfo next;
  next.id = NewSessionId();
  next.source = uri;
  next.running = true;
  Enqueue([this, old, next] {
    if (old) StopRunning(old, false);
    std::lock_guard job_lock(mutex_);
    if (running_ || shut_down_) return;  // someone started a session meanwhile, or SIGTERM
    Expected<SessionInfo> started = StartLocked(next.source, next.id);
    if (!started.ok()) {
      Log("reset: " + started.status().ToString());
      v1::Event event;
      event.set_wall_time_ns(WallClockNanoseconds());
      event.set_warning("reset: no new session: " + started.status().message());
      server_->PublishEvent(std::move(event));
    }
  });
  return next;
}

void Sessions::StopRunning(const std::shared_ptr<Running>& running, bool solve_final_map) {
  running->pipeline->Stop(solve_final_map);
  const pipeline::PipelineStats stats = running->pipeline->Stats();
  PublishSessionEvent("", running->info.id);
  char b[512];
  std::snprintf(b, sizeof(b),
                "session %s stopped after %llu frames (%llu dropped); poses %llu tracking, %llu lost, %llu initialising; "
                "map v%llu: %llu cameras, %llu points, %llu/%llu blocks accepted, focal %.1f px%s%s%s",
                running->info.id.c_str(), static_cast<unsigned long long>(stats.frames_tracked),
                static_cast<unsigned long long>(stats.frames_dropped), static_cast<unsigned long long>(stats.poses_tracking),
                static_cast<unsigned long long>(stats.poses_lost), static_cast<unsigned long long>(stats.poses_initialising),
                static_cast<unsigned long long>(stats.map_version), static_cast<unsigned long long>(stats.map_cameras),
                static_cast<unsigned long long>(stats.map_points), static_cast<unsigned long long>(stats.blocks_accepted),
                static_cast<unsigned long long>(stats.blocks_solved), stats.focal_px, solve_final_map ? "" : " (map dropped)",
                stats.last_error.empty() ? "" : "; ", stats.last_error.c_str());
  Log(b);
  std::lock_guard lock(mutex_);
  last_stats_ = stats;
  --stops_pending_;
  stops_cv_.notify_all();
}

void Sessions::Enqueue(std::function<void()> job) {
  {
    std::lock_guard lock(jobs_mutex_);
    jobs_.push_back(std::move(job));
  }
  jobs_cv_.notify_all();
}

void Sessions::WorkerLoop() {
  while (true) {
    std::function<void()> job;
    {
      std::unique_lock lock(jobs_mutex_);
      jobs_cv_.wait(lock, [&] { return worker_stop_ || !jobs_.empty(); });
      if (jobs_.empty()) return;  // stopping, nothing left
      job = std::move(jobs_.front());
      jobs_.pop_front();
    }
    job();
  }
}

void Sessions::Shutdown() {
  std::shared_ptr<Running> running;
  {
    std::lock_guard lock(mutex_);
    shut_down_ = true;
    running = std::move(running_);
    if (running) {
      running->info.running = false;
      last_ = running->info;
      ++stops_pending_;
    }
  }
  if (running) {
    if (!running->pipeline->Stats().finished) Log("stopping: solving the final map");
    StopRunning(running, true);
  }
  std::unique_lock lock(mutex_);
  stops_cv_.wait(lock, [&] { return stops_pending_ == 0 && !running_; });
}

void Sessions::Reconfigure(const SessionsOptions& options) {
  std::lock_guard lock(mutex_);
  options_.configured_source = options.configured_source;
  options_.session_root = options.session_root;
  options_.pipeline = options.pipeline;
}

SessionInfo Sessions::Current() const {
  std::lock_guard lock(mutex_);
  return running_ ? running_->info : last_;
}

pipeline::PipelineStats Sessions::Stats() const {
  std::lock_guard lock(mutex_);
  return running_ ? running_->pipeline->Stats() : last_stats_;
}

bool Sessions::CurrentSourceFinished() const {
  std::lock_guard lock(mutex_);
  return running_ && running_->pipeline->Stats().finished;
}

v1::ControlReply Sessions::Answer(const v1::ControlRequest& request, v1::Error* error) {
  v1::ControlReply reply;
  auto fail = [&](const Status& s) {
    error->set_code(ErrorCodeFor(s));
    error->set_message(s.message());
    return v1::ControlReply();
  };
  switch (request.request_case()) {
    case v1::ControlRequest::kListSources: {
      for (const capture::SourceListing& s : options_.list_sources()) {
        v1::SourceDescription* d = reply.mutable_sources()->add_sources();
        d->set_uri(s.uri);
        d->set_backend(s.backend);
        d->set_name(s.name);
        d->set_formats(s.formats);
      }
      return reply;
    }
    case v1::ControlRequest::kStartSession: {
      Expected<SessionInfo> started = StartSession(request.start_session().source_uri());
      return started.ok() ? SessionReply(*started) : fail(started.status());
    }
    case v1::ControlRequest::kStopSession:
      return SessionReply(StopSession());
    case v1::ControlRequest::kReset: {
      Expected<SessionInfo> next = Reset();
      return next.ok() ? SessionReply(*next) : fail(next.status());
    }
    case v1::ControlRequest::kExport: {
      const v1::ExportFormat format = request.export_().format();
      Expected<std::vector<io::NamedFile>> files = io::MapFiles(*board_.Get(), format);
      if (!files.ok()) return fail(files.status());
      reply.mutable_exported()->set_format(format);
      for (io::NamedFile& f : *files) {
        v1::ExportedFile* out = reply.mutable_exported()->add_files();
        out->set_name(f.name);
        out->set_content(std::move(f.content));
      }
      return reply;
    }
    case v1::ControlRequest::kGetMapSnapshot:
      *reply.mutable_snapshot() = *board_.Get();
      return reply;
    case v1::ControlRequest::kSolveView: {
      Expected<v1::ControlReply::SolvedView> solved = pipeline::AnswerSolveView(request.solve_view());
      if (!solved.ok()) return fail(solved.status());
      *reply.mutable_solved_view() = std::move(*solved);
      return reply;
    }
    case v1::ControlRequest::kBuildCameraPath: {
      Expected<v1::CameraPath> path = pipeline::BuildCameraPath(request.build_camera_path().path());
      if (!path.ok()) return fail(path.status());
      *reply.mutable_camera_path() = std::move(*path);
      return reply;
    }
    case v1::ControlRequest::REQUEST_NOT_SET:
      break;
  }
  return fail(InvalidArgument("an empty control request (no request set)"));
}

bool SessionsOptions::IsValid(std::string* error) const { return pipeline.IsValid(error); }

}  // namespace parasight::daemon
