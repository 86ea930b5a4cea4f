// parasight render-path: renders a map as a virtual camera on a keyframed path sees it (KKH
// section 7; the viewer exports such paths): one PNG per frame, the points splatted nearest last,
// coloured by their colour where the map has one and by depth otherwise, and the path's poses.tum.

#include <google/protobuf/util/json_util.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "commands.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/io/map_files.h"
#include "parasight/pipeline/pipeline.h"
#include "progress.h"

namespace parasight::cli {
namespace {

struct RenderPathArgs {
  std::string path, session, out, video;
  int point_size = 2;
  int every = 1;
};

Expected<v1::CameraPath> ReadPath(const std::string& file) {
  std::ifstream in(file);
  if (!in) return InvalidArgument("cannot read " + file);
  std::stringstream text;
  text << in.rdbuf();
  v1::CameraPath path;
  google::protobuf::util::JsonParseOptions options;
  options.ignore_unknown_fields = false;
  const auto status = google::protobuf::util::JsonStringToMessage(text.str(), &path, options);
  if (!status.ok()) return InvalidArgument(file + ": not a camera path: " + std::string(status.message()));
  if (path.intrinsics().width() == 0 || path.intrinsics().height() == 0) return InvalidArgument(file + ": the path's intrinsics need a width and height");
  return path;
}

Pose PoseOf(const v1::Pose& m) {
  return Pose(Eigen::Quaterniond(m.rotation().w(), m.rotation().x(), m.rotation().y(), m.rotation().z()).normalized(),
              Eigen::Vector3d(m.translation().x(), m.translation().y(), m.translation().z()));
}

int RunRenderPath(const RenderPathArgs& args) {
  Expected<v1::CameraPath> path = ReadPath(args.path);
  if (!path.ok()) {
    std::fprintf(stderr, "parasight render-path: %s\n", path.status().message().c_str());
    return kExitUsage;
  }
  if (path->frames_size() == 0) {
    Expected<v1::CameraPath> built = pipeline::BuildCameraPath(*path);
    if (!built.ok()) {
      std::fprintf(stderr, "parasight render-path: %s\n", built.status().message().c_str());
      return kExitUsage;
    }
    path = std::move(built);
  }
  Expected<v1::MapSnapshot> map = io::ReadSessionMap(args.session);
  if (!map.ok()) {
    std::fprintf(stderr, "parasight render-path: %s\n", map.status().ToString().c_str());
    return kExitFailure;
  }
  std::error_code error;
  std::filesystem::create_directories(args.out, error);
  if (error) {
    std::fprintf(stderr, "parasight render-path: cannot create %s: %s\n", args.out.c_str(), error.message().c_str());
    return kExitFailure;
  }
  const v1::Intrinsics& k = path->intrinsics();
  const int width = static_cast<int>(k.width()), height = static_cast<int>(k.height());
  // Depth colours span the map's depth range as seen from the first frame.
  std::vector<double> depths;
  const Pose first = PoseOf(path->frames(0).cam_from_world());
  for (const v1::MapPoint& p : map->points()) {
    const double z = (first * Eigen::Vector3d(p.position().x(), p.position().y(), p.position().z())).z();
    if (z > 0) depths.push_back(z);
  }
  std::sort(depths.begin(), depths.end());
  const double near = depths.empty() ? 1 : depths[depths.size() / 20], far = depths.empty() ? 2 : depths[depths.size() * 19 / 20];
  const double fps = path->frames_per_second() > 0 ? path->frames_per_second() : 30;
  std::vector<io::StampedPose> poses;
  cv::VideoWriter video;
  if (!args.video.empty()) {
    // Motion JPEG in AVI: written by OpenCV's own muxer, so it needs no codec library, and every
    // player and editor reads it.
    const double video_fps = fps / std::max(1, args.every);
    if (!video.open(args.video, cv::CAP_OPENCV_MJPEG, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), video_fps, cv::Size(width, height))) {
      std::fprintf(stderr, "parasight render-path: cannot write the video %s\n", args.video.c_str());
      return kExitFailure;
    }
  }
  Progress progress("render-path", path->frames_size());
  int written = 0;
  for (int i = 0; i < path->frames_size(); i += std::max(1, args.every)) {
    const Pose pose = PoseOf(path->frames(i).cam_from_world());
    const double fx = path->frames(i).fx() > 0 ? path->frames(i).fx() : k.fx();
    const double fy = k.fx() > 0 ? fx * k.fy() / k.fx() : fx;
    struct Splat {
      double z;
      cv::Point at;
      cv::Scalar colour;
    };
    std::vector<Splat> splats;
    for (const v1::MapPoint& p : map->points()) {
      const Eigen::Vector3d c = pose * Eigen::Vector3d(p.position().x(), p.position().y(), p.position().z());
      if (!(c.z() > 1e-6)) continue;
      const double u = k.cx() + fx * c.x() / c.z(), v = k.cy() + fy * c.y() / c.z();
      if (u < -10 || v < -10 || u > width + 10 || v > height + 10) continue;
      cv::Scalar colour;
      if (p.colour_rgb() != 0) {
        colour = cv::Scalar(p.colour_rgb() & 255, (p.colour_rgb() >> 8) & 255, (p.colour_rgb() >> 16) & 255);
      } else {
        const double t = std::clamp((c.z() - near) / std::max(far - near, 1e-9), 0.0, 1.0);
        colour = cv::Scalar(255 * t, 200 * (1 - std::abs(2 * t - 1)) + 55, 255 * (1 - t));  // near warm, far cool (BGR)
      }
      splats.push_back({c.z(), cv::Point(static_cast<int>(std::lround(u)), static_cast<int>(std::lround(v))), colour});
    }
    std::sort(splats.begin(), splats.end(), [](const Splat& a, const Splat& b) { return a.z > b.z; });  // far first
    cv::Mat image(height, width, CV_8UC3, cv::Scalar(24, 20, 16));
    for (const Splat& s : splats) cv::circle(image, s.at, args.point_size, s.colour, cv::FILLED, cv::LINE_AA);
    char name[64];
    std::snprintf(name, sizeof name, "frame_%06d.png", i);
    if (!cv::imwrite((std::filesystem::path(args.out) / name).string(), image)) {
      std::fprintf(stderr, "parasight render-path: cannot write %s in %s\n", name, args.out.c_str());
      return kExitFailure;
    }
    if (video.isOpened()) video.write(image);
    poses.push_back({i / fps, pose});
    ++written;
    progress.Update(i + 1, "");
  }
  progress.Finish(path->frames_size(), "done");
  video.release();
  if (Status s = io::WriteFileAtomically((std::filesystem::path(args.out) / "poses.tum").string(), io::FormatTum(poses)); !s.ok()) {
    std::fprintf(stderr, "parasight render-path: %s\n", s.ToString().c_str());
    return kExitFailure;
  }
  std::fprintf(stderr, "parasight render-path: %d frames of %d map points -> %s (control points off their curves by at most %.2f px)\n",
               written, map->points_size(), args.out.c_str(), path->max_trace_error_px());
  return kExitOk;
}

}  // namespace

