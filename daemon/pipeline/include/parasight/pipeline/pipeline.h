#pragma once
// The live pipeline (DESIGN.md "Data flow and threads"):
//   capture thread   FrameSource -> bounded frame queue (live: drop oldest, counted; replay: block)
//   tracking thread  Tracker -> TrackBatch; the live pose by resection against the newest map
//                    snapshot -> FramePose; lost map points predicted into the next frame for re-finding
//   recon thread     Mapper: a block per (window - overlap) frames -> MapDelta + the new snapshot;
//                    at the end of a finite source, or on Stop(), the tail block and a full refinement
// Results go to a Publisher (the server), which must never block.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "parasight.pb.h"
#include "parasight/capture/frame_source.h"
#include "parasight/common/intrinsics.h"
#include "parasight/common/status.h"
#include "parasight/pipeline/bounded_queue.h"
#include "parasight/reconstruction/live_points.h"
#include "parasight/reconstruction/keyframes.h"
#include "parasight/reconstruction/mapper.h"
#include "parasight/tracking/loop_finder.h"
#include "parasight/tracking/reobserver.h"
#include "parasight/capture/preview.h"
#include "parasight/tracking/tracker.h"

namespace parasight::pipeline {

// Where results go. Implementations must not block the calling thread for long.
class Publisher {
 public:
  virtual ~Publisher() = default;
  virtual void Pose(v1::FramePose pose) = 0;
  virtual void Tracks(v1::TrackBatch tracks) = 0;
  virtual void Stats(v1::Stats stats) = 0;
  virtual void Event(v1::Event event) = 0;
  // After each block that changed the map (on the recon thread): what changed, and the whole map
  // after the change (snapshot->version() == delta.version()). `final`: the end-of-session map.
  virtual void Map(v1::MapDelta delta, std::shared_ptr<const v1::MapSnapshot> snapshot, bool final) = 0;
  // Preview images are encoded only while someone wants them (a viewer subscribed to them).
  virtual bool WantsPreview() const { return false; }
  virtual void Preview(v1::Preview /*preview*/) {}
};

// The pipeline's threads by name, as `top -H` shows them.
inline constexpr const char* kCaptureThreadName = "ps-capture";
inline constexpr const char* kTrackingThreadName = "ps-tracking";
inline constexpr const char* kMapperThreadName = "ps-mapper";

struct PipelineOptions {
  tracking::TrackerOptions tracker;
  std::size_t frame_queue = 4;  // frames between capture and tracking (replays: lossless, they wait)
  // A live source: frames waiting for the tracker. One keeps only the newest: when tracking a frame
  // takes longer than the frame interval, a queue of n frames adds n intervals to every pose's
  // latency, and a frame that waited that long is worth less than the one that replaced it.
  std::size_t live_frame_queue = 1;
  // A live source: the mapper's thread runs at this niceness (setpriority; 0 = as the process),
  // so the tracking thread takes a core whenever a frame is there and the live pose never waits
  // for a block. Replays keep the mapper at the process's niceness (the tracker waits for it).
  int live_mapper_niceness = 10;
  // A live source: the tracker searches at most this many re-finding proposals a frame, the most
  // recently lost first (tracker.refind_max_proposals; replays search every one). A hand-held
  // camera turning in place can have several hundred lost features with map points in view, and
  // each costs about 20 microseconds.
  int live_refind_max_proposals = 100;
  std::chrono::milliseconds stats_interval{1000};
  bool reconstruct = true;      // false: tracks only, every pose POSE_INITIALISING
  reconstruction::MapperOptions mapper = DefaultMapperOptions();
  // The camera's calibration. Without one: the synthetic camera's own (it is a calibrated camera),
  // otherwise a 50-degree horizontal field of view as a first guess with the focal search on.
  std::optional<Intrinsics> intrinsics;
  // A given calibration is held fixed; true releases its focal length and lens coefficients in the
  // map's refinements too (a calibration of another zoom or focus setting, a lens that has moved).
  bool refine_given_intrinsics = false;
  // A calibration for another image size than the source's is refused (another size is usually
  // another mode: binned, cropped); true scales it to the source's size instead when the aspect
  // ratios agree within 0.5 % (the same sensor read out at another resolution).
  bool scale_calibration = false;
  // The live pose's resection. Its focal length is the map's, never solved from the frame: the
  // through-the-lens solver frees it below four points, where three points are then always fitted
  // exactly, and a pose "tracked" from three points can be tens of degrees off.
  reconstruction::ResectionOptions resection = DefaultLiveResectionOptions();
  // Which tracked frames go to the mapper (keyframes; reconstruction/keyframes.h): by image motion
  // and track survival, so that a turntable, a slow pan and a fast hand-held turn all get keyframes
  // as often as their motion needs. The other frames get their pose from the live resection only.
  // Windows are counted in keyframes.
  reconstruction::KeyframeSelectorOptions keyframes;
  // Every n-th tracked frame a keyframe instead (0: by motion, as above).
  int keyframe_interval = 0;
  // A live source whose unsolved keyframes exceed this many windows skips to the newest window.
  int max_pending_windows = 3;
  // ... and before that, once more than twice the shortest window (MapperOptions::min_window) of
  // keyframes wait for a window, every other one is dropped (Mapper::ThinPending), so the map keeps
  // up with the camera on a shared CPU. false: never thinned.
  bool thin_pending_keyframes = true;
  bool refind_map_points = true;  // predict lost map points into the next frame (thesis 5.1.1)
  // When the tracker runs ahead of the mapper (live sources, replays without lockstep): the live
  // pose triangulates tracks from its own recent poses and resects against them too until the map
  // has them (reconstruction/live_points.h). Lockstep replays do not need it (the map never lags).
  bool live_triangulation = true;
  reconstruction::LivePointsOptions live_points;
  // ... used only while fewer than this many of the frame's tracks have map points: they are
  // triangulated from live poses and less accurate than the map's refined points.
  int live_points_below = 60;
  // A frame the live pose cannot resect gets the turn its tracks show from the frame before
  // (POSE_ROTATION_ONLY) when the frame before was posed, instead of repeating the last pose.
  bool live_rotation_only = true;
  // The turn test of those frames when the tracker runs ahead of the mapper (live sources, replays
  // without lockstep; a lockstep replay uses the mapper's). Looser than the mapper's: while the map
  // lags, the turns carry the live pose from frame to frame, and between consecutive hand-held
  // frames the parallax of near points and the rolling shutter leave residuals of a few pixels on a
  // turn that is still right to a fraction of a degree; one refused frame ends the carry.
  reconstruction::RotationOnlyOptions live_turn = DefaultLiveTurnOptions();
  // Replays (not live sources): the live pose and the re-finding of each frame see the map as it
  // was once the mapper had taken every keyframe but the newest `lockstep_lag_keyframes` sent
  // before that frame; the tracker waits for that map when it is not there yet. The map each frame
  // sees then does not depend on thread timing, and a replay gives the same result every time.
  // Live sources never wait. A lag lets the tracker follow the next keyframes while the mapper
  // solves a block, which is faster on two cores, but the live pose and the re-finding then see an
  // older map: fewer lost features are found again and the final map is less accurate (so 0: the
  // tracker waits for every keyframe to be mapped).
  bool lockstep_replay = true;
  int lockstep_lag_keyframes = 0;
  // Finite sources (replays, the synthetic camera): after the final map, each map point is looked
  // for in the keyframes that did not observe it, where the map predicts it, by its window at birth
  // (tracking::Reobserver); matches become observations, refined with the final map (the first
  // round) and then again after each further round, up to `reobserve_rounds` rounds. This closes loops the frame-to-frame tracker cannot (a turntable's
  // last frame beside its first). Only revisits are searched: keyframes at least
  // `reobserve_min_gap_keyframes` from every keyframe that observed the point (nearer ones saw it
  // leave a moment ago) that see it within `reobserve_max_angle_deg` of its birth view (beyond, the
  // window's appearance has changed too much).
  bool reobserve_after_replay = true;
  int reobserve_rounds = 1;
  int reobserve_min_gap_keyframes = 8;
  int reobserve_iterations = 10;  // of the whole-map refinement after each further round (it starts converged)
  double reobserve_max_angle_deg = 25.0;
  tracking::ReobserverOptions reobserver;
  // Every source: each keyframe's tracked features get appearance descriptors
  // (tracking::LoopFinder), and when the session ends the keyframes that see a place seen long
  // before are linked to it and the drift between them is corrected before the final refinement
  // (reconstruction/loop_closure.h). The frame-to-frame tracker never reconnects a place it lost.
  bool close_loops = true;
  tracking::LoopFinderOptions loop_finder;

