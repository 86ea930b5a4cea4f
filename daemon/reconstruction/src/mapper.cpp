#include "parasight/reconstruction/mapper.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <set>
#include <unordered_set>
#include <thread>

#include <Eigen/Geometry>

#include "block_steps.h"
#include "parasight/reconstruction/factorizer.h"
#include "parasight/reconstruction/refiner.h"
#include "parasight/reconstruction/rotation_only.h"
#include "parasight/common/time.h"

namespace parasight::reconstruction {
namespace {

using Clock = std::chrono::steady_clock;

void SortUnique(std::vector<std::uint64_t>* ids) {
  std::sort(ids->begin(), ids->end());
  ids->erase(std::unique(ids->begin(), ids->end()), ids->end());
}

// Removed points are not also added or updated.
void DropRemovedPoints(MapUpdate* update) {
  const std::set<std::uint64_t> removed(update->points_removed.begin(), update->points_removed.end());
  std::erase_if(update->points_added, [&](std::uint64_t id) { return removed.count(id) != 0; });
  std::erase_if(update->points_updated, [&](std::uint64_t id) { return removed.count(id) != 0; });
}

// Observations of a track in `renamed` take the name it maps to; when the frame already observes
// that track under its own name, the renamed observation is dropped (the map's own wins).
void RenameTracks(std::vector<TrackObservation>* observations, const std::unordered_map<std::uint64_t, std::uint64_t>& renamed) {
  std::unordered_set<std::uint64_t> seen;
  for (const TrackObservation& o : *observations) {
    if (renamed.count(o.track) == 0) seen.insert(o.track);
  }
  std::erase_if(*observations, [&](TrackObservation& o) {
    auto it = renamed.find(o.track);
    if (it == renamed.end()) return false;
    if (!seen.insert(it->second).second) return true;
    o.track = it->second;
    return false;
  });
}

}  // namespace

bool MapperOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "mapper: " + why;
    return false;
  };
  if (std::string why; !windows.IsValid(&why)) return fail(why);
  if (min_window < 4) return fail("min_window must be at least 4 frames");
  if (!(min_track_survival >= 0 && min_track_survival <= 1)) return fail("min_track_survival must be in [0, 1]");
  if (bootstrap_window != 0 && bootstrap_window < 4) return fail("bootstrap_window must be 0 (a full window) or at least 4 frames");
  if (bootstrap_step < 1) return fail("bootstrap_step must be at least 1");
  if (!(bootstrap_min_rotation_deg >= 0)) return fail("bootstrap_min_rotation_deg must be >= 0");
  if (local_blocks < 0 || local_iterations < 0 || anchor_frames < 0 || old_views_per_free_point < 0) {
    return fail("local_blocks, local_iterations, anchor_frames and old_views_per_free_point must be >= 0");
  }
  if (!(old_view_max_px > 0)) return fail("old_view_max_px must be positive");
  if (std::string why; !rotation_only.IsValid(&why)) return fail("rotation_only: " + why);
  if (release_focal_after_blocks < 0 || final_iterations < 0 || final_threads < 0) {
    return fail("release_focal_after_blocks, final_iterations and final_threads must be >= 0");
  }
  if (min_views_to_triangulate < 2) return fail("min_views_to_triangulate must be at least 2");
  if (!(triangulation_max_px > 0) || !(low_parallax_max_spread_px > 0)) {
    return fail("triangulation_max_px and low_parallax_max_spread_px must be positive");
  }
  if (!(min_triangulation_parallax_degrees >= 0 && min_triangulation_parallax_degrees < 90)) {
    return fail("min_triangulation_parallax_degrees must be in [0, 90)");
  }
  if (!(max_paste_residual > 0)) return fail("max_paste_residual must be positive");
  if (std::string why; !resection.IsValid(&why)) return fail(why);
  if (std::string why; !loops.IsValid(&why)) return fail(why);
  if (relink_below < 0 || relink_keyframes < 1 || relink_new_keyframes < 1 || relink_min_links < 3) {
    return fail("relink_below >= 0 (0: off), relink_keyframes and relink_new_keyframes >= 1, relink_min_links >= 3");
  }
  if (join_keyframes < 1 || join_min_links < 3) return fail("join_keyframes must be >= 1 and join_min_links >= 3");
  if (!(segment_start_max_rms_px > 0)) return fail("segment_start_max_rms_px must be positive");
  if (min_tracks_between_keyframes < 0) return fail("min_tracks_between_keyframes must be >= 0");
  return true;
}

Mapper::Mapper(const Intrinsics& initial, MapperOptions options)
    : intrinsics_(initial), options_(std::move(options)) {
  auto empty = std::make_shared<MapSnapshot>();
  empty->intrinsics = intrinsics_;
  snapshot_ = std::move(empty);
}

Status Mapper::AddFrame(MapperFrame frame) {
  if (!frames_.empty() && frame.frame_id <= frames_.back().frame_id) {
    return InvalidArgument("frame " + std::to_string(frame.frame_id) + " does not follow frame " +
                           std::to_string(frames_.back().frame_id));
  }
  // Relinked tracks go on under the map's id.
  if (!aliases_.empty()) RenameTracks(&frame.observations, aliases_);
  for (const TrackObservation& o : frame.observations) {
    if (o.colour_rgb != 0) colours_.try_emplace(o.track, o.colour_rgb);
  }
  frames_.push_back(std::move(frame));
  SkipDarkFrames();
  return Status::Ok();
}

void Mapper::SkipDarkFrames() {
  // Frames with nothing tracked (a covered lens) cannot be posed, and a window starting with them
  // cannot be factorized: the next window starts after them.
  while (next_first_ + 1 < frames_.size() && frames_[next_first_].observations.empty() && cameras_.count(next_first_) == 0) {
    ++next_first_;
  }
}

