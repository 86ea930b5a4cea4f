#include "parasight/pipeline/pipeline.h"

#include <pthread.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstring>
#include <deque>
#include <set>
#include <unordered_map>

#include "parasight/reconstruction/track_merging.h"
#include "parasight/reconstruction/camera_path.h"
#include "parasight/reconstruction/view_control.h"

namespace parasight::pipeline {
namespace {

using reconstruction::MapSnapshot;

double Percentile(std::vector<double> values, double q) {
  if (values.empty()) return 0;
  const auto k = static_cast<std::size_t>(q * static_cast<double>(values.size() - 1));
  std::nth_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(k), values.end());
  return values[k];
}

v1::MapPoint PointMessage(std::uint64_t id, const reconstruction::MapPointEstimate& p) {
  v1::MapPoint m;
  m.set_point_id(id);
  m.mutable_position()->set_x(p.position.x());
  m.mutable_position()->set_y(p.position.y());
  m.mutable_position()->set_z(p.position.z());
  m.set_observations(static_cast<std::uint32_t>(p.observations));
  m.set_rms_error_px(static_cast<float>(p.rms_px));
  m.set_colour_rgb(p.colour_rgb);
  m.set_segment(static_cast<std::uint32_t>(p.segment));
  return m;
}

v1::MapCamera CameraMessage(std::uint64_t frame, const reconstruction::MapCameraEstimate& c, const Intrinsics& k) {
  v1::MapCamera m;
  m.set_frame_id(frame);
  m.set_device_time_ns(c.time_ns);
  *m.mutable_cam_from_world() = ToMessage(c.cam_from_world);
  *m.mutable_intrinsics() = ToMessage(k);
  m.set_segment(static_cast<std::uint32_t>(c.segment));
  return m;
}

// The newest camera of the map's current segment (the live pose's start when it has none of its own).
Pose NewestCameraOf(const MapSnapshot& map) {
  for (auto it = map.cameras.rbegin(); it != map.cameras.rend(); ++it) {
    if (it->second.segment == map.segment) return it->second.cam_from_world;
  }
  return map.cameras.rbegin()->second.cam_from_world;
}

// Names `top -H` and /proc/PID/task/*/comm show (at most 15 characters).
void NameThisThread(const char* name) { pthread_setname_np(pthread_self(), name); }

// Frames of tracks kept for CarryFromNewestCamera: 5 s at 30 fps.
constexpr std::size_t kRecentTrackFrames = 150;

// A lost live pose carried from the newest camera of the map's current segment to the frame now
// (`now`) through the turns of the recent frames after it (reconstruction::PoseByTurns); nullopt when
// that camera's frame is no longer among them or the chain breaks.
std::optional<Pose> CarryFromNewestCamera(const MapSnapshot& map,
                                          const std::deque<std::pair<std::uint64_t, std::vector<reconstruction::TrackObservation>>>& recent,
                                          const std::vector<reconstruction::TrackObservation>& now, const Intrinsics& intrinsics,
                                          const reconstruction::RotationOnlyOptions& options) {
  auto newest = map.cameras.rbegin();
  while (newest != map.cameras.rend() && newest->second.segment != map.segment) ++newest;
  if (newest == map.cameras.rend()) return std::nullopt;
  auto from = std::find_if(recent.begin(), recent.end(), [&](const auto& f) { return f.first == newest->first; });
  if (from == recent.end()) return std::nullopt;
  std::vector<const std::vector<reconstruction::TrackObservation>*> frames;
  for (auto it = from; it != recent.end(); ++it) frames.push_back(&it->second);
  frames.push_back(&now);
  return reconstruction::PoseByTurns(newest->second.cam_from_world, frames, intrinsics, options);
}

// The image's colour at a tracked pixel (the grey level on all three channels for a grey camera),
// for the map's points; never 0, which means unknown.
std::uint32_t ColourAt(const capture::Frame& frame, double x, double y) {
  const int u = static_cast<int>(std::lround(x)), v = static_cast<int>(std::lround(y));
  if (u < 0 || v < 0 || u >= frame.grey.cols || v >= frame.grey.rows) return 0;
  std::uint32_t r, g, b;
  if (!frame.colour.empty() && frame.colour.type() == CV_8UC3 && frame.colour.size() == frame.grey.size()) {
    const cv::Vec3b bgr = frame.colour.at<cv::Vec3b>(v, u);
    b = bgr[0], g = bgr[1], r = bgr[2];
  } else {
    r = g = b = frame.grey.at<std::uint8_t>(v, u);
  }
  return std::max<std::uint32_t>(1, (r << 16) | (g << 8) | b);
}

}  // namespace

reconstruction::RotationOnlyOptions PipelineOptions::DefaultLiveTurnOptions() {
  reconstruction::RotationOnlyOptions o;
  o.inlier_px = 4.0;
  o.min_inlier_share = 0.5;
  return o;
}

reconstruction::ResectionOptions PipelineOptions::DefaultLiveResectionOptions() {
  reconstruction::ResectionOptions o;
  o.fix_focal_from_points = 0;
  return o;
}

reconstruction::MapperOptions PipelineOptions::DefaultMapperOptions() {
  reconstruction::MapperOptions o;
  // Live windows: long enough that a handheld camera turns enough inside one for the metric
  // constraints (a few degrees; 12 frames of synthetic:object turn 2.4 degrees and fail as
  // "insufficient rotation"), short enough that a block is solved well within the time its new
  // frames take to arrive. Tracks are long and the fill high, so Poelman's greedy start polished
  // by VarPro replaces the random probes (40x faster on a 40 x 300 block), and bad tracks are
  // dropped from the block by their error.
  o.windows.window = 40;
  o.windows.overlap = 10;
  o.windows.min_views_in_window = 10;
  o.windows.factorizer.solver = reconstruction::DecompositionSolver::kWarmVarPro;
  o.windows.factorizer.robust_rounds = 2;
  o.windows.factorizer.normalization.approximate_when_degenerate = true;
  o.local_blocks = 1;
  // Windows end once a fifth of their first keyframe's tracks are gone: fast hand-held turns replace
  // the scene within 20 frames, and a longer block shares too little between its ends (and with the
  // next block) to be pasted.
  o.min_track_survival = 0.8;
  o.windows.block_refinement_iterations = 30;
  o.final_iterations = 20;
  return o;
}

