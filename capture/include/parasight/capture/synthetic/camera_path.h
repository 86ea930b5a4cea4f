#pragma once
// Smooth camera paths for the synthetic scenes, with handheld-like shake on top.
//
// Paths are functions of time (not of frame count), so motion per frame depends only on the
// frame rate: a 300-frame and a 3000-frame sequence move equally fast.

#include <array>
#include <cstdint>
#include <string>

#include "parasight/capture/synthetic/scene.h"
#include "parasight/common/pose.h"

namespace parasight::capture::synthetic {

struct ShakeOptions {
  // Multiplies the default shake (about 0.3 degrees of rotation and a scene-relative
  // centimetre-scale translation); 0 gives a perfectly smooth path.
  double amplitude = 1.0;
  // Share of the rotational shake about the optical axis (roll); hands mostly pan and tilt.
  double roll = 1.0;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

class CameraPath {
 public:
  CameraPath(SceneKind kind, std::uint64_t seed, ShakeOptions shake);
  // The camera at time `t` seconds from the start of the sequence.
  Pose CamFromWorldAt(double t) const;

 private:
  struct Wave {
    double amplitude;
    double frequency_hz;
    double phase;
  };
  Eigen::Vector3d ShakeVector(const std::array<std::array<Wave, 4>, 3>& waves, double t) const;
  // The look-at pose with the rotational shake applied in the camera frame.
  Pose Shaken(const Eigen::Vector3d& eye, const Eigen::Vector3d& target, const Eigen::Vector3d& up, double t) const;

  SceneKind kind_;
  double shake_scale_;
  double roll_share_ = 1.0;
  double translation_shake_metres_;
  double phase_ = 0.0;  // where on the (periodic) base path the sequence starts
  std::array<std::array<Wave, 4>, 3> rotation_waves_{};
  std::array<std::array<Wave, 4>, 3> translation_waves_{};
};

}  // namespace parasight::capture::synthetic