int Mapper::Relink(std::size_t first, std::size_t last) {
  relink_undo_ = {};
  if (!relink_ || cameras_.empty()) return 0;
  // The window's first frames after the gap, and the map's newest keyframes before them.
  std::vector<std::size_t> new_frames;
  for (std::size_t f = first; f < last && static_cast<int>(new_frames.size()) < options_.relink_new_keyframes; ++f) {
    if (!frames_[f].observations.empty() && MapPointsSeenIn(f) < options_.relink_below) new_frames.push_back(f);
  }
  if (new_frames.empty()) return 0;
  std::vector<std::uint64_t> old_ids;
  for (auto it = cameras_.rbegin(); it != cameras_.rend() && static_cast<int>(old_ids.size()) < options_.relink_keyframes; ++it) {
    if (it->first < new_frames.front() && CameraSegment(it->first) == segment_) old_ids.push_back(frames_[it->first].frame_id);
  }
  if (old_ids.empty()) return 0;
  // Votes: new track -> map track -> links naming that pair.
  std::map<std::uint64_t, std::map<std::uint64_t, int>> votes;
  for (std::size_t f : new_frames) {
    for (const TrackLink& link : relink_(frames_[f].frame_id, old_ids)) {
      const std::uint64_t old_track = MapTrack(link.old_track);
      if (PointIn(old_track, segment_) == nullptr || points_.count(link.new_track) != 0 || aliases_.count(link.new_track) != 0) continue;
      ++votes[link.new_track][old_track];
    }
  }
  // Each new track to the map track most of its links name; a map track claimed by two new tracks
  // goes to the one with more votes (ties: the lower id, so runs repeat).
  std::map<std::uint64_t, std::pair<int, std::uint64_t>> claims;  // map track -> (votes, new track)
  for (const auto& [new_track, counts] : votes) {
    auto best = std::max_element(counts.begin(), counts.end(), [](const auto& a, const auto& b) { return a.second < b.second; });
    auto [it, inserted] = claims.try_emplace(best->first, best->second, new_track);
    if (!inserted && best->second > it->second.first) it->second = {best->second, new_track};
  }
  if (static_cast<int>(claims.size()) < options_.relink_min_links) return 0;
  std::unordered_map<std::uint64_t, std::uint64_t> renamed;  // new track -> map track
  for (const auto& [map_track, claim] : claims) renamed[claim.second] = map_track;
  relink_undo_.first = first;
  for (std::size_t f = first; f < frames_.size(); ++f) {
    // (frames before the gap do not see the new tracks; renaming there is a no-op)
    relink_undo_.observations.push_back(frames_[f].observations);
    RenameTracks(&frames_[f].observations, renamed);
  }
  for (const auto& [new_track, map_track] : renamed) {
    aliases_[new_track] = map_track;
    relink_undo_.added_aliases.push_back(new_track);
  }
  return static_cast<int>(renamed.size());
}

int Mapper::MapPointsSeenIn(std::size_t f) const {
  return static_cast<int>(std::count_if(frames_[f].observations.begin(), frames_[f].observations.end(),
                                        [&](const TrackObservation& o) { return PointIn(o.track, segment_) != nullptr; }));
}

int Mapper::CameraSegment(std::size_t index) const {
  auto it = camera_segments_.find(index);
  return it == camera_segments_.end() ? segment_ : it->second;
}

void Mapper::AddCamera(std::size_t index, const Pose& pose, MapUpdate* update) {
  cameras_[index] = pose;
  camera_segments_[index] = segment_;
  update->cameras_added.push_back(frames_[index].frame_id);
}

const Mapper::PointState* Mapper::PointIn(std::uint64_t track, int segment) const {
  auto it = points_.find(track);
  return it == points_.end() || it->second.segment != segment ? nullptr : &it->second;
}

void Mapper::UndoRelink() {
  for (std::size_t i = 0; i < relink_undo_.observations.size(); ++i) {
    frames_[relink_undo_.first + i].observations = std::move(relink_undo_.observations[i]);
  }
  for (std::uint64_t track : relink_undo_.added_aliases) aliases_.erase(track);
  relink_undo_ = {};
}

std::size_t Mapper::ReadyWindowLength() const {
  const std::size_t window = static_cast<std::size_t>(options_.windows.window);
  if (frames_.size() >= next_first_ + window) return window;
  const std::size_t available = frames_.size() - std::min(frames_.size(), next_first_);
  if (cameras_.empty() && options_.bootstrap_window > 0) {
    // No map yet: the first block is tried early, then again after every bootstrap_step frames.
    const std::size_t next_try = bootstrap_tried_ == 0 ? static_cast<std::size_t>(std::max(4, options_.bootstrap_window))
                                                       : bootstrap_tried_ + static_cast<std::size_t>(std::max(1, options_.bootstrap_step));
    return available >= next_try ? available : 0;
  }
  if (available < static_cast<std::size_t>(std::max(4, options_.min_window))) return 0;
  const std::vector<TrackObservation>& start = frames_[next_first_].observations;
  if (start.empty()) return 0;
  std::set<std::uint64_t> newest;
  for (const TrackObservation& o : frames_.back().observations) newest.insert(o.track);
  const auto surviving = std::count_if(start.begin(), start.end(), [&](const TrackObservation& o) { return newest.count(o.track) != 0; });
  return static_cast<double>(surviving) < options_.min_track_survival * static_cast<double>(start.size()) ? available : 0;
}

bool Mapper::HasBlockReady() const { return ReadyWindowLength() > 0; }

std::size_t Mapper::SkipToNewest() {
  const std::size_t window = static_cast<std::size_t>(std::max(4, options_.min_window));
  if (frames_.size() < next_first_ + window) return 0;
  const std::size_t newest = frames_.size() - window;
  const std::size_t skipped = newest - next_first_;
  next_first_ = newest;
  bootstrap_tried_ = 0;  // a first block from the new frames is tried from the start again
  return skipped;
}

std::size_t Mapper::ThinPending(std::size_t keep) {
  keep = std::max<std::size_t>(keep, 2);
  if (cameras_.empty()) return 0;
  const std::size_t from = std::max(solved_until_, next_first_);  // no camera at or after it
  if (frames_.size() <= from + keep) return 0;
  const std::size_t waiting = frames_.size() - from;
  std::vector<MapperFrame> kept;
  kept.reserve(keep);
  for (std::size_t k = 0; k < keep; ++k) kept.push_back(std::move(frames_[from + k * (waiting - 1) / (keep - 1)]));
  frames_.resize(from);
  for (MapperFrame& f : kept) frames_.push_back(std::move(f));
  return waiting - keep;
}

std::size_t Mapper::FirstBreak(std::size_t first, std::size_t last) const {
  for (std::size_t f = first + 1; f < last; ++f) {
    std::unordered_set<std::uint64_t> before;
    for (const TrackObservation& o : frames_[f - 1].observations) before.insert(o.track);
    const auto shared = std::count_if(frames_[f].observations.begin(), frames_[f].observations.end(),
                                      [&](const TrackObservation& o) { return before.count(o.track) != 0; });
    // (A sparse sequence, whose frames see few tracks each, still shares most of them.)
    const auto fewest = std::min(frames_[f].observations.size(), frames_[f - 1].observations.size());
    if (shared < options_.min_tracks_between_keyframes && 2 * static_cast<std::size_t>(shared) < fewest) return f;
  }
  return last;
}

