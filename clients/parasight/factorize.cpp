// parasight factorize MATRIX.txt --rank R: weighted low-rank factorization of a measurement
// matrix with missing entries, from random starts, as in the low-rank factorization literature.
// With --model paraperspective|projective|depth-shape the matrix is image tracks (2 rows per
// frame) and one block of shape and motion is recovered by that method (Poelman 2.3, 4.1).

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "commands.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/reconstruction/factorizer.h"
#include "parasight/reconstruction/low_rank.h"
#include "parasight/reconstruction/measurement_block.h"
#include "parasight/reconstruction/projective.h"
#include "parasight/reconstruction/windowed.h"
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
  // --model: a block of shape and motion from image tracks instead of a low-rank factorization.
  std::string model = "low-rank";
  std::string calib;
  double focal = 0.0;
  std::string image_size;  // WxH
  std::string out;
};

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t h = v.size() / 2;
  return v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

// Perspective reprojection RMS (pixels, over the observed entries) of a Euclidean block.
double PixelRms(const reconstruction::EuclideanReconstruction& recon, const reconstruction::MeasurementBlock& pixels,
                const Intrinsics& k) {
  double sum = 0.0;
  int count = 0;
  for (int f = 0; f < pixels.frames(); ++f) {
    const Pose& pose = recon.cam_from_world[static_cast<std::size_t>(f)];
    for (int p = 0; p < pixels.points(); ++p) {
      if (!(pixels.confidence(f, p) > 0) || !recon.points.col(p).allFinite()) continue;
      const Eigen::Vector3d x = pose * Eigen::Vector3d(recon.points.col(p));
      // Through the camera's lens (a --calib may have one); a point behind the camera counts as 1e6 px.
      const Eigen::Vector2d d = x.z() > 0 ? Eigen::Vector2d(k.Project(x) - Eigen::Vector2d(pixels.u(f, p), pixels.v(f, p)))
                                          : Eigen::Vector2d(1e6, 1e6);
      sum += d.squaredNorm();
      count += 2;
    }
  }
  return count > 0 ? std::sqrt(sum / count) : 0.0;
}

struct ModelResult {
  Expected<reconstruction::EuclideanReconstruction> recon = Status(StatusCode::kInternal, "not run");
  double rms_px = std::numeric_limits<double>::infinity();
  // What a focal-length search minimises: rms_px, or for a projective block refused as
  // inconsistent the RMS its Euclidean block had (a wrong focal length makes it so).
  double score_px = std::numeric_limits<double>::infinity();
  std::string detail;  // how the method's stages went
};

ModelResult SolveModel(const std::string& model, const reconstruction::MeasurementBlock& pixels, const Intrinsics& k) {
  ModelResult result;
  Expected<reconstruction::MeasurementBlock> normalized = pixels.Normalized(k);
  if (!normalized.ok()) {
    result.recon = normalized.status();
    return result;
  }
  reconstruction::FactorizerOptions start;
  reconstruction::FactorizationSummary fs;
  if (model == "paraperspective") {
    result.recon = reconstruction::FactorizeBlock(*normalized, start, &fs);
    if (result.recon.ok() && !fs.IsSolutionUsable()) result.recon = Status(StatusCode::kNumerical, fs.BriefReport());
    result.detail = fs.BriefReport();
  } else {
    reconstruction::ProjectiveOptions options;
    options.parametrization = model == "depth-shape" ? reconstruction::ProjectiveParametrization::kDepthShape
                                                     : reconstruction::ProjectiveParametrization::kFull;
    reconstruction::ProjectiveSummary ps;
    result.recon = reconstruction::FactorizeBlockProjective(*normalized, start, options, &ps, &fs);
    char text[256];
    std::snprintf(text, sizeof text, "%s, %s: start %.3f px, projective %.3f px after %d iterations, euclidean %.3f px",
                  reconstruction::ProjectiveStatusName(ps.status), reconstruction::ProjectiveParametrizationName(ps.parametrization),
                  ps.initial_rms * k.fx, ps.projective_rms * k.fx, ps.iterations, ps.euclidean_rms * k.fx);
    result.detail = text;
    if (ps.status == reconstruction::ProjectiveStatus::kInconsistent) result.score_px = ps.euclidean_rms * k.fx;
  }
  if (result.recon.ok()) result.score_px = result.rms_px = PixelRms(*result.recon, pixels, k);
  return result;
}

