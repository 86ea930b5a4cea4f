#pragma once
// Loop detection by appearance: a hand-held camera that swings away and comes back sees the same
// scene under new track ids (the frame-to-frame tracker lost the old ones), and by then the map has
// drifted by degrees, so a point's predicted position is tens of pixels off and a search around it
// (Reobserver) finds nothing. Here each keyframe's tracked features get an ORB descriptor (OpenCV)
// at their tracked position; two keyframes far apart in the sequence whose optical axes, by the
// map's current poses, are within `max_axis_angle_deg` are matched descriptor to descriptor (mutual
// nearest neighbours), and the matches a RANSAC fundamental matrix keeps are returned as links
// between an old track and a new one. What a link means for the map (one scene point, a drift to
// correct) is the reconstruction's business (reconstruction::Mapper::Finish).
//
// Threading: AddKeyframe from one thread (the tracker's), Find from another after the last
// AddKeyframe (the pipeline calls it once tracking has ended).

#include <cstdint>
#include <map>
#include <string>
#include <unordered_set>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "parasight/common/ids.h"
#include "parasight/common/pose.h"
#include "parasight/tracking/reobserver.h"

namespace parasight::tracking {

struct LoopFinderOptions {
  int min_gap_keyframes = 20;        // a revisit, not the keyframes just before (still sharing tracks)
  double max_axis_angle_deg = 30.0;  // between the two keyframes' optical axes, by the map's poses
  int candidates_per_keyframe = 3;   // the older keyframes nearest in viewing direction
  // A pair already sharing this fraction of the newer keyframe's tracks is connected by the tracker.
  double max_shared_fraction = 0.1;
  int max_hamming_distance = 64;     // of 256 bits
  double max_distance_ratio = 0.8;   // nearest / second nearest (Lowe's ratio test)
  double ransac_px = 2.0;            // epipolar distance of a RANSAC inlier
  int ransac_iterations = 300;
  int min_inliers = 25;              // of the fundamental matrix, for a pair to count
  int border_px = 16;                // ORB's patch needs this much image around a feature
  // Keyframes described (about 10 KB each); later ones are not, so a long live session's memory and
  // the search at its end stay bounded.
  int max_keyframes = 2000;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

// Features with ORB descriptors (one row each) at their tracked positions.
struct DescribedFeatures {
  std::vector<FeatureId> ids;
  std::vector<cv::Point2f> pixels;
  cv::Mat descriptors;  // CV_8U, 32 bytes a row
};

struct LoopLink {
  std::uint64_t old_frame_id = 0, new_frame_id = 0;
  FeatureId old_id, new_id;
};

struct LoopFinderSummary {
  int keyframes = 0;
  int pairs_tested = 0;
  int pairs_linked = 0;  // with at least min_inliers
  int links = 0;
  double seconds = 0;
};

class LoopFinder {
 public:
  explicit LoopFinder(const LoopFinderOptions& options = {});

  // A keyframe's image (CV_8UC1) and its tracked features: their descriptors are computed now (the
  // image is not kept). False when max_keyframes are already described.
  bool AddKeyframe(std::uint64_t frame_id, const cv::Mat& grey, const std::vector<KeyframePoint>& observed);

  // Links between keyframes the map has poses for (cam_from_world by frame id), in increasing order
  // of the newer keyframe.
  std::vector<LoopLink> Find(const std::map<std::uint64_t, Pose>& cam_from_world, LoopFinderSummary* summary = nullptr) const;

  // Links between one keyframe and each of `old_frame_ids` (keyframes described here; others are
  // passed over), whatever their poses: the mapper asks this when a block after a blackout or a
  // whip shares no tracks with the map, naming the map's newest keyframes, while tracking goes on:
  // the caller serialises it with AddKeyframe (the pipeline holds one lock around both).
  std::vector<LoopLink> LinkTo(std::uint64_t new_frame_id, const std::vector<std::uint64_t>& old_frame_ids) const;
  std::size_t keyframes() const { return keyframes_.size(); }

  // Descriptors of `observed` in `grey` (CV_8UC1); features too near the border are left out.
  DescribedFeatures Describe(const cv::Mat& grey, const std::vector<KeyframePoint>& observed) const;
 private:
  struct Keyframe {
    std::uint64_t frame_id = 0;
    DescribedFeatures features;
    std::unordered_set<FeatureId::Value> all_ids;  // every tracked feature, with a descriptor or not
  };
  // Mutual-enough nearest neighbours (Lowe's ratio, one claim per older feature) between two sets,
  // as (older index, newer index), the same track in both left out.
  std::vector<std::pair<int, int>> RatioMatches(const DescribedFeatures& older, const DescribedFeatures& newer) const;
  // Matches of two keyframes that pass the RANSAC check (indices into their rows).
  std::vector<std::pair<int, int>> Match(const Keyframe& older, const Keyframe& newer) const;

  LoopFinderOptions options_;
  std::vector<Keyframe> keyframes_;
};

}  // namespace parasight::tracking