v1::Pose ToMessage(const Pose& pose) {
  v1::Pose m;
  const Eigen::Quaterniond& q = pose.rotation();
  m.mutable_rotation()->set_w(q.w());
  m.mutable_rotation()->set_x(q.x());
  m.mutable_rotation()->set_y(q.y());
  m.mutable_rotation()->set_z(q.z());
  m.mutable_translation()->set_x(pose.translation().x());
  m.mutable_translation()->set_y(pose.translation().y());
  m.mutable_translation()->set_z(pose.translation().z());
  return m;
}

v1::Intrinsics ToMessage(const Intrinsics& k) {
  v1::Intrinsics m;
  m.set_width(static_cast<std::uint32_t>(k.width));
  m.set_height(static_cast<std::uint32_t>(k.height));
  m.set_fx(k.fx);
  m.set_fy(k.fy);
  m.set_cx(k.cx);
  m.set_cy(k.cy);
  switch (k.model) {
    case DistortionModel::kBrown: m.set_distortion(v1::DISTORTION_BROWN); break;
    case DistortionModel::kPoelman3D: m.set_distortion(v1::DISTORTION_POELMAN_3D); break;
    case DistortionModel::kFisheye: m.set_distortion(v1::DISTORTION_FISHEYE); break;
    case DistortionModel::kNone: m.set_distortion(v1::DISTORTION_NONE); break;
  }
  m.set_k1(k.k1);
  m.set_k2(k.k2);
  m.set_p1(k.p1);
  m.set_p2(k.p2);
  m.set_k3(k.k3);
  m.set_k4(k.k4);
  m.set_k5(k.k5);
  m.set_k6(k.k6);
  m.set_kappa(k.kappa);
  return m;
}

namespace {

Intrinsics PinholeFrom(const v1::Intrinsics& m) {
  Intrinsics k;
  k.width = static_cast<int>(m.width());
  k.height = static_cast<int>(m.height());
  k.fx = m.fx();
  k.fy = m.fy();
  k.cx = m.cx();
  k.cy = m.cy();
  return k;
}

Expected<Pose> PoseFrom(const v1::Pose& m, const char* what) {
  const Eigen::Quaterniond rotation(m.rotation().w(), m.rotation().x(), m.rotation().y(), m.rotation().z());
  if (!(rotation.norm() > 1e-9)) return InvalidArgument(std::string(what) + ": a pose without a rotation");
  return Pose(rotation.normalized(), Eigen::Vector3d(m.translation().x(), m.translation().y(), m.translation().z()));
}

}  // namespace

Expected<v1::CameraPath> BuildCameraPath(const v1::CameraPath& path) {
  const Intrinsics k = PinholeFrom(path.intrinsics());
  std::vector<reconstruction::PathKeyframe> keyframes;
  for (const v1::PathKeyframe& kf : path.keyframes()) {
    Expected<Pose> pose = PoseFrom(kf.cam_from_world(), "camera path keyframe");
    if (!pose.ok()) return pose.status();
    keyframes.push_back({static_cast<int>(kf.frame()), {*pose, kf.fx()}});
  }
  reconstruction::CameraPathOptions options;
  for (const v1::Vector3& p : path.control_points()) options.control_points.emplace_back(p.x(), p.y(), p.z());
  Expected<reconstruction::CameraPathSummary> built = reconstruction::BuildCameraPath(k, keyframes, options);
  if (!built.ok()) return built.status();
  v1::CameraPath out = path;
  out.clear_frames();
  for (const reconstruction::PathCamera& c : built->frames) {
    v1::PathFrame* f = out.add_frames();
    *f->mutable_cam_from_world() = ToMessage(c.cam_from_world);
    f->set_fx(c.focal_px);
  }
  out.set_max_trace_error_px(built->max_trace_error_px);
  if (!(out.frames_per_second() > 0)) out.set_frames_per_second(30);
  return out;
}

Expected<v1::ControlReply::SolvedView> AnswerSolveView(const v1::ControlRequest::SolveView& request) {
  const Intrinsics k = PinholeFrom(request.intrinsics());
  Expected<Pose> start_pose = PoseFrom(request.start(), "solve_view");
  if (!start_pose.ok()) return start_pose.status();
  const Pose start = *start_pose;
  std::vector<reconstruction::ViewGoal> goals;
  for (const v1::ViewGoal& g : request.goals()) {
    goals.push_back({Eigen::Vector3d(g.point().x(), g.point().y(), g.point().z()), Eigen::Vector2d(g.x(), g.y()),
                     g.weight() > 0 ? g.weight() : 1.0});
  }
  reconstruction::ViewControlOptions options;
  if (request.max_iterations() > 0) options.max_iterations = static_cast<int>(request.max_iterations());
  Expected<reconstruction::ViewControlSummary> solved = reconstruction::SolveView(k, start, goals, options);
  if (!solved.ok()) return solved.status();
  v1::ControlReply::SolvedView reply;
  *reply.mutable_cam_from_world() = ToMessage(solved->cam_from_world);
  reply.set_fx(solved->focal_px);
  reply.set_fy(solved->focal_px * k.fy / k.fx);
  reply.set_iterations(static_cast<std::uint32_t>(solved->iterations));
  reply.set_max_error_px(solved->max_error_px);
  reply.set_reached(solved->reached);
  reply.set_under_constrained(solved->under_constrained);
  reply.set_focal_released(solved->focal_released);
  return reply;
}

v1::MapSnapshot ToMessage(const MapSnapshot& map, std::uint64_t version) {
  v1::MapSnapshot m;
  m.set_version(version);
  std::vector<std::uint64_t> ids;
  ids.reserve(map.points.size());
  for (const auto& [id, p] : map.points) ids.push_back(id);
  std::sort(ids.begin(), ids.end());
  for (std::uint64_t id : ids) *m.add_points() = PointMessage(id, map.points.at(id));
  for (const auto& [frame, c] : map.cameras) *m.add_cameras() = CameraMessage(frame, c, map.intrinsics);
  return m;
}

Pipeline::Pipeline(std::unique_ptr<capture::FrameSource> source, PipelineOptions options, Publisher* publisher)
    : source_(std::move(source)),
      options_(std::move(options)),
      publisher_(publisher),
      frames_(source_->Info().live ? options_.live_frame_queue : options_.frame_queue),
      mapper_frames_(1u << 16),
      map_(std::make_shared<MapSnapshot>()) {
  info_ = source_->Info();
}

Pipeline::~Pipeline() { Stop(); }

