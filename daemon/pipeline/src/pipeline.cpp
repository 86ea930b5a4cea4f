#include "parasight/pipeline/pipeline.h"

#include <algorithm>
#include <chrono>

namespace parasight::pipeline {
namespace {

std::int64_t WallNanoseconds() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

double Percentile(std::vector<double> values, double q) {
  if (values.empty()) return 0;
  const auto k = static_cast<std::size_t>(q * static_cast<double>(values.size() - 1));
  std::nth_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(k), values.end());
  return values[k];
}

}  // namespace

Pipeline::Pipeline(std::unique_ptr<capture::FrameSource> source, PipelineOptions options, Publisher* publisher)
    : source_(std::move(source)), options_(std::move(options)), publisher_(publisher), frames_(options_.frame_queue) {
  info_ = source_->Info();
}

Pipeline::~Pipeline() { Stop(); }

Status Pipeline::Start() {
  if (Status s = source_->Start(); !s.ok()) return s;
  stop_ = false;
  capture_thread_ = std::thread([this] { CaptureLoop(); });
  tracking_thread_ = std::thread([this] { TrackingLoop(); });
  return Status::Ok();
}

void Pipeline::Stop() {
  stop_ = true;
  frames_.Close();
  if (capture_thread_.joinable()) capture_thread_.join();
  if (tracking_thread_.joinable()) tracking_thread_.join();
  (void)source_->Stop();
}

bool Pipeline::WaitUntilFinished(std::chrono::milliseconds timeout) {
  std::unique_lock lock(stats_mutex_);
  return finished_cv_.wait_for(lock, timeout, [&] { return stats_.finished; });
}

PipelineStats Pipeline::Stats() const {
  std::lock_guard lock(stats_mutex_);
  return stats_;
}

void Pipeline::CaptureLoop() {
  // Live sources drop the oldest queued frame rather than wait; replays wait and lose nothing.
  const Overflow overflow = info_.live ? Overflow::kDropOldest : Overflow::kBlock;
  while (!stop_) {
    Expected<capture::Frame> frame = source_->Next(std::chrono::milliseconds(200));
    if (!frame.ok()) {
      const StatusCode code = frame.status().code();
      if (code == StatusCode::kTimeout) continue;
      if (code == StatusCode::kDeviceLost) {
        v1::Event event;
        event.set_wall_time_ns(WallNanoseconds());
        event.set_camera_lost(frame.status().message());
        publisher_->Event(event);
        continue;  // the source keeps looking for the camera
      }
      {
        std::lock_guard lock(stats_mutex_);
        if (code != StatusCode::kEndOfStream) stats_.last_error = frame.status().ToString();
      }
      break;
    }
    if (frame->flags.new_segment && frame->id.value() > 0) {
      v1::Event event;
      event.set_wall_time_ns(WallNanoseconds());
      event.set_camera_reconnected(info_.uri);
      publisher_->Event(event);
    }
    {
      std::lock_guard lock(stats_mutex_);
      ++stats_.frames_captured;
      stats_.frames_dropped += frame->flags.dropped_before;
    }
    if (!frames_.Push(std::move(*frame), overflow)) break;
  }
  frames_.Close();  // the tracker drains what is queued, then finishes
}

void Pipeline::TrackingLoop() {
  tracking::Tracker tracker(options_.tracker);
  auto window_start = std::chrono::steady_clock::now();
  std::uint64_t window_frames = 0;
  std::optional<std::pair<int, int>> size;
  while (true) {
    std::optional<capture::Frame> frame = frames_.Pop(std::chrono::milliseconds(200));
    if (!frame) {
      if (frames_.closed_and_empty() || stop_) break;
      continue;
    }
    if (size && (frame->grey.cols != size->first || frame->grey.rows != size->second)) tracker.Reset();
    size = std::make_pair(frame->grey.cols, frame->grey.rows);
    const tracking::TrackedFrame tracked = tracker.Track(frame->grey, frame->id, frame->device_time);

    v1::TrackBatch batch;
    batch.set_frame_id(frame->id.value());
    batch.set_device_time_ns(frame->device_time.nanoseconds());
    batch.mutable_points()->Reserve(tracked.alive());
    for (const tracking::Observation& o : tracked.observations) {
      v1::TrackedPoint* p = batch.add_points();
      p->set_feature_id(o.id.value());
      p->set_x(static_cast<float>(o.x));
      p->set_y(static_cast<float>(o.y));
      p->set_confidence(static_cast<float>(o.confidence));
    }
    for (FeatureId id : tracked.born) batch.add_born(id.value());
    for (const tracking::LostFeature& l : tracked.lost) batch.add_lost(l.id.value());
    for (FeatureId id : tracked.resumed) batch.add_resumed(id.value());

    v1::FramePose pose;
    pose.set_frame_id(frame->id.value());
    pose.set_device_time_ns(frame->device_time.nanoseconds());
    pose.set_status(v1::POSE_INITIALISING);  // no map yet: the live solver comes with reconstruction
    const double latency_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - frame->received).count();
    pose.set_latency_ms(latency_ms);
    publisher_->Tracks(std::move(batch));
    publisher_->Pose(std::move(pose));

    ++window_frames;
    const auto now = std::chrono::steady_clock::now();
    std::lock_guard lock(stats_mutex_);
    ++stats_.frames_tracked;
    stats_.features_alive = tracked.alive();
    recent_latency_ms_.push_back(latency_ms);
    if (now - window_start >= options_.stats_interval) {
      stats_.frames_per_second = static_cast<double>(window_frames) / std::chrono::duration<double>(now - window_start).count();
      stats_.latency_p50_ms = Percentile(recent_latency_ms_, 0.5);
      stats_.latency_p99_ms = Percentile(recent_latency_ms_, 0.99);
      recent_latency_ms_.clear();
      window_frames = 0;
      window_start = now;
      v1::Stats s;
      s.set_frames_per_second(stats_.frames_per_second);
      s.set_pose_latency_p50_ms(stats_.latency_p50_ms);
      s.set_pose_latency_p99_ms(stats_.latency_p99_ms);
      s.set_features_alive(static_cast<std::uint32_t>(stats_.features_alive));
      s.set_capture_queue_depth(static_cast<std::uint32_t>(frames_.size()));
      s.set_frames_dropped(stats_.frames_dropped + frames_.dropped());
      s.set_frames_total(stats_.frames_tracked);
      publisher_->Stats(std::move(s));
    }
  }
  std::lock_guard lock(stats_mutex_);
  stats_.frames_dropped += frames_.dropped();
  stats_.finished = true;
  finished_cv_.notify_all();
}

}  // namespace parasight::pipeline
