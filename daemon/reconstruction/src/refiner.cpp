#include "parasight/reconstruction/refiner.h"

#include "ceres_logging.h"

#include "parasight/reconstruction/reprojection.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>

#include <ceres/ceres.h>
#include <ceres/product_manifold.h>

namespace parasight::reconstruction {
namespace {

// Intrinsics as one parameter block: focal (fx), cx, cy, then the lens model's coefficients
// (reprojection.h). fy = aspect * fx with the aspect held at its initial value.
constexpr int kIntrinsicsSize = kIntrinsicsParameters;

// A camera is one parameter block (rotation and translation together): the Schur complement then
// has one cell per pair of cameras sharing a point instead of four, and Ceres locks and fills each
// cell once per point.
constexpr int kPoseSize = 7;

// The residual of one observation with analytic Jacobians (reprojection.h; checked against finite
// differences in refiner_test.cpp).
class ReprojectionCost final : public ceres::SizedCostFunction<2, kPoseSize, 3, kIntrinsicsSize> {
 public:
  ReprojectionCost(const Eigen::Vector2d& pixel, double weight, double aspect, DistortionModel model)
      : pixel_(pixel), weight_(weight), aspect_(aspect), model_(model) {}

  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    const ReprojectionInput in{parameters[0], parameters[1], parameters[2], pixel_, weight_, aspect_, model_};
    (void)EvaluateReprojection(in, residuals, jacobians ? jacobians[0] : nullptr, jacobians ? jacobians[1] : nullptr,
                               jacobians ? jacobians[2] : nullptr);
    return true;
  }

 private:
  Eigen::Vector2d pixel_;
  double weight_;
  double aspect_;
  DistortionModel model_;
};

struct Blocks {
  std::vector<std::array<double, kPoseSize>> poses;  // qx, qy, qz, qw, tx, ty, tz
  std::vector<std::array<double, 3>> points;
  std::vector<std::array<double, kIntrinsicsSize>> intrinsics;
};

// Which lens coefficients a released refinement estimates: Poelman's kappa, the fisheye's four, and
// Brown's k1 and k2 (the two a few hundred tracks determine) plus any others the calibration set.
std::array<bool, kMaxDistortionCoefficients> ReleasedCoefficients(const Intrinsics& k) {
  std::array<bool, kMaxDistortionCoefficients> free{};
  const DistortionCoefficients d = k.Coefficients();
  for (int c = 0; c < k.CoefficientCount(); ++c) {
    const auto i = static_cast<std::size_t>(c);
    free[i] = k.model != DistortionModel::kBrown || c < 2 || d[i] != 0.0;
  }
  return free;
}

Blocks Load(const BundleProblem& p) {
  Blocks b;
  for (const BundleCamera& c : p.cameras) {
    const Eigen::Quaterniond q = c.cam_from_world.rotation().normalized();
    const Eigen::Vector3d& t = c.cam_from_world.translation();
    b.poses.push_back({q.x(), q.y(), q.z(), q.w(), t.x(), t.y(), t.z()});
  }
  for (const BundlePoint& point : p.points) b.points.push_back({point.position.x(), point.position.y(), point.position.z()});
  for (const Intrinsics& k : p.intrinsics) {
    std::array<double, kIntrinsicsSize> x{k.fx, k.cx, k.cy};
    const DistortionCoefficients d = k.Coefficients();
    std::copy(d.begin(), d.end(), x.begin() + 3);
    b.intrinsics.push_back(x);
  }
  return b;
}

void Store(const Blocks& b, BundleProblem* p) {
  for (std::size_t i = 0; i < p->cameras.size(); ++i) {
    const auto& x = b.poses[i];
    p->cameras[i].cam_from_world = Pose(Eigen::Quaterniond(x[3], x[0], x[1], x[2]).normalized(), Eigen::Vector3d(x[4], x[5], x[6]));
  }
  for (std::size_t i = 0; i < p->points.size(); ++i) {
    p->points[i].position = Eigen::Vector3d(b.points[i][0], b.points[i][1], b.points[i][2]);
  }
  for (std::size_t i = 0; i < p->intrinsics.size(); ++i) {
    Intrinsics& k = p->intrinsics[i];
    const double aspect = k.fy / k.fx;
    k.fx = b.intrinsics[i][0];
    k.fy = aspect * k.fx;
    k.cx = b.intrinsics[i][1];
    k.cy = b.intrinsics[i][2];
    k.SetCoefficients(b.intrinsics[i].data() + 3);
  }
}

double Rms(const BundleProblem& p) {
  double sum = 0;
  int n = 0;
  for (const BundleObservation& o : p.observations) {
    if (o.dropped) continue;
    const double e = ReprojectionError(p, o);
    if (!std::isfinite(e)) continue;
    sum += e * e;
    ++n;
  }
  return n ? std::sqrt(sum / n) : 0;
}

// Why the intrinsics a released refinement reached are not a camera (empty when they are): the focal
// length more than a factor of four from where this refinement started (a guessed focal length
// moves by up to two per release: the dinosaur's 772 -> 1585 -> 2069 px), or a lens that folds
// before the image's corners (its radial map must grow out to every pixel).
std::string ImplausibleRelease(const Intrinsics& before, const Intrinsics& after) {
  std::string why;
  if (!after.IsValid(&why)) return why;
  if (!(after.fx > 0.25 * before.fx && after.fx < 4.0 * before.fx)) {
    return "the focal length went from " + std::to_string(before.fx) + " to " + std::to_string(after.fx) + " px";
  }
  if (after.width > 0 && after.height > 0) {
    const double dx = std::max(after.cx, after.width - 1 - after.cx) / after.fx;
    const double dy = std::max(after.cy, after.height - 1 - after.cy) / after.fy;
    if (std::hypot(dx, dy) > after.ValidDistortedRadius()) return "the lens model folds inside the image";
  }
  return {};
}

}  // namespace

