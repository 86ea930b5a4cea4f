#include "parasight/reconstruction/rotation_only.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

namespace parasight::reconstruction {
namespace {

// The weighted least-squares rotation taking unit rays p onto q (Kabsch).
Eigen::Matrix3d Kabsch(const std::vector<Eigen::Vector3d>& p, const std::vector<Eigen::Vector3d>& q, const std::vector<double>& weight) {
  Eigen::Matrix3d h = Eigen::Matrix3d::Zero();
  for (std::size_t i = 0; i < p.size(); ++i) h += weight[i] * q[i] * p[i].transpose();
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(h, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  d(2, 2) = (svd.matrixU() * svd.matrixV().transpose()).determinant() < 0 ? -1.0 : 1.0;
  return svd.matrixU() * d * svd.matrixV().transpose();
}

}  // namespace

RotationOnlySummary EstimateRotationOnly(const std::vector<Eigen::Vector3d>& first, const std::vector<Eigen::Vector3d>& second,
                                         double focal_px, const RotationOnlyOptions& options) {
  RotationOnlySummary summary;
  const std::size_t n = std::min(first.size(), second.size());
  summary.shared = static_cast<int>(n);
  if (!options.IsValid() || !(focal_px > 0) || static_cast<int>(n) < options.min_inliers) return summary;
  std::vector<Eigen::Vector3d> p(n), q(n);
  for (std::size_t i = 0; i < n; ++i) {
    p[i] = first[i].normalized();
    q[i] = second[i].normalized();
  }
  std::vector<double> weight(n, 1.0), error(n, 0.0);
  Eigen::Matrix3d r = Eigen::Matrix3d::Identity();
  auto errors = [&] {
    for (std::size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d turned = r * p[i];
      error[i] = turned.z() > 0 && q[i].z() > 0 ? focal_px * (turned.head<2>() / turned.z() - q[i].head<2>() / q[i].z()).norm() : 1e9;
    }
  };
  // Iteratively reweighted: a slipped track or a moving object counts as a clipped error.
  for (int round = 0; round < options.rounds; ++round) {
    r = Kabsch(p, q, weight);
    errors();
    std::vector<double> sorted = error;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(n / 2), sorted.end());
    const double clip = std::max(options.inlier_px, 2.5 * sorted[n / 2]);
    for (std::size_t i = 0; i < n; ++i) weight[i] = error[i] < clip ? 1.0 : clip / error[i];
  }
  // The last fit on the inliers alone.
  for (std::size_t i = 0; i < n; ++i) weight[i] = error[i] <= options.inlier_px ? 1.0 : 0.0;
  if (std::count(weight.begin(), weight.end(), 1.0) >= 2) {
    r = Kabsch(p, q, weight);
    errors();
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
