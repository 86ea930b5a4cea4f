#pragma once
// The streaming form of the windowed reconstruction (thesis 5.1.2, DESIGN.md "recon thread"):
// tracked frames arrive one by one; every (window - overlap) frames the newest window is factorized
// on its own, checked, pasted onto the map by the robust similarity over shared points and camera
// centres, the points no block covered are triangulated, and the recent blocks are refined with
// Ceres while older cameras stay fixed. Each solved block yields an immutable MapSnapshot (swapped
// in by the caller, so the live pose reads a consistent map while the next block is solved) and a
// MapUpdate naming what changed. Finish() solves the tail and refines everything, the focal length
// released (4.4.1.6).
//
// Ids: cameras by the frame id given to AddFrame, points by track (feature) id, both stable.
//
// Segments: when a block can be neither pasted onto the map nor posed from it (the camera came
// back from a stretch the map does not cover, or a live mapper fell behind and skipped frames), it
// starts a new map segment in a world of its own, so the session goes on. Later blocks extend the
// newest segment. Each block of a segment also asks the relink source for links by appearance
// between its newest keyframes and the keyframes of every older segment; a keyframe that the
// links pose in an older segment (robust resection) gives the similarity between the two, and the
// newer segment joins the older one: moved by it, the linked tracks made one point, and refined
// against it. Cameras and points carry the id of the segment they are in; the live pose uses the
// newest segment.

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"
#include "parasight/reconstruction/loop_closure.h"
#include "parasight/reconstruction/resection.h"
#include "parasight/reconstruction/rotation_only.h"
#include "parasight/reconstruction/windowed.h"

