#pragma once
// A turntable-like synthetic sequence where each point is seen in only a few consecutive frames
// (low fill, as in the dinosaur): the truth for the windowed reconstruction and the mapper tests.

#include <algorithm>
#include <cstdint>
#include <random>
#include <vector>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/reconstruction/measurement_block.h"

namespace parasight::reconstruction::testing {

struct Sequence {
  MeasurementBlock pixels;
  std::vector<Pose> truth;
  Intrinsics intrinsics = Intrinsics::FromFieldOfView(640, 480, 30);
};

inline Sequence MakeSequence(int frames, int points, double noise_px, std::uint32_t seed) {
  Sequence s;
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> unit(-1, 1);
  std::normal_distribution<double> noise(0, noise_px);
  for (int f = 0; f < frames; ++f) {
    const double angle = 0.12 * f;  // about 7 degrees per frame around the object
    s.truth.push_back(Pose::CamFromWorldLookAt({8 * std::cos(angle), 8 * std::sin(angle), 2.0}, {0, 0, 0}, {0, 0, 1}));
  }
  s.pixels.u = Eigen::MatrixXd::Zero(frames, points);
  s.pixels.v = Eigen::MatrixXd::Zero(frames, points);
  s.pixels.confidence = Eigen::MatrixXd::Zero(frames, points);
  for (int p = 0; p < points; ++p) {
    const Eigen::Vector3d x(unit(random), unit(random), unit(random));
    // Seen from a random first frame for 3 to 7 frames, like a feature that turns out of view.
    const int first = static_cast<int>(random() % static_cast<unsigned>(frames - 3));
    const int length = 3 + static_cast<int>(random() % 5);
    for (int f = first; f < std::min(frames, first + length); ++f) {
      const Eigen::Vector3d c = s.truth[static_cast<std::size_t>(f)].rotation() * x + s.truth[static_cast<std::size_t>(f)].translation();
      const Eigen::Vector2d pixel = s.intrinsics.Project(c);
      s.pixels.u(f, p) = pixel.x() + noise(random);
      s.pixels.v(f, p) = pixel.y() + noise(random);
      s.pixels.confidence(f, p) = 1;
    }
  }
  return s;
}

}  // namespace parasight::reconstruction::testing
