#include "parasight/reconstruction/projective.h"

#include "ceres_logging.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <memory>
#include <random>
#include <sstream>

#include <Eigen/Dense>
#include <ceres/ceres.h>

#include "parasight/common/time.h"

namespace parasight::reconstruction {

namespace {

using Motion = Eigen::Matrix<double, 3, 4>;
using MotionParameters = std::array<double, 12>;  // M_f row-major: m_f1, m_f2, m_f3

MotionParameters ToParameters(const Motion& m) {
  MotionParameters p;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) p[static_cast<std::size_t>(4 * r + c)] = m(r, c);
  }
  return p;
}

Motion FromParameters(const double* p) {
  Motion m;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) m(r, c) = p[4 * r + c];
  }
  return m;
}

// Weighted image RMS per coordinate (normalized units) of the points `in_camera(f, p)` gives in
// frame f's camera coordinates, over the block's observations; non-finite points are left out.
template <typename InCamera>
double WeightedImageRms(const MeasurementBlock& block, InCamera in_camera) {
  double sum = 0.0, weight = 0.0;
  for (int f = 0; f < block.frames(); ++f) {
    for (int p = 0; p < block.points(); ++p) {
      const double g = block.confidence(f, p);
      if (g <= 0) continue;
      const Eigen::Vector3d x = in_camera(f, p);
      if (!x.allFinite()) continue;
      const double du = x.x() / x.z() - block.u(f, p), dv = x.y() / x.z() - block.v(f, p);
      sum += g * (du * du + dv * dv);
      weight += g;
    }
  }
  return weight > 0 ? std::sqrt(sum / (2.0 * weight)) : 0.0;
}

// A step that brings a point to (or through) a camera's focal plane is refused (4.1.2): Ceres
// counts a failed evaluation as an unsuccessful step and raises the damping.
constexpr double kMinDepth = 1e-9;

// Eq. (100) for one observation, full parametrization: the residual is sqrt(gamma) times the image error.
class FullProjectiveCost final : public ceres::SizedCostFunction<2, 12, 3> {
 public:
  FullProjectiveCost(double u, double v, double weight) : u_(u), v_(v), weight_(weight) {}
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const Motion m = FromParameters(parameters[0]);
    const Eigen::Vector3d s(parameters[1][0], parameters[1][1], parameters[1][2]);
    Eigen::Matrix<double, 2, 12> d_motion;
    Eigen::Matrix<double, 2, 3> d_shape;
    const bool want = jacobians != nullptr;
    double depth = 0.0;
    const Eigen::Vector2d p = ProjectHomogeneous(m, s, want && jacobians[0] ? &d_motion : nullptr,
                                                 want && jacobians[1] ? &d_shape : nullptr, &depth);
    if (!(depth > kMinDepth) || !p.allFinite()) return false;
    residuals[0] = weight_ * (p.x() - u_);
    residuals[1] = weight_ * (p.y() - v_);
    if (want && jacobians[0]) {
      Eigen::Map<Eigen::Matrix<double, 2, 12, Eigen::RowMajor>> j(jacobians[0]);
      j = weight_ * d_motion;
    }
    if (want && jacobians[1]) {
      Eigen::Map<Eigen::Matrix<double, 2, 3, Eigen::RowMajor>> j(jacobians[1]);
      j = weight_ * d_shape;
    }
    return true;
  }

 private:
  double u_, v_, weight_;
};

// The depth-shape point (4.1.3, eq. 109): given the reference frame's motion and the point's third
// coordinate, its first two solve the 2x2 system that puts it on the reference observation's ray.
template <typename T>
bool PointOnReferenceRay(const T* mr, double ur, double vr, const T& s3, T* s) {
  const T a11 = mr[8] * ur - mr[0], a12 = mr[9] * ur - mr[1];
  const T a21 = mr[8] * vr - mr[4], a22 = mr[9] * vr - mr[5];
  const T b1 = -((mr[10] * ur - mr[2]) * s3 + (mr[11] * ur - mr[3]));
  const T b2 = -((mr[10] * vr - mr[6]) * s3 + (mr[11] * vr - mr[7]));
  const T det = a11 * a22 - a12 * a21;
  using std::abs;
  if (!(abs(det) > T(1e-12))) return false;
  s[0] = (b1 * a22 - a12 * b2) / det;
  s[1] = (a11 * b2 - a21 * b1) / det;
  s[2] = s3;
  // In front of the reference camera too.
  return mr[8] * s[0] + mr[9] * s[1] + mr[10] * s[2] + mr[11] > T(kMinDepth);
}

