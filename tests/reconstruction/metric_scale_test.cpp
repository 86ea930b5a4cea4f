// Metres from a chessboard seen in posed frames, against boards projected through known cameras.

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "parasight/reconstruction/metric_scale.h"

namespace parasight::reconstruction {
namespace {

// A board of 9 x 6 corners, 25 mm squares, on z = 0, seen from `views` cameras on an arc 0.5 m
// above it; the map is the true world shrunk by `map_per_metre` (what a map's arbitrary scale is).
std::vector<BoardSighting> Sightings(const Intrinsics& k, int views, double arc_degrees, double map_per_metre,
                                     double noise_px, std::uint32_t seed = 1) {
  const BoardGeometry board;
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, noise_px);
  std::vector<BoardSighting> out;
  for (int v = 0; v < views; ++v) {
    const double a = (v / std::max(1.0, views - 1.0) - 0.5) * arc_degrees * M_PI / 180.0;
    const Eigen::Vector3d eye(0.5 * std::sin(a), 0.05, 0.5 * std::cos(a));
    const Pose truth = Pose::CamFromWorldLookAt(eye, Eigen::Vector3d(0.01, -0.02, 0), Eigen::Vector3d(0, 1, 0));
    BoardSighting s;
    for (int r = 0; r < board.corners_down; ++r) {
      for (int c = 0; c < board.corners_across; ++c) {
        const Eigen::Vector3d corner(c * board.square_metres, r * board.square_metres, 0);
        s.corners.push_back(k.Project(truth * corner) + Eigen::Vector2d(noise(rng), noise(rng)));
      }
    }
    s.cam_from_world = Pose(truth.rotation(), map_per_metre * truth.translation());
    out.push_back(s);
  }
  return out;
}

Intrinsics Webcam() {
  Intrinsics k = Intrinsics::FromFieldOfView(640, 480, 62);
  k.model = DistortionModel::kBrown;
  k.k1 = -0.2;
  k.k2 = 0.05;
  return k;
}

TEST(MetricScale, ABoardSeenFromAnArcGivesTheMapsMetresWithinAFifthOfAPercent) {
  const Intrinsics k = Webcam();
  Expected<MetricScale> scale = ScaleFromBoard(Sightings(k, 12, 40, 0.37, 0.3), k, BoardGeometry{});
  ASSERT_TRUE(scale.ok()) << scale.status().ToString();
  EXPECT_NEAR(scale->metres_per_unit, 1 / 0.37, 0.002 / 0.37);
  EXPECT_EQ(scale->sightings, 12);
  EXPECT_EQ(scale->corners_used, 54);
  EXPECT_GT(scale->ray_angle_degrees, 30);
  EXPECT_LT(scale->spread_percent, 2.0);
}

TEST(MetricScale, ViewsFromOnePlaceOrTooFewViewsAreRefusedWithTheReason) {
  const Intrinsics k = Webcam();
  Expected<MetricScale> close = ScaleFromBoard(Sightings(k, 6, 1, 0.37, 0.3), k, BoardGeometry{});
  ASSERT_FALSE(close.ok());
  EXPECT_EQ(close.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(close.status().message().find("too nearly one place"), std::string::npos) << close.status().message();
  Expected<MetricScale> few = ScaleFromBoard(Sightings(k, 2, 40, 0.37, 0.3), k, BoardGeometry{});
  ASSERT_FALSE(few.ok());
  EXPECT_NE(few.status().message().find("found in 2 posed frames"), std::string::npos) << few.status().message();
}

TEST(MetricScale, AMisfoundCornerDoesNotMoveTheScale) {
  const Intrinsics k = Webcam();
  std::vector<BoardSighting> sightings = Sightings(k, 12, 40, 0.37, 0.3);
  // Corner 20 found at another spot in every view: its rays do not meet, and it is left out.
  for (std::size_t v = 0; v < sightings.size(); ++v) sightings[v].corners[20] += Eigen::Vector2d(v % 2 ? 9.0 : -9.0, 6.0 * (v % 3));
  Expected<MetricScale> scale = ScaleFromBoard(sightings, k, BoardGeometry{});
  ASSERT_TRUE(scale.ok()) << scale.status().ToString();
  EXPECT_NEAR(scale->metres_per_unit, 1 / 0.37, 0.003 / 0.37);
  EXPECT_EQ(scale->corners_used, 53);
}

// A 100 mm marker seen from the same arc: its four corners and sides fix the scale as well.
TEST(MetricScale, AMarkersFourCornersGiveTheMapsMetresWithinAPercent) {
  const Intrinsics k = Webcam();
  std::mt19937 rng(4);
  std::normal_distribution<double> noise(0.0, 0.3);
  const double side = 0.1, map_per_metre = 0.37;
  const Eigen::Vector3d corners[4] = {{-0.05, 0.05, 0}, {0.05, 0.05, 0}, {0.05, -0.05, 0}, {-0.05, -0.05, 0}};
  std::vector<BoardSighting> sightings;
  for (int v = 0; v < 10; ++v) {
    const double a = (v / 9.0 - 0.5) * 40 * M_PI / 180.0;
    const Pose truth = Pose::CamFromWorldLookAt(Eigen::Vector3d(0.5 * std::sin(a), 0.05, 0.5 * std::cos(a)), Eigen::Vector3d::Zero(),
                                                Eigen::Vector3d(0, 1, 0));
    BoardSighting s;
    for (const Eigen::Vector3d& c : corners) s.corners.push_back(k.Project(truth * c) + Eigen::Vector2d(noise(rng), noise(rng)));
    s.cam_from_world = Pose(truth.rotation(), map_per_metre * truth.translation());
    sightings.push_back(s);
  }
  Expected<MetricScale> scale = ScaleFromMarker(sightings, k, side);
  ASSERT_TRUE(scale.ok()) << scale.status().ToString();
  EXPECT_NEAR(scale->metres_per_unit, 1 / map_per_metre, 0.01 / map_per_metre);
  EXPECT_EQ(scale->corners_used, 4);
  // The marker's corner count is checked, and a marker seen from one place refused.
  sightings[3].corners.pop_back();
  EXPECT_EQ(ScaleFromMarker(sightings, k, side).status().code(), StatusCode::kInvalidArgument);
  sightings.resize(2);
  EXPECT_EQ(ScaleFromMarker(sightings, k, side).status().code(), StatusCode::kFailedPrecondition);
}

// A robot's camera 1 m above a floor (bobbing 5 cm), seeing the floor and clutter on it, in a map
// of 0.37 units per metre: the floor is the plane with the cameras above it.
TEST(MetricScale, AKnownCameraHeightOverTheDominantPlaneGivesTheMapsMetres) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> across(-3, 3), up(0.05, 1.5), bob(-0.05, 0.05);
  std::normal_distribution<double> noise(0, 0.002);
  const double map_per_metre = 0.37;
  std::vector<Eigen::Vector3d> points, centres;
  for (int i = 0; i < 400; ++i) points.push_back(map_per_metre * Eigen::Vector3d(across(rng), across(rng), noise(rng)));
  for (int i = 0; i < 250; ++i) points.push_back(map_per_metre * Eigen::Vector3d(across(rng), across(rng), up(rng)));
  for (int i = 0; i < 60; ++i) centres.push_back(map_per_metre * Eigen::Vector3d(0.05 * i, 0.5 * std::sin(0.1 * i), 1.0 + bob(rng)));
  Expected<MetricScale> scale = ScaleFromCameraHeight(points, centres, 1.0);
  ASSERT_TRUE(scale.ok()) << scale.status().ToString();
  EXPECT_NEAR(scale->metres_per_unit, 1 / map_per_metre, 0.01 / map_per_metre);
  EXPECT_GE(scale->corners_used, 390);
  EXPECT_LT(scale->corners_used, 430);
  EXPECT_EQ(scale->sightings, 60);
  EXPECT_LT(scale->spread_percent, 5.0);
  // Without a floor (points scattered through a volume) there is no plane to measure from.
  std::vector<Eigen::Vector3d> cloud;
  for (int i = 0; i < 400; ++i) cloud.emplace_back(across(rng), across(rng), across(rng));
  Expected<MetricScale> none = ScaleFromCameraHeight(cloud, centres, 1.0);
  ASSERT_FALSE(none.ok());
  EXPECT_EQ(none.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(none.status().message().find("the ground must be in view"), std::string::npos) << none.status().message();
  EXPECT_EQ(ScaleFromCameraHeight(points, centres, -1.0).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace parasight::reconstruction
