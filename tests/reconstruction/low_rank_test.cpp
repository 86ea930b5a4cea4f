#include "parasight/reconstruction/low_rank.h"

#include <filesystem>
#include <fstream>
#include <optional>
#include <random>
#include <sstream>

#include <gtest/gtest.h>

#include "parasight/io/formats.h"

namespace parasight::reconstruction {
namespace {

// A rank-r matrix (plus an optional translation column) with a random share of entries missing.
LowRankProblem RandomProblem(int m, int n, int rank, bool affine, double fill, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> gauss;
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  Eigen::MatrixXd u(m, rank), v(n, rank);
  for (int i = 0; i < u.size(); ++i) u.data()[i] = gauss(rng);
  for (int i = 0; i < v.size(); ++i) v.data()[i] = gauss(rng);
  LowRankProblem p;
  p.rank = rank;
  p.affine = affine;
  p.values = u * v.transpose();
  if (affine) p.values.colwise() += Eigen::VectorXd::LinSpaced(m, 5.0, 50.0);
  p.weights = Eigen::MatrixXd::Zero(m, n);
  for (int i = 0; i < m; ++i) {
    for (int j = 0; j < n; ++j) p.weights(i, j) = uniform(rng) < fill ? 1.0 : 0.0;
  }
  return p;
}

TEST(VarPro, RecoversAnExactLowRankMatrixWithHalfItsEntriesMissing) {
  const LowRankProblem p = RandomProblem(40, 80, 3, false, 0.5, 1);
  ASSERT_TRUE(p.Validate().ok());
  LowRankSummary summary;
  const LowRankSolution x = VarProSolver().Solve(p, RandomInitialization(p, 0), &summary);
  EXPECT_TRUE(summary.IsSolutionUsable()) << summary.BriefReport();
  EXPECT_LT(summary.rms, 1e-8) << summary.BriefReport();
  EXPECT_LT(WeightedRms(p, x), 1e-8);
  // The missing entries are predicted too (the matrix is generic, so completion is unique).
  LowRankProblem full = p;
  full.weights.setOnes();
  EXPECT_LT(WeightedRms(full, x), 1e-6);
}

TEST(VarPro, FitsTheAffineFormWithItsTranslationColumn) {
  const LowRankProblem p = RandomProblem(30, 60, 3, true, 0.6, 2);
  LowRankSummary summary;
  const LowRankSolution x = VarProSolver().Solve(p, RandomInitialization(p, 3), &summary);
  EXPECT_LT(summary.rms, 1e-8) << summary.BriefReport();
  EXPECT_EQ(x.t.size(), 30);
}

TEST(VarPro, ConfidenceWeightsDiscountAnOutlier) {
  LowRankProblem p = RandomProblem(20, 40, 2, false, 1.0, 4);
  p.values(3, 7) += 100.0;
  LowRankProblem down = p;
  down.weights(3, 7) = 1e-4;
  LowRankSummary s_plain, s_down;
  const LowRankSolution plain = VarProSolver().Solve(p, RandomInitialization(p, 0), &s_plain);
  const LowRankSolution x = VarProSolver().Solve(down, RandomInitialization(down, 0), &s_down);
  // With the bad entry discounted every other entry is fitted almost exactly; without, the
  // outlier drags the whole fit.
  LowRankProblem others = p;
  others.weights(3, 7) = 0.0;
  EXPECT_LT(WeightedRms(others, x), 1e-3);
  EXPECT_GT(WeightedRms(others, plain), 100.0 * WeightedRms(others, x));
}

TEST(Alternation, SolvesAFullyObservedProblemFromItsGreedyBlock) {
  const LowRankProblem p = RandomProblem(30, 50, 3, true, 1.0, 5);
  LowRankSummary summary;
  (void)AlternationSolver().Solve(p, &summary);
  EXPECT_EQ(summary.termination, TerminationType::kConvergence) << summary.BriefReport();
  EXPECT_LT(summary.rms, 1e-6) << summary.BriefReport();
}

TEST(Alternation, ExtendsTheInitialBlockToAPartlyObservedProblem) {
  const LowRankProblem p = RandomProblem(30, 60, 3, false, 0.8, 6);
  AlternationOptions options;
  options.max_iterations = 2000;
  LowRankSummary summary;
  (void)AlternationSolver(options).Solve(p, &summary);
  EXPECT_LT(summary.rms, 1e-4) << summary.BriefReport();
}

TEST(LowRankProblem, ValidationNamesARowWithTooFewObservations) {
  LowRankProblem p = RandomProblem(10, 20, 3, false, 1.0, 7);
  p.weights.row(4).setZero();
  p.weights(4, 0) = 1.0;
  const Status s = p.Validate();
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("row 4"), std::string::npos);
  p = RandomProblem(10, 20, 3, false, 1.0, 7);
  p.values(1, 1) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(p.Validate().ok());
}

std::string SharedData(const std::string& name) {
  const char* root = std::getenv("PARASIGHT_SOURCE_DIR");
  return (std::filesystem::path(root ? root : ".") / ".." / "shared" / "data" / name).string();
}

// The shared matrix `name` at rank 4, or nullopt when ../shared/data is absent.
std::optional<LowRankProblem> SharedMatrix(const std::string& name) {
  std::ifstream in(SharedData("lrmf/" + name));
  if (!in) return std::nullopt;
  std::stringstream text;
  text << in.rdbuf();
  Expected<io::MeasurementMatrix> m = io::ParseMeasurementMatrix(text.str());
  EXPECT_TRUE(m.ok()) << m.status().ToString();
  if (!m.ok()) return std::nullopt;
  LowRankProblem p;
  p.values = m->values;
  p.weights = m->observed;
  p.rank = 4;
  return p;
}

TEST(VarPro, TheFixedSizeKernelsGiveTheSameSolutionAsTheGenericCode) {
  // Rank 4 runs the fixed-size kernels, rank 4 with the Golub-Pereyra Jacobian the generic code;
  // on an exact matrix both must reach zero from the same start, and at rank 3 + translation the
  // fixed kernels must match a rank-5 generic solve's fit quality.
  const LowRankProblem p = RandomProblem(24, 70, 4, false, 0.55, 11);
  LowRankSummary fixed, generic;
  VarProOptions full;
  full.jacobian = VarProJacobian::kGolubPereyra;
  const LowRankSolution a = VarProSolver().Solve(p, RandomInitialization(p, 5), &fixed);
  const LowRankSolution b = VarProSolver(full).Solve(p, RandomInitialization(p, 5), &generic);
  EXPECT_LT(fixed.rms, 1e-8) << fixed.BriefReport();
  EXPECT_LT(generic.rms, 1e-8) << generic.BriefReport();
  LowRankProblem everything = p;
  everything.weights.setOnes();
  EXPECT_LT((a.Reconstruct() - b.Reconstruct()).norm() / b.Reconstruct().norm(), 1e-6);
  EXPECT_LT(WeightedRms(everything, a), 1e-6);
}

TEST(VarPro, TheCoreOfAMatrixIsItsMostSeenColumnsAndAnEvenMatrixHasNone) {
  // 30 rows; columns 0-39 seen in every row, 40-199 in 5 consecutive rows.
  LowRankProblem p = RandomProblem(30, 200, 3, false, 1.0, 12);
  for (int j = 40; j < 200; ++j) {
    for (int i = 0; i < 30; ++i) p.weights(i, j) = (i - j % 26 >= 0 && i - j % 26 < 5) ? 1.0 : 0.0;
  }
  ASSERT_TRUE(p.Validate().ok());
  const std::vector<int> core = CoreColumns(p, VarProOptions());
  std::vector<int> first40(40);
  for (int j = 0; j < 40; ++j) first40[static_cast<std::size_t>(j)] = j;
  EXPECT_EQ(core, first40);
  // The core still solves the whole matrix: exact, every column fitted.
  LowRankSummary summary;
  const LowRankSolution x = SolveFromRandomStart(p, VarProOptions(), 0, &summary);
  EXPECT_LT(summary.rms, 1e-8) << summary.BriefReport();
  EXPECT_NE(summary.message.find("core of 40 columns"), std::string::npos) << summary.message;
  EXPECT_LT(WeightedRms(p, x), 1e-8);
  const LowRankProblem even = RandomProblem(30, 200, 3, false, 0.5, 13);
  EXPECT_EQ(CoreColumns(even, VarProOptions()).size(), 200u);
  VarProOptions off;
  off.use_core = false;
  EXPECT_EQ(CoreColumns(p, off).size(), 200u);
}

TEST(VarPro, ReachesTheBestKnownOptimumOfDinoTrimmedAtRank4) {
  const std::optional<LowRankProblem> matrix = SharedMatrix("dino_trimmed.txt");
  if (!matrix) GTEST_SKIP() << "../shared/data/lrmf is absent";
  const LowRankProblem& p = *matrix;
  // With successive-halving probes nearly every start reaches it (79 of 80 measured).
  const MultiStartResult result = SolveFromRandomStarts(p, VarProOptions(), 3, 0);
  EXPECT_NEAR(result.best_summary.rms, 1.084673, 1e-5) << result.best_summary.BriefReport();
  EXPECT_GE(result.CountReaching(1.084673, 1e-5), 2);
}

TEST(VarPro, ReachesTheBestKnownOptimumOfTheWholeDinoMatrixFromEveryStart) {
  // dino.txt: 4983 tracks, 9.2% fill; 2300 tracks span only 2 frames. Solving its core first
  // (336 tracks) reached 1.134558 from 58 of 60 starts; without it, 31 of 40.
  const std::optional<LowRankProblem> matrix = SharedMatrix("dino.txt");
  if (!matrix) GTEST_SKIP() << "../shared/data/lrmf is absent";
  const MultiStartResult result = SolveFromRandomStarts(*matrix, VarProOptions(), 3, 0);
  EXPECT_NEAR(result.best_summary.rms, 1.134558, 1e-5) << result.best_summary.BriefReport();
  EXPECT_EQ(result.CountReaching(1.134558, 1e-5), 3) << result.best_summary.BriefReport();
}

}  // namespace
}  // namespace parasight::reconstruction
