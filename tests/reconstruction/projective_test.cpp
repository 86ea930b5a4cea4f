#include "parasight/reconstruction/projective.h"

#include <random>

#include <gtest/gtest.h>

#include "synthetic_sfm.h"

namespace parasight::reconstruction {
namespace {

using testing::MakeSequence;
using testing::Measure;
using testing::SequenceOptions;

// 30 frames at distance 3 (the object's depth spread a third of its distance), 30 % of the
// observations missing.
SequenceOptions CloseRange(double noise_pixels) {
  SequenceOptions o;
  o.depth = 3.0;
  o.noise_pixels = noise_pixels;
  o.fill = 0.7;
  o.frames = 30;
  return o;
}

TEST(Projective, AnalyticJacobiansMatchCentralDifferences) {
  std::mt19937 rng(3);
  std::normal_distribution<double> gauss;
  for (int trial = 0; trial < 20; ++trial) {
    Eigen::Matrix<double, 3, 4> m;
    for (int k = 0; k < 12; ++k) m(k / 4, k % 4) = gauss(rng);
    m(2, 3) = 5.0;  // in front
    const Eigen::Vector3d s(gauss(rng), gauss(rng), gauss(rng));
    Eigen::Matrix<double, 2, 12> d_motion;
    Eigen::Matrix<double, 2, 3> d_point;
    ProjectHomogeneous(m, s, &d_motion, &d_point);
    // Central differences at h = 1e-6 agree to about 1e-8 (rounding, which moves with the
    // compiler's instruction choice); a wrong term is off by its own size.
    const double h = 1e-6;
    for (int k = 0; k < 12; ++k) {
      Eigen::Matrix<double, 3, 4> plus = m, minus = m;
      plus(k / 4, k % 4) += h;
      minus(k / 4, k % 4) -= h;
      const Eigen::Vector2d numeric = (ProjectHomogeneous(plus, s) - ProjectHomogeneous(minus, s)) / (2 * h);
      EXPECT_NEAR((numeric - d_motion.col(k)).norm(), 0.0, 1e-7) << "motion entry " << k;
    }
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d plus = s, minus = s;
      plus(k) += h;
      minus(k) -= h;
      const Eigen::Vector2d numeric = (ProjectHomogeneous(m, plus) - ProjectHomogeneous(m, minus)) / (2 * h);
      EXPECT_NEAR((numeric - d_point.col(k)).norm(), 0.0, 1e-7) << "point coordinate " << k;
    }
  }
}

// Close range (the object's depth spread is a third of its distance) with a third of the
// observations missing, no noise: from the paraperspective start, both parametrizations end on
// the true shape and motion.
TEST(Projective, RecoversANoiselessCloseRangeBlockWithMissingDataExactly) {
  const auto seq = MakeSequence(CloseRange(0.0));
  for (ProjectiveParametrization parametrization : {ProjectiveParametrization::kFull, ProjectiveParametrization::kDepthShape}) {
    ProjectiveOptions options;
    options.parametrization = parametrization;
    options.max_iterations = 200;
    ProjectiveSummary summary;
    const auto result = FactorizeBlockProjective(seq.block, FactorizerOptions{}, options, &summary);
    ASSERT_TRUE(result.ok()) << ProjectiveParametrizationName(parametrization) << ": " << result.status().ToString();
    const testing::Errors e = Measure(seq, *result);
    EXPECT_LT(e.shape, 1e-6) << summary.BriefReport();
    EXPECT_LT(e.rotation_radians, 1e-6) << summary.BriefReport();
    EXPECT_LT(summary.projective_rms, 1e-9) << summary.BriefReport();
  }
}

TEST(Projective, TheDepthShapeFormMatchesEachPointsFirstObservationExactly) {
  const auto seq = MakeSequence(CloseRange(1.0));
  ProjectiveOptions options;
  options.parametrization = ProjectiveParametrization::kDepthShape;
  ProjectiveSummary summary;
  FactorizationSummary start_summary;
  const auto start = FactorizeBlock(seq.block, FactorizerOptions{}, &start_summary);
  ASSERT_TRUE(start.ok());
  const auto pf = DecomposeProjective(seq.block, ProjectiveFromEuclidean(*start), options, &summary);
  ASSERT_TRUE(pf.ok()) << pf.status().ToString();
  for (int p = 0; p < seq.block.points(); ++p) {
    int first = 0;
    while (seq.block.confidence(first, p) <= 0) ++first;
    const Eigen::Vector3d x = pf->motion[static_cast<std::size_t>(first)] * pf->shape.col(p);
    EXPECT_NEAR(x.x() / x.z(), seq.block.u(first, p), 1e-9);
    EXPECT_NEAR(x.y() / x.z(), seq.block.v(first, p), 1e-9);
  }
  EXPECT_LT(summary.projective_rms, summary.initial_rms);
}

// Poelman 4.4: where foreshortening is strong the projective block is far more accurate than the
// paraperspective one it starts from.
TEST(Projective, AtCloseRangeItsShapeIsAtLeastThreeTimesMoreAccurateThanParaperspective) {
  double projective = 0.0, paraperspective = 0.0;
  for (unsigned seed = 0; seed < 3; ++seed) {
    SequenceOptions o;
    o.depth = 3.0;
    o.noise_pixels = 1.0;
    o.seed = seed;
    const auto seq = MakeSequence(o);
    const auto start = FactorizeBlock(seq.block, FactorizerOptions{}, nullptr);
    ASSERT_TRUE(start.ok());
    ProjectiveSummary summary;
    const auto pf = DecomposeProjective(seq.block, ProjectiveFromEuclidean(*start), ProjectiveOptions{}, &summary);
    ASSERT_TRUE(pf.ok()) << pf.status().ToString();
    const auto result = NormalizeProjective(seq.block, *pf, ProjectiveOptions{}, &summary);
    ASSERT_TRUE(result.ok()) << result.status().ToString();
    projective += Measure(seq, *result).shape;
    paraperspective += Measure(seq, *start).shape;
  }
  EXPECT_LT(3.0 * projective, paraperspective) << "projective " << projective / 3 << ", paraperspective " << paraperspective / 3;
}

// 4.4.1.6: motion that no 4x4 A makes Euclidean is reported, never returned as a block.
TEST(Projective, MotionThatNoTransformMakesEuclideanIsReportedNotReturned) {
  SequenceOptions o;
  o.depth = 3.0;
  o.frames = 20;
  const auto seq = MakeSequence(o);
  std::mt19937 rng(11);
  std::normal_distribution<double> gauss;
  ProjectiveFactorization random;
  for (int f = 0; f < o.frames; ++f) {
    Eigen::Matrix<double, 3, 4> m;
    for (int k = 0; k < 12; ++k) m(k / 4, k % 4) = gauss(rng);
    m(2, 3) = 10.0;
    random.motion.push_back(m);
  }
  random.shape = Eigen::Matrix4Xd::Random(4, seq.block.points());
  random.shape.row(3).setOnes();
  ProjectiveSummary summary;
  const auto result = NormalizeProjective(seq.block, random, ProjectiveOptions{}, &summary);
  EXPECT_FALSE(result.ok());
  EXPECT_TRUE(summary.status == ProjectiveStatus::kNotEuclidean || summary.status == ProjectiveStatus::kInconsistent)
      << summary.BriefReport();
  EXPECT_FALSE(summary.message.empty());
}

TEST(Projective, AStartThatDoesNotMatchTheBlockIsAnInvalidArgument) {
  SequenceOptions o;
  o.frames = 10;
  const auto seq = MakeSequence(o);
  ProjectiveFactorization wrong;
  wrong.motion.resize(3);
  wrong.shape = Eigen::Matrix4Xd::Zero(4, 2);
  ProjectiveSummary summary;
  const auto result = DecomposeProjective(seq.block, wrong, ProjectiveOptions{}, &summary);
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(summary.status, ProjectiveStatus::kInvalidInput);
}

}  // namespace
}  // namespace parasight::reconstruction
