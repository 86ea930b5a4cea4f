#pragma once
// Loop closure on the streaming map (Mapper::Finish): a hand-held camera swings away and comes back,
// and by then the chain of blocks has drifted by degrees. Links found by appearance between an old
// keyframe's track and a new keyframe's (tracking::LoopFinder, converted by the caller) say both
// tracks are one scene point. For each
// newer keyframe in sequence order, its camera is resected against the old tracks' map points; the
// rigid correction that takes it there is spread over the cameras between the old keyframe and it
// (a fraction growing linearly with the frame index, about the newer camera's centre; cameras after
// it get all of it) and over the points (by the median frame that observes them), so the drift is
// undone before the whole-map refinement, which could not pull a loop tens of pixels off through
// its robust loss. The linked tracks are then joined into one point each, the old track's id kept,
// and the refinement closes what remains.

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include <optional>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/reconstruction/resection.h"

namespace parasight::reconstruction {

struct TrackLink {
  std::uint64_t old_frame_id = 0, new_frame_id = 0;
  std::uint64_t old_track = 0, new_track = 0;
};

// A camera posed from 2D-3D correspondences of which many may be wrong (appearance matches): the
// camera turn about `centre` (a guess of where it is: drift, or a hand-held camera, moves it far
// less than it turns it) explaining the most correspondences is found from two-correspondence
// samples, then the correspondences it explains within `sample_inlier_px` are resected (resection.h)
// and those within `inlier_px` kept: at least `min_inliers`, `min_inlier_fraction` of all, with an
// RMS under `max_rms_px`.
struct RobustResectionOptions {
  int min_inliers = 20;
  int sample_rounds = 200;
  double sample_inlier_px = 8.0;
  double inlier_px = 3.0;
  double min_inlier_fraction = 0.25;
  double max_rms_px = 2.5;
  ResectionOptions resection;  // max_iterations at least 30 and min_points = min_inliers are imposed

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct RobustResection {
  Pose cam_from_world;
  std::vector<std::size_t> inliers;  // indices into the problem's points
  double rms_px = 0;
};

// nullopt when no pose passes the tests. Deterministic (a fixed seed).
std::optional<RobustResection> ResectRobustly(const ResectionProblem& problem, const Intrinsics& intrinsics,
                                              const Eigen::Vector3d& centre, const RobustResectionOptions& options = {});

struct LoopClosureOptions {
  bool enabled = true;
  RobustResectionOptions resection;  // of a newer keyframe against the old points its links name
  double max_correction_deg = 25.0;  // a larger one is taken for a wrong loop

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct LoopClosureSummary {
  int links = 0;              // given
  int keyframes_resected = 0;  // newer keyframes with enough links
  int corrections = 0;        // applied
  double largest_correction_deg = 0;
  int tracks_joined = 0;
  double seconds = 0;
};

// Called by Mapper::Finish with every camera of the map (cam_from_world by frame id); returns links.
using LoopSource = std::function<std::vector<TrackLink>(const std::map<std::uint64_t, Pose>& cam_from_world)>;

}  // namespace parasight::reconstruction
