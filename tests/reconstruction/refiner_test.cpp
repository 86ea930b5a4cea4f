// Bundle adjustment against synthetic ground truth: perturbed cameras and points return to the
// truth up to the noise, released intrinsics recover the focal length and distortion, outliers are
// dropped, fixed blocks stay put.

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <optional>
#include <random>

#include <Eigen/Geometry>

#include "parasight/reconstruction/refiner.h"
#include "parasight/reconstruction/reprojection.h"
#include "parasight/reconstruction/similarity.h"

namespace parasight::reconstruction {
namespace {

// The analytic Jacobians the refiner's cost uses agree with central differences of the same
// residual, for every distortion model, in all seven pose components, the point and the intrinsics.
TEST(Reprojection, AnalyticJacobiansMatchCentralDifferences) {
  std::mt19937 random(7);
  std::uniform_real_distribution<double> unit(-1, 1);
  for (DistortionModel model : {DistortionModel::kNone, DistortionModel::kBrown, DistortionModel::kPoelman3D,
                                DistortionModel::kFisheye}) {
    for (int trial = 0; trial < 20; ++trial) {
      const Eigen::Quaterniond q = Eigen::Quaterniond(Eigen::AngleAxisd(0.8 * unit(random),
                                                                        Eigen::Vector3d(unit(random), unit(random), 1).normalized()));
      std::array<double, 7> pose = {q.x(), q.y(), q.z(), q.w(), 0.3 * unit(random), 0.2 * unit(random), 5 + unit(random)};
      std::array<double, 3> point = {unit(random), unit(random), unit(random)};
      // fx, cx, cy and every coefficient of the model (Brown's rational k4-k6 and tangential p1 p2 too).
      std::array<double, kIntrinsicsParameters> k{500 + 50 * unit(random), 320, 240};
      for (int c = 0; c < kMaxDistortionCoefficients; ++c) k[static_cast<std::size_t>(3 + c)] = (c < 2 ? 0.1 : 0.02) * unit(random);
      ReprojectionInput in{pose.data(), point.data(), k.data(), {300, 200}, 0.7, 1.02, model};
      double r[2];
      std::array<double, 14> jp{};
      std::array<double, 6> jx{};
      std::array<double, 2 * kIntrinsicsParameters> jk{};
      ASSERT_TRUE(EvaluateReprojection(in, r, jp.data(), jx.data(), jk.data()));
      auto check = [&](double* values, int n, const double* analytic, const char* what) {
        for (int i = 0; i < n; ++i) {
          const double h = 1e-6 * std::max(1.0, std::abs(values[i]));
          const double saved = values[i];
          double plus[2], minus[2];
          values[i] = saved + h;
          EvaluateReprojection(in, plus, nullptr, nullptr, nullptr);
          values[i] = saved - h;
          EvaluateReprojection(in, minus, nullptr, nullptr, nullptr);
          values[i] = saved;
          for (int row = 0; row < 2; ++row) {
            const double numeric = (plus[row] - minus[row]) / (2 * h);
            EXPECT_NEAR(analytic[row * n + i], numeric, 1e-5 * std::max(1.0, std::abs(numeric)))
                << what << " component " << i << " row " << row << " model " << static_cast<int>(model);
          }
        }
      };
      check(pose.data(), 7, jp.data(), "pose");
      check(point.data(), 3, jx.data(), "point");
      check(k.data(), kIntrinsicsParameters, jk.data(), "intrinsics");
      // And the residual is the projection the rest of the code uses (Intrinsics::Project).
      Intrinsics intrinsics;
      intrinsics.width = 640;
      intrinsics.height = 480;
      intrinsics.fx = k[0];
      intrinsics.fy = 1.02 * k[0];
      intrinsics.cx = k[1];
      intrinsics.cy = k[2];
      intrinsics.model = model;
      intrinsics.SetCoefficients(k.data() + 3);
      const Eigen::Vector3d c = q * Eigen::Vector3d(point[0], point[1], point[2]) + Eigen::Vector3d(pose[4], pose[5], pose[6]);
      const Eigen::Vector2d expected = 0.7 * (intrinsics.Project(c) - Eigen::Vector2d(300, 200));
      EXPECT_NEAR(r[0], expected.x(), 1e-9);
      EXPECT_NEAR(r[1], expected.y(), 1e-9);
    }
  }
}

struct Truth {
  BundleProblem problem;  // perturbed, to be refined
  BundleProblem exact;
};

Truth MakeScene(double noise_px, double outliers, Intrinsics intrinsics, std::uint32_t seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> unit(-1, 1);
  std::normal_distribution<double> noise(0, noise_px);
  Truth t;
  t.exact.intrinsics = {intrinsics};
  for (int c = 0; c < 12; ++c) {
    const double angle = 0.15 * c;
    const Eigen::Vector3d eye(6 * std::cos(angle), 6 * std::sin(angle), 1.5 + 0.1 * c);
    t.exact.cameras.push_back({Pose::CamFromWorldLookAt(eye, {0, 0, 0.5}, {0, 0, 1}), 0, false});
  }
  for (int p = 0; p < 250; ++p) t.exact.points.push_back({Eigen::Vector3d(1.5 * unit(random), 1.5 * unit(random), 1 + unit(random)), false});
  for (int c = 0; c < 12; ++c) {
    for (int p = 0; p < 250; ++p) {
      const BundleCamera& camera = t.exact.cameras[static_cast<std::size_t>(c)];
      const Eigen::Vector3d x = camera.cam_from_world.rotation() * t.exact.points[static_cast<std::size_t>(p)].position +
                                camera.cam_from_world.translation();
      Eigen::Vector2d pixel = intrinsics.Project(x);
      if (pixel.x() < 0 || pixel.y() < 0 || pixel.x() >= intrinsics.width || pixel.y() >= intrinsics.height) continue;
      pixel += Eigen::Vector2d(noise(random), noise(random));
      if (0.5 + 0.5 * unit(random) < outliers) pixel += Eigen::Vector2d(15 + 10 * unit(random), -15 + 10 * unit(random));
      t.exact.observations.push_back({c, p, pixel, 1.0, false});
    }
  }
  t.problem = t.exact;
  for (std::size_t c = 1; c < t.problem.cameras.size(); ++c) {  // camera 0 stays: it fixes the gauge
    const Pose& pose = t.problem.cameras[c].cam_from_world;
    const Eigen::Quaterniond turn(Eigen::AngleAxisd(0.02, Eigen::Vector3d(unit(random), unit(random), unit(random)).normalized()));
    t.problem.cameras[c].cam_from_world = Pose(turn * pose.rotation(), pose.translation() + 0.05 * Eigen::Vector3d(unit(random), unit(random), unit(random)));
  }
  for (BundlePoint& p : t.problem.points) p.position += 0.05 * Eigen::Vector3d(unit(random), unit(random), unit(random));
  t.problem.cameras[0].fixed = true;
  return t;
}

// Camera centres after a similarity alignment with the truth (BA leaves scale free), RMS.
double CentreRms(const BundleProblem& a, const BundleProblem& b) {
  std::vector<Eigen::Vector3d> from, to;
  for (std::size_t c = 0; c < a.cameras.size(); ++c) {
    from.push_back(a.cameras[c].cam_from_world.Center());
    to.push_back(b.cameras[c].cam_from_world.Center());
  }
  Expected<Similarity> s = AlignSimilarity(from, to);
  double sum = 0;
  for (std::size_t i = 0; i < from.size(); ++i) sum += ((*s)(from[i]) - to[i]).squaredNorm();
  return std::sqrt(sum / static_cast<double>(from.size()));
}

TEST(Refine, PerturbedCamerasAndPointsReturnToTheTruthUpToTheNoise) {
  Truth t = MakeScene(0.5, 0.0, Intrinsics::FromFieldOfView(640, 480, 60), 1);
  const double before = CentreRms(t.problem, t.exact);
  Expected<RefinerSummary> s = Refine(&t.problem);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_GT(s->initial_rms_px, 5.0);
  EXPECT_NEAR(s->final_rms_px, 0.5 * std::sqrt(2.0), 0.1);
  EXPECT_LT(CentreRms(t.problem, t.exact), 0.05 * before);
  EXPECT_EQ(s->dropped, 0);
}

TEST(Refine, ReleasedIntrinsicsRecoverFocalLengthAndBrownDistortion) {
  Intrinsics k = Intrinsics::FromFieldOfView(640, 480, 60);
  k.model = DistortionModel::kBrown;
  k.k1 = -0.12;
  k.k2 = 0.02;
  Truth t = MakeScene(0.3, 0.0, k, 2);
  t.problem.intrinsics[0].fx *= 1.08;  // a webcam's unknown focal length, guessed 8 % long
  t.problem.intrinsics[0].fy *= 1.08;
  t.problem.intrinsics[0].k1 = 0;
  t.problem.intrinsics[0].k2 = 0;
  RefinerOptions options;
  options.refine_focal = true;
  options.refine_distortion = true;
  Expected<RefinerSummary> s = Refine(&t.problem, options);
  ASSERT_TRUE(s.ok());
  EXPECT_TRUE(s->intrinsics_released);
  EXPECT_NEAR(t.problem.intrinsics[0].fx / k.fx, 1.0, 0.01);
  // The lens as a map: k1 and k2 trade against each other along a valley the image barely
  // constrains (two compilers' rounding end 0.02 apart in k1 on the same scene), but every ray the
  // scene shows must land where the true lens puts it.
  double worst_px = 0;
  for (const BundleObservation& o : t.problem.observations) {
    const std::optional<Eigen::Vector3d> ray = k.Unproject(o.pixel);
    ASSERT_TRUE(ray.has_value());
    worst_px = std::max(worst_px, (t.problem.intrinsics[0].Project(*ray) - o.pixel).norm());
  }
  EXPECT_LT(worst_px, 1.0);
  EXPECT_NEAR(t.problem.intrinsics[0].k1, k.k1, 0.04);
  EXPECT_LT(s->final_rms_px, 0.6);
}

TEST(Refine, PoelmanThreeDDistortionIsRefinedToo) {
  Intrinsics k = Intrinsics::FromFieldOfView(640, 480, 60);
  k.model = DistortionModel::kPoelman3D;
  k.kappa = 0.08;
  Truth t = MakeScene(0.3, 0.0, k, 3);
  t.problem.intrinsics[0].kappa = 0;
  RefinerOptions options;
  options.refine_distortion = true;
  Expected<RefinerSummary> s = Refine(&t.problem, options);
  ASSERT_TRUE(s.ok());
  EXPECT_NEAR(t.problem.intrinsics[0].kappa, 0.08, 0.01);
  EXPECT_DOUBLE_EQ(t.problem.intrinsics[0].fx, k.fx);  // not released
}

TEST(Refine, GrossOutliersAreDroppedAndTheRestFitsTheNoise) {
  Truth t = MakeScene(0.5, 0.05, Intrinsics::FromFieldOfView(640, 480, 60), 4);
  Expected<RefinerSummary> s = Refine(&t.problem);
  ASSERT_TRUE(s.ok());
  const int expected = static_cast<int>(0.05 * static_cast<double>(t.problem.observations.size()));
  EXPECT_GT(s->dropped, expected / 2);
  EXPECT_LT(s->dropped, expected * 2);
  EXPECT_LT(s->final_rms_px, 1.0);
  EXPECT_LT(CentreRms(t.problem, t.exact), 0.01);
}

TEST(Refine, FixedCamerasAndPointsDoNotMove) {
  Truth t = MakeScene(0.5, 0.0, Intrinsics::FromFieldOfView(640, 480, 60), 5);
  t.problem.cameras[3].fixed = true;
  t.problem.points[7].fixed = true;
  const Pose before = t.problem.cameras[3].cam_from_world;
  const Eigen::Vector3d point = t.problem.points[7].position;
  ASSERT_TRUE(Refine(&t.problem).ok());
  EXPECT_LT((t.problem.cameras[3].cam_from_world.translation() - before.translation()).norm(), 1e-12);
  EXPECT_LT((t.problem.points[7].position - point).norm(), 1e-12);
}

TEST(Refine, MalformedProblemsAreRefused) {
  Truth t = MakeScene(0.5, 0.0, Intrinsics::FromFieldOfView(640, 480, 60), 6);
  t.problem.observations[0].point = 100000;
  EXPECT_EQ(Refine(&t.problem).status().code(), StatusCode::kInvalidArgument);
  BundleProblem empty;
  empty.intrinsics = {Intrinsics()};
  EXPECT_FALSE(Refine(&empty).ok());
  Truth good = MakeScene(0.5, 0.0, Intrinsics::FromFieldOfView(640, 480, 60), 6);
  RefinerOptions options;
  options.pre_release_function_tolerance = 0;
  EXPECT_EQ(Refine(&good.problem, options).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace parasight::reconstruction
