#pragma once
// Translational Lucas-Kanade on one square window (Poelman 1995, section 3.1, eqs. 75-83), the kernel
// under both the hierarchical sparse flow and the final feature tracking.
//
// The iteration is eq. (82), h <- h + G^-1 e, with bilinear interpolation (eq. 83) of the image at
// non-integer positions. G and the gradients are taken on the template F rather than on I at x + h
// (the "inverse compositional" form): for a pure translation both converge to the same minimum of
// E = sum (I(x + h) - F(x))^2, and G is then computed once per window instead of once per iteration.

#include <cmath>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include <opencv2/core.hpp>

namespace parasight::tracking {

// Structure tensor G = sum grad F grad F^T over a window (eq. 84) and its smaller eigenvalue.
struct StructureTensor {
  double gxx = 0, gxy = 0, gyy = 0;
  double MinEigenvalue() const {
    const double half_trace = 0.5 * (gxx + gyy);
    const double half_diff = 0.5 * (gxx - gyy);
    return half_trace - std::sqrt(half_diff * half_diff + gxy * gxy);
  }
  double Determinant() const { return gxx * gyy - gxy * gxy; }
};

// Confidence of a measurement, gamma = lambda_min / log E (eq. 86). E below e (a near-perfect match)
// would make log E small or negative and the confidence meaningless, so log E is floored at 1.
inline double Confidence(double lambda_min, double residue) {
  return std::max(lambda_min, 0.0) / std::max(std::log(std::max(residue, 1e-12)), 1.0);
}

// A window cut out of a CV_32F image around a (sub-pixel) centre, with its gradients and G.
class PatchTemplate {
 public:
  PatchTemplate() = default;
  // False when the window (plus the one-pixel border the gradients need) leaves the image.
  bool Extract(const cv::Mat& image, double x, double y, int window);

  int window() const { return window_; }
  const StructureTensor& tensor() const { return tensor_; }
  double min_eigenvalue() const { return min_eigenvalue_; }
  const float* values() const { return values_.data(); }  // window x window, row-major
  const float* gx() const { return gx_.data(); }
  const float* gy() const { return gy_.data(); }
  float mean() const { return mean_; }
  float deviation() const { return deviation_; }  // standard deviation of the values

 private:
  int window_ = 0;
  std::vector<float> values_, gx_, gy_;
  StructureTensor tensor_;
  double min_eigenvalue_ = 0;
  float mean_ = 0, deviation_ = 0;
};

// An estimate to fuse with at every iteration (eq. 89): where the coarser level's interpolated flow
// puts the window (position = start + flow, so fusing positions fuses flows), its confidence, and
// the inter-level weight k.
struct FlowPrior {
  double x = 0, y = 0;
  double confidence = 0;
  double k = 0.5;
};

struct LucasKanadeOptions {
  int max_iterations = 20;
  double epsilon = 0.01;  // stop when the update is below this many pixels
  // Compare windows after removing their mean and matching their contrast (gain and bias). Turntable
  // and handheld sequences change brightness as surfaces turn to the light; without this a bias
  // pulls the estimate along the template's mean gradient and inflates the residue E.
  bool normalise_brightness = true;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct LucasKanadeResult {
  bool ok = false;        // converged (or used all iterations) with the window inside the image
  double x = 0, y = 0;    // where the template's centre was found in the image
  int iterations = 0;
  double residue = 0;     // E at the final position: sum of squared differences over the window
  double confidence = 0;  // eq. (86), or eq. (89)'s fused confidence when a prior was given
};

// Tracks `patch` into `image` starting with its centre at (x0, y0).
LucasKanadeResult TrackPatch(const PatchTemplate& patch, const cv::Mat& image, double x0, double y0,
                             const LucasKanadeOptions& options, const FlowPrior* prior = nullptr);

// Sum of squared differences between the template and the image window centred at (x, y), after
// gain and bias compensation when `normalise` is set; negative when the window leaves the image.
double PatchResidue(const PatchTemplate& patch, const cv::Mat& image, double x, double y, bool normalise = true);

// The integer offset around (x, y), within +-radius pixels, where the template's sum of squared
// differences (after gain and bias) is smallest: a seed for Lucas-Kanade or the affine alignment
// when a prediction can be a few pixels off. Empty when every window leaves the image. `ssd`,
// when given, receives that smallest sum.
std::optional<Eigen::Vector2d> BestIntegerOffset(const PatchTemplate& patch, const cv::Mat& image, double x, double y,
                                                 int radius, double* ssd = nullptr);

// The structure tensor of the image window centred at (x, y); false outside the image.
bool TensorAt(const cv::Mat& image, double x, double y, int window, StructureTensor* tensor);

}  // namespace parasight::tracking
