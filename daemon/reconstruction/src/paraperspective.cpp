#include "parasight/reconstruction/paraperspective.h"

#include <cmath>
#include <limits>

#include <Eigen/Dense>

namespace parasight::reconstruction {
namespace {

using Vector6d = Eigen::Matrix<double, 6, 1>;

// Coefficients of a^T Q b in the unique entries (Q00, Q01, Q02, Q11, Q12, Q22) of a symmetric Q.
Vector6d QuadraticRow(const Eigen::Vector3d& a, const Eigen::Vector3d& b) {
  Vector6d row;
  row << a(0) * b(0), a(0) * b(1) + a(1) * b(0), a(0) * b(2) + a(2) * b(0), a(1) * b(1),
      a(1) * b(2) + a(2) * b(1), a(2) * b(2);
  return row;
}

Eigen::Matrix3d SymmetricFromVector(const Vector6d& q) {
  Eigen::Matrix3d m;
  m << q(0), q(1), q(2), q(1), q(3), q(4), q(2), q(4), q(5);
  return m;
}

// The metric constraints as rows C q = d (one per equation).
void MetricConstraints(const AffineFactorization& f, ProjectionModel model, Eigen::MatrixXd* c, Eigen::VectorXd* d) {
  const int frames = f.frames();
  const int rows = model == ProjectionModel::kOrthographic ? 3 * frames : 2 * frames + 1;
  c->setZero(rows, 6);
  d->setZero(rows);
  int r = 0;
  for (int k = 0; k < frames; ++k) {
    const Eigen::Vector3d m = f.motion.row(k).transpose(), n = f.motion.row(frames + k).transpose();
    const double x = f.translation(k), y = f.translation(frames + k);
    switch (model) {
      case ProjectionModel::kOrthographic:  // (10), (11)
        c->row(r) = QuadraticRow(m, m).transpose();
        (*d)(r++) = 1.0;
        c->row(r) = QuadraticRow(n, n).transpose();
        (*d)(r++) = 1.0;
        c->row(r++) = QuadraticRow(m, n).transpose();
        break;
      case ProjectionModel::kScaledOrthographic:  // (19), (20)
        c->row(r++) = (QuadraticRow(m, m) - QuadraticRow(n, n)).transpose();
        c->row(r++) = QuadraticRow(m, n).transpose();
        break;
      case ProjectionModel::kParaperspective: {  // (53), (55)
        const Vector6d mm = QuadraticRow(m, m) / (1.0 + x * x), nn = QuadraticRow(n, n) / (1.0 + y * y);
        c->row(r++) = (mm - nn).transpose();
        c->row(r++) = (QuadraticRow(m, n) - 0.5 * x * y * (mm + nn)).transpose();
        break;
      }
    }
  }
  if (model != ProjectionModel::kOrthographic) {  // (21) / (56): |m_1| = 1
    const Eigen::Vector3d m1 = f.motion.row(0).transpose();
    c->row(r) = QuadraticRow(m1, m1).transpose();
    (*d)(r) = 1.0;
  }
}

double ConstraintRms(const Eigen::MatrixXd& c, const Eigen::VectorXd& d, const Eigen::Matrix3d& q) {
  Vector6d v;
  v << q(0, 0), q(0, 1), q(0, 2), q(1, 1), q(1, 2), q(2, 2);
  return std::sqrt((c * v - d).squaredNorm() / static_cast<double>(d.size()));
}

// Levenberg-Marquardt on the 9 entries of A with Q = A A^T (2.3.7), from `a`.
Eigen::Matrix3d SolveForADirectly(const Eigen::MatrixXd& c, const Eigen::VectorXd& d, Eigen::Matrix3d a) {
  auto residual = [&](const Eigen::Matrix3d& x) -> Eigen::VectorXd {
    const Eigen::Matrix3d q = x * x.transpose();
    Vector6d v;
    v << q(0, 0), q(0, 1), q(0, 2), q(1, 1), q(1, 2), q(2, 2);
    return c * v - d;
  };
  double lambda = 1e-3;
  Eigen::VectorXd r = residual(a);
  double cost = r.squaredNorm();
  for (int it = 0; it < 200; ++it) {
    Eigen::MatrixXd jac(r.size(), 9);
    for (int k = 0; k < 9; ++k) {  // forward differences are plenty for 9 well-scaled unknowns
      Eigen::Matrix3d step = a;
      const double h = 1e-7 * std::max(1.0, std::abs(a.data()[k]));
      step.data()[k] += h;
      jac.col(k) = (residual(step) - r) / h;
    }
    const Eigen::MatrixXd jtj = jac.transpose() * jac;
    const Eigen::VectorXd g = jac.transpose() * r;
    bool improved = false;
    for (int tries = 0; tries < 20 && !improved; ++tries) {
      Eigen::MatrixXd damped = jtj;
      damped.diagonal().array() += lambda * (1.0 + jtj.diagonal().array());
      const Eigen::VectorXd delta = damped.ldlt().solve(-g);
      Eigen::Matrix3d trial = a;
      for (int k = 0; k < 9; ++k) trial.data()[k] += delta(k);
      const Eigen::VectorXd rt = residual(trial);
      if (rt.squaredNorm() < cost) {
        const double decrease = (cost - rt.squaredNorm()) / std::max(cost, 1e-300);
        a = trial;
        r = rt;
        cost = rt.squaredNorm();
        lambda = std::max(lambda * 0.3, 1e-12);
        improved = true;
        if (decrease < 1e-14) return a;
      } else {
        lambda *= 10.0;
      }
    }
    if (!improved) break;
  }
  return a;
}

Eigen::Matrix3d NearestRotation(const Eigen::Matrix3d& m) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(m, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d d = Eigen::Matrix3d::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0.0) d(2, 2) = -1.0;
  return svd.matrixU() * d * svd.matrixV().transpose();
}

// Cameras and points from the normalized motion M = M^ A and shape S = A^-1 S^.
EuclideanReconstruction RecoverMotion(const AffineFactorization& f, const Eigen::Matrix3d& a, ProjectionModel model) {
  const int frames = f.frames();
  const Eigen::MatrixXd motion = f.motion * a;
  Eigen::Matrix3Xd points = a.inverse() * f.shape;
  EuclideanReconstruction out;
  std::vector<Eigen::Matrix3d> rotations(static_cast<std::size_t>(frames));
  std::vector<Eigen::Vector3d> translations(static_cast<std::size_t>(frames));
  for (int k = 0; k < frames; ++k) {
    const Eigen::Vector3d m = motion.row(k).transpose(), n = motion.row(frames + k).transpose();
    const double x = f.translation(k), y = f.translation(frames + k);
    Eigen::Matrix3d axes;  // rows i, j, k in world coordinates
    double z = std::numeric_limits<double>::quiet_NaN();
    if (model == ProjectionModel::kParaperspective) {
      // (59)-(63): G k = H with m~ = sqrt(1 + x^2) m / |m|, n~ = sqrt(1 + y^2) n / |n|.
      const Eigen::Vector3d mt = std::sqrt(1.0 + x * x) * m.normalized();
      const Eigen::Vector3d nt = std::sqrt(1.0 + y * y) * n.normalized();
      Eigen::Matrix3d g;
      g.row(0) = mt.cross(nt).transpose();
      g.row(1) = mt.transpose();
      g.row(2) = nt.transpose();
      const Eigen::Vector3d h(1.0, -x, -y);
      const Eigen::Vector3d kv = g.colPivHouseholderQr().solve(h);
      axes.row(0) = nt.cross(kv).transpose();
      axes.row(1) = kv.cross(mt).transpose();
      axes.row(2) = kv.transpose();
      // (53): 1 / z^2 = |m|^2 / (1 + x^2) = |n|^2 / (1 + y^2); the two are averaged.
      z = 1.0 / std::sqrt(0.5 * (m.squaredNorm() / (1.0 + x * x) + n.squaredNorm() / (1.0 + y * y)));
    } else {
      const Eigen::Vector3d i = m.normalized(), j = n.normalized();
      axes.row(0) = i.transpose();
      axes.row(1) = j.transpose();
      axes.row(2) = i.cross(j).normalized().transpose();
      if (model == ProjectionModel::kScaledOrthographic) z = 2.0 / (m.norm() + n.norm());  // (18)
    }
    rotations[static_cast<std::size_t>(k)] = NearestRotation(axes);
    // The centroid (world origin) in camera coordinates: (x z, y z, z) from (30)-(31); the
    // orthographic model knows no depth.
    translations[static_cast<std::size_t>(k)] =
        std::isfinite(z) ? Eigen::Vector3d(x * z, y * z, z) : Eigen::Vector3d(x, y, 0.0);
    out.depth.push_back(z);
  }
  // World axes aligned with the first camera.
  const Eigen::Matrix3d first = rotations.front();
  for (int k = 0; k < frames; ++k) {
    out.cam_from_world.emplace_back(Eigen::Matrix3d(rotations[static_cast<std::size_t>(k)] * first.transpose()),
                                    translations[static_cast<std::size_t>(k)]);
  }
  out.points = first * points;
  return out;
}

// Perspective reprojection RMS of a reconstruction's cameras against the block (normalized
// coordinates), after re-triangulating every point under perspective with those cameras (linear
// least squares, (u r3 - r1) X = u t3 - t1 and likewise for v). Comparing the paraperspective
// points directly barely separates the two mirror solutions (their perspective error differs at
// second order, below the paraperspective approximation's own error); the best perspective points
// for each set of cameras do.
double PerspectiveRms(const EuclideanReconstruction& r, const MeasurementBlock& block) {
  Eigen::Matrix3Xd points = r.points;
  for (int p = 0; p < block.points(); ++p) {
    Eigen::Matrix3d normal = Eigen::Matrix3d::Zero();
    Eigen::Vector3d rhs = Eigen::Vector3d::Zero();
    for (int f = 0; f < block.frames(); ++f) {
      const double c = block.confidence(f, p);
      if (!(c > 0.0)) continue;
      const Eigen::Matrix3d rot = r.cam_from_world[static_cast<std::size_t>(f)].rotation_matrix();
      const Eigen::Vector3d& t = r.cam_from_world[static_cast<std::size_t>(f)].translation();
      for (int axis = 0; axis < 2; ++axis) {
        const double obs = axis == 0 ? block.u(f, p) : block.v(f, p);
        const Eigen::Vector3d row = obs * rot.row(2).transpose() - rot.row(axis).transpose();
        const double b = t(axis) - obs * t(2);
        normal += c * c * row * row.transpose();
        rhs += c * c * b * row;
      }
    }
    const Eigen::LDLT<Eigen::Matrix3d> ldlt(normal);
    if (ldlt.info() == Eigen::Success && std::abs(normal.determinant()) > 1e-300) points.col(p) = ldlt.solve(rhs);
  }
  double sum = 0.0, weight = 0.0;
  for (int f = 0; f < block.frames(); ++f) {
    const Pose& pose = r.cam_from_world[static_cast<std::size_t>(f)];
    for (int p = 0; p < block.points(); ++p) {
      const double c = block.confidence(f, p);
      if (!(c > 0.0)) continue;
      const Eigen::Vector3d x = pose * points.col(p).eval();
      double e2;
      if (x.z() <= 1e-9) {
        e2 = 1e6;  // behind the camera: this interpretation is wrong for this point
      } else {
        e2 = (x.head<2>() / x.z() - Eigen::Vector2d(block.u(f, p), block.v(f, p))).squaredNorm();
      }
      sum += c * c * e2;
      weight += c * c;
    }
  }
  return weight > 0.0 ? std::sqrt(sum / weight) : 0.0;
}

// 2.3.7: rank-deficient M^ S^: a planar scene, or motion without rotation out of the image
// plane. Under the latter every frame is a similarity of the first; under the former, a general
// 2D affinity. Decide from the 2x2 per-frame blocks of the rank-2 motion.
NormalizationStatus ClassifyRankDeficiency(const AffineFactorization& f) {
  const Eigen::MatrixXd product = f.motion * f.shape;
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(product, Eigen::ComputeThinU);
  const Eigen::MatrixXd m2 = svd.matrixU().leftCols(2) * svd.singularValues().head(2).asDiagonal();
  const int frames = f.frames();
  Eigen::Matrix2d first;
  first << m2.row(0), m2.row(frames);
  if (std::abs(first.determinant()) < 1e-12 * first.squaredNorm()) return NormalizationStatus::kPlanarScene;
  const Eigen::Matrix2d inverse = first.inverse();
  double worst = 0.0;
  for (int k = 1; k < frames; ++k) {
    Eigen::Matrix2d b;
    b << m2.row(k), m2.row(frames + k);
    const Eigen::Matrix2d rel = b * inverse;
    const double similar = std::hypot(0.5 * (rel(0, 0) + rel(1, 1)), 0.5 * (rel(0, 1) - rel(1, 0)));
    const double other = std::hypot(0.5 * (rel(0, 0) - rel(1, 1)), 0.5 * (rel(0, 1) + rel(1, 0)));
    worst = std::max(worst, other / std::max(similar, 1e-300));
  }
  return worst < 0.02 ? NormalizationStatus::kInsufficientRotation : NormalizationStatus::kPlanarScene;
}

}  // namespace

