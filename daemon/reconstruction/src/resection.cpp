#include "parasight/reconstruction/resection.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>

namespace parasight::reconstruction {
namespace {

struct State {
  double f;
  Eigen::Vector3d u;
  Eigen::Quaterniond q;
};

}  // namespace

Eigen::Quaterniond ExpHalf(const Eigen::Vector3d& omega) {
  // (cos |omega|/2, sin |omega|/2 * omega / |omega|).
  const double angle = omega.norm();
  if (angle < 1e-12) return Eigen::Quaterniond(1, 0.5 * omega.x(), 0.5 * omega.y(), 0.5 * omega.z()).normalized();
  const double s = std::sin(0.5 * angle) / angle;
  return Eigen::Quaterniond(std::cos(0.5 * angle), s * omega.x(), s * omega.y(), s * omega.z());
}

bool ResectionOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "resection: " + why;
    return false;
  };
  if (max_iterations < 1) return fail("max_iterations must be at least 1");
  if (!(step_tolerance > 0)) return fail("step_tolerance must be positive");
  if (fix_focal_from_points < 0) return fail("fix_focal_from_points must be >= 0");
  if (!(huber_px >= 0)) return fail("huber_px must be >= 0 (0: no robust reweighting)");
  if (min_points < 3) return fail("min_points must be at least 3 (a pose has six unknowns)");
  if (!(inlier_px > 0) || !(max_rms_px > 0)) return fail("inlier_px and max_rms_px must be positive");
  if (max_halvings < 0) return fail("max_halvings must be >= 0");
  return true;
}

Eigen::Matrix<double, 2, 7> ThroughTheLensJacobian(double f, double aspect, const Eigen::Matrix3d& rotation,
                                                   const Eigen::Vector3d& u, const Eigen::Vector3d& point) {
  const Eigen::Vector3d p = rotation * (point + u);  // p^
  const double x = p.x(), y = p.y(), z = p.z();
  Eigen::Matrix<double, 2, 7> J;
  // d h / d f (eq. 20).
  J(0, 0) = x / z;
  J(1, 0) = aspect * y / z;
  // d h / d u = dP/dp^ R (eqs. 20-21).
  for (int c = 0; c < 3; ++c) {
    J(0, 1 + c) = f * rotation(0, c) / z - f * x * rotation(2, c) / (z * z);
    J(1, 1 + c) = aspect * (f * rotation(1, c) / z - f * y * rotation(2, c) / (z * z));
  }
  // d h / d omega (eq. 22's last three columns).
  J(0, 4) = -f * x * y / (z * z);
  J(0, 5) = f + f * x * x / (z * z);
  J(0, 6) = -f * y / z;
  J(1, 4) = aspect * (-f - f * y * y / (z * z));
  J(1, 5) = aspect * (f * x * y / (z * z));
  J(1, 6) = aspect * (f * x / z);
  return J;
}

