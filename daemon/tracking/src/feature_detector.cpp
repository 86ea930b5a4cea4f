#include "parasight/tracking/feature_detector.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include <opencv2/imgproc.hpp>

namespace parasight::tracking {
namespace {

// Occupancy on a grid of cells min_distance wide: a candidate checks the 3x3 cells around it.
class OccupancyGrid {
 public:
  OccupancyGrid(int width, int height, double cell) : cell_(std::max(cell, 1.0)) {
    nx_ = static_cast<int>(width / cell_) + 1;
    ny_ = static_cast<int>(height / cell_) + 1;
    cells_.resize(static_cast<std::size_t>(nx_) * ny_);
  }
  bool Free(double x, double y, double distance) const {
    const int cx = static_cast<int>(x / cell_);
    const int cy = static_cast<int>(y / cell_);
    const double d2 = distance * distance;
    for (int j = std::max(cy - 1, 0); j <= std::min(cy + 1, ny_ - 1); ++j) {
      for (int i = std::max(cx - 1, 0); i <= std::min(cx + 1, nx_ - 1); ++i) {
        for (const Eigen::Vector2f& p : cells_[static_cast<std::size_t>(j) * nx_ + i]) {
          const double dx = p.x() - x;
          const double dy = p.y() - y;
          if (dx * dx + dy * dy < d2) return false;
        }
      }
    }
    return true;
  }
  void Add(double x, double y) {
    const int cx = std::clamp(static_cast<int>(x / cell_), 0, nx_ - 1);
    const int cy = std::clamp(static_cast<int>(y / cell_), 0, ny_ - 1);
    cells_[static_cast<std::size_t>(cy) * nx_ + cx].emplace_back(static_cast<float>(x), static_cast<float>(y));
  }

