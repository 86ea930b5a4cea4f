// The tracker's parts and the whole, against exact answers: shifted images, the synthetic camera's
// ground truth, and the hotel sequence.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <tuple>

#include <opencv2/core/utility.hpp>
#include <opencv2/imgproc.hpp>

#include "parasight/capture/open_source.h"
#include "parasight/tracking/affine_alignment.h"
#include "parasight/tracking/feature_detector.h"
#include "parasight/tracking/image_pyramid.h"
#include "parasight/tracking/loop_finder.h"
#include "parasight/tracking/lucas_kanade.h"
#include "parasight/tracking/reobserver.h"
#include "parasight/tracking/sparse_flow.h"
#include "parasight/tracking/tracker.h"
#include "support/test_data.h"

namespace parasight::tracking {
namespace {

// Random texture with detail at every scale, like natural images (roughly a 1/f spectrum): noise
// blurred at 1.5, 4, 10 and 25 pixels, each scale weighted by its size.
cv::Mat Texture(int width, int height, int seed = 1) {
  cv::RNG rng(static_cast<std::uint64_t>(seed));
  cv::Mat mixed(height, width, CV_32F, cv::Scalar(0));
  for (double sigma : {1.5, 4.0, 10.0, 25.0}) {
    cv::Mat noise(height, width, CV_32F), blurred;
    rng.fill(noise, cv::RNG::NORMAL, 0, 1);
    cv::GaussianBlur(noise, blurred, cv::Size(0, 0), sigma);
    cv::Scalar mean, deviation;
    cv::meanStdDev(blurred, mean, deviation);
    mixed += blurred * (12.0 / deviation[0]);
  }
  cv::Mat out;
  mixed.convertTo(out, CV_8U, 1.0, 128);
  return out;
}

cv::Mat Shifted(const cv::Mat& image, double dx, double dy, double gain = 1, double bias = 0) {
  cv::Mat m = (cv::Mat_<double>(2, 3) << 1, 0, dx, 0, 1, dy);
  cv::Mat out;
  cv::warpAffine(image, out, m, image.size(), cv::INTER_CUBIC, cv::BORDER_REFLECT);
  out.convertTo(out, CV_8U, gain, bias);
  return out;
}

cv::Mat AsFloat(const cv::Mat& grey) {
  cv::Mat f;
  grey.convertTo(f, CV_32F);
  return f;
}

TEST(LucasKanade, RecoversASubpixelShiftOfATexturedImage) {
  const cv::Mat a = Texture(160, 120);
  const cv::Mat b = Shifted(a, 2.3, -1.7);
  PatchTemplate patch;
  ASSERT_TRUE(patch.Extract(AsFloat(a), 80, 60, 13));
  const LucasKanadeResult r = TrackPatch(patch, AsFloat(b), 80, 60, {});
  ASSERT_TRUE(r.ok);
  EXPECT_NEAR(r.x, 82.3, 0.05);
  EXPECT_NEAR(r.y, 58.3, 0.05);
  EXPECT_GT(r.confidence, 0);
}

TEST(LucasKanade, GainAndBiasChangesDoNotPullTheEstimate) {
  const cv::Mat a = Texture(160, 120, 2);
  const cv::Mat b = Shifted(a, 1.4, 0.6, 0.8, 30);
  PatchTemplate patch;
  ASSERT_TRUE(patch.Extract(AsFloat(a), 70, 50, 13));
  LucasKanadeOptions normalised;
  const LucasKanadeResult r = TrackPatch(patch, AsFloat(b), 70, 50, normalised);
  ASSERT_TRUE(r.ok);
  EXPECT_NEAR(r.x, 71.4, 0.05);
  EXPECT_NEAR(r.y, 50.6, 0.05);
  LucasKanadeOptions plain;
  plain.normalise_brightness = false;
  const LucasKanadeResult raw = TrackPatch(patch, AsFloat(b), 70, 50, plain);
  // Without the match the residue carries the brightness change; with it, only interpolation error.
  EXPECT_GT(raw.residue, 20 * r.residue);
}

TEST(LucasKanade, TheIntegerOffsetSearchFindsWhatTheWindowByWindowSearchFinds) {
  // The search samples its region once; each candidate must score as PatchResidue scores it, so
  // the winner is the brute force's, inside the image and at its borders, with gain and bias.
  const cv::Mat a = AsFloat(Texture(160, 120, 4));
  const cv::Mat b = AsFloat(Shifted(Texture(160, 120, 4), 3.4, -2.2, 0.85, 20));
  int compared = 0;
  for (double y = 9.3; y < 115; y += 13.1) {
    for (double x = 8.7; x < 155; x += 11.3) {
      PatchTemplate patch;
      if (!patch.Extract(a, x, y, 13)) continue;
      double best = std::numeric_limits<double>::infinity();
      std::optional<Eigen::Vector2d> expected;
      for (int dy = -6; dy <= 6; ++dy) {
        for (int dx = -6; dx <= 6; ++dx) {
          const double e = PatchResidue(patch, b, x + dx, y + dy);
          if (e >= 0 && e < best) {
            best = e;
            expected = Eigen::Vector2d(x + dx, y + dy);
          }
        }
      }
      const std::optional<Eigen::Vector2d> found = BestIntegerOffset(patch, b, x, y, 6);
      ASSERT_EQ(found.has_value(), expected.has_value()) << x << ", " << y;
      if (!found) continue;
      ++compared;
      // Equal scores up to float rounding may pick a neighbour: then its residue must tie.
      if ((*found - *expected).norm() > 1e-9) {
        EXPECT_NEAR(PatchResidue(patch, b, found->x(), found->y()), best, 1e-3 * best + 1e-3) << x << ", " << y;
      }
    }
  }
  EXPECT_GT(compared, 100);
  // Far inside the image the shifted texture's match is at the shift.
  PatchTemplate patch;
  ASSERT_TRUE(patch.Extract(a, 80, 60, 13));
  const std::optional<Eigen::Vector2d> seed = BestIntegerOffset(patch, b, 80, 60, 6);
  ASSERT_TRUE(seed);
  EXPECT_NEAR(seed->x(), 83, 0.5);
  EXPECT_NEAR(seed->y(), 58, 0.5);
}

TEST(LucasKanade, ConfidenceFallsWithTheResidueAndItsLogarithmIsGuarded) {
  EXPECT_DOUBLE_EQ(Confidence(100, 0.5), 100);  // log E < 1 is floored at 1
  EXPECT_DOUBLE_EQ(Confidence(100, 0), 100);
  EXPECT_GT(Confidence(100, 10), Confidence(100, 1000));
  EXPECT_GT(Confidence(200, 100), Confidence(100, 100));
  EXPECT_EQ(Confidence(-5, 100), 0);
}

TEST(LucasKanade, AFlatWindowHasNoSolution) {
  const cv::Mat flat(60, 60, CV_32F, cv::Scalar(100));
  PatchTemplate patch;
  ASSERT_TRUE(patch.Extract(flat, 30, 30, 11));
  EXPECT_NEAR(patch.min_eigenvalue(), 0, 1e-6);
  EXPECT_FALSE(TrackPatch(patch, flat, 30, 30, {}).ok);
}

// The image with x' = a x + t around (cx, cy): a known affine warp to recover.
cv::Mat AffineWarped(const cv::Mat& image, const Eigen::Matrix2d& a, const Eigen::Vector2d& centre,
                     const Eigen::Vector2d& moved_to) {
  // dst(x') = src(x) with x' = moved_to + a (x - centre).
  const Eigen::Vector2d t = moved_to - a * centre;
  cv::Mat m = (cv::Mat_<double>(2, 3) << a(0, 0), a(0, 1), t.x(), a(1, 0), a(1, 1), t.y());
  cv::Mat out;
  cv::warpAffine(image, out, m, image.size(), cv::INTER_CUBIC, cv::BORDER_REFLECT);
  return out;
}

TEST(AffineAlignment, RecoversAKnownStretchShearAndShiftOfATexturedWindow) {
  const cv::Mat a = Texture(200, 160, 4);
  Eigen::Matrix2d shape;
  shape << 1.10, 0.06, -0.05, 0.93;  // 10 % stretch, a little shear and rotation
  const Eigen::Vector2d centre(100, 80), moved_to(103.4, 77.8);
  const cv::Mat b = AffineWarped(a, shape, centre, moved_to);
  ReferenceWindow reference;
  ASSERT_TRUE(reference.Extract(AsFloat(a), centre.x(), centre.y(), 15));
  AffineWarp start;
  start.centre = moved_to + Eigen::Vector2d(0.8, -0.6);  // where a translation-only step might leave it
  const AffineAlignmentResult r = reference.Align(AsFloat(b), start, {});
  ASSERT_TRUE(r.ok);
  EXPECT_LT((r.warp.centre - moved_to).norm(), 0.03) << r.warp.centre.transpose();
  EXPECT_LT((r.warp.a - shape).cwiseAbs().maxCoeff(), 0.01) << r.warp.a;
  EXPECT_LT(r.iterations, 10);
  // Translation alone, from the same start, is pulled off by the unmodelled stretch.
  const LucasKanadeResult translation = TrackPatch(reference.patch(), AsFloat(b), start.centre.x(), start.centre.y(), {});
  EXPECT_GT(translation.residue, 4 * r.residue);
}

// A window whose last row lies a hair above the image's last row: its samples are stepped in float,
// and rounding puts that row on the image's last row, whose bilinear neighbour is past the image.
// The image here is the top of a larger one whose next row is NaN, so a read past it shows.
TEST(AffineAlignment, AWindowAtTheBottomEdgeNeverSamplesPastTheImage) {
  const cv::Mat texture = AsFloat(Texture(64, 48, 5));
  cv::Mat parent(49, 64, CV_32F, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  texture.copyTo(parent.rowRange(0, 48));
  const cv::Mat image = parent.rowRange(0, 48);  // rows 0-47; row 48 of the parent is NaN
  const int window = 15, half = window / 2;
  const double cy = 47.0 - half - 1e-7;  // the window's last row at 46.9999999, 47.0 as a float
  ReferenceWindow reference;
  ASSERT_TRUE(reference.Extract(texture, 30, cy, window));
  AffineWarp start;
  start.centre = Eigen::Vector2d(30, cy);
  const AffineAlignmentResult r = reference.Align(image, start, {});
  ASSERT_TRUE(r.ok) << "a sample read past the image";
  EXPECT_TRUE(std::isfinite(r.residue));
  EXPECT_LT((r.warp.centre - start.centre).norm(), 0.01);
}

TEST(AffineAlignment, AFlatWindowCannotBeAReference) {
  const cv::Mat flat(100, 100, CV_32F, cv::Scalar(90));
  ReferenceWindow reference;
  EXPECT_FALSE(reference.Extract(flat, 50, 50, 13));
  cv::Mat edge = flat.clone();
  edge.colRange(50, 100).setTo(160);  // a single straight edge: slides along itself
  EXPECT_FALSE(reference.Extract(edge, 50, 50, 13));
}

TEST(Reobserver, FindsAPointAgainInAStretchedShiftedKeyframeByItsBirthWindowAndNowhereElse) {
  const cv::Mat first = Texture(240, 200, 7);
  Eigen::Matrix2d shape;
  shape << 1.08, 0.04, -0.03, 0.95;
  const Eigen::Vector2d born(120, 100), later(123.6, 98.2);
  const cv::Mat revisit = AffineWarped(first, shape, born, later);
  const cv::Mat elsewhere = Texture(240, 200, 8);  // another scene: the point is not there
  Reobserver reobserver;
  ASSERT_TRUE(reobserver.AddKeyframe(10, first, {{FeatureId(5), born.x(), born.y()}, {FeatureId(6), 60, 60}}));
  ASSERT_TRUE(reobserver.AddKeyframe(20, revisit, {{FeatureId(6), 61, 59}}));
  ASSERT_TRUE(reobserver.AddKeyframe(30, elsewhere, {}));
  EXPECT_FALSE(reobserver.AddKeyframe(20, revisit, {}));  // a frame is kept once
  std::uint64_t birth = 0;
  ASSERT_TRUE(reobserver.BirthFrame(FeatureId(5), &birth));
  EXPECT_EQ(birth, 10u);
  EXPECT_TRUE(reobserver.Observed(20, FeatureId(6)));
  const Eigen::Vector2d predicted = later + Eigen::Vector2d(1.2, -0.9);  // the map is a pixel or two off
  const std::vector<Reobservation> found = reobserver.Find({{20, FeatureId(5), predicted},
                                                            {30, FeatureId(5), predicted},
                                                            {20, FeatureId(6), Eigen::Vector2d(61, 59)},
                                                            {20, FeatureId(77), predicted}});
  ASSERT_EQ(found.size(), 1u);  // not in the other scene, not where already observed, not without a birth window
  EXPECT_EQ(found[0].frame_id, 20u);
  EXPECT_EQ(found[0].id, FeatureId(5));
  EXPECT_LT(std::hypot(found[0].x - later.x(), found[0].y - later.y()), 0.05);
  EXPECT_GT(found[0].confidence, 0);
  reobserver.MarkObserved(20, FeatureId(5));
  EXPECT_TRUE(reobserver.Find({{20, FeatureId(5), predicted}}).empty());
}

// Corners of `grey` as keyframe features with ids from `first_id`, shifted by (dx, dy).
std::vector<KeyframePoint> CornersAsFeatures(const cv::Mat& grey, std::uint64_t first_id, double dx = 0, double dy = 0) {
  std::vector<cv::Point2f> corners;
  cv::goodFeaturesToTrack(grey, corners, 200, 0.01, 8);
  std::vector<KeyframePoint> points;
  for (std::size_t i = 0; i < corners.size(); ++i) points.push_back({FeatureId(first_id + i), corners[i].x + dx, corners[i].y + dy});
  return points;
}

TEST(LoopFinder, LinksTheTracksOfAPlaceSeenAgainUnderNewIdsAndNothingInAnotherScene) {
  const cv::Mat place = Texture(400, 300, 11);
  const cv::Mat again = Shifted(place, 21.0, -13.0, 0.9, 12);  // the camera is back, a little off
  const cv::Mat elsewhere = Texture(400, 300, 12);
  LoopFinderOptions options;
  options.min_gap_keyframes = 1;
  const std::vector<KeyframePoint> first = CornersAsFeatures(place, 1000);
  std::vector<KeyframePoint> back;  // the same corners, tracked under new ids
  for (const KeyframePoint& p : first) back.push_back({FeatureId(p.id.value() + 4000), p.x + 21.0, p.y - 13.0});
  options.max_keyframes = 3;
  LoopFinder finder(options);
  EXPECT_TRUE(finder.AddKeyframe(10, place, first));
  EXPECT_TRUE(finder.AddKeyframe(20, elsewhere, CornersAsFeatures(elsewhere, 9000)));
  EXPECT_TRUE(finder.AddKeyframe(30, again, back));
  EXPECT_FALSE(finder.AddKeyframe(40, again, back));  // max_keyframes: memory stays bounded
  std::map<std::uint64_t, Pose> poses = {{10, Pose()}, {20, Pose()}, {30, Pose()}};
  LoopFinderSummary summary;
  const std::vector<LoopLink> links = finder.Find(poses, &summary);
  EXPECT_EQ(summary.pairs_tested, 3);  // 20-10, 30-20, 30-10
  EXPECT_EQ(summary.pairs_linked, 1);
  ASSERT_GE(links.size(), 60u);
  int right = 0;
  for (const LoopLink& l : links) {
    EXPECT_EQ(l.old_frame_id, 10u);
    EXPECT_EQ(l.new_frame_id, 30u);
    right += l.new_id.value() == l.old_id.value() + 4000;
  }
  EXPECT_GE(right, static_cast<int>(links.size()) * 95 / 100);

  // Seen by the map as looking elsewhere (60 degrees away): the pair is not even tried.
  poses[30] = Pose(Eigen::Quaterniond(Eigen::AngleAxisd(60.0 * M_PI / 180.0, Eigen::Vector3d::UnitY())), Eigen::Vector3d::Zero());
  EXPECT_TRUE(finder.Find(poses, &summary).empty());
  EXPECT_EQ(summary.pairs_tested, 1);
}

TEST(FeatureDetector, AnImageOfSensorNoiseOnlyHasNoFeaturesWhileTheSameNoiseOnATextureDoesNotHideAny) {
  // A covered lens: a dark frame and half a grey level of noise. Its best corner is noise too, so a
  // threshold relative to the best alone would fill the frame with features that track nothing.
  cv::Mat noise(240, 320, CV_32F);
  cv::RNG rng(5);
  rng.fill(noise, cv::RNG::NORMAL, 0.0, 0.5);
  cv::Mat dark;
  cv::Mat(noise + 12.0).convertTo(dark, CV_8U);
  EXPECT_TRUE(DetectFeatures(dark, {}, 250, {}).empty());
  cv::Mat textured_float;
  Texture(320, 240, 3).convertTo(textured_float, CV_32F);
  cv::Mat textured;
  cv::Mat(textured_float + noise).convertTo(textured, CV_8U);
  EXPECT_GT(DetectFeatures(textured, {}, 250, {}).size(), 150u);
}

TEST(TrackerOptions, TheDefaultsAreValidAndSettingsTheTrackerCannotRunWithAreRefusedWithTheReason) {
  std::string why;
  EXPECT_TRUE(TrackerOptions().IsValid(&why)) << why;
  TrackerOptions even;
  even.window = 12;
  EXPECT_FALSE(even.IsValid(&why));
  EXPECT_NE(why.find("window must be odd"), std::string::npos) << why;
  TrackerOptions inverted;
  inverted.min_features = 400;
  inverted.max_features = 300;
  EXPECT_FALSE(inverted.IsValid(&why));
  EXPECT_NE(why.find("min_features"), std::string::npos) << why;
  TrackerOptions flat;
  flat.pyramid_levels = 0;
  EXPECT_FALSE(flat.IsValid(&why));
  TrackerOptions loose;
  loose.max_residue_rms = 0;
  EXPECT_FALSE(loose.IsValid(&why));
}

TEST(FeatureDetector, ASmallImageSpacesItsFeaturesInProportionAndHoldsMoreOfThem) {
  // 320 px wide is half the full width: 10 px apart becomes 5.
  const cv::Mat texture = Texture(320, 240, 3);
  FeatureDetectorOptions scaled;
  scaled.grid = 0;
  FeatureDetectorOptions fixed = scaled;
  fixed.min_distance_full_width = 0;
  EXPECT_DOUBLE_EQ(scaled.MinDistanceFor(320), 5.0);
  EXPECT_DOUBLE_EQ(scaled.MinDistanceFor(1280), 10.0);
  const std::vector<DetectedFeature> dense = DetectFeatures(texture, {}, 2000, scaled);
  const std::vector<DetectedFeature> sparse = DetectFeatures(texture, {}, 2000, fixed);
  EXPECT_GT(dense.size(), 2 * sparse.size());
  for (std::size_t i = 0; i < dense.size(); ++i) {
    for (std::size_t j = 0; j < i; ++j) {
      EXPECT_GE(std::hypot(dense[i].x - dense[j].x, dense[i].y - dense[j].y), 5.0);
    }
  }
}

TEST(FeatureDetector, AFlatImageHasNoFeaturesAndATexturedOneIsFilledWithoutOverlap) {
  EXPECT_TRUE(DetectFeatures(cv::Mat(100, 100, CV_8U, cv::Scalar(7)), {}, 50, {}).empty());
  const cv::Mat texture = Texture(320, 240, 3);
  FeatureDetectorOptions options;
  options.min_distance = 12;
  options.min_distance_full_width = 0;  // 12 px on this small image too
  options.grid = 0;  // plain ranking: best first throughout
  const std::vector<Eigen::Vector2d> occupied = {{160, 120}};
  const std::vector<DetectedFeature> features = DetectFeatures(texture, occupied, 200, options);
  EXPECT_GT(features.size(), 150u);
  for (std::size_t i = 0; i < features.size(); ++i) {
    EXPECT_GE(std::hypot(features[i].x - 160, features[i].y - 120), 12);
    for (std::size_t j = 0; j < i; ++j) {
      EXPECT_GE(std::hypot(features[i].x - features[j].x, features[i].y - features[j].y), 12);
    }
    if (i > 0) {
      EXPECT_LE(features[i].score, features[i - 1].score);  // best first
    }
  }
}

TEST(FeatureDetector, AStronglyTexturedHalfDoesNotTakeEveryFeatureFromAFainterOne) {
  // Left half at full contrast, right half at a third of it: ranked alone, the left half's windows
  // win every slot; with the grid, each cell first gets up to its share.
  cv::Mat texture = Texture(320, 240, 5);
  cv::Mat right = texture(cv::Rect(160, 0, 160, 240));
  right.convertTo(right, CV_8U, 1.0 / 3, 128 * (1 - 1.0 / 3));
  auto right_count = [&](int grid) {
    FeatureDetectorOptions options;
    options.grid = grid;
    int n = 0;
    for (const DetectedFeature& f : DetectFeatures(texture, {}, 60, options)) n += f.x >= 160;
    return n;
  };
  EXPECT_LE(right_count(0), 3);
  // 16 cells, 60 features: a cell takes up to 1.5 * 60 / 16 = 5.6, i.e. 6, in the first pass, so
  // the left half's 8 cells take at most 48 there and the right half the other 12 (fewer only
  // where a faint cell has too few windows).
  EXPECT_GE(right_count(4), 10);
}

// A flat grey image with two 24x24 copies of one textured patch, their top-left corners at
// `plain` and `brighter`; the second at 1.2 times the contrast (a 1.44 times larger lambda_min).
cv::Mat TwoPatches(cv::Size size, cv::Point plain, cv::Point brighter) {
  cv::Mat image(size, CV_8UC1, cv::Scalar(128));
  const cv::Mat patch = Texture(200, 200, 3)(cv::Rect(80, 80, 24, 24));
  patch.copyTo(image(cv::Rect(plain, cv::Size(24, 24))));
  cv::Mat stronger;
  patch.convertTo(stronger, CV_8U, 1.2, -0.2 * 128);
  stronger.copyTo(image(cv::Rect(brighter, cv::Size(24, 24))));
  return image;
}

// Live features along the top and bottom of a 640x240 image, all moving right at 4 px per frame.
std::vector<FeatureMotion> LiveFeaturesMovingRight() {
  std::vector<FeatureMotion> motion;
  for (int x = 40; x < 640; x += 80) {
    for (int y : {20, 220}) motion.push_back({Eigen::Vector2d(x, y), Eigen::Vector2d(4, 0)});
  }
  return motion;
}

TEST(FeatureDetector, ACandidateTheImageMotionCarriesOutOfViewSoonLosesToOneThatStays) {
  // Two copies of one textured patch, the right one at a little more contrast: ranked by
  // lambda_min alone the right one wins. Live features all moving right at 4 px per frame give
  // the right patch (about 60 px from the edge) some 15 frames in view and the left one 140.
  const cv::Mat image = TwoPatches(cv::Size(640, 240), {120, 108}, {568, 108});
  const std::vector<FeatureMotion> motion = LiveFeaturesMovingRight();
  FeatureDetectorOptions options;
  options.grid = 0;
  options.edge_margin_without_motion = 0;  // ranked by lambda_min alone while nothing moves
  options.relative_threshold = 0.5;        // only the two patches' windows
  const std::vector<DetectedFeature> still = DetectFeatures(image, {}, 1, options);
  const std::vector<DetectedFeature> moving = DetectFeatures(image, {}, 1, options, motion);
  ASSERT_EQ(still.size(), 1u);
  ASSERT_EQ(moving.size(), 1u);
  EXPECT_GT(still[0].x, 400);
  EXPECT_LT(moving[0].x, 200);
  options.lifetime_horizon = 0;  // off: the motion is ignored
  const std::vector<DetectedFeature> off = DetectFeatures(image, {}, 1, options, motion);
  ASSERT_EQ(off.size(), 1u);
  EXPECT_GT(off[0].x, 400);
}

TEST(FeatureDetector, WhereTracksEndInsideTheImageWithinAFewFramesTheTimeInViewHardlyMatters) {
  // The scene of the test above, on a turntable: a fifth of the features are lost inside the
  // image every frame, so the right patch's 15 frames in view are as good as the left one's 140
  // (both outlast the typical track) and the brighter patch wins again.
  const cv::Mat image = TwoPatches(cv::Size(640, 240), {120, 108}, {568, 108});
  const std::vector<FeatureMotion> motion = LiveFeaturesMovingRight();
  FeatureDetectorOptions options;
  options.grid = 0;
  options.relative_threshold = 0.5;
  options.loss_hazard = 0.2;
  const std::vector<DetectedFeature> turntable = DetectFeatures(image, {}, 1, options, motion);
  ASSERT_EQ(turntable.size(), 1u);
  EXPECT_GT(turntable[0].x, 400);
  options.loss_hazard = 0.001;  // tracks end inside the image only every thousand frames
  const std::vector<DetectedFeature> rare = DetectFeatures(image, {}, 1, options, motion);
  ASSERT_EQ(rare.size(), 1u);
  EXPECT_LT(rare[0].x, 200);
}

TEST(FeatureDetector, BeforeAnyMotionIsKnownAFeatureNearAnEdgeLosesToOneFartherIn) {
  // The same two patches, the brighter one 20-40 px from the bottom edge, the other 100 px in.
  const cv::Mat image = TwoPatches(cv::Size(640, 480), {300, 100}, {300, 436});
  FeatureDetectorOptions options;
  options.grid = 0;
  options.relative_threshold = 0.5;
  const std::vector<DetectedFeature> margin = DetectFeatures(image, {}, 1, options);
  ASSERT_EQ(margin.size(), 1u);
  EXPECT_LT(margin[0].y, 240);
  options.edge_margin_without_motion = 0;
  const std::vector<DetectedFeature> plain = DetectFeatures(image, {}, 1, options);
  ASSERT_EQ(plain.size(), 1u);
  EXPECT_GT(plain[0].y, 400);
}

TEST(HierarchicalFlow, FollowsAFortyPixelShiftThatSingleLevelTrackingCannot) {
  const cv::Mat a = Texture(640, 480, 4);
  const cv::Mat b = Shifted(a, 40, -25);
  const ImagePyramid pa(a, 5), pb(b, 5);
  for (int finest : {1, 4}) {  // the thesis's dense-to-level-1 grid, and the default coarse grid
    HierarchicalFlowOptions options;
    options.finest_level = finest;
    HierarchicalFlow flow(pa, pb, options);
    int good = 0, total = 0;
    for (int y = 80; y <= 400; y += 40) {
      for (int x = 80; x <= 560; x += 40) {
        const FlowEstimate f = flow.At(x, y);
        good += std::hypot(f.u - 40, f.v + 25) < 2.0;
        ++total;
      }
    }
    EXPECT_GE(good, total * 9 / 10) << "finest level " << finest;
    // Lazy evaluation: only the grid cells around the queries are computed.
    EXPECT_LT(flow.evaluated_nodes(), 1000);
  }
  // The same shift is out of reach of Lucas-Kanade at full resolution alone.
  PatchTemplate patch;
  ASSERT_TRUE(patch.Extract(pa.level(0), 320, 240, 13));
  const LucasKanadeResult single = TrackPatch(patch, pb.level(0), 320, 240, {});
  EXPECT_FALSE(single.ok && std::hypot(single.x - 360, single.y - 215) < 1);
}

TEST(HierarchicalFlow, AFlatRegionInheritsTheCoarseFlowWhenKIsPositive) {
  // A flat band on the right: only the coarse levels, whose windows reach the texture beside it,
  // can say how it moved.
  cv::Mat a = Texture(640, 480, 5);
  cv::theRNG().state = 11;
  a(cv::Rect(480, 0, 160, 480)).setTo(cv::Scalar(128));
  cv::Mat b = Shifted(a, 12, 6);
  // Sensor noise, independent in the two frames: in the band it is all a window sees.
  for (cv::Mat* image : {&a, &b}) {
    cv::Mat noise(image->size(), CV_8S);
    cv::randn(noise, 0, 2);
    cv::add(*image, noise, *image, cv::noArray(), CV_8U);
  }
  const ImagePyramid pa(a, 5), pb(b, 5);
  auto error_in_flat_part = [&](double k) {
    HierarchicalFlowOptions options;
    options.finest_level = 1;
    options.window = 9;
    options.k = k;
    HierarchicalFlow flow(pa, pb, options);
    double sum = 0;
    int n = 0;
    for (int y = 100; y <= 380; y += 20) {
      for (int x = 500; x <= 580; x += 20) {
        const FlowEstimate f = flow.At(x, y);
        sum += std::hypot(f.u - 12, f.v - 6);
        ++n;
      }
    }
    return sum / n;
  };
  const double inherited = error_in_flat_part(0.5);
  const double initialised_only = error_in_flat_part(0.0);
  std::printf("flat band flow error: k=0.5 %.2f px, k=0 %.2f px\n", inherited, initialised_only);
  EXPECT_LT(inherited, 2.0);
  EXPECT_LT(inherited, initialised_only);
}

struct SyntheticRun {
  std::vector<capture::Frame> frames;
  std::vector<TrackedFrame> tracked;
};

SyntheticRun RunOnSynthetic(const std::string& uri, const TrackerOptions& options = {}) {
  SyntheticRun run;
  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(uri);
  EXPECT_TRUE(source.ok());
  EXPECT_TRUE((*source)->Start().ok());
  Tracker tracker(options);
  while (true) {
    Expected<capture::Frame> frame = (*source)->Next(std::chrono::milliseconds(5000));
    if (!frame.ok()) break;
    run.tracked.push_back(tracker.Track(frame->grey, frame->id, frame->device_time));
    run.frames.push_back(std::move(*frame));
  }
  return run;
}

TEST(Tracker, KeepsAtLeast250FeaturesAliveAndNeverReusesAnId) {
  const SyntheticRun run = RunOnSynthetic("synthetic:object?frames=40&noise=0.5&shake=2&width=640&height=480");
  std::set<std::uint64_t> lost;
  std::uint64_t highest = 0;
  for (const TrackedFrame& t : run.tracked) {
    EXPECT_GE(t.alive(), 250);
    EXPECT_LE(t.alive(), 300);
    for (const Observation& o : t.observations) EXPECT_EQ(lost.count(o.id.value()), 0u) << "lost id came back";
    for (FeatureId id : t.born) {
      EXPECT_TRUE(id.value() >= highest);
      highest = id.value() + 1;
    }
    for (const LostFeature& l : t.lost) lost.insert(l.id.value());
  }
  EXPECT_GT(run.tracked.back().tracked, 200);
}

TEST(Tracker, ASecondAttemptFromPyramidalLucasKanadeKeepsMoreFeaturesThroughLargeShakes) {
  // 30-60 px shakes with roll: the flow grid sometimes mixes motions, the feature's own window
  // does not. Kept = carried over from the previous frame.
  const std::string uri = "synthetic:object?noise=0.5&shake=14&fps=4&roll=0.3&seed=5&frames=40";
  TrackerOptions once;
  once.retry_with_pyramidal_lk = false;
  const SyntheticRun without = RunOnSynthetic(uri, once);
  const SyntheticRun with = RunOnSynthetic(uri);
  ASSERT_EQ(without.tracked.size(), with.tracked.size());
  auto kept_share = [](const SyntheticRun& run) {
    double sum = 0;
    for (std::size_t f = 1; f < run.tracked.size(); ++f) {
      sum += static_cast<double>(run.tracked[f].tracked) / std::max(run.tracked[f - 1].alive(), 1);
    }
    return sum / static_cast<double>(run.tracked.size() - 1);
  };
  int retried = 0, recovered = 0;
  for (const TrackedFrame& t : with.tracked) {
    retried += t.retried;
    recovered += t.recovered;
  }
  for (const TrackedFrame& t : without.tracked) EXPECT_EQ(t.retried, 0);
  EXPECT_GT(recovered, 0);
  EXPECT_LE(recovered, retried);
  // Measured: 0.912 with, 0.905 without over these 40 frames.
  EXPECT_GT(kept_share(with), kept_share(without)) << "with " << kept_share(with) << ", without " << kept_share(without);
}

TEST(Tracker, OnTheTerrainNewFeaturesAvoidTheLowerThirdWhichTheForwardMotionEmptiesFirst) {
  // The camera moves forward over the ground: the image's lower third leaves the view within
  // 15-45 frames. Features born after the first frame, once the live features' motion is known,
  // are weighted by their expected time in view (FeatureDetectorOptions::lifetime_horizon).
  const std::string uri = "synthetic:terrain?frames=80&noise=0.5&shake=2&seed=3";
  auto lower_third_share_of_births = [](const SyntheticRun& run) {
    int born = 0, low = 0;
    for (std::size_t f = 1; f < run.tracked.size(); ++f) {
      const TrackedFrame& t = run.tracked[f];
      const std::set<std::uint64_t> ids = [&] {
        std::set<std::uint64_t> v;
        for (FeatureId id : t.born) v.insert(id.value());
        return v;
      }();
      for (const Observation& o : t.observations) {
        if (ids.count(o.id.value()) == 0) continue;
        ++born;
        low += o.y > 320;
      }
    }
    return born > 0 ? static_cast<double>(low) / born : 1.0;
  };
  TrackerOptions plain;
  plain.detector.lifetime_horizon = 0;
  const double without = lower_third_share_of_births(RunOnSynthetic(uri, plain));
  const double with = lower_third_share_of_births(RunOnSynthetic(uri));
  std::printf("births in the lower third: %.3f without the time in view, %.3f with it\n", without, with);
  // Without the weighting about a sixth of the births land there (0.20 built by GCC, 0.14 by clang:
  // the rendered pixels round differently), with it almost none.
  EXPECT_GT(without, 0.10);
  EXPECT_LT(with, 0.05);
  EXPECT_LT(with, 0.25 * without);
}

TEST(Tracker, TracksMatchGroundTruthAndConfidenceFallsWithError) {
  const SyntheticRun run = RunOnSynthetic("synthetic:terrain?frames=30&noise=0.5&shake=2");
  // Each feature's 3D point from its first observation; later errors against its projection.
  std::map<std::uint64_t, Eigen::Vector3d> points;
  std::vector<double> errors, confidences;
  for (std::size_t f = 0; f < run.tracked.size(); ++f) {
    const capture::GroundTruth& gt = *run.frames[f].ground_truth;
    for (const Observation& o : run.tracked[f].observations) {
      auto it = points.find(o.id.value());
      if (it == points.end()) {
        if (auto p = gt.LiftByRay({o.x, o.y})) points[o.id.value()] = *p;
        continue;
      }
      const std::optional<Eigen::Vector2d> projected = gt.Project(it->second);
      if (!projected) continue;
      errors.push_back(std::hypot(o.x - projected->x(), o.y - projected->y()));
      confidences.push_back(o.confidence);
    }
  }
  ASSERT_GT(errors.size(), 5000u);
  std::vector<double> sorted = errors;
  std::sort(sorted.begin(), sorted.end());
  EXPECT_LT(sorted[sorted.size() / 2], 0.4);
  // Spearman's rho through ranks: clearly negative.
  auto ranks = [](const std::vector<double>& v) {
    std::vector<std::size_t> order(v.size());
    for (std::size_t i = 0; i < v.size(); ++i) order[i] = i;
    std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return v[a] < v[b]; });
    std::vector<double> r(v.size());
    for (std::size_t i = 0; i < order.size(); ++i) r[order[i]] = static_cast<double>(i);
    return r;
  };
  const std::vector<double> re = ranks(errors), rc = ranks(confidences);
  const double mean = (static_cast<double>(re.size()) - 1) / 2;
  double sab = 0, saa = 0;
  for (std::size_t i = 0; i < re.size(); ++i) {
    sab += (re[i] - mean) * (rc[i] - mean);
    saa += (re[i] - mean) * (re[i] - mean);
  }
  std::printf("spearman(confidence, error) %.3f over %zu observations\n", sab / saa, errors.size());
  EXPECT_LT(sab / saa, -0.1);  // measured -0.19
}

// Median error of the observations made at least `min_age` frames after their feature was born,
// against the projection of its ground-truth point (lifted from its first observation).
double MedianErrorOfOldObservations(const SyntheticRun& run, std::size_t min_age) {
  std::map<std::uint64_t, std::pair<Eigen::Vector3d, std::size_t>> points;
  std::vector<double> errors;
  for (std::size_t f = 0; f < run.tracked.size(); ++f) {
    const capture::GroundTruth& gt = *run.frames[f].ground_truth;
    for (const Observation& o : run.tracked[f].observations) {
      auto it = points.find(o.id.value());
      if (it == points.end()) {
        if (auto p = gt.LiftByRay({o.x, o.y})) points[o.id.value()] = {*p, f};
        continue;
      }
      if (f - it->second.second < min_age) continue;
      const std::optional<Eigen::Vector2d> projected = gt.Project(it->second.first);
      if (projected) errors.push_back(std::hypot(o.x - projected->x(), o.y - projected->y()));
    }
  }
  if (errors.empty()) return std::numeric_limits<double>::infinity();
  std::nth_element(errors.begin(), errors.begin() + static_cast<std::ptrdiff_t>(errors.size() / 2), errors.end());
  return errors[errors.size() / 2];
}

TEST(Tracker, AligningEachFeatureToItsReferenceWindowStopsDrift) {
  // Frame-to-frame steps each add a little error; on the terrain (a slanted surface approached by
  // the camera) they add up. Measured: 0.043 px aligned, 0.486 px frame-to-frame only (80 frames,
  // observations 40+ frames old).
  const std::string uri = "synthetic:terrain?frames=80&noise=0.5&shake=2&seed=3";
  TrackerOptions frame_to_frame;
  frame_to_frame.align_to_reference = false;
  const SyntheticRun without = RunOnSynthetic(uri, frame_to_frame);
  const SyntheticRun with = RunOnSynthetic(uri);
  int aligned = 0;
  for (const TrackedFrame& t : with.tracked) aligned += t.aligned;
  for (const TrackedFrame& t : without.tracked) EXPECT_EQ(t.aligned, 0);
  EXPECT_GT(aligned, 250 * 70);
  const double drifted = MedianErrorOfOldObservations(without, 40);
  const double corrected = MedianErrorOfOldObservations(with, 40);
  std::printf("median error 40+ frames after birth: aligned %.3f px, frame-to-frame %.3f px\n", corrected, drifted);
  EXPECT_LT(corrected, 0.1);
  EXPECT_LT(corrected, 0.5 * drifted);
}

TEST(Tracker, ResultsDoNotDependOnTheNumberOfThreads) {
  const std::string uri = "synthetic:object?frames=15&noise=0.5&shake=2";
  const int threads = cv::getNumThreads();
  cv::setNumThreads(1);
  const SyntheticRun one = RunOnSynthetic(uri);
  cv::setNumThreads(std::max(threads, 2));
  const SyntheticRun many = RunOnSynthetic(uri);
  cv::setNumThreads(threads);
  ASSERT_EQ(one.tracked.size(), many.tracked.size());
  for (std::size_t f = 0; f < one.tracked.size(); ++f) {
    const std::vector<Observation>& a = one.tracked[f].observations;
    const std::vector<Observation>& b = many.tracked[f].observations;
    ASSERT_EQ(a.size(), b.size()) << "frame " << f;
    for (std::size_t i = 0; i < a.size(); ++i) {
      EXPECT_EQ(a[i].id, b[i].id);
      EXPECT_EQ(a[i].x, b[i].x);
      EXPECT_EQ(a[i].y, b[i].y);
      EXPECT_EQ(a[i].confidence, b[i].confidence);
    }
    ASSERT_EQ(one.tracked[f].lost.size(), many.tracked[f].lost.size());
  }
}

// The first 12 frames of the synthetic object, with their ground truth.
std::vector<capture::Frame> SyntheticObjectFrames() {
  std::vector<capture::Frame> frames;
  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource("synthetic:object?frames=12&noise=0.5");
  EXPECT_TRUE(source.ok());
  if (!source.ok() || !(*source)->Start().ok()) return frames;
  while (true) {
    Expected<capture::Frame> f = (*source)->Next(std::chrono::milliseconds(5000));
    if (!f.ok()) break;
    frames.push_back(std::move(*f));
  }
  EXPECT_EQ(frames.size(), 12u);
  return frames;
}

// Tracks the synthetic object for 7 frames, covers the middle of frame 6 with a flat card, proposes
// the features lost under it where the ground truth puts them in frame 7 (1.8 px off) and tracks
// frame 7: the frame, and each proposed feature's true position there.
struct CardRefind {
  TrackedFrame back;
  std::map<std::uint64_t, Eigen::Vector2d> expected;
};
CardRefind RefindAfterACard(const TrackerOptions& options) {
  CardRefind out;
  const std::vector<capture::Frame> frames = SyntheticObjectFrames();
  if (frames.size() < 8) return out;
  Tracker tracker(options);
  TrackedFrame first = tracker.Track(frames[0].grey);
  for (int i = 1; i < 6; ++i) first = tracker.Track(frames[static_cast<std::size_t>(i)].grey);
  cv::Mat occluded = frames[6].grey.clone();
  const cv::Rect card(220, 140, 200, 200);
  occluded(card).setTo(cv::Scalar(128));
  const TrackedFrame hidden = tracker.Track(occluded);
  EXPECT_GT(hidden.lost.size(), 10u);
  const capture::GroundTruth& gt5 = *frames[5].ground_truth;
  const capture::GroundTruth& gt7 = *frames[7].ground_truth;
  for (const LostFeature& l : hidden.lost) {
    for (const Observation& o : first.observations) {
      if (o.id != l.id || !card.contains(cv::Point(static_cast<int>(o.x), static_cast<int>(o.y)))) continue;
      const std::optional<Eigen::Vector3d> point = gt5.LiftByRay({o.x, o.y});
      if (!point) continue;
      const std::optional<Eigen::Vector2d> p = gt7.Project(*point);
      if (!p) continue;
      // Predictions are never exact: offset them by a pixel and a half.
      EXPECT_TRUE(tracker.ProposeRefind(l.id, *p + Eigen::Vector2d(1.5, -1.0)));
      out.expected[l.id.value()] = *p;
    }
  }
  EXPECT_FALSE(tracker.ProposeRefind(FeatureId(999999), {10, 10}));  // never existed
  out.back = tracker.Track(frames[7].grey);
  return out;
}

TEST(Tracker, ALostFeatureResumesItsIdWhereTheCallerPredictsIt) {
  const CardRefind r = RefindAfterACard(TrackerOptions());
  ASSERT_GT(r.expected.size(), 10u);
  EXPECT_GE(r.back.resumed.size(), r.expected.size() * 8 / 10);
  for (const Observation& o : r.back.observations) {
    auto it = r.expected.find(o.id.value());
    if (it == r.expected.end()) continue;
    EXPECT_LT(std::hypot(o.x - it->second.x(), o.y - it->second.y()), 0.6) << o.id.value();
  }
}

TEST(Tracker, AProposalWhoseBestIntegerSeedMatchesWorseThanTheSeedLimitIsNotRefined) {
  // The same re-finding with the seed's limit below what any window reaches at an integer
  // offset: nothing resumes (so the limit is applied), where the default resumes most.
  TrackerOptions strict;
  strict.refind_seed_max_residue_factor = 0.001;
  const CardRefind r = RefindAfterACard(strict);
  ASSERT_GT(r.expected.size(), 10u);
  EXPECT_TRUE(r.back.resumed.empty()) << r.back.resumed.size() << " resumed";
  TrackerOptions negative;
  negative.refind_seed_max_residue_factor = -1;
  std::string why;
  EXPECT_FALSE(negative.IsValid(&why));
  EXPECT_NE(why.find("seed"), std::string::npos) << why;
}

// The synthetic object tracked for 4 frames; a card hides its left part from frame 4 on and a
// second card its right part in frame 6 as well; in frame 7 both are gone and every feature lost
// under either card is proposed where the ground truth puts it. Which ids resumed, and which were
// lost under each card.
struct TwoCardRefind {
  std::set<std::uint64_t> lost_early, lost_late, resumed;
};
TwoCardRefind RefindAfterTwoCards(const TrackerOptions& options) {
  TwoCardRefind out;
  const std::vector<capture::Frame> frames = SyntheticObjectFrames();
  if (frames.size() < 8) return out;
  Tracker tracker(options);
  TrackedFrame before = tracker.Track(frames[0].grey);
  for (int i = 1; i < 4; ++i) before = tracker.Track(frames[static_cast<std::size_t>(i)].grey);
  const cv::Rect left(180, 140, 130, 200), right(330, 140, 130, 200);
  auto covered = [&](int i, bool both) {
    cv::Mat grey = frames[static_cast<std::size_t>(i)].grey.clone();
    grey(left).setTo(cv::Scalar(128));
    if (both) grey(right).setTo(cv::Scalar(128));
    return grey;
  };
  std::vector<LostFeature> lost;
  for (int i = 4; i < 7; ++i) {
    const TrackedFrame t = tracker.Track(covered(i, i == 6));
    for (const LostFeature& l : t.lost) (i < 6 ? out.lost_early : out.lost_late).insert(l.id.value());
  }
  const capture::GroundTruth& gt3 = *frames[3].ground_truth;
  const capture::GroundTruth& gt7 = *frames[7].ground_truth;
  for (const Observation& o : before.observations) {
    if (!out.lost_early.count(o.id.value()) && !out.lost_late.count(o.id.value())) continue;
    const std::optional<Eigen::Vector3d> point = gt3.LiftByRay({o.x, o.y});
    if (!point) continue;
    if (const std::optional<Eigen::Vector2d> p = gt7.Project(*point)) tracker.ProposeRefind(o.id, *p);
  }
  for (FeatureId id : tracker.Track(frames[7].grey).resumed) out.resumed.insert(id.value());
  return out;
}

TEST(Tracker, WithARefindBudgetTheMostRecentlyLostFeaturesAreSearchedFirst) {
  const TwoCardRefind all = RefindAfterTwoCards(TrackerOptions());
  std::size_t early_back = 0, late_back = 0;
  for (std::uint64_t id : all.resumed) (all.lost_early.count(id) ? early_back : late_back) += 1;
  std::printf("lost under the first card %zu, the second %zu; without a budget %zu and %zu come back\n", all.lost_early.size(),
              all.lost_late.size(), early_back, late_back);
  ASSERT_GT(early_back, 5u);
  ASSERT_GT(late_back, 5u);
  // A budget of as many proposals as the second card hid: only features it hid come back.
  TrackerOptions budget;
  budget.refind_max_proposals = static_cast<int>(all.lost_late.size());
  const TwoCardRefind limited = RefindAfterTwoCards(budget);
  std::size_t late_limited = 0;
  for (std::uint64_t id : limited.resumed) {
    EXPECT_TRUE(limited.lost_late.count(id)) << id << " was lost under the first card";
    late_limited += limited.lost_late.count(id);
  }
  EXPECT_GE(late_limited, late_back * 9 / 10);
  TrackerOptions negative;
  negative.refind_max_proposals = -1;
  std::string why;
  EXPECT_FALSE(negative.IsValid(&why));
  EXPECT_NE(why.find("refind_max_proposals"), std::string::npos) << why;
}

// Each settings struct of the tracking layer: its defaults pass, one setting out of range fails with
// a reason naming that setting, and the struct that holds it (TrackerOptions) fails with the same.
template <typename Options, typename Break>
void ExpectRefusedNaming(const char* what, Break&& break_it, const std::string& name) {
  Options options;
  std::string why;
  EXPECT_TRUE(options.IsValid(&why)) << what << ": " << why;
  break_it(options);
  EXPECT_FALSE(options.IsValid(&why)) << what;
  EXPECT_NE(why.find(name), std::string::npos) << what << ": " << why;
}

TEST(TrackingOptions, EachSettingOutOfRangeIsRefusedWithItsName) {
  ExpectRefusedNaming<LucasKanadeOptions>("lk", [](auto& o) { o.max_iterations = 0; }, "max_iterations");
  ExpectRefusedNaming<AffineAlignmentOptions>("affine", [](auto& o) { o.epsilon = 0; }, "epsilon");
  ExpectRefusedNaming<HierarchicalFlowOptions>("flow", [](auto& o) { o.k = 1.5; }, "k must");
  ExpectRefusedNaming<HierarchicalFlowOptions>("flow lk", [](auto& o) { o.lk.epsilon = -1; }, "epsilon");
  ExpectRefusedNaming<FeatureDetectorOptions>("detector", [](auto& o) { o.window = 12; }, "window");
  ExpectRefusedNaming<FeatureDetectorOptions>("detector share", [](auto& o) { o.cell_share = 0.5; }, "cell_share");
  ExpectRefusedNaming<ReobserverOptions>("reobserver", [](auto& o) { o.max_distortion = 0.9; }, "max_distortion");
  ExpectRefusedNaming<LoopFinderOptions>("loops", [](auto& o) { o.max_hamming_distance = 300; }, "max_hamming_distance");
  ExpectRefusedNaming<LoopFinderOptions>("loops inliers", [](auto& o) { o.min_inliers = 3; }, "min_inliers");
  // The tracker checks what it holds.
  ExpectRefusedNaming<TrackerOptions>("tracker detector", [](auto& o) { o.detector.min_gradient = -1; }, "min_gradient");
  ExpectRefusedNaming<TrackerOptions>("tracker flow", [](auto& o) { o.flow.grid_spacing = 0; }, "grid_spacing");
  ExpectRefusedNaming<TrackerOptions>("tracker affine", [](auto& o) { o.affine.max_iterations = 0; }, "affine alignment");
  // The detector runs with the tracker's window, whatever its own says.
  TrackerOptions shadowed;
  shadowed.detector.window = 12;
  std::string why;
  EXPECT_TRUE(shadowed.IsValid(&why)) << why;
}

TEST(LucasKanade, TheBestIntegerOffsetReportsItsResidue) {
  const cv::Mat a = AsFloat(Texture(160, 120, 4));
  const cv::Mat b = AsFloat(Shifted(Texture(160, 120, 4), 3.4, -2.2, 0.85, 20));
  PatchTemplate patch;
  ASSERT_TRUE(patch.Extract(a, 80, 60, 13));
  double ssd = -1;
  const std::optional<Eigen::Vector2d> seed = BestIntegerOffset(patch, b, 80, 60, 6, &ssd);
  ASSERT_TRUE(seed);
  const double direct = PatchResidue(patch, b, seed->x(), seed->y());
  EXPECT_NEAR(ssd, direct, 1e-3 * direct + 1e-3);
  EXPECT_GT(ssd, 0);  // 0.4 px off the shift: no exact match at an integer offset
}

TEST(Tracker, TheHotelSequenceKeeps250FeaturesInEveryFrame) {
  const std::string hotel = parasight::testing::SharedDataPath("hotel");
  if (hotel.empty()) GTEST_SKIP() << "../shared/data/hotel is absent";
  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource("replay:" + hotel);
  ASSERT_TRUE(source.ok());
  ASSERT_TRUE((*source)->Start().ok());
  Tracker tracker;
  int frames = 0;
  while (true) {
    Expected<capture::Frame> f = (*source)->Next(std::chrono::milliseconds(5000));
    if (!f.ok()) break;
    EXPECT_GE(tracker.Track(f->grey).alive(), 250) << "frame " << frames;
    ++frames;
  }
  EXPECT_EQ(frames, 51);
}

}  // namespace
}  // namespace parasight::tracking