struct DepthShapeResidual {
  double u, v, ur, vr, weight;
  template <typename T>
  bool operator()(const T* mf, const T* mr, const T* s3, T* residuals) const {
    T s[3];
    if (!PointOnReferenceRay(mr, ur, vr, s3[0], s)) return false;
    const T x = mf[0] * s[0] + mf[1] * s[1] + mf[2] * s[2] + mf[3];
    const T y = mf[4] * s[0] + mf[5] * s[1] + mf[6] * s[2] + mf[7];
    const T z = mf[8] * s[0] + mf[9] * s[1] + mf[10] * s[2] + mf[11];
    if (!(z > T(kMinDepth))) return false;
    residuals[0] = T(weight) * (x / z - T(u));
    residuals[1] = T(weight) * (y / z - T(v));
    return true;
  }
};


// The 10 unique entries of a symmetric 4x4 Q, upper triangle row by row.
constexpr int kQIndex[4][4] = {{0, 1, 2, 3}, {1, 4, 5, 6}, {2, 5, 7, 8}, {3, 6, 8, 9}};

// Coefficients of a^T Q b in the 10 unknowns of Q.
Eigen::Matrix<double, 1, 10> QuadraticRow(const Eigen::Vector4d& a, const Eigen::Vector4d& b) {
  Eigen::Matrix<double, 1, 10> row = Eigen::Matrix<double, 1, 10>::Zero();
  for (int k = 0; k < 4; ++k) {
    for (int l = 0; l < 4; ++l) row(kQIndex[k][l]) += a(k) * b(l);
  }
  return row;
}

Eigen::Matrix4d QFromVector(const Eigen::Matrix<double, 10, 1>& q) {
  Eigen::Matrix4d Q;
  for (int k = 0; k < 4; ++k) {
    for (int l = 0; l < 4; ++l) Q(k, l) = q(kQIndex[k][l]);
  }
  return Q;
}

// The metric constraints (118) or, with scaled_orthographic, (122), each frame's motion scaled to
// unit norm first so that no frame outweighs another; sigma weights those on the third row (120).
struct MetricSolution {
  Eigen::Matrix4d Q;
  double residual = 0.0;
};
MetricSolution SolveMetricConstraints(const std::vector<Motion>& motion, double sigma, bool scaled_orthographic) {
  const int frames = static_cast<int>(motion.size());
  const int per_frame = scaled_orthographic ? 5 : 6;
  Eigen::MatrixXd C(per_frame * frames + 1, 10);
  Eigen::VectorXd rhs = Eigen::VectorXd::Zero(per_frame * frames + 1);
  for (int f = 0; f < frames; ++f) {
    const Motion m = motion[static_cast<std::size_t>(f)] / motion[static_cast<std::size_t>(f)].norm();
    const Eigen::Vector4d m1 = m.row(0).transpose(), m2 = m.row(1).transpose(), m3 = m.row(2).transpose();
    const auto b11 = QuadraticRow(m1, m1), b22 = QuadraticRow(m2, m2), b33 = QuadraticRow(m3, m3);
    const auto b12 = QuadraticRow(m1, m2), b13 = QuadraticRow(m1, m3), b23 = QuadraticRow(m2, m3);
    const int r = per_frame * f;
    if (scaled_orthographic) {
      C.row(r) = b11 - b22;
      C.row(r + 1) = b12;
      C.row(r + 2) = b13;
      C.row(r + 3) = b23;
      C.row(r + 4) = b33;
    } else {
      C.row(r) = b11 - b22;
      C.row(r + 1) = sigma * (b22 - b33);
      C.row(r + 2) = sigma * (b33 - b11);
      C.row(r + 3) = b12;
      C.row(r + 4) = sigma * b13;
      C.row(r + 5) = sigma * b23;
    }
  }
  // Eq. (119): the first frame's (M Q M^T)_11 = 1 rules out Q = 0; weighted like all frames together.
  const Motion m0 = motion.front() / motion.front().norm();
  const double w = std::sqrt(static_cast<double>(frames));
  C.row(per_frame * frames) = w * QuadraticRow(m0.row(0).transpose(), m0.row(0).transpose());
  rhs(per_frame * frames) = w;
  const Eigen::Matrix<double, 10, 1> q = C.colPivHouseholderQr().solve(rhs);
  MetricSolution solution;
  solution.Q = QFromVector(q);
  const Eigen::VectorXd r = C.topRows(per_frame * frames) * q;
  solution.residual = std::sqrt(r.squaredNorm() / std::max(1, per_frame * frames));
  return solution;
}

