#include "parasight/reconstruction/similarity.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

#include "statistics.h"

namespace parasight::reconstruction {
namespace {

using detail::Median;

// One weighted Umeyama solve; false when degenerate.
bool Umeyama(const std::vector<Eigen::Vector3d>& from, const std::vector<Eigen::Vector3d>& to,
             const std::vector<double>& w, Similarity* out) {
  double total = 0;
  Eigen::Vector3d mean_from = Eigen::Vector3d::Zero(), mean_to = Eigen::Vector3d::Zero();
  int weighted = 0;
  for (std::size_t i = 0; i < from.size(); ++i) {
    total += w[i];
    mean_from += w[i] * from[i];
    mean_to += w[i] * to[i];
    weighted += w[i] > 0;
  }
  if (weighted < 3 || total <= 0) return false;
  mean_from /= total;
  mean_to /= total;
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  double variance_from = 0;
  for (std::size_t i = 0; i < from.size(); ++i) {
    const Eigen::Vector3d a = from[i] - mean_from, b = to[i] - mean_to;
    covariance += w[i] * b * a.transpose();
    variance_from += w[i] * a.squaredNorm();
  }
  covariance /= total;
  variance_from /= total;
  if (variance_from <= 0) return false;
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(covariance, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Eigen::Vector3d singular = svd.singularValues();
  // Collinear (or coincident) points leave the rotation about their line undetermined.
  if (singular(1) <= 1e-12 * std::max(singular(0), 1e-300)) return false;
  Eigen::Vector3d signs(1, 1, 1);
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) signs(2) = -1;  // no reflections
  out->rotation = svd.matrixU() * signs.asDiagonal() * svd.matrixV().transpose();
  out->scale = singular.dot(signs) / variance_from;
  out->translation = mean_to - out->scale * (out->rotation * mean_from);
  return out->scale > 0 && std::isfinite(out->scale);
}

}  // namespace

Similarity Similarity::Inverse() const {
  Similarity inverse;
  inverse.scale = 1.0 / scale;
  inverse.rotation = rotation.transpose();
  inverse.translation = -(inverse.scale * (inverse.rotation * translation));
  return inverse;
}

Expected<Similarity> AlignSimilarity(const std::vector<Eigen::Vector3d>& from, const std::vector<Eigen::Vector3d>& to,
                                     const std::vector<double>& weights, const SimilarityOptions& options,
                                     SimilaritySummary* summary) {
  if (from.size() != to.size() || (!weights.empty() && weights.size() != from.size())) {
    return InvalidArgument("similarity: point sets and weights differ in size");
  }
  if (std::string why; !options.IsValid(&why)) return InvalidArgument("similarity: " + why);
  std::vector<double> base(from.size(), 1.0);
  for (std::size_t i = 0; i < weights.size(); ++i) {
    if (!(weights[i] >= 0) || !std::isfinite(weights[i])) return InvalidArgument("similarity: weights must be finite and >= 0");
    base[i] = weights[i];
  }
  Similarity transform;
  std::vector<double> w = base;
  // Huber weights do not bound a point's leverage: one a thousand times farther out than the rest
  // (a track nearly parallel to its rays, placed at a huge depth) still outweighs them all in the
  // scale (its weight falls as 1 / residual, its pull grows as its distance squared), and the
  // least-squares start collapses the scale towards zero. A robust fit leaves out points far from
  // the others, in either set, measured from the coordinate-wise median.
  if (options.huber > 0) {
    auto far_out = [&](const std::vector<Eigen::Vector3d>& points) {
      std::vector<bool> out(points.size(), false);
      std::vector<double> coordinate(points.size());
      Eigen::Vector3d median;
      for (int k = 0; k < 3; ++k) {
        for (std::size_t i = 0; i < points.size(); ++i) coordinate[i] = points[i](k);
        median(k) = Median(coordinate);
      }
      std::vector<double> distance(points.size());
      for (std::size_t i = 0; i < points.size(); ++i) distance[i] = (points[i] - median).norm();
      const double typical = Median(distance);
      for (std::size_t i = 0; i < points.size(); ++i) out[i] = distance[i] > options.far_out_factor * typical;
      return out;
    };
    const std::vector<bool> far_from = far_out(from), far_to = far_out(to);
    std::vector<double> kept = base;
    for (std::size_t i = 0; i < from.size(); ++i) {
      if (far_from[i] || far_to[i]) kept[i] = 0;
    }
    // Unless that leaves too few to fit.
    if (std::count_if(kept.begin(), kept.end(), [](double v) { return v > 0; }) >= 3) base = kept;
    w = base;
  }
  if (!Umeyama(from, to, w, &transform)) {
    return Status(StatusCode::kNumerical, "similarity: fewer than three weighted points, or all on one line");
  }
  std::vector<double> residuals(from.size());
  auto measure = [&] {
    for (std::size_t i = 0; i < from.size(); ++i) residuals[i] = (transform(from[i]) - to[i]).norm();
  };
  measure();
  int iterations = 1;
  if (options.huber > 0) {
    for (; iterations < options.max_iterations; ++iterations) {
      std::vector<double> weighted;
      for (std::size_t i = 0; i < from.size(); ++i) {
        if (base[i] > 0) weighted.push_back(residuals[i]);
      }
      const double threshold = options.relative_huber ? options.huber * std::max(Median(weighted), 1e-12) : options.huber;
      for (std::size_t i = 0; i < from.size(); ++i) {
        w[i] = base[i] * (residuals[i] <= threshold ? 1.0 : threshold / residuals[i]);
      }
      Similarity next;
      if (!Umeyama(from, to, w, &next)) break;
      const double change = (next.rotation - transform.rotation).norm() + std::abs(std::log(next.scale / transform.scale)) +
                            (next.translation - transform.translation).norm() / std::max(1e-12, transform.translation.norm() + 1);
      transform = next;
      measure();
      if (change < 1e-12) break;
    }
  }
  if (summary != nullptr) {
    double sum = 0, total = 0;
    std::vector<double> used;
    for (std::size_t i = 0; i < from.size(); ++i) {
      sum += w[i] * residuals[i] * residuals[i];
      total += w[i];
      if (base[i] > 0) used.push_back(residuals[i]);
    }
    summary->points = static_cast<int>(used.size());
    summary->iterations = iterations;
    summary->rms = total > 0 ? std::sqrt(sum / total) : 0;
    summary->median_residual = Median(used);
  }
  return transform;
}

bool SimilarityOptions::IsValid(std::string* error) const {
  if (huber >= 0 && max_iterations >= 1 && far_out_factor > 0) return true;
  if (error) *error = "huber must be >= 0 (0: least squares), max_iterations at least 1, far_out_factor positive";
  return false;
}

}  // namespace parasight::reconstruction
