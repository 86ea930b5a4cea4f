#pragma once
// Metres for a map. A map from a single moving camera has an arbitrary scale (the first block
// fixes it); an object of known size seen in posed frames fixes it in metres. Here the object is a
// chessboard: its inner corners, found in several posed frames, are triangulated with the map's
// poses, and the map's length of a square against the printed one is the scale. The median over
// every pair of neighbouring corners keeps a misfound corner from moving it. An ArUco marker works
// the same way with its four corners and sides.

#include <vector>

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"

namespace parasight::reconstruction {

// A chessboard: inner corners along each side and the printed square, in metres.
struct BoardGeometry {
  int corners_across = 9;
  int corners_down = 6;
  double square_metres = 0.025;
};

// The board's inner corners (row-major, `corners_across` per row, as the detector returns them), or
// a marker's four corners (clockwise from its top-left), in one frame, with the map's pose of that
// frame.
struct BoardSighting {
  Pose cam_from_world;
  std::vector<Eigen::Vector2d> corners;  // pixels
};

struct MetricScaleOptions {
  int min_sightings = 3;
  // The widest angle between the rays that see a corner must reach this: two views from nearly the
  // same place put the corners at any depth.
  double min_ray_angle_degrees = 4.0;
  // A corner whose triangulation reprojects farther than this (pixels, RMS over its sightings) from
  // its detections is left out.
  double max_reprojection_px = 3.0;

  bool IsValid(std::string* error) const;
};

struct MetricScale {
  double metres_per_unit = 1.0;  // multiply map positions and translations by this
  int sightings = 0;
  int corners_used = 0;          // triangulated and kept
  double spread_percent = 0;     // robust spread (1.4826 MAD) of the per-square scales, % of the scale
  double ray_angle_degrees = 0;  // the median corner's widest ray angle
};

// Fails (kFailedPrecondition) with the reason when the sightings cannot fix a scale: too few, too
// little parallax, corners behind a camera, or too few corners triangulated.
Expected<MetricScale> ScaleFromBoard(const std::vector<BoardSighting>& sightings, const Intrinsics& intrinsics,
                                     const BoardGeometry& board, const MetricScaleOptions& options = {});

// The same from an ArUco marker of `side_metres` (black border included): 3 of its 4 sides must be
// measured.
Expected<MetricScale> ScaleFromMarker(const std::vector<BoardSighting>& sightings, const Intrinsics& intrinsics,
                                      double side_metres, const MetricScaleOptions& options = {});

}  // namespace parasight::reconstruction