  // Preview images for viewers (STREAM_PREVIEW), encoded on the tracking thread only while the
  // publisher wants them: at most `preview_fps` per second (0: never).
  double preview_fps = 5.0;
  capture::PreviewOptions preview;

  static reconstruction::MapperOptions DefaultMapperOptions();
  static reconstruction::RotationOnlyOptions DefaultLiveTurnOptions();
  static reconstruction::ResectionOptions DefaultLiveResectionOptions();

  // False (and `error` says which, when given) for settings a pipeline cannot run with: the
  // tracker's, the keyframe selector's, the mapper's (when it reconstructs) and its own. Start()
  // refuses them with the reason, before any thread runs.
  bool IsValid(std::string* error = nullptr) const;
};

struct PipelineStats {
  std::uint64_t frames_captured = 0;
  std::uint64_t frames_tracked = 0;
  std::uint64_t frames_dropped = 0;  // by the queue (live sources) and by the source itself
  double frames_per_second = 0;      // tracked, over the last stats interval
  double latency_p50_ms = 0;         // frame arrival to its pose, over the last stats interval
  double latency_p99_ms = 0;
  int features_alive = 0;
  std::uint64_t poses_tracking = 0, poses_lost = 0, poses_initialising = 0, poses_rotation_only = 0;
  std::uint64_t refinds_proposed = 0;
  std::uint64_t reobservations = 0;  // observations added after the replay (reobserve_after_replay)
  double reobserve_seconds = 0;      // the re-observation rounds, refinements included
  double final_seconds = 0;          // the mapper's Finish(): the tail block and the whole-map refinement
  // close_loops: the pairs of keyframes linked by appearance and what closing them did.
  tracking::LoopFinderSummary loop_search;
  reconstruction::LoopClosureSummary loop_closure;
  std::uint64_t blocks_solved = 0, blocks_accepted = 0;
  std::uint64_t frames_skipped_by_mapper = 0;  // keyframes skipped or thinned away (live sources)
  // Frames the source could not decode (each also an Event warning), by frame id and why.
  std::vector<capture::SkippedFrame> frames_undecodable;
  // How the keyframes were chosen so far, and with which settings:
  // keyframes.Describe(keyframe_options) says it in one line.
  reconstruction::KeyframeSelectorSummary keyframes;
  reconstruction::KeyframeSelectorOptions keyframe_options;
  std::uint64_t map_version = 0;
  std::uint64_t map_points = 0, map_cameras = 0;
  int map_segments = 1;  // apart now (reconstruction::MapSnapshot::segments)
  double focal_px = 0;               // the map's current focal length
  bool finished = false;             // a finite source ended and its map is final
  std::string last_error;
  std::string focal_choice;  // without a calibration: how the starting focal length was found
};

class Pipeline {
 public:
  Pipeline(std::unique_ptr<capture::FrameSource> source, PipelineOptions options, Publisher* publisher);
  ~Pipeline();  // stops
  Pipeline(const Pipeline&) = delete;
  Pipeline& operator=(const Pipeline&) = delete;

