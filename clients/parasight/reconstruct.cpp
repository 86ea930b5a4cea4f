// parasight reconstruct (SOURCE | --tracks TRACKS) [--calib FILE] --out DIR: windowed factorization,
// pasting and Ceres refinement, written as TUM poses, PLY points, COLMAP text and a JSON report.
// From a SOURCE it runs parasightd's own pipeline (tracker, live pose, streaming mapper) in-process
// and, on the synthetic camera, scores the result against the ground truth.

#include <algorithm>
#include <numeric>
#include <chrono>
#include <unordered_map>
#include <map>
#include <limits>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "commands.h"
#include "live_run.h"
#include "scale_from.h"
#include "parasight/capture/source_uri.h"
#include "parasight/capture/synthetic_source.h"
#include "parasight/io/map_files.h"
#include "parasight/reconstruction/resection.h"
#include "parasight/reconstruction/similarity.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/reconstruction/windowed.h"

namespace parasight::cli {
namespace {

std::string Json(double v) {
  if (!std::isfinite(v)) return "null";
  char b[64];
  std::snprintf(b, sizeof(b), "%.9g", v);
  return b;
}

// The frames the source skipped because they could not be decoded, as a JSON list.
std::string UndecodableJson(const std::vector<capture::SkippedFrame>& skipped) {
  std::string out = "[";
  for (std::size_t i = 0; i < skipped.size(); ++i) {
    out += (i ? ", " : "") + std::string("{\"frame\": ") + std::to_string(skipped[i].id) + ", \"why\": " + io::JsonString(skipped[i].why) + "}";
  }
  return out + "]";
}

// close_loops: what the appearance search found and what closing the loops did.
// The map's segments (FramePose.segment): each with its frames and points, and where each block
// that started or joined one says so.
std::string SegmentsJson(const v1::MapSnapshot& map, const std::vector<v1::BlockSummary>& blocks) {
  std::ostringstream json;
  json << "{\"count\": ";
  const std::map<std::uint32_t, v1::MapSnapshot> segments = io::SplitBySegment(map);
  json << segments.size() << ", \"segments\": [";
  bool first = true;
  for (const auto& [segment, part] : segments) {
    json << (first ? "" : ", ") << "{\"id\": " << segment << ", \"frames_posed\": " << part.cameras_size()
         << ", \"points\": " << part.points_size() << ", \"first_frame\": " << part.cameras(0).frame_id()
         << ", \"last_frame\": " << part.cameras(part.cameras_size() - 1).frame_id() << "}";
    first = false;
  }
  json << "], \"events\": [";
  first = true;
  for (const v1::BlockSummary& b : blocks) {
    for (const char* what : {"started map segment", "joined map segment"}) {
      const std::size_t at = b.message().find(what);
      if (at == std::string::npos) continue;
      const std::size_t end = b.message().find(';', at);
      json << (first ? "" : ", ") << "{\"block_last_frame\": " << b.last_frame_id() << ", \"event\": "
           << io::JsonString(b.message().substr(at, end == std::string::npos ? std::string::npos : end - at)) << "}";
      first = false;
    }
  }
  json << "]}";
  return json.str();
}

std::string LoopsJson(const pipeline::PipelineStats& stats) {
  const tracking::LoopFinderSummary& f = stats.loop_search;
  const reconstruction::LoopClosureSummary& c = stats.loop_closure;
  std::ostringstream out;
  out << "{\"keyframes\": " << f.keyframes << ", \"pairs_tested\": " << f.pairs_tested << ", \"pairs_linked\": " << f.pairs_linked
      << ", \"links\": " << f.links << ", \"keyframes_resected\": " << c.keyframes_resected << ", \"corrections\": " << c.corrections
      << ", \"largest_correction_deg\": " << Json(c.largest_correction_deg) << ", \"tracks_joined\": " << c.tracks_joined << "}";
  return out.str();
}

double PercentileOf(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1))];
}

// A trajectory against the truth: camera centres after the similarity that best aligns them with
// the true ones, and rotations relative to the first camera, which no alignment can hide or cause.
struct TrajectoryScore {
  reconstruction::Similarity align;
  std::vector<double> centre_errors, rotation_errors;  // per camera; degrees for rotations
};

std::optional<TrajectoryScore> ScoreTrajectory(const std::vector<Pose>& ours_pose, const std::vector<Pose>& true_pose) {
  std::vector<Eigen::Vector3d> ours, truth;
  for (std::size_t i = 0; i < ours_pose.size(); ++i) {
    ours.push_back(ours_pose[i].Center());
    truth.push_back(true_pose[i].Center());
  }
  if (ours.size() < 3) return std::nullopt;
  Expected<reconstruction::Similarity> align = reconstruction::AlignSimilarity(ours, truth);
  if (!align.ok()) return std::nullopt;
  TrajectoryScore score{*align, {}, {}};
  const Eigen::Matrix3d ours_first = ours_pose.front().rotation().toRotationMatrix();
  const Eigen::Matrix3d true_first = true_pose.front().rotation().toRotationMatrix();
  for (std::size_t i = 0; i < ours.size(); ++i) {
    score.centre_errors.push_back((score.align(ours[i]) - truth[i]).norm());
    const Eigen::Matrix3d ours_relative = ours_pose[i].rotation().toRotationMatrix() * ours_first.transpose();
    const Eigen::Matrix3d true_relative = true_pose[i].rotation().toRotationMatrix() * true_first.transpose();
    score.rotation_errors.push_back(Eigen::AngleAxisd(ours_relative.transpose() * true_relative).angle() * 180.0 / M_PI);
  }
  return score;
}