Expected<MapUpdate> Mapper::SolveNextBlock() {
  std::size_t length = ReadyWindowLength();
  if (length == 0) return FailedPrecondition("no window of frames is ready");
  // A window ends where its keyframes stop sharing tracks (every track lost in a blackout or a
  // whip): the two sides would factorize as two unrelated blocks that fit perfectly and say nothing
  // about each other. A side too short for a block of its own is left out.
  if (const std::size_t cut = FirstBreak(next_first_, next_first_ + length); cut < next_first_ + length) {
    constexpr std::size_t kShortest = 4;
    if (cut - next_first_ < kShortest) {
      MapUpdate skipped;
      skipped.block.message = "frames " + std::to_string(frames_[next_first_].frame_id) + "-" + std::to_string(frames_[cut - 1].frame_id) +
                              " share no tracks with the frames after them: the next window starts after them";
      next_first_ = cut;
      bootstrap_tried_ = 0;
      return skipped;
    }
    length = cut - next_first_;
  }
  const std::size_t first = next_first_;
  const std::size_t last = first + length;
  // The overlap in proportion to the window's length (at least 2 frames shared).
  const std::size_t overlap = std::max<std::size_t>(
      2, length * static_cast<std::size_t>(options_.windows.overlap) / static_cast<std::size_t>(options_.windows.window));
  const bool starting_map = cameras_.empty();
  const bool bootstrap = options_.bootstrap_window > 0 && starting_map && length < static_cast<std::size_t>(options_.windows.window);
  const Intrinsics before = intrinsics_;
  Expected<MapUpdate> update = SolveWindow(first, last, bootstrap);
  if (bootstrap && update.ok() && !update->block.accepted) {
    // Keep the frames (the next, longer, window starts here again) and the focal guess (the
    // search starts from it again).
    bootstrap_tried_ = length;
    if (starting_map) {
      intrinsics_ = before;
      update->intrinsics_changed = false;
    }
  } else {
    next_first_ = first + length - std::min(overlap, length - 1);
    bootstrap_tried_ = 0;
    SkipDarkFrames();
  }
  return update;
}

std::optional<Pose> PoseByTurn(const Pose& from_pose, const std::vector<TrackObservation>& from, const std::vector<TrackObservation>& to,
                               const Intrinsics& intrinsics, const RotationOnlyOptions& options) {
  std::unordered_map<std::uint64_t, Eigen::Vector2d> earlier;
  for (const TrackObservation& o : from) {
    if (o.confidence > 0) earlier.emplace(o.track, o.pixel);
  }
  std::vector<Eigen::Vector3d> first, second;
  for (const TrackObservation& o : to) {
    auto it = earlier.find(o.track);
    if (it == earlier.end() || !(o.confidence > 0)) continue;
    std::optional<Eigen::Vector3d> a = intrinsics.Unproject(it->second), b = intrinsics.Unproject(o.pixel);
    if (!a || !b) continue;
    first.push_back(*a);
    second.push_back(*b);
  }
  const RotationOnlySummary turn = EstimateRotationOnly(first, second, intrinsics.fx, options);
  if (!turn.found) return std::nullopt;
  // Turned about the earlier camera's centre.
  const Eigen::Matrix3d rotation = turn.second_from_first * from_pose.rotation().toRotationMatrix();
  return Pose(rotation, -(rotation * from_pose.Center()));
}

std::optional<Pose> PoseByTurns(const Pose& start, const std::vector<const std::vector<TrackObservation>*>& frames,
                                const Intrinsics& intrinsics, const RotationOnlyOptions& options, int max_misses) {
  if (frames.empty()) return std::nullopt;
  Pose pose = start;
  const std::vector<TrackObservation>* from = frames.front();
  int misses = 0;
  for (std::size_t i = 1; i < frames.size(); ++i) {
    std::optional<Pose> turned = PoseByTurn(pose, *from, *frames[i], intrinsics, options);
    if (!turned) {
      if (++misses > max_misses || i + 1 == frames.size()) return std::nullopt;
      continue;
    }
    misses = 0;
    pose = *turned;
    from = frames[i];
  }
  return pose;
}

Expected<MapUpdate> Mapper::Finish(const LoopSource& find_loops, const LateObservationSource& find_late) {
  const auto start = Clock::now();
  MapUpdate update;
  finishing_ = true;
  const std::size_t window = static_cast<std::size_t>(options_.windows.window);
  if (solved_until_ < frames_.size() && frames_.size() >= 4) {
    // The tail is the window the streaming mapper would have tried next, widened to a short
    // window's length when only a few frames are left (a full window there re-solves frames the
    // map already has, and a long block of a fast-turning camera shares too little between its
    // ends to factorize). Without a map the tail is the newest full window.
    const std::size_t shortest = std::min(frames_.size(), static_cast<std::size_t>(std::max(4, options_.min_window)));
    std::size_t first = frames_.size() > window ? frames_.size() - window : 0;
    if (!cameras_.empty()) first = std::max(first, std::min(next_first_, frames_.size() - shortest));
    Expected<MapUpdate> tail = SolveWindow(first, frames_.size());
    if (!tail.ok()) return tail.status();
    update = std::move(*tail);
    update.window_seconds = update.seconds;
  }
  if (cameras_.empty()) {
    return Status(StatusCode::kNumerical, "no block of the sequence could be factorized and checked" +
                                              (update.block.message.empty() ? std::string() : " (last: " + update.block.message + ")"));
  }
  if (Expected<bool> joined = TryJoinSegments(true, &update); !joined.ok()) return joined.status();
  if (find_loops && options_.loops.enabled) {
    std::map<std::uint64_t, Pose> poses;
    for (const auto& [index, pose] : cameras_) poses[frames_[index].frame_id] = pose;
    std::vector<TrackLink> links = find_loops(poses);
    for (TrackLink& link : links) {
      link.old_track = MapTrack(link.old_track);
      link.new_track = MapTrack(link.new_track);
    }
    std::erase_if(links, [](const TrackLink& link) { return link.old_track == link.new_track; });
    CloseLoops(links, &update);
  }
  const Intrinsics before = intrinsics_;
  if (find_late) {
    // The late observations join before the one refinement of the whole map, which then moves
    // them with everything else (a second whole-map refinement after it would cost as much again).
    Publish(snapshot_ ? snapshot_->rms_px : 0.0);
    update.late_observations = AddObservations(find_late(*snapshot_));
  }
  if (Status s = RefineRange(0, true, options_.final_iterations, &update); !s.ok()) return s;
  update.intrinsics_changed = update.intrinsics_changed || before.fx != intrinsics_.fx;
  SortUnique(&update.points_updated);
  SortUnique(&update.points_removed);
  SortUnique(&update.cameras_updated);
  DropRemovedPoints(&update);
  update.seconds = SecondsSince(start);
  return update;
}

void MergeUpdates(MapUpdate* update, const MapUpdate& later) {
  auto append = [](std::vector<std::uint64_t>* to, const std::vector<std::uint64_t>& from) {
    to->insert(to->end(), from.begin(), from.end());
    SortUnique(to);
  };
  append(&update->points_added, later.points_added);
  append(&update->points_updated, later.points_updated);
  append(&update->points_removed, later.points_removed);
  append(&update->cameras_added, later.cameras_added);
  append(&update->cameras_updated, later.cameras_updated);
  DropRemovedPoints(update);
  update->intrinsics_changed = update->intrinsics_changed || later.intrinsics_changed;
  if (update->intrinsics_refused.empty()) update->intrinsics_refused = later.intrinsics_refused;
  if (update->focal_choice.empty()) update->focal_choice = later.focal_choice;
  update->seconds += later.seconds;
  update->refine_seconds += later.refine_seconds;
}

std::optional<std::size_t> Mapper::FrameIndex(std::uint64_t frame_id) const {
  // frames_ is in increasing frame-id order.
  auto it = std::lower_bound(frames_.begin(), frames_.end(), frame_id,
                             [](const MapperFrame& f, std::uint64_t id) { return f.frame_id < id; });
  if (it == frames_.end() || it->frame_id != frame_id) return std::nullopt;
  return static_cast<std::size_t>(it - frames_.begin());
}