  Status Start();
  // Stops capture and tracking; the recon thread then writes the final map (tail block and full
  // refinement) before it returns, unless `solve_final_map` is false (a reset drops the map: the
  // block in progress finishes, nothing more is solved or published).
  void Stop(bool solve_final_map = true);
  // Blocks until a finite source has been fully processed and its final map published (or Stop()).
  bool WaitUntilFinished(std::chrono::milliseconds timeout);
  PipelineStats Stats() const;
  const capture::SourceInfo& source_info() const { return info_; }

 private:
  void CaptureLoop();
  void TrackingLoop();
  void MaybePublishPreview(const capture::Frame& frame);  // tracking thread
  void ReconstructionLoop();
  void PublishUpdate(const reconstruction::MapUpdate& update, bool final);
  // reobserve_after_replay: the map's points found again in the keyframes that had lost them.
  reconstruction::LateObservations FindLateObservations(const reconstruction::MapSnapshot& map, tracking::Reobserver* reobserver);
  // Further rounds of it on the final map, each refined; returns their merged update.
  std::optional<reconstruction::MapUpdate> Reobserve(reconstruction::Mapper* mapper, tracking::Reobserver* reobserver, int rounds);
  std::shared_ptr<const reconstruction::MapSnapshot> CurrentMap() const;