Expected<ResectionSummary> Resect(const ResectionProblem& problem, const Intrinsics& intrinsics,
                                  const Pose& initial, const ResectionOptions& options) {
  const std::size_t n = problem.points.size();
  if (problem.pixels.size() != n || (!problem.confidences.empty() && problem.confidences.size() != n)) {
    return InvalidArgument("resection: points, pixels and confidences differ in number");
  }
  std::string why;
  if (!intrinsics.IsValid(&why)) return InvalidArgument("resection: " + why);
  if (!options.IsValid(&why)) return InvalidArgument(why);
  const double aspect = intrinsics.fy / intrinsics.fx;
  State state{intrinsics.fx, initial.rotation().conjugate() * initial.translation(), initial.rotation()};

  // Observations as ideal pinhole coordinates relative to the principal point.
  std::vector<Eigen::Vector2d> targets;
  std::vector<Eigen::Vector3d> points;
  std::vector<double> weights;
  targets.reserve(n);
  double max_confidence = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (!problem.confidences.empty()) max_confidence = std::max(max_confidence, problem.confidences[i]);
  }
  for (std::size_t i = 0; i < n; ++i) {
    const std::optional<Eigen::Vector3d> ray = intrinsics.Unproject(problem.pixels[i]);
    if (!ray) continue;
    const Eigen::Vector3d in_camera = state.q * (problem.points[i] + state.u);
    if (!(in_camera.z() > 1e-9)) continue;  // behind the starting camera: no use for a local solver
    targets.emplace_back(intrinsics.fx * ray->x(), intrinsics.fx * aspect * ray->y());
    points.push_back(problem.points[i]);
    // Row weight: the square root of the relative confidence (the rows of D_r multiply residuals).
    const double c = problem.confidences.empty() || max_confidence <= 0 ? 1.0 : problem.confidences[i] / max_confidence;
    weights.push_back(std::sqrt(std::max(c, 1e-6)));
  }
  ResectionSummary summary;
  summary.points = static_cast<int>(points.size());
  summary.cam_from_world = initial;
  summary.focal = intrinsics.fx;
  if (summary.points < std::min(options.min_points, 3)) return summary;  // lost: nothing to solve with
  const bool free_focal = summary.points < options.fix_focal_from_points;
  const int columns = free_focal ? 7 : 6;

  // Column weights D_c: parameters in comparable units (pixels of focal length, scene depth of
  // translation, radians of rotation), so the step's size means something.
  std::vector<double> depths;
  for (const Eigen::Vector3d& p : points) depths.push_back((state.q * (p + state.u)).z());
  std::nth_element(depths.begin(), depths.begin() + static_cast<std::ptrdiff_t>(depths.size() / 2), depths.end());
  const double depth = std::max(depths[depths.size() / 2], 1e-9);
  Eigen::VectorXd column_weight(columns);
  if (free_focal) {
    column_weight << state.f, depth, depth, depth, 1, 1, 1;
  } else {
    column_weight << depth, depth, depth, 1, 1, 1;
  }

  auto residuals = [&](const State& s, Eigen::VectorXd* r, std::vector<double>* robust) {
    const Eigen::Matrix3d R = s.q.toRotationMatrix();
    double cost = 0;
    for (std::size_t i = 0; i < points.size(); ++i) {
      const Eigen::Vector3d p = R * (points[i] + s.u);
      Eigen::Vector2d e(s.f * p.x() / p.z() - targets[i].x(), aspect * s.f * p.y() / p.z() - targets[i].y());
      if (!(p.z() > 1e-9)) e = Eigen::Vector2d::Constant(1e6);
      double w = weights[i];
      if (options.huber_px > 0) {
        const double norm = e.norm();
        if (norm > options.huber_px) w *= std::sqrt(options.huber_px / norm);
      }
      if (robust) (*robust)[i] = w;
      if (r) r->segment<2>(static_cast<Eigen::Index>(2 * i)) = w * e;
      cost += w * w * e.squaredNorm();
    }
    return cost;
  };

  std::vector<double> robust(points.size(), 1.0);
  Eigen::VectorXd r(static_cast<Eigen::Index>(2 * points.size()));
  double cost = residuals(state, &r, &robust);
  {
    double sum = 0;
    for (std::size_t i = 0; i < points.size(); ++i) sum += (r.segment<2>(static_cast<Eigen::Index>(2 * i)) / robust[i]).squaredNorm();
    summary.initial_rms_px = std::sqrt(sum / static_cast<double>(points.size()));
  }
  Eigen::MatrixXd J(static_cast<Eigen::Index>(2 * points.size()), columns);
  for (int iteration = 0; iteration < options.max_iterations; ++iteration) {
    const Eigen::Matrix3d R = state.q.toRotationMatrix();
    for (std::size_t i = 0; i < points.size(); ++i) {
      const Eigen::Matrix<double, 2, 7> block = ThroughTheLensJacobian(state.f, aspect, R, state.u, points[i]);
      // D_r J D_c: rows by the measurement weights, columns by the parameter scales.
      const auto row = static_cast<Eigen::Index>(2 * i);
      if (free_focal) {
        J.block<2, 7>(row, 0) = robust[i] * block;
      } else {
        J.block<2, 6>(row, 0) = robust[i] * block.rightCols<6>();
      }
    }
    J = J * column_weight.asDiagonal();
    // The paper's projection method (eq. 29): the least-squares step from the normal equations,
    // with a pseudo-inverse so that a rank-deficient J (too few points) still gives the minimal step.
    const Eigen::MatrixXd JtJ = J.transpose() * J;
    const Eigen::VectorXd Jtr = J.transpose() * r;
    const Eigen::VectorXd dy = -JtJ.completeOrthogonalDecomposition().solve(Jtr);
    const Eigen::VectorXd dx = column_weight.asDiagonal() * dy;
    double scale = 1.0;
    State next = state;
    double next_cost = cost;
    for (int halving = 0; halving <= options.max_halvings; ++halving, scale *= 0.5) {
      next = state;
      int k = 0;
      if (free_focal) next.f = state.f + scale * dx(k++);
      next.u = state.u + scale * dx.segment<3>(k);
      next.q = (ExpHalf(scale * dx.segment<3>(k + 3)) * state.q).normalized();
      next_cost = residuals(next, nullptr, nullptr);
      if (next_cost <= cost) break;
    }
    summary.iterations = iteration + 1;
    if (!(next_cost <= cost)) break;  // no descent even for a tiny step: at the minimum
    state = next;
    cost = residuals(state, &r, &robust);
    if (scale * dy.norm() < options.step_tolerance) break;
  }

  const Eigen::Matrix3d R = state.q.toRotationMatrix();
  double sum = 0;
  int inliers = 0;
  for (std::size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3d p = R * (points[i] + state.u);
    if (!(p.z() > 0)) continue;
    const double e = std::hypot(state.f * p.x() / p.z() - targets[i].x(), aspect * state.f * p.y() / p.z() - targets[i].y());
    if (e <= options.inlier_px) {
      ++inliers;
      sum += e * e;
    }
  }
  summary.inliers = inliers;
  summary.rms_px = inliers > 0 ? std::sqrt(sum / inliers) : 0;
  summary.focal = state.f;
  summary.cam_from_world = Pose(state.q, state.q * state.u);
  const bool enough = inliers >= options.min_points || (free_focal && inliers == summary.points);
  summary.status = enough && summary.rms_px <= options.max_rms_px ? ResectionStatus::kTracking : ResectionStatus::kLost;
  return summary;
}

}  // namespace parasight::reconstruction
