// The live pose's own points: triangulated from its recent poses once seen often enough with enough
// parallax, accurate to the noise, never for tracks the map has, and handed over to a new map.

#include <gtest/gtest.h>

#include <random>

#include "parasight/reconstruction/live_points.h"

namespace parasight::reconstruction {
namespace {

struct Walk {
  MapSnapshot map;                            // holds the intrinsics and (some) points
  std::vector<Eigen::Vector3d> points;        // the truth, by track id
  std::vector<Pose> poses;                    // a camera sliding sideways past them
  std::vector<std::vector<TrackObservation>> frames;
};

Walk MakeWalk(double noise_px, std::uint32_t seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> unit(-1, 1);
  std::normal_distribution<double> noise(0, noise_px);
  Walk w;
  w.map.version = 1;
  w.map.intrinsics = Intrinsics::FromFieldOfView(640, 480, 60);
  w.map.cameras[0] = MapCameraEstimate{};
  for (int p = 0; p < 200; ++p) w.points.emplace_back(2 * unit(random), 1.5 * unit(random), 6 + 2 * unit(random));
  for (int f = 0; f < 40; ++f) {
    const Eigen::Vector3d eye(0.05 * f, 0, 0);
    w.poses.push_back(Pose::CamFromWorldLookAt(eye, eye + Eigen::Vector3d(0, 0, 1), {0, -1, 0}));
    std::vector<TrackObservation> observations;
    for (std::size_t p = 0; p < w.points.size(); ++p) {
      const Eigen::Vector3d c = w.poses.back() * w.points[p];
      Eigen::Vector2d pixel = w.map.intrinsics.Project(c);
      if (c.z() <= 0 || pixel.x() < 0 || pixel.y() < 0 || pixel.x() > 639 || pixel.y() > 479) continue;
      pixel += Eigen::Vector2d(noise(random), noise(random));
      observations.push_back({p, pixel, 1.0});
    }
    w.frames.push_back(std::move(observations));
  }
  return w;
}

TEST(LivePoints, TracksSeenWithEnoughParallaxAreTriangulatedToTheNoise) {
  Walk w = MakeWalk(0.5, 3);
  for (int p = 0; p < 50; ++p) w.map.points[static_cast<std::uint64_t>(p)].position = w.points[static_cast<std::size_t>(p)];
  LivePoints live;
  for (std::size_t f = 0; f < w.poses.size(); ++f) live.AddPosedFrame(w.poses[f], w.frames[f], w.map);
  ASSERT_GT(live.points().size(), 100u);
  std::vector<double> errors;
  for (const auto& [track, x] : live.points()) {
    EXPECT_GE(track, 50u) << "the map's tracks are not triangulated again";
    errors.push_back((x - w.points[track]).norm());
  }
  std::sort(errors.begin(), errors.end());
  // Triangulated as soon as the rays part by 2 degrees: at depth 6 a baseline of about 0.21, so a
  // depth error of about z^2 sigma / (f b) = 36 * 0.5 / (554 * 0.21) = 0.15 for 0.5 px of noise.
  EXPECT_LT(errors[errors.size() / 2], 0.15);
  EXPECT_LT(errors.back(), 0.8);
  // Too little parallax: a camera that does not move triangulates nothing.
  LivePoints still;
  for (int f = 0; f < 30; ++f) still.AddPosedFrame(w.poses[0], w.frames[0], w.map);
  EXPECT_TRUE(still.points().empty());
  EXPECT_GT(still.summary().refused, 0u);
}

TEST(LivePoints, ANewMapTakesOverTheTracksItHas) {
  Walk w = MakeWalk(0.0, 4);
  LivePoints live;
  for (std::size_t f = 0; f < w.poses.size(); ++f) live.AddPosedFrame(w.poses[f], w.frames[f], w.map);
  const std::size_t before = live.points().size();
  ASSERT_GT(before, 100u);
  MapSnapshot next = w.map;
  next.version = 2;
  std::size_t taken = 0;
  for (const auto& [track, x] : live.points()) {
    if (track % 2 == 0) {
      next.points[track].position = w.points[track];
      ++taken;
    }
  }
  live.ForgetMapped(next);
  EXPECT_EQ(live.points().size(), before - taken);
  EXPECT_EQ(live.summary().forgotten, taken);
  for (const auto& [track, x] : live.points()) EXPECT_NE(track % 2, 0u);
}

}  // namespace
}  // namespace parasight::reconstruction
