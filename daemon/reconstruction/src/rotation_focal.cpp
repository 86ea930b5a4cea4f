#include "parasight/reconstruction/rotation_focal.h"
#include "parasight/reconstruction/rotation_only.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include <Eigen/Dense>

namespace parasight::reconstruction {
namespace {

// The tracks two frames share, as pixel offsets from the principal point.
struct FramePair {
  std::vector<Eigen::Vector2d> first, second;
};

// Sum of squared (clipped) pixel misfits of the best rotation between the pair's rays at focal
// length `f`, and their count.
void PairMisfit(const FramePair& pair, double f, double* sum_sq, int* count) {
  const std::size_t n = pair.first.size();
  std::vector<Eigen::Vector3d> p(n), q(n);
  for (std::size_t i = 0; i < n; ++i) {
    p[i] = Eigen::Vector3d(pair.first[i].x() / f, pair.first[i].y() / f, 1.0);
    q[i] = Eigen::Vector3d(pair.second[i].x() / f, pair.second[i].y() / f, 1.0);
  }
  const TurnFit fit = FitTurnRobustly(p, q, f, 5, 1.0);
  for (const double e : fit.error_px) *sum_sq += std::min(e, fit.clip_px) * std::min(e, fit.clip_px);
  *count += static_cast<int>(n);
}

double Misfit(const std::vector<FramePair>& pairs, double f) {
  double sum_sq = 0;
  int count = 0;
  for (const FramePair& pair : pairs) PairMisfit(pair, f, &sum_sq, &count);
  return count > 0 ? std::sqrt(sum_sq / count) : 0.0;
}

}  // namespace

std::string RotationFocalSummary::Describe() const {
  char text[200];
  std::snprintf(text, sizeof(text), "%s: %.1f px (rotation misfit %.2f px over %d frame pairs; %.2f at /1.5, %.2f at x1.5)",
                found ? "focal length from the rotation" : "no focal length from the rotation", focal_px, misfit_px, pairs,
                misfit_below, misfit_above);
  return text;
}

RotationFocalSummary EstimateFocalFromRotation(const MeasurementBlock& pixels, double cx, double cy, double guess,
                                               const RotationFocalOptions& options) {
  RotationFocalSummary summary;
  if (!(guess > 0) || pixels.frames() < 2) return summary;
  const Eigen::Vector2d centre(cx, cy);
  std::vector<FramePair> pairs;
  auto add_pair = [&](int a, int b) {
    FramePair pair;
    for (int c = 0; c < pixels.points(); ++c) {
      if (!(pixels.confidence(a, c) > 0) || !(pixels.confidence(b, c) > 0)) continue;
      pair.first.emplace_back(Eigen::Vector2d(pixels.u(a, c), pixels.v(a, c)) - centre);
      pair.second.emplace_back(Eigen::Vector2d(pixels.u(b, c), pixels.v(b, c)) - centre);
    }
    if (static_cast<int>(pair.first.size()) >= options.min_shared_tracks) pairs.push_back(std::move(pair));
  };
  const int frames = pixels.frames(), gap = std::max(1, options.pair_gap);
  for (int k = gap; k < frames; ++k) add_pair(0, k);
  for (int k = 1; k + gap < frames; ++k) add_pair(k, k + gap);
  summary.pairs = static_cast<int>(pairs.size());
  if (pairs.empty()) return summary;

  const int n = std::max(3, options.candidates);
  const double lo = std::log(guess * options.min_factor), hi = std::log(guess * options.max_factor);
  std::vector<double> focal(static_cast<std::size_t>(n)), misfit(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    focal[static_cast<std::size_t>(i)] = std::exp(lo + (hi - lo) * i / (n - 1));
    misfit[static_cast<std::size_t>(i)] = Misfit(pairs, focal[static_cast<std::size_t>(i)]);
  }
  const auto best = static_cast<std::size_t>(std::min_element(misfit.begin(), misfit.end()) - misfit.begin());
  // Golden-section search between the best candidate's neighbours (in log focal length).
  double a = std::log(focal[best > 0 ? best - 1 : best]), b = std::log(focal[std::min(best + 1, focal.size() - 1)]);
  const double ratio = 0.5 * (std::sqrt(5.0) - 1.0);
  double x1 = b - ratio * (b - a), x2 = a + ratio * (b - a);
  double f1 = Misfit(pairs, std::exp(x1)), f2 = Misfit(pairs, std::exp(x2));
  for (int i = 0; i < 20; ++i) {
    if (f1 < f2) {
      b = x2, x2 = x1, f2 = f1;
      x1 = b - ratio * (b - a);
      f1 = Misfit(pairs, std::exp(x1));
    } else {
      a = x1, x1 = x2, f1 = f2;
      x2 = a + ratio * (b - a);
      f2 = Misfit(pairs, std::exp(x2));
    }
  }
  summary.focal_px = std::exp(0.5 * (a + b));
  summary.misfit_px = Misfit(pairs, summary.focal_px);
  summary.misfit_below = Misfit(pairs, summary.focal_px / 1.5);
  summary.misfit_above = Misfit(pairs, summary.focal_px * 1.5);
  const bool inside = summary.focal_px > guess * options.min_factor * 1.5 && summary.focal_px < guess * options.max_factor / 1.5;
  summary.found = inside && summary.misfit_px <= options.max_misfit_px &&
                  summary.misfit_below >= options.sharpness * summary.misfit_px &&
                  summary.misfit_above >= options.sharpness * summary.misfit_px;
  return summary;
}

bool RotationFocalOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "rotation_focal: " + why;
    return false;
  };
  if (!(min_factor > 0 && min_factor < max_factor) || candidates < 2) {
    return fail("the range must be 0 < min_factor < max_factor with at least 2 candidates");
  }
  if (min_shared_tracks < 3 || pair_gap < 1) return fail("min_shared_tracks must be at least 3 and pair_gap at least 1");
  if (!(sharpness > 1) || !(max_misfit_px > 0)) return fail("sharpness must be above 1 and max_misfit_px positive");
  return true;
}

}  // namespace parasight::reconstruction
