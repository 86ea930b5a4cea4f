#include <gtest/gtest.h>

#include <limits>
#include <random>

#include <Eigen/Geometry>

#include "parasight/reconstruction/similarity.h"

namespace parasight::reconstruction {
namespace {

struct Case {
  Similarity truth;
  std::vector<Eigen::Vector3d> from, to;
};

Case MakeCase(int n, double noise, double outliers, std::uint32_t seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> unit(-1, 1);
  std::normal_distribution<double> gauss(0, noise);
  Case c;
  c.truth.scale = 2.7;
  c.truth.rotation = Eigen::AngleAxisd(1.1, Eigen::Vector3d(0.3, -0.5, 0.8).normalized()).toRotationMatrix();
  c.truth.translation = Eigen::Vector3d(4, -2, 7);
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3d p(unit(random), unit(random), 0.5 * unit(random));
    Eigen::Vector3d q = c.truth(p) + Eigen::Vector3d(gauss(random), gauss(random), gauss(random));
    if (0.5 + 0.5 * unit(random) < outliers) q += Eigen::Vector3d(unit(random), unit(random), unit(random)) * 3;
    c.from.push_back(p);
    c.to.push_back(q);
  }
  return c;
}

double Error(const Similarity& a, const Similarity& b) {
  return std::abs(a.scale - b.scale) / b.scale + (a.rotation - b.rotation).norm() + (a.translation - b.translation).norm();
}

TEST(AlignSimilarity, RecoversAnExactTransformAndItsInverse) {
  const Case c = MakeCase(10, 0, 0, 1);
  SimilaritySummary summary;
  Expected<Similarity> s = AlignSimilarity(c.from, c.to, {}, {}, &summary);
  ASSERT_TRUE(s.ok());
  EXPECT_LT(Error(*s, c.truth), 1e-10);
  EXPECT_LT(summary.rms, 1e-10);
  const Eigen::Vector3d p(0.2, -0.4, 0.9);
  EXPECT_LT((s->Inverse()((*s)(p)) - p).norm(), 1e-12);
}

TEST(AlignSimilarity, IsRobustToGrossOutliersWithHuberWeights) {
  const Case c = MakeCase(200, 0.01, 0.2, 2);
  Expected<Similarity> plain = AlignSimilarity(c.from, c.to);
  SimilarityOptions options;
  options.huber = 2.0;  // twice the median residual
  Expected<Similarity> robust = AlignSimilarity(c.from, c.to, {}, options);
  ASSERT_TRUE(plain.ok() && robust.ok());
  EXPECT_LT(Error(*robust, c.truth), 0.02);
  EXPECT_LT(Error(*robust, c.truth), 0.2 * Error(*plain, c.truth));
}

// A block whose refinement put two tracks at a huge depth (nearly parallel rays): in the block's
// coordinates they lie a thousand times farther out than the rest, in the map's where they belong.
// The least-squares start then fits little but those two, with a scale near zero, and the Huber
// passes cannot climb out of it; leaving far-out points out of the start keeps the fit.
TEST(AlignSimilarity, TwoPointsAThousandTimesFartherOutDoNotCollapseTheRobustFit) {
  Case c = MakeCase(100, 0.001, 0, 4);
  for (int i = 0; i < 2; ++i) {
    const Eigen::Vector3d far = Eigen::Vector3d(0.3, -0.2, 1.0 - 2.0 * i) * 1000.0;
    c.from.push_back(far);
    c.to.push_back(c.truth(Eigen::Vector3d(0.1 * i, 0.2, -0.3)));
  }
  SimilarityOptions options;
  options.huber = 2.5;
  Expected<Similarity> robust = AlignSimilarity(c.from, c.to, {}, options);
  ASSERT_TRUE(robust.ok());
  EXPECT_LT(Error(*robust, c.truth), 0.01);
  options.far_out_factor = std::numeric_limits<double>::infinity();  // none left out
  Expected<Similarity> collapsed = AlignSimilarity(c.from, c.to, {}, options);
  ASSERT_TRUE(collapsed.ok());
  EXPECT_LT(collapsed->scale, 0.1 * c.truth.scale);
}

TEST(AlignSimilarity, ZeroWeightsRemovePointsAndWeightsMatter) {
  Case c = MakeCase(50, 0.0, 0, 3);
  std::vector<double> w(50, 1.0);
  for (int i = 0; i < 10; ++i) {
    c.to[static_cast<std::size_t>(i)] += Eigen::Vector3d(5, 0, 0);
    w[static_cast<std::size_t>(i)] = 0;
  }
  Expected<Similarity> s = AlignSimilarity(c.from, c.to, w);
  ASSERT_TRUE(s.ok());
  EXPECT_LT(Error(*s, c.truth), 1e-9);
}

TEST(AlignSimilarity, DegenerateInputIsANumericalErrorNotAGuess) {
  std::vector<Eigen::Vector3d> line = {{0, 0, 0}, {1, 0, 0}, {2, 0, 0}, {3, 0, 0}};
  EXPECT_EQ(AlignSimilarity(line, line).status().code(), StatusCode::kNumerical);
  std::vector<Eigen::Vector3d> two = {{0, 0, 0}, {1, 0, 0}};
  EXPECT_EQ(AlignSimilarity(two, two).status().code(), StatusCode::kNumerical);
  EXPECT_EQ(AlignSimilarity(two, line).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(AlignSimilarity(line, line, {1, 1, -1, 1}).status().code(), StatusCode::kInvalidArgument);
  SimilarityOptions bad;
  bad.max_iterations = 0;
  const Expected<Similarity> refused = AlignSimilarity(line, line, {}, bad);
  EXPECT_EQ(refused.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(refused.status().message().find("max_iterations"), std::string::npos) << refused.status().message();
}

TEST(AlignSimilarity, NeverReturnsAReflection) {
  Case c = MakeCase(20, 0, 0, 4);
  for (Eigen::Vector3d& q : c.to) q.z() = -q.z();  // a mirrored target
  Expected<Similarity> s = AlignSimilarity(c.from, c.to);
  ASSERT_TRUE(s.ok());
  EXPECT_NEAR(s->rotation.determinant(), 1.0, 1e-9);
}

}  // namespace
}  // namespace parasight::reconstruction
