// Keyframes chosen by image motion, track survival and the longest interval.

#include "parasight/reconstruction/keyframes.h"

#include <string>
#include <vector>

#include <gtest/gtest.h>

namespace parasight::reconstruction {
namespace {

// `count` tracks with ids from `first_id`, on a grid, all shifted by `shift` pixels in x.
std::vector<TrackObservation> Tracks(int count, double shift, std::uint64_t first_id = 0) {
  std::vector<TrackObservation> tracks;
  for (int i = 0; i < count; ++i) {
    tracks.push_back({first_id + static_cast<std::uint64_t>(i), Eigen::Vector2d(20.0 * (i % 20) + shift, 20.0 * (i / 20)), 1.0});
  }
  return tracks;
}

TEST(KeyframeSelector, AStillCameraGetsAKeyframeEveryLongestInterval) {
  KeyframeSelectorOptions options;
  options.max_interval = 4;
  KeyframeSelector selector(options);
  std::vector<int> keyframes;
  for (int frame = 0; frame < 13; ++frame) {
    const KeyframeDecision d = selector.Consider(Tracks(200, 0.0));
    if (d.keyframe) keyframes.push_back(frame);
  }
  EXPECT_EQ(keyframes, (std::vector<int>{0, 4, 8, 12}));
  EXPECT_EQ(selector.summary().by_max_interval, 3);
  EXPECT_EQ(selector.summary().by_motion, 0);
}

TEST(KeyframeSelector, FastImageMotionMakesEveryFrameAKeyframe) {
  KeyframeSelectorOptions options;
  options.min_motion_px = 5.0;
  options.max_interval = 100;
  KeyframeSelector selector(options);
  int keyframes = 0;
  for (int frame = 0; frame < 10; ++frame) {
    const KeyframeDecision d = selector.Consider(Tracks(200, 8.0 * frame));  // 8 px a frame
    keyframes += d.keyframe;
    if (frame > 0) {
      EXPECT_EQ(d.reason, KeyframeReason::kMotion);
      EXPECT_NEAR(d.motion_px, 8.0, 1e-9);
    }
  }
  EXPECT_EQ(keyframes, 10);
}

TEST(KeyframeSelector, SlowMotionWaitsUntilTheImageHasMovedEnough) {
  KeyframeSelectorOptions options;
  options.min_motion_px = 5.0;
  options.max_interval = 100;
  KeyframeSelector selector(options);
  std::vector<int> keyframes;
  for (int frame = 0; frame < 11; ++frame) {
    if (selector.Consider(Tracks(200, 1.0 * frame)).keyframe) keyframes.push_back(frame);  // 1 px a frame
  }
  EXPECT_EQ(keyframes, (std::vector<int>{0, 5, 10}));
}

TEST(KeyframeSelector, LosingTheSceneMakesAKeyframeByTrackSurvival) {
  KeyframeSelectorOptions options;
  options.min_shared_tracks = 0.8;
  options.max_interval = 100;
  KeyframeSelector selector(options);
  ASSERT_TRUE(selector.Consider(Tracks(200, 0.0)).keyframe);
  EXPECT_FALSE(selector.Consider(Tracks(170, 0.0)).keyframe);  // 85 % still seen
  std::vector<TrackObservation> replaced = Tracks(150, 0.0);   // 75 % still seen, and 50 new ones
  const std::vector<TrackObservation> born = Tracks(50, 0.0, 1000);
  replaced.insert(replaced.end(), born.begin(), born.end());
  const KeyframeDecision d = selector.Consider(replaced);
  EXPECT_TRUE(d.keyframe);
  EXPECT_EQ(d.reason, KeyframeReason::kTrackSurvival);
  EXPECT_NEAR(d.shared, 0.75, 1e-12);
}

TEST(KeyframeSelector, FramesTrackingAlmostNothingAreNeverKeyframesAndTheFirstToTrackAgainIsOne) {
  KeyframeSelectorOptions options;
  options.max_interval = 2;
  options.fixed_interval = 0;
  KeyframeSelector selector(options);
  EXPECT_FALSE(selector.Consider(Tracks(3, 0.0)).keyframe) << "a first frame with almost nothing tracked";
  ASSERT_TRUE(selector.Consider(Tracks(200, 0.0)).keyframe);
  EXPECT_FALSE(selector.Consider(Tracks(200, 0.0)).keyframe);
  // A blackout: nothing tracked for five frames, though the longest interval has long passed.
  for (int frame = 0; frame < 5; ++frame) EXPECT_FALSE(selector.Consider({}).keyframe);
  const KeyframeDecision back = selector.Consider(Tracks(200, 0.0, 5000));  // all new tracks
  EXPECT_TRUE(back.keyframe);
  EXPECT_EQ(back.reason, KeyframeReason::kTrackSurvival);
  EXPECT_EQ(selector.summary().without_tracks, 6);
  EXPECT_NE(selector.summary().Describe(options).find("6 frames tracking fewer than 8 features"), std::string::npos);
  options.fixed_interval = 1;
  KeyframeSelector fixed(options);
  EXPECT_TRUE(fixed.Consider(Tracks(200, 0.0)).keyframe);
  EXPECT_FALSE(fixed.Consider({}).keyframe) << "not even with a fixed interval";
}

TEST(KeyframeSelector, AFixedIntervalOverridesTheMotionRule) {
  KeyframeSelectorOptions options;
  options.fixed_interval = 3;
  KeyframeSelector selector(options);
  std::vector<int> keyframes;
  for (int frame = 0; frame < 10; ++frame) {
    if (selector.Consider(Tracks(200, 50.0 * frame)).keyframe) keyframes.push_back(frame);
  }
  EXPECT_EQ(keyframes, (std::vector<int>{0, 3, 6, 9}));
  EXPECT_NE(selector.summary().Describe(options).find("fixed interval"), std::string::npos);
}

TEST(KeyframeSelector, BadOptionsAreRefusedByName) {
  KeyframeSelectorOptions options;
  std::string why;
  EXPECT_TRUE(options.IsValid(&why));
  options.min_motion_px = 0;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("min_motion_px"), std::string::npos);
  options = {};
  options.min_shared_tracks = 1.5;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("min_shared_tracks"), std::string::npos);
  options = {};
  options.max_interval = 0;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("max_interval"), std::string::npos);
}

}  // namespace
}  // namespace parasight::reconstruction
