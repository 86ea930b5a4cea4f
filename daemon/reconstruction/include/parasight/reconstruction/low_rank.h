#pragma once
// Weighted low-rank factorization with missing data:
//
//   minimize  sum_ij  w_ij^2 (X_ij - u_i . v_j)^2           (generic rank r:  X ~ U V^T)
//   minimize  sum_ij  w_ij^2 (X_ij - a_i . s_j - t_i)^2      (affine:  X ~ A S^T + t 1^T)
//
// w_ij = 0 marks a missing entry. With w = Poelman's confidences gamma and X his measurement
// matrix this is eq. (92); the affine form with rank 3 is paraperspective's decomposition
// W = M S + T 1^T. Two solvers:
//
//  - VarProSolver (the default): variable projection. The per-column factor V (or S) is
//    eliminated in closed form (a small weighted least squares per column), U = [A t] is the only
//    iterate; Levenberg-Marquardt on the reduced residual with the Ruhe-Wedin "RW2" Jacobian
//    (the projected Jacobian without the second-order term), damped steps, and a QR retraction
//    of A after each accepted step (the cost depends on U only through span(A) and t mod A).
//  - AlternationSolver: Poelman's method (thesis 3.4.2): a greedy fully observed initial block,
//    extended one row or column at a time, then alternating least squares over rows and columns.
//
// Threading: the solvers hold no state between calls; Solve() is safe to call from several
// threads on different problems.

#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/status.h"

namespace parasight::reconstruction {

struct LowRankProblem {
  Eigen::MatrixXd values;   // m x n; entries with zero weight are ignored (may be NaN)
  Eigen::MatrixXd weights;  // m x n, >= 0; 0 = missing
  int rank = 3;             // columns of A (generic: of U)
  bool affine = false;      // add a free translation column t (X ~ A S^T + t 1^T)

  int rows() const { return static_cast<int>(values.rows()); }
  int cols() const { return static_cast<int>(values.cols()); }
  // Observed entries.
  int ObservedCount() const;
  // Checks sizes, finiteness of observed values, and that every row and column has enough
  // observations for the factors to be determined (rank + affine per column and per row).
  Status Validate() const;
};

struct LowRankSolution {
  Eigen::MatrixXd a;   // m x rank (generic: U)
  Eigen::VectorXd t;   // m (affine only; empty otherwise)
  Eigen::MatrixXd s;   // n x rank (generic: V)
  // a_i . s_j + t_i
  Eigen::MatrixXd Reconstruct() const;
};

enum class TerminationType { kConvergence, kNoConvergence, kFailure };
const char* TerminationTypeName(TerminationType type);

struct LowRankSummary {
  std::string solver;              // "varpro" or "alternation"
  TerminationType termination = TerminationType::kFailure;
  std::string message;
  int iterations = 0;              // accepted plus rejected steps (varpro) or sweeps (alternation)
  double initial_cost = 0.0;       // 0.5 sum w^2 r^2 at the start
  double final_cost = 0.0;
  double rms = 0.0;                // sqrt(sum w^2 r^2 / observed count)
  int observed = 0;
  double seconds = 0.0;

