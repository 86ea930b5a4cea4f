// The pipeline's threads and queues, driven by a scripted live source: what a webcam user's frames
// go through between the device and the live pose.

#include <gtest/gtest.h>

#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <optional>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "parasight/capture/frame_source.h"
#include "parasight/pipeline/pipeline.h"
#include "parasight/reconstruction/resection.h"
#include "parasight/reconstruction/rotation_only.h"

namespace parasight::pipeline {
namespace {

// A camera that delivers `frames` textured frames as fast as it is asked (a device whose frames
// piled up while the tracker was busy), then either ends the stream or, with `keep_open`, times
// out until stopped.
class BurstCamera final : public capture::FrameSource {
 public:
  BurstCamera(int frames, bool keep_open) : frames_(frames), keep_open_(keep_open) {
    image_ = cv::Mat(480, 640, CV_8UC1);
    cv::randu(image_, 0, 255);
    cv::GaussianBlur(image_, image_, cv::Size(0, 0), 2.0);  // corners a tracker can follow
  }
  Status Start() override { return Status::Ok(); }
  Expected<capture::Frame> Next(std::chrono::milliseconds timeout) override {
    if (next_ >= frames_) {
      if (!keep_open_) return Status(StatusCode::kEndOfStream, "burst delivered");
      std::this_thread::sleep_for(std::min(timeout, std::chrono::milliseconds(20)));
      return Status(StatusCode::kTimeout, "no frame");
    }
    capture::Frame frame;
    frame.id = FrameId(static_cast<std::uint64_t>(next_));
    frame.sequence = static_cast<std::uint64_t>(next_);
    frame.device_time = DeviceTime::FromSeconds(next_ / 30.0);
    frame.received = std::chrono::steady_clock::now();
    frame.format = capture::PixelFormat::kGrey;
    frame.width = image_.cols;
    frame.height = image_.rows;
    frame.grey = image_.clone();
    ++next_;
    return frame;
  }
  Status Stop() override { return Status::Ok(); }
  capture::SourceInfo Info() const override {
    capture::SourceInfo info;
    info.uri = "burst:";
    info.backend = "scripted";
    info.width = image_.cols;
    info.height = image_.rows;
    info.frame_rate = 30;
    info.live = true;
    return info;
  }

 private:
  int frames_, next_ = 0;
  bool keep_open_;
  cv::Mat image_;
};

class PoseRecorder final : public Publisher {
 public:
  void Pose(v1::FramePose pose) override {
    std::lock_guard lock(mutex_);
    frames_.push_back(pose.frame_id());
  }
  void Tracks(v1::TrackBatch) override {}
  void Stats(v1::Stats) override {}
  void Event(v1::Event) override {}
  void Map(v1::MapDelta, std::shared_ptr<const v1::MapSnapshot>, bool) override {}
  std::vector<std::uint64_t> frames() const {
    std::lock_guard lock(mutex_);
    return frames_;
  }

