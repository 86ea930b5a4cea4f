// Live pose: our through-the-lens resection against OpenCV's solvePnP on the same points, the same
// starting pose (the previous frame's, perturbed as a handheld camera moves in 1/30 s), same run.
// Usage: bench_resection_eval [--trials N] [--points M]

#include <chrono>
#include <cstdio>
#include <cstring>
#include <random>
#include <vector>

#include <Eigen/Geometry>
#include <opencv2/calib3d.hpp>
#include <opencv2/core/eigen.hpp>

#include "parasight/reconstruction/resection.h"

namespace {

using namespace parasight;
using Clock = std::chrono::steady_clock;

struct Trial {
  Pose truth, start;
  reconstruction::ResectionProblem problem;
};

Trial MakeTrial(std::mt19937& random, const Intrinsics& k, int count, double noise_px, double outliers) {
  std::uniform_real_distribution<double> unit(-1, 1);
  std::normal_distribution<double> noise(0, noise_px);
  Trial t;
  const Eigen::Vector3d eye(4 + unit(random), -3 + unit(random), 2 + 0.5 * unit(random));
  t.truth = Pose::CamFromWorldLookAt(eye, {0.3 * unit(random), 0.3 * unit(random), 0.5}, {0, 0, 1});
  const Eigen::Quaterniond turn(Eigen::AngleAxisd(1.0 * M_PI / 180, Eigen::Vector3d(unit(random), unit(random), unit(random)).normalized()));
  t.start = Pose(turn * t.truth.rotation(), t.truth.translation() + 0.03 * Eigen::Vector3d(unit(random), unit(random), unit(random)));
  while (static_cast<int>(t.problem.points.size()) < count) {
    const Eigen::Vector3d p(2 * unit(random), 2 * unit(random), 1 + unit(random));
    const Eigen::Vector3d c = t.truth.rotation() * p + t.truth.translation();
    if (c.z() < 0.5) continue;
    Eigen::Vector2d pixel = k.Project(c) + Eigen::Vector2d(noise(random), noise(random));
    if (pixel.x() < 0 || pixel.y() < 0 || pixel.x() > k.width - 1 || pixel.y() > k.height - 1) continue;
    if (0.5 + 0.5 * unit(random) < outliers) pixel += Eigen::Vector2d(20 * unit(random), 20 * unit(random));
    t.problem.points.push_back(p);
    t.problem.pixels.push_back(pixel);
  }
  return t;
}

struct Tally {
  std::vector<double> us, centre_mm, degrees;
  void Add(double micros, const Pose& estimate, const Pose& truth) {
    us.push_back(micros);
    centre_mm.push_back(1000 * (estimate.Center() - truth.Center()).norm());
    degrees.push_back(RotationAngleBetween(estimate.rotation(), truth.rotation()) * 180 / M_PI);
  }
  static double Median(std::vector<double> v) {
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
    return v[v.size() / 2];
  }
  void Print(const char* who) const {
    std::printf("    %-34s %8.1f us/frame  centre error median %.2f mm  rotation error median %.4f deg\n", who, Median(us),
                Median(centre_mm), Median(degrees));
  }
};

Pose FromRvecTvec(const cv::Mat& rvec, const cv::Mat& tvec) {
  cv::Mat R;
  cv::Rodrigues(rvec, R);
  Eigen::Matrix3d r;
  cv::cv2eigen(R, r);
  return Pose(r, Eigen::Vector3d(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2)));
}

void Run(int trials, int points, double outliers) {
  const Intrinsics k = Intrinsics::FromFieldOfView(640, 480, 60);
  cv::Mat K;
  cv::eigen2cv(k.K(), K);
  std::mt19937 random(17);
  Tally ours, pnp, ransac;
  for (int i = 0; i < trials; ++i) {
    const Trial t = MakeTrial(random, k, points, 0.5, outliers);
    auto start = Clock::now();
    Expected<reconstruction::ResectionSummary> r = reconstruction::Resect(t.problem, k, t.start);
    ours.Add(std::chrono::duration<double, std::micro>(Clock::now() - start).count(), r->cam_from_world, t.truth);

    std::vector<cv::Point3d> object;
    std::vector<cv::Point2d> image;
    for (std::size_t j = 0; j < t.problem.points.size(); ++j) {
      object.emplace_back(t.problem.points[j].x(), t.problem.points[j].y(), t.problem.points[j].z());
      image.emplace_back(t.problem.pixels[j].x(), t.problem.pixels[j].y());
    }
    const Eigen::AngleAxisd aa(t.start.rotation());
    const Eigen::Vector3d rv = aa.angle() * aa.axis();
    cv::Mat rvec = (cv::Mat_<double>(3, 1) << rv.x(), rv.y(), rv.z());
    cv::Mat tvec = (cv::Mat_<double>(3, 1) << t.start.translation().x(), t.start.translation().y(), t.start.translation().z());
    start = Clock::now();
    cv::solvePnP(object, image, K, cv::noArray(), rvec, tvec, true, cv::SOLVEPNP_ITERATIVE);
    pnp.Add(std::chrono::duration<double, std::micro>(Clock::now() - start).count(), FromRvecTvec(rvec, tvec), t.truth);
    if (outliers > 0) {
      cv::Mat rvec2 = rvec.clone(), tvec2 = tvec.clone();
      start = Clock::now();
      cv::solvePnPRansac(object, image, K, cv::noArray(), rvec2, tvec2, false, 100, 3.0);
      ransac.Add(std::chrono::duration<double, std::micro>(Clock::now() - start).count(), FromRvecTvec(rvec2, tvec2), t.truth);
    }
  }
  std::printf("  %d trials, %d points, 0.5 px noise, %.0f%% gross outliers (start: previous pose, 1 deg and 3 cm off)\n",
              trials, points, 100 * outliers);
  ours.Print("ours (through-the-lens, Huber)");
  pnp.Print("solvePnP ITERATIVE (extrinsic guess)");
  if (outliers > 0) ransac.Print("solvePnPRansac");
  std::printf("    time ratio ours / solvePnP: %.2f\n", Tally::Median(ours.us) / Tally::Median(pnp.us));
}

}  // namespace

int main(int argc, char** argv) {
  int trials = 300, points = 200;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (std::strcmp(argv[i], "--trials") == 0) trials = std::atoi(argv[i + 1]);
    if (std::strcmp(argv[i], "--points") == 0) points = std::atoi(argv[i + 1]);
  }
  std::printf("live pose against solvePnP\n");
  Run(trials, points, 0.0);
  Run(trials, points, 0.1);
  return 0;
}
