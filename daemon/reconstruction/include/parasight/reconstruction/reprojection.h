#pragma once
// One observation's weighted reprojection residual and its analytic Jacobians, as the refiner's
// Ceres cost uses them (automatic differentiation with 15-component jets cost a fifth of a
// reconstruction's time).

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"

namespace parasight::reconstruction {

// pose: qx, qy, qz, qw, tx, ty, tz (cam_from_world; the quaternion unit-norm, rotating by the
// formula p + w t + v x t with t = 2 v x p, differentiated as written in all four components, as
// Ceres's EigenQuaternionManifold expects). intrinsics: fx, cx, cy, then the lens model's
// coefficients in Intrinsics::Coefficients() order (zero-padded to kMaxDistortionCoefficients), with
// fy = aspect * fx.
inline constexpr int kIntrinsicsParameters = 3 + kMaxDistortionCoefficients;

struct ReprojectionInput {
  const double* pose = nullptr;
  const double* point = nullptr;
  const double* intrinsics = nullptr;
  Eigen::Vector2d pixel = Eigen::Vector2d::Zero();
  double weight = 1.0;
  double aspect = 1.0;
  DistortionModel model = DistortionModel::kNone;
};

// residual = weight * (projection - pixel). Jacobians (row-major 2xN, any may be null) against the
// pose (2x7), the point (2x3) and the intrinsics (2 x kIntrinsicsParameters). False when the point is not in front of the
// camera (the residual is then still written, from the projection of its mirror image).
bool EvaluateReprojection(const ReprojectionInput& in, double* residual, double* d_pose, double* d_point,
                          double* d_intrinsics);

}  // namespace parasight::reconstruction