bool PipelineOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = why;
    return false;
  };
  std::string why;
  // The re-observer matches the tracker's windows (TrackingLoop sets its window), so its own is not checked.
  tracking::ReobserverOptions reobserver_as_run = reobserver;
  reobserver_as_run.window = tracker.window;
  if (!keyframes.IsValid(&why) || !tracker.IsValid(&why) || (reconstruct && !mapper.IsValid(&why)) || !resection.IsValid(&why) ||
      !reobserver_as_run.IsValid(&why) || !loop_finder.IsValid(&why)) {
    return fail(why);
  }
  if (frame_queue < 1 || live_frame_queue < 1) return fail("frame_queue and live_frame_queue must be at least 1");
  if (live_mapper_niceness < 0 || live_mapper_niceness > 19) return fail("live_mapper_niceness must be 0-19 (it only lowers the mapper's priority)");
  if (live_refind_max_proposals < 0) return fail("live_refind_max_proposals must be >= 0 (0: no limit)");
  if (!live_turn.IsValid(&why)) return fail("live_turn: " + why);
  if (keyframe_interval < 0) return fail("keyframe_interval must be >= 0 (0: by image motion)");
  if (max_pending_windows < 1) return fail("max_pending_windows must be at least 1");
  if (live_points_below < 0 || lockstep_lag_keyframes < 0) return fail("live_points_below and lockstep_lag_keyframes must be >= 0");
  if (!live_points.IsValid(&why)) return fail(why);
  if (reobserve_rounds < 0 || reobserve_min_gap_keyframes < 0 || reobserve_iterations < 0 || !(reobserve_max_angle_deg > 0)) {
    return fail("reobserve: rounds, gap and iterations >= 0, max angle positive");
  }
  if (!(preview_fps > 0)) return fail("preview_fps must be positive");
  if (!preview.IsValid(&why)) return fail(why);
  return true;
}

Status Pipeline::Start() {
  // A bad setting is refused here, before any thread runs.
  if (std::string why; !options_.IsValid(&why)) return InvalidArgument(why);
  if (const std::optional<Intrinsics>& k = options_.intrinsics;
      k && k->width > 0 && k->height > 0 && info_.width > 0 && info_.height > 0 && (k->width != info_.width || k->height != info_.height)) {
    // Focal length and principal point are in the calibration's pixels: another size would be
    // another camera (a binned mode, a crop), and every pose would be wrong without a word.
    const double aspect_change = (static_cast<double>(info_.width) / info_.height) / (static_cast<double>(k->width) / k->height);
    const std::string sizes = std::to_string(k->width) + "x" + std::to_string(k->height) + " images, the source delivers " +
                              std::to_string(info_.width) + "x" + std::to_string(info_.height);
    if (!options_.scale_calibration) {
      return InvalidArgument("the calibration is for " + sizes +
                             " (calibrate that mode, choose it with the source's width= and height=, or scale the calibration "
                             "with --calib-scale when it is the same sensor at another resolution)");
    }
    if (std::abs(aspect_change - 1.0) > 0.005) {
      return InvalidArgument("the calibration is for " + sizes + ": another aspect ratio is another crop, which scaling cannot make");
    }
    options_.intrinsics = k->ScaledTo(info_.width, info_.height);
  }
  if (Status s = source_->Start(); !s.ok()) return s;
  stop_ = false;
  capture_thread_ = std::thread([this] {
    NameThisThread(kCaptureThreadName);
    CaptureLoop();
  });
  tracking_thread_ = std::thread([this] {
    NameThisThread(kTrackingThreadName);
    TrackingLoop();
  });
  if (options_.reconstruct) {
    recon_thread_ = std::thread([this] {
      NameThisThread(kMapperThreadName);
      ReconstructionLoop();
    });
  }
  return Status::Ok();
}

void Pipeline::Stop(bool solve_final_map) {
  if (!solve_final_map) discard_map_ = true;
  stop_ = true;
  {
    std::lock_guard lock(lockstep_mutex_);
    lockstep_cv_.notify_all();
  }
  frames_.Close();
  if (capture_thread_.joinable()) capture_thread_.join();
  if (tracking_thread_.joinable()) tracking_thread_.join();
  mapper_frames_.Close();
  {
    std::lock_guard lock(intrinsics_mutex_);
    intrinsics_cv_.notify_all();
  }
  if (recon_thread_.joinable()) recon_thread_.join();
  (void)source_->Stop();
}

bool Pipeline::WaitUntilFinished(std::chrono::milliseconds timeout) {
  std::unique_lock lock(stats_mutex_);
  return finished_cv_.wait_for(lock, timeout, [&] { return stats_.finished; });
}

PipelineStats Pipeline::Stats() const {
  std::lock_guard lock(stats_mutex_);
  return stats_;
}

std::shared_ptr<const MapSnapshot> Pipeline::CurrentMap() const {
  std::lock_guard lock(map_mutex_);
  return map_;
}

std::shared_ptr<const MapSnapshot> Pipeline::LockstepMap() {
  std::unique_lock lock(lockstep_mutex_);
  const auto lag = static_cast<std::uint64_t>(std::max(0, options_.lockstep_lag_keyframes));
  const std::uint64_t needed = keyframes_sent_ > lag ? keyframes_sent_ - lag : 0;
  if (needed == 0) return nullptr;  // no keyframe mapped yet: no map
  lockstep_cv_.wait(lock, [&] { return keyframes_done_ >= needed || mapper_gone_ || stop_; });
  if (keyframes_done_ < needed) return CurrentMap();  // stopping, or the mapper has gone
  auto it = map_after_keyframes_.find(needed);
  if (it == map_after_keyframes_.end()) return CurrentMap();
  std::shared_ptr<const MapSnapshot> map = it->second;
  map_after_keyframes_.erase(map_after_keyframes_.begin(), it);  // later frames need later maps
  return map;
}

void Pipeline::CaptureLoop() {
  // Live sources drop the oldest queued frame rather than wait; replays wait and lose nothing.
  const Overflow overflow = info_.live ? Overflow::kDropOldest : Overflow::kBlock;
  while (!stop_) {
    Expected<capture::Frame> frame = source_->Next(std::chrono::milliseconds(200));
    if (!frame.ok()) {
      const StatusCode code = frame.status().code();
      if (code == StatusCode::kTimeout) continue;
      if (code == StatusCode::kDeviceLost) {
        v1::Event event;
        event.set_wall_time_ns(WallClockNanoseconds());
        event.set_camera_lost(frame.status().message());
        publisher_->Event(event);
        continue;  // the source keeps looking for the camera
      }
      {
        std::lock_guard lock(stats_mutex_);
        if (code != StatusCode::kEndOfStream) stats_.last_error = frame.status().ToString();
      }
      break;
    }
    if (frame->flags.new_segment && frame->id.value() > 0) {
      v1::Event event;
      event.set_wall_time_ns(WallClockNanoseconds());
      event.set_camera_reconnected(info_.uri);
      publisher_->Event(event);
    }
    for (const capture::SkippedFrame& skipped : frame->skipped_before) {
      v1::Event event;
      event.set_wall_time_ns(WallClockNanoseconds());
      event.set_warning("frame " + std::to_string(skipped.id) + " skipped: " + skipped.why);
      publisher_->Event(event);
    }
    {
      std::lock_guard lock(stats_mutex_);
      ++stats_.frames_captured;
      stats_.frames_dropped += frame->flags.dropped_before;
      stats_.frames_undecodable.insert(stats_.frames_undecodable.end(), frame->skipped_before.begin(), frame->skipped_before.end());
    }
    if (!frames_.Push(std::move(*frame), overflow)) break;
  }
  frames_.Close();  // the tracker drains what is queued, then finishes
}

