#pragma once
// Through-the-lens camera control (Kyung, Kim & Hong 1996, sections 4-5): a virtual camera moved by
// saying where chosen 3D points should appear in its image. The same Newton step as the live pose
// (resection.h: J dx = -F on the 2m x 7 Jacobian of eq. 22 in focal length, translation and angular
// velocity, rotation updated as q <- exp(omega / 2) q), solved for the least-squares step of least
// weighted size (the pseudo-inverse of eq. 29-31), so that:
//   - with 1-3 points (under-constrained: 2m < 7) the camera that reaches the goals with the least
//     change is chosen (the focal length is released, as the paper does below four points);
//   - with 4 or more (over-constrained) the focal length is held and the goals are met in the
//     least-squares sense.
// Column weights D_c (eq. 31) put the parameters in comparable units: radians of rotation, the
// goals' median depth for translation, the focal length itself for focal changes; row weights D_r
// are the goals' own weights. A tiny Tikhonov damping keeps a near-singular step finite; each step
// carries a second-order (geodesic acceleration) correction so that it follows the curved valley of
// poses that nearly meet the goals; a step that increases the error is retried with ten times the
// damping (Levenberg-Marquardt).
//
// Pixels are those of an ideal pinhole camera (the virtual camera has no lens distortion).

#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"

namespace parasight::reconstruction {

struct ViewGoal {
  Eigen::Vector3d point = Eigen::Vector3d::Zero();  // world
  Eigen::Vector2d pixel = Eigen::Vector2d::Zero();  // where it should appear
  double weight = 1.0;                               // D_r
};

struct ViewControlOptions {
  int max_iterations = 10;
  double tolerance_px = 0.05;   // done when every goal is this close
  bool release_focal = true;    // the focal length may change when there are fewer than 4 goals
  double damping = 1e-9;        // Tikhonov lambda, relative to the mean diagonal of J^T J
  int max_halvings = 8;         // retries with 10x the damping when a step increases the weighted error
  // The second-order correction is used while its size stays below this share of the step's
  // (the usual bound: a larger one means the quadratic model is not to be trusted either).
  double max_acceleration_ratio = 0.75;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct ViewControlSummary {
  Pose cam_from_world;
  double focal_px = 0;          // fx after the solve (fy keeps its ratio to fx)
  int iterations = 0;
  int goals = 0;                // in front of the starting camera
  bool under_constrained = false;
  bool focal_released = false;
  double max_error_px = 0;      // after the solve
  double rms_error_px = 0;
  bool reached = false;         // every goal within tolerance_px
  // The change from the start in the weighted units of D_c (radians; depths; relative focal
  // length): what the under-constrained solution makes smallest.
  double weighted_change = 0;
};

// kInvalidArgument for no goals, invalid intrinsics or options, or a goal behind the starting camera.
Expected<ViewControlSummary> SolveView(const Intrinsics& camera, const Pose& start_cam_from_world,
                                       const std::vector<ViewGoal>& goals, const ViewControlOptions& options = {});

}  // namespace parasight::reconstruction
