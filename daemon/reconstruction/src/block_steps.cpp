#include "block_steps.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include <Eigen/Dense>

#include "parasight/common/time.h"
#include "parasight/reconstruction/factorizer.h"
#include "parasight/reconstruction/projective.h"
#include "parasight/reconstruction/refiner.h"

namespace parasight::reconstruction::detail {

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

namespace {
Status RefineFactorizedBlock(const EuclideanReconstruction& recon, const WindowObservations& window,
                             const Intrinsics& intrinsics, const WindowedOptions& options, SolvedBlock* out);
}  // namespace

Intrinsics SearchFocal(const MeasurementBlock& window_pixels, const Intrinsics& guess, const WindowedOptions& options) {
  Intrinsics best = guess;
  double best_rms = std::numeric_limits<double>::infinity();
  for (double factor : options.focal_search_factors) {
    Intrinsics candidate = guess;
    candidate.fx = guess.fx * factor;
    candidate.fy = guess.fy * factor;
    WindowObservations window;
    window.pixels = window_pixels;
    Expected<MeasurementBlock> trial = window_pixels.Normalized(candidate);
    if (!trial.ok()) continue;
    window.normalized = std::move(*trial);
    FactorizationSummary fs;
    Expected<EuclideanReconstruction> recon = FactorizeBlock(window.normalized, options.factorizer, &fs);
    if (!recon.ok() || !fs.IsSolutionUsable()) continue;
    SolvedBlock refined;
    if (!RefineFactorizedBlock(*recon, window, candidate, options, &refined).ok()) continue;
    if (refined.rms_px < best_rms) {
      best_rms = refined.rms_px;
      best = candidate;
    }
  }
  return best;
}

namespace {

// Mean |k_f . s_p| / z_f over a block's observations: how much of its depth the scene spans.
double Foreshortening(const EuclideanReconstruction& recon, const MeasurementBlock& block) {
  double sum = 0.0;
  int n = 0;
  for (int f = 0; f < block.frames(); ++f) {
    const Pose& pose = recon.cam_from_world[static_cast<std::size_t>(f)];
    const Eigen::Vector3d centroid = pose.translation();  // the world origin is the centroid
    if (!(centroid.z() > 0)) continue;
    for (int p = 0; p < block.points(); ++p) {
      if (block.confidence(f, p) <= 0 || !recon.points.col(p).allFinite()) continue;
      sum += std::abs((pose.rotation_matrix() * recon.points.col(p)).z()) / centroid.z();
      ++n;
    }
  }
  return n > 0 ? sum / n : 0.0;
}

// A factorized block refined with the intrinsics fixed: its cameras, points and RMS in `out`.
Status RefineFactorizedBlock(const EuclideanReconstruction& recon, const WindowObservations& window,
                             const Intrinsics& intrinsics, const WindowedOptions& options, SolvedBlock* out) {
  const int n = window.normalized.frames();
  const int points = window.normalized.points();
  BundleProblem problem;
  problem.intrinsics = {intrinsics};
  for (int f = 0; f < n; ++f) problem.cameras.push_back({recon.cam_from_world[static_cast<std::size_t>(f)], 0, f == 0});
  // Tracks the factorization dropped as outliers have NaN points: they stay out of the block.
  for (int c = 0; c < points; ++c) {
    const bool usable = recon.points.col(c).allFinite();
    problem.points.push_back({usable ? Eigen::Vector3d(recon.points.col(c)) : Eigen::Vector3d::Zero(), !usable});
  }
  for (int c = 0; c < points; ++c) {
    if (!recon.points.col(c).allFinite()) continue;
    for (int f = 0; f < n; ++f) {
      const double w = window.pixels.confidence(f, c);
      if (w <= 0) continue;
      problem.observations.push_back({f, c, Eigen::Vector2d(window.pixels.u(f, c), window.pixels.v(f, c)), w, false});
    }
  }
  RefinerOptions quick;
  quick.max_iterations = options.block_refinement_iterations;
  quick.outlier_factor = 0;
  quick.threads = options.refiner.threads;
  Expected<RefinerSummary> refined = Refine(&problem, quick);
  if (!refined.ok()) return Status(refined.status().code(), "block refinement failed: " + refined.status().message());
  out->rms_px = refined->final_rms_px;
  out->cam_from_world.clear();
  for (int f = 0; f < n; ++f) out->cam_from_world.push_back(problem.cameras[static_cast<std::size_t>(f)].cam_from_world);
  out->points.resize(3, points);
  for (int c = 0; c < points; ++c) {
    out->points.col(c) = recon.points.col(c).allFinite() ? problem.points[static_cast<std::size_t>(c)].position
                                                         : Eigen::Vector3d::Constant(std::numeric_limits<double>::quiet_NaN());
  }
  return Status::Ok();
}

}  // namespace

SolvedBlock SolveBlock(const WindowObservations& window, const Intrinsics& intrinsics, const WindowedOptions& options,
                       bool starts_map) {
  SolvedBlock out;
  const auto start = std::chrono::steady_clock::now();
  FactorizationSummary fs;
  Expected<EuclideanReconstruction> recon = FactorizeBlock(window.normalized, options.factorizer, &fs);
  out.factorize_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (!recon.ok() || !fs.IsSolutionUsable()) {
    out.message = recon.ok() ? fs.BriefReport() : recon.status().ToString();
    return out;
  }
  out.foreshortening = Foreshortening(*recon, window.normalized);
  if (const Status refined = RefineFactorizedBlock(*recon, window, intrinsics, options, &out); !refined.ok()) {
    out.message = refined.message();
    return out;
  }
  const bool try_projective = options.block_model == BlockModel::kProjective ||
                              (options.block_model == BlockModel::kAuto && out.foreshortening >= options.projective_foreshortening);
  if (try_projective) {
    ProjectiveSummary ps;
    const SteadyTime again = SteadyClock::now();
    Expected<ProjectiveFactorization> pf = DecomposeProjective(window.normalized, ProjectiveFromEuclidean(*recon), options.projective, &ps);
    Expected<EuclideanReconstruction> projective = pf.ok() ? NormalizeProjective(window.normalized, *pf, options.projective, &ps)
                                                           : Expected<EuclideanReconstruction>(pf.status());
    SolvedBlock candidate;
    const bool refined = projective.ok() && RefineFactorizedBlock(*projective, window, intrinsics, options, &candidate).ok();
    out.factorize_seconds += SecondsSince(again);
    // A refused or unrefinable projective block leaves the paraperspective one in place.
    if (refined && (options.block_model == BlockModel::kProjective || candidate.rms_px < out.rms_px)) {
      candidate.factorize_seconds = out.factorize_seconds;
      candidate.foreshortening = out.foreshortening;
      candidate.block_model = BlockModel::kProjective;
      out = std::move(candidate);
    }
  }
  const NormalizationSummary& ns = fs.normalization;
  if (starts_map && out.block_model == BlockModel::kParaperspective && options.mirror_ambiguity_ratio > 0 && ns.reprojection_rms > 0 &&
      ns.mirrored_reprojection_rms < options.mirror_ambiguity_ratio * ns.reprojection_rms) {
    // The depth-reversal test could not tell the mirror solutions apart: refine the other as well
    // (the factorization is deterministic, so this is the same decomposition mirrored).
    FactorizerOptions mirrored = options.factorizer;
    mirrored.normalization.take_rejected_mirror = !options.factorizer.normalization.take_rejected_mirror;
    FactorizationSummary other_summary;
    const auto again = std::chrono::steady_clock::now();
    Expected<EuclideanReconstruction> other = FactorizeBlock(window.normalized, mirrored, &other_summary);
    const double factorized_twice =
        out.factorize_seconds + std::chrono::duration<double>(std::chrono::steady_clock::now() - again).count();
    SolvedBlock other_block;
    const bool both = other.ok() && other_summary.IsSolutionUsable() &&
                      RefineFactorizedBlock(*other, window, intrinsics, options, &other_block).ok();
    if (both && other_block.rms_px < out.rms_px) out = std::move(other_block);
    out.factorize_seconds = factorized_twice;
    out.refined_both_mirrors = both;  // not when the mirror could not be factorized or refined
  }
  if (!(out.rms_px <= options.max_block_rms_px)) {
    out.message = "reprojection RMS too high";
    return out;
  }
  out.usable = true;
  return out;
}

Expected<Similarity> PasteSimilarity(const std::vector<Eigen::Vector3d>& block_points,
                                     const std::vector<Eigen::Vector3d>& map_points,
                                     const std::vector<Eigen::Vector3d>& block_centres,
                                     const std::vector<Eigen::Vector3d>& map_centres, int block_point_count) {
  std::vector<Eigen::Vector3d> from = block_points, to = map_points;
  std::vector<double> weights(from.size(), 1.0);
  const double camera_weight = std::max(1.0, 0.05 * static_cast<double>(block_point_count));
  for (std::size_t i = 0; i < block_centres.size(); ++i) {
    from.push_back(block_centres[i]);
    to.push_back(map_centres[i]);
    weights.push_back(camera_weight);
  }
  SimilarityOptions robust;
  robust.huber = 2.5;
  return AlignSimilarity(from, to, weights, robust);
}

Pose MovePose(const Pose& cam_from_block, const Similarity& to_map) {
  const Eigen::Quaterniond rotation(cam_from_block.rotation().toRotationMatrix() * to_map.rotation.transpose());
  const Eigen::Vector3d centre = to_map(cam_from_block.Center());
  return Pose(rotation, -(rotation * centre));
}

}  // namespace parasight::reconstruction::detail
