#include "parasight/reconstruction/reprojection.h"

#include <Eigen/Geometry>

namespace parasight::reconstruction {
namespace {

Eigen::Matrix3d Cross(const Eigen::Vector3d& a) {
  Eigen::Matrix3d m;
  m << 0, -a.z(), a.y(), a.z(), 0, -a.x(), -a.y(), a.x(), 0;
  return m;
}

}  // namespace

bool EvaluateReprojection(const ReprojectionInput& in, double* residual, double* d_pose, double* d_point,
                          double* d_intrinsics) {
  const Eigen::Vector3d v(in.pose[0], in.pose[1], in.pose[2]);
  const double w = in.pose[3];
  const Eigen::Vector3d p(in.point[0], in.point[1], in.point[2]);
  // Rotation as Eigen's Quaternion * Vector3 computes it: r = p + w t + v x t, t = 2 v x p.
  const Eigen::Vector3d t = 2.0 * v.cross(p);
  const Eigen::Vector3d c = p + w * t + v.cross(t) + Eigen::Vector3d(in.pose[4], in.pose[5], in.pose[6]);
  const double* k = in.intrinsics;
  const double iz = 1.0 / c.z();
  const Eigen::Vector2d xy(c.x() * iz, c.y() * iz);
  // The lens model on the normalized point, with its coefficients taken from the parameter block.
  Intrinsics lens;
  lens.model = in.model;
  lens.SetCoefficients(k + 3);
  Eigen::Matrix2d d_distorted_xy;
  DistortionJacobian d_distorted_coefficients;
  const Eigen::Vector2d distorted = lens.Distort(xy, &d_distorted_xy, d_intrinsics ? &d_distorted_coefficients : nullptr);
  const double fx = k[0], fy = in.aspect * k[0];
  residual[0] = in.weight * (fx * distorted.x() + k[1] - in.pixel.x());
  residual[1] = in.weight * (fy * distorted.y() + k[2] - in.pixel.y());
  if (d_intrinsics) {
    Eigen::Map<Eigen::Matrix<double, 2, kIntrinsicsParameters, Eigen::RowMajor>> J(d_intrinsics);
    J.col(0) << distorted.x(), in.aspect * distorted.y();
    J.col(1) << 1, 0;
    J.col(2) << 0, 1;
    J.rightCols<kMaxDistortionCoefficients>() = Eigen::Vector2d(fx, fy).asDiagonal() * d_distorted_coefficients;
    J *= in.weight;
  }
  if (d_pose || d_point) {
    // d(u, v) / d(x, y), then d(x, y) / dc.
    const Eigen::Matrix2d d_uv_xy = Eigen::Vector2d(fx, fy).asDiagonal() * d_distorted_xy;
    Eigen::Matrix<double, 2, 3> d_xy_c;
    d_xy_c << iz, 0, -xy.x() * iz, 0, iz, -xy.y() * iz;
    const Eigen::Matrix<double, 2, 3> d_uv_c = in.weight * d_uv_xy * d_xy_c;
    if (d_pose) {
      Eigen::Map<Eigen::Matrix<double, 2, 7, Eigen::RowMajor>> J(d_pose);
      // dr/dv = w dt/dv - [t]x + [v]x dt/dv with dt/dv = -2 [p]x; dr/dw = t; dc/dtranslation = I.
      const Eigen::Matrix3d dt_dv = -2.0 * Cross(p);
      const Eigen::Matrix3d dr_dv = w * dt_dv - Cross(t) + Cross(v) * dt_dv;
      J.leftCols<3>() = d_uv_c * dr_dv;
      J.col(3) = d_uv_c * t;
      J.rightCols<3>() = d_uv_c;
    }
    if (d_point) {
      // dr/dp = R for the unit quaternion, from the same formula: I + w dt/dp + [v]x dt/dp, dt/dp = 2 [v]x.
      const Eigen::Matrix3d dt_dp = 2.0 * Cross(v);
      const Eigen::Matrix3d dr_dp = Eigen::Matrix3d::Identity() + w * dt_dp + Cross(v) * dt_dp;
      Eigen::Map<Eigen::Matrix<double, 2, 3, Eigen::RowMajor>> J(d_point);
      J = d_uv_c * dr_dp;
    }
  }
  return c.z() > 0;
}

}  // namespace parasight::reconstruction
