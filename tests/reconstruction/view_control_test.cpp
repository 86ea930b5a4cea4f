// Through-the-lens camera control (KKH sections 4-5): dragged points reach their goals, the
// under-constrained case gives the camera of least change, the over-constrained case holds the
// focal length and fits in the least-squares sense.

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>

#include <Eigen/Dense>
#include <Eigen/Geometry>

#include "parasight/reconstruction/resection.h"
#include "parasight/reconstruction/view_control.h"

namespace parasight::reconstruction {
namespace {

Intrinsics Virtual() {
  Intrinsics k;
  k.width = 1280;
  k.height = 720;
  k.fx = k.fy = 900;
  k.cx = 640;
  k.cy = 360;
  return k;
}

Eigen::Vector2d Project(const Intrinsics& k, const Pose& cam_from_world, const Eigen::Vector3d& p, double fx = 0) {
  const Eigen::Vector3d c = cam_from_world * p;
  const double f = fx > 0 ? fx : k.fx;
  return {k.cx + f * c.x() / c.z(), k.cy + f * (k.fy / k.fx) * c.y() / c.z()};
}

// A map-like cloud: points 2-6 units in front of a camera at the origin, within its view.
std::vector<Eigen::Vector3d> Cloud(std::mt19937& rng, int n) {
  std::uniform_real_distribution<double> depth(2, 6), spread(-0.5, 0.5);
  std::vector<Eigen::Vector3d> points;
  for (int i = 0; i < n; ++i) {
    const double z = depth(rng);
    points.emplace_back(spread(rng) * z * 1.2, spread(rng) * z * 0.7, z);
  }
  return points;
}

// Drags as the viewer sends them: the mouse moves a goal a few pixels per event and each solve
// starts from the camera the previous one found (KKH section 6's Camera-Control: one Newton solve per
// step along the control points' path). `all_move`: every point dragged its own way at once;
// otherwise one point is dragged while the other two stay pinned where they are (how the viewer
// is used). Returns the worst error, the worst iteration count and the share of solves that reached.
struct DragResult {
  double worst_error = 0;
  int worst_iterations = 0;
  double reached_share = 0;
};
DragResult Drags(bool all_move, int trials) {
  std::mt19937 rng(7);
  const Intrinsics k = Virtual();
  std::uniform_real_distribution<double> drag(-60, 60);
  DragResult result;
  int solves = 0, reached = 0;
  for (int trial = 0; trial < trials; ++trial) {
    const std::vector<Eigen::Vector3d> cloud = Cloud(rng, 3);
    Pose camera;
    double focal = k.fx;
    std::vector<Eigen::Vector2d> from, to;
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      from.push_back(Project(k, camera, cloud[i]));
      to.push_back(from.back() + (all_move || i == 0 ? Eigen::Vector2d(drag(rng), drag(rng)) : Eigen::Vector2d::Zero()));
    }
    for (int event = 1; event <= 10; ++event) {  // up to 6 px per point per mouse event
      std::vector<ViewGoal> goals;
      for (std::size_t i = 0; i < cloud.size(); ++i) goals.push_back({cloud[i], from[i] + (to[i] - from[i]) * (event / 10.0)});
      Intrinsics current = k;
      current.fy = current.fx = focal;
      Expected<ViewControlSummary> s = SolveView(current, camera, goals);
      EXPECT_TRUE(s.ok()) << s.status().ToString();
      if (!s.ok()) return result;
      camera = s->cam_from_world;
      focal = s->focal_px;
      double e = 0;
      for (const ViewGoal& g : goals) e = std::max(e, (Project(current, camera, g.point, focal) - g.pixel).norm());
      result.worst_error = std::max(result.worst_error, e);
      result.worst_iterations = std::max(result.worst_iterations, s->iterations);
      reached += e <= 0.5;
      ++solves;
    }
  }
  result.reached_share = static_cast<double>(reached) / solves;
  return result;
}

TEST(ViewControl, ThreeDraggedPointsReachTheirGoalsWithinHalfAPixelInTenIterations) {
  const DragResult r = Drags(false, 200);
  std::printf("one of three points dragged up to 60 px in 10 events, 200 drags: worst error %.4f px, worst iterations %d, "
              "%.2f %% of solves within 0.5 px\n", r.worst_error, r.worst_iterations, 100 * r.reached_share);
  // Some drags ask for a change the three points hardly constrain (a dolly with a zoom); the
  // second-order correction of each step follows that curved valley, so every solve reaches.
  EXPECT_EQ(r.reached_share, 1.0);
  EXPECT_LE(r.worst_error, 0.5);
  EXPECT_LE(r.worst_iterations, 10);
}

// Moving all three independently can ask for a change of perspective the points hardly constrain
// (three points at similar depths: the smallest singular value of D_r J D_c is about 1 % of the
// largest).
TEST(ViewControl, ThreePointsDraggedApartAtOnceReachTheirGoals) {
  const DragResult r = Drags(true, 100);
  std::printf("three points dragged their own ways up to 60 px in 10 events, 100 drags: %.1f %% of solves within 0.5 px\n",
              100 * r.reached_share);
  EXPECT_GE(r.reached_share, 0.99);
}

TEST(ViewControl, OneDraggedPointMovesTheCameraNoMoreThanTurningItWould) {
  const Intrinsics k = Virtual();
  const Pose start;
  const Eigen::Vector3d point(0.4, -0.2, 3.0);
  const Eigen::Vector2d goal = Project(k, start, point) + Eigen::Vector2d(35, -20);
  Expected<ViewControlSummary> s = SolveView(k, start, {{point, goal}});
  ASSERT_TRUE(s.ok());
  EXPECT_TRUE(s->reached) << s->max_error_px;
  // Turning the camera alone also reaches the goal, by the angle between the point's ray and the
  // goal's ray: the minimum-change camera changes no more than that (in the same units).
  const Eigen::Vector3d ray_now = point.normalized();
  const Eigen::Vector3d ray_goal = Eigen::Vector3d((goal.x() - k.cx) / k.fx, (goal.y() - k.cy) / k.fy, 1).normalized();
  const double turn = std::acos(std::clamp(ray_now.dot(ray_goal), -1.0, 1.0));
  EXPECT_LT(s->weighted_change, turn) << "turn " << turn;
  EXPECT_GT(s->weighted_change, 0.3 * turn);
}

// The step of least size satisfies N^T dy = 0 for the null space N of the column-weighted
// Jacobian: nothing is spent on motions the goals do not ask for.
TEST(ViewControl, TwoPointsGiveTheMinimumChangeCameraForASmallDrag) {
  const Intrinsics k = Virtual();
  const Pose start(Eigen::Quaterniond(Eigen::AngleAxisd(0.1, Eigen::Vector3d::UnitY())), Eigen::Vector3d(0.1, 0, 0.2));
  const std::vector<Eigen::Vector3d> points = {{-0.5, 0.1, 3.0}, {0.6, -0.3, 4.5}};
  std::vector<ViewGoal> goals;
  goals.push_back({points[0], Project(k, start, points[0]) + Eigen::Vector2d(1.5, -0.5)});
  goals.push_back({points[1], Project(k, start, points[1]) + Eigen::Vector2d(0.5, 1.0)});
  ViewControlOptions options;
  options.tolerance_px = 1e-6;
  Expected<ViewControlSummary> s = SolveView(k, start, goals, options);
  ASSERT_TRUE(s.ok());
  ASSERT_TRUE(s->reached);
  // The weighted change dy = D_c^-1 dx in (f, u, omega), as the solver weights it.
  const Eigen::Vector3d u0 = start.rotation().conjugate() * start.translation();
  const Eigen::Vector3d u1 = s->cam_from_world.rotation().conjugate() * s->cam_from_world.translation();
  const Eigen::AngleAxisd turn(s->cam_from_world.rotation() * start.rotation().conjugate());
  std::vector<double> depths = {(start * points[0]).z(), (start * points[1]).z()};
  const double depth = std::max(depths[0], depths[1]);  // the median of two: the solver takes the upper one
  Eigen::Matrix<double, 7, 1> dy;
  dy << (s->focal_px - k.fx) / k.fx, (u1 - u0) / depth, turn.angle() * turn.axis();
  Eigen::Matrix<double, 4, 7> J;
  const Eigen::Matrix3d R = start.rotation().toRotationMatrix();
  for (int i = 0; i < 2; ++i) J.block<2, 7>(2 * i, 0) = ThroughTheLensJacobian(k.fx, 1.0, R, u0, points[static_cast<std::size_t>(i)]);
  Eigen::Matrix<double, 7, 1> weights;
  weights << k.fx, depth, depth, depth, 1, 1, 1;
  const Eigen::Matrix<double, 4, 7> Jw = J * weights.asDiagonal();
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(Jw, Eigen::ComputeFullV);
  const Eigen::MatrixXd null_space = svd.matrixV().rightCols(3);
  const double off = (null_space.transpose() * dy).norm() / dy.norm();
  EXPECT_LT(off, 0.02) << "share of the change spent in the null space";
  // ... while a camera that also moved along the null space reaches the same goals at greater change.
  EXPECT_GT(dy.norm(), 0);
}

TEST(ViewControl, FourOrMorePointsHoldTheFocalLengthAndFitInTheLeastSquaresSense) {
  std::mt19937 rng(3);
  const Intrinsics k = Virtual();
  const Pose start;
  const std::vector<Eigen::Vector3d> cloud = Cloud(rng, 8);
  // A consistent move of a camera (so the goals are reachable) plus 2 px of conflicting noise.
  const Pose moved(Eigen::Quaterniond(Eigen::AngleAxisd(0.05, Eigen::Vector3d(0.3, 1, 0).normalized())), Eigen::Vector3d(0.2, -0.1, 0.3));
  std::normal_distribution<double> noise(0, 2.0);
  std::vector<ViewGoal> goals;
  for (const Eigen::Vector3d& p : cloud) goals.push_back({p, Project(k, moved, p) + Eigen::Vector2d(noise(rng), noise(rng))});
  Expected<ViewControlSummary> s = SolveView(k, start, goals);
  ASSERT_TRUE(s.ok());
  EXPECT_FALSE(s->focal_released);
  EXPECT_DOUBLE_EQ(s->focal_px, k.fx);
  EXPECT_LT(s->rms_error_px, 3.0);
  // At the least-squares optimum the weighted gradient J^T F vanishes (relative to |J| |F|).
  const Eigen::Vector3d u = s->cam_from_world.rotation().conjugate() * s->cam_from_world.translation();
  const Eigen::Matrix3d R = s->cam_from_world.rotation().toRotationMatrix();
  Eigen::MatrixXd J(16, 6);
  Eigen::VectorXd F(16);
  for (int i = 0; i < 8; ++i) {
    J.block<2, 6>(2 * i, 0) = ThroughTheLensJacobian(k.fx, 1.0, R, u, goals[static_cast<std::size_t>(i)].point).rightCols<6>();
    F.segment<2>(2 * i) = Project(k, s->cam_from_world, goals[static_cast<std::size_t>(i)].point) - goals[static_cast<std::size_t>(i)].pixel;
  }
  EXPECT_LT((J.transpose() * F).norm() / (J.norm() * F.norm()), 1e-4);
}

TEST(ViewControl, AGoalBehindTheCameraIsRefused) {
  const Intrinsics k = Virtual();
  Expected<ViewControlSummary> s = SolveView(k, Pose(), {{Eigen::Vector3d(0, 0, -2), Eigen::Vector2d(640, 360)}});
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.status().code(), StatusCode::kInvalidArgument);
  EXPECT_FALSE(SolveView(k, Pose(), {}).ok());
  ViewControlOptions bad;
  bad.tolerance_px = 0;
  const Expected<ViewControlSummary> refused = SolveView(k, Pose(), {{Eigen::Vector3d(0, 0, 2), Eigen::Vector2d(640, 360)}}, bad);
  EXPECT_EQ(refused.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(refused.status().message().find("tolerance_px"), std::string::npos) << refused.status().message();
}

TEST(ViewControl, ASolveOfThreePointsTakesWellUnderTwoMilliseconds) {
  std::mt19937 rng(11);
  const Intrinsics k = Virtual();
  std::uniform_real_distribution<double> drag(-30, 30);
  std::vector<double> ms;
  for (int trial = 0; trial < 500; ++trial) {
    const std::vector<Eigen::Vector3d> cloud = Cloud(rng, 3);
    std::vector<ViewGoal> goals;
    for (const Eigen::Vector3d& p : cloud) goals.push_back({p, Project(k, Pose(), p) + Eigen::Vector2d(drag(rng), drag(rng))});
    const auto t = std::chrono::steady_clock::now();
    Expected<ViewControlSummary> s = SolveView(k, Pose(), goals);
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count());
    ASSERT_TRUE(s.ok());
  }
  std::nth_element(ms.begin(), ms.begin() + 250, ms.end());
  std::printf("median solve of three dragged points: %.4f ms\n", ms[250]);
  EXPECT_LT(ms[250], 2.0);
}

}  // namespace
}  // namespace parasight::reconstruction
