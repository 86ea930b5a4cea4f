// parasight factorize MATRIX.txt --rank R: weighted low-rank factorization of a measurement
// matrix with missing entries, from random starts, as in the low-rank factorization literature.

#include <algorithm>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "commands.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/reconstruction/low_rank.h"
#include "progress.h"

namespace parasight::cli {
namespace {

struct FactorizeArgs {
  std::string matrix;
  int rank = 4;
  std::string solver = "varpro";
  int starts = 1;
  std::uint64_t seed = 0;
  bool json = false;
  bool affine = false;
  double reference = 0.0;
  double tolerance = 1e-5;
  int max_iterations = 0;
  int probes = reconstruction::VarProOptions().probes;
  bool no_core = false;
};

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t h = v.size() / 2;
  return v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

int RunFactorize(const FactorizeArgs& args) {
  Expected<std::string> text = io::ReadWholeFile(args.matrix);
  if (!text.ok()) {
    std::fprintf(stderr, "parasight factorize: cannot open %s\n", args.matrix.c_str());
    return kExitUsage;
  }
  Expected<io::MeasurementMatrix> matrix = io::ParseMeasurementMatrix(*text);
  if (!matrix.ok()) {
    std::fprintf(stderr, "parasight factorize: %s: %s\n", args.matrix.c_str(), matrix.status().ToString().c_str());
    return kExitUsage;
  }
  reconstruction::LowRankProblem problem;
  problem.values = matrix->values;
  problem.weights = matrix->observed;
  problem.rank = args.rank;
  problem.affine = args.affine;
  if (Status s = problem.Validate(); !s.ok()) {
    std::fprintf(stderr, "parasight factorize: %s\n", s.ToString().c_str());
    return kExitUsage;
  }

  std::vector<reconstruction::LowRankSummary> summaries;
  reconstruction::LowRankSummary best;
  Progress progress("factorize " + args.solver, args.starts, "starts");
  for (int k = 0; k < args.starts; ++k) {
    const std::uint64_t seed = args.seed + static_cast<std::uint64_t>(k);
    reconstruction::LowRankSummary summary;
    if (args.solver == "varpro") {
      reconstruction::VarProOptions options;
      if (args.max_iterations > 0) options.max_iterations = args.max_iterations;
      options.probes = args.probes;
      options.use_core = !args.no_core;
      (void)reconstruction::SolveFromRandomStart(problem, options, seed, &summary);
    } else {
      reconstruction::AlternationOptions options;
      options.seed = seed;
      if (args.max_iterations > 0) options.max_iterations = args.max_iterations;
      (void)reconstruction::AlternationSolver(options).Solve(problem, &summary);
    }
    if (summaries.empty() || (summary.IsSolutionUsable() && summary.final_cost < best.final_cost)) best = summary;
    summaries.push_back(summary);
    progress.Update(k + 1);
  }
  if (args.starts > 1 && !args.json) progress.Finish(args.starts);
  const double reference = args.reference > 0.0 ? args.reference : best.rms;
  int reaching = 0;
  std::vector<double> seconds, iterations;
  for (const auto& s : summaries) {
    if (s.IsSolutionUsable() && s.rms <= reference + args.tolerance) ++reaching;
    seconds.push_back(s.seconds);
    iterations.push_back(s.iterations);
  }
  double total_seconds = 0.0;
  for (double s : seconds) total_seconds += s;

  if (args.json) {
    std::printf("{\"matrix\": \"%s\", \"rows\": %d, \"cols\": %d, \"nnz\": %d, \"rank\": %d, \"affine\": %s, "
                "\"solver\": \"%s\", \"starts\": %d, \"seed\": %llu, \"rms\": %.9f, \"iterations\": %d, "
                "\"seconds\": %.6f, \"median_seconds_per_start\": %.6f, \"median_iterations\": %.1f, "
                "\"reference_rms\": %.9f, \"tolerance\": %g, \"starts_reaching_best\": %d, \"termination\": \"%s\", "
                "\"per_start\": [",
                args.matrix.c_str(), problem.rows(), problem.cols(), best.observed, args.rank,
                args.affine ? "true" : "false", args.solver.c_str(), args.starts,
                static_cast<unsigned long long>(args.seed), best.rms, best.iterations, total_seconds, Median(seconds),
                Median(iterations), reference, args.tolerance, reaching, reconstruction::TerminationTypeName(best.termination));
    for (std::size_t k = 0; k < summaries.size(); ++k) {
      std::printf("%s{\"seed\": %llu, \"rms\": %.9f, \"iterations\": %d, \"seconds\": %.6f, \"termination\": \"%s\"}",
                  k ? ", " : "", static_cast<unsigned long long>(args.seed + k), summaries[k].rms, summaries[k].iterations,
                  summaries[k].seconds, reconstruction::TerminationTypeName(summaries[k].termination));
    }
    std::printf("]}\n");
  } else {
    std::printf("rms %.6f over %d observed entries (%dx%d, rank %d%s, %s)\n", best.rms, best.observed, problem.rows(),
                problem.cols(), args.rank, args.affine ? " + translation" : "", args.solver.c_str());
    if (args.starts > 1) {
      std::printf("%d/%d starts within %g of %.6f; median %.3f s and %.0f iterations per start\n", reaching,
                  args.starts, args.tolerance, reference, Median(seconds), Median(iterations));
    }
    std::printf("%s\n", best.BriefReport().c_str());
  }
  return best.IsSolutionUsable() ? kExitOk : kExitFailure;
}

}  // namespace

Runner RegisterFactorize(CLI::App& app) {
  auto args = std::make_shared<FactorizeArgs>();
  CLI::App* sub = app.add_subcommand(
      "factorize",
      "Weighted low-rank factorization of a measurement matrix with missing entries.\n"
      "MATRIX.txt: first line `rows cols`, then one row per line, `nan` where missing\n"
      "(the format of ../shared/data/lrmf). Prints the RMS over observed entries, sqrt(sum r^2 / nnz).");
  sub->add_option("matrix", args->matrix, "matrix file")->required();
  sub->add_option("--rank", args->rank, "rank of the factorization")->capture_default_str()->check(CLI::Range(1, 64));
  sub->add_option("--solver", args->solver, "varpro (variable projection, default) or alternation (Poelman 3.4.2)")
      ->capture_default_str()->check(CLI::IsMember({"varpro", "alternation"}));
  sub->add_option("--starts", args->starts, "number of random starts")->capture_default_str()->check(CLI::Range(1, 100000));
  sub->add_option("--seed", args->seed, "seed of the first start (start k uses seed + k)")->capture_default_str();
  sub->add_flag("--affine", args->affine, "fit X ~ A S^T + t 1^T (rank columns plus a translation)");
  sub->add_option("--best", args->reference, "reference RMS for starts_reaching_best (default: the best start's)");
  sub->add_option("--tolerance", args->tolerance, "RMS tolerance for starts_reaching_best")->capture_default_str();
  sub->add_option("--max-iterations", args->max_iterations, "iteration limit per start (default: the solver's)");
  sub->add_option("--probes", args->probes,
                  "varpro: initial values tried per start by successive halving (1 = plain VarPro)")
      ->capture_default_str()->check(CLI::Range(1, 1024));
  sub->add_flag("--no-core", args->no_core,
                "varpro: solve the whole matrix from the start, not its most-seen columns first (for comparison)");
  sub->add_flag("--json", args->json, "print one JSON object: rms, nnz, iterations, seconds, starts_reaching_best, per_start");
  return [args] { return RunFactorize(*args); };
}

}  // namespace parasight::cli