  std::unique_ptr<capture::FrameSource> source_;
  PipelineOptions options_;
  Publisher* publisher_;
  std::optional<std::chrono::steady_clock::time_point> last_preview_;  // tracking thread
  capture::SourceInfo info_;
  BoundedQueue<capture::Frame> frames_;
  BoundedQueue<reconstruction::MapperFrame> mapper_frames_;
  // Keyframe images for reobserve_after_replay: filled by the tracking thread, read by the recon
  // thread after the last keyframe.
  std::mutex reobserver_mutex_;
  std::unique_ptr<tracking::Reobserver> reobserver_;
  std::unique_ptr<tracking::LoopFinder> loop_finder_;  // close_loops; same mutex and hand-over
  std::atomic<bool> stop_{false};
  std::atomic<bool> discard_map_{false};
  std::thread capture_thread_, tracking_thread_, recon_thread_;
  mutable std::mutex stats_mutex_;
  std::condition_variable finished_cv_;
  PipelineStats stats_;
  std::vector<double> recent_latency_ms_;

  // Set by the tracking thread from the first frame, read by the recon thread when it starts mapping.
  std::mutex intrinsics_mutex_;
  std::condition_variable intrinsics_cv_;
  std::optional<Intrinsics> mapping_intrinsics_;
  bool search_focal_ = false;

  // Lockstep: keyframes handed to the mapper and keyframes it has fully processed, and the map
  // after each of the latter (by that count; the tracker drops the ones it no longer needs).
  std::mutex lockstep_mutex_;
  std::condition_variable lockstep_cv_;
  std::uint64_t keyframes_sent_ = 0, keyframes_done_ = 0;
  std::map<std::uint64_t, std::shared_ptr<const reconstruction::MapSnapshot>> map_after_keyframes_;
  bool mapper_gone_ = false;
  // lockstep_replay: the map a frame sees (waits for it).
  std::shared_ptr<const reconstruction::MapSnapshot> LockstepMap();

  mutable std::mutex map_mutex_;
  std::shared_ptr<const reconstruction::MapSnapshot> map_;  // swapped whole by the recon thread
  std::uint64_t map_version_ = 0;                           // recon thread only
};

// The protocol's form of a map.
v1::MapSnapshot ToMessage(const reconstruction::MapSnapshot& map, std::uint64_t version);
v1::Pose ToMessage(const Pose& pose);
v1::Intrinsics ToMessage(const Intrinsics& intrinsics);

// A solve_view control request answered (reconstruction/view_control.h): what parasightd and the
// demo's viewer server reply. kInvalidArgument for a goal behind the camera or bad intrinsics.
Expected<v1::ControlReply::SolvedView> AnswerSolveView(const v1::ControlRequest::SolveView& request);
// A camera path's frames from its keyframes and control points (reconstruction/camera_path.h): the
// build_camera_path answer, and what `parasight render-path` renders.
Expected<v1::CameraPath> BuildCameraPath(const v1::CameraPath& path);

}  // namespace parasight::pipeline
