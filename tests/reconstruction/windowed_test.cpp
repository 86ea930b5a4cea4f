// Windowed factorization, pasting and refinement on a synthetic turntable-like sequence where each
// point is seen in only a few consecutive frames (low fill, as in the dinosaur).

#include <gtest/gtest.h>

#include <random>

#include "parasight/reconstruction/similarity.h"
#include "parasight/reconstruction/windowed.h"
#include "low_fill_sequence.h"

namespace parasight::reconstruction {
namespace {

using testing::MakeSequence;
using testing::Sequence;

double CentreRmsOverRadius(const Reconstruction& r, const std::vector<Pose>& truth) {
  std::vector<Eigen::Vector3d> ours, theirs;
  for (std::size_t f = 0; f < truth.size(); ++f) {
    if (!r.cam_from_world[f]) continue;
    ours.push_back(r.cam_from_world[f]->Center());
    theirs.push_back(truth[f].Center());
  }
  Expected<Similarity> s = AlignSimilarity(ours, theirs);
  double sum = 0;
  for (std::size_t i = 0; i < ours.size(); ++i) sum += ((*s)(ours[i]) - theirs[i]).squaredNorm();
  return std::sqrt(sum / static_cast<double>(ours.size())) / 8.0;
}

TEST(ReconstructWindows, PosesEveryFrameOfALowFillSequenceAndMatchesTheTruth) {
  const Sequence s = MakeSequence(30, 1500, 0.3, 1);
  ASSERT_LT(s.pixels.FillFraction(), 0.2);
  WindowedSummary summary;
  Expected<Reconstruction> r = ReconstructWindows(s.pixels, s.intrinsics, {}, &summary);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(summary.frames_posed, 30);
  EXPECT_GT(std::count_if(summary.blocks.begin(), summary.blocks.end(), [](const BlockReport& b) { return b.accepted; }), 4);
  EXPECT_LT(summary.refinement.final_rms_px, 0.6);
  EXPECT_LT(CentreRmsOverRadius(*r, s.truth), 0.005);  // 0.5 % of the orbit radius
  EXPECT_NEAR(r->intrinsics.fx / s.intrinsics.fx, 1.0, 0.02);  // focal released, stays put
}

TEST(ReconstructWindows, AFirstBlockWhoseDepthReversalTestChoseWrongIsRefinedBothWaysAndTheRightOneKept) {
  // take_rejected_mirror makes the depth-reversal test (2.3.8) choose the wrong one of the two
  // mirror solutions; one window of 8 frames, so the first block is the whole map.
  const Sequence s = MakeSequence(8, 300, 1.0, 1);
  auto centre_error = [&](double ambiguity_ratio, bool* refined_both) {
    WindowedOptions options;
    options.factorizer.normalization.take_rejected_mirror = true;
    options.mirror_ambiguity_ratio = ambiguity_ratio;  // 1e9: the first block is always "ambiguous"
    WindowedSummary summary;
    Expected<Reconstruction> r = ReconstructWindows(s.pixels, s.intrinsics, options, &summary);
    EXPECT_TRUE(r.ok()) << r.status().ToString();
    *refined_both = !summary.blocks.empty() && summary.blocks.front().refined_both_mirrors;
    return r.ok() ? CentreRmsOverRadius(*r, s.truth) : 1.0;
  };
  bool refined_both = false;
  EXPECT_LT(centre_error(1e9, &refined_both), 0.005);
  EXPECT_TRUE(refined_both);
  EXPECT_GT(centre_error(0, &refined_both), 0.01);  // without: the mirrored first block stays (1.6 %)
  EXPECT_FALSE(refined_both);
}

TEST(ReconstructWindows, WithProjectiveBlocksEveryAcceptedBlockSaysItIsProjectiveAndTheMapStaysAsAccurate) {
  const Sequence s = MakeSequence(30, 1500, 0.3, 1);
  WindowedOptions options;
  options.block_model = BlockModel::kProjective;
  WindowedSummary summary;
  Expected<Reconstruction> r = ReconstructWindows(s.pixels, s.intrinsics, options, &summary);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(summary.frames_posed, 30);
  int projective = 0;
  for (const BlockReport& b : summary.blocks) {
    if (!b.accepted || b.extended_from_map) continue;
    EXPECT_GT(b.foreshortening, 0.0);
    projective += b.block_model == "projective";
  }
  EXPECT_GT(projective, 4);
  EXPECT_LT(CentreRmsOverRadius(*r, s.truth), 0.005);
}

TEST(ReconstructWindows, FindsAPlausibleFocalLengthFromABadGuess) {
  const Sequence s = MakeSequence(30, 1500, 0.3, 2);
  Intrinsics guess = s.intrinsics;
  guess.fx *= 0.3;  // a 0.3x guess: far too wide
  guess.fy *= 0.3;
  WindowedOptions options;
  options.search_focal = true;
  WindowedSummary summary;
  Expected<Reconstruction> r = ReconstructWindows(s.pixels, guess, options, &summary);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_EQ(summary.frames_posed, 30);
  EXPECT_NEAR(r->intrinsics.fx / s.intrinsics.fx, 1.0, 0.05);
  EXPECT_LT(CentreRmsOverRadius(*r, s.truth), 0.01);
}

TEST(ReconstructWindows, RefusesNonsenseWindowsAndEmptyInput) {
  const Sequence s = MakeSequence(10, 50, 0.3, 3);
  WindowedOptions bad;
  bad.window = 3;
  EXPECT_EQ(ReconstructWindows(s.pixels, s.intrinsics, bad, nullptr).status().code(), StatusCode::kInvalidArgument);
  WindowedOptions many;
  many.min_points_in_window = 100000;
  EXPECT_EQ(ReconstructWindows(s.pixels, s.intrinsics, many, nullptr).status().code(), StatusCode::kNumerical);
}

}  // namespace
}  // namespace parasight::reconstruction