  bool IsSolutionUsable() const { return termination != TerminationType::kFailure; }
  std::string BriefReport() const;
};

// Cost 0.5 sum w^2 (X - reconstruction)^2 over observed entries.
double WeightedCost(const LowRankProblem& problem, const LowRankSolution& solution);
// sqrt(sum w^2 r^2 / observed count).
double WeightedRms(const LowRankProblem& problem, const LowRankSolution& solution);

enum class VarProJacobian {
  kRuheWedin2,    // Kaufman's approximation ("RW2"): the projected Jacobian only
  kGolubPereyra,  // the full Jacobian of the reduced residual ("RW1"): adds a residual-scaled term
};

struct VarProOptions {
  // Which Jacobian of the reduced residual builds the Gauss-Newton matrix. Default RW2: on
  // dino_trimmed at rank 4 it reached the optimum from as many random starts as the full one
  // (see the factorization issue's note) at half the cost per iteration.
  VarProJacobian jacobian = VarProJacobian::kRuheWedin2;
  // Maximum LM iterations (accepted and rejected steps). Default 500: dino_trimmed at rank 4
  // converges in 30-150; more only helps starts that crawl.
  int max_iterations = 500;
  // Stop when an accepted step reduces the cost by less than this fraction. Default 1e-12, so
  // the RMS is converged to far better than the 1e-5 used to compare with published optima.
  double function_tolerance = 1e-12;
  // Stop when the largest gradient entry is below this times the cost. Default 1e-14.
  double gradient_tolerance = 1e-14;
  // Initial damping relative to the mean diagonal of the Gauss-Newton matrix. Default 1e-4.
  double initial_damping = 1e-4;
  // Damping is multiplied by `damping_decrease` after an accepted step and by
  // `damping_increase` after a rejected one.
  double damping_decrease = 0.1;
  double damping_increase = 10.0;
  // Random starts (SolveFromRandomStart) draw `probes` initial values and run successive
  // halving: every survivor runs `probe_iterations` iterations, the better half is kept, the
  // budget grows by `probe_growth`, until one is left, which then runs to convergence. The cost
  // after a few iterations predicts the basin well. Defaults 16, 8, 1.5: on dino_trimmed at
  // rank 4, 79 of 80 starts reached the best-known optimum (a single trajectory per start with
  // the same initial values: 9 of 20). probes = 1 is plain VarPro.
  int probes = 16;
  int probe_iterations = 8;
  double probe_growth = 1.5;
  // Random starts on a matrix whose columns are seen very unequally (dino.txt: 2300 of its 4983
  // tracks span 2 frames, 336 span 7 or more) first solve a core: the most-seen columns, down to
  // the largest observation count that still leaves every row `core_row_observations`
  // observations (0: 4 times the width of U = [A t]). The probes and halving run on the core,
  // then the whole matrix starts from the core's motion. The core has fewer poor minima: on
  // dino.txt a single trajectory reached the optimum from 12 of 20 starts with it, 4 of 20
  // without. Only for matrices seen unequally: not used when the core's least-seen column is
  // seen fewer than `core_min_count_ratio` times as often as the median column, or the core
  // would keep at least `core_max_fraction` of the columns (so fully and evenly observed
  // matrices, random fill included, are solved whole), or with use_core false.
  bool use_core = true;
  int core_row_observations = 0;
  double core_min_count_ratio = 2.0;
  double core_max_fraction = 0.9;
  // Ridge added to each column's normal equations, relative to their trace, so that columns
  // seen barely `rank` times stay solvable. Default 1e-12 (does not move the optimum).
  double column_ridge = 1e-12;

  bool IsValid(std::string* error) const;
};

class VarProSolver {
 public:
  explicit VarProSolver(VarProOptions options = {});
  // Starts from `initial.a` (and `initial.t` when affine); `initial.s` is ignored (eliminated).
  LowRankSolution Solve(const LowRankProblem& problem, const LowRankSolution& initial,
                        LowRankSummary* summary) const;

 private:
  VarProOptions options_;
};

struct AlternationOptions {
  // Sweeps (rows then columns) after the initial block and its extension. Default 100, as in
  // the thesis (3.4.2); at low fill the method crawls, so more rarely changes the outcome.
  int max_iterations = 100;
  // Stop when a sweep reduces the cost by less than this fraction. Default 1e-10.
  double function_tolerance = 1e-10;
  // Use the greedy fully observed initial block and row/column extension (3.4.2). Default
  // true; false starts every row and column from random values instead.
  bool greedy_initialization = true;
  // Seed of the random values the initial block starts from. Default 0.
  std::uint64_t seed = 0;

  bool IsValid(std::string* error) const;
};

class AlternationSolver {
 public:
  explicit AlternationSolver(AlternationOptions options = {});
  LowRankSolution Solve(const LowRankProblem& problem, LowRankSummary* summary) const;

 private:
  AlternationOptions options_;
};

// A random starting point: Gaussian entries for A, except that the translation direction starts
// at the rows' weighted means (the image of the centroid, Poelman eq. 49): t for the affine form,
// the last column of A for the generic one. Pixel measurements are dominated by that direction,
// and starting it at random sent most trajectories into poor minima.
LowRankSolution RandomInitialization(const LowRankProblem& problem, std::uint64_t seed);

// One random start of the default solver: VarPro with successive-halving probes (see
// VarProOptions::probes) from initial values drawn from `seed`, on the core of the matrix first
// when it has one (VarProOptions::use_core).
LowRankSolution SolveFromRandomStart(const LowRankProblem& problem, const VarProOptions& options,
                                     std::uint64_t seed, LowRankSummary* summary);

// The columns of VarProOptions' core (increasing order), or all columns when the matrix has no
// core worth solving first.
std::vector<int> CoreColumns(const LowRankProblem& problem, const VarProOptions& options);

// Runs SolveFromRandomStart from `starts` seeds (seed, seed+1, ...).
struct MultiStartResult {
  LowRankSolution best;
  LowRankSummary best_summary;
  std::vector<LowRankSummary> starts;
  // Starts whose RMS is within `tolerance` of `reference` (the best found when reference <= 0).
  int CountReaching(double reference, double tolerance) const;
};
MultiStartResult SolveFromRandomStarts(const LowRankProblem& problem, const VarProOptions& options,
                                       int starts, std::uint64_t seed);

}  // namespace parasight::reconstruction