const char* ProjectionModelName(ProjectionModel model) {
  switch (model) {
    case ProjectionModel::kOrthographic: return "orthographic";
    case ProjectionModel::kScaledOrthographic: return "scaled orthographic";
    case ProjectionModel::kParaperspective: return "paraperspective";
  }
  return "unknown";
}

const char* NormalizationStatusName(NormalizationStatus status) {
  switch (status) {
    case NormalizationStatus::kOk: return "ok";
    case NormalizationStatus::kSolvedForADirectly: return "Q not positive definite; A solved directly";
    case NormalizationStatus::kInsufficientRotation: return "insufficient rotation";
    case NormalizationStatus::kPlanarScene: return "planar scene";
    case NormalizationStatus::kFailed: return "failed";
    case NormalizationStatus::kApproximate: return "degenerate constraints; motion from the clamped Q (approximate)";
  }
  return "unknown";
}

AffineFactorization AffineFactorization::FromSolution(const LowRankSolution& solution) {
  AffineFactorization f;
  f.motion = solution.a;
  f.shape = solution.s.transpose();
  f.translation = solution.t.size() > 0 ? solution.t : Eigen::VectorXd::Zero(solution.a.rows());
  return f;
}

bool NormalizationOptions::IsValid(std::string* error) const {
  if (!(rank_deficiency_threshold >= 0.0 && rank_deficiency_threshold < 1.0)) {
    if (error) *error = "rank_deficiency_threshold must be in [0, 1)";
    return false;
  }
  return true;
}