namespace parasight::reconstruction {

struct TrackObservation {
  std::uint64_t track = 0;
  Eigen::Vector2d pixel = Eigen::Vector2d::Zero();  // distorted pixels, as tracked
  double confidence = 1.0;
  std::uint32_t colour_rgb = 0;  // 0xRRGGBB of the image where the track is (0: unknown)
};

// The pose of a camera that turned about its centre from `from_pose` (the frame whose tracks are
// `from`) to the frame whose tracks are `to`, from the rotation their shared tracks show
// (EstimateRotationOnly); nullopt when too few of them agree on one.
std::optional<Pose> PoseByTurn(const Pose& from_pose, const std::vector<TrackObservation>& from, const std::vector<TrackObservation>& to,
                               const Intrinsics& intrinsics, const RotationOnlyOptions& options = {});

// The pose of the last of `frames` (each a frame's tracks, in order) for a camera that was at
// `start` in the first and turned about its centre since, chaining PoseByTurn from frame to frame; a
// frame whose turn is not found is passed over (the next is turned from the one before it), and more
// than `max_misses` in a row end the chain. nullopt when the last frame could not be turned to.
// A live pose whose map lags the camera by seconds on a shared CPU is carried this way from the
// map's newest camera to the frame now.
std::optional<Pose> PoseByTurns(const Pose& start, const std::vector<const std::vector<TrackObservation>*>& frames,
                                const Intrinsics& intrinsics, const RotationOnlyOptions& options = {}, int max_misses = 3);

struct MapperFrame {
  std::uint64_t frame_id = 0;
  std::int64_t time_ns = 0;
  std::vector<TrackObservation> observations;
};

struct MapPointEstimate {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  int segment = 0;       // the map segment whose world `position` is in
  int observations = 0;  // in the frames the map holds
  double rms_px = 0;     // reprojection RMS over them at the last refinement that moved it
  std::uint32_t colour_rgb = 0;  // the image's colour where its track was first seen (0: unknown)
};

struct MapCameraEstimate {
  std::int64_t time_ns = 0;
  Pose cam_from_world;
  int segment = 0;  // the map segment whose world `cam_from_world` is in
};

// `track` under the name `aliases` gives it (itself when it has none).
inline std::uint64_t AliasedTrack(const std::unordered_map<std::uint64_t, std::uint64_t>& aliases, std::uint64_t track) {
  auto it = aliases.find(track);
  return it == aliases.end() ? track : it->second;
}

struct MapSnapshot {
  std::uint64_t version = 0;  // 0: empty
  Intrinsics intrinsics;
  std::map<std::uint64_t, MapCameraEstimate> cameras;          // by frame id
  std::unordered_map<std::uint64_t, MapPointEstimate> points;  // by track id
  int blocks_accepted = 0;
  double rms_px = 0;  // over the observations of the last refinement
  // Tracks the map knows under another id (MapperOptions::relink_below): tracker id -> map track.
  std::unordered_map<std::uint64_t, std::uint64_t> track_aliases;
  // The segment new cameras join (the live pose's), and how many segments are apart now (1: one
  // map; each join makes one fewer).
  int segment = 0;
  int segments = 1;
  bool empty() const { return cameras.empty(); }
  // The map's id for a tracker's track id.
  std::uint64_t MapTrack(std::uint64_t track) const { return AliasedTrack(track_aliases, track); }
};

struct MapperOptions {
  WindowedOptions windows;      // window (the longest), overlap, per-block factorization and check
  // A window closes early, once it has `min_window` frames, when fewer than `min_track_survival`
  // of the tracks in its first frame are still seen in its newest one: a fast-turning camera (a
  // room) replaces its features quickly, and a block must share enough points between its ends.
  // The overlap then shrinks in proportion.
  int min_window = 12;
  double min_track_survival = 0.5;
  // A window also ends before a keyframe that shares fewer than this many tracks (and fewer than
  // half of what the sparser of the two sees) with the one before it (a blackout or a whip lost them
  // all): both sides in one factorization would be two unrelated blocks. 0: never.
  int min_tracks_between_keyframes = 10;
  // Until the first block is accepted there is no live pose. So that it comes sooner than a full
  // window, the first block is tried with `bootstrap_window` frames and, while it fails its check,
  // again every `bootstrap_step` frames more (the frames are kept), up to the full window.
  // 0 = only full (or early-closed) windows. Such a shorter first block must also turn by at least
  // `bootstrap_min_rotation_deg` between its ends: the map's shape is fixed by it and no other
  // block checks it (synthetic:object's 12 keyframes turn 2.9 deg, fit to 1.3 px, and are wrong).
  int bootstrap_window = 12;
  int bootstrap_step = 4;
  double bootstrap_min_rotation_deg = 5.0;
  int local_blocks = 3;         // the newest blocks refined together after each paste
  int local_iterations = 15;
  // The frames before the local blocks whose cameras anchor the local refinement (held fixed).
  int anchor_frames = 8;
  // The local refinement also holds fixed up to this many older cameras (spread over its history)
  // that see each of its free points, so old views keep the points where they were, as in the
  // usual local bundle adjustment; 0: only the anchor frames.
  int old_views_per_free_point = 4;
  double old_view_max_px = 4.0;  // ... those whose view already disagrees by more are left out
  // A frame the map cannot resect (too few of its tracks are map points, as after a fast whip) is
  // posed by the rotation its tracks show from the frame before, about that camera's centre
  // (hand-held footage turns far more than it translates); the refinements then move it.
  bool rotation_only_fallback = true;
  RotationOnlyOptions rotation_only;
  // Release the focal length in one refinement of the whole map after this many accepted blocks
  // (a webcam's focal length is usually a guess); 0 = only in Finish().
  int release_focal_after_blocks = 4;
  int final_iterations = 50;
  // Ceres threads from Finish() on (the tail block, the whole-map refinement and any later
  // re-observation refinements): the frames have all been tracked by then, so the cores are free.
  // 0 = one per hardware thread. Until Finish() the refinements use `windows.refiner.threads`.
  // (Several threads sum in another order each run; the pipeline uses 1 for lockstep replays.)
  int final_threads = 0;
  // Points are triangulated once seen in this many posed frames.
  int min_views_to_triangulate = 3;
  // A triangulated point joins the map only when it reprojects within this many pixels in every
  // view it was triangulated from: one bad view (a feature that slipped onto a neighbour) otherwise
  // puts a point near a camera, whose error then dominates every refinement it is in.
  double triangulation_max_px = 4.0;
  // A track is triangulated only when its first and last rays (rotations removed) meet at this
  // angle or more.
  double min_triangulation_parallax_degrees = 0.5;
  // A track below that parallax (seen in 3 or more posed frames) has no usable depth;
  // when its rays agree within `low_parallax_max_spread_px` it joins the map anyway, on its mean ray
  // at the median depth of the points the newest camera sees, so that a camera turning in place
  // keeps map points to be posed from. The refinements then move it like any other.
  bool low_parallax_points = true;
  double low_parallax_max_spread_px = 2.0;
  // A pasted block whose shared cameras and points disagree with the map by more than this share
  // of the map's extent after the similarity is refused (a mirrored or distorted block).
  double max_paste_residual = 0.05;
  ResectionOptions resection;  // for frames extended from the map
  LoopClosureOptions loops;     // in Finish(), when it is given a LoopSource
  // After a blackout or a whip the tracker starts over with new track ids, and the next block
  // shares no tracks with the map: it could be neither pasted nor posed from the map, and the
  // session would be lost. A block sharing fewer than `relink_below` tracks with the map asks the
  // relink source (SetRelinkSource) to link the tracks of its first `relink_new_keyframes` keyframes
  // to those of the map's newest `relink_keyframes` keyframes by appearance; with at least
  // `relink_min_links` tracks linked (each to the map track most of its links name), those tracks
  // take the map track's id from then on and the block is tried again. When that block is not
  // accepted either, the renaming is undone. 0 disables.
  int relink_below = 20;
  int relink_keyframes = 8;
  int relink_new_keyframes = 3;
  int relink_min_links = 12;
  // A block that can be neither pasted nor posed from the map, but factorizes and passes its own
  // checks, starts a new segment (see the top of this file) instead of being refused; false: it is
  // refused and the map stops there, as a map without segments does.
  bool new_segments = true;
  // ... when its refined block reprojects within this (nothing later checks a segment's first block,
  // and the 6 px every block may have lets in distorted ones) after the first block's mirror test.
  double segment_start_max_rms_px = 3.0;
  // Joining a segment to an older one: links asked between the segment's newest
  // `relink_new_keyframes` keyframes and up to `join_keyframes` of the older segment's (spread
  // over it); a keyframe resected in the older segment from at least `join_min_links` of them
  // (loops.resection's robust resection) joins the two.
  int join_keyframes = 12;
  int join_min_links = 20;