void Pipeline::MaybePublishPreview(const capture::Frame& frame) {
  if (!(options_.preview_fps > 0) || !publisher_->WantsPreview()) return;
  const auto now = std::chrono::steady_clock::now();
  if (last_preview_ && now - *last_preview_ < std::chrono::duration<double>(1.0 / options_.preview_fps)) return;
  Expected<capture::EncodedPreview> encoded = capture::EncodePreview(frame.grey, options_.preview);
  if (!encoded.ok()) return;
  last_preview_ = now;
  v1::Preview preview;
  preview.set_frame_id(frame.id.value());
  preview.set_device_time_ns(frame.device_time.nanoseconds());
  preview.set_width(static_cast<std::uint32_t>(encoded->width));
  preview.set_height(static_cast<std::uint32_t>(encoded->height));
  preview.set_source_width(static_cast<std::uint32_t>(frame.grey.cols));
  preview.set_source_height(static_cast<std::uint32_t>(frame.grey.rows));
  preview.set_jpeg(std::move(encoded->jpeg));
  publisher_->Preview(std::move(preview));
}

void Pipeline::TrackingLoop() {
  tracking::TrackerOptions tracker_options = options_.tracker;
  if (info_.live) tracker_options.refind_max_proposals = options_.live_refind_max_proposals;
  tracking::Tracker tracker(tracker_options);
  auto window_start = std::chrono::steady_clock::now();
  std::uint64_t window_frames = 0;
  std::optional<std::pair<int, int>> size;
  std::optional<Pose> last_good;   // the newest pose solved from the map
  // The change from the pose before last_good to last_good when they are consecutive frames: the
  // next frame is predicted to move as much again (re-finding searches only a few pixels).
  std::optional<Pose> last_motion;
  std::uint64_t last_good_frame = 0;
  // The tracks of the frame last_good is the pose of (empty: none since the map's world changed).
  std::vector<reconstruction::TrackObservation> posed_observations;
  reconstruction::LivePoints live_points(options_.live_points);
  std::shared_ptr<const MapSnapshot> live_points_map;  // the snapshot live_points was last reconciled with
  std::pair<int, int> live_world{0, 1};                 // (segment, segments) of the map last posed in
  // The tracks of the recent frames, so that a lost live pose can be carried from the map's newest
  // camera (seconds behind on a shared CPU) to the frame now by the turns between them.
  std::deque<std::pair<std::uint64_t, std::vector<reconstruction::TrackObservation>>> recent_tracks;
  std::uint64_t carried_from_version = 0;  // the map version a carry was last tried from
  const bool lockstep = options_.lockstep_replay && !info_.live;
  // Only when the tracker runs ahead of the mapper (a live source, a replay not in lockstep or
  // with a lag).
  const bool live_triangulation = options_.live_triangulation && !(lockstep && options_.lockstep_lag_keyframes <= 0);
  const reconstruction::RotationOnlyOptions& turn_test = lockstep ? options_.mapper.rotation_only : options_.live_turn;
  Intrinsics intrinsics;           // as used for the live pose (the map's once there is one)
  reconstruction::KeyframeSelectorOptions keyframe_options = options_.keyframes;
  keyframe_options.fixed_interval = options_.keyframe_interval;
  reconstruction::KeyframeSelector keyframes(keyframe_options);
  {
    std::lock_guard lock(stats_mutex_);
    stats_.keyframe_options = keyframe_options;
  }
  while (true) {
    std::optional<capture::Frame> frame = frames_.Pop(std::chrono::milliseconds(200));
    if (!frame) {
      if (frames_.closed_and_empty() || stop_) break;
      continue;
    }
    if (size && (frame->grey.cols != size->first || frame->grey.rows != size->second)) tracker.Reset();
    if (!size) {
      // The mapper's starting intrinsics, decided once from the first frame.
      std::lock_guard lock(intrinsics_mutex_);
      if (options_.intrinsics) {
        mapping_intrinsics_ = options_.intrinsics;
      } else if (frame->ground_truth) {
        mapping_intrinsics_ = frame->ground_truth->intrinsics;
      } else {
        mapping_intrinsics_ = Intrinsics::FromFieldOfView(frame->grey.cols, frame->grey.rows, 50.0);
        search_focal_ = true;
      }
      intrinsics = *mapping_intrinsics_;
      intrinsics_cv_.notify_all();
    }
    size = std::make_pair(frame->grey.cols, frame->grey.rows);
    // New features are detected after the live pose is out: they have no map points yet, and the
    // detection is a few milliseconds of the frame's latency.
    tracking::TrackedFrame tracked = tracker.TrackWithoutDetecting(frame->grey, frame->id, frame->device_time);
    reconstruction::MapperFrame mapped;
    mapped.frame_id = frame->id.value();
    mapped.time_ns = frame->device_time.nanoseconds();
    auto add_observations = [&](std::size_t from) {
      for (std::size_t i = from; i < tracked.observations.size(); ++i) {
        const tracking::Observation& o = tracked.observations[i];
        mapped.observations.push_back({o.id.value(), Eigen::Vector2d(o.x, o.y), o.confidence, ColourAt(*frame, o.x, o.y)});
      }
    };
    add_observations(0);

    // The live pose: resection against the newest map, from the previous pose.
    v1::FramePose pose;
    pose.set_frame_id(frame->id.value());
    pose.set_device_time_ns(frame->device_time.nanoseconds());
    const std::shared_ptr<const MapSnapshot> map = !options_.reconstruct ? nullptr : lockstep ? LockstepMap() : CurrentMap();
    v1::PoseStatus status = v1::POSE_INITIALISING;
    std::uint64_t refinds = 0;
    if (map && !map->empty()) {
      intrinsics = map->intrinsics;
      if (std::make_pair(map->segment, map->segments) != live_world) {
        // The map's world changed (a new segment, or a join moved this one): poses and live points
        // from before are in another world.
        live_world = {map->segment, map->segments};
        live_points.Clear();
        last_good.reset();
        last_motion.reset();
        posed_observations.clear();
      }
      if (map != live_points_map) {  // a new map: its points replace ours
        live_points.ForgetMapped(*map);
        live_points_map = map;
      }
      const Pose start = last_good ? *last_good : NewestCameraOf(*map);
      Expected<reconstruction::ResectionSummary> live = reconstruction::LocalizeFrame(
          *map, mapped.observations, start, options_.resection, live_triangulation ? &live_points.points() : nullptr,
          options_.live_points_below);
      if (live.ok() && live->status == reconstruction::ResectionStatus::kTracking) {
        status = v1::POSE_TRACKING;
        last_motion.reset();
        if (last_good && last_good_frame + 1 == mapped.frame_id) last_motion = live->cam_from_world * last_good->Inverse();
        last_good = live->cam_from_world;
        last_good_frame = mapped.frame_id;
        pose.set_inliers(static_cast<std::uint32_t>(live->inliers));
      } else {
        status = v1::POSE_LOST;
        if (live.ok()) pose.set_inliers(static_cast<std::uint32_t>(live->inliers));
        // The turn since the last posed frame keeps the pose (and the next resection's start) with
        // the camera through a stretch the map does not cover: a fast whip, or a map that lags the
        // camera by a second on a shared CPU. From the last posed frame, not just the previous one,
        // so that a frame or two that could not be turned does not end it while their tracks live.
        if (options_.live_rotation_only && last_good && !posed_observations.empty()) {
          if (std::optional<Pose> turned =
                  reconstruction::PoseByTurn(*last_good, posed_observations, mapped.observations, intrinsics, turn_test)) {
            status = v1::POSE_ROTATION_ONLY;
            last_motion.reset();
            last_good = *turned;
            last_good_frame = mapped.frame_id;
          }
        }
        if (status == v1::POSE_LOST && options_.live_rotation_only && map->version != carried_from_version) {
          // Lost, and a newer map: carried from its newest camera through the turns of the frames since.
          carried_from_version = map->version;
          if (std::optional<Pose> carried = CarryFromNewestCamera(*map, recent_tracks, mapped.observations, intrinsics, turn_test)) {
            status = v1::POSE_ROTATION_ONLY;
            last_motion.reset();
            last_good = *carried;
            last_good_frame = mapped.frame_id;
          }
        }
      }
      if (last_good) *pose.mutable_cam_from_world() = ToMessage(*last_good);
      pose.set_segment(static_cast<std::uint32_t>(map->segment));
      *pose.mutable_intrinsics() = ToMessage(intrinsics);
      // Re-finding (5.1.1): lost features with map points, predicted where the current pose
      // projects them; the tracker searches there in the next frame.
      if (status == v1::POSE_TRACKING && options_.refind_map_points) {
        const Pose next = last_motion ? *last_motion * *last_good : *last_good;
        for (FeatureId id : tracker.RefindableIds()) {
          auto it = map->points.find(map->MapTrack(id.value()));
          if (it == map->points.end() || it->second.segment != map->segment) continue;
          const Eigen::Vector3d in_camera = next * it->second.position;
          if (in_camera.z() <= 0) continue;
          const Eigen::Vector2d predicted = intrinsics.Project(in_camera);
          if (predicted.x() < 0 || predicted.y() < 0 || predicted.x() > size->first - 1 || predicted.y() > size->second - 1) continue;
          refinds += tracker.ProposeRefind(id, predicted) ? 1 : 0;
        }
      }
    }
    pose.set_status(status);
    const double latency_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - frame->received).count();
    pose.set_latency_ms(latency_ms);
    // Out before the new features are detected and the preview encoded: neither changes it.
    publisher_->Pose(std::move(pose));
    const std::size_t tracked_before_detection = tracked.observations.size();
    tracker.DetectNewFeatures(&tracked);
    add_observations(tracked_before_detection);
    // A frame resected against the map: its tracks triangulate live points.
    if (status == v1::POSE_TRACKING && live_triangulation) live_points.AddPosedFrame(*last_good, mapped.observations, *map);
    MaybePublishPreview(*frame);
    // The tracker follows its tracks from the previous frame it was given, whatever frames a live
    // source dropped in between: the newest posed frame's tracks and pose are where the next turn starts.
    if (status == v1::POSE_TRACKING || status == v1::POSE_ROTATION_ONLY) posed_observations = mapped.observations;
    if (options_.live_rotation_only && info_.live) {
      recent_tracks.emplace_back(mapped.frame_id, mapped.observations);
      while (recent_tracks.size() > kRecentTrackFrames) recent_tracks.pop_front();
    }
    v1::TrackBatch batch;
    batch.set_frame_id(frame->id.value());
    batch.set_device_time_ns(frame->device_time.nanoseconds());
    batch.mutable_points()->Reserve(tracked.alive());
    for (const tracking::Observation& o : tracked.observations) {
      v1::TrackedPoint* p = batch.add_points();
      p->set_feature_id(o.id.value());
      p->set_x(static_cast<float>(o.x));
      p->set_y(static_cast<float>(o.y));
      p->set_confidence(static_cast<float>(o.confidence));
    }
    for (FeatureId id : tracked.born) batch.add_born(id.value());
    for (const tracking::LostFeature& l : tracked.lost) batch.add_lost(l.id.value());
    for (FeatureId id : tracked.resumed) batch.add_resumed(id.value());
    publisher_->Tracks(std::move(batch));
    const bool keyframe = options_.reconstruct && keyframes.Consider(mapped.observations).keyframe;
    if (keyframe) {
      if (lockstep) {
        std::lock_guard lock(lockstep_mutex_);
        ++keyframes_sent_;
      }
      const bool reobserve = options_.reobserve_after_replay && !info_.live;
      if (reobserve || options_.close_loops) {
        std::vector<tracking::KeyframePoint> points;
        points.reserve(tracked.observations.size());
        for (const tracking::Observation& o : tracked.observations) points.push_back({o.id, o.x, o.y});
        std::lock_guard lock(reobserver_mutex_);
        if (reobserve) {
          if (!reobserver_) {
            tracking::ReobserverOptions reobserver = options_.reobserver;
            reobserver.window = options_.tracker.window;  // the windows the tracker matched
            reobserver_ = std::make_unique<tracking::Reobserver>(reobserver);
          }
          reobserver_->AddKeyframe(mapped.frame_id, frame->grey, points);
        }
        if (options_.close_loops) {
          if (!loop_finder_) loop_finder_ = std::make_unique<tracking::LoopFinder>(options_.loop_finder);
          loop_finder_->AddKeyframe(mapped.frame_id, frame->grey, points);
        }
      }
      (void)mapper_frames_.Push(std::move(mapped), Overflow::kBlock);
    }

    ++window_frames;
    const auto now = std::chrono::steady_clock::now();
    std::lock_guard lock(stats_mutex_);
    ++stats_.frames_tracked;
    stats_.keyframes = keyframes.summary();
    stats_.features_alive = tracked.alive();
    stats_.refinds_proposed += refinds;
    (status == v1::POSE_TRACKING         ? stats_.poses_tracking
     : status == v1::POSE_ROTATION_ONLY ? stats_.poses_rotation_only
     : status == v1::POSE_LOST          ? stats_.poses_lost
                                        : stats_.poses_initialising)++;
    recent_latency_ms_.push_back(latency_ms);
    if (now - window_start >= options_.stats_interval) {
      stats_.frames_per_second = static_cast<double>(window_frames) / std::chrono::duration<double>(now - window_start).count();
      stats_.latency_p50_ms = Percentile(recent_latency_ms_, 0.5);
      stats_.latency_p99_ms = Percentile(recent_latency_ms_, 0.99);
      recent_latency_ms_.clear();
      window_frames = 0;
      window_start = now;
      v1::Stats s;
      s.set_frames_per_second(stats_.frames_per_second);
      s.set_pose_latency_p50_ms(stats_.latency_p50_ms);
      s.set_pose_latency_p99_ms(stats_.latency_p99_ms);
      s.set_features_alive(static_cast<std::uint32_t>(stats_.features_alive));
      s.set_capture_queue_depth(static_cast<std::uint32_t>(frames_.size()));
      s.set_reconstruction_queue_depth(static_cast<std::uint32_t>(mapper_frames_.size()));
      s.set_frames_dropped(stats_.frames_dropped + frames_.dropped());
      s.set_frames_total(stats_.frames_tracked);
      s.set_map_version(stats_.map_version);
      s.set_map_points(stats_.map_points);
      s.set_map_segments(static_cast<std::uint32_t>(stats_.map_segments));
      publisher_->Stats(std::move(s));
    }
  }
  mapper_frames_.Close();  // the recon thread maps what is queued, then the final map
  std::lock_guard lock(stats_mutex_);
  stats_.frames_dropped += frames_.dropped();
  if (!options_.reconstruct) {
    stats_.finished = true;
    finished_cv_.notify_all();
  }
}