 private:
  double cell_;
  int nx_ = 0, ny_ = 0;
  std::vector<std::vector<Eigen::Vector2f>> cells_;
};

// A candidate's weight for `frames` until it leaves the image: the expected frames it stays
// (losses inside the image at options.loss_hazard per frame) relative to a feature that stays at
// least lifetime_horizon frames.
double ExpectedTimeInView(double frames, const FeatureDetectorOptions& options) {
  const double horizon = options.lifetime_horizon;
  const double t = std::min(frames, horizon);
  const double h = options.loss_hazard;
  if (h * horizon < 1e-6) return t / horizon;
  return std::expm1(-h * t) / std::expm1(-h * horizon);
}

}  // namespace

std::vector<DetectedFeature> DetectFeatures(const cv::Mat& grey, const std::vector<Eigen::Vector2d>& occupied,
                                            int max_count, const FeatureDetectorOptions& options,
                                            const std::vector<FeatureMotion>& motion) {
  CV_Assert(grey.type() == CV_8UC1 && options.window % 2 == 1);
  std::vector<DetectedFeature> out;
  if (max_count <= 0) return out;
  // lambda_min of the window-averaged structure tensor at every pixel (3x3 Sobel gradients).
  cv::Mat eigen;
  cv::cornerMinEigenVal(grey, eigen, options.score_window > 0 ? options.score_window : options.window, 3,
                        cv::BORDER_REPLICATE);
  double best = 0;
  cv::minMaxLoc(eigen, nullptr, &best);
  // cornerMinEigenVal scales 8-bit Sobel derivatives by 1 / (4 * window * 255) and sums their
  // products over the window, so a gradient of g grey levels per pixel (Sobel: 8 g) in every pixel
  // of it gives lambda_min = 4 g^2 / 255^2, whatever the window's size.
  const double floor = 4.0 * options.min_gradient * options.min_gradient / (255.0 * 255.0);
  if (best <= 0 || best < floor) return out;
  const double threshold = std::max(options.relative_threshold * best, floor);
  // Local maxima only: a window beats its 3x3 neighbours (ties keep the first).
  cv::Mat dilated;
  cv::dilate(eigen, dilated, cv::Mat());
  const int margin = options.border;
  struct Candidate {
    float value;
    int x, y;
  };
  std::vector<Candidate> candidates;
  for (int y = margin; y < grey.rows - margin; ++y) {
    const float* e = eigen.ptr<float>(y);
    const float* d = dilated.ptr<float>(y);
    for (int x = margin; x < grey.cols - margin; ++x) {
      if (e[x] >= threshold && e[x] >= d[x]) candidates.push_back({e[x], x, y});
    }
  }
  if (options.lifetime_horizon > 0 && motion.size() >= 3) {
    // The local motion on a grid of 16 px cells: the mean of the nearest live features' motion
    // (inverse-distance weighted over the 4 nearest), then each candidate's frames until it
    // leaves the image at that velocity.
    const int step = 16;
    const int gx = grey.cols / step + 1, gy = grey.rows / step + 1;
    std::vector<double> weight(static_cast<std::size_t>(gx) * gy, 1.0);
    for (int j = 0; j < gy; ++j) {
      for (int i = 0; i < gx; ++i) {
        const Eigen::Vector2d c((i + 0.5) * step, (j + 0.5) * step);
        std::array<std::pair<double, std::size_t>, 4> nearest;
        nearest.fill({std::numeric_limits<double>::infinity(), 0});
        for (std::size_t k = 0; k < motion.size(); ++k) {
          const double d2 = (motion[k].position - c).squaredNorm();
          if (d2 < nearest.back().first) {
            nearest.back() = {d2, k};
            std::sort(nearest.begin(), nearest.end());
          }
        }
        Eigen::Vector2d v = Eigen::Vector2d::Zero();
        double total = 0;
        for (const auto& [d2, k] : nearest) {
          if (!std::isfinite(d2)) continue;
          const double w = 1.0 / (std::sqrt(d2) + step);
          v += w * motion[k].velocity;
          total += w;
        }
        if (total <= 0) continue;
        v /= total;
        double frames = std::numeric_limits<double>::infinity();
        if (v.x() > 1e-6) frames = std::min(frames, (grey.cols - 1 - c.x()) / v.x());
        if (v.x() < -1e-6) frames = std::min(frames, c.x() / -v.x());
        if (v.y() > 1e-6) frames = std::min(frames, (grey.rows - 1 - c.y()) / v.y());
        if (v.y() < -1e-6) frames = std::min(frames, c.y() / -v.y());
        weight[static_cast<std::size_t>(j) * gx + i] = ExpectedTimeInView(frames, options);
      }
    }
    for (Candidate& c : candidates) {
      c.value *= static_cast<float>(weight[static_cast<std::size_t>(c.y / step) * gx + c.x / step]);
    }
  }
  if (options.lifetime_horizon > 0 && motion.size() < 3 && options.edge_margin_without_motion > 0) {
    // No motion known yet: whichever way the camera moves, the features nearest an edge are the
    // first to leave.
    for (Candidate& c : candidates) {
      const double d = std::min(std::min(c.x, grey.cols - 1 - c.x), std::min(c.y, grey.rows - 1 - c.y));
      c.value *= static_cast<float>(std::min(1.0, std::max(d, 1.0) / options.edge_margin_without_motion));
    }
  }
  std::sort(candidates.begin(), candidates.end(), [](const Candidate& a, const Candidate& b) {
    return a.value != b.value ? a.value > b.value : (a.y != b.y ? a.y < b.y : a.x < b.x);
  });
  const double min_distance = options.MinDistanceFor(grey.cols);
  OccupancyGrid grid(grey.cols, grey.rows, min_distance);
  for (const Eigen::Vector2d& p : occupied) grid.Add(p.x(), p.y());
  const int cells = std::max(options.grid, 1);
  std::vector<int> per_cell(static_cast<std::size_t>(cells) * cells, 0);
  auto cell_of = [&](double x, double y) {
    const int i = std::clamp(static_cast<int>(x * cells / grey.cols), 0, cells - 1);
    const int j = std::clamp(static_cast<int>(y * cells / grey.rows), 0, cells - 1);
    return static_cast<std::size_t>(j) * cells + i;
  };
  for (const Eigen::Vector2d& p : occupied) ++per_cell[cell_of(p.x(), p.y())];
  const double cap = options.grid > 0 ? options.cell_share * (static_cast<double>(occupied.size()) + max_count) /
                                            (static_cast<double>(cells) * cells)
                                      : std::numeric_limits<double>::infinity();
  std::vector<const Candidate*> deferred;  // over their cell's share, best first
  for (const Candidate& c : candidates) {
    if (static_cast<int>(out.size()) >= max_count) break;
    if (!grid.Free(c.x, c.y, min_distance)) continue;
    int& in_cell = per_cell[cell_of(c.x, c.y)];
    if (in_cell >= cap) {
      deferred.push_back(&c);
      continue;
    }
    ++in_cell;
    grid.Add(c.x, c.y);
    out.push_back({static_cast<double>(c.x), static_cast<double>(c.y), c.value});
  }
  for (const Candidate* c : deferred) {
    if (static_cast<int>(out.size()) >= max_count) break;
    if (!grid.Free(c->x, c->y, min_distance)) continue;
    grid.Add(c->x, c->y);
    out.push_back({static_cast<double>(c->x), static_cast<double>(c->y), c->value});
  }
  return out;
}

bool FeatureDetectorOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "detector: " + why;
    return false;
  };
  if (window < 3 || window % 2 == 0) return fail("window must be odd and at least 3, not " + std::to_string(window));
  if (score_window < 0 || (score_window > 0 && score_window % 2 == 0)) return fail("score_window must be 0 or odd, not " + std::to_string(score_window));
  if (!(min_distance > 0)) return fail("min_distance must be positive");
  if (min_distance_full_width < 0) return fail("min_distance_full_width must be >= 0 (0: never scaled)");
  if (!(relative_threshold >= 0 && relative_threshold < 1)) return fail("relative_threshold must be in [0, 1)");
  if (!(min_gradient >= 0)) return fail("min_gradient must be >= 0");
  if (grid < 0 || !(cell_share >= 1)) return fail("grid must be >= 0 (0: off) and cell_share at least 1");
  if (!(lifetime_horizon >= 0) || !(loss_hazard >= 0) || !(edge_margin_without_motion >= 0)) {
    return fail("lifetime_horizon, loss_hazard and edge_margin_without_motion must be >= 0 (0: off)");
  }
  if (border < 0) return fail("border must be >= 0");
  return true;
}

}  // namespace parasight::tracking