double Rms(const std::vector<double>& v) {
  double sq = 0;
  for (double e : v) sq += e * e;
  return v.empty() ? 0.0 : std::sqrt(sq / static_cast<double>(v.size()));
}

double Mean(const std::vector<double>& v) {
  return v.empty() ? 0.0 : std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size());
}

// Scores a map of the synthetic camera against its ground truth: its cameras (ScoreTrajectory),
// and its points against the true surface along the ray of a camera that sees them. Lengths
// relative to the scene size: the diagonal of the box holding the true camera centres and the true
// surface points. `live`: the live poses (frame id, cam_from_world) that were tracking, scored the
// same way with their own alignment (they are in the map's world as it was when each was solved,
// which a later block may have moved).
std::string EvaluateSynthetic(const std::string& uri, const v1::MapSnapshot& map,
                              const std::vector<std::pair<std::uint64_t, Pose>>& live) {
  Expected<capture::SourceUri> parsed = capture::SourceUri::Parse(uri);
  if (!parsed.ok() || parsed->scheme() != "synthetic" || map.cameras_size() < 3) return "null";
  Expected<capture::SyntheticSourceOptions> options = capture::SyntheticSourceOptions::FromUri(*parsed);
  if (!options.ok()) return "null";
  const capture::synthetic::SyntheticCamera camera(options->camera);
  std::vector<Pose> ours_pose, true_pose;
  for (const v1::MapCamera& c : map.cameras()) {
    ours_pose.push_back(io::FromMessage(c.cam_from_world()));
    true_pose.push_back(camera.CamFromWorld(static_cast<std::int64_t>(c.frame_id())));
  }
  const std::optional<TrajectoryScore> cameras = ScoreTrajectory(ours_pose, true_pose);
  if (!cameras) return "null";
  const reconstruction::Similarity& align = cameras->align;
  Eigen::AlignedBox3d box;
  for (const Pose& t : true_pose) box.extend(t.Center());
  std::vector<double> point_errors;
  capture::GroundTruth gt;
  gt.intrinsics = camera.intrinsics();
  gt.scene = camera.scene();
  // A point is scored against the true surface along the rays of up to 20 cameras spread over the
  // sequence, keeping the closest hit: some of them see it unoccluded when it is right.
  for (const v1::MapPoint& p : map.points()) {
    const Eigen::Vector3d x = align(Eigen::Vector3d(p.position().x(), p.position().y(), p.position().z()));
    double best = std::numeric_limits<double>::infinity();
    Eigen::Vector3d best_hit;
    for (std::size_t i = 0; i < true_pose.size(); i += std::max<std::size_t>(1, true_pose.size() / 20)) {
      const Eigen::Vector3d in_camera = true_pose[i] * x;
      if (in_camera.z() <= 0) continue;
      const Eigen::Vector2d pixel = gt.intrinsics.Project(in_camera);
      if (pixel.x() < 0 || pixel.y() < 0 || pixel.x() >= gt.intrinsics.width || pixel.y() >= gt.intrinsics.height) continue;
      gt.cam_from_world = true_pose[i];
      const std::optional<Eigen::Vector3d> hit = gt.LiftByRay(pixel);
      if (!hit || (*hit - x).norm() >= best) continue;
      best = (*hit - x).norm();
      best_hit = *hit;
    }
    if (!std::isfinite(best)) continue;
    point_errors.push_back(best);
    box.extend(best_hit);
  }
  const double size = box.diagonal().norm();
  std::vector<Pose> live_ours, live_truth;
  for (const auto& [frame, pose] : live) {
    live_ours.push_back(pose);
    live_truth.push_back(camera.CamFromWorld(static_cast<std::int64_t>(frame)));
  }
  std::string live_json = "null";
  if (const std::optional<TrajectoryScore> l = ScoreTrajectory(live_ours, live_truth)) {
    char lb[256];
    std::snprintf(lb, sizeof lb,
                  "{\"frames\": %zu, \"trajectory_rms_percent\": %.4f, \"trajectory_max_percent\": %.4f, \"rotation_mean_deg\": %.4f}",
                  l->centre_errors.size(), 100 * Rms(l->centre_errors) / size, 100 * PercentileOf(l->centre_errors, 1.0) / size,
                  Mean(l->rotation_errors));
    live_json = lb;
  }
  // Segments that never joined are in worlds of their own: each is also scored on its own (rotations
  // relative to its first camera).
  std::string segments_json = "null";
  if (const auto segments = io::SplitBySegment(map); segments.size() > 1) {
    segments_json = "[";
    for (const auto& [segment, part] : segments) {
      std::vector<Pose> ours, truth;
      for (const v1::MapCamera& c : part.cameras()) {
        ours.push_back(io::FromMessage(c.cam_from_world()));
        truth.push_back(camera.CamFromWorld(static_cast<std::int64_t>(c.frame_id())));
      }
      const std::optional<TrajectoryScore> own = ScoreTrajectory(ours, truth);
      char sb[256];
      std::snprintf(sb, sizeof sb, "%s{\"id\": %u, \"cameras\": %zu, \"trajectory_rms_percent\": %.4f, \"rotation_mean_deg\": %.4f}",
                    segments_json.size() > 1 ? ", " : "", segment, ours.size(), own ? 100 * Rms(own->centre_errors) / size : -1.0,
                    own ? Mean(own->rotation_errors) : -1.0);
      segments_json += sb;
    }
    segments_json += "]";
  }
  char b[1024];
  std::snprintf(b, sizeof b,
                "{\"scene_size\": %.6g, \"cameras\": %zu, \"trajectory_rms\": %.6g, \"trajectory_rms_percent\": %.4f, "
                "\"trajectory_max_percent\": %.4f, \"rotation_mean_deg\": %.4f, \"rotation_max_deg\": %.4f, "
                "\"points_scored\": %zu, \"point_median_percent\": %.4f, \"point_p90_percent\": %.4f, \"focal_truth\": %.6g, "
                "\"map_to_truth_scale\": %.6g, \"live_pose\": %s, \"segments\": %s}",
                size, cameras->centre_errors.size(), Rms(cameras->centre_errors), 100 * Rms(cameras->centre_errors) / size,
                100 * PercentileOf(cameras->centre_errors, 1.0) / size, Mean(cameras->rotation_errors),
                PercentileOf(cameras->rotation_errors, 1.0), point_errors.size(), 100 * PercentileOf(point_errors, 0.5) / size,
                100 * PercentileOf(point_errors, 0.9) / size, camera.intrinsics().fx, align.scale, live_json.c_str(),
                segments_json.c_str());
  return b;
}

