#include "parasight/reconstruction/windowed.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <unordered_map>

#include <Eigen/Dense>

#include "block_steps.h"
#include "parasight/reconstruction/similarity.h"
#include "parasight/common/time.h"

namespace parasight::reconstruction {

const char* BlockModelName(BlockModel model) {
  switch (model) {
    case BlockModel::kParaperspective: return "paraperspective";
    case BlockModel::kProjective: return "projective";
    case BlockModel::kAuto: return "auto";
  }
  return "?";
}

namespace {

using Clock = std::chrono::steady_clock;

// The columns (tracks) seen at least `min_views` times in frames [first, last), and the sub-blocks.
struct WindowBlock {
  std::vector<int> columns;
  detail::WindowObservations observations;
};
WindowBlock CutWindow(const MeasurementBlock& pixels, const MeasurementBlock& normalized, int first, int last,
                      int min_views) {
  WindowBlock w;
  for (int p = 0; p < normalized.points(); ++p) {
    int views = 0;
    for (int f = first; f < last; ++f) views += normalized.confidence(f, p) > 0;
    if (views >= min_views) w.columns.push_back(p);
  }
  const int n = last - first;
  const auto m = static_cast<Eigen::Index>(w.columns.size());
  auto cut = [&](const MeasurementBlock& from, MeasurementBlock& to) {
    to.u.resize(n, m);
    to.v.resize(n, m);
    to.confidence.resize(n, m);
    for (Eigen::Index c = 0; c < m; ++c) {
      const int track = w.columns[static_cast<std::size_t>(c)];
      for (int f = 0; f < n; ++f) {
        to.u(f, c) = from.u(first + f, track);
        to.v(f, c) = from.v(first + f, track);
        to.confidence(f, c) = from.confidence(first + f, track);
      }
    }
  };
  cut(pixels, w.observations.pixels);
  cut(normalized, w.observations.normalized);
  return w;
}

}  // namespace

bool WindowedOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = why;
    return false;
  };
  if (window < 4 || overlap < 1 || overlap >= window) {
    return fail("windows need at least 4 frames and an overlap between 1 and window - 1 (window " + std::to_string(window) +
                ", overlap " + std::to_string(overlap) + ")");
  }
  if (min_views_in_window < 2) return fail("min_views_in_window must be at least 2");
  if (min_points_in_window < 4) return fail("min_points_in_window must be at least 4");
  if (block_refinement_iterations < 0 || merge_rounds < 0 || merge_refinement_iterations < 0) {
    return fail("iteration and round counts must be >= 0");
  }
  if (!(mirror_ambiguity_ratio >= 0)) return fail("mirror_ambiguity_ratio must be >= 0 (0: off)");
  if (!(max_block_rms_px > 0)) return fail("max_block_rms_px must be positive");
  if (!(projective_foreshortening >= 0)) return fail("projective_foreshortening must be >= 0");
  if (min_views_to_triangulate < 2) return fail("min_views_to_triangulate must be at least 2");
  if (focal_search_factors.empty()) return fail("focal_search_factors must not be empty");
  for (double f : focal_search_factors) {
    if (!(f > 0)) return fail("focal_search_factors must be positive");
  }
  if (std::string why; !rotation_focal.IsValid(&why) || !merging.IsValid(&why)) return fail(why);
  if (std::string why; !factorizer.IsValid(&why)) return fail(why);
  if (std::string why; !projective.IsValid(&why)) return fail(why);
  return refiner.IsValid(error);
}

