#pragma once
// From an affine factorization W ~ M^ S^ + T 1^T (Poelman's layout: rows 0..F-1 are the frames'
// x rows, F..2F-1 their y rows; observations in normalized camera coordinates) to Euclidean
// cameras and points, under one of three projection models:
//
//   orthographic (2.1.3):         |m_f| = |n_f| = 1,  m_f . n_f = 0
//   scaled orthographic (2.2.3):  |m_f| = |n_f|,      m_f . n_f = 0,  |m_1| = 1
//   paraperspective (2.3.5):      eqs. (53), (55), (56)
//
// The metric constraints are linear in Q = A A^T (M = M^ A); when the least-squares Q is not
// positive definite, A is solved for directly (Levenberg-Marquardt on the same constraints) and
// the singular values of M^ S^ say why (2.3.7): a planar scene or rotation only about the
// optical axis. Motion: k_f = G_f^-1 H_f, i_f, j_f (eqs. 59-63), the nearest rotation, depth z_f
// from (53), translation from (30-31); world axes aligned with the first frame; the depth-reversal
// ambiguity (2.3.8) resolved by the lower perspective reprojection error.

#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/pose.h"
#include "parasight/common/status.h"
#include "parasight/reconstruction/low_rank.h"
#include "parasight/reconstruction/measurement_block.h"

namespace parasight::reconstruction {

enum class ProjectionModel { kOrthographic, kScaledOrthographic, kParaperspective };
const char* ProjectionModelName(ProjectionModel model);

enum class NormalizationStatus {
  kOk,                          // Q positive definite
  kSolvedForADirectly,          // Q was not positive definite; A from the nonlinear constraints
  kInsufficientRotation,        // rank-deficient motion: rotation (nearly) only about the optical axis
  kPlanarScene,                 // rank-deficient shape: the points (nearly) lie on a plane
  kFailed,                      // nothing usable (too few frames, non-finite input)
  kApproximate,                 // degenerate as above, motion from the clamped Q (approximate_when_degenerate)
};
const char* NormalizationStatusName(NormalizationStatus status);

struct AffineFactorization {
  Eigen::MatrixXd motion;       // 2F x 3
  Eigen::MatrixXd shape;        // 3 x P
  Eigen::VectorXd translation;  // 2F
  int frames() const { return static_cast<int>(motion.rows() / 2); }
  // From a LowRankSolution of MeasurementBlock::ToAffineProblem().
  static AffineFactorization FromSolution(const LowRankSolution& solution);
};

struct NormalizationOptions {
  ProjectionModel model = ProjectionModel::kParaperspective;
  // Ratio sigma_3 / sigma_2 of M^ S^ below which the factorization is called rank deficient
  // (planar scene or insufficient rotation) instead of normalized (2.3.7). Default 0.05: Poelman's
  // 60-frame protocol with 30 degrees of rotation gives about 0.2 at depth 20, rotation only about
  // the optical axis about 0.01 (perspective effects keep it from 0).
  double rank_deficiency_threshold = 0.05;
  // Resolve the paraperspective depth-reversal ambiguity by perspective reprojection (2.3.8);
  // needs the measurement block. Default true.
  bool resolve_depth_reversal = true;
  // Return the solution the depth-reversal test rejected (a caller that refines both when the test
  // cannot tell them apart). Default false.
  bool take_rejected_mirror = false;
  // When Q is not positive definite and the A that best satisfies the metric constraints is
  // singular (strong perspective in a deep scene breaks the affine model's constraints as much as a
  // truly planar scene does), return the motion from Q with its eigenvalues clamped instead of an
  // error, status kApproximate, for a caller that refines the block under perspective and checks
  // it (the mapper). Default false: the factorization issue's contract, no made-up shape.
  bool approximate_when_degenerate = false;

  bool IsValid(std::string* error) const;
};

struct NormalizationSummary {
  ProjectionModel model = ProjectionModel::kParaperspective;
  NormalizationStatus status = NormalizationStatus::kFailed;
  std::string message;
  Eigen::Vector4d singular_values = Eigen::Vector4d::Zero();  // of M^ S^ (4th: 0), largest first
  Eigen::Vector3d q_eigenvalues = Eigen::Vector3d::Zero();
  double metric_residual = 0.0;       // RMS of the metric constraints at the solution
  bool depth_reversed = false;        // the solution returned is the mirrored one, A diag(1, 1, -1)
  double reprojection_rms = 0.0;      // perspective reprojection RMS of the chosen solution (normalized units)
  double mirrored_reprojection_rms = 0.0;
  bool IsSolutionUsable() const {
    return status == NormalizationStatus::kOk || status == NormalizationStatus::kSolvedForADirectly ||
           status == NormalizationStatus::kApproximate;
  }
};

struct EuclideanReconstruction {
  std::vector<Pose> cam_from_world;  // per frame; the first is the identity rotation
  std::vector<double> depth;         // z_f, the centroid's depth (NaN for orthographic)
  Eigen::Matrix3Xd points;           // world points, centroid at the origin
};

// `block` (normalized coordinates) is used only for the depth-reversal test and may be null.
Expected<EuclideanReconstruction> Normalize(const AffineFactorization& factorization,
                                            const MeasurementBlock* block, const NormalizationOptions& options,
                                            NormalizationSummary* summary);

}  // namespace parasight::reconstruction