// Every tracked frame's live pose as the pipeline published it (what a viewer showed at the time),
// one row per frame: its status, latency and, once it has one, the pose (camera-to-world, as in
// poses.tum). The final map's poses are in poses.tum.
std::string LivePosesCsv(const std::vector<v1::FramePose>& poses) {
  std::string csv = "frame_id,device_time_s,status,latency_ms,inliers,segment,tx,ty,tz,qx,qy,qz,qw\n";
  char line[384];
  for (const v1::FramePose& p : poses) {
    std::snprintf(line, sizeof line, "%llu,%.6f,%s,%.3f,%u,%u", static_cast<unsigned long long>(p.frame_id()),
                  static_cast<double>(p.device_time_ns()) * 1e-9, v1::PoseStatus_Name(p.status()).c_str(), p.latency_ms(), p.inliers(),
                  p.segment());
    csv += line;
    if (p.has_cam_from_world()) {
      const Pose world_from_cam = io::FromMessage(p.cam_from_world()).Inverse();
      const Eigen::Quaterniond& q = world_from_cam.rotation();
      const Eigen::Vector3d& t = world_from_cam.translation();
      std::snprintf(line, sizeof line, ",%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g\n", t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w());
    } else {
      std::snprintf(line, sizeof line, ",,,,,,,\n");
    }
    csv += line;
  }
  return csv;
}

struct SourceArgs {
  std::string source, calib, out, scale_from;
  int window = 0, overlap = 0;
  int keyframe_interval = pipeline::PipelineOptions().keyframe_interval;
  reconstruction::KeyframeSelectorOptions keyframes = pipeline::PipelineOptions().keyframes;
  double min_track_survival = pipeline::PipelineOptions().mapper.min_track_survival;
  int bootstrap_window = pipeline::PipelineOptions().mapper.bootstrap_window;
  int final_iterations = pipeline::PipelineOptions().mapper.final_iterations;
  int block_iterations = pipeline::PipelineOptions().mapper.windows.block_refinement_iterations;
  bool free_running = false;
  int lockstep_lag = pipeline::PipelineOptions().lockstep_lag_keyframes;
  bool no_refind = false;
  bool no_align = false;
  bool no_reobserve = false;
  bool no_loop_closure = false;
  int reobserve_rounds = pipeline::PipelineOptions().reobserve_rounds;
  double reobserve_angle = pipeline::PipelineOptions().reobserve_max_angle_deg;
  int reobserve_gap = pipeline::PipelineOptions().reobserve_min_gap_keyframes;
  double reobserve_residue = pipeline::PipelineOptions().reobserver.max_residue_rms;
  bool no_live_triangulation = false;
  bool refine_intrinsics = false;
  bool scale_calibration = false;
  reconstruction::BlockModel block_model = pipeline::PipelineOptions().mapper.windows.block_model;
};

