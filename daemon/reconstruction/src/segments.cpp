// Map segments (mapper.h): a block pasted nowhere starts one; a segment whose keyframes the
// appearance links pose in another joins it.

#include <algorithm>
#include <cmath>
#include <map>
#include <optional>
#include <unordered_set>

#include "block_steps.h"
#include "parasight/reconstruction/loop_closure.h"
#include "parasight/reconstruction/mapper.h"
#include "parasight/reconstruction/similarity.h"
#include "statistics.h"

namespace parasight::reconstruction {
namespace {

using detail::Median;

// The similarity taking world A to world B for one camera seen in both (cam_from_a, cam_from_b),
// `scale` being how much larger B's units are: the camera lands on itself.
Similarity ThroughCamera(const Pose& cam_from_a, const Pose& cam_from_b, double scale) {
  Similarity s;
  s.scale = scale;
  s.rotation = cam_from_b.rotation().toRotationMatrix().transpose() * cam_from_a.rotation().toRotationMatrix();
  s.translation = cam_from_b.Center() - scale * (s.rotation * cam_from_a.Center());
  return s;
}

}  // namespace

void Mapper::StartSegment(std::size_t first, std::size_t last, const std::vector<std::uint64_t>& tracks,
                          const Eigen::MatrixXd& points, const std::vector<Pose>& cam_from_block, MapUpdate* update) {
  // Where the camera was last: the newest frame of the block the map has a camera for, else the
  // map's newest camera before the block (taken for the block's first frame).
  std::optional<std::size_t> row;
  Pose there;
  for (std::size_t f = last; f-- > first;) {
    if (auto it = cameras_.find(f); it != cameras_.end()) {
      row = f - first;
      there = it->second;
      break;
    }
  }
  std::size_t there_index = first + (row ? *row : 0);
  if (!row) {
    if (auto before = cameras_.lower_bound(first); before != cameras_.begin()) {
      row = 0;
      there = std::prev(before)->second;
      there_index = std::prev(before)->first;
    }
  }
  Similarity place;  // block -> the new segment's world
  if (row) {
    const Pose& block_camera = cam_from_block[*row];
    std::vector<double> depths;
    for (Eigen::Index c = 0; c < points.cols(); ++c) {
      if (!points.col(c).allFinite()) continue;
      const double z = (block_camera * Eigen::Vector3d(points.col(c))).z();
      if (z > 0) depths.push_back(z);
    }
    const double block_depth = Median(std::move(depths));
    const double map_depth = MedianDepthSeenFrom(there_index + 1);
    place = ThroughCamera(block_camera, there, block_depth > 0 && map_depth > 0 ? map_depth / block_depth : 1.0);
  }
  segment_ = next_segment_++;
  live_segments_.insert(segment_);
  update->segment_started = segment_;
  for (std::size_t f = first; f < last; ++f) {
    if (cameras_.count(f) != 0) continue;  // in the segment the map had it in
    AddCamera(f, detail::MovePose(cam_from_block[f - first], place), update);
  }
  for (std::size_t c = 0; c < tracks.size(); ++c) {
    const auto column = static_cast<Eigen::Index>(c);
    if (points_.count(tracks[c]) != 0 || !points.col(column).allFinite()) continue;
    points_[tracks[c]] = {place(Eigen::Vector3d(points.col(column))), 0, 0.0, segment_};
    update->points_added.push_back(tracks[c]);
  }
}

Expected<bool> Mapper::TryJoinSegments(bool all, MapUpdate* update) {
  if (!relink_ || live_segments_.size() < 2) return false;
  bool joined = false;
  for (bool again = true; again && live_segments_.size() > 1;) {
    again = false;
    const std::vector<int> segments(live_segments_.begin(), live_segments_.end());
    for (int newer : segments) {
      if (!all && newer != segment_) continue;
      for (int older : segments) {
        if (older == newer || live_segments_.count(older) == 0 || live_segments_.count(newer) == 0) continue;
        Expected<bool> join = JoinSegment(newer, older, update);
        if (!join.ok()) return join.status();
        if (*join) {
          joined = again = true;
          break;
        }
      }
      if (again) break;
    }
  }
  return joined;
}

Status Mapper::JoinAfterBlock(MapUpdate* update) {
  if (live_segments_.size() < 2) return Status::Ok();
  const std::size_t before = update->segments_joined.size();
  Expected<bool> joined = TryJoinSegments(false, update);
  if (!joined.ok()) return joined.status();
  for (std::size_t j = before; j < update->segments_joined.size(); ++j) {
    std::string& message = update->block.message;
    message += (message.empty() ? "" : "; ") + std::string("joined map segment ") + std::to_string(update->segments_joined[j].first) +
               " to segment " + std::to_string(update->segments_joined[j].second) + " by appearance";
  }
  return Status::Ok();
}

Expected<bool> Mapper::JoinSegment(int newer, int older, MapUpdate* update) {
  // The newest keyframes of `newer`, and up to join_keyframes of `older` spread over it.
  std::vector<std::size_t> newer_frames, older_frames;
  for (auto it = cameras_.rbegin(); it != cameras_.rend() && static_cast<int>(newer_frames.size()) < options_.relink_new_keyframes; ++it) {
    if (CameraSegment(it->first) == newer) newer_frames.push_back(it->first);
  }
  for (const auto& [index, pose] : cameras_) {
    if (CameraSegment(index) == older) older_frames.push_back(index);
  }
  if (newer_frames.empty() || older_frames.empty()) return false;
  std::vector<std::uint64_t> old_ids;
  const std::size_t keep = std::min(older_frames.size(), static_cast<std::size_t>(options_.join_keyframes));
  for (std::size_t k = 0; k < keep; ++k) {
    const std::size_t i = keep == 1 ? older_frames.size() - 1 : k * (older_frames.size() - 1) / (keep - 1);
    old_ids.push_back(frames_[older_frames[i]].frame_id);
  }
  old_ids.erase(std::unique(old_ids.begin(), old_ids.end()), old_ids.end());

  for (std::size_t f : newer_frames) {
    // The keyframe's view of the older segment's points its links name (one per track of it).
    std::unordered_map<std::uint64_t, Eigen::Vector2d> seen;
    for (const TrackObservation& o : frames_[f].observations) {
      if (o.confidence > 0) seen.emplace(o.track, o.pixel);
    }
    ResectionProblem problem;
    std::vector<std::pair<std::uint64_t, std::uint64_t>> pairs;  // (older's track, this keyframe's)
    std::map<std::uint64_t, int> votes_by_frame;                  // older frame id -> links
    std::unordered_set<std::uint64_t> used;
    for (const TrackLink& link : relink_(frames_[f].frame_id, old_ids)) {
      const std::uint64_t old_track = MapTrack(link.old_track), new_track = MapTrack(link.new_track);
      const PointState* point = PointIn(old_track, older);
      auto pixel = seen.find(new_track);
      if (point == nullptr || pixel == seen.end() || !used.insert(new_track).second) continue;
      problem.points.push_back(point->position);
      problem.pixels.push_back(pixel->second);
      pairs.emplace_back(old_track, new_track);
      ++votes_by_frame[link.old_frame_id];
    }
    if (static_cast<int>(problem.points.size()) < options_.join_min_links) continue;
    // A hand-held camera (or a robot coming back) sees the same scene from about where the older
    // keyframe with the most links was.
    const auto most = std::max_element(votes_by_frame.begin(), votes_by_frame.end(),
                                       [](const auto& a, const auto& b) { return a.second < b.second; });
    const std::optional<std::size_t> guess_index = FrameIndex(most->first);
    if (!guess_index || cameras_.count(*guess_index) == 0) continue;
    RobustResectionOptions robust = options_.loops.resection;
    robust.min_inliers = std::max(robust.min_inliers, options_.join_min_links);
    robust.resection = options_.resection;
    const std::optional<RobustResection> resected = ResectRobustly(problem, intrinsics_, cameras_.at(*guess_index).Center(), robust);
    if (!resected) continue;
    // Scale: the depth of what the keyframe sees, in the older world over the newer's.
    std::vector<double> older_depths;
    for (std::size_t k : resected->inliers) {
      const double z = (resected->cam_from_world * problem.points[k]).z();
      if (z > 0) older_depths.push_back(z);
    }
    const double newer_depth = MedianDepthSeenFrom(f + 1), older_depth = Median(std::move(older_depths));
    const double scale = newer_depth > 0 && older_depth > 0 ? older_depth / newer_depth : 1.0;
    Similarity newer_to_older = ThroughCamera(cameras_.at(f), resected->cam_from_world, scale);
    // The segment with the lower id stays where it is (the first segment's world is the map's).
    int moved = newer, kept = older;
    if (newer < older) {
      std::swap(moved, kept);
      newer_to_older = newer_to_older.Inverse();
    }
    const Similarity& to_kept = newer_to_older;
    std::size_t first_moved = frames_.size();
    for (auto& [index, pose] : cameras_) {
      if (CameraSegment(index) != moved) continue;
      pose = detail::MovePose(pose, to_kept);
      camera_segments_[index] = kept;
      first_moved = std::min(first_moved, index);
      update->cameras_updated.push_back(frames_[index].frame_id);
    }
    for (auto& [track, point] : points_) {
      if (point.segment != moved) continue;
      point.position = to_kept(point.position);
      point.segment = kept;
      update->points_updated.push_back(track);
    }
    live_segments_.erase(moved);
    if (segment_ == moved) segment_ = kept;
    std::vector<std::pair<std::uint64_t, std::uint64_t>> joins;
    for (std::size_t k : resected->inliers) joins.push_back(pairs[k]);
    int tracks_joined = 0;
    JoinTracks(joins, update, &tracks_joined);
    update->segments_joined.emplace_back(moved, kept);
    // The moved cameras and their points settle onto the kept segment through the joined tracks
    // (the kept segment's cameras before them held).
    if (Status s = RefineRange(first_moved, false, options_.local_iterations, update); !s.ok()) return s;
    return true;
  }
  return false;
}

}  // namespace parasight::reconstruction