void Pipeline::ReconstructionLoop() {
  if (info_.live && options_.live_mapper_niceness != 0) {
    // Linux applies a thread id's niceness to that thread alone. Failing leaves the mapper as it is.
    if (setpriority(PRIO_PROCESS, static_cast<id_t>(gettid()), getpriority(PRIO_PROCESS, 0) + options_.live_mapper_niceness) != 0) {
      v1::Event event;
      event.set_wall_time_ns(WallClockNanoseconds());
      event.set_warning(std::string("could not lower the mapper thread's priority: ") + std::strerror(errno));
      publisher_->Event(event);
    }
  }
  std::optional<Intrinsics> start;
  bool search = false;
  {
    std::unique_lock lock(intrinsics_mutex_);
    intrinsics_cv_.wait(lock, [&] { return mapping_intrinsics_.has_value() || mapper_frames_.closed_and_empty(); });
    start = mapping_intrinsics_;
    search = search_focal_;
  }
  if (start) {
    reconstruction::MapperOptions mapper_options = options_.mapper;
    mapper_options.windows.search_focal = mapper_options.windows.search_focal || search;
    // A calibrated camera keeps its focal length and lens unless told otherwise; a guessed focal
    // length is refined once the shape and motion have converged (4.4.1.6).
    mapper_options.windows.refine_focal = search || options_.refine_given_intrinsics;
    mapper_options.windows.refine_distortion = options_.refine_given_intrinsics && start->model != DistortionModel::kNone;
    // A lockstep replay gives the same map every time, and Ceres on several threads sums in another
    // order each run: its final refinement stays on one thread.
    const bool lockstep = options_.lockstep_replay && !info_.live;
    if (lockstep) mapper_options.final_threads = 1;
    reconstruction::Mapper mapper(*start, mapper_options);
    // A block after a blackout or a whip shares no tracks with the map: the loop finder's
    // descriptors of the keyframes link its tracks to the map's by appearance (mapper.h).
    const tracking::LoopFinder* finder_after_tracking = nullptr;  // once tracking has ended
    mapper.SetRelinkSource([this, &finder_after_tracking](std::uint64_t new_frame_id, const std::vector<std::uint64_t>& old_frame_ids) {
      std::vector<reconstruction::TrackLink> links;
      std::lock_guard lock(reobserver_mutex_);
      const tracking::LoopFinder* finder = finder_after_tracking != nullptr ? finder_after_tracking : loop_finder_.get();
      if (finder == nullptr) return links;
      for (const tracking::LoopLink& l : finder->LinkTo(new_frame_id, old_frame_ids)) {
        links.push_back({l.old_frame_id, l.new_frame_id, l.old_id.value(), l.new_id.value()});
      }
      return links;
    });
    const std::size_t window = static_cast<std::size_t>(mapper_options.windows.window);
    while (true) {
      std::optional<reconstruction::MapperFrame> frame = mapper_frames_.Pop(std::chrono::milliseconds(200));
      if (!frame) {
        if (mapper_frames_.closed_and_empty()) break;
        continue;
      }
      auto done_with_frame = [&] {
        std::lock_guard lock(lockstep_mutex_);
        ++keyframes_done_;
        if (lockstep) map_after_keyframes_[keyframes_done_] = CurrentMap();
        lockstep_cv_.notify_all();
      };
      auto add_frame = [&](reconstruction::MapperFrame f) {
        if (Status s = mapper.AddFrame(std::move(f)); !s.ok()) {
          v1::Event event;
          event.set_wall_time_ns(WallClockNanoseconds());
          event.set_warning("mapper: " + s.message());
          publisher_->Event(event);
          done_with_frame();
          return false;
        }
        return true;
      };
      if (!add_frame(std::move(*frame))) continue;
      if (info_.live) {
        // Every keyframe already waiting joins before the next block, so that the thinning below
        // sees the whole backlog: a block takes longer than the frames of a window take to arrive
        // on a shared CPU, and the queue, not the mapper, would otherwise hold it.
        while (std::optional<reconstruction::MapperFrame> more = mapper_frames_.Pop(std::chrono::milliseconds(0))) {
          if (add_frame(std::move(*more))) done_with_frame();
        }
      }
      if (stop_) continue;  // stopping: take the queued frames, solve only the final map
      if (info_.live && mapper.pending_frames() > window * static_cast<std::size_t>(std::max(1, options_.max_pending_windows))) {
        const std::size_t skipped = mapper.SkipToNewest();
        std::lock_guard lock(stats_mutex_);
        stats_.frames_skipped_by_mapper += skipped;
      }
      const std::size_t shortest = static_cast<std::size_t>(mapper_options.min_window);
      if (info_.live && options_.thin_pending_keyframes && mapper.pending_frames() > 2 * shortest) {
        // Every other one at most: kept keyframes further apart than that share too few tracks.
        const std::size_t thinned = mapper.ThinPending(std::max(shortest, (mapper.pending_frames() + 1) / 2));
        std::lock_guard lock(stats_mutex_);
        stats_.frames_skipped_by_mapper += thinned;
      }
      while (mapper.HasBlockReady() && !stop_) {
        Expected<reconstruction::MapUpdate> update = mapper.SolveNextBlock();
        if (!update.ok()) {
          std::lock_guard lock(stats_mutex_);
          stats_.last_error = "mapper: " + update.status().ToString();
          break;
        }
        {
          std::lock_guard lock(map_mutex_);
          map_ = mapper.snapshot();
        }
        PublishUpdate(*update, false);
      }
      done_with_frame();
    }
    // A reset drops the map: nothing more to solve or publish.
    if (!discard_map_) {
      std::unique_ptr<tracking::LoopFinder> loop_finder;
      {
        std::lock_guard lock(reobserver_mutex_);
        loop_finder = std::move(loop_finder_);  // tracking has ended: no more keyframes
        finder_after_tracking = loop_finder.get();
      }
      tracking::LoopFinderSummary loop_search;
      reconstruction::LoopSource find_loops;
      if (loop_finder) {
        find_loops = [&](const std::map<std::uint64_t, Pose>& poses) {
          std::vector<reconstruction::TrackLink> links;
          for (const tracking::LoopLink& l : loop_finder->Find(poses, &loop_search)) {
            links.push_back({l.old_frame_id, l.new_frame_id, l.old_id.value(), l.new_id.value()});
          }
          return links;
        };
      }
      // reobserve_after_replay: the first round of re-observation joins the final refinement;
      // further rounds each refine again.
      std::unique_ptr<tracking::Reobserver> reobserver;
      {
        std::lock_guard lock(reobserver_mutex_);
        reobserver = std::move(reobserver_);  // tracking has ended: no more keyframes
      }
      reconstruction::LateObservationSource find_late;
      if (reobserver && options_.reobserve_rounds > 0) {
        find_late = [&](const MapSnapshot& map) { return FindLateObservations(map, reobserver.get()); };
      }
      Expected<reconstruction::MapUpdate> final_update = mapper.Finish(find_loops, find_late);
      if (final_update.ok()) {
        {
          std::lock_guard lock(stats_mutex_);
          stats_.final_seconds = final_update->seconds;
          stats_.loop_search = loop_search;
          stats_.loop_closure = final_update->loops;
          stats_.reobservations += static_cast<std::uint64_t>(final_update->late_observations);
        }
        if (reobserver && final_update->late_observations > 0 && options_.reobserve_rounds > 1) {
          if (std::optional<reconstruction::MapUpdate> again = Reobserve(&mapper, reobserver.get(), options_.reobserve_rounds - 1)) {
            reconstruction::MergeUpdates(&*final_update, *again);
          }
        }
        {
          std::lock_guard lock(map_mutex_);
          map_ = mapper.snapshot();
        }
        PublishUpdate(*final_update, true);
      } else {
        v1::Event event;
        event.set_wall_time_ns(WallClockNanoseconds());
        event.set_warning("no final map: " + final_update.status().message());
        publisher_->Event(event);
      }
      std::lock_guard lock(reobserver_mutex_);
      finder_after_tracking = nullptr;  // loop_finder goes now
    }
  }
  {
    std::lock_guard lock(lockstep_mutex_);
    mapper_gone_ = true;
    lockstep_cv_.notify_all();
  }
  std::lock_guard lock(stats_mutex_);
  stats_.finished = true;
  finished_cv_.notify_all();
}