int ReconstructSource(const SourceArgs& args) {
  LiveRunOptions options;
  options.label = "reconstruct";
  if (!args.calib.empty()) {
    Expected<Intrinsics> parsed = io::ReadOpenCvCalibration(args.calib);
    if (!parsed.ok()) {
      std::fprintf(stderr, "parasight reconstruct: %s: %s\n", args.calib.c_str(), parsed.status().message().c_str());
      return kExitUsage;
    }
    options.pipeline.intrinsics = *parsed;
  }
  options.pipeline.refine_given_intrinsics = args.refine_intrinsics;
  options.pipeline.scale_calibration = args.scale_calibration;
  options.pipeline.keyframe_interval = args.keyframe_interval;
  options.pipeline.keyframes = args.keyframes;
  options.pipeline.lockstep_replay = !args.free_running;
  options.pipeline.lockstep_lag_keyframes = args.lockstep_lag;
  options.pipeline.mapper.min_track_survival = args.min_track_survival;
  options.pipeline.mapper.bootstrap_window = args.bootstrap_window;
  options.pipeline.mapper.final_iterations = args.final_iterations;
  options.pipeline.refind_map_points = !args.no_refind;
  options.pipeline.tracker.align_to_reference = !args.no_align;
  options.pipeline.reobserve_after_replay = !args.no_reobserve;
  options.pipeline.close_loops = !args.no_loop_closure;
  options.pipeline.reobserve_rounds = args.reobserve_rounds;
  options.pipeline.reobserve_max_angle_deg = args.reobserve_angle;
  options.pipeline.reobserve_min_gap_keyframes = args.reobserve_gap;
  options.pipeline.reobserver.max_residue_rms = args.reobserve_residue;
  options.pipeline.live_triangulation = !args.no_live_triangulation;
  options.pipeline.mapper.windows.block_refinement_iterations = args.block_iterations;
  options.pipeline.mapper.windows.block_model = args.block_model;
  if (args.window > 0) options.pipeline.mapper.windows.window = args.window;
  if (args.overlap > 0) options.pipeline.mapper.windows.overlap = args.overlap;
  if (options.pipeline.mapper.windows.overlap >= options.pipeline.mapper.windows.window) {
    std::fprintf(stderr, "parasight reconstruct: --overlap must be smaller than --window\n");
    return kExitUsage;
  }
  if (!args.scale_from.empty()) {
    if (Status s = CheckScaleFrom(args.scale_from, args.source); !s.ok()) {
      std::fprintf(stderr, "parasight reconstruct: %s\n", s.message().c_str());
      return kExitUsage;
    }
  }
  options.collect_tracks = true;
  Expected<LiveRunResult> run = RunLive(args.source, options);
  if (!run.ok()) {
    std::fprintf(stderr, "parasight reconstruct: %s\n", run.status().ToString().c_str());
    return run.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
  }
  for (const std::string& w : run->warnings) std::fprintf(stderr, "parasight reconstruct: %s\n", w.c_str());
  if (run->map->cameras_size() == 0) {
    std::fprintf(stderr, "parasight reconstruct: no map: no block of %s could be factorized and checked\n", args.source.c_str());
    return kExitFailure;
  }
  // The map holds the keyframes; every other frame is resected against the final map from the
  // nearest keyframe's pose, so that poses.tum and the COLMAP images cover the whole sequence.
  const int keyframes = run->map->cameras_size();
  v1::MapSnapshot map = *run->map;
  {
    std::map<std::uint64_t, Pose> keyframe_pose;
    std::map<std::uint64_t, std::uint32_t> keyframe_segment;
    for (const v1::MapCamera& c : run->map->cameras()) {
      keyframe_pose[c.frame_id()] = io::FromMessage(c.cam_from_world());
      keyframe_segment[c.frame_id()] = c.segment();
    }
    // (A segment's frames are resected against its own points only: the others are in other worlds.)
    std::unordered_map<std::uint64_t, std::pair<Eigen::Vector3d, std::uint32_t>> points;
    for (const v1::MapPoint& p : run->map->points()) {
      points[p.point_id()] = {Eigen::Vector3d(p.position().x(), p.position().y(), p.position().z()), p.segment()};
    }
    const v1::Intrinsics intrinsics_message = run->map->cameras(keyframes - 1).intrinsics();
    const Intrinsics intrinsics = io::FromMessage(intrinsics_message);
    std::vector<v1::MapCamera> all(run->map->cameras().begin(), run->map->cameras().end());
    for (const v1::TrackBatch& batch : run->tracks) {
      if (keyframe_pose.count(batch.frame_id()) != 0) continue;
      auto nearest = keyframe_pose.lower_bound(batch.frame_id());
      if (nearest == keyframe_pose.end() || (nearest != keyframe_pose.begin() &&
                                             batch.frame_id() - std::prev(nearest)->first < nearest->first - batch.frame_id())) {
        nearest = std::prev(nearest);
      }
      const std::uint32_t segment = keyframe_segment.at(nearest->first);
      reconstruction::ResectionProblem problem;
      for (const v1::TrackedPoint& t : batch.points()) {
        auto it = points.find(t.feature_id());
        if (it == points.end() || it->second.second != segment) continue;
        problem.points.push_back(it->second.first);
        problem.pixels.emplace_back(t.x(), t.y());
        problem.confidences.push_back(t.confidence());
      }
      Expected<reconstruction::ResectionSummary> posed = reconstruction::Resect(problem, intrinsics, nearest->second);
      if (!posed.ok() || posed->status != reconstruction::ResectionStatus::kTracking) continue;
      v1::MapCamera c;
      c.set_frame_id(batch.frame_id());
      c.set_device_time_ns(batch.device_time_ns());
      *c.mutable_cam_from_world() = pipeline::ToMessage(posed->cam_from_world);
      *c.mutable_intrinsics() = intrinsics_message;
      c.set_segment(segment);
      all.push_back(c);
    }
    std::sort(all.begin(), all.end(), [](const v1::MapCamera& a, const v1::MapCamera& b) { return a.frame_id() < b.frame_id(); });
    map.clear_cameras();
    for (v1::MapCamera& c : all) *map.add_cameras() = std::move(c);
  }
  // Metres, when asked for and the board was seen: every file below is then in metres. A board that
  // cannot fix the scale leaves the map in its own units, written all the same, and fails the run.
  std::string scale_json = "null", scale_error;
  if (!args.scale_from.empty()) {
    std::fprintf(stderr, "parasight reconstruct: fixing the scale from %s\n", args.scale_from.c_str());
    Expected<ScaleFromResult> scaled = ScaleMapFrom(args.scale_from, args.source, &map);
    if (scaled.ok()) {
      char sj[400];
      std::snprintf(sj, sizeof sj,
                    "{\"metres_per_map_unit\": %.9g, \"from\": %s, \"frames\": %d, \"corners\": %d, \"spread_percent\": %.3f, "
                    "\"ray_angle_deg\": %.2f}",
                    scaled->scale.metres_per_unit, io::JsonString(scaled->source).c_str(), scaled->scale.sightings,
                    scaled->scale.corners_used, scaled->scale.spread_percent, scaled->scale.ray_angle_degrees);
      scale_json = sj;
      std::fprintf(stderr, "parasight reconstruct: the map is in metres (%s; %.6g m per map unit, spread %.2f %%)\n",
                   scaled->source.c_str(), scaled->scale.metres_per_unit, scaled->scale.spread_percent);
    } else {
      scale_error = scaled.status().message();
      scale_json = "{\"error\": " + io::JsonString(scale_error) + "}";
    }
  }
  std::vector<io::NamedFile> files;
  for (v1::ExportFormat format : {v1::EXPORT_TUM, v1::EXPORT_PLY, v1::EXPORT_COLMAP_TEXT, v1::EXPORT_MCAP}) {
    Expected<std::vector<io::NamedFile>> made = io::MapFiles(map, format);
    if (made.ok()) {
      files.insert(files.end(), made->begin(), made->end());
    } else {
      std::fprintf(stderr, "parasight reconstruct: %s\n", made.status().ToString().c_str());
    }
  }
  // Live pose figures over the frames after the first map.
  std::vector<double> latency;
  std::uint64_t tracking = 0, lost = 0, initialising = 0, rotation_only = 0;
  std::vector<std::pair<std::uint64_t, Pose>> live_tracking;
  for (const v1::FramePose& p : run->poses) {
    if (p.status() == v1::POSE_TRACKING) live_tracking.emplace_back(p.frame_id(), io::FromMessage(p.cam_from_world()));
    latency.push_back(p.latency_ms());
    tracking += p.status() == v1::POSE_TRACKING;
    lost += p.status() == v1::POSE_LOST;
    rotation_only += p.status() == v1::POSE_ROTATION_ONLY;
    initialising += p.status() == v1::POSE_INITIALISING;
  }
  double weighted_sq = 0, observations = 0;
  for (const v1::MapPoint& p : map.points()) {
    weighted_sq += static_cast<double>(p.observations()) * p.rms_error_px() * p.rms_error_px();
    observations += p.observations();
  }
  const v1::Intrinsics& k = map.cameras(map.cameras_size() - 1).intrinsics();
  const auto pasted = std::count_if(run->blocks.begin(), run->blocks.end(), [](const v1::BlockSummary& b) { return b.accepted(); });
  double solve_ms = 0;
  double factorize_ms = 0, refine_ms = 0;
  for (const v1::BlockSummary& b : run->blocks) {
    solve_ms += b.solve_ms();
    factorize_ms += b.factorize_ms();
    refine_ms += b.refine_ms();
  }
  const double frames = static_cast<double>(run->stats.frames_tracked);
  const std::string keyframe_choice = run->stats.keyframes.Describe(run->stats.keyframe_options);
  std::ostringstream report;
  report << "{\n  \"source\": " << io::JsonString(args.source) << ",\n  \"frames\": " << run->stats.frames_tracked
         << ",\n  \"frames_undecodable\": " << UndecodableJson(run->stats.frames_undecodable)
         << ",\n  \"source_error\": " << (run->stats.last_error.empty() ? std::string("null") : io::JsonString(run->stats.last_error))
         << ",\n  \"frames_posed\": " << map.cameras_size() << ",\n  \"keyframes\": " << keyframes
         << ",\n  \"keyframe_choice\": " << io::JsonString(keyframe_choice)
         << ",\n  \"focal_choice\": " << (run->stats.focal_choice.empty() ? std::string("null") : io::JsonString(run->stats.focal_choice))
         << ",\n  \"points\": " << map.points_size()
         << ",\n  \"unit\": " << (map.unit() == v1::MAP_UNIT_METRES ? "\"metres\"" : "\"map units\"") << ",\n  \"scale\": " << scale_json
         << ",\n  \"rms_reprojection_px\": " << Json(observations > 0 ? std::sqrt(weighted_sq / observations) : 0.0)
         << ",\n  \"intrinsics\": {\"width\": " << k.width() << ", \"height\": " << k.height() << ", \"fx\": " << Json(k.fx())
         << ", \"fy\": " << Json(k.fy()) << ", \"cx\": " << Json(k.cx()) << ", \"cy\": " << Json(k.cy())
         << ", \"calibrated\": " << (args.calib.empty() ? "false" : "true") << "},\n  \"blocks\": " << run->blocks.size()
         << ",\n  \"blocks_pasted\": " << pasted << ",\n  \"reobservations\": " << run->stats.reobservations
         << ",\n  \"loops\": " << LoopsJson(run->stats) << ",\n  \"segments\": " << SegmentsJson(map, run->blocks)
         << ",\n  \"live_pose\": {\"tracking\": " << tracking << ", \"rotation_only\": " << rotation_only << ", \"lost\": " << lost
         << ", \"initialising\": " << initialising << ", \"latency_p50_ms\": " << Json(PercentileOf(latency, 0.5))
         << ", \"latency_p99_ms\": " << Json(PercentileOf(latency, 0.99)) << "},\n  \"frames_per_second\": "
         << Json(frames / run->seconds) << ",\n  \"live_frames_per_second\": "
         << Json(run->seconds_to_last_pose > 0 ? frames / run->seconds_to_last_pose : 0.0)
         << ",\n  \"seconds\": {\"blocks\": " << Json(solve_ms / 1e3) << ", \"blocks_factorize\": " << Json(factorize_ms / 1e3)
         << ", \"blocks_refine\": " << Json(refine_ms / 1e3) << ", \"final_refinement\": " << Json(run->stats.final_seconds)
         << ", \"loop_closure\": " << Json(run->stats.loop_search.seconds + run->stats.loop_closure.seconds)
         << ", \"reobserve\": " << Json(run->stats.reobserve_seconds)
         << ", \"to_last_pose\": " << Json(run->seconds_to_last_pose) << ", \"total\": " << Json(run->seconds) << "},\n  \"ground_truth\": " << EvaluateSynthetic(args.source, map, live_tracking) << "\n}\n";
  files.push_back({"report.json", report.str()});
  files.push_back({"live.csv", LivePosesCsv(run->poses)});
  if (Status s = io::WriteNamedFiles(args.out, files); !s.ok()) {
    std::fprintf(stderr, "parasight reconstruct: %s\n", s.ToString().c_str());
    return kExitFailure;
  }
  std::fprintf(stderr, "parasight reconstruct: %s\n", keyframe_choice.c_str());
  std::printf("posed %d/%.0f frames (%d keyframes), %d points, focal %.1f px, %.1f fps, live pose tracking %llu/%.0f -> %s\n",
              map.cameras_size(), frames, keyframes, map.points_size(), k.fx(), frames / run->seconds,
              static_cast<unsigned long long>(tracking), frames, args.out.c_str());
  if (!scale_error.empty()) {
    std::fprintf(stderr, "parasight reconstruct: no metric scale: %s; the map in %s is in map units\n", scale_error.c_str(),
                 args.out.c_str());
    return kExitFailure;
  }
  if (!run->stats.last_error.empty()) {
    // The source failed before its end (a replay with ?strict=true at an undecodable frame, a
    // camera error): what came before is written, and the run is not a success.
    std::fprintf(stderr, "parasight reconstruct: the source stopped early (%s); the map of the frames before is in %s\n",
                 run->stats.last_error.c_str(), args.out.c_str());
    return kExitFailure;
  }
  return kExitOk;
}

}  // namespace

