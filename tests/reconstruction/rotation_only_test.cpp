// The rotation between two views of a camera turning about its centre, from shared tracks' rays.

#include <gtest/gtest.h>

#include <random>

#include <Eigen/Geometry>

#include "parasight/reconstruction/rotation_only.h"

namespace parasight::reconstruction {
namespace {

constexpr double kFocal = 520.0;
constexpr double kDegree = 3.14159265358979 / 180;

struct Rays {
  std::vector<Eigen::Vector3d> first, second;
};

// `n` rays within a 60-degree field of view, seen again after `turn` with pixel noise `noise_px`;
// the first `slipped` of them land somewhere else entirely (a track that slipped, a moving thing).
Rays MakeRays(const Eigen::Matrix3d& turn, int n, double noise_px, int slipped, unsigned seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> unit(-0.5, 0.5);
  std::normal_distribution<double> noise(0, noise_px / kFocal);
  Rays rays;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d a(unit(random), 0.75 * unit(random), 1.0);
    Eigen::Vector3d b = turn * a;
    b /= b.z();
    b += Eigen::Vector3d(noise(random), noise(random), 0);
    if (i < slipped) b = Eigen::Vector3d(unit(random), 0.75 * unit(random), 1.0);
    rays.first.push_back(a);
    rays.second.push_back(b);
  }
  return rays;
}

double AngleDeg(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return Eigen::AngleAxisd(a.transpose() * b).angle() / kDegree;
}

TEST(RotationOnly, RecoversAFastTurnThroughNoiseAndAThirdOfSlippedTracks) {
  const Eigen::Matrix3d turn =
      (Eigen::AngleAxisd(5 * kDegree, Eigen::Vector3d::UnitY()) * Eigen::AngleAxisd(-2 * kDegree, Eigen::Vector3d::UnitX()) *
       Eigen::AngleAxisd(1 * kDegree, Eigen::Vector3d::UnitZ()))
          .toRotationMatrix();
  const Rays rays = MakeRays(turn, 90, 0.5, 30, 3);
  RotationOnlyOptions options;
  options.min_inlier_share = 0.5;
  const RotationOnlySummary s = EstimateRotationOnly(rays.first, rays.second, kFocal, options);
  ASSERT_TRUE(s.found);
  EXPECT_LT(AngleDeg(s.second_from_first, turn), 0.02);
  EXPECT_GE(s.inliers, 58);
  EXPECT_LE(s.inliers, 62);
  EXPECT_LT(s.rms_px, 1.0);
}

TEST(RotationOnly, RefusesTooFewSharedTracksOrTooFewThatAgree) {
  const Eigen::Matrix3d turn = Eigen::AngleAxisd(3 * kDegree, Eigen::Vector3d::UnitY()).toRotationMatrix();
  const Rays few = MakeRays(turn, 8, 0.3, 0, 5);
  EXPECT_FALSE(EstimateRotationOnly(few.first, few.second, kFocal).found);
  // Half of the tracks slipped: below the default 60 % that must agree.
  const Rays torn = MakeRays(turn, 60, 0.3, 30, 7);
  const RotationOnlySummary s = EstimateRotationOnly(torn.first, torn.second, kFocal);
  EXPECT_FALSE(s.found);
  EXPECT_EQ(s.shared, 60);
}

TEST(RotationOnly, InvalidOptionsOrFocalFindNothing) {
  const Rays rays = MakeRays(Eigen::Matrix3d::Identity(), 40, 0.3, 0, 9);
  EXPECT_TRUE(EstimateRotationOnly(rays.first, rays.second, kFocal).found);
  EXPECT_FALSE(EstimateRotationOnly(rays.first, rays.second, 0.0).found);
  RotationOnlyOptions bad;
  bad.inlier_px = -1;
  EXPECT_FALSE(bad.IsValid());
  EXPECT_FALSE(EstimateRotationOnly(rays.first, rays.second, kFocal, bad).found);
}

}  // namespace
}  // namespace parasight::reconstruction
