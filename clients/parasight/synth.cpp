// parasight synth SCENE --frames N --out DIR: the synthetic camera written out as files.

#include <cstdio>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "commands.h"
#include "parasight/capture/synthetic_source.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "progress.h"

namespace parasight::cli {
namespace {

struct SynthArgs {
  std::string scene;
  std::string out;
  long long frames = 300;
  long long seed = 0;
  double noise = 0.0;
  int width = 640, height = 480;
  double fps = 30.0, fov = 62.0;
  std::optional<double> k1, k2, kappa;
  double flicker = 0.0, blur = 0.0, shake = 1.0;
  int supersample = 2;
  int points = 20000;
  bool depth = false;
  std::string blackout, whip, hold, exposure;  // START:N[:VALUE] stretches, passed on to the URI
};

std::string BuildUri(const SynthArgs& a) {
  std::ostringstream uri;
  uri.precision(17);
  uri << "synthetic:" << a.scene << "?frames=" << a.frames << "&seed=" << a.seed << "&noise=" << a.noise
      << "&width=" << a.width << "&height=" << a.height << "&fps=" << a.fps << "&fov=" << a.fov
      << "&flicker=" << a.flicker << "&blur=" << a.blur << "&shake=" << a.shake
      << "&supersample=" << a.supersample;
  if (a.k1) uri << "&k1=" << *a.k1;
  if (a.k2) uri << "&k2=" << *a.k2;
  if (a.kappa) uri << "&kappa=" << *a.kappa;
  if (!a.blackout.empty()) uri << "&blackout=" << a.blackout;
  if (!a.whip.empty()) uri << "&whip=" << a.whip;
  if (!a.hold.empty()) uri << "&hold=" << a.hold;
  if (!a.exposure.empty()) uri << "&exposure=" << a.exposure;
  return uri.str();
}

int RunSynth(const SynthArgs& args) {
  const std::string uri_text = BuildUri(args);
  Expected<capture::SourceUri> uri = capture::SourceUri::Parse(uri_text);
  Expected<capture::SyntheticSourceOptions> options =
      uri.ok() ? capture::SyntheticSourceOptions::FromUri(*uri) : Expected<capture::SyntheticSourceOptions>(uri.status());
  if (!options.ok()) {
    std::fprintf(stderr, "parasight synth: %s\n", options.status().ToString().c_str());
    return kExitUsage;
  }
  if (options->frames == 0) {
    std::fprintf(stderr, "parasight synth: --frames must be at least 1\n");
    return kExitUsage;
  }
  for (const std::string& dir : {args.out, args.out + "/depth"}) {
    if (dir != args.out && !args.depth) continue;
    if (Status s = io::EnsureDirectory(dir); !s.ok()) {
      std::fprintf(stderr, "parasight synth: %s\n", s.ToString().c_str());
      return kExitFailure;
    }
  }
  capture::SyntheticSource source(*options, uri_text);
  (void)source.Start();
  std::vector<io::StampedPose> poses;
  Progress progress("synth " + args.scene, options->frames);
  std::int64_t written = 0;
  while (true) {
    Expected<capture::Frame> frame = source.Next(std::chrono::milliseconds(1000));
    if (!frame.ok()) {
      if (frame.status().code() == StatusCode::kEndOfStream) break;
      std::fprintf(stderr, "parasight synth: %s\n", frame.status().ToString().c_str());
      return kExitFailure;
    }
    char name[32];
    std::snprintf(name, sizeof name, "%06llu", static_cast<unsigned long long>(frame->id.value()));
    const std::string png = args.out + "/" + name + ".png";
    if (!cv::imwrite(png, frame->grey)) {
      std::fprintf(stderr, "parasight synth: cannot write %s\n", png.c_str());
      return kExitFailure;
    }
    if (args.depth) {
      const std::string tiff = args.out + "/depth/" + name + ".tiff";
      if (!cv::imwrite(tiff, frame->ground_truth->depth)) {
        std::fprintf(stderr, "parasight synth: cannot write %s\n", tiff.c_str());
        return kExitFailure;
      }
    }
    poses.push_back({frame->device_time.seconds(), frame->ground_truth->cam_from_world});
    progress.Update(++written);
  }
  progress.Finish(written);

  const auto& camera = source.camera();
  std::vector<io::ColouredPoint> cloud;
  for (const auto& p : camera.scene()->SampleSurface(args.points, camera.options().seed)) {
    cloud.push_back({p.position, p.grey, p.grey, p.grey});
  }
  const std::pair<std::string, std::string> files[] = {
      {"groundtruth.tum", io::FormatTum(poses)},
      {"intrinsics.yaml", io::FormatOpenCvCalibration(camera.intrinsics())},
      {"points.ply", io::FormatPly(cloud)},
      {"source.txt", uri_text + "\n"},
  };
  for (const auto& [file, content] : files) {
    if (Status s = io::WriteFileAtomically(args.out + "/" + file, content); !s.ok()) {
      std::fprintf(stderr, "parasight synth: %s\n", s.ToString().c_str());
      return kExitFailure;
    }
  }
  std::printf("wrote %lld frames of synthetic:%s (%dx%d) to %s: PNG frames, groundtruth.tum, "
              "intrinsics.yaml, points.ply (%zu points)%s\n",
              static_cast<long long>(written), args.scene.c_str(), args.width, args.height,
              args.out.c_str(), cloud.size(), args.depth ? ", depth/*.tiff" : "");
  return kExitOk;
}

}  // namespace

Runner RegisterSynth(CLI::App& app) {
  auto args = std::make_shared<SynthArgs>();
  CLI::App* sub = app.add_subcommand(
      "synth",
      "Render the synthetic camera to files: DIR/NNNNNN.png, groundtruth.tum (time tx ty tz qx qy qz qw,\n"
      "camera-to-world), intrinsics.yaml (OpenCV calibration layout), points.ply (scene surface\n"
      "samples) and source.txt (the equivalent source URI).");
  sub->add_option("scene", args->scene,
                  "room, object, terrain, board (a calibration chessboard on a desk), marker (an ArUco marker, "
                  "DICT_4X4_50 id 7 of 100 mm, on the desk) or charuco (a ChArUco board, charuco:10x7:25:18:4x4_50, on the desk)")
      ->required()
      ->check(CLI::IsMember({"room", "object", "terrain", "board", "marker", "charuco"}));
  sub->add_option("--out", args->out, "output directory (created if missing)")->required();
  sub->add_option("--frames", args->frames, "number of frames")->capture_default_str()->check(CLI::Range(1LL, 10000000LL));
  sub->add_option("--seed", args->seed, "scene, path, shake and noise seed")->capture_default_str()->check(CLI::NonNegativeNumber);
  sub->add_option("--noise", args->noise, "Gaussian pixel noise sigma, grey levels")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 100.0));
  sub->add_option("--width", args->width, "image width")->capture_default_str()->check(CLI::Range(16, 8192));
  sub->add_option("--height", args->height, "image height")
      ->capture_default_str()
      ->check(CLI::Range(16, 8192));
  sub->add_option("--fps", args->fps, "frame rate (sets the motion per frame)")
      ->capture_default_str()
      ->check(CLI::Range(0.001, 1000.0));
  sub->add_option("--fov", args->fov, "horizontal field of view, degrees")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 170.0));
  sub->add_option("--k1", args->k1, "Brown radial distortion k1 (normalized coordinates)");
  sub->add_option("--k2", args->k2, "Brown radial distortion k2");
  sub->add_option("--kappa", args->kappa, "Poelman '3D' radial distortion kappa (x_d = x_u / (1 + kappa r_u^2))");
  sub->add_option("--flicker", args->flicker, "relative brightness variation, below 1, e.g. 0.1")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 0.999));
  sub->add_option("--blur", args->blur, "motion blur: exposure as a fraction of the frame interval")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  sub->add_option("--shake", args->shake, "handheld shake multiplier (0 = smooth path)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 100.0));
  sub->add_option("--supersample", args->supersample, "anti-aliasing samples per pixel per axis")
      ->capture_default_str()
      ->check(CLI::Range(1, 4));
  sub->add_option("--points", args->points, "surface points written to points.ply")->capture_default_str()->check(CLI::NonNegativeNumber);
  sub->add_option("--blackout", args->blackout, "START:N: N black frames from frame START (a covered lens)");
  sub->add_option("--whip", args->whip, "START:N[:DEG]: a swing of DEG (90) degrees sideways and back within N frames");
  sub->add_option("--hold", args->hold, "START:N: the camera centre stays put for N frames while it keeps turning");
  sub->add_option("--exposure", args->exposure, "START:N[:GAIN]: the brightness gain ramps from 1 to GAIN (0.5) over N frames");
  sub->add_flag("--depth", args->depth, "also write depth maps (metres along the optical axis) as depth/NNNNNN.tiff");
  return [args] { return RunSynth(*args); };
}

}  // namespace parasight::cli