Runner RegisterReconstruct(CLI::App& app) {
  struct Args {
    std::string tracks, calib, out;
    int width = 0, height = 0;
    reconstruction::WindowedOptions options;
    bool window_given = false, overlap_given = false;
    bool refine_intrinsics = false;
    bool scale_calibration = false;
  };
  auto args = std::make_shared<Args>();
  CLI::App* sub = app.add_subcommand(
      "reconstruct",
      "Recover camera motion and scene shape from tracks: overlapping windows factorized by\n"
      "confidence-weighted paraperspective factorization, pasted together, refined with Ceres.\n"
      "Writes DIR/poses.tum (time tx ty tz qx qy qz qw, camera-to-world; time = the frame's\n"
      "device time in seconds, index / fps for a folder of images), DIR/points.ply,\n"
      "DIR/colmap/{cameras,images,points3D}.txt, DIR/report.json and, from a SOURCE,\n"
      "DIR/live.csv (every frame's live pose as it was published: status, latency, pose).\n"
      "Without --calib the focal length is searched for and refined (webcams are uncalibrated);\n"
      "with it the calibration is held fixed (--refine-intrinsics releases it).\n"
      "From a SOURCE (a replay, a camera, the synthetic camera) it runs parasightd's pipeline:\n"
      "the tracker, the live pose, and the streaming mapper (--window/--overlap default 40/10);\n"
      "report.json then also has the live-pose figures, frames per second and, for the\n"
      "synthetic camera, the errors against its ground truth.");
  auto source_args = std::make_shared<SourceArgs>();
  sub->add_option("source", source_args->source, "source URI, e.g. synthetic:object?frames=300&noise=0.5 or replay:DIR");
  sub->add_option("--keyframe-interval", source_args->keyframe_interval,
                  "SOURCE: every n-th frame is a keyframe for the mapper (0: chosen by image motion and track survival)")
      ->check(CLI::Range(0, 100))
      ->capture_default_str();
  sub->add_option("--keyframe-motion", source_args->keyframes.min_motion_px,
                  "SOURCE: a frame whose tracks moved this many pixels (median) since the last keyframe is a keyframe")
      ->check(CLI::Range(0.1, 1000.0))
      ->capture_default_str();
  sub->add_option("--keyframe-survival", source_args->keyframes.min_shared_tracks,
                  "SOURCE: a frame that still sees fewer than this share of the last keyframe's tracks is a keyframe")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  sub->add_option("--keyframe-max-interval", source_args->keyframes.max_interval,
                  "SOURCE: at most this many frames between keyframes")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  sub->add_option("--min-track-survival", source_args->min_track_survival,
                  "SOURCE: close a window early when fewer than this share of its first keyframe's tracks remain (0: never)")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  sub->add_option("--bootstrap-window", source_args->bootstrap_window,
                  "SOURCE: try the first block after this many keyframes, and every 4 more until one turns 5 deg "
                  "(0: wait for a full window)")
      ->check(CLI::Range(0, 1000))
      ->capture_default_str();
  sub->add_option("--final-iterations", source_args->final_iterations,
                  "SOURCE: Ceres iterations of the whole-map refinement at the end")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  sub->add_option("--block-iterations", source_args->block_iterations, "SOURCE: Ceres iterations per block")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  sub->add_flag("--no-refind", source_args->no_refind,
               "SOURCE: do not predict lost map points into the next frame for the tracker to re-find");
  sub->add_flag("--no-align", source_args->no_align,
               "SOURCE: the tracker's frame-to-frame steps only, without the affine alignment to each feature's "
               "reference window that stops drift");
  sub->add_flag("--no-loop-closure", source_args->no_loop_closure,
               "SOURCE: do not link keyframes that see a place seen long before by the appearance of their features, "
               "nor correct the drift between them before the final refinement");
  sub->add_flag("--no-reobserve", source_args->no_reobserve,
               "SOURCE: after the final map, do not look for map points in the keyframes that lost them (by each "
               "point's window at birth, where the map predicts it), which closes loops such as a turntable's");
  sub->add_option("--reobserve-rounds", source_args->reobserve_rounds,
                  "SOURCE: re-observation rounds (each: search, then refine the whole map)")
      ->check(CLI::Range(1, 10))
      ->capture_default_str();
  sub->add_option("--reobserve-angle", source_args->reobserve_angle,
                  "SOURCE: search a keyframe for a point only when it sees the point within this many degrees of "
                  "the point's first view")
      ->check(CLI::Range(1.0, 90.0))
      ->capture_default_str();
  sub->add_option("--reobserve-gap", source_args->reobserve_gap,
                  "SOURCE: search a keyframe for a point only this many keyframes or more from every keyframe that "
                  "observed it (a revisit)")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  sub->add_option("--reobserve-residue", source_args->reobserve_residue,
                  "SOURCE: largest RMS difference (grey levels, after gain and bias) of a re-observed window")
      ->check(CLI::Range(1.0, 100.0))
      ->capture_default_str();
  sub->add_flag("--no-live-triangulation", source_args->no_live_triangulation,
               "SOURCE with --free-running: the live pose uses only the map's points, not tracks it triangulates itself");
  sub->add_option("--scale-from", source_args->scale_from,
                  "SOURCE: the map in metres, from a chessboard or an ArUco marker seen in the sequence (replay or synthetic) "
                  "(board:chessboard:COLSxROWS:SQUARE_MM, inner corners; or marker:DICT:ID:SIZE_MM, e.g. marker:4x4_50:7:100 "
                  "for id 7 of DICT_4X4_50 printed 100 mm wide, black border included), whose corners are triangulated with "
                  "the map's poses; or height:LENGTH (e.g. height:1.2m; any source), the camera's height above the ground: "
                  "the map's dominant plane with the cameras above it, over the cameras' median height above it; "
                  "report.json says the unit and how it was fixed");
  sub->add_flag("--free-running", source_args->free_running,
               "SOURCE: do not make the tracker wait for the mapper on replays (as with a live camera: "
               "lower pose latency, results that depend on thread timing)");
  sub->add_option("--lockstep-lag", source_args->lockstep_lag,
                  "SOURCE replay: the tracker runs up to this many keyframes ahead of the mapper, the live pose "
                  "seeing the map as it was that many keyframes back (the same result every run, and faster on "
                  "two cores, but fewer lost features are found again and the map is less accurate)")
      ->check(CLI::Range(0, 1000))
      ->capture_default_str();
  sub->add_option("--tracks", args->tracks, "tracks in the layout of ../shared/data/dinosaur/tracks.txt (parasight track writes it)")
      ->check(CLI::ExistingFile);
  sub->add_option("--calib", args->calib,
                  "OpenCV camera-calibration YAML: pinhole with Brown-Conrady distortion (4, 5 or 8 coefficients), "
                  "fisheye (distortion_model: fisheye) or poelman3d; parasight synth writes one. Held fixed unless "
                  "--refine-intrinsics")
      ->check(CLI::ExistingFile);
  sub->add_flag("--refine-intrinsics", args->refine_intrinsics,
               "with --calib: release the calibration's focal length and lens coefficients in the final refinements");
  sub->add_flag("--calib-scale", args->scale_calibration,
               "SOURCE with --calib: a calibration for another image size of the same aspect ratio is scaled to the "
               "source's size (the same sensor at another resolution) instead of refused");
  sub->add_option("--width", args->width,
                  "image width in pixels (default: from the tracks header or the largest x)")
      ->check(CLI::Range(1, 100000));
  sub->add_option("--height", args->height, "image height in pixels")->check(CLI::Range(1, 100000));
  sub->add_option("--out,-o", args->out, "output folder (created)")->required();
  sub->add_option("--merge-rounds", args->options.merge_rounds,
                  "--tracks: rounds of joining the tracks of one point across a loop after the refinement (each "
                  "followed by another refinement)")
      ->check(CLI::Range(0, 20))
      ->capture_default_str();
  sub->add_option("--merge-iterations", args->options.merge_refinement_iterations,
                  "--tracks: Ceres iterations per solve of the refinement after each merge round")
      ->check(CLI::Range(1, 10000))
      ->capture_default_str();
  sub->add_option("--window", args->options.window, "frames per factorization block (--tracks default 8, SOURCE 40)")
      ->check(CLI::Range(4, 1000))
      ->each([args](const std::string&) { args->window_given = true; });
  sub->add_option("--overlap", args->options.overlap, "frames shared by neighbouring blocks (--tracks default 4, SOURCE 10)")
      ->check(CLI::Range(1, 999))
      ->each([args](const std::string&) { args->overlap_given = true; });
  sub->add_option("--block-model", source_args->block_model,
                  "factorization of each block: paraperspective (Poelman 2.3), projective (4.1, started from the "
                  "paraperspective block; that block when the projective normalization refuses) or auto (both where "
                  "the scene's depth spans at least 5 % of its distance; the lower reprojection error wins)")
      ->transform(CLI::CheckedTransformer(std::map<std::string, reconstruction::BlockModel>{
                                              {"paraperspective", reconstruction::BlockModel::kParaperspective},
                                              {"projective", reconstruction::BlockModel::kProjective},
                                              {"auto", reconstruction::BlockModel::kAuto}},
                                          CLI::ignore_case))
      ->default_str(reconstruction::BlockModelName(source_args->block_model));
  sub->add_option("--threads", args->options.refiner.threads, "Ceres threads (--tracks)")->check(CLI::Range(1, 64))->capture_default_str();
  return [args, source_args] {
    if (args->tracks.empty() == source_args->source.empty()) {
      std::fprintf(stderr, "parasight reconstruct: give either a SOURCE or --tracks FILE\n");
      return kExitUsage;
    }
    if (!source_args->source.empty()) {
      source_args->calib = args->calib;
      source_args->refine_intrinsics = args->refine_intrinsics;
      source_args->scale_calibration = args->scale_calibration;
      source_args->out = args->out;
      if (args->window_given) source_args->window = args->options.window;
      if (args->overlap_given) source_args->overlap = args->options.overlap;
      return ReconstructSource(*source_args);
    }
    args->options.block_model = source_args->block_model;
    const auto start = std::chrono::steady_clock::now();
    Expected<std::string> text = io::ReadWholeFile(args->tracks);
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
      Expected<Intrinsics> parsed = io::ReadOpenCvCalibration(args->calib);
      if (!parsed.ok()) {
        std::fprintf(stderr, "parasight reconstruct: %s: %s\n", args->calib.c_str(), parsed.status().message().c_str());
        return kExitUsage;
      }
      intrinsics = *parsed;
      // A calibration is held as given unless --refine-intrinsics releases it.
      args->options.refine_focal = args->refine_intrinsics;
      args->options.refine_distortion = args->refine_intrinsics && intrinsics.model != DistortionModel::kNone;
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
      std::fprintf(stderr, "  block frames %d-%d: %s; %d points, factorization %.2f px%s\n", b.first_frame, b.last_frame,
                   b.Outcome().c_str(), b.points, b.rms_px, b.refined_both_mirrors ? ", both mirror solutions refined" : "");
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
           << summary.refinement.dropped << ",\n  \"tracks_merged\": " << summary.tracks_merged
           << ",\n  \"intrinsics\": {\"width\": " << r->intrinsics.width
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