int Mapper::AddObservations(const LateObservations& late) {
  int count = 0;
  for (auto [frame_id, observation] : late) {
    observation.track = MapTrack(observation.track);
    const std::optional<std::size_t> index = FrameIndex(frame_id);
    if (!index || cameras_.count(*index) == 0 || PointIn(observation.track, CameraSegment(*index)) == nullptr) continue;
    std::vector<TrackObservation>& observations = frames_[*index].observations;
    const std::uint64_t track = observation.track;  // (a structured binding is not captured by clang 14)
    const bool seen = std::any_of(observations.begin(), observations.end(), [&](const TrackObservation& o) { return o.track == track; });
    if (seen) continue;
    observations.push_back(observation);
    ++count;
  }
  return count;
}

Expected<MapUpdate> Mapper::AddLateObservations(const LateObservations& late,
                                                int iterations, int* added) {
  const auto start = Clock::now();
  MapUpdate update;
  if (cameras_.empty()) return Status(StatusCode::kFailedPrecondition, "the map is empty");
  const int count = AddObservations(late);
  if (added != nullptr) *added = count;
  if (count > 0) {
    const Intrinsics before = intrinsics_;
    if (Status s = RefineRange(0, true, iterations, &update); !s.ok()) return s;
    update.intrinsics_changed = before.fx != intrinsics_.fx;
    SortUnique(&update.points_updated);
    SortUnique(&update.cameras_updated);
  }
  update.seconds = SecondsSince(start);
  return update;
}

