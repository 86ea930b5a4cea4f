#pragma once
// The synthetic camera: renders frame i of a textured scene along a handheld-like path, with
// optional radial distortion, lighting flicker, motion blur and pixel noise, and returns it with
// its exact ground truth. Any frame can be rendered on its own; the result depends only on the
// options and the index (deterministic for a given seed).

#include <cstdint>
#include <memory>
#include <string>

#include <opencv2/core.hpp>

#include "parasight/capture/frame.h"
#include "parasight/capture/synthetic/camera_path.h"
#include "parasight/capture/synthetic/rasterizer.h"
#include "parasight/capture/synthetic/scene.h"

namespace parasight::capture::synthetic {

struct SyntheticCameraOptions {
  SceneKind scene = SceneKind::kObject;
  int width = 640;                 // pixels
  int height = 480;
  double frame_rate = 30.0;        // frames per second; sets the time between frames
  double horizontal_fov_degrees = 62.0;  // a typical webcam; fx = fy = 0.5 width / tan(fov / 2)
  std::uint64_t seed = 0;          // scene textures, box placement, path phase, shake, noise
  double noise_sigma = 0.0;        // Gaussian pixel noise, grey levels (0-255 scale)
  DistortionModel distortion = DistortionModel::kNone;
  // Brown (k1 k2 p1 p2 k3) or fisheye (k1 k2 k3 k4) coefficients, as Intrinsics names them.
  double k1 = 0.0, k2 = 0.0, p1 = 0.0, p2 = 0.0, k3 = 0.0, k4 = 0.0;
  double kappa = 0.0;              // Poelman 3D coefficient when distortion == kPoelman3D
  double flicker = 0.0;            // relative amplitude of the global brightness variation (0.1 = +-10%)
  double motion_blur = 0.0;        // exposure as a fraction of the frame interval (0 = none, 1 = all)
  double shake = 1.0;              // multiplies the handheld shake; 0 for a smooth path
  double roll = 1.0;               // share of the rotational shake about the optical axis
  int supersample = 2;             // anti-aliasing samples per pixel along each axis (1-4)

  // Events that reproduce what breaks real footage, each over frames [start, start + frames)
  // (frames 0: none). The ground truth follows the camera through all of them.
  struct Stretch {
    std::int64_t start = 0;
    std::int64_t frames = 0;
    bool active(std::int64_t index) const { return frames > 0 && index >= start && index < start + frames; }
  };
  // The lens covered (or the light gone): black frames (noise still added).
  Stretch blackout;
  // A fast whip: the camera swings `whip_degrees` about its vertical axis and back again within
  // the stretch (a smooth bump, fastest in its middle).
  Stretch whip;
  double whip_degrees = 90.0;
  // Pure rotation: the camera centre stays where it was at the stretch's start while it keeps
  // turning along the path; afterwards the centre moves on from there (no jump).
  Stretch hold;
  // Auto exposure: the brightness gain goes from 1 to `exposure_gain` over the stretch and stays.
  Stretch exposure_ramp;
  double exposure_gain = 0.5;

  bool IsValid(std::string* error) const;
};

class SyntheticCamera {
 public:
  // `options` must be valid (see IsValid). Builds the scene (a few hundred ms for textures).
  explicit SyntheticCamera(const SyntheticCameraOptions& options);

  const SyntheticCameraOptions& options() const { return options_; }
  const Intrinsics& intrinsics() const { return intrinsics_; }
  const std::shared_ptr<const Scene>& scene() const { return scene_; }
  double TimeOf(std::int64_t index) const { return static_cast<double>(index) / options_.frame_rate; }
  Pose CamFromWorld(std::int64_t index) const { return CamFromWorldAt(TimeOf(index)); }

  struct Rendered {
    cv::Mat grey;  // CV_8UC1
    std::shared_ptr<GroundTruth> ground_truth;
  };
  // Not thread-safe (scratch buffers are reused); use one camera per thread.
  Rendered Render(std::int64_t index);

 private:
  void PrepareDistortionMaps();
  // The path with the whip and the hold applied, at `t` seconds.
  Pose CamFromWorldAt(double t) const;

  SyntheticCameraOptions options_;
  Intrinsics intrinsics_;         // what the frames are seen through (with distortion)
  Intrinsics render_intrinsics_;  // the undistorted pinhole image rendered before remapping
  std::shared_ptr<const Scene> scene_;
  CameraPath path_;
  Rasterizer rasterizer_;
  cv::Mat map_x_, map_y_;         // output pixel -> render-image position (distortion only)
};

}  // namespace parasight::capture::synthetic
