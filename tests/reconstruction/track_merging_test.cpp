// Joining tracks of one point across a loop: a turntable-like circle of cameras where some points'
// tracks were broken in two at the loop (seen at the end, then again at the start under a new id).

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <set>

#include "parasight/reconstruction/track_merging.h"

namespace parasight::reconstruction {
namespace {

Pose LookingAtTheOrigin(double angle) {
  const Eigen::Vector3d centre(5 * std::cos(angle), 0.3, 5 * std::sin(angle));
  const Eigen::Vector3d z = (-centre).normalized();
  const Eigen::Vector3d x = Eigen::Vector3d::UnitY().cross(z).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d r;
  r << x.transpose(), y.transpose(), z.transpose();
  return Pose(r, -(r * centre));
}

struct Loop {
  BundleProblem problem;
  std::vector<int> truth_of_point;  // which scene point each problem point is
};

// 36 cameras, 10 degrees apart; scene point k is seen by 5 consecutive cameras starting at a
// random one, wrapping round the circle. Where its cameras wrap (35 -> 0), the track is broken:
// the cameras before the wrap observe one problem point, those after another.
Loop MakeLoop(int scene_points, double pixel_noise, std::uint32_t seed) {
  Loop loop;
  loop.problem.intrinsics = {Intrinsics::FromFieldOfView(640, 480, 40)};
  for (int c = 0; c < 36; ++c) loop.problem.cameras.push_back({LookingAtTheOrigin(c * M_PI / 18), 0, c == 0});
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> unit(-1, 1);
  std::normal_distribution<double> noise(0, pixel_noise);
  std::uniform_int_distribution<int> first_camera(0, 35);
  for (int k = 0; k < scene_points; ++k) {
    const Eigen::Vector3d x(unit(rng), unit(rng), unit(rng));
    const int first = first_camera(rng);
    int point = -1;
    for (int i = 0; i < 5; ++i) {
      const int c = (first + i) % 36;
      if (point < 0 || c == 0) {  // a new track at the start and where the circle wraps
        point = static_cast<int>(loop.problem.points.size());
        loop.problem.points.push_back({x + Eigen::Vector3d(unit(rng), unit(rng), unit(rng)) * 1e-3, false});
        loop.truth_of_point.push_back(k);
      }
      const Eigen::Vector2d pixel = loop.problem.intrinsics[0].Project(loop.problem.cameras[static_cast<std::size_t>(c)].cam_from_world * x);
      loop.problem.observations.push_back({c, point, pixel + Eigen::Vector2d(noise(rng), noise(rng)), 1.0, false});
    }
  }
  return loop;
}

TEST(TrackMerging, JoinsTheTwoHalvesOfTracksBrokenAtTheLoopAndNothingElse) {
  Loop loop = MakeLoop(400, 0.3, 7);
  // Broken tracks whose halves are both seen at least twice (a single observation is not merged:
  // TrackMergingOptions::min_observations).
  std::vector<int> observations(loop.problem.points.size(), 0);
  for (const BundleObservation& o : loop.problem.observations) ++observations[static_cast<std::size_t>(o.point)];
  int broken = 0;
  for (std::size_t p = 1; p < loop.problem.points.size(); ++p) {
    broken += loop.truth_of_point[p] == loop.truth_of_point[p - 1] && observations[p] >= 2 && observations[p - 1] >= 2;
  }
  ASSERT_GT(broken, 20);
  const std::vector<std::pair<int, int>> merged = MergeRevisitedPoints(&loop.problem, {});
  int right = 0;
  for (const auto& [kept, absorbed] : merged) {
    right += loop.truth_of_point[static_cast<std::size_t>(kept)] == loop.truth_of_point[static_cast<std::size_t>(absorbed)];
  }
  std::printf("%d broken tracks, %zu merged, %d of them right\n", broken, merged.size(), right);
  EXPECT_EQ(right, static_cast<int>(merged.size())) << "a false merge";
  EXPECT_EQ(static_cast<int>(merged.size()), broken);
  // The absorbed points' observations now belong to the kept ones.
  std::set<int> absorbed_points;
  for (const auto& [kept, absorbed] : merged) absorbed_points.insert(absorbed);
  for (const BundleObservation& o : loop.problem.observations) EXPECT_EQ(absorbed_points.count(o.point), 0u);
  // Nothing left to join.
  EXPECT_TRUE(MergeRevisitedPoints(&loop.problem, {}).empty());
}

TEST(TrackMerging, PointsThatOnlyLookAlikeFromOneSideAreNotJoined) {
  // Two scene points 2 cm apart on the circle's axis of symmetry look alike from some cameras, but
  // not from all of both tracks' cameras: the verification in every observation refuses them.
  Loop loop;
  loop.problem.intrinsics = {Intrinsics::FromFieldOfView(640, 480, 40)};
  for (int c = 0; c < 36; ++c) loop.problem.cameras.push_back({LookingAtTheOrigin(c * M_PI / 18), 0, c == 0});
  const Eigen::Vector3d a(0.5, 0.2, 0.0), b(0.5, 0.2, 0.02);
  loop.problem.points = {{a, false}, {b, false}};
  for (int c : {0, 1, 2, 3}) {
    loop.problem.observations.push_back({c, 0, loop.problem.intrinsics[0].Project(loop.problem.cameras[static_cast<std::size_t>(c)].cam_from_world * a), 1.0, false});
  }
  for (int c : {14, 15, 16, 17}) {
    loop.problem.observations.push_back({c, 1, loop.problem.intrinsics[0].Project(loop.problem.cameras[static_cast<std::size_t>(c)].cam_from_world * b), 1.0, false});
  }
  EXPECT_TRUE(MergeRevisitedPoints(&loop.problem, {}).empty());
  // The same point seen from both sides is joined.
  loop.problem.points[1].position = a;
  for (BundleObservation& o : loop.problem.observations) {
    if (o.point == 1) o.pixel = loop.problem.intrinsics[0].Project(loop.problem.cameras[static_cast<std::size_t>(o.camera)].cam_from_world * a);
  }
  EXPECT_EQ(MergeRevisitedPoints(&loop.problem, {}).size(), 1u);
}

}  // namespace
}  // namespace parasight::reconstruction
