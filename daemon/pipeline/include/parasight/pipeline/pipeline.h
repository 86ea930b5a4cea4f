#pragma once
// The live pipeline: a capture thread reading a FrameSource into a bounded queue, and a tracking
// thread running the Tracker and publishing each frame's tracks and pose to a Publisher (the server).
// Reconstruction (factorization blocks, pasting, refinement, live pose) joins here with the long
// sequences issue; until then every pose is published with status POSE_INITIALISING.

#include <atomic>
#include <chrono>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "parasight.pb.h"
#include "parasight/capture/frame_source.h"
#include "parasight/common/status.h"
#include "parasight/pipeline/bounded_queue.h"
#include "parasight/tracking/tracker.h"

namespace parasight::pipeline {

// Where results go. Implementations must not block (the server's Publish* calls do not).
class Publisher {
 public:
  virtual ~Publisher() = default;
  virtual void Pose(v1::FramePose pose) = 0;
  virtual void Tracks(v1::TrackBatch tracks) = 0;
  virtual void Stats(v1::Stats stats) = 0;
  virtual void Event(v1::Event event) = 0;
};

struct PipelineOptions {
  tracking::TrackerOptions tracker;
  std::size_t frame_queue = 4;  // frames between capture and tracking
  std::chrono::milliseconds stats_interval{1000};
};

struct PipelineStats {
  std::uint64_t frames_captured = 0;
  std::uint64_t frames_tracked = 0;
  std::uint64_t frames_dropped = 0;  // by the queue (live sources) and by the source itself
  double frames_per_second = 0;      // tracked, over the last stats interval
  double latency_p50_ms = 0;         // arrival to publication
  double latency_p99_ms = 0;
  int features_alive = 0;
  bool finished = false;             // a finite source ended
  std::string last_error;
};

class Pipeline {
 public:
  Pipeline(std::unique_ptr<capture::FrameSource> source, PipelineOptions options, Publisher* publisher);
  ~Pipeline();  // stops
  Pipeline(const Pipeline&) = delete;
  Pipeline& operator=(const Pipeline&) = delete;

  Status Start();
  void Stop();
  // Blocks until a finite source has been fully processed (or Stop()), up to `timeout`.
  bool WaitUntilFinished(std::chrono::milliseconds timeout);
  PipelineStats Stats() const;
  const capture::SourceInfo& source_info() const { return info_; }

 private:
  void CaptureLoop();
  void TrackingLoop();

  std::unique_ptr<capture::FrameSource> source_;
  PipelineOptions options_;
  Publisher* publisher_;
  capture::SourceInfo info_;
  BoundedQueue<capture::Frame> frames_;
  std::atomic<bool> stop_{false};
  std::thread capture_thread_, tracking_thread_;
  mutable std::mutex stats_mutex_;
  std::condition_variable finished_cv_;
  PipelineStats stats_;
  std::vector<double> recent_latency_ms_;
};

}  // namespace parasight::pipeline
