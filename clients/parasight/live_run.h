#pragma once
// The daemon's pipeline (capture -> tracking + live pose -> mapper) run in-process, its results
// collected: what `parasight reconstruct SOURCE` and `parasight demo` are built on, so that the
// command line and parasightd compute exactly the same thing.

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "parasight.pb.h"
#include "parasight/common/status.h"
#include "parasight/pipeline/pipeline.h"

namespace parasight::cli {

struct LiveRunResult {
  std::vector<v1::FramePose> poses;           // the live pose of every tracked frame
  std::vector<v1::TrackBatch> tracks;         // every frame's tracks (when collect_tracks)
  std::vector<v1::BlockSummary> blocks;
  std::shared_ptr<const v1::MapSnapshot> map;  // the final map (empty when none was made)
  std::vector<std::string> warnings;
  pipeline::PipelineStats stats;
  capture::SourceInfo source;
  double seconds = 0;             // from the start to the final map
  double seconds_to_last_pose = 0;  // from the start to the live pose of the last frame
  std::string viewer_url;           // where the viewer was served (empty: none)
};

struct LiveRunOptions {
  pipeline::PipelineOptions pipeline;
  std::string label = "reconstruct";  // progress line
  bool print_blocks = true;           // a line per solved block on stderr
  bool collect_tracks = false;
  // When set (e.g. "http:127.0.0.1:7301"), everything the pipeline publishes is also served there,
  // as parasightd serves it: the browser viewer and its WebSocket (server/web_gateway.h).
  std::string viewer_listen;
  // With a viewer: once the run is over, keep serving the final map while a browser is connected
  // (until it disconnects or SIGINT/SIGTERM), so that whoever is watching can look around.
  bool linger_while_watched = true;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

// kInvalidArgument for a bad URI, other errors when the source cannot start.
Expected<LiveRunResult> RunLive(const std::string& uri, const LiveRunOptions& options);

}  // namespace parasight::cli
