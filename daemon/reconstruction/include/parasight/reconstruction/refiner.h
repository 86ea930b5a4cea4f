#pragma once
// Bundle adjustment with Ceres (DESIGN.md "Refinement"; Poelman 2.4, 4.2-4.3, 4.4.1.6, 2.7): cameras
// (unit quaternion on Ceres' EigenQuaternionManifold, translation), points, and per-camera-group
// intrinsics (focal length, principal point, radial distortion in the Brown k1, k2 or Poelman "3D"
// model), residuals in pixels weighted by the square root of each measurement's confidence, a Huber
// loss. Intrinsics are held fixed until shape and motion have converged and only then released;
// observations far above the typical reprojection error are dropped and the problem solved again.
// Cameras and points can be held fixed (older blocks).

#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"

namespace parasight::reconstruction {

struct BundleCamera {
  Pose cam_from_world;
  int intrinsics = 0;  // index into BundleProblem::intrinsics
  bool fixed = false;
};

struct BundlePoint {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  bool fixed = false;
};

struct BundleObservation {
  int camera = 0;
  int point = 0;
  Eigen::Vector2d pixel = Eigen::Vector2d::Zero();
  double confidence = 1.0;
  bool dropped = false;  // set by Refine when it removes an outlier
};

struct BundleProblem {
  std::vector<BundleCamera> cameras;
  std::vector<BundlePoint> points;
  std::vector<Intrinsics> intrinsics;
  std::vector<BundleObservation> observations;
};

struct RefinerOptions {
  double huber_px = 2.0;           // 0: plain least squares
  int max_iterations = 50;         // per solve
  // Released after shape and motion converged with them fixed (4.4.1.6).
  bool refine_focal = false;
  bool refine_principal_point = false;
  bool refine_distortion = false;
  // Relative cost decrease at which the solve with the intrinsics held (when they are released
  // afterwards) stops. Default 1e-5 (Ceres's own is 1e-6): on the dinosaur from its tracks that
  // solve crawled 0.1 in 6250 per iteration for 40 of its 50 iterations, a quarter of the
  // reconstruction's time, and the released solve then reached the same optimum.
  double pre_release_function_tolerance = 1e-5;
  // Outlier rejection (2.7): drop observations whose error exceeds both `outlier_px` and
  // `outlier_factor` times the median error, then solve again; 0 disables.
  double outlier_factor = 5.0;
  double outlier_px = 2.0;
  int threads = 1;
  // Up to this many cameras being refined the reduced camera system is solved densely
  // (DENSE_SCHUR), beyond sparsely (SPARSE_SCHUR).
  int dense_schur_max_cameras = 200;
  // A problem with at least `iterative_schur_min_cameras` free cameras whose points are seen in
  // `iterative_schur_min_observations_per_point` or more cameras on average is solved by conjugate
  // gradients on the implicit Schur complement (ITERATIVE_SCHUR, SCHUR_JACOBI): forming the
  // explicit one costs a 6x6 block product per pair of cameras sharing a point, k^2 per point, and
  // that is most of the final refinement of a replay. Measured on 300-frame synthetic replays
  // (149 keyframes): object (55 views per point) 89 -> 30 ms of linear solve per iteration,
  // terrain (56) 100 -> 35 ms; the room (28) is as fast either way, so it stays dense.
  int iterative_schur_min_cameras = 50;
  double iterative_schur_min_observations_per_point = 40.0;
  // From this many free cameras on, conjugate gradients whatever the views per point: a camera
  // that turns in place sees the same scene from every keyframe, its reduced camera system is
  // nearly dense (1740 unknowns for 290 keyframes of TUM fr1_rpy) and its sparse Cholesky took
  // 14.4 s of the final refinement against 5.7 s.
  int iterative_schur_always_min_cameras = 150;

  // False (and `error` says which, when given) for settings Refine() cannot run with.
  bool IsValid(std::string* error = nullptr) const;
};

struct RefinerSummary {
  int observations = 0;
  int dropped = 0;
  int iterations = 0;         // over all solves
  double initial_rms_px = 0;  // unweighted, over the observations used at the start
  double final_rms_px = 0;    // over the observations kept
  bool intrinsics_released = false;
  // Set when the released intrinsics were refused (and the solution with them held kept): why.
  std::string release_refused;
  double solve_seconds = 0;
  bool converged = false;
  // Ceres's own account of the last solve: "CONVERGENCE", "NO_CONVERGENCE" (the iteration limit),
  // ..., its message, the linear solver it used and the costs (half the weighted squared residuals)
  // before and after it; `solves` counts the solves (held, released, after dropping outliers).
  std::string termination;
  std::string termination_message;
  std::string linear_solver;
  double initial_cost = 0;
  double final_cost = 0;
  int solves = 0;
};

// Refines `problem` in place. kInvalidArgument for indices out of range or invalid intrinsics.
Expected<RefinerSummary> Refine(BundleProblem* problem, const RefinerOptions& options = {});

// The pixel error of one observation at the problem's current state (NaN behind the camera).
double ReprojectionError(const BundleProblem& problem, const BundleObservation& observation);

}  // namespace parasight::reconstruction
