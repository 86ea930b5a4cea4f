#include "parasight/reconstruction/rotation_only.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

namespace parasight::reconstruction {
namespace {

// Pixel errors at `focal_px` of unit rays p turned by r against unit rays q.
void PixelErrors(const Eigen::Matrix3d& r, const std::vector<Eigen::Vector3d>& p, const std::vector<Eigen::Vector3d>& q, double focal_px,
                 std::vector<double>* error) {
  error->resize(p.size());
  for (std::size_t i = 0; i < p.size(); ++i) {
    const Eigen::Vector3d turned = r * p[i];
    (*error)[i] = turned.z() > 0 && q[i].z() > 0 ? focal_px * (turned.head<2>() / turned.z() - q[i].head<2>() / q[i].z()).norm() : 1e6;
  }
}

std::vector<Eigen::Vector3d> Normalized(const std::vector<Eigen::Vector3d>& rays, std::size_t n) {
  std::vector<Eigen::Vector3d> unit(n);
  for (std::size_t i = 0; i < n; ++i) unit[i] = rays[i].normalized();
  return unit;
}

}  // namespace

Eigen::Matrix3d RotationTakingRays(const std::vector<Eigen::Vector3d>& p, const std::vector<Eigen::Vector3d>& q,
                                   const std::vector<double>& weight) {
  Eigen::Matrix3d h = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < p.size(); ++i) h += weight[i] * q[i] * p[i].transpose();
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  d(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
  return svd.matrixU() * d * svd.matrixV().transpose();
}

TurnFit FitTurnRobustly(const std::vector<Eigen::Vector3d>& first, const std::vector<Eigen::Vector3d>& second, double focal_px,
                        int rounds, double min_clip_px) {
  TurnFit fit;
  const std::size_t n = std::min(first.size(), second.size());
  if (n == 0) return fit;
  const std::vector<Eigen::Vector3d> p = Normalized(first, n), q = Normalized(second, n);
  std::vector<double> weight(n, 1.0);
  for (int round = 0; round < rounds; ++round) {
    fit.second_from_first = RotationTakingRays(p, q, weight);
    PixelErrors(fit.second_from_first, p, q, focal_px, &fit.error_px);
    std::vector<double> sorted = fit.error_px;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(n / 2), sorted.end());
    fit.clip_px = std::max(min_clip_px, 2.5 * sorted[n / 2]);
    for (std::size_t i = 0; i < n; ++i) weight[i] = fit.error_px[i] < fit.clip_px ? 1.0 : fit.clip_px / fit.error_px[i];
  }
  return fit;
}

RotationOnlySummary EstimateRotationOnly(const std::vector<Eigen::Vector3d>& first, const std::vector<Eigen::Vector3d>& second,
                                         double focal_px, const RotationOnlyOptions& options) {
  RotationOnlySummary summary;
  const std::size_t n = std::min(first.size(), second.size());
  summary.shared = static_cast<int>(n);
  if (!options.IsValid() || !(focal_px > 0) || static_cast<int>(n) < options.min_inliers) return summary;
  TurnFit fit = FitTurnRobustly(first, second, focal_px, options.rounds, options.inlier_px);
  Eigen::Matrix3d& r = fit.second_from_first;
  std::vector<double>& error = fit.error_px;
  // The last fit on the inliers alone.
  std::vector<double> weight(n);
  for (std::size_t i = 0; i < n; ++i) weight[i] = error[i] <= options.inlier_px ? 1.0 : 0.0;
  if (std::count(weight.begin(), weight.end(), 1.0) >= 2) {
    const std::vector<Eigen::Vector3d> p = Normalized(first, n), q = Normalized(second, n);
    r = RotationTakingRays(p, q, weight);
    PixelErrors(r, p, q, focal_px, &error);
  }
  double squared = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (error[i] > options.inlier_px) continue;
    ++summary.inliers;
    squared += error[i] * error[i];
  }
  summary.rms_px = summary.inliers > 0 ? std::sqrt(squared / summary.inliers) : 0.0;
  summary.second_from_first = r;
  summary.found = summary.inliers >= options.min_inliers && summary.inliers >= options.min_inlier_share * static_cast<double>(n);
  return summary;
}

}  // namespace parasight::reconstruction
