#include "parasight/common/intrinsics.h"

#include <random>
#include <vector>

#include <gtest/gtest.h>

namespace parasight {
namespace {

Intrinsics Webcam() { return Intrinsics::FromFieldOfView(640, 480, 62.0); }

// The published calibration of the TUM fr1 Kinect colour camera (../shared/data/tum_fr1_rpy).
Intrinsics TumFr1() {
  Intrinsics k;
  k.width = 640;
  k.height = 480;
  k.fx = 517.3, k.fy = 516.5, k.cx = 318.6, k.cy = 255.3;
  k.model = DistortionModel::kBrown;
  k.k1 = 0.2624, k.k2 = -0.9531, k.p1 = -0.0054, k.p2 = 0.0026, k.k3 = 1.1633;
  return k;
}

// One lens of each model, with every coefficient it has in use.
std::vector<Intrinsics> EveryLens() {
  std::vector<Intrinsics> lenses;
  Intrinsics k = Webcam();
  lenses.push_back(k);
  k.model = DistortionModel::kBrown;
  k.k1 = -0.25, k.k2 = 0.08;
  lenses.push_back(k);
  lenses.push_back(TumFr1());
  k.p1 = 0.002, k.p2 = -0.003, k.k3 = 0.01, k.k4 = 0.05, k.k5 = -0.01, k.k6 = 0.002;  // rational
  lenses.push_back(k);
  k = Webcam();
  k.model = DistortionModel::kFisheye;
  k.k1 = 0.05, k.k2 = -0.01, k.k3 = 0.003, k.k4 = -0.0005;
  lenses.push_back(k);
  k = Webcam();
  k.model = DistortionModel::kPoelman3D;
  k.kappa = 0.3;
  lenses.push_back(k);
  return lenses;
}

TEST(Intrinsics, ProjectThenUnprojectReturnsTheRayForEveryModel) {
  for (const Intrinsics& k : EveryLens()) {
    for (double x = -0.55; x <= 0.55; x += 0.1) {
      for (double y = -0.4; y <= 0.4; y += 0.1) {
        const Eigen::Vector3d point(x * 4.0, y * 4.0, 4.0);
        const Eigen::Vector2d pixel = k.Project(point);
        const std::optional<Eigen::Vector3d> ray = k.Unproject(pixel);
        ASSERT_TRUE(ray.has_value()) << DistortionModelName(k.model) << " at " << x << ", " << y;
        EXPECT_NEAR(ray->x(), x, 1e-10) << DistortionModelName(k.model);
        EXPECT_NEAR(ray->y(), y, 1e-10) << DistortionModelName(k.model);
      }
    }
  }
}

TEST(Intrinsics, DistortionJacobiansMatchCentralDifferencesForEveryModel) {
  std::mt19937 random(3);
  std::uniform_real_distribution<double> unit(-0.6, 0.6);
  for (const Intrinsics& k : EveryLens()) {
    for (int trial = 0; trial < 30; ++trial) {
      const Eigen::Vector2d u(unit(random), unit(random));
      Eigen::Matrix2d d_point;
      DistortionJacobian d_coefficients;
      k.Distort(u, &d_point, &d_coefficients);
      const double h = 1e-6;
      for (int i = 0; i < 2; ++i) {
        Eigen::Vector2d plus = u, minus = u;
        plus[i] += h;
        minus[i] -= h;
        const Eigen::Vector2d numeric = (k.Distort(plus) - k.Distort(minus)) / (2 * h);
        EXPECT_LT((d_point.col(i) - numeric).norm(), 1e-7) << DistortionModelName(k.model) << " point " << i;
      }
      for (int c = 0; c < kMaxDistortionCoefficients; ++c) {
        DistortionCoefficients d = k.Coefficients();
        Intrinsics plus = k, minus = k;
        d[static_cast<std::size_t>(c)] += h;
        plus.SetCoefficients(d.data());
        d[static_cast<std::size_t>(c)] -= 2 * h;
        minus.SetCoefficients(d.data());
        const Eigen::Vector2d numeric = (plus.Distort(u) - minus.Distort(u)) / (2 * h);
        if (c >= k.CoefficientCount()) {
          EXPECT_EQ(d_coefficients.col(c).norm(), 0.0) << DistortionModelName(k.model) << " unused coefficient " << c;
          continue;
        }
        EXPECT_LT((d_coefficients.col(c) - numeric).norm(), 1e-7) << DistortionModelName(k.model) << " coefficient " << c;
      }
    }
  }
}

TEST(Intrinsics, PublishedFiveCoefficientCalibrationCoversTheWholeImage) {
  // With k3 the TUM lens is monotonic well past the image corners ...
  const Intrinsics k = TumFr1();
  const double corner = Eigen::Vector2d((0 - k.cx) / k.fx, (0 - k.cy) / k.fy).norm();
  EXPECT_GT(k.ValidDistortedRadius(), 1.2 * corner);
  for (double x : {0.0, 639.0}) {
    for (double y : {0.0, 479.0}) EXPECT_TRUE(k.Unproject({x, y}).has_value()) << x << ", " << y;
  }
  // ... and without it (k1 k2 alone, what a two-coefficient model keeps) the model folds inside the
  // image: r_d peaks at 0.634 while the corner is at 0.79.
  Intrinsics truncated = k;
  truncated.k3 = 0.0;
  EXPECT_NEAR(truncated.ValidRadius(), 0.740, 0.002);
  EXPECT_NEAR(truncated.ValidDistortedRadius(), 0.634, 0.002);
  EXPECT_LT(truncated.ValidDistortedRadius(), corner);
  EXPECT_FALSE(truncated.Unproject({0.0, 0.0}).has_value());
}

TEST(Intrinsics, FisheyeUnprojectsRaysFarOffAxis) {
  Intrinsics k = Webcam();
  k.model = DistortionModel::kFisheye;
  k.k1 = 0.02;
  // 80 degrees off the axis: a pinhole lens cannot reach it, the equidistant model can.
  const double r = std::tan(80.0 * M_PI / 180.0);
  const Eigen::Vector2d distorted = k.Distort({r, 0.0});
  const std::optional<Eigen::Vector2d> back = k.Undistort(distorted);
  ASSERT_TRUE(back.has_value());
  EXPECT_NEAR(back->x(), r, 1e-8 * r);
  EXPECT_FALSE(std::isfinite(k.ValidRadius()));
}

TEST(Intrinsics, PoelmanClosedFormInverseMatchesEquation136) {
  // Eq. (136) as printed: e = (1 - sqrt(1 - 4d)) / (2d), d = kappa rd^2, xu = xd e.
  Intrinsics k = Webcam();
  k.model = DistortionModel::kPoelman3D;
  k.kappa = 0.7;
  const Eigen::Vector2d distorted(0.31, -0.22);
  const double d = k.kappa * distorted.squaredNorm();
  const double e = (1.0 - std::sqrt(1.0 - 4.0 * d)) / (2.0 * d);
  const std::optional<Eigen::Vector2d> undistorted = k.Undistort(distorted);
  ASSERT_TRUE(undistorted);
  EXPECT_NEAR(undistorted->x(), distorted.x() * e, 1e-14);
  EXPECT_NEAR(undistorted->y(), distorted.y() * e, 1e-14);
  // And forward eq. (133) (unit focal length) takes it back.
  EXPECT_LT((k.Distort(*undistorted) - distorted).norm(), 1e-14);
}

TEST(Intrinsics, PoelmanModelMovesPointsTowardsTheCentreForPositiveKappa) {
  Intrinsics k = Webcam();
  k.model = DistortionModel::kPoelman3D;
  k.kappa = 1.0;
  // The thesis's example: a normalized radius of 0.5 is reduced by 1 / (1 + 0.25) = 0.8.
  EXPECT_NEAR(k.Distort({0.5, 0.0}).x(), 0.4, 1e-15);
}

TEST(Intrinsics, UndistortReportsNoSolutionBeyondTheFold) {
  Intrinsics k = Webcam();
  k.model = DistortionModel::kPoelman3D;
  k.kappa = 1.0;
  // rd = ru / (1 + ru^2) is at most 0.5 (at ru = 1): nothing maps beyond it.
  EXPECT_FALSE(k.Undistort({0.6, 0.0}).has_value());
  k.model = DistortionModel::kBrown;
  k.k1 = -1.0;
  k.kappa = 0.0;
  EXPECT_FALSE(k.Undistort({0.5, 0.0}).has_value());
}

TEST(Intrinsics, ValidationNamesTheProblem) {
  Intrinsics k = Webcam();
  std::string error;
  EXPECT_TRUE(k.IsValid(&error));
  k.fx = -1.0;
  EXPECT_FALSE(k.IsValid(&error));
  EXPECT_NE(error.find("focal"), std::string::npos);
}

}  // namespace
}  // namespace parasight