Expected<EuclideanReconstruction> Normalize(const AffineFactorization& input, const MeasurementBlock* block,
                                            const NormalizationOptions& options, NormalizationSummary* summary) {
  NormalizationSummary s;
  s.model = options.model;
  auto finish = [&](NormalizationStatus status, const std::string& message) {
    s.status = status;
    s.message = message;
    if (summary) *summary = s;
  };
  const int frames = input.frames();
  if (input.motion.cols() != 3 || input.shape.rows() != 3 || input.motion.rows() != 2 * frames ||
      input.translation.size() != 2 * frames || frames < 2 || input.shape.cols() < 4) {
    finish(NormalizationStatus::kFailed, "need a 2F x 3 motion (F >= 2), a 3 x P shape (P >= 4) and 2F translations");
    return Status(StatusCode::kNumerical, s.message);
  }
  if (!input.motion.allFinite() || !input.shape.allFinite() || !input.translation.allFinite()) {
    finish(NormalizationStatus::kFailed, "the factorization is not finite");
    return Status(StatusCode::kNumerical, s.message);
  }
  // Poelman's world origin is the points' centroid, so that T holds the centroid's image (49).
  AffineFactorization f = input;
  const Eigen::Vector3d centroid = f.shape.rowwise().mean();
  f.shape.colwise() -= centroid;
  f.translation += f.motion * centroid;

  // Singular values of M^ S^ from the 3x3 core of the two QR factors.
  const Eigen::HouseholderQR<Eigen::MatrixXd> qm(f.motion), qs(f.shape.transpose());
  const Eigen::Matrix3d rm = qm.matrixQR().topRows(3).triangularView<Eigen::Upper>();
  const Eigen::Matrix3d rs = qs.matrixQR().topRows(3).triangularView<Eigen::Upper>();
  const Eigen::Vector3d sv = Eigen::JacobiSVD<Eigen::Matrix3d>(rm * rs.transpose()).singularValues();
  s.singular_values << sv, 0.0;
  if (!(sv(1) > 0.0) || (sv(2) < options.rank_deficiency_threshold * sv(1) && !options.approximate_when_degenerate)) {
    const NormalizationStatus why = ClassifyRankDeficiency(f);
    finish(why, why == NormalizationStatus::kPlanarScene
                    ? "the points lie (nearly) on a plane: sigma3/sigma2 = " + std::to_string(sv(2) / sv(1))
                    : "the camera (nearly) only rotates about its optical axis: sigma3/sigma2 = " +
                          std::to_string(sv(2) / sv(1)));
    return Status(StatusCode::kNumerical, s.message);
  }

  Eigen::MatrixXd c;
  Eigen::VectorXd d;
  MetricConstraints(f, options.model, &c, &d);
  const Vector6d q = c.colPivHouseholderQr().solve(d);
  const Eigen::Matrix3d qmat = SymmetricFromVector(q);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig(qmat);
  s.q_eigenvalues = eig.eigenvalues();
  Eigen::Matrix3d a;
  NormalizationStatus status = NormalizationStatus::kOk;
  if (eig.eigenvalues().minCoeff() > 1e-12 * std::abs(eig.eigenvalues().maxCoeff())) {
    a = eig.eigenvectors() * eig.eigenvalues().cwiseSqrt().asDiagonal();
  } else {
    // Start from Q with its non-positive eigenvalues clamped, then solve for A itself.
    const Eigen::Vector3d clamped = eig.eigenvalues().cwiseMax(1e-6 * std::abs(eig.eigenvalues().maxCoeff()));
    const Eigen::Matrix3d from_clamped = eig.eigenvectors() * clamped.cwiseSqrt().asDiagonal();
    a = SolveForADirectly(c, d, from_clamped);
    status = NormalizationStatus::kSolvedForADirectly;
    const Eigen::Vector3d asv = Eigen::JacobiSVD<Eigen::Matrix3d>(a).singularValues();
    if (asv(2) < 1e-3 * asv(0) && options.approximate_when_degenerate) {
      // Keep the third axis: the clamped Q with its small eigenvalues raised to a tenth of the
      // largest, so that the perspective refinement has all three dimensions to work with.
      const Eigen::Vector3d raised = eig.eigenvalues().cwiseMax(0.1 * std::abs(eig.eigenvalues().maxCoeff()));
      a = eig.eigenvectors() * raised.cwiseSqrt().asDiagonal();
      status = NormalizationStatus::kApproximate;
    } else if (asv(2) < 1e-3 * asv(0)) {
      // The best A is singular: the constraints cannot see the third dimension (2.3.7).
      const NormalizationStatus why = ClassifyRankDeficiency(f);
      finish(why, std::string("Q has eigenvalues <= 0 and the best A is singular: ") + NormalizationStatusName(why));
      return Status(StatusCode::kNumerical, s.message);
    }
  }
  s.metric_residual = ConstraintRms(c, d, a * a.transpose());

  EuclideanReconstruction best = RecoverMotion(f, a, options.model);
  if (block && options.resolve_depth_reversal && options.model != ProjectionModel::kOrthographic) {
    // 2.3.8: A diag(1, 1, -1) satisfies the constraints equally; perspective effects decide.
    const Eigen::Matrix3d mirror = a * Eigen::Vector3d(1.0, 1.0, -1.0).asDiagonal();
    EuclideanReconstruction other = RecoverMotion(f, mirror, options.model);
    s.reprojection_rms = PerspectiveRms(best, *block);
    s.mirrored_reprojection_rms = PerspectiveRms(other, *block);
    if ((s.mirrored_reprojection_rms < s.reprojection_rms) != options.take_rejected_mirror) {
      std::swap(best, other);
      std::swap(s.reprojection_rms, s.mirrored_reprojection_rms);
      s.depth_reversed = true;
    }
  }
  finish(status, status == NormalizationStatus::kOk ? "" : "Q was not positive definite");
  return best;
}

}  // namespace parasight::reconstruction