reconstruction::LateObservations Pipeline::FindLateObservations(const MapSnapshot& map, tracking::Reobserver* reobserver) {
  reconstruction::LateObservations late;
  if (map.empty() || stop_) return late;
  const auto start = std::chrono::steady_clock::now();
  struct AddTime {
    std::chrono::steady_clock::time_point start;
    Pipeline* pipeline;
    ~AddTime() {
      std::lock_guard lock(pipeline->stats_mutex_);
      pipeline->stats_.reobserve_seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    }
  } add_time{start, this};
  const double min_cosine = std::cos(options_.reobserve_max_angle_deg * M_PI / 180.0);
  const double margin = options_.tracker.window / 2 + 1;
  const Intrinsics& k = map.intrinsics;
  // Each point's keyframes (indices in order): a keyframe close to them saw the point leave the
  // view or the tracker lose it a moment ago; only revisits are worth the search.
  const std::vector<std::uint64_t> keyframes = reobserver->Keyframes();
  std::unordered_map<std::uint64_t, std::vector<int>> seen_at;
  for (int i = 0; i < static_cast<int>(keyframes.size()); ++i) {
    for (const auto& [track, point] : map.points) {
      if (reobserver->Observed(keyframes[static_cast<std::size_t>(i)], FeatureId(track))) seen_at[track].push_back(i);
    }
  }
  const int gap = options_.reobserve_min_gap_keyframes;
  std::vector<tracking::Prediction> predictions;
  for (int i = 0; i < static_cast<int>(keyframes.size()); ++i) {
    const std::uint64_t frame_id = keyframes[static_cast<std::size_t>(i)];
    auto camera = map.cameras.find(frame_id);
    if (camera == map.cameras.end()) continue;
    const Pose& cam_from_world = camera->second.cam_from_world;
    const Eigen::Vector3d centre = cam_from_world.Center();
    for (const auto& [track, point] : map.points) {
      const FeatureId id(track);
      std::uint64_t birth_frame = 0;
      if (reobserver->Observed(frame_id, id) || !reobserver->BirthFrame(id, &birth_frame)) continue;
      if (!reconstruction::IsRevisit(seen_at[track], i, gap)) continue;
      auto birth_camera = map.cameras.find(birth_frame);
      if (birth_camera == map.cameras.end()) continue;
      const Eigen::Vector3d in_camera = cam_from_world * point.position;
      if (in_camera.z() <= 0) continue;
      const Eigen::Vector2d pixel = k.Project(in_camera);
      if (pixel.x() < margin || pixel.y() < margin || pixel.x() > k.width - 1 - margin || pixel.y() > k.height - 1 - margin) {
        continue;
      }
      const Eigen::Vector3d now = (point.position - centre).normalized();
      const Eigen::Vector3d then = (point.position - birth_camera->second.cam_from_world.Center()).normalized();
      if (now.dot(then) < min_cosine) continue;
      predictions.push_back({frame_id, id, pixel});
    }
  }
  const std::vector<tracking::Reobservation> found = reobserver->Find(predictions);
  late.reserve(found.size());
  for (const tracking::Reobservation& r : found) {
    late.push_back({r.frame_id, {r.id.value(), Eigen::Vector2d(r.x, r.y), r.confidence}});
    reobserver->MarkObserved(r.frame_id, r.id);
  }
  return late;
}