  // False (and `error` says which, when given) for settings a Mapper cannot work with; a Mapper
  // must be given valid ones (parasightd, the pipeline and the commands check them where the
  // settings come in, with the reason).
  bool IsValid(std::string* error = nullptr) const;
};

// Links by appearance (loop_closure.h's TrackLink) between the tracks of keyframe `new_frame_id` and
// those of each of `old_frame_ids`; the pipeline answers from tracking::LoopFinder.
using RelinkSource = std::function<std::vector<TrackLink>(std::uint64_t new_frame_id, const std::vector<std::uint64_t>& old_frame_ids)>;

// Observations found late on a map (the pipeline's tracking::Reobserver: old points seen again in
// keyframes that had lost them), as (frame id, observation) with the tracker's track ids.
using LateObservations = std::vector<std::pair<std::uint64_t, TrackObservation>>;
using LateObservationSource = std::function<LateObservations(const MapSnapshot& map)>;

struct MapUpdate {
  bool solved_window = false;  // false: a refinement only (Finish() without a tail window)
  BlockReport block;
  std::vector<std::uint64_t> points_added, points_updated, points_removed;
  std::vector<std::uint64_t> cameras_added, cameras_updated;
  bool intrinsics_changed = false;
  std::string intrinsics_refused;  // why a refinement's released intrinsics were refused, if one was
  std::string focal_choice;        // how the first window's focal length was found (search_focal)
  double seconds = 0;         // everything
  // Finish() with a tail window: the seconds of that window's solve alone (`seconds` also holds the
  // loop closure and the whole-map refinement after it); 0 otherwise.
  double window_seconds = 0;
  double refine_seconds = 0;  // of which the local (and any whole-map) refinement
  LoopClosureSummary loops;   // Finish() with a LoopSource
  // Segments (see the top of this file): the one this update started (-1: none), and the joins it
  // made as (segment that joined, segment it joined).
  int segment_started = -1;
  std::vector<std::pair<int, int>> segments_joined;
  int late_observations = 0;  // Finish() with a LateObservationSource: how many it added
};

// `later` applied after `update`: the union of what each changed, points removed by either not
// listed as added or updated, times added up.
void MergeUpdates(MapUpdate* update, const MapUpdate& later);

class Mapper {
 public:
  Mapper(const Intrinsics& initial, MapperOptions options);