int RunFactorizeModel(const FactorizeArgs& args, const io::MeasurementMatrix& matrix) {
  const auto start_time = std::chrono::steady_clock::now();
  if (matrix.values.rows() % 2 != 0 || matrix.values.rows() < 4) {
    std::fprintf(stderr, "parasight factorize: --model wants image tracks, two rows (x, y) per frame and at least two frames; %s has %d rows\n",
                 args.matrix.c_str(), static_cast<int>(matrix.values.rows()));
    return kExitUsage;
  }
  const int frames = static_cast<int>(matrix.values.rows() / 2), points = static_cast<int>(matrix.values.cols());
  reconstruction::MeasurementBlock pixels;
  pixels.u = Eigen::MatrixXd::Zero(frames, points);
  pixels.v = Eigen::MatrixXd::Zero(frames, points);
  pixels.confidence = Eigen::MatrixXd::Zero(frames, points);
  double max_x = 0, max_y = 0;
  for (int f = 0; f < frames; ++f) {
    for (int p = 0; p < points; ++p) {
      if (matrix.observed(2 * f, p) <= 0 || matrix.observed(2 * f + 1, p) <= 0) continue;
      pixels.u(f, p) = matrix.values(2 * f, p);
      pixels.v(f, p) = matrix.values(2 * f + 1, p);
      pixels.confidence(f, p) = 1.0;
      max_x = std::max(max_x, pixels.u(f, p));
      max_y = std::max(max_y, pixels.v(f, p));
    }
  }
  Intrinsics k;
  std::string focal_choice;
  if (!args.calib.empty()) {
    Expected<Intrinsics> parsed = io::ReadOpenCvCalibration(args.calib);
    if (!parsed.ok()) {
      std::fprintf(stderr, "parasight factorize: %s: %s\n", args.calib.c_str(), parsed.status().message().c_str());
      return kExitUsage;
    }
    k = *parsed;
    focal_choice = "from " + args.calib;
  } else {
    int width = static_cast<int>(std::ceil(max_x)) + 1, height = static_cast<int>(std::ceil(max_y)) + 1;
    if (!args.image_size.empty() && std::sscanf(args.image_size.c_str(), "%dx%d", &width, &height) != 2) {
      std::fprintf(stderr, "parasight factorize: --image-size wants WxH, got %s\n", args.image_size.c_str());
      return kExitUsage;
    }
    k = Intrinsics::FromFieldOfView(width, height, 50.0);
    if (args.focal > 0) {
      k.fx = k.fy = args.focal;
      focal_choice = "given";
    }
  }
  ModelResult best;
  if (!args.calib.empty() || args.focal > 0) {
    best = SolveModel(args.model, pixels, k);
  } else {
    // No focal length given: the one whose Euclidean block reprojects best, first among 1/2 to 8
    // times a 50-degree guess (steps of sqrt 2), then by golden-section search between the best
    // one's neighbours (on the logarithm of the focal length).
    const Intrinsics guess = k;
    auto at = [&](double focal) {
      Intrinsics candidate = guess;
      candidate.fx = candidate.fy = focal;
      return SolveModel(args.model, pixels, candidate);
    };
    const std::vector<double> factors = reconstruction::WindowedOptions().focal_search_factors;  // the mapper's
    std::vector<double> scores;
    for (double factor : factors) scores.push_back(at(guess.fx * factor).score_px);
    const auto best_index = static_cast<std::size_t>(std::min_element(scores.begin(), scores.end()) - scores.begin());
    double lo = std::log(guess.fx * factors[best_index == 0 ? 0 : best_index - 1]);
    double hi = std::log(guess.fx * factors[std::min(best_index + 1, factors.size() - 1)]);
    const double golden = 0.5 * (std::sqrt(5.0) - 1.0);
    double a = hi - golden * (hi - lo), b = lo + golden * (hi - lo);
    double score_a = at(std::exp(a)).score_px, score_b = at(std::exp(b)).score_px;
    for (int i = 0; i < 16 && std::isfinite(scores[best_index]); ++i) {
      if (score_a <= score_b) {
        hi = b;
        b = a;
        score_b = score_a;
        a = hi - golden * (hi - lo);
        score_a = at(std::exp(a)).score_px;
      } else {
        lo = a;
        a = b;
        score_a = score_b;
        b = lo + golden * (hi - lo);
        score_b = at(std::exp(b)).score_px;
      }
    }
    const double focal = std::isfinite(scores[best_index]) ? std::exp(0.5 * (lo + hi)) : guess.fx;
    k.fx = k.fy = focal;
    best = SolveModel(args.model, pixels, k);
    focal_choice = "searched: the best-reprojecting between 1/2 and 8 times a 50-degree guess; give --focal or --calib to fix it";
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_time).count();
  const bool ok = best.recon.ok();
  if (ok && !args.out.empty()) {
    std::vector<io::StampedPose> poses;
    for (int f = 0; f < frames; ++f) poses.push_back({static_cast<double>(f), best.recon->cam_from_world[static_cast<std::size_t>(f)]});
    std::vector<io::ColouredPoint> cloud;
    for (int p = 0; p < points; ++p) {
      if (best.recon->points.col(p).allFinite()) cloud.push_back({best.recon->points.col(p), 255, 255, 255});
    }
    if (Status s = io::EnsureDirectory(args.out); !s.ok()) {
      std::fprintf(stderr, "parasight factorize: %s\n", s.ToString().c_str());
      return kExitFailure;
    }
    for (const auto& [name, content] : {std::pair<std::string, std::string>{"poses.tum", io::FormatTum(poses)}, {"points.ply", io::FormatPly(cloud)}}) {
      if (Status s = io::WriteFileAtomically(args.out + "/" + name, content); !s.ok()) {
        std::fprintf(stderr, "parasight factorize: %s\n", s.ToString().c_str());
        return kExitFailure;
      }
    }
  }
  const std::string message = ok ? best.detail : best.recon.status().message();
  if (args.json) {
    std::printf("{\"matrix\": %s, \"model\": \"%s\", \"frames\": %d, \"points\": %d, \"observed\": %.4f, \"ok\": %s, "
                "\"rms_px\": %.6f, \"focal_px\": %.3f, \"principal_point\": [%.3f, %.3f], \"focal_choice\": %s, "
                "\"detail\": %s, \"seconds\": %.6f}\n",
                io::JsonString(args.matrix).c_str(), args.model.c_str(), frames, points, pixels.FillFraction(), ok ? "true" : "false",
                ok ? best.rms_px : 0.0, k.fx, k.cx, k.cy, io::JsonString(focal_choice).c_str(), io::JsonString(message).c_str(), seconds);
  } else {
    std::printf("%s block: %d frames x %d points, %.1f %% observed\n", args.model.c_str(), frames, points, 100 * pixels.FillFraction());
    std::printf("focal length %.1f px (%s), principal point (%.1f, %.1f)\n", k.fx, focal_choice.c_str(), k.cx, k.cy);
    if (ok) {
      std::printf("reprojection RMS %.3f px (perspective, over the observed entries)\n%s\n", best.rms_px, message.c_str());
    } else {
      std::printf("no block: %s\n", message.c_str());
    }
    std::printf("%.3f s%s\n", seconds, ok && !args.out.empty() ? (" -> " + args.out).c_str() : "");
  }
  return ok ? kExitOk : kExitFailure;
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
  if (args.model != "low-rank") return RunFactorizeModel(args, *matrix);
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
      "(the format of ../shared/data/lrmf). Prints the RMS over observed entries, sqrt(sum r^2 / nnz).\n"
      "With --model paraperspective|projective|depth-shape the rows are image tracks (x, y per frame) and\n"
      "one block of camera motion and scene shape is recovered from them.");
  sub->add_option("matrix", args->matrix, "matrix file")->required();
  sub->add_option("--rank", args->rank, "rank of the factorization")->capture_default_str()->check(CLI::Range(1, 64));
  sub->add_option("--solver", args->solver, "varpro (variable projection, default) or alternation (Poelman 3.4.2)")
      ->capture_default_str()->check(CLI::IsMember({"varpro", "alternation"}));
  sub->add_option("--starts", args->starts, "number of random starts")->capture_default_str()->check(CLI::Range(1, 100000));
  sub->add_option("--seed", args->seed, "seed of the first start (start k uses seed + k)")->capture_default_str();
  sub->add_flag("--affine", args->affine, "fit X ~ A S^T + t 1^T (rank columns plus a translation)");
  sub->add_option("--best", args->reference,
                  "reference RMS for starts_reaching_best (default: the best start's)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--tolerance", args->tolerance, "RMS tolerance for starts_reaching_best")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--max-iterations", args->max_iterations,
                  "iteration limit per start (default: the solver's)")
      ->check(CLI::Range(1, 1000000));
  sub->add_option("--probes", args->probes,
                  "varpro: initial values tried per start by successive halving (1 = plain VarPro)")
      ->capture_default_str()->check(CLI::Range(1, 1024));
  sub->add_flag("--no-core", args->no_core,
                "varpro: solve the whole matrix from the start, not its most-seen columns first (for comparison)");
  sub->add_flag("--json", args->json, "print one JSON object: rms, nnz, iterations, seconds, starts_reaching_best, per_start");
  sub->add_option("--model", args->model,
                  "low-rank (default: the options above), or shape and motion from image tracks (MATRIX: rows 2f and "
                  "2f+1 are frame f's x and y in pixels, as ../shared/data/lrmf/dino_trimmed.txt): paraperspective "
                  "(Poelman 2.3), projective or depth-shape (4.1; started from the paraperspective block)")
      ->capture_default_str()
      ->check(CLI::IsMember({"low-rank", "paraperspective", "projective", "depth-shape"}));
  sub->add_option("--calib", args->calib, "--model: OpenCV calibration YAML of the camera (else --focal, or a search)")
      ->check(CLI::ExistingFile);
  sub->add_option("--focal", args->focal,
                  "--model: focal length in pixels (default: searched, 1/2 to 8 times a 50-degree guess, the best-reprojecting)")
      ->check(CLI::PositiveNumber);
  sub->add_option("--image-size", args->image_size,
                  "--model: WxH of the images, for the principal point at their centre (default: the tracks' extent)");
  sub->add_option("--out", args->out, "--model: write poses.tum (camera-to-world, time = frame index) and points.ply here");
  return [args] { return RunFactorize(*args); };
}

}  // namespace parasight::cli