double ReprojectionError(const BundleProblem& problem, const BundleObservation& o) {
  const BundleCamera& camera = problem.cameras[static_cast<std::size_t>(o.camera)];
  const Eigen::Vector3d c = camera.cam_from_world.rotation() * problem.points[static_cast<std::size_t>(o.point)].position +
                            camera.cam_from_world.translation();
  if (!(c.z() > 0)) return std::nan("");
  return (problem.intrinsics[static_cast<std::size_t>(camera.intrinsics)].Project(c) - o.pixel).norm();
}

bool RefinerOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "refiner: " + why;
    return false;
  };
  if (!(huber_px >= 0)) return fail("huber_px must be >= 0 (0: plain least squares)");
  if (max_iterations < 0) return fail("max_iterations must be >= 0");
  if (!(pre_release_function_tolerance > 0 && pre_release_function_tolerance < 1)) {
    return fail("pre_release_function_tolerance must be in (0, 1)");
  }
  if (!(outlier_factor >= 0) || !(outlier_px >= 0)) return fail("outlier_factor and outlier_px must be >= 0 (0: no rejection)");
  if (threads < 1) return fail("threads must be at least 1");
  if (dense_schur_max_cameras < 0 || iterative_schur_min_cameras < 0 || iterative_schur_always_min_cameras < 0 ||
      !(iterative_schur_min_observations_per_point >= 0)) {
    return fail("the linear solver thresholds must be >= 0");
  }
  return true;
}