  // Frames must arrive in increasing frame-id order; observations may be empty.
  Status AddFrame(MapperFrame frame);
  // Where links by appearance come from when a block shares too few tracks with the map
  // (MapperOptions::relink_below). Called on the thread that solves blocks.
  void SetRelinkSource(RelinkSource source) { relink_ = std::move(source); }
  // Whether enough new frames have arrived for the next window.
  bool HasBlockReady() const;
  // Solves the next window (kFailedPrecondition when none is ready). A rejected block is not an
  // error: the update's block says why and the map is unchanged.
  Expected<MapUpdate> SolveNextBlock();
  // Solves the frames after the last window and refines the whole map with the focal length
  // released. kNumerical when no block was ever accepted. With `find_loops`, the loops it finds on
  // the solved map are closed before that refinement (loop_closure.h); then, with `find_late`,
  // the observations it finds on that map are added as AddLateObservations adds them, so that one
  // refinement settles both.
  Expected<MapUpdate> Finish(const LoopSource& find_loops = {}, const LateObservationSource& find_late = {});

  // Observations found after the map was solved (tracking::Reobserver after a replay: old points
  // seen again in keyframes that had lost them), as (frame id, observation). Each is added to its
  // frame, skipping frames the map does not hold, tracks the map has no point for, and tracks
  // already observed in that frame; then the whole map is refined for `iterations` (the focal
  // length refined as in Finish()). `added` (optional) receives how many were added.
  Expected<MapUpdate> AddLateObservations(const LateObservations& late, int iterations, int* added = nullptr);
  // A live source whose blocks take longer to solve than frames take to arrive: give up the windows
  // not yet solved and make the next one the newest `window` frames (their poses stay live-only).
  // Returns the number of frames skipped.
  std::size_t SkipToNewest();
  // A live source whose keyframes arrive faster than blocks are solved (a shared CPU): the frames
  // not yet in any window are thinned to `keep` spread evenly from the oldest to the newest, so the
  // next windows span the same time with fewer frames and the map catches up with the camera while
  // staying connected (skipping ahead instead leaves a gap no block bridges). Nothing happens before
  // the first block (it needs its frames) or when `keep` or fewer are waiting. Returns the number
  // of frames dropped (their poses stay live-only).
  std::size_t ThinPending(std::size_t keep);

  std::shared_ptr<const MapSnapshot> snapshot() const { return snapshot_; }
  std::size_t frames() const { return frames_.size(); }
  std::size_t pending_frames() const { return frames_.size() - std::min(frames_.size(), next_first_); }

