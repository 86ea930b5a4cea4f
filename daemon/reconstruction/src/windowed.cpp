#include "parasight/reconstruction/windowed.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include <Eigen/Dense>

#include "parasight/reconstruction/similarity.h"

namespace parasight::reconstruction {
namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

// Linear triangulation from normalized observations (DLT), then a check that it is in front.
std::optional<Eigen::Vector3d> Triangulate(const std::vector<Pose>& poses, const std::vector<Eigen::Vector2d>& rays) {
  Eigen::MatrixXd A(2 * poses.size(), 4);
  for (std::size_t i = 0; i < poses.size(); ++i) {
    Eigen::Matrix<double, 3, 4> P;
    P.leftCols<3>() = poses[i].rotation().toRotationMatrix();
    P.col(3) = poses[i].translation();
    A.row(static_cast<Eigen::Index>(2 * i)) = rays[i].x() * P.row(2) - P.row(0);
    A.row(static_cast<Eigen::Index>(2 * i + 1)) = rays[i].y() * P.row(2) - P.row(1);
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeFullV);
  const Eigen::Vector4d h = svd.matrixV().col(3);
  if (std::abs(h(3)) < 1e-12) return std::nullopt;
  const Eigen::Vector3d x = h.head<3>() / h(3);
  for (const Pose& p : poses) {
    if ((p.rotation() * x + p.translation()).z() <= 0) return std::nullopt;
  }
  return x;
}

// The columns (tracks) seen at least `min_views` times in frames [first, last), and the sub-block.
struct WindowBlock {
  std::vector<int> columns;
  MeasurementBlock block;
};
WindowBlock CutWindow(const MeasurementBlock& normalized, int first, int last, int min_views) {
  WindowBlock w;
  for (int p = 0; p < normalized.points(); ++p) {
    int views = 0;
    for (int f = first; f < last; ++f) views += normalized.confidence(f, p) > 0;
    if (views >= min_views) w.columns.push_back(p);
  }
  const int n = last - first;
  const auto m = static_cast<Eigen::Index>(w.columns.size());
  w.block.u.resize(n, m);
  w.block.v.resize(n, m);
  w.block.confidence.resize(n, m);
  for (Eigen::Index c = 0; c < m; ++c) {
    const int track = w.columns[static_cast<std::size_t>(c)];
    for (int f = 0; f < n; ++f) {
      w.block.u(f, c) = normalized.u(first + f, track);
      w.block.v(f, c) = normalized.v(first + f, track);
      w.block.confidence(f, c) = normalized.confidence(first + f, track);
    }
  }
  return w;
}

// Perspective reprojection RMS of a block's reconstruction, in pixels at focal length `focal`.
double BlockRms(const EuclideanReconstruction& recon, const MeasurementBlock& block, double focal) {
  double sum = 0;
  int count = 0;
  for (Eigen::Index c = 0; c < block.u.cols(); ++c) {
    for (Eigen::Index f = 0; f < block.u.rows(); ++f) {
      if (block.confidence(f, c) <= 0) continue;
      const Pose& pose = recon.cam_from_world[static_cast<std::size_t>(f)];
      const Eigen::Vector3d x = pose.rotation() * recon.points.col(c) + pose.translation();
      sum += x.z() <= 0 ? 1e12 : (focal * (x.head<2>() / x.z() - Eigen::Vector2d(block.u(f, c), block.v(f, c)))).squaredNorm();
      ++count;
    }
  }
  return std::sqrt(sum / std::max(count, 1));
}

}  // namespace