Expected<MapUpdate> Mapper::SolveWindow(std::size_t first, std::size_t last, bool bootstrap) {
  const auto start = Clock::now();
  MapUpdate update;
  update.solved_window = true;
  BlockReport& report = update.block;
  report.first_frame = static_cast<int>(frames_[first].frame_id);
  report.last_frame = static_cast<int>(frames_[last - 1].frame_id);
  const int n = static_cast<int>(last - first);
  solved_until_ = std::max(solved_until_, last);

  // The tracks seen often enough in the window, in id order (deterministic column order).
  std::unordered_map<std::uint64_t, int> views;
  for (std::size_t f = first; f < last; ++f) {
    for (const TrackObservation& o : frames_[f].observations) ++views[o.track];
  }
  // A short window (closed early, or the tail) asks for proportionally fewer views: a third of it,
  // at least 3 (a quarter let in enough short, bad tracks to fail the hotel's only block).
  const int min_views = std::min(options_.windows.min_views_in_window, std::max(3, n / 3));
  std::vector<std::uint64_t> tracks;
  for (const auto& [track, count] : views) {
    if (count >= min_views) tracks.push_back(track);
  }
  std::sort(tracks.begin(), tracks.end());
  if (!cameras_.empty() && !relinking_ && options_.relink_below > 0 && relink_) {
    // What the window's newest frame shares with the map: a window reaching back before a blackout
    // still shares its first frames' tracks, but its new tracks would be a block of their own.
    const int shared = MapPointsSeenIn(last - 1);
    if (shared < options_.relink_below) {
      if (const int relinked = Relink(first, last); relinked > 0) {
        relinking_ = true;
        Expected<MapUpdate> again = SolveWindow(first, last, bootstrap);
        relinking_ = false;
        if (!again.ok() || !again->block.accepted) {
          UndoRelink();
        } else {
          std::string& message = again->block.message;
          message += (message.empty() ? "" : "; ") + std::string("relinked ") + std::to_string(relinked) +
                     " tracks to the map by appearance (" + std::to_string(shared) + " shared)";
          again->seconds = SecondsSince(start);
          return again;
        }
      }
    }
  }
  report.points = static_cast<int>(tracks.size());
  if (report.points < options_.windows.min_points_in_window) {
    report.message = "too few points seen often enough (" + std::to_string(report.points) + ")";
    update.seconds = SecondsSince(start);
    return update;
  }
  std::unordered_map<std::uint64_t, Eigen::Index> column;
  for (std::size_t c = 0; c < tracks.size(); ++c) column[tracks[c]] = static_cast<Eigen::Index>(c);
  detail::WindowObservations window;
  window.pixels.u = Eigen::MatrixXd::Zero(n, report.points);
  window.pixels.v = Eigen::MatrixXd::Zero(n, report.points);
  window.pixels.confidence = Eigen::MatrixXd::Zero(n, report.points);
  for (std::size_t f = first; f < last; ++f) {
    const auto row = static_cast<Eigen::Index>(f - first);
    for (const TrackObservation& o : frames_[f].observations) {
      auto it = column.find(o.track);
      if (it == column.end() || !(o.confidence > 0)) continue;
      window.pixels.u(row, it->second) = o.pixel.x();
      window.pixels.v(row, it->second) = o.pixel.y();
      window.pixels.confidence(row, it->second) = o.confidence;
    }
  }

  if (cameras_.empty() && options_.windows.search_focal) {
    const double guess = intrinsics_.fx;
    const RotationFocalSummary rotation =
        EstimateFocalFromRotation(window.pixels, intrinsics_.cx, intrinsics_.cy, guess, options_.windows.rotation_focal);
    if (rotation.found) {
      intrinsics_.fy *= rotation.focal_px / intrinsics_.fx;
      intrinsics_.fx = rotation.focal_px;
      update.focal_choice = rotation.Describe();
    } else {
      intrinsics_ = detail::SearchFocal(window.pixels, intrinsics_, options_.windows);
      update.focal_choice = rotation.Describe() + "; from the factorization's search: " + std::to_string(intrinsics_.fx) + " px";
    }
    update.intrinsics_changed = intrinsics_.fx != guess;
  }
  Expected<MeasurementBlock> normalized = window.pixels.Normalized(intrinsics_);
  if (!normalized.ok()) {
    report.message = normalized.status().message();
    update.seconds = SecondsSince(start);
    return update;
  }
  window.normalized = std::move(*normalized);
  const detail::SolvedBlock solved = detail::SolveBlock(window, intrinsics_, options_.windows, cameras_.empty());
  report.factorize_seconds = solved.factorize_seconds;
  report.refined_both_mirrors = solved.refined_both_mirrors;
  report.block_model = BlockModelName(solved.block_model);
  report.foreshortening = solved.foreshortening;
  report.rms_px = solved.rms_px;
  auto extend_instead = [&](const std::string& why) -> Expected<MapUpdate> {
    report.message = why;
    if (cameras_.empty()) {
      update.seconds = SecondsSince(start);
      return update;
    }
    // A block that factorized could still start a segment of its own when the map cannot pose it:
    // what a failed extension added is then taken back.
    // (Not on a relinked try: its renamed tracks would be the old segment's; the try is undone and
    // the window solved again as it came.)
    const bool may_start_segment = options_.new_segments && solved.usable && !relinking_;
    std::set<std::size_t> cameras_before;
    std::unordered_set<std::uint64_t> points_before;
    if (may_start_segment) {
      for (const auto& [index, pose] : cameras_) cameras_before.insert(index);
      for (const auto& [track, point] : points_) points_before.insert(track);
    }
    const int posed = ExtendFromMap(first, last, &update);
    // A segment's first block is checked by nothing later, as the map's first is not: solved as a
    // first block (both mirror solutions refined when they are close) and held to a tighter RMS.
    std::optional<detail::SolvedBlock> starts;
    std::string refused;
    if (posed * 2 < n && may_start_segment) {
      starts = detail::SolveBlock(window, intrinsics_, options_.windows, true);
      if (!starts->usable) {
        refused = "; as a segment of its own: " + starts->message;
        starts.reset();
      } else if (!(starts->rms_px <= options_.segment_start_max_rms_px)) {
        char rough[96];
        std::snprintf(rough, sizeof rough, "; too rough for a segment of its own (%.2f px)", starts->rms_px);
        refused = rough;
        starts.reset();
      }
    }
    if (starts) {
      std::erase_if(cameras_, [&](const auto& c) { return cameras_before.count(c.first) == 0; });
      std::erase_if(camera_segments_, [&](const auto& c) { return cameras_before.count(c.first) == 0; });
      std::erase_if(points_, [&](const auto& p) { return points_before.count(p.first) == 0; });
      update.cameras_added.clear();
      update.points_added.clear();
      StartSegment(first, last, tracks, starts->points, starts->cam_from_world, &update);
      report.accepted = true;
      report.message = why + "; only " + std::to_string(posed) + " frames could be posed from the map: started map segment " +
                       std::to_string(segment_);
    } else if (posed * 2 < n) {
      report.message = why + "; and only " + std::to_string(posed) + " frames could be posed from the map" + refused;
      update.seconds = SecondsSince(start);
      return update;
    } else {
      report.accepted = true;
      report.extended_from_map = true;
      report.message = why;
    }
    accepted_firsts_.push_back(first);
    TriangulateNewPoints(first, last, &update);
    if (Status s = RefineRange(first, false, options_.local_iterations, &update); !s.ok()) return s;
    if (Status s = JoinAfterBlock(&update); !s.ok()) return s;
    update.seconds = SecondsSince(start);
    return update;
  };
  if (!solved.usable) return extend_instead(solved.message);
  if (bootstrap && solved.cam_from_world.size() > 1) {
    // A bootstrap try (mapper.h): it fixes the map's shape and nothing checks it, so it must have
    // turned enough for its metric constraints to hold. (Finish()'s tail of a short sequence is
    // not held to this: there are no more frames to wait for.)
    const double span_deg = solved.cam_from_world.front().rotation().angularDistance(solved.cam_from_world.back().rotation()) * 180.0 / 3.14159265358979;
    if (span_deg < options_.bootstrap_min_rotation_deg) {
      char why[128];
      std::snprintf(why, sizeof why, "a first block of %d frames turns %.1f deg, below %.1f: waiting for more", n, span_deg,
                    options_.bootstrap_min_rotation_deg);
      report.message = why;
      update.seconds = SecondsSince(start);
      return update;
    }
  }

  Similarity to_map;  // identity for the first block: its world is the map's
  if (!cameras_.empty()) {
    std::vector<Eigen::Vector3d> block_points, map_points, block_centres, map_centres;
    for (std::size_t c = 0; c < tracks.size(); ++c) {
      const PointState* point = PointIn(tracks[c], segment_);
      if (point == nullptr || !solved.points.col(static_cast<Eigen::Index>(c)).allFinite()) continue;
      block_points.push_back(solved.points.col(static_cast<Eigen::Index>(c)));
      map_points.push_back(point->position);
    }
    for (int f = 0; f < n; ++f) {
      auto it = cameras_.find(first + static_cast<std::size_t>(f));
      if (it == cameras_.end() || CameraSegment(it->first) != segment_) continue;
      block_centres.push_back(solved.cam_from_world[static_cast<std::size_t>(f)].Center());
      map_centres.push_back(it->second.Center());
    }
    Expected<Similarity> aligned =
        detail::PasteSimilarity(block_points, map_points, block_centres, map_centres, report.points);
    if (!aligned.ok()) return extend_instead("cannot paste: " + aligned.status().message());
    // The block must agree with the map where they overlap: a mirrored (depth-reversed) or
    // distorted block aligns badly and is not pasted.
    Eigen::AlignedBox3d extent;
    double squared = 0;
    for (std::size_t i = 0; i < block_points.size(); ++i) {
      squared += ((*aligned)(block_points[i]) - map_points[i]).squaredNorm();
      extent.extend(map_points[i]);
    }
    for (std::size_t i = 0; i < block_centres.size(); ++i) {
      squared += ((*aligned)(block_centres[i]) - map_centres[i]).squaredNorm();
      extent.extend(map_centres[i]);
    }
    const double residual = std::sqrt(squared / static_cast<double>(block_points.size() + block_centres.size()));
    const double size = extent.diagonal().norm();
    if (!(residual <= options_.max_paste_residual * size)) {
      char why[128];
      std::snprintf(why, sizeof why, "disagrees with the map after the similarity (%.1f%% of its extent)", 100 * residual / size);
      return extend_instead(why);
    }
    to_map = *aligned;
  }
  for (int f = 0; f < n; ++f) {
    const std::size_t index = first + static_cast<std::size_t>(f);
    if (cameras_.count(index) != 0) continue;  // the map's pose wins where it already has one
    AddCamera(index, detail::MovePose(solved.cam_from_world[static_cast<std::size_t>(f)], to_map), &update);
  }
  for (std::size_t c = 0; c < tracks.size(); ++c) {
    if (points_.count(tracks[c]) != 0 || !solved.points.col(static_cast<Eigen::Index>(c)).allFinite()) continue;
    PointState& point = points_[tracks[c]];
    point.position = to_map(solved.points.col(static_cast<Eigen::Index>(c)));
    point.segment = segment_;
    update.points_added.push_back(tracks[c]);
  }
  report.accepted = true;
  accepted_firsts_.push_back(first);
  TriangulateNewPoints(first, last, &update);

  const std::size_t blocks = accepted_firsts_.size();
  const std::size_t local_first =
      accepted_firsts_[blocks > static_cast<std::size_t>(options_.local_blocks) ? blocks - static_cast<std::size_t>(options_.local_blocks) : 0];
  if (Status s = RefineRange(local_first, false, options_.local_iterations, &update); !s.ok()) return s;
  if ((options_.windows.refine_focal || options_.windows.refine_distortion) && options_.release_focal_after_blocks > 0 &&
      !focal_released_ &&
      static_cast<int>(blocks) >= options_.release_focal_after_blocks) {
    const double before = intrinsics_.fx;
    if (Status s = RefineRange(0, true, options_.final_iterations, &update); !s.ok()) return s;
    focal_released_ = true;
    update.intrinsics_changed = update.intrinsics_changed || before != intrinsics_.fx;
  }
  if (Status s = JoinAfterBlock(&update); !s.ok()) return s;
  // Added ones are reported once, as added.
  const std::set<std::uint64_t> added_points(update.points_added.begin(), update.points_added.end());
  const std::set<std::uint64_t> added_cameras(update.cameras_added.begin(), update.cameras_added.end());
  std::erase_if(update.points_updated, [&](std::uint64_t id) { return added_points.count(id) != 0; });
  std::erase_if(update.cameras_updated, [&](std::uint64_t id) { return added_cameras.count(id) != 0; });
  SortUnique(&update.points_updated);
  SortUnique(&update.cameras_updated);
  update.seconds = SecondsSince(start);
  return update;
}