 private:
  struct PointState {
    Eigen::Vector3d position;
    int observations = 0;
    double rms_px = 0;
    int segment = 0;
  };
  // `bootstrap`: a try of the first block shorter than a window (MapperOptions::bootstrap_window).
  Expected<MapUpdate> SolveWindow(std::size_t first, std::size_t last, bool bootstrap = false);
  void SkipDarkFrames();  // next_first_ past frames with no observations and no camera
  // The first frame in (first, last) sharing fewer than min_tracks_between_keyframes tracks with
  // the frame before it; `last` when none.
  std::size_t FirstBreak(std::size_t first, std::size_t last) const;
  // The length of the window starting at next_first_ when it is ready, else 0.
  std::size_t ReadyWindowLength() const;
  // When a window's factorization fails its check but the map reaches into the window: pose its
  // frames by resection against the map (each from its predecessor), triangulate its new points.
  // Returns how many frames were posed.
  int ExtendFromMap(std::size_t first, std::size_t last, MapUpdate* update);
  int AddObservations(const LateObservations& late);  // without refining; returns how many
  void TriangulateNewPoints(std::size_t first, std::size_t last, MapUpdate* update);
  bool finishing_ = false;  // Finish() has been called: refinements use final_threads
  // rotation_only_fallback: `to` posed by the turn its tracks show from frame `from`.
  std::optional<Pose> TurnFrom(std::size_t from, const Pose& from_pose, std::size_t to) const;
  double MedianDepthSeenFrom(std::size_t last) const;  // 0 when it sees fewer than 5 map points
  // Bundle adjustment of cameras in frames [free_first, frames) and their points; cameras in the
  // `anchor_frames` before held fixed. `whole` = every camera and point, the focal length released.
  Status RefineRange(std::size_t free_first, bool whole, int iterations, MapUpdate* update);
  void Publish(double rms_px);
  // The index in frames_ of the frame with this id; nullopt when the map does not hold it.
  std::optional<std::size_t> FrameIndex(std::uint64_t frame_id) const;
  // loop_closure.h; defined in loop_closure.cpp.
  void CloseLoops(const std::vector<TrackLink>& links, MapUpdate* update);
  // MapperOptions::relink_below: links the window's new tracks to map tracks by appearance and
  // renames them in frames [first, end); returns how many tracks were renamed (0: none, nothing
  // changed). UndoRelink() restores what the last Relink() changed.
  int Relink(std::size_t first, std::size_t last);
  void UndoRelink();
  std::uint64_t MapTrack(std::uint64_t track) const { return AliasedTrack(aliases_, track); }
  // How many of frame `f`'s observations are of tracks the current segment has a point for.
  int MapPointsSeenIn(std::size_t f) const;
  // Segments (see the top of this file).
  int CameraSegment(std::size_t index) const;
  void AddCamera(std::size_t index, const Pose& pose, MapUpdate* update);
  // The point of `track` in segment `segment`, or null.
  const PointState* PointIn(std::uint64_t track, int segment) const;
  // A new segment from a block that factorized but could be pasted nowhere: placed where the
  // camera was last (the map's pose of the block's newest frame it has, or its newest camera before
  // the block), at the map's scale there, so that a segment that never joins still continues the
  // path; its frames without cameras and its tracks without points join it.
  void StartSegment(std::size_t first, std::size_t last, const std::vector<std::uint64_t>& tracks, const Eigen::MatrixXd& points,
                    const std::vector<Pose>& cam_from_block, MapUpdate* update);
  // Tries to join the current segment (or, with `all`, every segment) to an older one; true when one joined.
  Expected<bool> TryJoinSegments(bool all, MapUpdate* update);
  // After an accepted block: TryJoinSegments for the current segment, the joins named in the block's message.
  Status JoinAfterBlock(MapUpdate* update);
  Expected<bool> JoinSegment(int newer, int older, MapUpdate* update);
  // Linked tracks made one point each (the earliest seen's id kept): observations renamed in every
  // frame, the absorbed points removed. Shared by loop closure and segment joins.
  void JoinTracks(const std::vector<std::pair<std::uint64_t, std::uint64_t>>& joins, MapUpdate* update, int* joined);

  Intrinsics intrinsics_;
  MapperOptions options_;
  std::vector<MapperFrame> frames_;
  std::map<std::size_t, Pose> cameras_;  // by frame index
  std::map<std::size_t, int> camera_segments_;  // by frame index: the segment of each of cameras_
  int segment_ = 0;                             // the segment new cameras and points join
  int next_segment_ = 1;
  std::set<int> live_segments_ = {0};           // not (yet) joined to another
  std::unordered_map<std::uint64_t, PointState> points_;
  std::unordered_map<std::uint64_t, std::uint32_t> colours_;  // by track: where it was first seen
  std::size_t next_first_ = 0;      // first frame index of the next window
  std::size_t bootstrap_tried_ = 0;  // length of the last bootstrap window tried (map still empty)
  std::size_t solved_until_ = 0;    // frames [0, solved_until_) have been in a window
  std::vector<std::size_t> accepted_firsts_;
  bool focal_released_ = false;
  std::uint64_t version_ = 0;
  std::shared_ptr<const MapSnapshot> snapshot_;
  RelinkSource relink_;
  std::unordered_map<std::uint64_t, std::uint64_t> aliases_;  // tracker's track id -> the map's
  bool relinking_ = false;                                     // a relinked window is being tried again
  struct RelinkUndo {
    std::size_t first = 0;
    std::vector<std::vector<TrackObservation>> observations;  // of frames [first, first + size)
    std::vector<std::uint64_t> added_aliases;
  } relink_undo_;
};

// The live pose (DESIGN.md "pose (same thread)"): resection of the frame's tracked features that
// have map points, started from `start`. kFailedPrecondition for an empty map.
// `extra` (optional): points of tracks the map does not have yet (LivePoints), used alongside the
// map's when fewer than `extra_below` of the frame's tracks have map points.
Expected<ResectionSummary> LocalizeFrame(const MapSnapshot& map, const std::vector<TrackObservation>& observations,
                                         const Pose& start, const ResectionOptions& options = {},
                                         const std::unordered_map<std::uint64_t, Eigen::Vector3d>* extra = nullptr,
                                         int extra_below = 60);

}  // namespace parasight::reconstruction
