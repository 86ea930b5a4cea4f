#include "parasight/tracking/lucas_kanade.h"

#include <algorithm>
#include <limits>

namespace parasight::tracking {
namespace {

// Samples an n x n grid of `image` whose top-left sample is at (x, y), bilinearly (eq. 83). Every
// sample shares the same fractional offset, so the four weights are computed once. A grid that
// crosses the image border is sampled with the border replicated (features are followed until their
// centre leaves the image); false when the grid's centre is outside the image.
bool SampleGrid(const cv::Mat& image, double x, double y, int n, float* out) {
  const double fx_floor = std::floor(x);
  const double fy_floor = std::floor(y);
  const int ix = static_cast<int>(fx_floor);
  const int iy = static_cast<int>(fy_floor);
  const auto ax = static_cast<float>(x - fx_floor);
  const auto ay = static_cast<float>(y - fy_floor);
  const float w00 = (1 - ax) * (1 - ay);
  const float w01 = ax * (1 - ay);
  const float w10 = (1 - ax) * ay;
  const float w11 = ax * ay;
  const std::size_t stride = image.step1();
  if (ix >= 0 && iy >= 0 && ix + n < image.cols && iy + n < image.rows) {
    const float* base = image.ptr<float>(iy) + ix;
    for (int r = 0; r < n; ++r) {
      const float* row0 = base + static_cast<std::size_t>(r) * stride;
      const float* row1 = row0 + stride;
      float* dst = out + static_cast<std::size_t>(r) * n;
      for (int c = 0; c < n; ++c) dst[c] = w00 * row0[c] + w01 * row0[c + 1] + w10 * row1[c] + w11 * row1[c + 1];
    }
    return true;
  }
  const double centre_x = x + 0.5 * (n - 1);
  const double centre_y = y + 0.5 * (n - 1);
  if (centre_x < 0 || centre_y < 0 || centre_x > image.cols - 1 || centre_y > image.rows - 1) return false;
  const int max_x = image.cols - 1;
  const int max_y = image.rows - 1;
  for (int r = 0; r < n; ++r) {
    const float* row0 = image.ptr<float>(std::clamp(iy + r, 0, max_y));
    const float* row1 = image.ptr<float>(std::clamp(iy + r + 1, 0, max_y));
    float* dst = out + static_cast<std::size_t>(r) * n;
    for (int c = 0; c < n; ++c) {
      const int c0 = std::clamp(ix + c, 0, max_x);
      const int c1 = std::clamp(ix + c + 1, 0, max_x);
      dst[c] = w00 * row0[c0] + w01 * row0[c1] + w10 * row1[c0] + w11 * row1[c1];
    }
  }
  return true;
}

// Central-difference gradients of the inner window of a (w+2)x(w+2) sample grid.
void Gradients(const float* padded, int window, float* values, float* gx, float* gy, StructureTensor* tensor) {
  const int n = window + 2;
  double sxx = 0, sxy = 0, syy = 0;
  for (int r = 0; r < window; ++r) {
    const float* up = padded + static_cast<std::size_t>(r) * n + 1;
    const float* mid = up + n;
    const float* down = mid + n;
    float* v = values + static_cast<std::size_t>(r) * window;
    float* dx = gx + static_cast<std::size_t>(r) * window;
    float* dy = gy + static_cast<std::size_t>(r) * window;
    for (int c = 0; c < window; ++c) {
      v[c] = mid[c];
      dx[c] = 0.5f * (mid[c + 1] - mid[c - 1]);
      dy[c] = 0.5f * (down[c] - up[c]);
    }
    float rxx = 0, rxy = 0, ryy = 0;
    for (int c = 0; c < window; ++c) {
      rxx += dx[c] * dx[c];
      rxy += dx[c] * dy[c];
      ryy += dy[c] * dy[c];
    }
    sxx += rxx;
    sxy += rxy;
    syy += ryy;
  }
  tensor->gxx = sxx;
  tensor->gxy = sxy;
  tensor->gyy = syy;
}

// Gain and bias that map the sampled window onto the template's mean and contrast: d = a J + b - T.
// The gain is kept within [0.5, 2]; a window with no contrast gets gain 1.
void BrightnessMatch(const PatchTemplate& patch, const float* sampled, std::size_t area, bool normalise,
                     float* gain, float* bias) {
  if (!normalise) {
    *gain = 1;
    *bias = 0;
    return;
  }
  // Eight independent float lanes: GCC vectorizes them without reassociating a single sum.
  constexpr int kLanes = 8;
  float lane_sum[kLanes] = {}, lane_sum2[kLanes] = {};
  std::size_t i = 0;
  for (; i + kLanes <= area; i += kLanes) {
    for (int k = 0; k < kLanes; ++k) {
      lane_sum[k] += sampled[i + k];
      lane_sum2[k] += sampled[i + k] * sampled[i + k];
    }
  }
  double sum = 0, sum2 = 0;
  for (int k = 0; k < kLanes; ++k) {
    sum += lane_sum[k];
    sum2 += lane_sum2[k];
  }
  for (; i < area; ++i) {
    sum += sampled[i];
    sum2 += static_cast<double>(sampled[i]) * sampled[i];
  }
  const double n = static_cast<double>(area);
  const double mean = sum / n;
  const double deviation = std::sqrt(std::max(sum2 / n - mean * mean, 0.0));
  double a = deviation > 1e-3 ? patch.deviation() / deviation : 1.0;
  a = std::clamp(a, 0.5, 2.0);
  *gain = static_cast<float>(a);
  *bias = static_cast<float>(patch.mean() - a * mean);
}

// e = sum grad F (a J + b - F) (eq. 79 with the brightness match) and E = sum (a J + b - F)^2.
void ErrorTerms(const float* sampled, const float* t, const float* gx, const float* gy, std::size_t area, float gain,
                float bias, double* ex, double* ey, double* residue) {
  constexpr int kLanes = 8;
  float lx[kLanes] = {}, ly[kLanes] = {}, lr[kLanes] = {};
  std::size_t i = 0;
  for (; i + kLanes <= area; i += kLanes) {
    for (int k = 0; k < kLanes; ++k) {
      const float d = gain * sampled[i + k] + bias - t[i + k];
      lx[k] += gx[i + k] * d;
      ly[k] += gy[i + k] * d;
      lr[k] += d * d;
    }
  }
  double sx = 0, sy = 0, sr = 0;
  for (int k = 0; k < kLanes; ++k) {
    sx += lx[k];
    sy += ly[k];
    sr += lr[k];
  }
  for (; i < area; ++i) {
    const float d = gain * sampled[i] + bias - t[i];
    sx += gx[i] * d;
    sy += gy[i] * d;
    sr += d * d;
  }
  *ex = sx;
  *ey = sy;
  *residue = sr;
}

}  // namespace

bool PatchTemplate::Extract(const cv::Mat& image, double x, double y, int window) {
  CV_Assert(image.type() == CV_32FC1 && window % 2 == 1);
  window_ = window;
  const int half = window / 2;
  const int n = window + 2;
  thread_local std::vector<float> padded;
  padded.resize(static_cast<std::size_t>(n) * n);
  if (!SampleGrid(image, x - half - 1, y - half - 1, n, padded.data())) return false;
  const auto area = static_cast<std::size_t>(window) * window;
  values_.resize(area);
  gx_.resize(area);
  gy_.resize(area);
  Gradients(padded.data(), window, values_.data(), gx_.data(), gy_.data(), &tensor_);
  min_eigenvalue_ = tensor_.MinEigenvalue();
  double sum = 0, sum2 = 0;
  for (float v : values_) {
    sum += v;
    sum2 += static_cast<double>(v) * v;
  }
  const double count = static_cast<double>(area);
  mean_ = static_cast<float>(sum / count);
  deviation_ = static_cast<float>(std::sqrt(std::max(sum2 / count - (sum / count) * (sum / count), 0.0)));
  return true;
}

bool TensorAt(const cv::Mat& image, double x, double y, int window, StructureTensor* tensor) {
  const int half = window / 2;
  const int n = window + 2;
  const auto area = static_cast<std::size_t>(window) * window;
  thread_local std::vector<float> padded, values, gx, gy;
  padded.resize(static_cast<std::size_t>(n) * n);
  values.resize(area);
  gx.resize(area);
  gy.resize(area);
  if (!SampleGrid(image, x - half - 1, y - half - 1, n, padded.data())) return false;
  Gradients(padded.data(), window, values.data(), gx.data(), gy.data(), tensor);
  return true;
}

double PatchResidue(const PatchTemplate& patch, const cv::Mat& image, double x, double y, bool normalise) {
  const int window = patch.window();
  const int half = window / 2;
  thread_local std::vector<float> sampled;
  sampled.resize(static_cast<std::size_t>(window) * window);
  if (!SampleGrid(image, x - half, y - half, window, sampled.data())) return -1;
  float gain = 1, bias = 0;
  BrightnessMatch(patch, sampled.data(), sampled.size(), normalise, &gain, &bias);
  double sum = 0;
  const float* t = patch.values();
  for (std::size_t i = 0; i < sampled.size(); ++i) {
    const double d = gain * sampled[i] + bias - t[i];
    sum += d * d;
  }
  return sum;
}

LucasKanadeResult TrackPatch(const PatchTemplate& patch, const cv::Mat& image, double x0, double y0,
                             const LucasKanadeOptions& options, const FlowPrior* prior) {
  LucasKanadeResult result;
  const int window = patch.window();
  const int half = window / 2;
  const std::size_t area = static_cast<std::size_t>(window) * window;
  thread_local std::vector<float> sampled;
  sampled.resize(area);
  const StructureTensor& g = patch.tensor();
  const double det = g.Determinant();
  // A flat or edge-only window has no unique translation: G is (nearly) singular.
  const bool solvable = det > 1e-9 * std::max(1.0, (g.gxx + g.gyy) * (g.gxx + g.gyy)) && patch.min_eigenvalue() > 1e-6;
  const float* t = patch.values();
  const float* gx = patch.gx();
  const float* gy = patch.gy();
  double x = x0;
  double y = y0;
  double confidence = 0;
  double last_residue = -1;
  bool converged = false;
  for (int iteration = 0; iteration < options.max_iterations; ++iteration) {
    if (!SampleGrid(image, x - half, y - half, window, sampled.data())) return result;
    float gain = 1, bias = 0;
    BrightnessMatch(patch, sampled.data(), area, options.normalise_brightness, &gain, &bias);
    double ex = 0, ey = 0, residue = 0;
    ErrorTerms(sampled.data(), t, gx, gy, area, gain, bias, &ex, &ey, &residue);
    double hx = x;
    double hy = y;
    double gamma = 0;
    if (solvable) {
      // eq. (81)-(82): the update solves G * delta = e.
      hx = x - (g.gyy * ex - g.gxy * ey) / det;
      hy = y - (g.gxx * ey - g.gxy * ex) / det;
      gamma = Confidence(patch.min_eigenvalue(), residue);
    }
    double nx = hx;
    double ny = hy;
    confidence = gamma;
    if (prior != nullptr) {
      // eq. (89): fuse with the coarser level's interpolated flow, weighted by confidence.
      const double a = (1 - prior->k) * gamma;
      const double b = prior->k * prior->confidence;
      confidence = a + b;
      if (confidence > 0) {
        nx = (a * hx + b * prior->x) / confidence;
        ny = (a * hy + b * prior->y) / confidence;
      } else {
        nx = x;
        ny = y;
      }
    } else if (!solvable) {
      return result;
    }
    const double step = std::hypot(nx - x, ny - y);
    x = nx;
    y = ny;
    last_residue = residue;
    result.iterations = iteration + 1;
    if (step < options.epsilon) {
      converged = true;
      break;
    }
  }
  // After convergence the last step moved less than epsilon, so the residue measured before it is
  // E at the answer to within that step; otherwise measure it where we stopped.
  const double residue = converged ? last_residue : PatchResidue(patch, image, x, y, options.normalise_brightness);
  if (residue < 0) return result;
  result.ok = true;
  result.x = x;
  result.y = y;
  result.residue = residue;
  result.confidence = prior != nullptr ? confidence : Confidence(patch.min_eigenvalue(), residue);
  return result;
}

std::optional<Eigen::Vector2d> BestIntegerOffset(const PatchTemplate& patch, const cv::Mat& image, double x, double y,
                                                 int radius, double* ssd) {
  const int window = patch.window();
  const int half = window / 2;
  const int side = window + 2 * radius;
  // Every candidate shares (x, y)'s fractional part, so one bilinear sampling of the whole search
  // region holds each candidate's window exactly; the gain and bias then come from running sums
  // and the SSD from one pass of products:
  //   sum (a s + b - t)^2 = a^2 S2 + 2ab S + n b^2 - 2a ST - 2b T + T2.
  thread_local std::vector<float> region;
  region.resize(static_cast<std::size_t>(side) * side);
  if (!SampleGrid(image, x - half - radius, y - half - radius, side, region.data()) ||
      std::floor(x - half - radius) < 0 || std::floor(y - half - radius) < 0 ||
      std::floor(x - half - radius) + side >= image.cols || std::floor(y - half - radius) + side >= image.rows) {
    // Near the border the region is clamped where single windows are not: sample each window.
    double best = std::numeric_limits<double>::infinity();
    std::optional<Eigen::Vector2d> where;
    for (int dy = -radius; dy <= radius; ++dy) {
      for (int dx = -radius; dx <= radius; ++dx) {
        const double e = PatchResidue(patch, image, x + dx, y + dy);
        if (e >= 0 && e < best) {
          best = e;
          where = Eigen::Vector2d(x + dx, y + dy);
        }
      }
    }
    if (ssd != nullptr) *ssd = best;
    return where;
  }
  const float* t = patch.values();
  const double n = static_cast<double>(window) * window;
  double sum_t = 0, sum_t2 = 0;
  for (int i = 0; i < window * window; ++i) {
    sum_t += t[i];
    sum_t2 += static_cast<double>(t[i]) * t[i];
  }
  double best = std::numeric_limits<double>::infinity();
  std::optional<Eigen::Vector2d> where;
  for (int oy = 0; oy <= 2 * radius; ++oy) {
    for (int ox = 0; ox <= 2 * radius; ++ox) {
      double sum_s = 0, sum_s2 = 0, sum_st = 0;
      for (int r = 0; r < window; ++r) {
        const float* row = region.data() + static_cast<std::size_t>(oy + r) * side + ox;
        const float* trow = t + static_cast<std::size_t>(r) * window;
        float ls = 0, ls2 = 0, lst = 0;
        for (int c = 0; c < window; ++c) {
          ls += row[c];
          ls2 += row[c] * row[c];
          lst += row[c] * trow[c];
        }
        sum_s += ls;
        sum_s2 += ls2;
        sum_st += lst;
      }
      // As BrightnessMatch: the gain maps the window's contrast onto the template's, within [0.5, 2].
      const double mean = sum_s / n;
      const double deviation = std::sqrt(std::max(sum_s2 / n - mean * mean, 0.0));
      const double a = std::clamp(deviation > 1e-3 ? patch.deviation() / deviation : 1.0, 0.5, 2.0);
      const double b = patch.mean() - a * mean;
      const double e = a * a * sum_s2 + 2 * a * b * sum_s + n * b * b - 2 * a * sum_st - 2 * b * sum_t + sum_t2;
      if (e < best) {
        best = e;
        where = Eigen::Vector2d(x + ox - radius, y + oy - radius);
      }
    }
  }
  // The expanded sum can round a hair below zero for a perfect match.
  if (ssd != nullptr) *ssd = std::max(best, 0.0);
  return where;
}

bool LucasKanadeOptions::IsValid(std::string* error) const {
  if (max_iterations >= 1 && epsilon > 0) return true;
  if (error) *error = "Lucas-Kanade: max_iterations must be at least 1 and epsilon positive (" + std::to_string(max_iterations) + ", " + std::to_string(epsilon) + ")";
  return false;
}

}  // namespace parasight::tracking
