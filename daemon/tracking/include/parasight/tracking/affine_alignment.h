#pragma once
// Affine alignment of a feature's reference window (Shi and Tomasi, "Good features to track", 1994):
// the window as it looked when the feature was born (or last renewed) is warped by x = c + A u onto
// the current image, u the pixel offset from the window's centre. Frame-to-frame translation steps
// each add a small error that never cancels (drift); aligning against a fixed reference does not
// accumulate them, and the affine A absorbs the scale, shear and rotation that a surface seen from a
// moving camera takes on, which defeats a translation-only comparison with an old window.
//
// Inverse compositional (Baker and Matthews 2004): the steepest-descent images and the 6 x 6
// Hessian come from the reference's own gradients and are computed once per reference.

#include <memory>
#include <string>

#include <Eigen/Core>
#include <Eigen/Cholesky>
#include <opencv2/core.hpp>

#include "parasight/tracking/lucas_kanade.h"

namespace parasight::tracking {

struct AffineAlignmentOptions {
  int max_iterations = 10;  // most alignments take 2-4 (the start is the frame-to-frame result)
  double epsilon = 0.05;    // stop when no window corner moves more than this many pixels (0.01: more
                            // iterations, no better on the synthetic scenes)
  bool normalise_brightness = true;  // gain and bias as in LucasKanadeOptions

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

// x = centre + a * u for the window pixel at offset u from the reference's centre.
struct AffineWarp {
  Eigen::Matrix2d a = Eigen::Matrix2d::Identity();
  Eigen::Vector2d centre = Eigen::Vector2d::Zero();
};

// Whether A stretches the window by at most `max_distortion` in every direction (and shrinks it
// by at most 1 / max_distortion): its singular values lie in [1 / max_distortion, max_distortion].
bool StretchWithin(const Eigen::Matrix2d& a, double max_distortion);

struct AffineAlignmentResult {
  bool ok = false;     // converged with the window inside the image and a solvable system
  AffineWarp warp;
  int iterations = 0;
  double residue = 0;  // E = sum of squared differences over the window at the answer
};

// A reference window with what inverse-compositional alignment precomputes from it.
class ReferenceWindow {
 public:
  // False when the window leaves `image` (CV_32FC1) or is too flat to align.
  bool Extract(const cv::Mat& image, double x, double y, int window);
  const PatchTemplate& patch() const { return patch_; }

  // Aligns the reference onto `image` starting from `start`.
  AffineAlignmentResult Align(const cv::Mat& image, const AffineWarp& start, const AffineAlignmentOptions& options) const;

 private:
  PatchTemplate patch_;
  // Steepest-descent images, one row of six per pixel: d/dp of the warped template for
  // p = (a11, a12, a21, a22, cx, cy) at the identity. Column-major, so that each parameter's
  // dot product with the error image runs over contiguous memory.
  Eigen::Matrix<float, Eigen::Dynamic, 6> steepest_;
  Eigen::LDLT<Eigen::Matrix<double, 6, 6>> hessian_;
};

}  // namespace parasight::tracking
