#pragma once
// The similarity transform (scale, rotation, translation) that best maps one point set onto another:
// Umeyama's closed form with per-point weights, made robust by iteratively reweighting with a Huber
// loss on the residual distances. Used to paste factorization blocks onto the map (their shared
// points and camera centres) and to compare trajectories with ground truth (DESIGN.md).

#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/status.h"

namespace parasight::reconstruction {

struct Similarity {
  double scale = 1.0;
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Eigen::Vector3d operator()(const Eigen::Vector3d& p) const { return scale * (rotation * p) + translation; }
  Similarity Inverse() const;
};

struct SimilarityOptions {
  // Residual distance at which Huber weights start to fall, in the target's units; 0 = plain least
  // squares. With `relative_huber` it is a multiple of the median residual of the previous pass.
  double huber = 0.0;
  bool relative_huber = true;
  int max_iterations = 20;
  // With a Huber loss, points farther than this many times the median distance from the median
  // point, in either set, are left out of the fit (Huber weights do not bound their leverage).
  // 50: beyond the camera centres of a long-focus sequence, which a paste aligns together with the
  // points (the dinosaur's lie 22 times the median distance out), below the wild points of the
  // blocks refused on synthetic:terrain (120-250 times, up to 25000).
  double far_out_factor = 50.0;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct SimilaritySummary {
  int points = 0;
  int iterations = 0;
  double rms = 0;         // weighted RMS residual distance after alignment
  double median_residual = 0;
};

// kInvalidArgument for mismatched sizes or invalid options; kNumerical when fewer than three points carry weight or
// they are (nearly) collinear, so that the rotation is undetermined.
Expected<Similarity> AlignSimilarity(const std::vector<Eigen::Vector3d>& from, const std::vector<Eigen::Vector3d>& to,
                                     const std::vector<double>& weights = {}, const SimilarityOptions& options = {},
                                     SimilaritySummary* summary = nullptr);

}  // namespace parasight::reconstruction
