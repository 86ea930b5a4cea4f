#include "parasight/reconstruction/view_control.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Dense>
#include <Eigen/Geometry>

#include "parasight/reconstruction/resection.h"

namespace parasight::reconstruction {
namespace {

// The paper's parameters: p^ = R_q (p + u), so u is minus the camera centre.
struct Camera {
  double f;
  Eigen::Vector3d u;
  Eigen::Quaterniond q;
};

}  // namespace

Expected<ViewControlSummary> SolveView(const Intrinsics& camera, const Pose& start, const std::vector<ViewGoal>& goals,
                                       const ViewControlOptions& options) {
  if (goals.empty()) return InvalidArgument("view control: no goals");
  std::string why;
  if (!camera.IsValid(&why)) return InvalidArgument("view control: " + why);
  if (!options.IsValid(&why)) return InvalidArgument("view control: " + why);
  const double aspect = camera.fy / camera.fx;
  Camera x{camera.fx, start.rotation().conjugate() * start.translation(), start.rotation()};
  const auto m = goals.size();

  // Goals relative to the principal point, in the solver's (f x/z, a f y/z) coordinates.
  std::vector<Eigen::Vector2d> targets(m);
  std::vector<double> depths;
  for (std::size_t i = 0; i < m; ++i) {
    targets[i] = goals[i].pixel - Eigen::Vector2d(camera.cx, camera.cy);
    const double z = (x.q * (goals[i].point + x.u)).z();
    if (!(z > 1e-9)) return InvalidArgument("view control: goal " + std::to_string(i) + " is behind the starting camera");
    if (!(goals[i].weight > 0)) return InvalidArgument("view control: goal weights must be positive");
    depths.push_back(z);
  }
  std::nth_element(depths.begin(), depths.begin() + static_cast<std::ptrdiff_t>(m / 2), depths.end());
  const double depth = depths[m / 2];

  ViewControlSummary summary;
  summary.goals = static_cast<int>(m);
  summary.under_constrained = 2 * m < 7;
  summary.focal_released = options.release_focal && m < 4;
  const int columns = summary.focal_released ? 7 : 6;
  Eigen::VectorXd column_weight(columns);
  if (summary.focal_released) {
    column_weight << x.f, depth, depth, depth, 1, 1, 1;
  } else {
    column_weight << depth, depth, depth, 1, 1, 1;
  }

  // Row-weighted residuals F and the per-goal errors in pixels.
  auto evaluate = [&](const Camera& c, Eigen::VectorXd* r, double* max_px) {
    const Eigen::Matrix3d R = c.q.toRotationMatrix();
    double cost = 0, worst = 0;
    for (std::size_t i = 0; i < m; ++i) {
      const Eigen::Vector3d p = R * (goals[i].point + c.u);
      Eigen::Vector2d e(c.f * p.x() / p.z() - targets[i].x(), aspect * c.f * p.y() / p.z() - targets[i].y());
      if (!(p.z() > 1e-9)) e = Eigen::Vector2d::Constant(1e6);  // a step through a goal: never taken
      worst = std::max(worst, e.norm());
      const double w = std::sqrt(goals[i].weight);
      if (r) r->segment<2>(static_cast<Eigen::Index>(2 * i)) = w * e;
      cost += goals[i].weight * e.squaredNorm();
    }
    if (max_px) *max_px = worst;
    return cost;
  };

  Eigen::VectorXd r(static_cast<Eigen::Index>(2 * m));
  double worst = 0;
  double cost = evaluate(x, &r, &worst);
  Eigen::MatrixXd J(static_cast<Eigen::Index>(2 * m), columns);
  double lambda = options.damping;
  for (int iteration = 0; iteration < options.max_iterations && worst > options.tolerance_px; ++iteration) {
    const Eigen::Matrix3d R = x.q.toRotationMatrix();
    for (std::size_t i = 0; i < m; ++i) {
      const Eigen::Matrix<double, 2, 7> block = ThroughTheLensJacobian(x.f, aspect, R, x.u, goals[i].point);
      const auto row = static_cast<Eigen::Index>(2 * i);
      const double w = std::sqrt(goals[i].weight);
      if (summary.focal_released) {
        J.block<2, 7>(row, 0) = w * block;
      } else {
        J.block<2, 6>(row, 0) = w * block.rightCols<6>();
      }
    }
    const Eigen::MatrixXd Jw = J * column_weight.asDiagonal();  // D_r J D_c (eq. 31)
    const Eigen::MatrixXd JtJ = Jw.transpose() * Jw;
    const Eigen::VectorXd Jtr = Jw.transpose() * r;
    const double scale_of_diagonal = std::max(JtJ.diagonal().mean(), 1e-300);
    // (J^T J + lambda I)^-1 J^T tends to the pseudo-inverse as lambda -> 0: the least-squares step
    // of least weighted size, the minimum-change camera when the goals leave freedom. A step that
    // increases the error even with its second-order correction is tried again with more damping
    // (Levenberg-Marquardt), which shortens it along the weakly constrained directions first.
    Camera next = x;
    double next_cost = cost, next_worst = worst;
    bool accepted = false;
    auto apply = [&](const Eigen::VectorXd& dx) {
      Camera c = x;
      int k = 0;
      if (summary.focal_released) c.f = x.f + dx(k++);
      c.u = x.u + dx.segment<3>(k);
      c.q = (ExpHalf(dx.segment<3>(k + 3)) * x.q).normalized();
      return c;
    };
    for (int retry = 0; retry <= options.max_halvings && !accepted; ++retry) {
      Eigen::MatrixXd normal = JtJ;
      normal.diagonal().array() += lambda * scale_of_diagonal;
      const auto solver = normal.ldlt();
      const Eigen::VectorXd dy = -solver.solve(Jtr);
      Eigen::VectorXd dx = column_weight.asDiagonal() * dy;
      // The goals' weakly constrained direction is a curved valley (a dolly and a zoom that keep
      // the points nearly where they are): the straight Gauss-Newton step overshoots it and, damped,
      // crawls along it. A second-order correction along the step (geodesic acceleration,
      // Transtrum & Sethna 2012) follows the curve: a = -J^+ r''(v), from one more evaluation
      // of the residuals a short way along v, taken while it stays under 3/4 of the step.
      {
        const double h = 0.1;  // along the step, for the finite difference
        Eigen::VectorXd rh(r.size());
        evaluate(apply(h * dx), &rh, nullptr);
        const Eigen::VectorXd second = (2.0 / h) * ((rh - r) / h - Jw * dy);
        const Eigen::VectorXd da = -solver.solve(Jw.transpose() * second);  // in D_c's units, as dy
        if (da.norm() < options.max_acceleration_ratio * dy.norm()) dx += 0.5 * (column_weight.asDiagonal() * da);
      }
      next = apply(dx);
      accepted = next.f > 0 && (next_cost = evaluate(next, nullptr, &next_worst)) < cost;
      lambda = accepted ? std::max(options.damping, lambda * 0.1) : lambda * 10;
    }
    if (!accepted) next_cost = cost;
    summary.iterations = iteration + 1;
    if (!(next_cost < cost)) break;  // no step helps: the least-squares optimum
    x = next;
    cost = evaluate(x, &r, &worst);
  }

  double squared = 0;
  {
    const Eigen::Matrix3d R = x.q.toRotationMatrix();
    for (std::size_t i = 0; i < m; ++i) {
      const Eigen::Vector3d p = R * (goals[i].point + x.u);
      squared += Eigen::Vector2d(x.f * p.x() / p.z() - targets[i].x(), aspect * x.f * p.y() / p.z() - targets[i].y()).squaredNorm();
    }
  }
  summary.max_error_px = worst;
  summary.rms_error_px = std::sqrt(squared / static_cast<double>(m));
  summary.reached = worst <= options.tolerance_px;
  summary.focal_px = x.f;
  summary.cam_from_world = Pose(x.q, x.q * x.u);
  // The change in D_c's units: rotation angle, centre shift over the depth, relative focal change.
  const Eigen::Vector3d centre_shift = (start.rotation().conjugate() * start.translation()) - x.u;
  const double angle = start.rotation().angularDistance(x.q);
  summary.weighted_change = std::sqrt(angle * angle + centre_shift.squaredNorm() / (depth * depth) +
                                      (summary.focal_released ? std::pow((x.f - camera.fx) / camera.fx, 2) : 0.0));
  return summary;
}

bool ViewControlOptions::IsValid(std::string* error) const {
  if (max_iterations >= 1 && tolerance_px > 0 && damping >= 0 && max_halvings >= 0 && max_acceleration_ratio >= 0) return true;
  if (error) *error = "max_iterations must be at least 1, tolerance_px positive, damping, max_halvings and max_acceleration_ratio >= 0";
  return false;
}

}  // namespace parasight::reconstruction
