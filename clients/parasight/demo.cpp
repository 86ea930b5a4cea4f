// parasight demo: the README's main job. Runs parasightd's pipeline in-process on a source (the
// synthetic camera, paced at 30 fps, by default): tracking, the live pose, the streaming mapper.
// Shows progress and each solved block, ends with a summary; --out writes the final map.

#include <cstdio>
#include <string>

#include "commands.h"
#include "live_run.h"
#include "parasight/io/map_files.h"

namespace parasight::cli {
namespace {

struct DemoArgs {
  std::string source = "synthetic:object?frames=300&noise=0.5&rate=realtime";
  std::string out;
  std::string viewer = "http:127.0.0.1:7301";
  bool no_viewer = false;
};

int RunDemo(const DemoArgs& args) {
  LiveRunOptions options;
  options.label = "demo";
  if (!args.no_viewer) options.viewer_listen = args.viewer;
  Expected<LiveRunResult> run = RunLive(args.source, options);
  if (!run.ok()) {
    std::fprintf(stderr, "parasight demo: %s\n", run.status().ToString().c_str());
    return run.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
  }
  const capture::SourceInfo& info = run->source;
  std::uint64_t tracking = 0;
  for (const v1::FramePose& p : run->poses) tracking += p.status() == v1::POSE_TRACKING;
  std::fprintf(stderr,
               "parasight demo: %s, %dx%d: %llu frames in %.1f s; map of %d cameras and %d points from %zu blocks; "
               "live pose tracking in %llu frames\n",
               info.name.c_str(), info.width, info.height, static_cast<unsigned long long>(run->stats.frames_tracked),
               run->seconds, run->map->cameras_size(), run->map->points_size(), run->blocks.size(),
               static_cast<unsigned long long>(tracking));
  for (const std::string& w : run->warnings) std::fprintf(stderr, "parasight demo: %s\n", w.c_str());
  if (!args.out.empty() && run->map->cameras_size() > 0) {
    std::vector<io::NamedFile> files;
    for (v1::ExportFormat format : {v1::EXPORT_PLY, v1::EXPORT_TUM, v1::EXPORT_COLMAP_TEXT}) {
      Expected<std::vector<io::NamedFile>> made = io::MapFiles(*run->map, format);
      if (made.ok()) files.insert(files.end(), made->begin(), made->end());
    }
    if (Status s = io::WriteNamedFiles(args.out, files); !s.ok()) {
      std::fprintf(stderr, "parasight demo: %s\n", s.ToString().c_str());
      return kExitFailure;
    }
    std::fprintf(stderr, "parasight demo: map written to %s\n", args.out.c_str());
  }
  return kExitOk;
}

}  // namespace

Runner RegisterDemo(CLI::App& app) {
  auto args = std::make_shared<DemoArgs>();
  CLI::App* sub = app.add_subcommand(
      "demo",
      "Run parasightd's pipeline live on a source and show it working: frames per second, each\n"
      "solved block, the map's growth and the live pose. Default: the synthetic camera circling a\n"
      "building, paced at 30 fps (give a URI's frames=N to change the length).");
  sub->add_option("--source", args->source, "source URI")->capture_default_str();
  sub->add_option("--out,-o", args->out, "write the final map here (points.ply, poses.tum, colmap/)");
  sub->add_option("--viewer", args->viewer,
                  "serve the browser viewer here while the demo runs (http:HOST:PORT; loopback needs no token; a port in "
                  "use falls back to a free one). With a browser still connected at the end, the demo waits until it is "
                  "closed (or Ctrl-C)")
      ->capture_default_str();
  sub->add_flag("--no-viewer", args->no_viewer, "do not serve the viewer");
  return [args] { return RunDemo(*args); };
}

}  // namespace parasight::cli
