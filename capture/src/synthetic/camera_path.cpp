#include "parasight/capture/synthetic/camera_path.h"

#include <cmath>

#include <opencv2/core.hpp>

namespace parasight::capture::synthetic {
namespace {

constexpr double kTwoPi = 2.0 * M_PI;

Eigen::Quaterniond RotationFromVector(const Eigen::Vector3d& omega) {
  const double angle = omega.norm();
  if (angle < 1e-15) return Eigen::Quaterniond::Identity();
  return Eigen::Quaterniond(Eigen::AngleAxisd(angle, omega / angle));
}

}  // namespace

CameraPath::CameraPath(SceneKind kind, std::uint64_t seed, ShakeOptions shake)
    : kind_(kind), shake_scale_(shake.amplitude), roll_share_(shake.roll) {
  cv::RNG rng(seed * 0xD1B54A32D192ED03ULL + 17);
  phase_ = rng.uniform(0.0, kTwoPi);
  static constexpr double kFrequencies[4] = {0.6, 1.3, 2.9, 5.7};
  static constexpr double kRotationDegrees[4] = {0.15, 0.10, 0.06, 0.03};
  static constexpr double kTranslationShare[4] = {0.5, 0.3, 0.15, 0.05};
  for (int axis = 0; axis < 3; ++axis) {
    for (int k = 0; k < 4; ++k) {
      const double f = kFrequencies[k] * rng.uniform(0.8, 1.2);
      rotation_waves_[axis][k] = {kRotationDegrees[k] * M_PI / 180.0 * rng.uniform(0.7, 1.3), f,
                                  rng.uniform(0.0, kTwoPi)};
      translation_waves_[axis][k] = {kTranslationShare[k] * rng.uniform(0.7, 1.3), f,
                                     rng.uniform(0.0, kTwoPi)};
    }
  }
  switch (kind_) {
    case SceneKind::kRoom: translation_shake_metres_ = 0.01; break;
    case SceneKind::kObject: translation_shake_metres_ = 0.04; break;
    case SceneKind::kTerrain: translation_shake_metres_ = 0.3; break;
    case SceneKind::kBoard:
    case SceneKind::kMarker:
    case SceneKind::kCharuco: translation_shake_metres_ = 0.003; break;
  }
}

Eigen::Vector3d CameraPath::ShakeVector(const std::array<std::array<Wave, 4>, 3>& waves,
                                        double t) const {
  Eigen::Vector3d v = Eigen::Vector3d::Zero();
  for (int axis = 0; axis < 3; ++axis) {
    for (const Wave& w : waves[axis]) v[axis] += w.amplitude * std::sin(kTwoPi * w.frequency_hz * t + w.phase);
  }
  return v;
}

Pose CameraPath::CamFromWorldAt(double t) const {
  const Eigen::Vector3d up(0, 0, 1);
  Eigen::Vector3d eye, target;
  switch (kind_) {
    case SceneKind::kRoom: {
      // An ellipse around the room's centre, looking outwards at the walls and sweeping +-50 deg.
      const double theta = phase_ + kTwoPi * t / 24.0;
      eye = Eigen::Vector3d(1.5 * std::cos(theta), 1.0 * std::sin(theta),
                            1.5 + 0.15 * std::sin(kTwoPi * t / 13.0));
      const double yaw = theta + 0.9 * std::sin(kTwoPi * t / 15.0);
      const double pitch = (-8.0 + 6.0 * std::sin(kTwoPi * t / 11.0)) * M_PI / 180.0;
      target = eye + Eigen::Vector3d(std::cos(yaw) * std::cos(pitch), std::sin(yaw) * std::cos(pitch),
                                     std::sin(pitch));
      break;
    }
    case SceneKind::kObject: {
      // Circle the building while approaching from 30 m to 18 m and back (period 50 s).
      const double theta = phase_ + kTwoPi * t / 60.0;
      const double radius = 24.0 + 6.0 * std::cos(kTwoPi * t / 50.0);
      eye = Eigen::Vector3d(radius * std::cos(theta), radius * std::sin(theta),
                            5.0 + 2.0 * std::sin(kTwoPi * t / 30.0));
      target = Eigen::Vector3d(1.5 * std::sin(kTwoPi * t / 23.0), 1.0 * std::cos(kTwoPi * t / 19.0), 5.0);
      break;
    }
    case SceneKind::kBoard:
    case SceneKind::kMarker:
    case SceneKind::kCharuco: {
      // A webcam waved over a board on a desk: 0.3 to 0.55 m away, tilted 5 to 45 degrees from
      // straight above towards every side, the board wandering over the whole image (and partly
      // out of it at times): the spread of views a calibration needs.
      const double tilt = (25.0 + 20.0 * std::sin(kTwoPi * t / 17.0)) * M_PI / 180.0;
      const double azimuth = phase_ + kTwoPi * t / 11.0;
      const double distance = 0.425 + 0.125 * std::sin(kTwoPi * t / 7.3);
      eye = distance * Eigen::Vector3d(std::sin(tilt) * std::cos(azimuth), std::sin(tilt) * std::sin(azimuth), std::cos(tilt));
      target = Eigen::Vector3d(0.11 * std::sin(kTwoPi * t / 5.1), 0.08 * std::cos(kTwoPi * t / 6.7), 0.0);
      break;
    }
    case SceneKind::kTerrain: {
      // Fly a 150 m circle at about 75 m, looking forwards and 50 degrees down.
      const double theta = phase_ + kTwoPi * t / 90.0;
      eye = Eigen::Vector3d(150.0 * std::cos(theta), 150.0 * std::sin(theta),
                            75.0 + 5.0 * std::sin(kTwoPi * t / 40.0));
      const Eigen::Vector3d heading(-std::sin(theta), std::cos(theta), 0.0);
      const double pitch = 50.0 * M_PI / 180.0;
      target = eye + 100.0 * (heading * std::cos(pitch) - up * std::sin(pitch));
      break;
    }
  }
  if (kind_ == SceneKind::kBoard || kind_ == SceneKind::kMarker || kind_ == SceneKind::kCharuco) {
    // The up vector is chosen here too: the camera rolls about its axis as a hand does.
    const double roll = M_PI / 2 + 0.6 * std::sin(kTwoPi * t / 9.0 + phase_);
    return Shaken(eye + shake_scale_ * translation_shake_metres_ * ShakeVector(translation_waves_, t), target,
                  Eigen::Vector3d(std::cos(roll), std::sin(roll), 0.0), t);
  }
  eye += shake_scale_ * translation_shake_metres_ * ShakeVector(translation_waves_, t);
  return Shaken(eye, target, up, t);
}

Pose CameraPath::Shaken(const Eigen::Vector3d& eye, const Eigen::Vector3d& target, const Eigen::Vector3d& up, double t) const {
  const Pose smooth = Pose::CamFromWorldLookAt(eye, target, up);
  if (shake_scale_ == 0.0) return smooth;
  // Rotational shake is applied in the camera frame, as a hand turns the camera about itself.
  Eigen::Vector3d shake_rotation = shake_scale_ * ShakeVector(rotation_waves_, t);
  shake_rotation.z() *= roll_share_;  // camera z is the optical axis
  const Eigen::Quaterniond jitter = RotationFromVector(shake_rotation);
  const Eigen::Quaterniond rotation = jitter * smooth.rotation();
  return Pose(rotation, -(rotation * eye));
}

bool ShakeOptions::IsValid(std::string* error) const {
  if (amplitude >= 0.0 && amplitude <= 100.0 && roll >= 0.0 && roll <= 1.0) return true;
  if (error) *error = "shake: amplitude must be in [0, 100] and roll in [0, 1]";
  return false;
}

}  // namespace parasight::capture::synthetic