int Mapper::ExtendFromMap(std::size_t first, std::size_t last, MapUpdate* update) {
  int posed = 0;
  std::optional<Pose> previous;
  std::size_t previous_index = 0;
  if (auto before = cameras_.lower_bound(first); before != cameras_.begin()) {
    previous = std::prev(before)->second;
    previous_index = std::prev(before)->first;
  }
  // Frames skipped since the last camera (a live mapper catching up, SkipToNewest) are not posed,
  // but the turn through them is chained so the first frame here starts near where the camera is.
  while (previous && options_.rotation_only_fallback && previous_index + 1 < first && cameras_.count(first) == 0) {
    std::optional<Pose> turned = TurnFrom(previous_index, *previous, previous_index + 1);
    if (!turned) break;
    previous = *turned;
    ++previous_index;
  }
  for (std::size_t f = first; f < last; ++f) {
    if (auto known = cameras_.find(f); known != cameras_.end()) {
      previous = known->second;
      previous_index = f;
      ++posed;
      continue;
    }
    if (!previous) continue;
    ResectionProblem problem;
    for (const TrackObservation& o : frames_[f].observations) {
      const PointState* point = PointIn(o.track, segment_);
      if (point == nullptr) continue;
      problem.points.push_back(point->position);
      problem.pixels.push_back(o.pixel);
      problem.confidences.push_back(o.confidence);
    }
    Expected<ResectionSummary> r = Resect(problem, intrinsics_, *previous, options_.resection);
    std::optional<Pose> pose;
    if (r.ok() && r->status == ResectionStatus::kTracking) {
      pose = r->cam_from_world;
    } else if (options_.rotation_only_fallback) {
      pose = TurnFrom(previous_index, *previous, f);
    }
    if (!pose) continue;
    AddCamera(f, *pose, update);
    previous = *pose;
    previous_index = f;
    ++posed;
    // Points seen from here and from earlier cameras can join before the next frame is resected.
    if ((f - first) % 4 == 3) TriangulateNewPoints(first, f + 1, update);
  }
  return posed;
}

std::optional<Pose> Mapper::TurnFrom(std::size_t from, const Pose& from_pose, std::size_t to) const {
  return PoseByTurn(from_pose, frames_[from].observations, frames_[to].observations, intrinsics_, options_.rotation_only);
}

double Mapper::MedianDepthSeenFrom(std::size_t last) const {
  // The newest posed camera before `last` and the depths of the map points it observes.
  auto camera = cameras_.lower_bound(last);
  if (camera == cameras_.begin()) return 0;
  --camera;
  std::vector<double> depths;
  const int segment = CameraSegment(camera->first);
  for (const TrackObservation& o : frames_[camera->first].observations) {
    const PointState* point = PointIn(o.track, segment);
    if (point == nullptr) continue;
    const double z = (camera->second * point->position).z();
    if (z > 0) depths.push_back(z);
  }
  if (depths.size() < 5) return 0;
  std::nth_element(depths.begin(), depths.begin() + static_cast<std::ptrdiff_t>(depths.size() / 2), depths.end());
  return depths[depths.size() / 2];
}

void Mapper::TriangulateNewPoints(std::size_t first, std::size_t last, MapUpdate* update) {
  // Tracks seen in this window with no point yet, looked up in the posed frames of the recent blocks.
  const std::size_t reach = static_cast<std::size_t>(options_.windows.window * options_.local_blocks + options_.anchor_frames);
  const std::size_t scan_first = last > reach ? last - reach : 0;
  std::unordered_map<std::uint64_t, std::pair<std::vector<Pose>, std::vector<Eigen::Vector2d>>> rays;
  std::set<std::uint64_t> wanted;
  for (std::size_t f = first; f < last; ++f) {
    for (const TrackObservation& o : frames_[f].observations) {
      if (points_.count(o.track) == 0) wanted.insert(o.track);
    }
  }
  if (wanted.empty()) return;
  for (std::size_t f = scan_first; f < last; ++f) {
    auto camera = cameras_.find(f);
    if (camera == cameras_.end() || CameraSegment(f) != segment_) continue;
    for (const TrackObservation& o : frames_[f].observations) {
      if (wanted.count(o.track) == 0 || !(o.confidence > 0)) continue;
      const std::optional<Eigen::Vector3d> ray = intrinsics_.Unproject(o.pixel);
      if (!ray) continue;
      auto& [poses, normalized] = rays[o.track];
      poses.push_back(camera->second);
      normalized.emplace_back(ray->x(), ray->y());
    }
  }
  std::optional<double> scene_depth;  // looked up once, when a low-parallax track needs it
  for (auto& [track, views] : rays) {
    if (static_cast<int>(views.first.size()) < options_.min_views_to_triangulate) continue;
    // A short baseline triangulates badly: ask for some angle between the first and last rays.
    const Eigen::Vector3d a = views.first.front().rotation().inverse() * Eigen::Vector3d(views.second.front().x(), views.second.front().y(), 1.0);
    const Eigen::Vector3d b = views.first.back().rotation().inverse() * Eigen::Vector3d(views.second.back().x(), views.second.back().y(), 1.0);
    if (a.normalized().dot(b.normalized()) >
        std::cos(options_.min_triangulation_parallax_degrees * 3.14159265358979 / 180.0)) {
      // Too little parallax for a depth: a camera turning in place. The point still fixes the
      // turn, which is what the next frames' resection needs (without it the map's points run out
      // and the map is lost): placed on its mean ray at the scene's depth, when every ray agrees.
      if (!options_.low_parallax_points || static_cast<int>(views.first.size()) < std::max(3, options_.min_views_to_triangulate)) continue;
      if (!scene_depth) scene_depth = MedianDepthSeenFrom(last);
      if (!(*scene_depth > 0)) continue;
      Eigen::Vector3d mean = Eigen::Vector3d::Zero();
      std::vector<Eigen::Vector3d> world_rays;
      for (std::size_t v = 0; v < views.first.size(); ++v) {
        world_rays.push_back((views.first[v].rotation().inverse() * Eigen::Vector3d(views.second[v].x(), views.second[v].y(), 1.0)).normalized());
        mean += world_rays.back();
      }
      mean.normalize();
      const double spread = options_.low_parallax_max_spread_px / intrinsics_.fx;
      bool agree = true;
      for (const Eigen::Vector3d& r : world_rays) agree = agree && r.dot(mean) > std::cos(spread);
      if (!agree) continue;
      points_[track] = {views.first.back().Center() + *scene_depth * mean, 0, 0.0, segment_};
      update->points_added.push_back(track);
      continue;
    }
    std::optional<Eigen::Vector3d> x = detail::Triangulate(views.first, views.second);
    if (!x) continue;
    const double max_normalized = options_.triangulation_max_px / intrinsics_.fx;
    bool consistent = true;
    for (std::size_t v = 0; v < views.first.size() && consistent; ++v) {
      const Eigen::Vector3d c = views.first[v] * *x;
      consistent = c.z() > 0 && (c.head<2>() / c.z() - views.second[v]).norm() <= max_normalized;
    }
    if (!consistent) continue;
    points_[track] = {*x, 0, 0.0, segment_};
    update->points_added.push_back(track);
  }
}

