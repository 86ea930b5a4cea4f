#pragma once
// One block, end to end: normalized observations -> weighted affine decomposition (VarPro by
// default, Poelman's alternation on request) -> metric normalization under a projection model ->
// cameras and points. Every solve returns a FactorizationSummary that the daemon streams.

#include <cstdint>
#include <string>

#include "parasight/reconstruction/low_rank.h"
#include "parasight/reconstruction/measurement_block.h"
#include "parasight/reconstruction/paraperspective.h"

namespace parasight::reconstruction {

// kVarPro: random starts with successive-halving probes (reaches the optimum at low fill).
// kAlternation: Poelman's method (3.4.2), the baseline.
// kWarmVarPro: Poelman's greedy initial block and extension (a few sweeps), then one VarPro
// trajectory from there: at the high fill of short windows of live tracks the alternation's start
// is already in the optimum's basin and this is several times faster than the probes.
enum class DecompositionSolver { kVarPro, kAlternation, kWarmVarPro };

struct FactorizerOptions {
  DecompositionSolver solver = DecompositionSolver::kVarPro;
  // VarPro random starts (each with its successive-halving probes, VarProOptions::probes); the
  // lowest cost wins. Default 1: the probes already make a start reliable.
  int starts = 1;
  std::uint64_t seed = 0;  // seed of the first start
  VarProOptions varpro;
  AlternationOptions alternation;
  NormalizationOptions normalization;
  // Robustness to bad tracks (a feature that slid along an edge, a mismatch): after the
  // decomposition, rounds that drop the tracks (columns) whose RMS error exceeds robust_k times
  // the robust scale of the others (1.4826 x their median) and solve again from the previous
  // solution. Default 0 (the plain weighted problem of eq. 92). The caller learns which tracks
  // were dropped from their errors; the block still has a point for each (least squares).
  int robust_rounds = 0;
  double robust_k = 3.0;

  bool IsValid(std::string* error) const;
};

struct FactorizationSummary {
  LowRankSummary decomposition;        // of the best start
  int starts = 0;
  int robust_rounds = 0;           // rejection rounds that dropped tracks
  int robust_dropped_tracks = 0;
  NormalizationSummary normalization;
  double seconds = 0.0;                // everything
  bool IsSolutionUsable() const {
    return decomposition.IsSolutionUsable() && normalization.IsSolutionUsable();
  }
  std::string BriefReport() const;
};

// `block` must be in normalized camera coordinates (MeasurementBlock::Normalized).
Expected<EuclideanReconstruction> FactorizeBlock(const MeasurementBlock& block, const FactorizerOptions& options,
                                                 FactorizationSummary* summary);

}  // namespace parasight::reconstruction