// A = [A^ | a4] from Q = A^ A^T (the three largest eigenvalues) and the remaining eigenvector as
// the fourth column (any column outside A^'s span only moves and scales the world: 4.1.4).
// With clamp, eigenvalues below 1e-6 of the largest are raised to it (an estimate, not a block).
bool TransformFromQ(const Eigen::Matrix4d& Q, Eigen::Matrix4d* A, Eigen::Vector4d* eigenvalues, bool clamp = false) {
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> eigen(Q);
  Eigen::Vector4d values = eigen.eigenvalues();  // ascending
  *eigenvalues = values.reverse();
  if (!(values(3) > 0)) return false;
  if (clamp) values = values.cwiseMax(1e-6 * values(3));
  if (!(values(1) > 1e-12 * std::abs(values(3)))) return false;
  for (int c = 0; c < 3; ++c) A->col(c) = eigen.eigenvectors().col(3 - c) * std::sqrt(values(3 - c));
  A->col(3) = eigen.eigenvectors().col(0);
  return true;
}

Eigen::Matrix3d NearestRotation(const Eigen::Matrix3d& m) {
  Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) d(2, 2) = -1.0;
  return svd.matrixU() * d * svd.matrixV().transpose();
}

// Euclidean points and cameras from a projective factorization and A (eq. 112). False when a
// point's fourth coordinate vanishes for every point (A maps the shape to infinity).
struct EuclideanCandidate {
  std::vector<Eigen::Matrix3d> rotation;
  std::vector<Eigen::Vector3d> translation;
  Eigen::Matrix3Xd points;
  int behind = 0;  // observations behind their camera
};
EuclideanCandidate ApplyTransform(const MeasurementBlock& block, const ProjectiveFactorization& pf, const Eigen::Matrix4d& A) {
  EuclideanCandidate c;
  const Eigen::Matrix4d inverse = A.inverse();
  const int frames = block.frames(), points = block.points();
  c.points.resize(3, points);
  for (int p = 0; p < points; ++p) {
    const Eigen::Vector4d s = inverse * pf.shape.col(p);
    c.points.col(p) = s.head<3>() / s(3);
  }
  for (int f = 0; f < frames; ++f) {
    Motion m = pf.motion[static_cast<std::size_t>(f)] * A;
    const double scale = 0.5 * (m.row(0).head<3>().norm() + m.row(1).head<3>().norm());
    m /= scale;
    // The sign that puts most of the frame's points in front of it.
    int front = 0, seen = 0;
    for (int p = 0; p < points; ++p) {
      if (block.confidence(f, p) <= 0 || !c.points.col(p).allFinite()) continue;
      ++seen;
      if (m.row(2).head<3>().dot(c.points.col(p)) + m(2, 3) > 0) ++front;
    }
    if (2 * front < seen) m = -m;
    // 4.1.5: the third row of M_f is the least certain (it carries only the foreshortening), so
    // k_f = i_f x j_f rather than that row.
    Eigen::Matrix3d g = m.leftCols<3>();
    g.row(2) = g.row(0).cross(g.row(1));
    c.rotation.push_back(NearestRotation(g));
    c.translation.push_back(m.col(3));
    for (int p = 0; p < points; ++p) {
      if (block.confidence(f, p) > 0 && (c.rotation.back() * c.points.col(p) + c.translation.back()).z() <= 0) ++c.behind;
    }
  }
  return c;
}