Status Mapper::RefineRange(std::size_t free_first, bool whole, int iterations, MapUpdate* update) {
  const auto start = Clock::now();
  struct AddTime {
    Clock::time_point start;
    MapUpdate* update;
    ~AddTime() { update->refine_seconds += SecondsSince(start); }
  } add_time{start, update};
  const std::size_t anchor_first =
      whole ? 0 : (free_first > static_cast<std::size_t>(options_.anchor_frames) ? free_first - static_cast<std::size_t>(options_.anchor_frames) : 0);
  BundleProblem problem;
  problem.intrinsics = {intrinsics_};
  std::vector<std::size_t> frame_of_camera;
  std::map<int, bool> segment_fixed;  // the segments in the problem: whether one of its cameras is held
  for (auto it = cameras_.lower_bound(anchor_first); it != cameras_.end(); ++it) {
    const bool fixed = !whole && it->first < free_first;
    segment_fixed[CameraSegment(it->first)] |= fixed;
    problem.cameras.push_back({it->second, 0, fixed});
    frame_of_camera.push_back(it->first);
  }
  if (problem.cameras.empty()) return Status::Ok();
  // The gauge: a segment with no camera held has its first one held (segments share no
  // observation, so each needs its own).
  for (std::size_t c = 0; c < problem.cameras.size(); ++c) {
    bool& fixed = segment_fixed[CameraSegment(frame_of_camera[c])];
    if (!fixed) problem.cameras[c].fixed = fixed = true;
  }
  // Points seen by a free camera (in its segment: another segment's point of the same track is in
  // another world).
  std::unordered_map<std::uint64_t, int> point_index;
  std::vector<std::uint64_t> track_of_point;
  for (std::size_t c = 0; c < problem.cameras.size(); ++c) {
    if (problem.cameras[c].fixed && !whole) continue;
    const int segment = CameraSegment(frame_of_camera[c]);
    for (const TrackObservation& o : frames_[frame_of_camera[c]].observations) {
      const PointState* point = PointIn(o.track, segment);
      if (point == nullptr || point_index.count(o.track) != 0) continue;
      point_index[o.track] = static_cast<int>(problem.points.size());
      problem.points.push_back({point->position, false});
      track_of_point.push_back(o.track);
    }
  }
  const std::size_t window_cameras = problem.cameras.size();
  for (std::size_t c = 0; c < window_cameras; ++c) {
    const int segment = CameraSegment(frame_of_camera[c]);
    for (const TrackObservation& o : frames_[frame_of_camera[c]].observations) {
      auto it = point_index.find(o.track);
      if (it == point_index.end() || !(o.confidence > 0) || points_.at(o.track).segment != segment) continue;
      problem.observations.push_back({static_cast<int>(c), it->second, o.pixel, o.confidence, false});
    }
  }
  if (!whole && options_.old_views_per_free_point > 0) {
    // Older cameras that see a free point join, held fixed: without their views a point seen long
    // ago and again now (a camera turning back) is dragged to suit the new cameras alone, and the
    // map disagrees with its own old views by tens of pixels until the final refinement, which then
    // drops those views as outliers, and with them the loop they close. A few views spread over
    // its history hold a point as well as all of them, at a fraction of the cost.
    struct OldView {
      std::size_t frame;
      Eigen::Vector2d pixel;
      double confidence;
    };
    std::vector<std::vector<OldView>> old_views(problem.points.size());
    for (auto it = cameras_.begin(); it != cameras_.end() && it->first < anchor_first; ++it) {
      const int segment = CameraSegment(it->first);
      for (const TrackObservation& o : frames_[it->first].observations) {
        auto p = point_index.find(o.track);
        if (p == point_index.end() || !(o.confidence > 0) || points_.at(o.track).segment != segment) continue;
        // A view that already disagrees with the point (drift since, or a slipped track) would
        // fight the window's views instead of holding the point: left out.
        const Eigen::Vector3d in_camera = it->second * problem.points[static_cast<std::size_t>(p->second)].position;
        if (!(in_camera.z() > 0) || !((intrinsics_.Project(in_camera) - o.pixel).norm() <= options_.old_view_max_px)) continue;
        old_views[static_cast<std::size_t>(p->second)].push_back({it->first, o.pixel, o.confidence});
      }
    }
    std::map<std::size_t, int> old_camera_index;  // frame index -> problem camera
    const std::size_t keep = static_cast<std::size_t>(options_.old_views_per_free_point);
    for (std::size_t p = 0; p < old_views.size(); ++p) {
      const auto& views = old_views[p];
      for (std::size_t k = 0; k < std::min(keep, views.size()); ++k) {
        // Evenly spread from the oldest to the newest view (both always kept when two or more).
        const std::size_t v = keep == 1 ? 0 : k * (views.size() - 1) / std::max<std::size_t>(1, std::min(keep, views.size()) - 1);
        const OldView& view = views[v];
        auto [slot, inserted] = old_camera_index.emplace(view.frame, static_cast<int>(problem.cameras.size()));
        if (inserted) {
          problem.cameras.push_back({cameras_.at(view.frame), 0, true});
          frame_of_camera.push_back(view.frame);
        }
        problem.observations.push_back({slot->second, static_cast<int>(p), view.pixel, view.confidence, false});
      }
    }
  }
  RefinerOptions refine = options_.windows.refiner;
  refine.max_iterations = iterations;
  if (finishing_) {
    refine.threads = options_.final_threads > 0 ? options_.final_threads : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  }
  refine.refine_focal = whole && options_.windows.refine_focal;
  refine.refine_distortion = whole && options_.windows.refine_distortion;
  Expected<RefinerSummary> summary = Refine(&problem, refine);
  if (!summary.ok()) return summary.status();
  if (!summary->release_refused.empty()) update->intrinsics_refused = summary->release_refused;
  for (std::size_t c = 0; c < problem.cameras.size(); ++c) {
    if (problem.cameras[c].fixed) continue;
    cameras_[frame_of_camera[c]] = problem.cameras[c].cam_from_world;
    update->cameras_updated.push_back(frames_[frame_of_camera[c]].frame_id);
  }
  // Per point: observations kept and their RMS; a point left with fewer than two is removed.
  std::vector<int> kept(problem.points.size(), 0);
  std::vector<double> squared(problem.points.size(), 0.0);
  for (const BundleObservation& o : problem.observations) {
    if (o.dropped) continue;
    const double e = ReprojectionError(problem, o);
    if (!std::isfinite(e)) continue;
    ++kept[static_cast<std::size_t>(o.point)];
    squared[static_cast<std::size_t>(o.point)] += e * e;
  }
  for (std::size_t p = 0; p < problem.points.size(); ++p) {
    const std::uint64_t track = track_of_point[p];
    if (kept[p] < 2) {
      points_.erase(track);
      update->points_removed.push_back(track);
      continue;
    }
    PointState& state = points_[track];
    state.position = problem.points[p].position;
    state.observations = kept[p];
    state.rms_px = std::sqrt(squared[p] / kept[p]);
    update->points_updated.push_back(track);
  }
  if (whole) intrinsics_ = problem.intrinsics.front();
  DropRemovedPoints(update);
  Publish(summary->final_rms_px);
  return Status::Ok();
}

