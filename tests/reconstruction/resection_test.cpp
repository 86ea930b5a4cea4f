// Through-the-lens resection against exact answers: the Jacobian of eq. (22) by finite
// differences, poses recovered from noisy synthetic points, robustness to bad matches, and the
// under-determined case the paper was written for (camera control with free focal length).

#include <gtest/gtest.h>

#include <random>

#include <Eigen/Geometry>

#include "parasight/reconstruction/resection.h"

namespace parasight::reconstruction {
namespace {

struct Scene {
  Intrinsics intrinsics = Intrinsics::FromFieldOfView(640, 480, 60);
  Pose truth;
  ResectionProblem problem;
};

Scene MakeScene(int count, double noise_px, std::uint32_t seed, double outlier_share = 0) {
  Scene s;
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> unit(-1, 1);
  std::normal_distribution<double> noise(0, noise_px);
  s.truth = Pose::CamFromWorldLookAt({4, -3, 2}, {0, 0, 0.5}, {0, 0, 1});
  while (static_cast<int>(s.problem.points.size()) < count) {
    const Eigen::Vector3d p(2 * unit(random), 2 * unit(random), 1 + unit(random));
    const Eigen::Vector3d c = s.truth.rotation() * p + s.truth.translation();
    if (c.z() < 0.5) continue;
    Eigen::Vector2d pixel = s.intrinsics.Project(c) + Eigen::Vector2d(noise(random), noise(random));
    if (pixel.x() < 0 || pixel.y() < 0 || pixel.x() > 639 || pixel.y() > 479) continue;
    if (unit(random) * 0.5 + 0.5 < outlier_share) pixel += Eigen::Vector2d(30 * unit(random) + 25, 30 * unit(random) - 25);
    s.problem.points.push_back(p);
    s.problem.pixels.push_back(pixel);
  }
  return s;
}

Pose Perturbed(const Pose& pose, double degrees, double metres) {
  const Eigen::Quaterniond turn(Eigen::AngleAxisd(degrees * M_PI / 180, Eigen::Vector3d(1, 2, -1).normalized()));
  return Pose(turn * pose.rotation(), pose.translation() + Eigen::Vector3d(metres, -metres, 0.5 * metres));
}

double CentreError(const Pose& a, const Pose& b) { return (a.Center() - b.Center()).norm(); }

TEST(ThroughTheLensJacobian, MatchesFiniteDifferences) {
  const Eigen::Matrix3d R = Eigen::AngleAxisd(0.3, Eigen::Vector3d(0.2, 1, -0.4).normalized()).toRotationMatrix();
  const Eigen::Vector3d u(0.3, -0.2, 4.0), p(0.5, 0.7, 1.1);
  const double f = 500, a = 1.02;
  auto project = [&](double ff, const Eigen::Matrix3d& RR, const Eigen::Vector3d& uu) {
    const Eigen::Vector3d q = RR * (p + uu);
    return Eigen::Vector2d(ff * q.x() / q.z(), a * ff * q.y() / q.z());
  };
  const Eigen::Matrix<double, 2, 7> J = ThroughTheLensJacobian(f, a, R, u, p);
  const double h = 1e-6;
  Eigen::Matrix<double, 2, 7> numeric;
  numeric.col(0) = (project(f + h, R, u) - project(f - h, R, u)) / (2 * h);
  for (int k = 0; k < 3; ++k) {
    Eigen::Vector3d d = Eigen::Vector3d::Zero();
    d(k) = h;
    numeric.col(1 + k) = (project(f, R, u + d) - project(f, R, u - d)) / (2 * h);
    // q <- exp(omega / 2) q is R <- exp([omega]x) R.
    const Eigen::Matrix3d plus = Eigen::AngleAxisd(h, Eigen::Vector3d::Unit(k)).toRotationMatrix() * R;
    const Eigen::Matrix3d minus = Eigen::AngleAxisd(-h, Eigen::Vector3d::Unit(k)).toRotationMatrix() * R;
    numeric.col(4 + k) = (project(f, plus, u) - project(f, minus, u)) / (2 * h);
  }
  EXPECT_LT((J - numeric).cwiseAbs().maxCoeff(), 1e-4 * J.cwiseAbs().maxCoeff()) << "J\n" << J << "\nnumeric\n" << numeric;
}

TEST(Resect, RecoversThePoseFromNoisyPointsStartingFarFromIt) {
  const Scene s = MakeScene(200, 0.5, 1);
  Expected<ResectionSummary> r = Resect(s.problem, s.intrinsics, Perturbed(s.truth, 8, 0.3));
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->status, ResectionStatus::kTracking);
  EXPECT_LT(CentreError(r->cam_from_world, s.truth), 0.01);  // of a 5 m distance
  EXPECT_LT(RotationAngleBetween(r->cam_from_world.rotation(), s.truth.rotation()) * 180 / M_PI, 0.1);
  EXPECT_NEAR(r->rms_px, 0.5 * std::sqrt(2.0), 0.15);  // the noise, nothing more
  EXPECT_DOUBLE_EQ(r->focal, s.intrinsics.fx);          // fixed with four or more points
  EXPECT_LE(r->iterations, 10);
}

TEST(Resect, BadMatchesAreOutvotedByTheRobustWeights) {
  const Scene s = MakeScene(200, 0.5, 2, 0.15);
  Expected<ResectionSummary> robust = Resect(s.problem, s.intrinsics, Perturbed(s.truth, 3, 0.1));
  ResectionOptions plain_options;
  plain_options.huber_px = 0;
  Expected<ResectionSummary> plain = Resect(s.problem, s.intrinsics, Perturbed(s.truth, 3, 0.1), plain_options);
  ASSERT_TRUE(robust.ok() && plain.ok());
  EXPECT_LT(CentreError(robust->cam_from_world, s.truth), 0.02);
  EXPECT_LT(CentreError(robust->cam_from_world, s.truth), 0.5 * CentreError(plain->cam_from_world, s.truth));
  EXPECT_LT(robust->inliers, 200);
  EXPECT_GT(robust->inliers, 150);
}

// How far the estimated camera puts the points from where the true camera puts them, RMS pixels.
double ReprojectionAgainstTruth(const Scene& s, const Pose& estimate) {
  double sum = 0;
  for (const Eigen::Vector3d& p : s.problem.points) {
    const Eigen::Vector2d a = s.intrinsics.Project(estimate.rotation() * p + estimate.translation());
    const Eigen::Vector2d b = s.intrinsics.Project(s.truth.rotation() * p + s.truth.translation());
    sum += (a - b).squaredNorm();
  }
  return std::sqrt(sum / static_cast<double>(s.problem.points.size()));
}

TEST(Resect, ConfidencesWeightTheRows) {
  Scene s = MakeScene(100, 0.2, 3);
  // Corrupt half the points by a few pixels each, and say so through their confidence.
  std::mt19937 random(9);
  std::uniform_real_distribution<double> offset(-3, 3);
  std::vector<double> confidence(100, 1.0);
  for (int i = 0; i < 50; ++i) {
    s.problem.pixels[static_cast<std::size_t>(2 * i)] += Eigen::Vector2d(offset(random), offset(random));
    confidence[static_cast<std::size_t>(2 * i)] = 1e-4;
  }
  ResectionOptions options;
  options.huber_px = 0;  // the confidences alone
  options.max_rms_px = 10;
  options.inlier_px = 10;
  Expected<ResectionSummary> ignorant = Resect(s.problem, s.intrinsics, s.truth, options);
  s.problem.confidences = confidence;
  Expected<ResectionSummary> informed = Resect(s.problem, s.intrinsics, s.truth, options);
  ASSERT_TRUE(ignorant.ok() && informed.ok());
  const double with = ReprojectionAgainstTruth(s, informed->cam_from_world);
  const double without = ReprojectionAgainstTruth(s, ignorant->cam_from_world);
  EXPECT_LT(with, 0.5 * without) << with << " vs " << without;
  EXPECT_LT(with, 0.15);
}

TEST(Resect, WithThreePointsTheFocalLengthIsFreeAndThePointsAreMetExactly) {
  Scene s = MakeScene(3, 0.0, 4);
  ResectionOptions options;
  options.min_points = 3;
  Expected<ResectionSummary> r = Resect(s.problem, s.intrinsics, Perturbed(s.truth, 2, 0.05), options);
  ASSERT_TRUE(r.ok());
  EXPECT_GT(r->initial_rms_px, 5.0);
  EXPECT_LT(r->rms_px, 0.01);  // camera control: the image control points are reached
  EXPECT_NE(r->focal, s.intrinsics.fx);  // and the focal length took part
}

TEST(Resect, TooFewPointsOrNonsenseIsLostOrAnError) {
  Scene s = MakeScene(5, 0.5, 5);
  Expected<ResectionSummary> r = Resect(s.problem, s.intrinsics, s.truth);
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->status, ResectionStatus::kLost);  // five points, six needed by default
  s.problem.pixels.pop_back();
  EXPECT_FALSE(Resect(s.problem, s.intrinsics, s.truth).ok());
  EXPECT_FALSE(Resect({}, Intrinsics(), s.truth).ok());
}

}  // namespace
}  // namespace parasight::reconstruction