 private:
  mutable std::mutex mutex_;
  std::vector<std::uint64_t> frames_;
};

std::vector<std::uint64_t> FramesTrackedFromABurst(std::size_t live_frame_queue) {
  PipelineOptions options;
  options.reconstruct = false;
  options.live_frame_queue = live_frame_queue;
  PoseRecorder poses;
  Pipeline pipeline(std::make_unique<BurstCamera>(12, false), options, &poses);
  EXPECT_TRUE(pipeline.Start().ok());
  EXPECT_TRUE(pipeline.WaitUntilFinished(std::chrono::seconds(30)));
  return poses.frames();
}

TEST(Pipeline, ALiveSourceKeepsOnlyItsNewestFrameWaitingWhileTheTrackerIsBusy) {
  // The 12 frames arrive within a millisecond; tracking the first (detecting its features) takes
  // longer. Only the newest waits meanwhile, so the next frame tracked is the newest one, not one
  // that is several frame intervals old.
  const std::vector<std::uint64_t> tracked = FramesTrackedFromABurst(PipelineOptions().live_frame_queue);
  ASSERT_FALSE(tracked.empty());
  EXPECT_LE(tracked.size(), 2u);
  EXPECT_EQ(tracked.back(), 11u);
}

TEST(Pipeline, ALongerLiveQueueTracksFramesThatWaitedBehindOthers) {
  // The contrast that shows the burst above really overran the tracker: four waiting frames.
  const std::vector<std::uint64_t> tracked = FramesTrackedFromABurst(4);
  EXPECT_GE(tracked.size(), 4u);
  EXPECT_EQ(tracked.back(), 11u);
}

// The niceness of this process's thread named `name`, from /proc (nullopt: no such thread).
std::optional<int> NicenessOfThread(const std::string& name) {
  for (const auto& task : std::filesystem::directory_iterator("/proc/self/task")) {
    std::ifstream comm(task.path() / "comm");
    std::string thread_name;
    std::getline(comm, thread_name);
    if (thread_name != name) continue;
    std::ifstream stat(task.path() / "stat");
    std::string line;
    std::getline(stat, line);
    // Field 19 is the niceness; fields after the parenthesised name are space separated.
    std::istringstream fields(line.substr(line.rfind(')') + 2));
    std::string field;
    for (int i = 3; i <= 19 && fields >> field; ++i) {
      if (i == 19) return std::stoi(field);
    }
  }
  return std::nullopt;
}

TEST(Pipeline, ALiveSourcesMapperThreadYieldsTheCPUToTheTracker) {
  PipelineOptions options;
  PoseRecorder poses;
  Pipeline pipeline(std::make_unique<BurstCamera>(3, true), options, &poses);
  ASSERT_TRUE(pipeline.Start().ok());
  std::optional<int> mapper, tracker;
  for (int i = 0; i < 100 && !(mapper && tracker); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    mapper = NicenessOfThread(kMapperThreadName);
    tracker = NicenessOfThread(kTrackingThreadName);
  }
  pipeline.Stop(false);
  ASSERT_TRUE(mapper.has_value());
  ASSERT_TRUE(tracker.has_value());
  EXPECT_EQ(*mapper - *tracker, options.live_mapper_niceness);
  EXPECT_GT(options.live_mapper_niceness, 0);
}

TEST(Pipeline, TheLiveTurnAcceptsAHandHeldTurnWhoseNearPointsLeaveAFewPixelsOfParallax) {
  // 100 tracks seen across a 3-degree turn whose camera also moved a little, so that each ray is
  // off a pure rotation by up to about 3 pixels (near points, a rolling shutter): the mapper's test
  // (2 px, 60 %) refuses the turn, the live pose's accepts it, and the turn is right.
  constexpr double kFocal = 520;
  std::mt19937 random(3);
  std::uniform_real_distribution<double> unit(-0.5, 0.5), parallax(-3.0 / kFocal, 3.0 / kFocal);
  const Eigen::Matrix3d turn = Eigen::AngleAxisd(3 * 3.14159265358979 / 180, Eigen::Vector3d::UnitY()).toRotationMatrix();
  std::vector<Eigen::Vector3d> first, second;
  for (int i = 0; i < 100; ++i) {
    const Eigen::Vector3d a(unit(random), 0.75 * unit(random), 1.0);
    Eigen::Vector3d b = turn * a;
    b /= b.z();
    b += Eigen::Vector3d(parallax(random), parallax(random), 0);
    first.push_back(a);
    second.push_back(b);
  }
  EXPECT_FALSE(reconstruction::EstimateRotationOnly(first, second, kFocal, reconstruction::RotationOnlyOptions{}).found);
  const reconstruction::RotationOnlySummary live = reconstruction::EstimateRotationOnly(first, second, kFocal, PipelineOptions().live_turn);
  ASSERT_TRUE(live.found);
  EXPECT_LT(Eigen::AngleAxisd(live.second_from_first.transpose() * turn).angle() * 180 / 3.14159265358979, 0.1);
}

TEST(Pipeline, TheLivePoseIsNotTrackedFromThreeMapPoints) {
  // Three map points seen by a camera far from where the pose starts: the through-the-lens solver
  // with its focal length free fits any three exactly (the paper's interactive use), which for a
  // live camera would be a confident wrong pose. The live pose keeps the map's focal length and
  // calls such a frame lost (the turn of its tracks then poses it, when they show one).
  const Intrinsics k = Intrinsics::FromFieldOfView(640, 480, 60.0);
  const Pose truth(Eigen::AngleAxisd(0.5, Eigen::Vector3d::UnitY()).toRotationMatrix(), Eigen::Vector3d(0.3, -0.1, 0.2));
  reconstruction::ResectionProblem problem;
  for (const Eigen::Vector3d& camera_point : {Eigen::Vector3d(-0.4, -0.2, 3.0), Eigen::Vector3d(0.5, 0.1, 2.5), Eigen::Vector3d(0.0, 0.4, 4.0)}) {
    problem.points.push_back(truth.Inverse() * camera_point);
    problem.pixels.push_back(k.Project(camera_point));
  }
  const Pose start(Eigen::AngleAxisd(0.8, Eigen::Vector3d::UnitY()).toRotationMatrix(), Eigen::Vector3d::Zero());
  Expected<reconstruction::ResectionSummary> paper = reconstruction::Resect(problem, k, start, reconstruction::ResectionOptions{});
  ASSERT_TRUE(paper.ok());
  EXPECT_EQ(paper->status, reconstruction::ResectionStatus::kTracking) << "the contrast: three points do fit with a free focal length";
  Expected<reconstruction::ResectionSummary> live = reconstruction::Resect(problem, k, start, PipelineOptions().resection);
  ASSERT_TRUE(live.ok());
  EXPECT_EQ(live->status, reconstruction::ResectionStatus::kLost);
}

TEST(Pipeline, RefusesALiveMapperNicenessOutsideTheRangeThatOnlyLowersItsPriority) {
  PipelineOptions options;
  std::string why;
  options.live_mapper_niceness = -1;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("live_mapper_niceness"), std::string::npos);
  options.live_mapper_niceness = 0;
  EXPECT_TRUE(options.IsValid(&why)) << why;
  options.live_frame_queue = 0;
  EXPECT_FALSE(options.IsValid(&why));
}

TEST(Pipeline, RefusesABadSettingOfWhatItHoldsWithTheSettingsName) {
  std::string why;
  PipelineOptions reobserver;
  reobserver.reobserver.max_distortion = 0.5;
  EXPECT_FALSE(reobserver.IsValid(&why));
  EXPECT_NE(why.find("max_distortion"), std::string::npos) << why;
  PipelineOptions shadowed;  // the re-observer runs with the tracker's window, whatever its own says
  shadowed.reobserver.window = 12;
  EXPECT_TRUE(shadowed.IsValid(&why)) << why;
  PipelineOptions loops;
  loops.loop_finder.max_distance_ratio = 0;
  EXPECT_FALSE(loops.IsValid(&why));
  EXPECT_NE(why.find("max_distance_ratio"), std::string::npos) << why;
  PipelineOptions live_points;
  live_points.live_points.max_rms_px = 0;
  EXPECT_FALSE(live_points.IsValid(&why));
  EXPECT_NE(why.find("max_rms_px"), std::string::npos) << why;
  PipelineOptions detector;
  detector.tracker.detector.relative_threshold = 1.5;
  EXPECT_FALSE(detector.IsValid(&why));
  EXPECT_NE(why.find("relative_threshold"), std::string::npos) << why;
}

TEST(Pipeline, RefusesANegativeLiveRefindBudget) {
  PipelineOptions options;
  std::string why;
  EXPECT_TRUE(options.IsValid(&why)) << why;
  EXPECT_GT(options.live_refind_max_proposals, 0);
  options.live_refind_max_proposals = -1;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("live_refind_max_proposals"), std::string::npos) << why;
}

}  // namespace
}  // namespace parasight::pipeline
