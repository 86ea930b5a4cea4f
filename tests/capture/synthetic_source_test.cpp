#include "parasight/capture/synthetic_source.h"

#include <gtest/gtest.h>

#include "parasight/capture/open_source.h"

namespace parasight::capture {
namespace {

using std::chrono::milliseconds;

TEST(SyntheticSource, DeliversTheRequestedFramesThenEndsWithTimestampsAtTheFrameRate) {
  auto source = OpenSource("synthetic:room?frames=4&width=160&height=120&fps=25");
  ASSERT_TRUE(source.ok()) << source.status().ToString();
  EXPECT_FALSE((*source)->Next(milliseconds(10)).ok());  // not started
  ASSERT_TRUE((*source)->Start().ok());
  for (int i = 0; i < 4; ++i) {
    Expected<Frame> frame = (*source)->Next(milliseconds(100));
    ASSERT_TRUE(frame.ok()) << frame.status().ToString();
    EXPECT_EQ(frame->id.value(), static_cast<FrameId::Value>(i));
    EXPECT_EQ(frame->device_time.nanoseconds(), i * 40'000'000LL);
    EXPECT_EQ(frame->grey.type(), CV_8UC1);
    EXPECT_EQ(frame->grey.cols, 160);
    ASSERT_NE(frame->ground_truth, nullptr);
    EXPECT_EQ(frame->flags.new_segment, i == 0);
    EXPECT_TRUE(frame->colour.empty());
  }
  Expected<Frame> end = (*source)->Next(milliseconds(100));
  ASSERT_FALSE(end.ok());
  EXPECT_EQ(end.status().code(), StatusCode::kEndOfStream);
}

TEST(SyntheticSource, RealtimeRateIsLiveAndPacedWhileFastIsNeither) {
  auto fast = OpenSource("synthetic:room?frames=3&width=64&height=48");
  auto paced = OpenSource("synthetic:room?frames=3&width=64&height=48&fps=20&rate=realtime");
  ASSERT_TRUE(fast.ok() && paced.ok());
  EXPECT_FALSE((*fast)->Info().live);
  EXPECT_TRUE((*paced)->Info().live);
  ASSERT_TRUE((*paced)->Start().ok());
  const auto start = SteadyClock::now();
  for (int i = 0; i < 3; ++i) ASSERT_TRUE((*paced)->Next(milliseconds(1000)).ok());
  // Frame 2 is due 100 ms after the start.
  EXPECT_GE(SteadyClock::now() - start, milliseconds(95));
  // A timeout shorter than the wait for the next frame gives kTimeout, not a frame.
  auto slow = OpenSource("synthetic:room?frames=3&width=64&height=48&fps=1&rate=realtime");
  ASSERT_TRUE((*slow)->Start().ok());
  ASSERT_TRUE((*slow)->Next(milliseconds(10)).ok());
  Expected<Frame> early = (*slow)->Next(milliseconds(10));
  ASSERT_FALSE(early.ok());
  EXPECT_EQ(early.status().code(), StatusCode::kTimeout);
}

TEST(SyntheticSource, ColourIsFilledOnlyWhenAskedFor) {
  auto source = OpenSource("synthetic:terrain?frames=1&width=64&height=48&colour=1");
  ASSERT_TRUE(source.ok());
  ASSERT_TRUE((*source)->Start().ok());
  Expected<Frame> frame = (*source)->Next(milliseconds(100));
  ASSERT_TRUE(frame.ok());
  EXPECT_EQ(frame->colour.type(), CV_8UC3);
}

TEST(SyntheticSource, SettingsOutOfRangeAreRefusedAtStartWithTheirName) {
  SyntheticSourceOptions options;
  std::string why;
  EXPECT_TRUE(options.IsValid(&why)) << why;
  options.frames = -3;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("frames"), std::string::npos) << why;
  SyntheticSource source(options);
  const Status started = source.Start();
  EXPECT_EQ(started.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(started.message().find("frames"), std::string::npos) << started.message();
}

}  // namespace
}  // namespace parasight::capture