double EuclideanRms(const MeasurementBlock& block, const EuclideanCandidate& c) {
  return WeightedImageRms(block, [&](int f, int p) -> Eigen::Vector3d {
    return c.rotation[static_cast<std::size_t>(f)] * c.points.col(p) + c.translation[static_cast<std::size_t>(f)];
  });
}

// The same factorization in a balanced frame, M_f D and D^-1 s_p with D = diag(c, c, c, 1): the
// first three columns of M_f scale with 1 / distance and the fourth does not, so at a distance the
// metric constraints on Q's 3x3 block would weigh (distance)^-2 of those on its fourth row. The
// Euclidean block normalized from either is the same.
ProjectiveFactorization Balanced(const ProjectiveFactorization& pf) {
  double column_norms = 0.0, translations = 0.0;
  for (const Motion& m : pf.motion) {
    column_norms += m.leftCols<3>().norm();
    translations += std::abs(m(2, 3));
  }
  const double c = column_norms > 0 && translations > 0 ? std::sqrt(3.0) * translations / column_norms : 1.0;
  const Eigen::Vector4d d(c, c, c, 1.0);
  ProjectiveFactorization balanced = pf;
  for (Motion& m : balanced.motion) m = m * d.asDiagonal();
  for (int p = 0; p < balanced.shape.cols(); ++p) balanced.shape.col(p) = balanced.shape.col(p).cwiseQuotient(d);
  return balanced;
}

// 4.1.5: the weight of the third row's constraints, eq. (121), from the shape and motion that the
// scaled-orthographic constraints (122) give; 1 when those give no transform.
double EstimatedSigma(const MeasurementBlock& block, const ProjectiveFactorization& pf) {
  const MetricSolution so = SolveMetricConstraints(pf.motion, 1.0, true);
  Eigen::Matrix4d A;
  Eigen::Vector4d values;
  if (!TransformFromQ(so.Q, &A, &values, /*clamp=*/true)) return 1.0;
  const Eigen::Matrix4d inverse = A.inverse();
  double numerator = 0.0, denominator = 0.0;
  for (int f = 0; f < block.frames(); ++f) {
    Motion m = pf.motion[static_cast<std::size_t>(f)] * A;
    m /= 0.5 * (m.row(0).head<3>().norm() + m.row(1).head<3>().norm());
    for (int p = 0; p < block.points(); ++p) {
      if (block.confidence(f, p) <= 0) continue;
      const Eigen::Vector4d x = inverse * pf.shape.col(p);
      if (!(std::abs(x(3)) > 1e-12)) continue;
      numerator += std::abs(m.row(2).head<3>().dot(x.head<3>() / x(3)));
      denominator += std::abs(m(2, 3));
    }
  }
  return denominator > 0 && std::isfinite(numerator) ? std::clamp(numerator / denominator, 1e-3, 1.0) : 1.0;
}

}  // namespace

Eigen::Vector2d ProjectHomogeneous(const Eigen::Matrix<double, 3, 4>& m, const Eigen::Vector3d& s,
                                   Eigen::Matrix<double, 2, 12>* d_motion, Eigen::Matrix<double, 2, 3>* d_shape,
                                   double* depth) {
  const Eigen::Vector4d h(s.x(), s.y(), s.z(), 1.0);
  const double x = m.row(0).dot(h), y = m.row(1).dot(h), z = m.row(2).dot(h);  // eq. (105)
  if (depth) *depth = z;
  const Eigen::Vector2d p(x / z, y / z);
  if (d_motion) {  // eq. (107)
    d_motion->setZero();
    d_motion->block<1, 4>(0, 0) = h.transpose() / z;
    d_motion->block<1, 4>(1, 4) = h.transpose() / z;
    d_motion->block<1, 4>(0, 8) = -p.x() * h.transpose() / z;
    d_motion->block<1, 4>(1, 8) = -p.y() * h.transpose() / z;
  }
  if (d_shape) {  // eq. (106)
    d_shape->row(0) = (m.row(0).head<3>() - p.x() * m.row(2).head<3>()) / z;
    d_shape->row(1) = (m.row(1).head<3>() - p.y() * m.row(2).head<3>()) / z;
  }
  return p;
}

