// The V4L2 backend against the scripted kernel fake (support/fake_v4l2.h).

#include <gtest/gtest.h>

#include <chrono>
#include <memory>

#include "parasight/capture/list_sources.h"
#include "parasight/capture/source_uri.h"
#include "parasight/capture/synthetic/scene.h"
#include "parasight/capture/v4l2/v4l2_source.h"
#include "support/fake_v4l2.h"

namespace parasight::capture::v4l2 {
namespace {

using parasight::testing::FakeCameraConfig;
using parasight::testing::FakeV4l2;
using std::chrono::milliseconds;

// How long a test waits for a frame the fake delivers at once: generous, because decoding damaged
// MJPEG under ASan on a loaded 2-core machine takes more than 100 ms (a wait that is expected to
// time out keeps its own short deadline).
constexpr milliseconds kFrameWait{2000};

constexpr const char* kStableId = "/dev/v4l/by-id/usb-Fake_Camera_0001-video-index0";

V4l2SourceOptions Options(const std::string& uri_text) {
  Expected<SourceUri> uri = SourceUri::Parse(uri_text);
  EXPECT_TRUE(uri.ok()) << uri.status().ToString();
  Expected<V4l2SourceOptions> options = V4l2SourceOptions::FromUri(*uri);
  EXPECT_TRUE(options.ok()) << options.status().ToString();
  return *options;
}

struct Rig {
  explicit Rig(const std::string& uri, FakeCameraConfig config = FakeCameraConfig::TypicalWebcam(),
               std::shared_ptr<HotplugMonitor> monitor = nullptr)
      : fake(std::make_shared<FakeV4l2>(std::move(config), "/dev/video0", kStableId)),
        source(Options(uri), fake, std::move(monitor), uri) {}
  std::shared_ptr<FakeV4l2> fake;
  V4l2Source source;
};

TEST(ChooseFormat, PrefersYuyvAt640x480AndMjpegFrom1280x720Up) {
  const std::vector<FormatDescription> offered = {
      {PixelFormat::kYuyv, 640, 480, {30}},   {PixelFormat::kYuyv, 1280, 720, {10}},
      {PixelFormat::kMjpeg, 640, 480, {30}},  {PixelFormat::kMjpeg, 1280, 720, {30}},
      {PixelFormat::kNv12, 1920, 1080, {30}},
  };
  Expected<FormatDescription> vga = ChooseFormat(offered, 0, 0, PixelFormat::kUnknown);
  ASSERT_TRUE(vga.ok());
  EXPECT_EQ(vga->format, PixelFormat::kYuyv);
  EXPECT_EQ(vga->width, 640);
  Expected<FormatDescription> hd = ChooseFormat(offered, 1280, 720, PixelFormat::kUnknown);
  ASSERT_TRUE(hd.ok());
  EXPECT_EQ(hd->format, PixelFormat::kMjpeg);
  // A size only one format has: that format, even raw at 1080p.
  Expected<FormatDescription> full = ChooseFormat(offered, 1920, 1080, PixelFormat::kUnknown);
  ASSERT_TRUE(full.ok());
  EXPECT_EQ(full->format, PixelFormat::kNv12);
  // A size nobody offers: the nearest.
  Expected<FormatDescription> odd = ChooseFormat(offered, 800, 600, PixelFormat::kUnknown);
  ASSERT_TRUE(odd.ok());
  EXPECT_EQ(odd->width, 640);
  EXPECT_FALSE(ChooseFormat(offered, 640, 480, PixelFormat::kGrey).ok());
  EXPECT_FALSE(ChooseFormat(offered, 320, 240, PixelFormat::kMjpeg).ok());
}

TEST(V4l2Source, NegotiatesAndDescribesFormatsRatesAndControls) {
  Rig rig("v4l2:/dev/video0");
  ASSERT_TRUE(rig.source.Open().ok());
  const SourceInfo info = rig.source.Info();
  EXPECT_EQ(info.format, PixelFormat::kYuyv);
  EXPECT_EQ(info.width, 640);
  EXPECT_EQ(info.height, 480);
  EXPECT_DOUBLE_EQ(info.frame_rate, 30.0);
  EXPECT_TRUE(info.live);
  EXPECT_NE(info.name.find("Fake UVC Camera"), std::string::npos);
  EXPECT_EQ(info.formats.size(), 6u);  // 3 YUYV + 3 MJPEG; H.264 is not offered as decodable
  ASSERT_EQ(info.controls.size(), 2u);
  EXPECT_EQ(info.controls[0].name, "gain");
  EXPECT_EQ(info.controls[1].name, "exposure_time_absolute");
  EXPECT_EQ(rig.fake->format().pixelformat, V4L2_PIX_FMT_YUYV);
}

TEST(V4l2Source, AsksForMjpegAt720pAndSetsRateAndControls) {
  Rig rig("v4l2:/dev/video0?width=1280&height=720&fps=30&control.gain=99&buffers=4");
  ASSERT_TRUE(rig.source.Start().ok());
  EXPECT_EQ(rig.fake->format().pixelformat, V4L2_PIX_FMT_MJPEG);
  EXPECT_EQ(rig.fake->format().width, 1280u);
  EXPECT_EQ(rig.fake->requested_buffers(), 4u);
  EXPECT_EQ(rig.fake->control_value("Gain"), 99);
  Expected<Frame> frame = rig.source.Next(kFrameWait);
  ASSERT_TRUE(frame.ok()) << frame.status().ToString();
  EXPECT_EQ(frame->format, PixelFormat::kMjpeg);
  EXPECT_EQ(frame->grey.cols, 1280);
  // JPEG at quality 90 reproduces the smooth test pattern to within a few grey levels.
  cv::Mat diff;
  cv::absdiff(frame->grey, FakeV4l2::Pattern(1280, 720, 0), diff);
  EXPECT_LT(cv::mean(diff)[0], 2.0);
  ASSERT_TRUE(frame->payload);
  EXPECT_EQ((*frame->payload)[0], 0xFF);  // the MJPEG bytes as captured are kept
}

TEST(V4l2Source, StreamsYuyvWithExactGreyIncreasingSequencesAndTimestamps) {
  Rig rig("v4l2:/dev/video0");
  ASSERT_TRUE(rig.source.Start().ok());
  DeviceTime previous = DeviceTime::FromNanoseconds(0);
  for (int i = 0; i < 10; ++i) {
    Expected<Frame> frame = rig.source.Next(kFrameWait);
    ASSERT_TRUE(frame.ok()) << frame.status().ToString();
    EXPECT_EQ(frame->id.value(), static_cast<std::uint64_t>(i));
    EXPECT_EQ(frame->sequence, static_cast<std::uint64_t>(i));
    EXPECT_EQ(frame->flags.new_segment, i == 0);
    EXPECT_EQ(frame->flags.dropped_before, 0u);
    EXPECT_GT(frame->device_time.nanoseconds(), previous.nanoseconds());
    previous = frame->device_time;
    EXPECT_EQ(cv::norm(frame->grey, FakeV4l2::Pattern(640, 480, static_cast<std::size_t>(i)), cv::NORM_INF), 0.0);
    EXPECT_TRUE(frame->colour.empty());  // not asked for
  }
  EXPECT_EQ(rig.source.Stats().delivered, 10u);
}

TEST(V4l2Source, ColourIsDecodedOnlyWhenAsked) {
  Rig rig("v4l2:/dev/video0?colour=1");
  ASSERT_TRUE(rig.source.Start().ok());
  Expected<Frame> frame = rig.source.Next(kFrameWait);
  ASSERT_TRUE(frame.ok());
  ASSERT_EQ(frame->colour.type(), CV_8UC3);
  EXPECT_EQ(frame->colour.size(), frame->grey.size());
}

TEST(V4l2Source, SilentDeviceTimesOutWithinTheTimeoutInsteadOfBlocking) {
  Rig rig("v4l2:/dev/video0");
  ASSERT_TRUE(rig.source.Start().ok());
  rig.fake->SetSilent(true);
  const auto start = std::chrono::steady_clock::now();
  Expected<Frame> frame = rig.source.Next(milliseconds(40));
  const auto elapsed = std::chrono::steady_clock::now() - start;
  EXPECT_EQ(frame.status().code(), StatusCode::kTimeout);
  EXPECT_LT(elapsed, milliseconds(500));
  rig.fake->SetSilent(false);
  EXPECT_TRUE(rig.source.Next(kFrameWait).ok());  // and it carries on afterwards
}

TEST(V4l2Source, SequenceGapsAreCountedAsDroppedFrames) {
  Rig rig("v4l2:/dev/video0");
  rig.fake->Script(3, {.sequence_gap = 2});
  rig.fake->Script(5, {.sequence_gap = 7});
  ASSERT_TRUE(rig.source.Start().ok());
  std::vector<std::uint32_t> dropped;
  for (int i = 0; i < 7; ++i) {
    Expected<Frame> frame = rig.source.Next(kFrameWait);
    ASSERT_TRUE(frame.ok());
    dropped.push_back(frame->flags.dropped_before);
  }
  EXPECT_EQ(dropped, (std::vector<std::uint32_t>{0, 0, 0, 2, 0, 7, 0}));
  EXPECT_EQ(rig.source.Stats().dropped, 9u);
}

TEST(V4l2Source, DeliversOnlyTheNewestWaitingFrameAndCountsTheStaleOnes) {
  Rig rig("v4l2:/dev/video0?buffers=4");
  ASSERT_TRUE(rig.source.Start().ok());
  rig.fake->Produce(3);  // three frames finished while the consumer was busy
  Expected<Frame> frame = rig.source.Next(kFrameWait);
  ASSERT_TRUE(frame.ok());
  EXPECT_EQ(frame->sequence, 2u);
  EXPECT_EQ(frame->flags.dropped_before, 2u);
  EXPECT_EQ(rig.source.Stats().dropped, 2u);
}

TEST(V4l2Source, WithLatestOffEveryQueuedFrameIsDelivered) {
  Rig rig("v4l2:/dev/video0?buffers=4&latest=0");
  ASSERT_TRUE(rig.source.Start().ok());
  rig.fake->Produce(3);
  for (std::uint64_t expected = 0; expected < 3; ++expected) {
    Expected<Frame> frame = rig.source.Next(kFrameWait);
    ASSERT_TRUE(frame.ok());
    EXPECT_EQ(frame->sequence, expected);
  }
}

TEST(V4l2Source, FramesArrivingWithNoQueuedBufferShowUpAsASequenceGap) {
  Rig rig("v4l2:/dev/video0?buffers=2&latest=0");
  ASSERT_TRUE(rig.source.Start().ok());
  rig.fake->Produce(5);  // only two buffers: the kernel drops three
  EXPECT_EQ(rig.fake->frames_dropped_by_kernel(), 3u);
  ASSERT_TRUE(rig.source.Next(kFrameWait).ok());
  ASSERT_TRUE(rig.source.Next(kFrameWait).ok());
  Expected<Frame> third = rig.source.Next(kFrameWait);
  ASSERT_TRUE(third.ok());
  EXPECT_EQ(third->sequence, 5u);
  EXPECT_EQ(third->flags.dropped_before, 3u);
}

TEST(V4l2Source, SpuriousWakeupsWithEagainAreRetried) {
  Rig rig("v4l2:/dev/video0");
  ASSERT_TRUE(rig.source.Start().ok());
  rig.fake->InjectEagain(3);
  Expected<Frame> frame = rig.source.Next(kFrameWait);
  ASSERT_TRUE(frame.ok()) << frame.status().ToString();
}

TEST(V4l2Source, CorruptAndTruncatedMjpegFramesAreSkippedAndCounted) {
  Rig rig("v4l2:/dev/video0?format=mjpeg&latest=0");
  rig.fake->Script(1, {.truncate_to = 3000});  // cut mid-scan: no end-of-image marker
  rig.fake->Script(2, {.garbage = true});      // damaged entropy-coded data
  rig.fake->Script(3, {.error_flag = true});   // the driver says so itself
  rig.fake->Script(4, {.truncate_to = 1});     // almost empty
  ASSERT_TRUE(rig.source.Start().ok());
  Expected<Frame> first = rig.source.Next(kFrameWait);
  ASSERT_TRUE(first.ok());
  EXPECT_EQ(first->sequence, 0u);
  Expected<Frame> next = rig.source.Next(kFrameWait);
  ASSERT_TRUE(next.ok()) << next.status().ToString();
  EXPECT_EQ(next->sequence, 5u);
  EXPECT_EQ(next->flags.dropped_before, 4u);
  const SourceStats stats = rig.source.Stats();
  EXPECT_EQ(stats.corrupt, 4u);
  EXPECT_EQ(stats.delivered, 2u);
}

TEST(V4l2Source, UnplugIsDeviceLostAndAHotplugEventReopensTheStableIdAsANewSegment) {
  auto monitor = std::make_shared<ManualHotplugMonitor>();
  Rig rig(std::string("v4l2:") + kStableId + "?rescan_ms=60000", FakeCameraConfig::TypicalWebcam(), monitor);
  ASSERT_TRUE(rig.source.Start().ok());
  for (int i = 0; i < 3; ++i) ASSERT_TRUE(rig.source.Next(kFrameWait).ok());

  rig.fake->Unplug();
  Expected<Frame> lost = rig.source.Next(kFrameWait);
  EXPECT_EQ(lost.status().code(), StatusCode::kDeviceLost);
  EXPECT_NE(lost.status().message().find("unplugged"), std::string::npos) << lost.status().message();
  EXPECT_EQ(rig.fake->mapped_buffers(), 0u);  // nothing leaked on the dead descriptor
  // While it is away: timeouts, not a busy loop and not a crash.
  EXPECT_EQ(rig.source.Next(milliseconds(20)).status().code(), StatusCode::kTimeout);

  rig.fake->Replug("/dev/video2");  // udev gave it a new node; the by-id link follows
  monitor->Notify();
  Expected<Frame> back = rig.source.Next(kFrameWait);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_TRUE(back->flags.new_segment);
  EXPECT_EQ(back->sequence, 0u);
  EXPECT_EQ(back->id.value(), 3u);  // frame ids keep counting across segments
  EXPECT_NE(rig.source.Info().name.find("/dev/video2"), std::string::npos);
  const SourceStats stats = rig.source.Stats();
  EXPECT_EQ(stats.device_lost, 1u);
  EXPECT_EQ(stats.segments, 2u);
  EXPECT_EQ(rig.fake->open_fds(), 1);
}

TEST(V4l2Source, WithoutAHotplugMonitorTheRescanFindsTheCameraAgain) {
  Rig rig(std::string("v4l2:") + kStableId + "?rescan_ms=20");
  ASSERT_TRUE(rig.source.Start().ok());
  ASSERT_TRUE(rig.source.Next(kFrameWait).ok());
  rig.fake->Unplug();
  EXPECT_EQ(rig.source.Next(kFrameWait).status().code(), StatusCode::kDeviceLost);
  rig.fake->Replug();
  Expected<Frame> back = rig.source.Next(milliseconds(500));
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_TRUE(back->flags.new_segment);
}

TEST(V4l2Source, WithReopenOffALostDeviceStaysLost) {
  Rig rig("v4l2:/dev/video0?reopen=0");
  ASSERT_TRUE(rig.source.Start().ok());
  rig.fake->Unplug();
  EXPECT_EQ(rig.source.Next(milliseconds(50)).status().code(), StatusCode::kDeviceLost);
  rig.fake->Replug();
  EXPECT_EQ(rig.source.Next(milliseconds(50)).status().code(), StatusCode::kDeviceLost);
}

TEST(V4l2Source, StopReleasesEveryBufferAndDescriptorAndCanStartAgain) {
  Rig rig("v4l2:/dev/video0");
  ASSERT_TRUE(rig.source.Start().ok());
  ASSERT_TRUE(rig.source.Next(kFrameWait).ok());
  ASSERT_TRUE(rig.source.Stop().ok());
  EXPECT_EQ(rig.fake->mapped_buffers(), 0u);
  EXPECT_EQ(rig.fake->open_fds(), 0);
  EXPECT_FALSE(rig.fake->streaming());
  EXPECT_EQ(rig.source.Next(milliseconds(10)).status().code(), StatusCode::kFailedPrecondition);
  ASSERT_TRUE(rig.source.Start().ok());
  EXPECT_TRUE(rig.source.Next(kFrameWait).ok());
}

TEST(V4l2Source, MissingDeviceMetadataNodeAndUndecodableCameraGiveClearErrors) {
  Rig missing("v4l2:/dev/video7");
  Status s = missing.source.Open();
  EXPECT_EQ(s.code(), StatusCode::kNotFound);
  EXPECT_NE(s.message().find("plugged in"), std::string::npos) << s.message();

  FakeCameraConfig metadata = FakeCameraConfig::TypicalWebcam();
  metadata.device_caps = V4L2_CAP_META_CAPTURE | V4L2_CAP_STREAMING;
  Rig meta("v4l2:/dev/video0", metadata);
  s = meta.source.Open();
  EXPECT_EQ(s.code(), StatusCode::kUnsupported);
  EXPECT_NE(s.message().find("not a video capture node"), std::string::npos) << s.message();

  FakeCameraConfig h264_only;
  h264_only.formats.push_back({V4L2_PIX_FMT_H264, "H.264", {{1920, 1080, {30}}}});
  Rig h264("v4l2:/dev/video0", h264_only);
  s = h264.source.Open();
  EXPECT_EQ(s.code(), StatusCode::kUnsupported);
  EXPECT_NE(s.message().find("H264"), std::string::npos) << s.message();
}

TEST(ListSources, NamesEachCaptureNodeWithTheUriThatOpensItAndLeavesMetadataNodesOut) {
  FakeV4l2 webcam(FakeCameraConfig::TypicalWebcam(), "/dev/video0");
  std::vector<SourceListing> sources = ListSources(webcam, {.libcamera = false, .synthetic = true});
  ASSERT_GE(sources.size(), 4u);
  EXPECT_EQ(sources[0].uri, "v4l2:/dev/video0");
  EXPECT_EQ(sources[0].backend, "v4l2");
  EXPECT_EQ(sources[0].name, "Fake UVC Camera");
  EXPECT_NE(sources[0].formats.find("YUYV 640x480@30"), std::string::npos) << sources[0].formats;
  EXPECT_NE(sources[0].formats.find("MJPG 1280x720"), std::string::npos) << sources[0].formats;
  int synthetic = 0;
  for (const SourceListing& s : sources) synthetic += s.backend == "synthetic";
  // object, room, terrain, board, and the marker and ChArUco board where the build has OpenCV's aruco module
  EXPECT_EQ(synthetic, synthetic::MarkerSceneAvailable() ? 6 : 4);

  FakeCameraConfig metadata = FakeCameraConfig::TypicalWebcam();
  metadata.device_caps = V4L2_CAP_META_CAPTURE | V4L2_CAP_STREAMING;
  FakeV4l2 meta(metadata, "/dev/video1");
  EXPECT_TRUE(ListSources(meta, {.libcamera = false, .synthetic = false}).empty());
  webcam.Unplug();
  EXPECT_TRUE(ListSources(webcam, {.libcamera = false, .synthetic = false}).empty());
}

TEST(V4l2Source, UnknownOrOutOfRangeControlsAreRejectedByName) {
  Rig unknown("v4l2:/dev/video0?control.zoom=3");
  Status s = unknown.source.Open();
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("zoom"), std::string::npos);
  Rig range("v4l2:/dev/video0?control.gain=1000");
  EXPECT_EQ(range.source.Open().code(), StatusCode::kInvalidArgument);
}

TEST(V4l2SourceOptions, BadUrisAreRejectedWithTheReason) {
  for (const char* text : {"v4l2:", "v4l2:/dev/video0?width=640", "v4l2:/dev/video0?format=h264",
                           "v4l2:/dev/video0?buffers=1", "v4l2:/dev/video0?colur=1",
                           "v4l2:/dev/video0?control.gain=abc"}) {
    Expected<SourceUri> uri = SourceUri::Parse(text);
    if (!uri.ok()) continue;
    EXPECT_FALSE(V4l2SourceOptions::FromUri(*uri).ok()) << text;
  }
}

}  // namespace
}  // namespace parasight::capture::v4l2