Expected<Reconstruction> ReconstructWindows(const MeasurementBlock& pixels, const Intrinsics& initial,
                                            const WindowedOptions& options, WindowedSummary* summary) {
  const auto start_time = Clock::now();
  if (Status s = pixels.Validate(); !s.ok()) return s;
  if (options.window < 4 || options.overlap < 1 || options.overlap >= options.window) {
    return InvalidArgument("windows need at least 4 frames and an overlap between 1 and window - 1");
  }
  const int frames = pixels.frames();
  const int tracks = pixels.points();
  WindowedSummary local;
  WindowedSummary& s = summary ? *summary : local;
  Intrinsics start_intrinsics = initial;
  if (options.search_focal) {
    // The first window with enough points decides.
    double best_rms = std::numeric_limits<double>::infinity();
    const double guess = initial.fx;
    for (double factor : {0.5, 1.0, 2.0, 4.0, 8.0}) {
      Intrinsics candidate = initial;
      candidate.fx = guess * factor;
      candidate.fy = initial.fy * factor;
      Expected<MeasurementBlock> trial = pixels.Normalized(candidate);
      if (!trial.ok()) continue;
      const WindowBlock w = CutWindow(*trial, 0, std::min(frames, options.window), options.min_views_in_window);
      if (static_cast<int>(w.columns.size()) < options.min_points_in_window) break;
      FactorizationSummary fs;
      Expected<EuclideanReconstruction> recon = FactorizeBlock(w.block, options.factorizer, &fs);
      if (!recon.ok() || !fs.IsSolutionUsable()) continue;
      const double rms = BlockRms(*recon, w.block, candidate.fx);
      if (rms < best_rms) {
        best_rms = rms;
        start_intrinsics = candidate;
      }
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
    WindowBlock window = CutWindow(*normalized, first, last, options.min_views_in_window);
    const std::vector<int>& columns = window.columns;
    const MeasurementBlock& block = window.block;
    const int n = last - first;
    report.points = static_cast<int>(columns.size());
    if (report.points < options.min_points_in_window) {
      report.message = "too few points seen often enough";
      s.blocks.push_back(report);
      continue;
    }
    auto factor_start = Clock::now();
    FactorizationSummary fs;
    Expected<EuclideanReconstruction> recon = FactorizeBlock(block, options.factorizer, &fs);
    report.factorize_seconds = Since(factor_start);
    s.factorize_seconds += report.factorize_seconds;
    if (!recon.ok() || !fs.IsSolutionUsable()) {
      report.message = recon.ok() ? fs.BriefReport() : recon.status().ToString();
      s.blocks.push_back(report);
      continue;
    }
    // Each block is refined on its own first (a few Ceres iterations, intrinsics fixed): the
    // paraperspective solution is an approximation whose perspective error can be pixels, and the
    // quality check and the paste both want the perspective block.
    {
      BundleProblem block_problem;
      block_problem.intrinsics = {start_intrinsics};
      for (int f = 0; f < n; ++f) block_problem.cameras.push_back({recon->cam_from_world[static_cast<std::size_t>(f)], 0, f == 0});
      for (int c = 0; c < report.points; ++c) block_problem.points.push_back({recon->points.col(c), false});
      for (int c = 0; c < report.points; ++c) {
        for (int f = 0; f < n; ++f) {
          const int track = columns[static_cast<std::size_t>(c)];
          if (pixels.confidence(first + f, track) <= 0) continue;
          block_problem.observations.push_back({f, c, Eigen::Vector2d(pixels.u(first + f, track), pixels.v(first + f, track)),
                                        pixels.confidence(first + f, track), false});
        }
      }
      RefinerOptions quick;
      quick.max_iterations = options.block_refinement_iterations;
      quick.outlier_factor = 0;
      quick.threads = options.refiner.threads;
      Expected<RefinerSummary> refined = Refine(&block_problem, quick);
      if (refined.ok()) {
        for (int f = 0; f < n; ++f) recon->cam_from_world[static_cast<std::size_t>(f)] = block_problem.cameras[static_cast<std::size_t>(f)].cam_from_world;
        for (int c = 0; c < report.points; ++c) recon->points.col(c) = block_problem.points[static_cast<std::size_t>(c)].position;
        report.rms_px = refined->final_rms_px;
      } else {
        report.rms_px = std::numeric_limits<double>::infinity();
      }
    }
    if (report.rms_px > options.max_block_rms_px) {
      report.message = "reprojection RMS too high";
      s.blocks.push_back(report);
      continue;
    }
    // Paste: the similarity from the block's world to the map's, by shared points and centres.
    const auto paste_start = Clock::now();
    std::vector<Eigen::Vector3d> from, to;
    std::vector<double> weights;
    for (int c = 0; c < report.points; ++c) {
      const auto& known = map.points[static_cast<std::size_t>(columns[static_cast<std::size_t>(c)])];
      if (!known) continue;
      from.push_back(recon->points.col(c));
      to.push_back(*known);
      weights.push_back(1.0);
    }
    for (int f = 0; f < n; ++f) {
      const auto& known = map.cam_from_world[static_cast<std::size_t>(first + f)];
      if (!known) continue;
      from.push_back(recon->cam_from_world[static_cast<std::size_t>(f)].Center());
      to.push_back(known->Center());
      weights.push_back(std::max(1.0, 0.05 * static_cast<double>(report.points)));  // a camera is many points' worth
    }
    Similarity to_map;  // identity for the first block
    bool empty_map = std::none_of(map.cam_from_world.begin(), map.cam_from_world.end(), [](const auto& p) { return p.has_value(); });
    if (!empty_map) {
      SimilarityOptions robust;
      robust.huber = 2.5;
      Expected<Similarity> aligned = AlignSimilarity(from, to, weights, robust);
      if (!aligned.ok()) {
        report.message = "cannot paste: " + aligned.status().message();
        s.blocks.push_back(report);
        s.paste_seconds += Since(paste_start);
        continue;
      }
      to_map = *aligned;
    }
    for (int f = 0; f < n; ++f) {
      auto& slot = map.cam_from_world[static_cast<std::size_t>(first + f)];
      if (slot) continue;  // the map's pose wins where it already has one
      const Pose& pose = recon->cam_from_world[static_cast<std::size_t>(f)];
      const Eigen::Quaterniond rotation(pose.rotation().toRotationMatrix() * to_map.rotation.transpose());
      const Eigen::Vector3d centre = to_map(pose.Center());
      slot = Pose(rotation, -(rotation * centre));
    }
    for (int c = 0; c < report.points; ++c) {
      auto& slot = map.points[static_cast<std::size_t>(columns[static_cast<std::size_t>(c)])];
      if (!slot) slot = to_map(recon->points.col(c));
    }
    s.paste_seconds += Since(paste_start);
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
      map.points[static_cast<std::size_t>(p)] = Triangulate(poses, rays);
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
  Expected<RefinerSummary> refined = Refine(&problem, refine);
  if (!refined.ok()) return refined.status();
  s.refinement = *refined;
  s.refine_seconds = Since(refine_start);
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
  s.total_seconds = Since(start_time);
  return map;
}

}  // namespace parasight::reconstruction
