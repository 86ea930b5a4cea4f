#pragma once
// The pipeline's results handed to the server (whose Publish* calls never block), and the newest
// map kept for the server's snapshot and export requests.

#include <atomic>
#include <functional>
#include <memory>
#include <mutex>

#include "parasight/pipeline/pipeline.h"
#include "parasight/server/server.h"

namespace parasight::pipeline {

// The newest map as a protocol message: written by the recon thread, read by the server thread
// (snapshots for subscribers that fell behind, exports). Created before the server and the
// publisher so both can refer to it.
class MapBoard {
 public:
  void Set(std::shared_ptr<const v1::MapSnapshot> map) {
    std::lock_guard lock(mutex_);
    map_ = std::move(map);
  }
  // Never null: an empty map (version 0) before the first block.
  std::shared_ptr<const v1::MapSnapshot> Get() const {
    std::lock_guard lock(mutex_);
    return map_ ? map_ : std::make_shared<const v1::MapSnapshot>();
  }

 private:
  mutable std::mutex mutex_;
  std::shared_ptr<const v1::MapSnapshot> map_;
};

class ServerPublisher : public Publisher {
 public:
  // `on_map` (optional) runs on the recon thread after each map change, e.g. to persist it.
  using MapListener = std::function<void(const v1::MapSnapshot& map, bool final)>;
  ServerPublisher(server::Server* server, MapBoard* board, MapListener on_map = nullptr)
      : server_(server), board_(board), on_map_(std::move(on_map)) {}
  void Pose(v1::FramePose pose) override {
    if (!muted_) server_->PublishPose(std::move(pose));
  }
  void Tracks(v1::TrackBatch tracks) override {
    if (!muted_) server_->PublishTracks(std::move(tracks));
  }
  void Stats(v1::Stats stats) override {
    if (!muted_) server_->PublishStats(std::move(stats));
  }
  void Event(v1::Event event) override {
    if (!muted_) server_->PublishEvent(std::move(event));
  }
  void Map(v1::MapDelta delta, std::shared_ptr<const v1::MapSnapshot> snapshot, bool final) override {
    if (muted_) return;
    board_->Set(snapshot);  // before the delta: a subscriber asking for a snapshot gets this version
    server_->PublishMapDelta(std::move(delta));
    if (on_map_) on_map_(*snapshot, final);
  }
  bool WantsPreview() const override { return !muted_ && server_->WantsPreviews(); }
  void Preview(v1::Preview preview) override {
    if (!muted_) server_->PublishPreview(std::move(preview));
  }
  // From now on nothing reaches the server, the board or the listener: a session being dropped
  // (reset) while its pipeline winds down must not overwrite the next session's map.
  void Mute() { muted_ = true; }

 private:
  server::Server* server_;
  MapBoard* board_;
  MapListener on_map_;
  std::atomic<bool> muted_{false};
};

}  // namespace parasight::pipeline