void Mapper::Publish(double rms_px) {
  auto next = std::make_shared<MapSnapshot>();
  next->version = ++version_;
  next->intrinsics = intrinsics_;
  next->blocks_accepted = static_cast<int>(accepted_firsts_.size());
  next->rms_px = rms_px;
  next->track_aliases = aliases_;
  next->segment = segment_;
  next->segments = static_cast<int>(live_segments_.size());
  for (const auto& [index, pose] : cameras_) next->cameras[frames_[index].frame_id] = {frames_[index].time_ns, pose, CameraSegment(index)};
  next->points.reserve(points_.size());
  for (const auto& [track, state] : points_) {
    const auto colour = colours_.find(track);
    next->points[track] = {state.position, state.segment, state.observations, state.rms_px, colour == colours_.end() ? 0u : colour->second};
  }
  snapshot_ = std::move(next);
}

namespace {

// The camera from 3D-2D correspondences by the direct linear transform on normalized rays (the
// 3x4 projection up to scale by SVD, its left 3x3 made the nearest rotation): a start for the
// through-the-lens solver that does not depend on a previous pose.
std::optional<Pose> LinearPose(const std::vector<Eigen::Vector3d>& points, const std::vector<Eigen::Vector2d>& rays) {
  if (points.size() < 6) return std::nullopt;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& p : points) mean += p;
  mean /= static_cast<double>(points.size());
  double spread = 0;
  for (const Eigen::Vector3d& p : points) spread += (p - mean).norm();
  spread = std::max(spread / static_cast<double>(points.size()), 1e-12);
  Eigen::MatrixXd a(2 * points.size(), 12);
  for (std::size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector4d x((points[i] - mean).x() / spread, (points[i] - mean).y() / spread, (points[i] - mean).z() / spread, 1.0);
    const auto r = static_cast<Eigen::Index>(2 * i);
    a.row(r) << x.transpose(), Eigen::RowVector4d::Zero(), -rays[i].x() * x.transpose();
    a.row(r + 1) << Eigen::RowVector4d::Zero(), x.transpose(), -rays[i].y() * x.transpose();
  }
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(a, Eigen::ComputeFullV);
  const Eigen::VectorXd v = svd.matrixV().col(11);
  Eigen::Matrix<double, 3, 4> projection;
  projection << v.segment<4>(0).transpose(), v.segment<4>(4).transpose(), v.segment<4>(8).transpose();
  // A dynamic-size SVD: GCC 12 at -O3 reports the fixed 3x3 one's singular values as maybe
  // uninitialized (a false positive that -Werror would turn into a build failure).
  const Eigen::MatrixXd left = projection.leftCols<3>();
  const Eigen::JacobiSVD<Eigen::MatrixXd> rs(left, Eigen::ComputeFullU | Eigen::ComputeFullV);
  double scale = rs.singularValues().mean();
  Eigen::Matrix3d rotation = (rs.matrixU() * rs.matrixV().transpose()).eval();
  if (rotation.determinant() < 0) {
    rotation = -rotation;
    scale = -scale;
  }
  if (!(std::abs(scale) > 0)) return std::nullopt;
  // In the normalized world x' = (x - mean) / spread; back to the map's world.
  Eigen::Vector3d translation = projection.col(3) / scale;
  // Points must be in front: the sign of the scale picks the side.
  const Eigen::Vector3d first = rotation * ((points.front() - mean) / spread) + translation;
  if (first.z() < 0) {
    rotation = -rotation;  // not a rotation: flip both sign conventions together
    translation = -translation;
    if (rotation.determinant() < 0) return std::nullopt;
  }
  translation = spread * translation - rotation * mean;
  return Pose(Eigen::Quaterniond(rotation), translation);
}

}  // namespace

Expected<ResectionSummary> LocalizeFrame(const MapSnapshot& map, const std::vector<TrackObservation>& observations,
                                         const Pose& start, const ResectionOptions& options,
                                         const std::unordered_map<std::uint64_t, Eigen::Vector3d>* extra, int extra_below) {
  if (map.empty()) return FailedPrecondition("the map is empty");
  ResectionProblem problem;
  // The newest segment's points (another segment's are in another world).
  for (const TrackObservation& o : observations) {
    if (auto it = map.points.find(map.MapTrack(o.track)); it != map.points.end() && it->second.segment == map.segment) {
      problem.points.push_back(it->second.position);
      problem.pixels.push_back(o.pixel);
      problem.confidences.push_back(o.confidence);
    }
  }
  // The extra points are triangulated from live poses only (less accurate than the map's refined
  // ones): they join only when the map's points in view are few.
  if (extra != nullptr && static_cast<int>(problem.points.size()) < extra_below) {
    for (const TrackObservation& o : observations) {
      if (map.points.count(map.MapTrack(o.track)) != 0) continue;
      if (auto e = extra->find(o.track); e != extra->end()) {
        problem.points.push_back(e->second);
        problem.pixels.push_back(o.pixel);
        problem.confidences.push_back(o.confidence);
      }
    }
  }
  Expected<ResectionSummary> from_start = Resect(problem, map.intrinsics, start, options);
  if (from_start.ok() && from_start->status == ResectionStatus::kTracking) return from_start;
  // The previous pose may be far away (the map lags a live camera, or tracking was lost): start
  // again from the linear pose. The rays are needed only here, off the per-frame fast path.
  std::vector<Eigen::Vector3d> points;
  std::vector<Eigen::Vector2d> rays;
  for (std::size_t i = 0; i < problem.pixels.size(); ++i) {
    const std::optional<Eigen::Vector3d> ray = map.intrinsics.Unproject(problem.pixels[i]);
    if (!ray) continue;
    points.push_back(problem.points[i]);
    rays.emplace_back(ray->x(), ray->y());
  }
  const std::optional<Pose> linear = LinearPose(points, rays);
  if (!linear) return from_start;
  Expected<ResectionSummary> from_linear = Resect(problem, map.intrinsics, *linear, options);
  return from_linear.ok() && from_linear->status == ResectionStatus::kTracking ? from_linear : from_start;
}

}  // namespace parasight::reconstruction
