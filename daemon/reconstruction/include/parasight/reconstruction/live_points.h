#pragma once
// Points the live pose triangulates for itself between map updates (thesis 5.1: the tracker and the
// pose keep going while the reconstruction catches up). A live camera outruns the mapper by a window
// and its solve; in a room the features turn over within a second, so by the time a block is
// solved most of the current features have no map point and the resection starves. Tracks the
// live pose has seen from enough of its own recent poses, with enough parallax, are triangulated
// here and resected against alongside the map's points, until the map has them.

#include <cstdint>
#include <deque>
#include <string>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/pose.h"
#include "parasight/reconstruction/mapper.h"

namespace parasight::reconstruction {

struct LivePointsOptions {
  int history_frames = 30;         // posed frames remembered
  int min_views = 5;               // of a track, among them
  double min_parallax_deg = 2.0;   // between its first and last rays
  double max_rms_px = 1.5;         // of the triangulated point over its views
  std::size_t max_points = 3000;   // the oldest go first beyond this

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct LivePointsSummary {
  std::uint64_t triangulated = 0;  // ever
  std::uint64_t refused = 0;       // enough views, but too little parallax or too large an error
  std::uint64_t forgotten = 0;     // because the map took the track over
};

class LivePoints {
 public:
  explicit LivePoints(LivePointsOptions options = {});

  // A frame the live pose tracked: remembered, and each of its tracks that neither `map` nor this
  // set has a point for is triangulated once seen in enough remembered frames.
  void AddPosedFrame(const Pose& cam_from_world, const std::vector<TrackObservation>& observations, const MapSnapshot& map);
  // A new map: its points replace ours for the same tracks (they are refined, ours are not).
  void ForgetMapped(const MapSnapshot& map);
  // The map's world changed (a new segment, or a join moved it): every point and remembered pose
  // is forgotten (the summary is kept).
  void Clear();

  const std::unordered_map<std::uint64_t, Eigen::Vector3d>& points() const { return points_; }
  const LivePointsSummary& summary() const { return summary_; }

 private:
  struct PosedFrame {
    Pose cam_from_world;
    std::unordered_map<std::uint64_t, Eigen::Vector2d> rays;  // normalized image coordinates by track
  };
  LivePointsOptions options_;
  std::deque<PosedFrame> history_;
  std::unordered_map<std::uint64_t, Eigen::Vector3d> points_;
  std::deque<std::uint64_t> order_;  // insertion order, for the max_points bound
  LivePointsSummary summary_;
};

}  // namespace parasight::reconstruction
