#pragma once
// Joining the tracks of one scene point after a refinement (loop closure without images): a frame-
// to-frame tracker loses a point when it turns away or leaves the view and, when it comes back,
// follows it under a new id, so nothing ties the two ends of a turntable's circle together. Once the
// map is refined, a point projected into a revisiting camera (at least `min_gap_cameras` from all
// the cameras that observe it) lands on the other track's observation there; the two are taken to
// be one point when, in every camera of each, the other's 3D point reprojects within
// `max_error_px` of its observation, no camera sees both, and each is the other's best candidate.
// The absorbed point's observations move to the kept one; the caller refines again.

#include <string>
#include <utility>
#include <vector>

#include "parasight/reconstruction/refiner.h"

namespace parasight::reconstruction {

struct TrackMergingOptions {
  int min_gap_cameras = 8;        // revisits only (cameras are in sequence order in the problem)
  double search_radius_px = 2.0;  // a projection this close to another track's observation is a candidate
  double max_error_px = 3.0;      // the verification, in every observation of both tracks
  int min_observations = 2;       // tracks with fewer are not merged

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

// Whether `index` (of a camera or keyframe in sequence order) is at least `min_gap` from every one
// in `sorted_observed` (increasing): a revisit of the point those observed, not the frames where
// it was just lost. Shared with the pipeline's re-observation, which searches revisits only too.
bool IsRevisit(const std::vector<int>& sorted_observed, int index, int min_gap);

// Returns the merged pairs (kept point, absorbed point), indices into problem->points; the absorbed
// points are left without observations. Uses problem->intrinsics[camera.intrinsics].
std::vector<std::pair<int, int>> MergeRevisitedPoints(BundleProblem* problem, const TrackMergingOptions& options = {});

}  // namespace parasight::reconstruction