Expected<RefinerSummary> Refine(BundleProblem* problem, const RefinerOptions& options) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  for (const BundleCamera& c : problem->cameras) {
    if (c.intrinsics < 0 || c.intrinsics >= static_cast<int>(problem->intrinsics.size())) {
      return InvalidArgument("refiner: camera intrinsics index out of range");
    }
  }
  for (const Intrinsics& k : problem->intrinsics) {
    std::string why;
    if (!k.IsValid(&why)) return InvalidArgument("refiner: " + why);
  }
  for (const BundleObservation& o : problem->observations) {
    if (o.camera < 0 || o.camera >= static_cast<int>(problem->cameras.size()) || o.point < 0 ||
        o.point >= static_cast<int>(problem->points.size()) || !(o.confidence >= 0)) {
      return InvalidArgument("refiner: observation refers to a missing camera or point, or has a negative confidence");
    }
  }
  const auto start = std::chrono::steady_clock::now();
  RefinerSummary summary;
  summary.initial_rms_px = Rms(*problem);
  double max_confidence = 0;
  for (const BundleObservation& o : problem->observations) max_confidence = std::max(max_confidence, o.confidence);

  Blocks blocks = Load(*problem);
  // Whether any intrinsic is refined: then shape and motion are solved first with them held.
  const bool release = options.refine_focal || options.refine_principal_point || options.refine_distortion;
  auto solve = [&](bool release_intrinsics) {
    ceres::Problem::Options problem_options;
    problem_options.manifold_ownership = ceres::TAKE_OWNERSHIP;
    problem_options.loss_function_ownership = ceres::TAKE_OWNERSHIP;
    ceres::Problem ceres_problem(problem_options);
    std::vector<bool> camera_used(problem->cameras.size(), false), intrinsics_used(problem->intrinsics.size(), false);
    for (const BundleObservation& o : problem->observations) {
      if (o.dropped) continue;
      const auto ci = static_cast<std::size_t>(o.camera);
      const auto ki = static_cast<std::size_t>(problem->cameras[ci].intrinsics);
      const Intrinsics& k = problem->intrinsics[ki];
      const double weight = max_confidence > 0 ? std::sqrt(o.confidence / max_confidence) : 1.0;
      auto* cost = new ReprojectionCost(o.pixel, weight, k.fy / k.fx, k.model);
      ceres::LossFunction* loss = options.huber_px > 0 ? new ceres::HuberLoss(options.huber_px) : nullptr;
      ceres_problem.AddResidualBlock(cost, loss, blocks.poses[ci].data(), blocks.points[static_cast<std::size_t>(o.point)].data(),
                                     blocks.intrinsics[ki].data());
      camera_used[ci] = true;
      intrinsics_used[ki] = true;
    }
    if (ceres_problem.NumResidualBlocks() == 0) return true;  // nothing seen: nothing to move
    for (std::size_t i = 0; i < problem->cameras.size(); ++i) {
      if (!camera_used[i]) continue;
      ceres_problem.SetManifold(blocks.poses[i].data(), new ceres::ProductManifold<ceres::EigenQuaternionManifold, ceres::EuclideanManifold<3>>(
                                                             ceres::EigenQuaternionManifold(), ceres::EuclideanManifold<3>()));
      if (problem->cameras[i].fixed) ceres_problem.SetParameterBlockConstant(blocks.poses[i].data());
    }
    for (std::size_t i = 0; i < problem->points.size(); ++i) {
      if (problem->points[i].fixed && ceres_problem.HasParameterBlock(blocks.points[i].data())) {
        ceres_problem.SetParameterBlockConstant(blocks.points[i].data());
      }
    }
    for (std::size_t i = 0; i < problem->intrinsics.size(); ++i) {
      if (!intrinsics_used[i]) continue;
      double* k = blocks.intrinsics[i].data();
      std::vector<int> held;
      if (!release_intrinsics || !options.refine_focal) held.push_back(0);
      if (!release_intrinsics || !options.refine_principal_point) {
        held.push_back(1);
        held.push_back(2);
      }
      const std::array<bool, kMaxDistortionCoefficients> free = ReleasedCoefficients(problem->intrinsics[i]);
      for (int c = 0; c < kMaxDistortionCoefficients; ++c) {
        if (!release_intrinsics || !options.refine_distortion || !free[static_cast<std::size_t>(c)]) held.push_back(3 + c);
      }
      if (held.size() == kIntrinsicsSize) {
        ceres_problem.SetParameterBlockConstant(k);
      } else if (!held.empty()) {
        ceres_problem.SetManifold(k, new ceres::SubsetManifold(kIntrinsicsSize, held));
      }
    }
    int variable_cameras = 0;
    for (std::size_t i = 0; i < problem->cameras.size(); ++i) variable_cameras += camera_used[i] && !problem->cameras[i].fixed;
    const int points_used = ceres_problem.NumParameterBlocks() - static_cast<int>(std::count(camera_used.begin(), camera_used.end(), true)) -
                            static_cast<int>(std::count(intrinsics_used.begin(), intrinsics_used.end(), true));
    const double views_per_point = points_used > 0 ? ceres_problem.NumResidualBlocks() / static_cast<double>(points_used) : 0.0;
    ceres::Solver::Options solver;
    // A block's few dozen cameras make a reduced camera system of a few hundred unknowns, which a
    // dense Cholesky solves faster than the sparse Schur machinery is assembled (whose per-cell
    // locks and block-structure maps cost a fifth of a replay's time).
    solver.linear_solver_type =
        variable_cameras <= options.dense_schur_max_cameras ? ceres::DENSE_SCHUR : ceres::SPARSE_SCHUR;
    if ((variable_cameras >= options.iterative_schur_min_cameras && views_per_point >= options.iterative_schur_min_observations_per_point) ||
        variable_cameras >= options.iterative_schur_always_min_cameras) {
      solver.linear_solver_type = ceres::ITERATIVE_SCHUR;
      solver.preconditioner_type = ceres::SCHUR_JACOBI;
    }
    solver.max_num_iterations = options.max_iterations;
    solver.num_threads = options.threads;
    solver.logging_type = ceres::SILENT;
    // Before a release the solve only has to bring shape and motion near their optimum; the
    // solve with the intrinsics free goes on from there.
    if (release && !release_intrinsics) solver.function_tolerance = options.pre_release_function_tolerance;
    ceres::Solver::Summary report;
    detail::QuietCeresWarnings();
    ceres::Solve(solver, &ceres_problem, &report);
    summary.iterations += static_cast<int>(report.iterations.size());
    summary.converged = report.termination_type == ceres::CONVERGENCE;
    summary.termination = ceres::TerminationTypeToString(report.termination_type);
    summary.termination_message = report.message;
    summary.linear_solver = ceres::LinearSolverTypeToString(report.linear_solver_type_used);
    if (summary.solves++ == 0) summary.initial_cost = report.initial_cost;
    summary.final_cost = report.final_cost;
    return report.IsSolutionUsable();
  };

  if (!solve(false)) return Status(StatusCode::kNumerical, "refiner: Ceres found no usable solution");
  Store(blocks, problem);
  bool released = false;
  // The state before the release, for a release the outlier pass below makes implausible.
  std::vector<Intrinsics> held_intrinsics;
  Blocks held_blocks;
  // A released solution whose intrinsics are no longer a plausible lens is refused: the state
  // before the release comes back. True when it was refused.
  auto refuse_if_implausible = [&] {
    std::string why;
    for (std::size_t i = 0; i < problem->intrinsics.size() && why.empty(); ++i) why = ImplausibleRelease(held_intrinsics[i], problem->intrinsics[i]);
    if (why.empty()) return false;
    blocks = held_blocks;
    Store(blocks, problem);
    released = summary.intrinsics_released = false;
    summary.release_refused = why;
    return true;
  };
  if (release) {
    // Shape and motion have converged with the intrinsics fixed; only now let them move. A lens
    // whose coefficients can bend any ray anywhere has a degenerate optimum (the focal length near
    // zero, every point far off-axis, the polynomial doing the projecting): such a result is
    // refused and the solution with the intrinsics held kept.
    held_intrinsics = problem->intrinsics;
    held_blocks = blocks;
    if (!solve(true)) return Status(StatusCode::kNumerical, "refiner: Ceres failed once the intrinsics were released");
    Store(blocks, problem);
    if (!refuse_if_implausible()) summary.intrinsics_released = released = true;
  }
  if (options.outlier_factor > 0) {
    std::vector<double> errors;
    for (const BundleObservation& o : problem->observations) {
      if (!o.dropped) errors.push_back(ReprojectionError(*problem, o));
    }
    std::vector<double> sorted = errors;
    std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(sorted.size() / 2), sorted.end());
    const double median = sorted.empty() ? 0 : sorted[sorted.size() / 2];
    const double threshold = std::max(options.outlier_px, options.outlier_factor * median);
    int dropped = 0;
    for (BundleObservation& o : problem->observations) {
      if (o.dropped) continue;
      const double e = ReprojectionError(*problem, o);
      if (!std::isfinite(e) || e > threshold) {
        o.dropped = true;
        ++dropped;
      }
    }
    if (dropped > 0) {
      if (!solve(released)) return Status(StatusCode::kNumerical, "refiner: Ceres failed after dropping outliers");
      Store(blocks, problem);
      // The solve after the outliers went still has the intrinsics free, and without the views
      // that held it a lens can collapse there too: the same test, and the same refusal, then
      // the outlier-free problem solved with them held.
      if (released && refuse_if_implausible()) {
        if (!solve(false)) return Status(StatusCode::kNumerical, "refiner: Ceres failed after dropping outliers");
        Store(blocks, problem);
      }
    }
    summary.dropped = dropped;
  }
  for (const BundleObservation& o : problem->observations) summary.observations += !o.dropped;
  summary.final_rms_px = Rms(*problem);
  summary.solve_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

}  // namespace parasight::reconstruction
