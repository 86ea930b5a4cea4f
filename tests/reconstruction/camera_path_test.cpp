// Keyframed virtual-camera paths (KKH section 7): the blend passes through every keyframe exactly,
// and the correction keeps the control points on their straight image-space curves.

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include <Eigen/Geometry>

#include "parasight/reconstruction/camera_path.h"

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

// A camera on a circle of radius 6 about the origin, looking at it.
PathCamera Orbit(double degrees, double height = 0.5) {
  const double a = degrees * 3.14159265358979 / 180;
  const Eigen::Vector3d centre(6 * std::sin(a), -height, -6 * std::cos(a));
  const Eigen::Vector3d forward = (-centre).normalized();
  const Eigen::Vector3d right = Eigen::Vector3d::UnitY().cross(forward).normalized();
  const Eigen::Vector3d down = forward.cross(right);
  Eigen::Matrix3d world_from_cam;
  world_from_cam << right, down, forward;
  const Eigen::Quaterniond q(world_from_cam.transpose());
  PathCamera c;
  c.cam_from_world = Pose(q, -(q * centre));
  c.focal_px = 900;
  return c;
}

Eigen::Vector2d Project(const Intrinsics& k, const PathCamera& c, const Eigen::Vector3d& p) {
  const Eigen::Vector3d x = c.cam_from_world * p;
  return {k.cx + c.focal_px * x.x() / x.z(), k.cy + c.focal_px * (k.fy / k.fx) * x.y() / x.z()};
}

// The third keyframe is zoomed in and rolled 25 degrees: the forward and backward controls then
// disagree and the blend alone bends the control points' traces by more than a pixel.
std::vector<PathKeyframe> ThreeKeyframes() {
  PathCamera zoomed = Orbit(90, 1.5);
  zoomed.focal_px = 1200;
  const Eigen::Quaterniond roll(Eigen::AngleAxisd(25 * 3.14159265358979 / 180, Eigen::Vector3d::UnitZ()));
  const Eigen::Vector3d centre = zoomed.cam_from_world.Center();
  const Eigen::Quaterniond q = roll * zoomed.cam_from_world.rotation();
  zoomed.cam_from_world = Pose(q, -(q * centre));
  return {{0, Orbit(0)}, {30, Orbit(35, 0.2)}, {75, zoomed}};
}

TEST(CameraPath, TheBlendedPathPassesThroughEveryKeyframeExactly) {
  CameraPathOptions options;
  options.control_points = {{0.5, 0.2, 0.3}, {-0.6, -0.4, 0.1}, {0.1, 0.5, -0.5}};
  const std::vector<PathKeyframe> keyframes = ThreeKeyframes();
  Expected<CameraPathSummary> path = BuildCameraPath(Virtual(), keyframes, options);
  ASSERT_TRUE(path.ok()) << path.status().ToString();
  ASSERT_EQ(path->frames.size(), 76u);
  for (const PathKeyframe& kf : keyframes) {
    const PathCamera& c = path->frames[static_cast<std::size_t>(kf.frame)];
    EXPECT_EQ(c.cam_from_world.rotation().coeffs(), kf.camera.cam_from_world.rotation().coeffs()) << "frame " << kf.frame;
    EXPECT_EQ(c.cam_from_world.translation(), kf.camera.cam_from_world.translation()) << "frame " << kf.frame;
    EXPECT_EQ(c.focal_px, kf.camera.focal_px);
  }
  // And between them it moves smoothly: no frame-to-frame jump much above the mean step.
  double largest = 0, total = 0;
  for (std::size_t i = 1; i < path->frames.size(); ++i) {
    const double step = (path->frames[i].cam_from_world.Center() - path->frames[i - 1].cam_from_world.Center()).norm();
    largest = std::max(largest, step);
    total += step;
  }
  EXPECT_LT(largest, 4 * total / static_cast<double>(path->frames.size() - 1));
}

TEST(CameraPath, TheCorrectionKeepsAChosenPointWithinAPixelOfItsCurve) {
  CameraPathOptions options;
  options.control_points = {{0.5, 0.2, 0.3}, {-0.6, -0.4, 0.1}, {0.1, 0.5, -0.5}};
  const Intrinsics k = Virtual();
  const std::vector<PathKeyframe> keyframes = ThreeKeyframes();
  Expected<CameraPathSummary> path = BuildCameraPath(k, keyframes, options);
  ASSERT_TRUE(path.ok());
  std::printf("control points off their straight image curves: %.2f px after the blend, %.3f px after the correction\n",
              path->max_trace_error_blended_px, path->max_trace_error_px);
  EXPECT_GT(path->max_trace_error_blended_px, 1.0) << "the case should need the correction";
  EXPECT_LT(path->max_trace_error_px, 1.0);
  // Checked independently for the first control point along the first segment.
  const Eigen::Vector3d p = options.control_points.front();
  const Eigen::Vector2d a = Project(k, keyframes[0].camera, p), b = Project(k, keyframes[1].camera, p);
  for (int i = 0; i <= 30; ++i) {
    const Eigen::Vector2d goal = a + (b - a) * (i / 30.0);
    EXPECT_LT((Project(k, path->frames[static_cast<std::size_t>(i)], p) - goal).norm(), 1.0) << "frame " << i;
  }
}

TEST(CameraPath, WithoutControlPointsTheKeyframesAreInterpolatedAlone) {
  Expected<CameraPathSummary> path = BuildCameraPath(Virtual(), ThreeKeyframes());
  ASSERT_TRUE(path.ok());
  EXPECT_EQ(path->frames.size(), 76u);
  EXPECT_EQ(path->max_trace_error_px, 0.0);
  const std::vector<PathKeyframe> keyframes = ThreeKeyframes();
  // Frame 52 is 22 of the second segment's 45 frames in: its centre is the blend of the keyframes'.
  const double w = 22.0 / 45.0, b = w * w * (3 - 2 * w);
  const Eigen::Vector3d expected = (1 - b) * keyframes[1].camera.cam_from_world.Center() + b * keyframes[2].camera.cam_from_world.Center();
  EXPECT_LT((path->frames[52].cam_from_world.Center() - expected).norm(), 1e-9);
}

TEST(CameraPath, BadKeyframesAreRefused) {
  EXPECT_FALSE(BuildCameraPath(Virtual(), {{0, Orbit(0)}}).ok());
  EXPECT_FALSE(BuildCameraPath(Virtual(), {{5, Orbit(0)}, {5, Orbit(10)}}).ok());
  CameraPathOptions behind;
  behind.control_points = {{0, 0, -20}};  // behind the first keyframe's camera (which sits at z = -6)
  EXPECT_FALSE(BuildCameraPath(Virtual(), {{0, Orbit(0)}, {10, Orbit(10)}}, behind).ok());
  CameraPathOptions bad;
  bad.acceleration_weight = 2;
  const Expected<CameraPathSummary> refused = BuildCameraPath(Virtual(), ThreeKeyframes(), bad);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.status().message().find("acceleration_weight"), std::string::npos) << refused.status().message();
}

}  // namespace
}  // namespace parasight::reconstruction
