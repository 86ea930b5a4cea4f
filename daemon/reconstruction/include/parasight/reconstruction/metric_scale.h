#pragma once
// Metres for a map. A map from a single moving camera has an arbitrary scale (the first block
// fixes it); an object of known size seen in posed frames fixes it in metres. Here the object is a
// chessboard: its inner corners, found in several posed frames, are triangulated with the map's
// poses, and the map's length of a square against the printed one is the scale. The median over
// every pair of neighbouring corners keeps a misfound corner from moving it. An ArUco marker works
// the same way with its four corners and sides.

#include <cstdint>
#include <string>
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
  // ScaleFromCameraHeight: the share of the map's points on the plane found.
  double plane_inlier_share = 0;
};

// Fails (kFailedPrecondition) with the reason when the sightings cannot fix a scale: too few, too
// little parallax, corners behind a camera, or too few corners triangulated.
Expected<MetricScale> ScaleFromBoard(const std::vector<BoardSighting>& sightings, const Intrinsics& intrinsics,
                                     const BoardGeometry& board, const MetricScaleOptions& options = {});

// A camera carried at a known height above the ground (a robot, a car, a tripod): the map's
// dominant plane (RANSAC over its points, then least squares over the inliers) with every camera on
// one side of it, and the given height over the median of the cameras' map distances to it.
struct CameraHeightOptions {
  int iterations = 400;
  // A point is on the plane within this share of the median distance of the points from their
  // centroid (the map's own size: it has no unit).
  double inlier_share_of_extent = 0.01;
  // The plane must hold at least this share of the points, and this share of the cameras must be
  // on one side of it.
  double min_inlier_share = 0.2;
  double min_cameras_on_one_side = 0.9;
  std::uint32_t seed = 1;

  bool IsValid(std::string* error) const;
};

// `sightings` reports the cameras used, `corners_used` the plane's points, `spread_percent` the
// robust spread of the cameras' heights (a camera that bobs, or a tilted ground, shows here).
// kFailedPrecondition with the reason when no plane holds enough points with the cameras above it.
Expected<MetricScale> ScaleFromCameraHeight(const std::vector<Eigen::Vector3d>& points, const std::vector<Eigen::Vector3d>& camera_centres,
                                            double height_metres, const CameraHeightOptions& options = {});

// The same from an ArUco marker of `side_metres` (black border included): 3 of its 4 sides must be
// measured.
Expected<MetricScale> ScaleFromMarker(const std::vector<BoardSighting>& sightings, const Intrinsics& intrinsics,
                                      double side_metres, const MetricScaleOptions& options = {});

}  // namespace parasight::reconstruction
