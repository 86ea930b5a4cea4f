#include "parasight/reconstruction/factorizer.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <chrono>
#include <cstdio>

namespace parasight::reconstruction {

bool FactorizerOptions::IsValid(std::string* error) const {
  if (starts < 1) {
    if (error) *error = "starts must be >= 1";
    return false;
  }
  return varpro.IsValid(error) && alternation.IsValid(error) && normalization.IsValid(error);
}

std::string FactorizationSummary::BriefReport() const {
  char line[192];
  std::snprintf(line, sizeof line, "; %s normalization: %s, sigma = %.3g %.3g %.3g; %.3f s in all",
                ProjectionModelName(normalization.model), NormalizationStatusName(normalization.status),
                normalization.singular_values(0), normalization.singular_values(1), normalization.singular_values(2),
                seconds);
  return decomposition.BriefReport() + line;
}

Expected<EuclideanReconstruction> FactorizeBlock(const MeasurementBlock& block, const FactorizerOptions& options,
                                                 FactorizationSummary* summary) {
  const auto start = std::chrono::steady_clock::now();
  FactorizationSummary s;
  auto done = [&]() {
    s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (summary) *summary = s;
  };
  std::string why;
  if (!options.IsValid(&why)) {
    done();
    return InvalidArgument(why);
  }
  if (Status v = block.Validate(); !v.ok()) {
    done();
    return v;
  }
  const LowRankProblem problem = block.ToAffineProblem();
  if (Status v = problem.Validate(); !v.ok()) {
    s.decomposition.message = v.message();
    done();
    return Status(StatusCode::kNumerical, "too few observations for a factorization: " + v.message());
  }
  LowRankSolution best;
  if (options.solver == DecompositionSolver::kAlternation) {
    best = AlternationSolver(options.alternation).Solve(problem, &s.decomposition);
    s.starts = 1;
  } else if (options.solver == DecompositionSolver::kWarmVarPro) {
    AlternationOptions warm = options.alternation;
    warm.max_iterations = std::min(warm.max_iterations, 5);
    LowRankSummary warm_summary;
    const LowRankSolution initial = AlternationSolver(warm).Solve(problem, &warm_summary);
    VarProOptions polish = options.varpro;
    polish.probes = 1;
    best = VarProSolver(polish).Solve(problem, initial, &s.decomposition);
    s.decomposition.iterations += warm_summary.iterations;
    s.starts = 1;
  } else {
    const MultiStartResult multi = SolveFromRandomStarts(problem, options.varpro, options.starts, options.seed);
    best = multi.best;
    s.decomposition = multi.best_summary;
    s.starts = options.starts;
  }
  if (!s.decomposition.IsSolutionUsable()) {
    done();
    return Status(StatusCode::kNumerical, "the weighted decomposition failed: " + s.decomposition.message);
  }
  std::vector<bool> dropped_tracks(static_cast<std::size_t>(block.points()), false);
  if (options.robust_rounds > 0) {
    // A bad track is usually bad as a whole (it slid along an edge or jumped to a look-alike), so
    // the unit of rejection is the column: its RMS image error against the block's robust scale.
    const int frames = block.frames();
    LowRankProblem trimmed = problem;
    VarProOptions polish = options.varpro;
    polish.probes = 1;
    std::vector<bool>& dropped = dropped_tracks;
    for (int round = 0; round < options.robust_rounds; ++round) {
      const Eigen::MatrixXd fitted = best.Reconstruct();
      std::vector<double> column_rms(static_cast<std::size_t>(block.points()), 0.0);
      std::vector<double> kept;
      for (int p = 0; p < block.points(); ++p) {
        double sum = 0;
        int count = 0;
        for (int f = 0; f < frames; ++f) {
          if (!(problem.weights(f, p) > 0)) continue;
          sum += std::pow(problem.values(f, p) - fitted(f, p), 2) + std::pow(problem.values(frames + f, p) - fitted(frames + f, p), 2);
          ++count;
        }
        column_rms[static_cast<std::size_t>(p)] = std::sqrt(sum / std::max(count, 1));
        if (!dropped[static_cast<std::size_t>(p)] && count > 0) kept.push_back(column_rms[static_cast<std::size_t>(p)]);
      }
      if (kept.size() < 8) break;
      std::nth_element(kept.begin(), kept.begin() + static_cast<std::ptrdiff_t>(kept.size() / 2), kept.end());
      const double sigma = 1.4826 * kept[kept.size() / 2];
      int newly = 0;
      for (int p = 0; p < block.points(); ++p) {
        if (dropped[static_cast<std::size_t>(p)] || !(column_rms[static_cast<std::size_t>(p)] > options.robust_k * sigma)) continue;
        dropped[static_cast<std::size_t>(p)] = true;
        trimmed.weights.col(p).setZero();
        ++newly;
      }
      if (newly == 0) break;
      LowRankSummary round_summary;
      LowRankSolution next = VarProSolver(polish).Solve(trimmed, best, &round_summary);
      if (!round_summary.IsSolutionUsable()) break;
      best = std::move(next);
      s.decomposition.iterations += round_summary.iterations;
      s.robust_rounds = round + 1;
    }
    s.robust_dropped_tracks = static_cast<int>(std::count(dropped.begin(), dropped.end(), true));
  }
  if (s.robust_dropped_tracks > 0) {
    // Normalize without the dropped tracks (their points would move the centroid, whose image
    // the paraperspective constraints use); they come back as NaN points.
    std::vector<Eigen::Index> kept_columns;
    for (int p = 0; p < block.points(); ++p) {
      if (!dropped_tracks[static_cast<std::size_t>(p)]) kept_columns.push_back(p);
    }
    LowRankSolution compact = best;
    compact.s.resize(static_cast<Eigen::Index>(kept_columns.size()), best.s.cols());
    MeasurementBlock kept_block;
    kept_block.u.resize(block.frames(), compact.s.rows());
    kept_block.v.resize(block.frames(), compact.s.rows());
    kept_block.confidence.resize(block.frames(), compact.s.rows());
    for (std::size_t k = 0; k < kept_columns.size(); ++k) {
      const auto c = static_cast<Eigen::Index>(k);
      compact.s.row(c) = best.s.row(kept_columns[k]);
      kept_block.u.col(c) = block.u.col(kept_columns[k]);
      kept_block.v.col(c) = block.v.col(kept_columns[k]);
      kept_block.confidence.col(c) = block.confidence.col(kept_columns[k]);
    }
    Expected<EuclideanReconstruction> kept_result =
        Normalize(AffineFactorization::FromSolution(compact), &kept_block, options.normalization, &s.normalization);
    done();
    if (!kept_result.ok()) return kept_result.status();
    EuclideanReconstruction full = *kept_result;
    full.points = Eigen::Matrix3Xd::Constant(3, block.points(), std::numeric_limits<double>::quiet_NaN());
    for (std::size_t k = 0; k < kept_columns.size(); ++k) full.points.col(kept_columns[k]) = kept_result->points.col(static_cast<Eigen::Index>(k));
    return full;
  }
  Expected<EuclideanReconstruction> result =
      Normalize(AffineFactorization::FromSolution(best), &block, options.normalization, &s.normalization);
  done();
  return result;
}

}  // namespace parasight::reconstruction
