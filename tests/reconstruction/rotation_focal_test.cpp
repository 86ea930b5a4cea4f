// The focal length of a rotating camera from its tracks, and the footage it must stay out of.

#include "parasight/reconstruction/rotation_focal.h"

#include <random>

#include <Eigen/Geometry>
#include <gtest/gtest.h>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"

namespace parasight::reconstruction {
namespace {

// Points 1-6 m in front, seen by `frames` cameras of focal length `focal` (640x480), camera k at
// cam_from_world(k); 0.3 px of noise; a point outside the image is not seen.
MeasurementBlock Observe(double focal, int frames, const std::function<Pose(int)>& cam_from_world, std::uint32_t seed = 3) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> unit(-1, 1), depth(1, 6);
  std::normal_distribution<double> noise(0, 0.3);
  Intrinsics k = Intrinsics::FromFieldOfView(640, 480, 60);
  k.fx = k.fy = focal;
  std::vector<Eigen::Vector3d> points;
  for (int p = 0; p < 400; ++p) {
    const double z = depth(random);
    points.emplace_back(unit(random) * z * 0.8, unit(random) * z * 0.6, z);
  }
  MeasurementBlock block;
  block.u = block.v = block.confidence = Eigen::MatrixXd::Zero(frames, static_cast<int>(points.size()));
  for (int f = 0; f < frames; ++f) {
    const Pose pose = cam_from_world(f);
    for (std::size_t p = 0; p < points.size(); ++p) {
      const Eigen::Vector3d x = pose.rotation() * points[p] + pose.translation();
      if (x.z() <= 0.1) continue;
      const Eigen::Vector2d pixel = k.Project(x) + Eigen::Vector2d(noise(random), noise(random));
      if (pixel.x() < 0 || pixel.y() < 0 || pixel.x() > 639 || pixel.y() > 479) continue;
      const int c = static_cast<int>(p);
      block.u(f, c) = pixel.x();
      block.v(f, c) = pixel.y();
      block.confidence(f, c) = 1.0;
    }
  }
  return block;
}

Pose Turn(double pan_deg, double tilt_deg, double roll_deg, const Eigen::Vector3d& translation = Eigen::Vector3d::Zero()) {
  const double d = 3.14159265358979 / 180.0;
  const Eigen::Quaterniond q = Eigen::AngleAxisd(pan_deg * d, Eigen::Vector3d::UnitY()) *
                               Eigen::AngleAxisd(tilt_deg * d, Eigen::Vector3d::UnitX()) *
                               Eigen::AngleAxisd(roll_deg * d, Eigen::Vector3d::UnitZ());
  return Pose(q, translation);
}

TEST(RotationFocal, AHandHeldCameraTurningInPlaceGivesItsFocalLengthFromAWrongGuess) {
  // 12 frames panning 2 deg and tilting 1 deg a frame, with a few millimetres of hand shake.
  const MeasurementBlock block = Observe(520, 12, [](int f) {
    return Turn(2.0 * f, 1.0 * f, 0.3 * f, Eigen::Vector3d(0.002 * f, -0.001 * f, 0.001 * f));
  });
  const RotationFocalSummary s = EstimateFocalFromRotation(block, 319.5, 239.5, 686.0);
  EXPECT_TRUE(s.found) << s.Describe();
  EXPECT_NEAR(s.focal_px, 520.0, 520.0 * 0.02) << s.Describe();
  EXPECT_LT(s.misfit_px, 2.0) << s.Describe();  // the shake's parallax
}

TEST(RotationFocal, ACameraMovingPastNearbyPointsIsLeftToTheFactorization) {
  // Sideways 10 cm a frame past points 1-6 m away: parallax no rotation explains.
  const MeasurementBlock block = Observe(520, 12, [](int f) { return Turn(0.5 * f, 0, 0, Eigen::Vector3d(-0.1 * f, 0, 0)); });
  const RotationFocalSummary s = EstimateFocalFromRotation(block, 319.5, 239.5, 686.0);
  EXPECT_FALSE(s.found) << s.Describe();
}

TEST(RotationFocal, ACameraThatBarelyMovesGivesNoFocalLength) {
  // 0.05 deg a frame: every focal length explains the motion to the noise.
  const MeasurementBlock block = Observe(520, 12, [](int f) { return Turn(0.05 * f, 0, 0); });
  const RotationFocalSummary s = EstimateFocalFromRotation(block, 319.5, 239.5, 686.0);
  EXPECT_FALSE(s.found) << s.Describe();
}

}  // namespace
}  // namespace parasight::reconstruction
