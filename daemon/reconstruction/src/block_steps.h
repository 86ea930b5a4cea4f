#pragma once
// The steps one window goes through, shared by the batch reconstruction (windowed.cpp) and the
// streaming mapper (mapper.cpp): factorize, refine the block on its own, check it, find the
// similarity that pastes it onto the map, triangulate what the blocks did not cover.

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/reconstruction/factorizer.h"
#include "parasight/reconstruction/measurement_block.h"
#include "parasight/reconstruction/similarity.h"
#include "parasight/reconstruction/windowed.h"

namespace parasight::reconstruction::detail {

// A window's observations in pixels and normalized by the intrinsics, same layout (frames x points).
struct WindowObservations {
  MeasurementBlock pixels;
  MeasurementBlock normalized;
};

struct SolvedBlock {
  bool usable = false;
  std::string message;  // why not
  std::vector<Pose> cam_from_world;  // per frame of the window, in the block's own world
  Eigen::Matrix3Xd points;           // per column; NaN for tracks dropped as outliers
  double rms_px = 0;                 // perspective reprojection RMS after the block's own refinement
  double factorize_seconds = 0;
  bool refined_both_mirrors = false;  // WindowedOptions::mirror_ambiguity_ratio
  BlockModel block_model = BlockModel::kParaperspective;  // which factorization was kept (never kAuto)
  double foreshortening = 0;                              // of the paraperspective block
};

// Factorization, a few Ceres iterations with the intrinsics fixed (the paraperspective solution is
// an approximation whose perspective error can be pixels, and both the check and the paste want the
// perspective block), then the RMS check against options.max_block_rms_px. `starts_map`: no map to
// paste onto yet, so nothing later would catch a block mirrored in depth (options.mirror_ambiguity_ratio).
SolvedBlock SolveBlock(const WindowObservations& window, const Intrinsics& intrinsics, const WindowedOptions& options,
                       bool starts_map);

// Unknown focal length: factorizes and refines one window (in pixels) at the guess times each of
// options.focal_search_factors and returns the intrinsics whose refined block reprojects best (the
// guess when none factorizes). Refined, because a factorization alone fits a long lens about as
// well at any focal length: an affine camera's image scale is the focal length over the depth.
Intrinsics SearchFocal(const MeasurementBlock& window_pixels, const Intrinsics& guess, const WindowedOptions& options);


// The similarity block -> map from shared points and shared camera centres (a camera counts as
// many points: it is better determined than one point). kInvalidArgument when too little is shared.
Expected<Similarity> PasteSimilarity(const std::vector<Eigen::Vector3d>& block_points,
                                     const std::vector<Eigen::Vector3d>& map_points,
                                     const std::vector<Eigen::Vector3d>& block_centres,
                                     const std::vector<Eigen::Vector3d>& map_centres, int block_point_count);

// cam_from_world of a camera whose world is moved by `to_map`.
Pose MovePose(const Pose& cam_from_block, const Similarity& to_map);

// Linear triangulation from normalized rays (DLT); nullopt when degenerate or behind a camera.
std::optional<Eigen::Vector3d> Triangulate(const std::vector<Pose>& poses, const std::vector<Eigen::Vector2d>& rays);

}  // namespace parasight::reconstruction::detail