const char* ProjectiveParametrizationName(ProjectiveParametrization parametrization) {
  switch (parametrization) {
    case ProjectiveParametrization::kFull: return "projective";
    case ProjectiveParametrization::kDepthShape: return "depth-shape";
  }
  return "?";
}

const char* ProjectiveStatusName(ProjectiveStatus status) {
  switch (status) {
    case ProjectiveStatus::kOk: return "ok";
    case ProjectiveStatus::kDecompositionFailed: return "decomposition failed";
    case ProjectiveStatus::kNotEuclidean: return "not euclidean";
    case ProjectiveStatus::kInconsistent: return "inconsistent";
    case ProjectiveStatus::kInvalidInput: return "invalid input";
  }
  return "?";
}

bool ProjectiveOptions::IsValid(std::string* error) const {
  auto fail = [&](const char* m) {
    if (error) *error = m;
    return false;
  };
  if (max_iterations < 1) return fail("max_iterations must be at least 1");
  if (!(function_tolerance > 0)) return fail("function_tolerance must be positive");
  if (!(sigma < 0 || (sigma > 0 && sigma <= 1))) return fail("sigma must be in (0, 1], or negative to estimate it");
  if (!(max_rms_ratio >= 1)) return fail("max_rms_ratio must be at least 1");
  if (!(max_rms_floor >= 0)) return fail("max_rms_floor must not be negative");
  if (threads < 1) return fail("threads must be at least 1");
  return true;
}

std::string ProjectiveSummary::BriefReport() const {
  std::ostringstream out;
  out << ProjectiveParametrizationName(parametrization) << ": " << ProjectiveStatusName(status);
  if (!message.empty()) out << " (" << message << ")";
  out << ", image RMS " << initial_rms << " -> " << projective_rms << " (euclidean " << euclidean_rms << ") in "
      << iterations << " iterations, sigma " << sigma << ", " << seconds << " s";
  return out.str();
}

ProjectiveFactorization ProjectiveFromEuclidean(const EuclideanReconstruction& euclidean) {
  ProjectiveFactorization pf;
  for (const Pose& pose : euclidean.cam_from_world) {
    Motion m;
    m << pose.rotation_matrix(), pose.translation();
    // m_f34 = 1 (4.1.1); a frame whose world origin lies in its focal plane keeps its scale.
    if (std::abs(m(2, 3)) > 1e-12) m /= m(2, 3);
    pf.motion.push_back(m);
  }
  pf.shape.resize(4, euclidean.points.cols());
  pf.shape.topRows<3>() = euclidean.points;
  pf.shape.row(3).setOnes();
  return pf;
}

ProjectiveFactorization RaysProjectiveStart(const MeasurementBlock& block, double spread, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> gauss;
  ProjectiveFactorization pf;
  for (int f = 0; f < block.frames(); ++f) {
    Motion m = Motion::Zero();
    m.leftCols<3>().setIdentity();
    m(2, 3) = 1.0;
    if (f > 0) {
      for (int k = 0; k < 11; ++k) m(k / 4, k % 4) += spread * gauss(rng);
    }
    pf.motion.push_back(m);
  }
  pf.shape.resize(4, block.points());
  for (int p = 0; p < block.points(); ++p) {
    int first = 0;
    while (first < block.frames() - 1 && block.confidence(first, p) <= 0) ++first;
    // Camera at the origin looking down z with the world origin at depth 1: the ray's point at z = 0.
    pf.shape.col(p) << block.u(first, p), block.v(first, p), spread * gauss(rng), 1.0;
  }
  return pf;
}

double ProjectiveRms(const MeasurementBlock& block, const ProjectiveFactorization& pf) {
  return WeightedImageRms(block, [&](int f, int p) -> Eigen::Vector3d { return pf.motion[static_cast<std::size_t>(f)] * pf.shape.col(p); });
}

