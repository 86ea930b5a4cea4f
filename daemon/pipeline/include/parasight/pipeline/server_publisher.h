#pragma once
// The pipeline's results handed to the server (whose Publish* calls never block).

#include "parasight/pipeline/pipeline.h"
#include "parasight/server/server.h"

namespace parasight::pipeline {

class ServerPublisher final : public Publisher {
 public:
  explicit ServerPublisher(server::Server* server) : server_(server) {}
  void Pose(v1::FramePose pose) override { server_->PublishPose(std::move(pose)); }
  void Tracks(v1::TrackBatch tracks) override { server_->PublishTracks(std::move(tracks)); }
  void Stats(v1::Stats stats) override { server_->PublishStats(std::move(stats)); }
  void Event(v1::Event event) override { server_->PublishEvent(std::move(event)); }

 private:
  server::Server* server_;
};

}  // namespace parasight::pipeline