std::optional<reconstruction::MapUpdate> Pipeline::Reobserve(reconstruction::Mapper* mapper, tracking::Reobserver* reobserver,
                                                             int rounds) {
  std::optional<reconstruction::MapUpdate> merged;
  for (int round = 0; round < rounds && !stop_; ++round) {
    const std::shared_ptr<const MapSnapshot> map = mapper->snapshot();
    if (!map || map->empty()) break;
    const reconstruction::LateObservations late = FindLateObservations(*map, reobserver);
    int added = 0;
    Expected<reconstruction::MapUpdate> update = mapper->AddLateObservations(late, options_.reobserve_iterations, &added);
    {
      std::lock_guard lock(stats_mutex_);
      stats_.reobservations += static_cast<std::uint64_t>(added);
      if (!update.ok()) stats_.last_error = "re-observation: " + update.status().ToString();
    }
    if (!update.ok() || added == 0) break;
    if (merged) {
      reconstruction::MergeUpdates(&*merged, *update);
    } else {
      merged = std::move(*update);
    }
  }
  return merged;
}

void Pipeline::PublishUpdate(const reconstruction::MapUpdate& update, bool final) {
  const std::shared_ptr<const MapSnapshot> map = CurrentMap();
  if (!update.focal_choice.empty()) {
    std::lock_guard lock(stats_mutex_);
    stats_.focal_choice = update.focal_choice;
  }
  if (!update.intrinsics_refused.empty()) {
    v1::Event event;
    event.set_wall_time_ns(WallClockNanoseconds());
    event.set_warning("the refined intrinsics were refused (" + update.intrinsics_refused + "); the calibration is kept");
    publisher_->Event(event);
  }
  if (update.solved_window) {
    v1::Event event;
    event.set_wall_time_ns(WallClockNanoseconds());
    v1::BlockSummary* b = event.mutable_block_solved();
    b->set_block_id(stats_.blocks_solved);
    b->set_first_frame_id(static_cast<std::uint64_t>(update.block.first_frame));
    b->set_last_frame_id(static_cast<std::uint64_t>(update.block.last_frame));
    b->set_points(static_cast<std::uint32_t>(update.block.points));
    b->set_rms_error_px(update.block.rms_px);
    b->set_solve_ms((update.window_seconds > 0 ? update.window_seconds : update.seconds) * 1e3);
    b->set_factorize_ms(update.block.factorize_seconds * 1e3);
    b->set_refine_ms(update.refine_seconds * 1e3);
    b->set_accepted(update.block.accepted);
    b->set_extended_from_map(update.block.extended_from_map);
    b->set_block_model(update.block.block_model);
    b->set_message(update.block.message);
    publisher_->Event(event);
  }
  if (update.solved_window) {
    std::lock_guard lock(stats_mutex_);
    ++stats_.blocks_solved;
    stats_.blocks_accepted += update.block.accepted;
  }
  const bool changed = !update.points_added.empty() || !update.points_updated.empty() || !update.points_removed.empty() ||
                       !update.cameras_added.empty() || !update.cameras_updated.empty();
  if (!changed && !final) return;
  v1::MapDelta delta;
  delta.set_base_version(map_version_);
  delta.set_version(++map_version_);
  for (std::uint64_t id : update.points_added) {
    if (auto it = map->points.find(id); it != map->points.end()) *delta.add_points_added() = PointMessage(id, it->second);
  }
  for (std::uint64_t id : update.points_updated) {
    if (auto it = map->points.find(id); it != map->points.end()) *delta.add_points_updated() = PointMessage(id, it->second);
  }
  for (std::uint64_t id : update.points_removed) delta.add_points_removed(id);
  if (update.segment_started >= 0) {
    delta.set_segment_started(true);
    delta.set_started_segment(static_cast<std::uint32_t>(update.segment_started));
  }
  for (const auto& [segment, into] : update.segments_joined) {
    v1::SegmentJoin* join = delta.add_segments_joined();
    join->set_segment(static_cast<std::uint32_t>(segment));
    join->set_into(static_cast<std::uint32_t>(into));
  }
  const std::set<std::uint64_t> added(update.cameras_added.begin(), update.cameras_added.end());
  for (std::uint64_t id : update.cameras_added) {
    if (auto it = map->cameras.find(id); it != map->cameras.end()) *delta.add_cameras_added() = CameraMessage(id, it->second, map->intrinsics);
  }
  if (update.intrinsics_changed) {
    // Every camera carries the intrinsics: all of them changed.
    for (const auto& [id, c] : map->cameras) {
      if (added.count(id) == 0) *delta.add_cameras_updated() = CameraMessage(id, c, map->intrinsics);
    }
  } else {
    for (std::uint64_t id : update.cameras_updated) {
      if (auto it = map->cameras.find(id); it != map->cameras.end()) *delta.add_cameras_updated() = CameraMessage(id, it->second, map->intrinsics);
    }
  }
  auto snapshot = std::make_shared<const v1::MapSnapshot>(ToMessage(*map, map_version_));
  {
    std::lock_guard lock(stats_mutex_);
    stats_.map_version = map_version_;
    stats_.map_points = map->points.size();
    stats_.map_cameras = map->cameras.size();
    stats_.map_segments = map->segments;
    stats_.focal_px = map->intrinsics.fx;
  }
  publisher_->Map(std::move(delta), std::move(snapshot), final);
}

}  // namespace parasight::pipeline