Expected<Reconstruction> ReconstructWindows(const MeasurementBlock& pixels, const Intrinsics& initial,
                                            const WindowedOptions& options, WindowedSummary* summary) {
  const auto start_time = Clock::now();
  if (Status s = pixels.Validate(); !s.ok()) return s;
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  const int frames = pixels.frames();
  const int tracks = pixels.points();
  WindowedSummary local;
  WindowedSummary& s = summary ? *summary : local;
  Intrinsics start_intrinsics = initial;
  if (options.search_focal) {
    // The first window decides, if it has enough points (its columns do not depend on the focal
    // length, only on which tracks are seen).
    const WindowBlock w = CutWindow(pixels, pixels, 0, std::min(frames, options.window), options.min_views_in_window);
    if (static_cast<int>(w.columns.size()) >= options.min_points_in_window) {
      start_intrinsics = detail::SearchFocal(w.observations.pixels, initial, options);
    }
  }
  s.start_focal = start_intrinsics.fx;
  Expected<MeasurementBlock> normalized = pixels.Normalized(start_intrinsics);
  if (!normalized.ok()) return normalized.status();
  Reconstruction map;
  map.cam_from_world.assign(static_cast<std::size_t>(frames), std::nullopt);
  map.points.assign(static_cast<std::size_t>(tracks), std::nullopt);
  map.intrinsics = start_intrinsics;

  // Window starts: every (window - overlap) frames; the last window ends at the last frame.
  std::vector<int> starts;
  for (int first = 0;; first += options.window - options.overlap) {
    if (first + options.window >= frames) {
      starts.push_back(std::max(0, frames - options.window));
      break;
    }
    starts.push_back(first);
  }
  starts.erase(std::unique(starts.begin(), starts.end()), starts.end());

  for (int first : starts) {
    const int last = std::min(frames, first + options.window);  // exclusive
    BlockReport report;
    report.first_frame = first;
    report.last_frame = last - 1;
    const WindowBlock window = CutWindow(pixels, *normalized, first, last, options.min_views_in_window);
    const std::vector<int>& columns = window.columns;
    const int n = last - first;
    report.points = static_cast<int>(columns.size());
    if (report.points < options.min_points_in_window) {
      report.message = "too few points seen often enough";
      s.blocks.push_back(report);
      continue;
    }
    const bool empty_map = std::none_of(map.cam_from_world.begin(), map.cam_from_world.end(), [](const auto& p) { return p.has_value(); });
    const detail::SolvedBlock solved = detail::SolveBlock(window.observations, start_intrinsics, options, empty_map);
    report.factorize_seconds = solved.factorize_seconds;
    report.refined_both_mirrors = solved.refined_both_mirrors;
    report.block_model = BlockModelName(solved.block_model);
    report.foreshortening = solved.foreshortening;
    s.factorize_seconds += solved.factorize_seconds;
    report.rms_px = solved.rms_px;
    if (!solved.usable) {
      report.message = solved.message;
      s.blocks.push_back(report);
      continue;
    }
    // Paste: the similarity from the block's world to the map's, by shared points and centres.
    const auto paste_start = Clock::now();
    std::vector<Eigen::Vector3d> block_points, map_points, block_centres, map_centres;
    for (int c = 0; c < report.points; ++c) {
      const auto& known = map.points[static_cast<std::size_t>(columns[static_cast<std::size_t>(c)])];
      if (!known || !solved.points.col(c).allFinite()) continue;
      block_points.push_back(solved.points.col(c));
      map_points.push_back(*known);
    }
    for (int f = 0; f < n; ++f) {
      const auto& known = map.cam_from_world[static_cast<std::size_t>(first + f)];
      if (!known) continue;
      block_centres.push_back(solved.cam_from_world[static_cast<std::size_t>(f)].Center());
      map_centres.push_back(known->Center());
    }
    Similarity to_map;  // identity for the first block
    if (!empty_map) {
      Expected<Similarity> aligned = detail::PasteSimilarity(block_points, map_points, block_centres, map_centres, report.points);
      if (!aligned.ok()) {
        report.message = "cannot paste: " + aligned.status().message();
        s.blocks.push_back(report);
        s.paste_seconds += SecondsSince(paste_start);
        continue;
      }
      to_map = *aligned;
    }
    for (int f = 0; f < n; ++f) {
      auto& slot = map.cam_from_world[static_cast<std::size_t>(first + f)];
      if (slot) continue;  // the map's pose wins where it already has one
      slot = detail::MovePose(solved.cam_from_world[static_cast<std::size_t>(f)], to_map);
    }
    for (int c = 0; c < report.points; ++c) {
      auto& slot = map.points[static_cast<std::size_t>(columns[static_cast<std::size_t>(c)])];
      if (!slot && solved.points.col(c).allFinite()) slot = to_map(solved.points.col(c));
    }
    s.paste_seconds += SecondsSince(paste_start);
    report.accepted = true;
    s.blocks.push_back(report);
  }
  if (std::none_of(s.blocks.begin(), s.blocks.end(), [](const BlockReport& b) { return b.accepted; })) {
    return Status(StatusCode::kNumerical, "no block could be factorized and checked");
  }

  // Points seen in posed frames but in no accepted block: triangulate them.
  for (int p = 0; p < tracks; ++p) {
    if (map.points[static_cast<std::size_t>(p)]) continue;
    std::vector<Pose> poses;
    std::vector<Eigen::Vector2d> rays;
    for (int f = 0; f < frames; ++f) {
      if (normalized->confidence(f, p) <= 0 || !map.cam_from_world[static_cast<std::size_t>(f)]) continue;
      poses.push_back(*map.cam_from_world[static_cast<std::size_t>(f)]);
      rays.emplace_back(normalized->u(f, p), normalized->v(f, p));
    }
    if (static_cast<int>(poses.size()) >= options.min_views_to_triangulate) {
      map.points[static_cast<std::size_t>(p)] = detail::Triangulate(poses, rays);
    }
  }

  // Refinement over everything: shape and motion first, then the focal length.
  const auto refine_start = Clock::now();
  BundleProblem problem;
  problem.intrinsics = {start_intrinsics};
  std::vector<int> camera_of_frame(static_cast<std::size_t>(frames), -1), point_of_track(static_cast<std::size_t>(tracks), -1);
  for (int f = 0; f < frames; ++f) {
    if (!map.cam_from_world[static_cast<std::size_t>(f)]) continue;
    camera_of_frame[static_cast<std::size_t>(f)] = static_cast<int>(problem.cameras.size());
    problem.cameras.push_back({*map.cam_from_world[static_cast<std::size_t>(f)], 0, false});
  }
  for (int p = 0; p < tracks; ++p) {
    if (!map.points[static_cast<std::size_t>(p)]) continue;
    point_of_track[static_cast<std::size_t>(p)] = static_cast<int>(problem.points.size());
    problem.points.push_back({*map.points[static_cast<std::size_t>(p)], false});
  }
  for (int f = 0; f < frames; ++f) {
    for (int p = 0; p < tracks; ++p) {
      const int c = camera_of_frame[static_cast<std::size_t>(f)], q = point_of_track[static_cast<std::size_t>(p)];
      if (c < 0 || q < 0 || pixels.confidence(f, p) <= 0) continue;
      problem.observations.push_back({c, q, Eigen::Vector2d(pixels.u(f, p), pixels.v(f, p)), pixels.confidence(f, p), false});
    }
  }
  if (!problem.cameras.empty()) problem.cameras.front().fixed = true;  // the gauge: the first posed camera
  RefinerOptions refine = options.refiner;
  refine.refine_focal = options.refine_focal;
  refine.refine_distortion = options.refine_distortion;
  Expected<RefinerSummary> refined = Refine(&problem, refine);
  if (!refined.ok()) return refined.status();
  s.refinement = *refined;
  // Loop closure by geometry: tracks of one point joined, then refined again.
  for (int round = 0; round < options.merge_rounds; ++round) {
    const std::vector<std::pair<int, int>> merged = MergeRevisitedPoints(&problem, options.merging);
    if (merged.empty()) break;
    s.tracks_merged += static_cast<int>(merged.size());
    std::unordered_map<int, int> kept_of;
    for (const auto& [kept, absorbed] : merged) kept_of[absorbed] = kept;
    for (int& q : point_of_track) {
      if (auto it = kept_of.find(q); it != kept_of.end()) q = it->second;
    }
    for (BundleObservation& o : problem.observations) o.dropped = false;  // the joined tracks are judged again
    RefinerOptions refine_again = refine;
    refine_again.max_iterations = std::min(refine.max_iterations, options.merge_refinement_iterations);
    refine_again.refine_focal = refine.refine_focal && options.merge_refines_intrinsics;
    refine_again.refine_distortion = refine.refine_distortion && options.merge_refines_intrinsics;
    Expected<RefinerSummary> again = Refine(&problem, refine_again);
    if (!again.ok()) return again.status();
    s.refinement = *again;
  }
  s.refine_seconds = SecondsSince(refine_start);
  for (int f = 0; f < frames; ++f) {
    const int c = camera_of_frame[static_cast<std::size_t>(f)];
    if (c >= 0) map.cam_from_world[static_cast<std::size_t>(f)] = problem.cameras[static_cast<std::size_t>(c)].cam_from_world;
  }
  for (int p = 0; p < tracks; ++p) {
    const int q = point_of_track[static_cast<std::size_t>(p)];
    if (q >= 0) map.points[static_cast<std::size_t>(p)] = problem.points[static_cast<std::size_t>(q)].position;
  }
  map.intrinsics = problem.intrinsics.front();
  map.observations = problem.observations;
  s.frames_posed = static_cast<int>(problem.cameras.size());
  s.points = static_cast<int>(problem.points.size());
  s.total_seconds = SecondsSince(start_time);
  return map;
}

}  // namespace parasight::reconstruction