namespace parasight::tracking {
namespace {

// Every observation of a frame as (id, x, y), to compare two trackers' outputs exactly.
std::vector<std::tuple<std::uint64_t, double, double>> ObservationsOf(const TrackedFrame& frame) {
  std::vector<std::tuple<std::uint64_t, double, double>> out;
  for (const Observation& o : frame.observations) out.emplace_back(o.id.value(), o.x, o.y);
  return out;
}

TEST(Tracker, TrackingThenDetectingInTwoStepsGivesExactlyWhatTrackGives) {
  // The live pose runs between the two steps; the tracks must not depend on whether it did. A frame
  // whose detection the caller skipped gets its new features when the next frame is tracked.
  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource("synthetic:room?frames=30&noise=0.5");
  ASSERT_TRUE(source.ok());
  ASSERT_TRUE((*source)->Start().ok());
  Tracker whole, in_steps, skipping;
  int born = 0;
  for (int i = 0; i < 30; ++i) {
    Expected<capture::Frame> frame = (*source)->Next(std::chrono::seconds(5));
    ASSERT_TRUE(frame.ok());
    const TrackedFrame a = whole.Track(frame->grey, frame->id);
    TrackedFrame b = in_steps.TrackWithoutDetecting(frame->grey, frame->id);
    in_steps.DetectNewFeatures(&b);
    TrackedFrame c = skipping.TrackWithoutDetecting(frame->grey, frame->id);
    if (i % 2 == 0) skipping.DetectNewFeatures(&c);
    ASSERT_EQ(ObservationsOf(a), ObservationsOf(b)) << "frame " << i;
    EXPECT_EQ(a.born, b.born);
    EXPECT_EQ(a.lost.size(), b.lost.size());
    if (i % 2 == 0) {
      EXPECT_EQ(ObservationsOf(a), ObservationsOf(c)) << "frame " << i;
    }
    born += static_cast<int>(a.born.size());
  }
  EXPECT_GT(born, 250) << "the first frame's features at least";
}

}  // namespace
}  // namespace parasight::tracking