Expected<ProjectiveFactorization> DecomposeProjective(const MeasurementBlock& block, const ProjectiveFactorization& start,
                                                      const ProjectiveOptions& options, ProjectiveSummary* summary) {
  const SteadyTime started = SteadyClock::now();
  ProjectiveSummary local;
  ProjectiveSummary& s = summary ? *summary : local;
  s.parametrization = options.parametrization;
  s.sigma = options.sigma;
  auto fail = [&](ProjectiveStatus status, Status error) -> Status {
    s.status = status;
    s.message = error.message();
    s.seconds = SecondsSince(started);
    return error;
  };
  std::string why;
  if (!options.IsValid(&why)) return fail(ProjectiveStatus::kInvalidInput, InvalidArgument("projective options: " + why));
  if (Status valid = block.Validate(); !valid.ok()) return fail(ProjectiveStatus::kInvalidInput, valid);
  const int frames = block.frames(), points = block.points();
  if (static_cast<int>(start.motion.size()) != frames || start.shape.cols() != points) {
    return fail(ProjectiveStatus::kInvalidInput, InvalidArgument("the start has " + std::to_string(start.motion.size()) +
                                                                 " frames and " + std::to_string(start.shape.cols()) +
                                                                 " points; the block " + std::to_string(frames) + " and " +
                                                                 std::to_string(points)));
  }
  if (frames < 2) return fail(ProjectiveStatus::kInvalidInput, InvalidArgument("a projective block needs two frames or more"));
  s.initial_rms = ProjectiveRms(block, start);

  std::vector<MotionParameters> motion;
  for (const Motion& m : start.motion) motion.push_back(ToParameters(m));
  // Each point with s_p4 = 1 (4.1.1): a point at infinity in the start cannot be written so.
  Eigen::Matrix3Xd shape(3, points);
  std::vector<int> reference(static_cast<std::size_t>(points), -1);  // depth-shape: its first frame
  std::vector<int> seen(static_cast<std::size_t>(points), 0);
  for (int p = 0; p < points; ++p) {
    const double w = start.shape(3, p);
    shape.col(p) = std::abs(w) > 1e-12 ? Eigen::Vector3d(start.shape.col(p).head<3>() / w)
                                       : Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
    for (int f = 0; f < frames; ++f) {
      if (block.confidence(f, p) <= 0) continue;
      if (reference[static_cast<std::size_t>(p)] < 0) reference[static_cast<std::size_t>(p)] = f;
      ++seen[static_cast<std::size_t>(p)];
    }
  }

  ceres::Problem::Options problem_options;
  problem_options.manifold_ownership = ceres::TAKE_OWNERSHIP;
  ceres::Problem problem(problem_options);
  auto* ordering = new ceres::ParameterBlockOrdering;
  int residual_blocks = 0, behind_at_start = 0;
  s.undetermined_points = 0;
  for (int p = 0; p < points; ++p) {
    const std::size_t pi = static_cast<std::size_t>(p);
    if (seen[pi] < 2 || !shape.col(p).allFinite()) {
      ++s.undetermined_points;
      continue;
    }
    double* point = shape.col(p).data();
    const int r = reference[pi];
    for (int f = 0; f < frames; ++f) {
      const double g = block.confidence(f, p);
      if (g <= 0) continue;
      const Motion m = FromParameters(motion[static_cast<std::size_t>(f)].data());
      // An observation whose point starts behind its camera cannot enter (its error is not defined
      // there); it is counted and left out.
      if (!(m.row(2).head<3>().dot(shape.col(p)) + m(2, 3) > kMinDepth)) {
        ++behind_at_start;
        continue;
      }
      if (options.parametrization == ProjectiveParametrization::kFull) {
        problem.AddResidualBlock(new FullProjectiveCost(block.u(f, p), block.v(f, p), std::sqrt(g)), nullptr,
                                 motion[static_cast<std::size_t>(f)].data(), point);
      } else {
        if (f == r) continue;  // matched exactly by construction
        auto* cost = new ceres::AutoDiffCostFunction<DepthShapeResidual, 2, 12, 12, 1>(
            new DepthShapeResidual{block.u(f, p), block.v(f, p), block.u(r, p), block.v(r, p), std::sqrt(g)});
        problem.AddResidualBlock(cost, nullptr, motion[static_cast<std::size_t>(f)].data(),
                                 motion[static_cast<std::size_t>(r)].data(), point + 2);
      }
      ++residual_blocks;
    }
    if (problem.HasParameterBlock(options.parametrization == ProjectiveParametrization::kFull ? point : point + 2)) {
      ordering->AddElementToGroup(options.parametrization == ProjectiveParametrization::kFull ? point : point + 2, 0);
    }
  }
  if (residual_blocks == 0) {
    delete ordering;
    return fail(ProjectiveStatus::kInvalidInput, InvalidArgument("no point is seen in two frames in front of the cameras"));
  }
  for (int f = 0; f < frames; ++f) {
    double* m = motion[static_cast<std::size_t>(f)].data();
    if (!problem.HasParameterBlock(m)) continue;
    ordering->AddElementToGroup(m, 1);
    if (options.parametrization == ProjectiveParametrization::kDepthShape && f == 0) {
      problem.SetParameterBlockConstant(m);  // 4.1.3: the first frame's motion is not a variable
    } else {
      problem.SetManifold(m, new ceres::SubsetManifold(12, {11}));  // m_f34 = 1
    }
  }
  ceres::Solver::Options solver;
  solver.minimizer_type = ceres::TRUST_REGION;
  solver.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  solver.linear_solver_type = frames <= 200 ? ceres::DENSE_SCHUR : ceres::ITERATIVE_SCHUR;
  solver.preconditioner_type = ceres::SCHUR_JACOBI;
  solver.linear_solver_ordering.reset(ordering);
  solver.max_num_iterations = options.max_iterations;
  solver.function_tolerance = options.function_tolerance;
  solver.gradient_tolerance = 1e-14;
  solver.parameter_tolerance = 1e-14;
  solver.num_threads = options.threads;
  solver.logging_type = ceres::SILENT;
  ceres::Solver::Summary report;
  detail::QuietCeresWarnings();
  ceres::Solve(solver, &problem, &report);
  s.iterations = static_cast<int>(report.iterations.size()) - 1;
  s.termination = ceres::TerminationTypeToString(report.termination_type);
  if (report.termination_type == ceres::FAILURE || !std::isfinite(report.final_cost)) {
    return fail(ProjectiveStatus::kDecompositionFailed,
                Internal("projective decomposition: " + report.message + (behind_at_start ? " (" + std::to_string(behind_at_start) +
                                                                                                 " observations behind their camera at the start)"
                                                                                           : "")));
  }

  ProjectiveFactorization result;
  for (const MotionParameters& m : motion) result.motion.push_back(FromParameters(m.data()));
  result.shape.resize(4, points);
  for (int p = 0; p < points; ++p) {
    Eigen::Vector3d x = shape.col(p);
    const int r = reference[static_cast<std::size_t>(p)];
    if (options.parametrization == ProjectiveParametrization::kDepthShape && r >= 0 && seen[static_cast<std::size_t>(p)] >= 2 &&
        x.allFinite()) {
      double on_ray[3];
      if (PointOnReferenceRay(motion[static_cast<std::size_t>(r)].data(), block.u(r, p), block.v(r, p), x.z(), on_ray)) {
        x = Eigen::Vector3d(on_ray[0], on_ray[1], on_ray[2]);
      }
    }
    result.shape.col(p) << x, 1.0;
  }
  s.projective_rms = ProjectiveRms(block, result);
  s.status = ProjectiveStatus::kOk;
  s.message = behind_at_start ? std::to_string(behind_at_start) + " observations behind their camera at the start left out" : "";
  s.seconds = SecondsSince(started);
  return result;
}

