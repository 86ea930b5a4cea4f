// parasight reconstruct --tracks TRACKS [--calib FILE] --out DIR: windowed factorization, pasting and
// Ceres refinement from tracks, written as TUM poses, PLY points, COLMAP text and a JSON report.

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "commands.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/reconstruction/windowed.h"

namespace parasight::cli {
namespace {

Expected<std::string> ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot read " + path);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::string Json(double v) {
  if (!std::isfinite(v)) return "null";
  char b[64];
  std::snprintf(b, sizeof(b), "%.9g", v);
  return b;
}

}  // namespace

Runner RegisterReconstruct(CLI::App& app) {
  struct Args {
    std::string tracks, calib, out;
    int width = 0, height = 0;
    reconstruction::WindowedOptions options;
  };
  auto args = std::make_shared<Args>();
  CLI::App* sub = app.add_subcommand(
      "reconstruct",
      "Recover camera motion and scene shape from tracks: overlapping windows factorized by\n"
      "confidence-weighted paraperspective factorization, pasted together, refined with Ceres.\n"
      "Writes DIR/poses.tum (time tx ty tz qx qy qz qw, camera-to-world; time = frame index),\n"
      "DIR/points.ply, DIR/colmap/{cameras,images,points3D}.txt and DIR/report.json.\n"
      "Without --calib the focal length is searched for and refined (webcams are uncalibrated).\n"
      "(Reading a SOURCE through the tracker is not in this build yet: give --tracks.)");
  sub->add_option("--tracks", args->tracks, "tracks in the layout of ../shared/data/dinosaur/tracks.txt (parasight track writes it)")
      ->required()
      ->check(CLI::ExistingFile);
  sub->add_option("--calib", args->calib, "OpenCV camera-calibration YAML (parasight synth writes one)")->check(CLI::ExistingFile);
  sub->add_option("--width", args->width, "image width in pixels (default: from the tracks header or the largest x)");
  sub->add_option("--height", args->height, "image height in pixels");
  sub->add_option("--out,-o", args->out, "output folder (created)")->required();
  sub->add_option("--window", args->options.window, "frames per factorization block")->check(CLI::Range(4, 1000))->capture_default_str();
  sub->add_option("--overlap", args->options.overlap, "frames shared by neighbouring blocks")->check(CLI::Range(1, 999))->capture_default_str();
  sub->add_option("--threads", args->options.refiner.threads, "Ceres threads")->check(CLI::Range(1, 64))->capture_default_str();
  return [args] {
    const auto start = std::chrono::steady_clock::now();
    Expected<std::string> text = ReadFile(args->tracks);
    if (!text.ok()) {
      std::fprintf(stderr, "parasight reconstruct: %s\n", text.status().message().c_str());
      return kExitFailure;
    }
    Expected<io::TrackTable> table = io::ParseTracks(*text);
    if (!table.ok()) {
      std::fprintf(stderr, "parasight reconstruct: %s: %s\n", args->tracks.c_str(), table.status().message().c_str());
      return kExitUsage;
    }
    if (args->options.overlap >= args->options.window) {
      std::fprintf(stderr, "parasight reconstruct: --overlap must be smaller than --window\n");
      return kExitUsage;
    }
    Intrinsics intrinsics;
    if (!args->calib.empty()) {
      Expected<std::string> yaml = ReadFile(args->calib);
      Expected<Intrinsics> parsed = yaml.ok() ? io::ParseOpenCvCalibration(*yaml) : Expected<Intrinsics>(yaml.status());
      if (!parsed.ok()) {
        std::fprintf(stderr, "parasight reconstruct: %s: %s\n", args->calib.c_str(), parsed.status().message().c_str());
        return kExitUsage;
      }
      intrinsics = *parsed;
    } else {
      int width = args->width, height = args->height;
      // "... in 720x576 pixels" in the header comment, as parasight track and the dinosaur write it.
      const auto in = text->find(" in ");
      if ((width == 0 || height == 0) && in != std::string::npos && in < text->find('\n')) {
        std::sscanf(text->c_str() + in, " in %dx%d", &width, &height);
      }
      if (width <= 0 || height <= 0) {
        width = static_cast<int>(std::ceil(table->u.maxCoeff())) + 1;
        height = static_cast<int>(std::ceil(table->v.maxCoeff())) + 1;
      }
      intrinsics = Intrinsics::FromFieldOfView(width, height, 60);
      args->options.search_focal = true;
    }
    reconstruction::MeasurementBlock block;
    block.u = table->u;
    block.v = table->v;
    block.confidence = table->seen;
    std::fprintf(stderr, "parasight reconstruct: %ld frames, %ld tracks, %.1f%% filled\n", static_cast<long>(block.frames()),
                 static_cast<long>(block.points()), 100 * block.FillFraction());
    reconstruction::WindowedSummary summary;
    Expected<reconstruction::Reconstruction> r = reconstruction::ReconstructWindows(block, intrinsics, args->options, &summary);
    for (const reconstruction::BlockReport& b : summary.blocks) {
      std::fprintf(stderr, "  block frames %d-%d: %d points, %s (%.2f px)%s%s\n", b.first_frame, b.last_frame, b.points,
                   b.accepted ? "pasted" : "not used", b.rms_px, b.message.empty() ? "" : ": ", b.message.c_str());
    }
    if (!r.ok()) {
      std::fprintf(stderr, "parasight reconstruct: %s\n", r.status().ToString().c_str());
      return kExitFailure;
    }
    namespace fs = std::filesystem;
    if (Status s = io::EnsureDirectory(args->out + "/colmap"); !s.ok()) {
      std::fprintf(stderr, "parasight reconstruct: %s\n", s.ToString().c_str());
      return kExitFailure;
    }
    std::vector<io::StampedPose> poses;
    std::vector<io::ColmapImage> images;
    const int frames = block.frames();
    std::vector<int> image_of_frame(static_cast<std::size_t>(frames), -1);
    for (int f = 0; f < frames; ++f) {
      if (!r->cam_from_world[static_cast<std::size_t>(f)]) continue;
      poses.push_back({static_cast<double>(f), *r->cam_from_world[static_cast<std::size_t>(f)]});
      image_of_frame[static_cast<std::size_t>(f)] = static_cast<int>(images.size());
      images.push_back({"frame" + std::to_string(f), *r->cam_from_world[static_cast<std::size_t>(f)], {}, {}});
    }
    std::vector<io::ColouredPoint> cloud;
    std::vector<io::ColmapPoint> colmap_points;
    std::vector<double> error_sum(r->points.size(), 0.0);
    std::vector<int> error_count(r->points.size(), 0);
    for (int p = 0; p < block.points(); ++p) {
      if (!r->points[static_cast<std::size_t>(p)]) continue;
      for (int f = 0; f < frames; ++f) {
        const int image = image_of_frame[static_cast<std::size_t>(f)];
        if (image < 0 || block.confidence(f, p) <= 0) continue;
        const Pose& pose = *r->cam_from_world[static_cast<std::size_t>(f)];
        const Eigen::Vector3d c = pose.rotation() * *r->points[static_cast<std::size_t>(p)] + pose.translation();
        if (c.z() <= 0) continue;
        const Eigen::Vector2d pixel(block.u(f, p), block.v(f, p));
        error_sum[static_cast<std::size_t>(p)] += (r->intrinsics.Project(c) - pixel).norm();
        ++error_count[static_cast<std::size_t>(p)];
        images[static_cast<std::size_t>(image)].keypoints.push_back(pixel);
        images[static_cast<std::size_t>(image)].point_ids.push_back(p + 1);
      }
    }
    for (int p = 0; p < block.points(); ++p) {
      if (!r->points[static_cast<std::size_t>(p)] || error_count[static_cast<std::size_t>(p)] < 2) continue;
      cloud.push_back({*r->points[static_cast<std::size_t>(p)], 200, 200, 200});
      colmap_points.push_back({p + 1, *r->points[static_cast<std::size_t>(p)],
                               error_sum[static_cast<std::size_t>(p)] / error_count[static_cast<std::size_t>(p)], 200, 200, 200});
    }
    // Keypoints of points not written must not refer to them.
    std::vector<bool> written(static_cast<std::size_t>(block.points()) + 1, false);
    for (const io::ColmapPoint& p : colmap_points) written[static_cast<std::size_t>(p.id)] = true;
    for (io::ColmapImage& image : images) {
      for (std::int64_t& id : image.point_ids) {
        if (id >= 0 && !written[static_cast<std::size_t>(id)]) id = -1;
      }
    }
    const io::ColmapModel colmap = io::FormatColmapText(r->intrinsics, images, colmap_points);
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    std::ostringstream report;
    report << "{\n  \"frames\": " << frames << ",\n  \"frames_posed\": " << summary.frames_posed
           << ",\n  \"points\": " << colmap_points.size() << ",\n  \"rms_reprojection_px\": " << Json(summary.refinement.final_rms_px)
           << ",\n  \"observations\": " << summary.refinement.observations << ",\n  \"observations_dropped\": "
           << summary.refinement.dropped << ",\n  \"intrinsics\": {\"width\": " << r->intrinsics.width
           << ", \"height\": " << r->intrinsics.height << ", \"fx\": " << Json(r->intrinsics.fx) << ", \"fy\": "
           << Json(r->intrinsics.fy) << ", \"cx\": " << Json(r->intrinsics.cx) << ", \"cy\": " << Json(r->intrinsics.cy)
           << ", \"calibrated\": " << (args->calib.empty() ? "false" : "true") << ", \"start_focal\": " << Json(summary.start_focal)
           << "},\n  \"blocks\": " << summary.blocks.size() << ",\n  \"blocks_pasted\": "
           << std::count_if(summary.blocks.begin(), summary.blocks.end(), [](const auto& b) { return b.accepted; })
           << ",\n  \"seconds\": {\"factorize\": " << Json(summary.factorize_seconds) << ", \"paste\": "
           << Json(summary.paste_seconds) << ", \"refine\": " << Json(summary.refine_seconds) << ", \"total\": " << Json(seconds)
           << "}\n}\n";
    for (const auto& [name, content] : std::vector<std::pair<std::string, std::string>>{
             {"poses.tum", io::FormatTum(poses)},
             {"points.ply", io::FormatPly(cloud)},
             {"colmap/cameras.txt", colmap.cameras},
             {"colmap/images.txt", colmap.images},
             {"colmap/points3D.txt", colmap.points},
             {"report.json", report.str()}}) {
      if (Status s = io::WriteFileAtomically(args->out + "/" + name, content); !s.ok()) {
        std::fprintf(stderr, "parasight reconstruct: %s\n", s.ToString().c_str());
        return kExitFailure;
      }
    }
    std::printf("posed %d/%d frames, %zu points, reprojection RMS %.3f px, focal %.1f px, %.2f s -> %s\n", summary.frames_posed,
                frames, colmap_points.size(), summary.refinement.final_rms_px, r->intrinsics.fx, seconds, args->out.c_str());
    return kExitOk;
  };
}

}  // namespace parasight::cli
