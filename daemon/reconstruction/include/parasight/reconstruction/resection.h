#pragma once
// Live pose by through-the-lens resection (Kyung, Kim & Hong 1996, sections 3-5): the camera that
// projects known map points onto their tracked pixels, by Newton steps J dx = -F on the 2m x 7
// Jacobian of eq. (22) in (focal length, translation u, angular velocity omega), with row weights
// from the measurements' confidences and column weights per parameter (eq. 31-32), the rotation
// updated on the unit quaternions as q <- exp(omega / 2) q, and the focal length held fixed when
// there are four or more points (section 5: its column is then nearly redundant with forward motion).
//
// Convention (the paper's): a world point p maps to p^ = R_q (p + u), so u is minus the camera centre
// and cam_from_world = (R_q, R_q u). Pixels are undistorted with the intrinsics first; the solver
// works on ideal pinhole coordinates (f x^/z^, a f y^/z^) relative to the principal point, a = fy/fx.
//
// Departures: a Huber reweighting of the rows (tracked features can be matched to the wrong map
// point) and a step-halving line search when a Newton step increases the weighted cost.

#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"

namespace parasight::reconstruction {

struct ResectionOptions {
  int max_iterations = 10;
  double step_tolerance = 1e-6;    // stop when the column-weighted step is below this
  int fix_focal_from_points = 4;   // the paper: focal length fixed for m >= 4
  double huber_px = 2.0;           // 0 disables the robust reweighting
  int min_points = 6;              // fewer usable points: status lost
  double inlier_px = 3.0;          // a point within this reprojection error is an inlier
  double max_rms_px = 4.0;         // an inlier RMS above this: status lost
  int max_halvings = 6;

  bool IsValid(std::string* error = nullptr) const;
};

enum class ResectionStatus { kTracking, kLost };

struct ResectionSummary {
  ResectionStatus status = ResectionStatus::kLost;
  Pose cam_from_world;
  double focal = 0;       // fx after the solve (changes only with fewer than four points)
  int iterations = 0;
  int points = 0;         // usable points (in front of the initial camera)
  int inliers = 0;
  double rms_px = 0;      // over inliers
  double initial_rms_px = 0;
};

struct ResectionProblem {
  std::vector<Eigen::Vector3d> points;  // world
  std::vector<Eigen::Vector2d> pixels;  // observed (distorted) pixels
  std::vector<double> confidences;      // empty: all equal
};

// kInvalidArgument for mismatched sizes or invalid intrinsics.
Expected<ResectionSummary> Resect(const ResectionProblem& problem, const Intrinsics& intrinsics,
                                  const Pose& initial_cam_from_world, const ResectionOptions& options = {});

// exp(omega / 2) as a unit quaternion: the rotation update q <- exp(omega / 2) q of the
// through-the-lens step (shared with view_control.h).
Eigen::Quaterniond ExpHalf(const Eigen::Vector3d& omega);

// Eq. (22) for one point at camera parameters (f, a, R, u): the 2x7 block of J, columns
// (f, u_x, u_y, u_z, omega_x, omega_y, omega_z). Exposed for the finite-difference test.
Eigen::Matrix<double, 2, 7> ThroughTheLensJacobian(double f, double aspect, const Eigen::Matrix3d& rotation,
                                                   const Eigen::Vector3d& u, const Eigen::Vector3d& point);

}  // namespace parasight::reconstruction