Runner RegisterRenderPath(CLI::App& app) {
  auto args = std::make_shared<RenderPathArgs>();
  CLI::App* sub = app.add_subcommand(
      "render-path",
      "Render a map as a virtual camera on a keyframed path sees it: frame_NNNNNN.png for every frame\n"
      "(and, with --video, a Motion-JPEG AVI of them) and the path's poses.tum (camera-to-world). The path is a JSON file as the viewer exports it\n"
      "(parasight.v1.CameraPath: intrinsics, keyframes, control points; frames are built from the\n"
      "keyframes when it has none: Kyung, Kim & Hong's blended through-the-lens control, docs/viewer.md).");
  sub->add_option("--path", args->path, "the camera path (JSON)")->required()->check(CLI::ExistingFile);
  sub->add_option("--session", args->session, "a session directory (its map.pb), as parasightd writes them")
      ->required()
      ->check(CLI::ExistingDirectory);
  sub->add_option("--out,-o", args->out, "folder for the images and poses.tum")->required();
  sub->add_option("--point-size", args->point_size, "radius of each point in pixels")->capture_default_str()->check(CLI::Range(1, 20));
  sub->add_option("--every", args->every, "render every n-th frame")->capture_default_str()->check(CLI::Range(1, 1000));
  sub->add_option("--video", args->video,
                  "also write the frames as a Motion-JPEG AVI at the path's frame rate (divided by --every)");
  return [args] { return RunRenderPath(*args); };
}

}  // namespace parasight::cli
