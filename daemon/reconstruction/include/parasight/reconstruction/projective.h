#pragma once
// Projective factorization (Poelman 4.1): the measurements of a block, in normalized camera
// coordinates, decomposed into a projective motion M_f (3x4 per frame) and a projective shape s_p
// (a homogeneous 4-vector per point) that minimize the confidence-weighted image error (eq. 100)
//
//     sum_fp gamma_fp |(m_f1 . s_p, m_f2 . s_p) / (m_f3 . s_p) - u_fp|^2
//
// by sparse Levenberg-Marquardt (4.1.2; Ceres, points eliminated by the Schur complement), then
// normalized to a Euclidean block by the linear metric constraints on Q = A^ A^T (4.1.4), with the
// weight sigma of the third row's constraints estimated from a scaled-orthographic first pass for
// distant objects (4.1.5).
//
// Two parametrizations of the shape:
//   kFull (4.1.1):       s_p = (x, y, z, 1), three unknowns per point; m_f34 = 1.
//   kDepthShape (4.1.3): a point is its position in the first frame that sees it plus one unknown,
//                        its third coordinate; its other two follow from that frame's motion
//                        (eq. 109), so its observation there is matched exactly. The first frame's
//                        motion is held fixed. Unlike the thesis, points need not be seen in the
//                        first frame: the frame a point is defined in is a variable of its terms.
//
// Unlike the affine path, nothing here is bilinear: the decomposition needs a start, normally the
// paraperspective block (ProjectiveFromEuclidean), and stays in its basin; depths must stay
// positive (a step that crosses z_fp = 0 is rejected, as 4.1.2 prescribes).

#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/status.h"
#include "parasight/reconstruction/factorizer.h"
#include "parasight/reconstruction/measurement_block.h"
#include "parasight/reconstruction/paraperspective.h"

namespace parasight::reconstruction {

enum class ProjectiveParametrization { kFull, kDepthShape };
const char* ProjectiveParametrizationName(ProjectiveParametrization parametrization);

enum class ProjectiveStatus {
  kOk,
  kDecompositionFailed,   // Levenberg-Marquardt found no usable solution (non-finite, no step accepted)
  kNotEuclidean,          // Q has fewer than three positive eigenvalues: no A makes the motion Euclidean (4.4.1.6)
  kInconsistent,          // the Euclidean block reprojects far worse than the projective one
  kInvalidInput,
};
const char* ProjectiveStatusName(ProjectiveStatus status);

struct ProjectiveFactorization {
  std::vector<Eigen::Matrix<double, 3, 4>> motion;  // M_f, one per frame
  Eigen::Matrix4Xd shape;                           // s_p, one column per point
};

struct ProjectiveOptions {
  ProjectiveParametrization parametrization = ProjectiveParametrization::kFull;
  int max_iterations = 100;          // Levenberg-Marquardt iterations
  double function_tolerance = 1e-12; // relative cost change that ends the decomposition
  // Weight of the metric constraints on the third row of M_f (4.1.5): < 0 estimates it from a
  // scaled-orthographic normalization first (eq. 121); 1 is the plain constraints of 4.1.4.
  double sigma = -1.0;
  // The Euclidean block is refused (kInconsistent) when its reprojection RMS exceeds this many
  // times the projective RMS plus max_rms_floor (normalized units; 1e-4 is 0.05 px at 500 px).
  double max_rms_ratio = 3.0;
  double max_rms_floor = 1e-4;
  int threads = 1;  // Ceres threads; 1 keeps the result bit-identical between runs
  bool IsValid(std::string* error) const;
};

struct ProjectiveSummary {
  ProjectiveStatus status = ProjectiveStatus::kInvalidInput;
  std::string message;
  ProjectiveParametrization parametrization = ProjectiveParametrization::kFull;
  double initial_rms = 0.0;     // weighted image RMS of the start (normalized units, per coordinate)
  double projective_rms = 0.0;  // after the decomposition
  double euclidean_rms = 0.0;   // of the normalized (Euclidean) block, perspective projection
  int iterations = 0;
  std::string termination;      // Ceres's termination type
  int undetermined_points = 0;  // seen in fewer than two frames: left at their start
  double sigma = 1.0;           // the weight used (estimated or given)
  Eigen::Vector4d q_eigenvalues = Eigen::Vector4d::Zero();  // largest first
  double metric_residual = 0.0; // RMS of the weighted metric constraints at Q
  double seconds = 0.0;
  bool ok() const { return status == ProjectiveStatus::kOk; }
  std::string BriefReport() const;
};

// Eq. (98) for one point: (m_f1 . s, m_f2 . s) / (m_f3 . s) with s = (x, y, z, 1), and its
// Jacobians (eqs. 106-107) against M_f (row-major: m_f1, m_f2, m_f3) and (x, y, z); *depth gets
// m_f3 . s, which must be positive for a point in front of the camera.
Eigen::Vector2d ProjectHomogeneous(const Eigen::Matrix<double, 3, 4>& motion, const Eigen::Vector3d& point,
                                   Eigen::Matrix<double, 2, 12>* d_motion = nullptr, Eigen::Matrix<double, 2, 3>* d_point = nullptr,
                                   double* depth = nullptr);

// The projective factorization that a Euclidean block is: M_f = [R_f | t_f] / t_fz, s_p = (X_p, 1).
ProjectiveFactorization ProjectiveFromEuclidean(const EuclideanReconstruction& euclidean);

// A start that knows nothing of the scene (for comparisons, as 4.2's "simplistic initial value"):
// every camera at the identity looking at points on the rays of their first observations at unit
// depth, perturbed by `spread` (normalized units) from `seed`.
ProjectiveFactorization RaysProjectiveStart(const MeasurementBlock& block, double spread, std::uint64_t seed);

// Weighted image RMS (normalized units, per coordinate like the affine decomposition's) of a
// projective factorization against `block`.
double ProjectiveRms(const MeasurementBlock& block, const ProjectiveFactorization& factorization);

// 4.1.1-4.1.3: Levenberg-Marquardt from `start`. `block` in normalized coordinates.
Expected<ProjectiveFactorization> DecomposeProjective(const MeasurementBlock& block, const ProjectiveFactorization& start,
                                                      const ProjectiveOptions& options, ProjectiveSummary* summary);

// 4.1.4-4.1.5: the Euclidean block: world axes along the first camera, origin at the centroid of
// the points, scaled so that the centroid's depth in the first frame is 1 (a block's scale is
// arbitrary; the mapper pastes it by a similarity).
Expected<EuclideanReconstruction> NormalizeProjective(const MeasurementBlock& block, const ProjectiveFactorization& factorization,
                                                      const ProjectiveOptions& options, ProjectiveSummary* summary);

// A block end to end: paraperspective factorization (FactorizeBlock with `start_options`) as the
// start, then the projective decomposition and normalization. `factorization_summary` (may be null)
// describes the start.
Expected<EuclideanReconstruction> FactorizeBlockProjective(const MeasurementBlock& block, const FactorizerOptions& start_options,
                                                           const ProjectiveOptions& options, ProjectiveSummary* summary,
                                                           FactorizationSummary* factorization_summary = nullptr);

}  // namespace parasight::reconstruction
