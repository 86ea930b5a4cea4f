// Poelman chapter 4.4 on the synthetic protocol of 2.5 (tests/reconstruction/synthetic_sfm.h):
// shape and motion error against the object's distance and the image noise, for the paraperspective
// block, the projective factorization started from it with the plain normalization (sigma = 1,
// Figure 32) and with the weight of 4.1.5 (Figure 33), and the depth-shape formulation (4.1.3,
// 4.4.1.3). One CSV row per solve; scripts/plot_projective.py makes the table of docs/.
//
//   bench_projective_protocol [--quick] > projective.csv

#include <chrono>
#include <cstdio>
#include <cstring>
#include <limits>
#include <vector>

#include "parasight/reconstruction/projective.h"
#include "synthetic_sfm.h"

using namespace parasight::reconstruction;
using parasight::Expected;

namespace {

void Print(const char* experiment, const char* method, const testing::SequenceOptions& o, const testing::SyntheticSequence& seq,
           const Expected<EuclideanReconstruction>& result, double rms, double euclidean_rms, const char* status, double sigma, int iterations,
           double seconds) {
  const double nan = std::numeric_limits<double>::quiet_NaN();
  testing::Errors e{};
  if (result.ok()) {
    e = testing::Measure(seq, *result);
    // As the thesis's figures: the better member of the depth-reversal pair.
    const testing::Errors mirrored = testing::Measure(seq, testing::Mirrored(*result));
    if (mirrored.shape < e.shape) e = mirrored;
  }
  std::printf("%s,%s,%g,%g,%u,%.6g,%.6g,%.6g,%.6g,%s,%.4g,%d,%.4f\n", experiment, method, o.depth, o.noise_pixels, o.seed,
              result.ok() ? e.rotation_radians * 180.0 / M_PI : nan, result.ok() ? e.shape : nan, rms * seq.focal_pixels, euclidean_rms * seq.focal_pixels, status,
              sigma, iterations, seconds);
  std::fflush(stdout);
}

void Rows(const char* experiment, const testing::SequenceOptions& o) {
  const testing::SyntheticSequence seq = testing::MakeSequence(o);
  FactorizationSummary start_summary;
  const auto t0 = std::chrono::steady_clock::now();
  const Expected<EuclideanReconstruction> start = FactorizeBlock(seq.block, FactorizerOptions{}, &start_summary);
  const double start_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  Print(experiment, "paraperspective", o, seq, start, start_summary.decomposition.rms, start_summary.normalization.reprojection_rms, NormalizationStatusName(start_summary.normalization.status),
        std::numeric_limits<double>::quiet_NaN(), start_summary.decomposition.iterations, start_seconds);
  if (!start.ok()) return;
  struct Variant {
    const char* name;
    ProjectiveParametrization parametrization;
    double sigma;
  };
  for (const Variant& v : {Variant{"projective-sigma1", ProjectiveParametrization::kFull, 1.0},
                           Variant{"projective", ProjectiveParametrization::kFull, -1.0},
                           Variant{"depth-shape", ProjectiveParametrization::kDepthShape, -1.0}}) {
    ProjectiveOptions options;
    options.parametrization = v.parametrization;
    options.sigma = v.sigma;
    ProjectiveSummary summary;
    const Expected<ProjectiveFactorization> pf = DecomposeProjective(seq.block, ProjectiveFromEuclidean(*start), options, &summary);
    const Expected<EuclideanReconstruction> result =
        pf.ok() ? NormalizeProjective(seq.block, *pf, options, &summary) : Expected<EuclideanReconstruction>(pf.status());
    Print(experiment, v.name, o, seq, result, summary.projective_rms, summary.euclidean_rms, ProjectiveStatusName(summary.status), summary.sigma,
          summary.iterations, summary.seconds);
  }
  // The comparison the thesis draws in 4.2: the same decomposition from a start that knows nothing
  // of the scene (identity cameras, points on their first rays).
  ProjectiveOptions options;
  options.max_iterations = 300;
  ProjectiveSummary summary;
  const Expected<ProjectiveFactorization> pf = DecomposeProjective(seq.block, RaysProjectiveStart(seq.block, 0.05, o.seed), options, &summary);
  const Expected<EuclideanReconstruction> result =
      pf.ok() ? NormalizeProjective(seq.block, *pf, options, &summary) : Expected<EuclideanReconstruction>(pf.status());
  Print(experiment, "projective-rays", o, seq, result, summary.projective_rms, summary.euclidean_rms, ProjectiveStatusName(summary.status),
        summary.sigma, summary.iterations, summary.seconds);
}

}  // namespace

int main(int argc, char** argv) {
  const bool quick = argc > 1 && std::strcmp(argv[1], "--quick") == 0;
  if (argc > 1 && !quick) {
    std::fprintf(stderr, "usage: bench_projective_protocol [--quick] > projective.csv\n");
    return 2;
  }
  std::printf("experiment,method,depth,noise_px,seed,rotation_deg,shape,rms_px,euclidean_rms_px,status,sigma,iterations,seconds\n");
  const unsigned seeds = quick ? 1 : 3;
  const std::vector<double> depths = quick ? std::vector<double>{3, 60} : std::vector<double>{3, 4, 5, 7, 10, 15, 20, 30, 45, 60};
  const std::vector<double> noises = quick ? std::vector<double>{1} : std::vector<double>{1, 3};
  for (double noise : noises) {
    for (double depth : depths) {
      for (unsigned seed = 0; seed < seeds; ++seed) {
        testing::SequenceOptions o;
        o.depth = depth;
        o.noise_pixels = noise;
        o.seed = seed;
        Rows("depth", o);
      }
    }
  }
  // Speed: a mapper-sized block, 40 frames x 400 tracks, 70 % filled, at distance 5.
  for (unsigned seed = 0; seed < seeds; ++seed) {
    testing::SequenceOptions o;
    o.frames = 40;
    o.points = 400;
    o.fill = 0.7;
    o.depth = 5.0;
    o.noise_pixels = 0.5;
    o.seed = seed;
    Rows("speed", o);
  }
  return 0;
}
