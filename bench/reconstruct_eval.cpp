// Windowed factorization + pasting + Ceres on the published dinosaur tracks (9.2 % fill, no
// intrinsics): cameras posed and their centres against centres.txt after a similarity alignment.
// Usage: PARASIGHT_SOURCE_DIR=$PWD bench_reconstruct_eval [--window W --overlap O --focal F]

#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>

#include "parasight/reconstruction/similarity.h"
#include "parasight/reconstruction/windowed.h"
#include "support/test_data.h"

using namespace parasight;
using namespace parasight::reconstruction;

int main(int argc, char** argv) {
  WindowedOptions options;
  double focal = 0;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (std::strcmp(argv[i], "--window") == 0) options.window = std::atoi(argv[i + 1]);
    if (std::strcmp(argv[i], "--overlap") == 0) options.overlap = std::atoi(argv[i + 1]);
    if (std::strcmp(argv[i], "--focal") == 0) focal = std::atof(argv[i + 1]);
    if (std::strcmp(argv[i], "--views") == 0) options.min_views_in_window = std::atoi(argv[i + 1]);
    if (std::strcmp(argv[i], "--max-rms") == 0) options.max_block_rms_px = std::atof(argv[i + 1]);
    if (std::strcmp(argv[i], "--principal-point") == 0) options.refiner.refine_principal_point = std::atoi(argv[i + 1]) != 0;
    if (std::strcmp(argv[i], "--huber") == 0) options.refiner.huber_px = std::atof(argv[i + 1]);
    if (std::strcmp(argv[i], "--threads") == 0) options.refiner.threads = std::atoi(argv[i + 1]);
    if (std::strcmp(argv[i], "--iterations") == 0) options.refiner.max_iterations = std::atoi(argv[i + 1]);
    if (std::strcmp(argv[i], "--outlier-factor") == 0) options.refiner.outlier_factor = std::atof(argv[i + 1]);
  }
  const std::string folder = parasight::testing::SharedDataPath("dinosaur");
  if (folder.empty()) {
    std::printf("../shared/data/dinosaur is absent; skipped\n");
    return 77;
  }
  std::ifstream in(folder + "/tracks.txt");
  std::vector<std::vector<double>> rows;
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::vector<double> values;
    for (std::string v; fields >> v;) values.push_back(v == "nan" ? std::nan("") : std::stod(v));
    rows.push_back(values);
  }
  const int tracks = static_cast<int>(rows.size());
  const int frames = static_cast<int>(rows.front().size() / 2);
  MeasurementBlock block;
  block.u = Eigen::MatrixXd::Zero(frames, tracks);
  block.v = Eigen::MatrixXd::Zero(frames, tracks);
  block.confidence = Eigen::MatrixXd::Zero(frames, tracks);
  for (int p = 0; p < tracks; ++p) {
    for (int f = 0; f < frames; ++f) {
      const double x = rows[static_cast<std::size_t>(p)][static_cast<std::size_t>(2 * f)];
      if (std::isnan(x)) continue;
      block.u(f, p) = x;
      block.v(f, p) = rows[static_cast<std::size_t>(p)][static_cast<std::size_t>(2 * f + 1)];
      block.confidence(f, p) = 1;
    }
  }
  // No intrinsics given: a generic guess (60 degrees across the width), refined by Ceres.
  Intrinsics guess = Intrinsics::FromFieldOfView(720, 576, 60);
  if (focal > 0) guess.fx = guess.fy = focal;
  options.search_focal = focal <= 0;
  WindowedSummary summary;
  const auto start = std::chrono::steady_clock::now();
  Expected<Reconstruction> r = ReconstructWindows(block, guess, options, &summary);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  for (const BlockReport& b : summary.blocks) {
    std::printf("  block %2d-%2d: %4d points, %s, rms %.2f px, %.2f s %s\n", b.first_frame, b.last_frame, b.points,
                b.accepted ? "pasted" : "REJECTED", b.rms_px, b.factorize_seconds, b.message.c_str());
  }
  if (!r.ok()) {
    std::printf("failed: %s\n", r.status().ToString().c_str());
    return 1;
  }
  std::ifstream centres_in(folder + "/centres.txt");
  std::vector<Eigen::Vector3d> truth;
  for (std::string line; std::getline(centres_in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::vector<double> v;
    for (double x; fields >> x;) v.push_back(x);
    truth.emplace_back(v[v.size() - 3], v[v.size() - 2], v[v.size() - 1]);
  }
  std::vector<Eigen::Vector3d> ours, theirs;
  for (int f = 0; f < frames; ++f) {
    if (!r->cam_from_world[static_cast<std::size_t>(f)]) continue;
    ours.push_back(r->cam_from_world[static_cast<std::size_t>(f)]->Center());
    theirs.push_back(truth[static_cast<std::size_t>(f)]);
  }
  Expected<Similarity> s = AlignSimilarity(ours, theirs);
  double sum = 0, worst = 0;
  for (std::size_t i = 0; i < ours.size(); ++i) {
    const double e = ((*s)(ours[i]) - theirs[i]).norm();
    sum += e * e;
    worst = std::max(worst, e);
  }
  std::printf("dinosaur from the published tracks: %d/%d cameras posed, %d points, reprojection RMS %.3f px "
              "(%d observations dropped), focal %.1f px (start %.1f)\n",
              summary.frames_posed, frames, summary.points, summary.refinement.final_rms_px, summary.refinement.dropped,
              r->intrinsics.fx, summary.start_focal);
  std::printf("camera centres after a similarity alignment: RMS %.3f %% of the radius, max %.3f %%\n",
              100 * std::sqrt(sum / static_cast<double>(ours.size())), 100 * worst);
  std::printf("time %.2f s (factorize %.2f, paste %.3f, refine %.2f)\n", seconds, summary.factorize_seconds,
              summary.paste_seconds, summary.refine_seconds);
  return 0;
}
