#include "parasight/tracking/affine_alignment.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/LU>
#include <Eigen/SVD>

namespace parasight::tracking {
namespace {

// Bilinear samples of `image` at centre + a * u over the window grid, the border replicated; false
// when the centre is outside the image or the warp is not finite.
bool SampleWarped(const cv::Mat& image, const AffineWarp& warp, int window, float* out) {
  const double cx = warp.centre.x();
  const double cy = warp.centre.y();
  if (!(cx >= 0 && cy >= 0 && cx <= image.cols - 1 && cy <= image.rows - 1) || !warp.a.allFinite()) return false;
  const int half = window / 2;
  const double a11 = warp.a(0, 0), a12 = warp.a(0, 1), a21 = warp.a(1, 0), a22 = warp.a(1, 1);
  // The window's extent in the image: every sample inside [0, cols - 2] x [0, rows - 2] needs no
  // clamping (the common case, and the one worth making fast). The samples are stepped in float,
  // whose rounding can carry one that the double bound puts just inside onto the last row or column
  // (and its bilinear neighbour past the end of the image): the far bound keeps a pixel's margin.
  const double reach_x = half * (std::abs(a11) + std::abs(a12));
  const double reach_y = half * (std::abs(a21) + std::abs(a22));
  const bool inside = cx - reach_x >= 0 && cy - reach_y >= 0 && cx + reach_x <= image.cols - 2 && cy + reach_y <= image.rows - 2;
  const std::size_t stride = image.step1();
  const float* base = image.ptr<float>(0);
  const int max_x = image.cols - 1;
  const int max_y = image.rows - 1;
  for (int r = 0; r < window; ++r) {
    const double v = r - half;
    auto x = static_cast<float>(cx - half * a11 + v * a12);
    auto y = static_cast<float>(cy - half * a21 + v * a22);
    const auto step_x = static_cast<float>(a11);
    const auto step_y = static_cast<float>(a21);
    float* dst = out + static_cast<std::size_t>(r) * window;
    if (inside) {
      for (int c = 0; c < window; ++c, x += step_x, y += step_y) {
        const int ix = static_cast<int>(x);  // x, y >= 0 here: truncation is the floor
        const int iy = static_cast<int>(y);
        const float ax = x - static_cast<float>(ix);
        const float ay = y - static_cast<float>(iy);
        const float* row0 = base + static_cast<std::size_t>(iy) * stride + ix;
        const float* row1 = row0 + stride;
        dst[c] = (1 - ay) * ((1 - ax) * row0[0] + ax * row0[1]) + ay * ((1 - ax) * row1[0] + ax * row1[1]);
      }
      continue;
    }
    for (int c = 0; c < window; ++c, x += step_x, y += step_y) {
      const float fx = std::floor(x);
      const float fy = std::floor(y);
      const float ax = x - fx;
      const float ay = y - fy;
      const int x0 = std::clamp(static_cast<int>(fx), 0, max_x);
      const int x1 = std::clamp(static_cast<int>(fx) + 1, 0, max_x);
      const float* row0 = image.ptr<float>(std::clamp(static_cast<int>(fy), 0, max_y));
      const float* row1 = image.ptr<float>(std::clamp(static_cast<int>(fy) + 1, 0, max_y));
      dst[c] = (1 - ay) * ((1 - ax) * row0[x0] + ax * row0[x1]) + ay * ((1 - ax) * row1[x0] + ax * row1[x1]);
    }
  }
  return true;
}

}  // namespace

bool StretchWithin(const Eigen::Matrix2d& a, double max_distortion) {
  const Eigen::Vector2d stretch = Eigen::JacobiSVD<Eigen::Matrix2d>(a).singularValues();
  return stretch(0) <= max_distortion && stretch(1) >= 1 / max_distortion;
}

bool ReferenceWindow::Extract(const cv::Mat& image, double x, double y, int window) {
  if (!patch_.Extract(image, x, y, window)) return false;
  const int half = window / 2;
  const auto area = static_cast<Eigen::Index>(window) * window;
  steepest_.resize(area, 6);
  for (int r = 0; r < window; ++r) {
    for (int c = 0; c < window; ++c) {
      const Eigen::Index i = static_cast<Eigen::Index>(r) * window + c;
      const float gx = patch_.gx()[i];
      const float gy = patch_.gy()[i];
      const auto u = static_cast<float>(c - half);
      const auto v = static_cast<float>(r - half);
      steepest_.row(i) << gx * u, gx * v, gy * u, gy * v, gx, gy;
    }
  }
  const Eigen::Matrix<double, 6, 6> h = (steepest_.transpose() * steepest_).cast<double>();
  hessian_.compute(h);
  // A flat or single-edge window leaves some affine direction unconstrained.
  return hessian_.info() == Eigen::Success && hessian_.isPositive() && patch_.min_eigenvalue() > 1e-6 &&
         hessian_.vectorD().minCoeff() > 1e-9 * h.diagonal().maxCoeff();
}

AffineAlignmentResult ReferenceWindow::Align(const cv::Mat& image, const AffineWarp& start,
                                             const AffineAlignmentOptions& options) const {
  AffineAlignmentResult result;
  const int window = patch_.window();
  if (window == 0) return result;
  const int half = window / 2;
  const auto area = static_cast<std::size_t>(window) * window;
  thread_local std::vector<float> sampled, error;
  sampled.resize(area);
  error.resize(area);
  const float* t = patch_.values();
  AffineWarp warp = start;
  double residue = 0;
  bool converged = false;
  for (int iteration = 0; iteration < options.max_iterations; ++iteration) {
    if (!SampleWarped(image, warp, window, sampled.data())) return result;
    float gain = 1, bias = 0;
    if (options.normalise_brightness) {
      double sum = 0, sum2 = 0;
      for (float s : sampled) {
        sum += s;
        sum2 += static_cast<double>(s) * s;
      }
      const double mean = sum / static_cast<double>(area);
      const double deviation = std::sqrt(std::max(sum2 / static_cast<double>(area) - mean * mean, 0.0));
      const double a = std::clamp(deviation > 1e-3 ? patch_.deviation() / deviation : 1.0, 0.5, 2.0);
      gain = static_cast<float>(a);
      bias = static_cast<float>(patch_.mean() - a * mean);
    }
    residue = 0;
    for (std::size_t i = 0; i < area; ++i) {
      error[i] = gain * sampled[i] + bias - t[i];
      residue += static_cast<double>(error[i]) * error[i];
    }
    const Eigen::Map<const Eigen::VectorXf> e(error.data(), static_cast<Eigen::Index>(area));
    const Eigen::Matrix<double, 6, 1> b = (steepest_.transpose() * e).cast<double>();
    const Eigen::Matrix<double, 6, 1> dp = hessian_.solve(b);
    // Inverse composition: W(u) <- W(M^-1 (u - delta)), the increment's warp being u -> M u + delta.
    Eigen::Matrix2d m;
    m << 1 + dp(0), dp(1), dp(2), 1 + dp(3);
    if (std::abs(m.determinant()) < 1e-6) return result;
    const Eigen::Matrix2d m_inverse = m.inverse();
    AffineWarp next;
    next.a = warp.a * m_inverse;
    next.centre = warp.centre - next.a * Eigen::Vector2d(dp(4), dp(5));
    double largest_move = 0;
    for (const double u : {-half, half}) {
      for (const double v : {-half, half}) {
        const Eigen::Vector2d corner(u, v);
        largest_move = std::max(largest_move, ((next.a - warp.a) * corner + (next.centre - warp.centre)).norm());
      }
    }
    warp = next;
    result.iterations = iteration + 1;
    if (largest_move < options.epsilon) {
      converged = true;
      break;
    }
  }
  if (!converged) return result;
  // The residue was measured one (sub-epsilon) step before the answer.
  result.ok = true;
  result.warp = warp;
  result.residue = residue;
  return result;
}

bool AffineAlignmentOptions::IsValid(std::string* error) const {
  if (max_iterations >= 1 && epsilon > 0) return true;
  if (error) *error = "affine alignment: max_iterations must be at least 1 and epsilon positive (" + std::to_string(max_iterations) + ", " + std::to_string(epsilon) + ")";
  return false;
}

}  // namespace parasight::tracking