Expected<EuclideanReconstruction> NormalizeProjective(const MeasurementBlock& block, const ProjectiveFactorization& input,
                                                      const ProjectiveOptions& options, ProjectiveSummary* summary) {
  const SteadyTime started = SteadyClock::now();
  ProjectiveSummary local;
  ProjectiveSummary& s = summary ? *summary : local;
  const double seconds_before = s.seconds;
  auto fail = [&](ProjectiveStatus status, Status error) -> Status {
    s.status = status;
    s.message = error.message();
    s.seconds = seconds_before + SecondsSince(started);
    return error;
  };
  std::string why;
  if (!options.IsValid(&why)) return fail(ProjectiveStatus::kInvalidInput, InvalidArgument("projective options: " + why));
  const int frames = block.frames();
  if (static_cast<int>(input.motion.size()) != frames || input.shape.cols() != block.points() || frames < 2) {
    return fail(ProjectiveStatus::kInvalidInput, InvalidArgument("the projective factorization does not match the block"));
  }
  if (s.projective_rms == 0.0) s.projective_rms = ProjectiveRms(block, input);
  const ProjectiveFactorization pf = Balanced(input);

  const double sigma = options.sigma < 0 ? EstimatedSigma(block, pf) : options.sigma;
  s.sigma = sigma;

  const MetricSolution metric = SolveMetricConstraints(pf.motion, sigma, false);
  s.metric_residual = metric.residual;
  Eigen::Matrix4d A;
  if (!TransformFromQ(metric.Q, &A, &s.q_eigenvalues)) {
    std::ostringstream m;
    m << "Q has eigenvalues " << s.q_eigenvalues.transpose() << ": fewer than three positive, so no A makes the motion Euclidean";
    return fail(ProjectiveStatus::kNotEuclidean, FailedPrecondition(m.str()));
  }
  EuclideanCandidate best = ApplyTransform(block, pf, A);
  // Q fixes A^ only up to an orthogonal matrix, a reflection included: of the two handednesses,
  // the one whose cameras are rotations in front of their points.
  Eigen::Matrix4d mirrored = A;
  mirrored.col(2) = -mirrored.col(2);
  EuclideanCandidate other = ApplyTransform(block, pf, mirrored);
  double best_rms = EuclideanRms(block, best), other_rms = EuclideanRms(block, other);
  if (other.behind < best.behind || (other.behind == best.behind && other_rms < best_rms)) {
    std::swap(best, other);
    std::swap(best_rms, other_rms);
  }
  s.euclidean_rms = best_rms;
  if (!std::isfinite(best_rms) || best_rms > options.max_rms_ratio * s.projective_rms + options.max_rms_floor) {
    std::ostringstream m;
    m << "the euclidean block reprojects with RMS " << best_rms << " against the projective " << s.projective_rms;
    return fail(ProjectiveStatus::kInconsistent, FailedPrecondition(m.str()));
  }

  // World axes along the first camera, origin at the centroid, the centroid at depth 1 there.
  EuclideanReconstruction out;
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  int finite = 0;
  for (int p = 0; p < best.points.cols(); ++p) {
    if (!best.points.col(p).allFinite()) continue;
    centroid += best.points.col(p);
    ++finite;
  }
  if (finite == 0) return fail(ProjectiveStatus::kInconsistent, FailedPrecondition("no point of the block is finite"));
  centroid /= finite;
  const Eigen::Matrix3d r0 = best.rotation.front();
  const Eigen::Vector3d t0 = r0 * centroid + best.translation.front();
  const double scale = t0.z() > 0 ? 1.0 / t0.z() : 1.0;
  out.points = scale * (r0 * (best.points.colwise() - centroid));
  for (int f = 0; f < frames; ++f) {
    const Eigen::Matrix3d r = best.rotation[static_cast<std::size_t>(f)] * r0.transpose();
    const Eigen::Vector3d t = scale * (best.rotation[static_cast<std::size_t>(f)] * centroid + best.translation[static_cast<std::size_t>(f)]);
    out.cam_from_world.emplace_back(r, t);
    out.depth.push_back(t.z());
  }
  s.status = ProjectiveStatus::kOk;
  s.seconds = seconds_before + SecondsSince(started);
  return out;
}

Expected<EuclideanReconstruction> FactorizeBlockProjective(const MeasurementBlock& block, const FactorizerOptions& start_options,
                                                           const ProjectiveOptions& options, ProjectiveSummary* summary,
                                                           FactorizationSummary* factorization_summary) {
  FactorizationSummary local;
  Expected<EuclideanReconstruction> start = FactorizeBlock(block, start_options, factorization_summary ? factorization_summary : &local);
  if (!start.ok()) {
    if (summary) {
      summary->status = ProjectiveStatus::kInvalidInput;
      summary->message = "no paraperspective start: " + start.status().message();
    }
    return start.status();
  }
  Expected<ProjectiveFactorization> decomposed = DecomposeProjective(block, ProjectiveFromEuclidean(*start), options, summary);
  if (!decomposed.ok()) return decomposed.status();
  return NormalizeProjective(block, *decomposed, options, summary);
}

}  // namespace parasight::reconstruction
