#include "parasight/capture/synthetic/synthetic_camera.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include <opencv2/imgproc.hpp>

namespace parasight::capture::synthetic {
namespace {

std::uint64_t Mix(std::uint64_t a, std::uint64_t b) {
  std::uint64_t z = a * 0x9E3779B97F4A7C15ULL + b + 0x632BE59BD9B4E019ULL;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

Intrinsics MakeIntrinsics(const SyntheticCameraOptions& o) {
  Intrinsics k = Intrinsics::FromFieldOfView(o.width, o.height, o.horizontal_fov_degrees);
  k.model = o.distortion;
  k.k1 = o.k1;
  k.k2 = o.k2;
  k.p1 = o.p1;
  k.p2 = o.p2;
  k.k3 = o.k3;
  k.k4 = o.k4;
  k.kappa = o.kappa;
  return k;
}

}  // namespace

bool SyntheticCameraOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = why;
    return false;
  };
  if (width < 16 || height < 16 || width > 8192 || height > 8192) {
    return fail("width and height must be between 16 and 8192 pixels");
  }
  if (!(frame_rate > 0.0 && frame_rate <= 1000.0)) return fail("frame rate must be in (0, 1000]");
  if (!(horizontal_fov_degrees > 1.0 && horizontal_fov_degrees < 170.0)) {
    return fail("horizontal field of view must be between 1 and 170 degrees");
  }
  if (!(noise_sigma >= 0.0 && noise_sigma <= 100.0)) return fail("noise sigma must be in [0, 100]");
  if (!(flicker >= 0.0 && flicker < 1.0)) return fail("flicker must be in [0, 1)");
  if (!(motion_blur >= 0.0 && motion_blur <= 1.0)) return fail("motion blur must be in [0, 1]");
  if (std::string why; !ShakeOptions{shake, roll}.IsValid(&why)) return fail(why);
  if (supersample < 1 || supersample > 4) return fail("supersample must be between 1 and 4");
  for (const Stretch* stretch : {&blackout, &whip, &hold, &exposure_ramp}) {
    if (stretch->start < 0 || stretch->frames < 0) return fail("blackout, whip, hold and exposure ramp need a start and length >= 0");
  }
  if (!(std::abs(whip_degrees) <= 180.0)) return fail("the whip must turn at most 180 degrees");
  if (!(exposure_gain > 0.0 && exposure_gain <= 4.0)) return fail("the exposure gain must be in (0, 4]");
  const bool polynomial = distortion == DistortionModel::kBrown || distortion == DistortionModel::kFisheye;
  if (!polynomial && (k1 != 0.0 || k2 != 0.0 || k3 != 0.0)) return fail("k1/k2/k3 need the brown or fisheye lens");
  if (distortion != DistortionModel::kBrown && (p1 != 0.0 || p2 != 0.0)) return fail("p1/p2 need the brown lens");
  if (distortion != DistortionModel::kFisheye && k4 != 0.0) return fail("k4 needs the fisheye lens");
  if (distortion != DistortionModel::kPoelman3D && kappa != 0.0) {
    return fail("kappa needs the poelman3d distortion model");
  }
  // Every pixel must have an undistorted position, or the image cannot be rendered.
  const Intrinsics k = MakeIntrinsics(*this);
  std::string why;
  if (!k.IsValid(&why)) return fail(why);
  for (int y : {0, height - 1}) {
    for (int x = 0; x < width; x += 1) {
      if (!k.Unproject({x, y})) return fail("distortion too strong: it folds back inside the image");
    }
  }
  for (int x : {0, width - 1}) {
    for (int y = 0; y < height; ++y) {
      if (!k.Unproject({x, y})) return fail("distortion too strong: it folds back inside the image");
    }
  }
  return true;
}

SyntheticCamera::SyntheticCamera(const SyntheticCameraOptions& options)
    : options_(options),
      intrinsics_(MakeIntrinsics(options)),
      render_intrinsics_(intrinsics_),
      scene_(BuildScene(options.scene, options.seed)),
      path_(options.scene, options.seed, ShakeOptions{options.shake, options.roll}),
      rasterizer_(RasterizerOptions{options.supersample, 0.05}) {
  render_intrinsics_.model = DistortionModel::kNone;
  render_intrinsics_.k1 = render_intrinsics_.k2 = render_intrinsics_.p1 = render_intrinsics_.p2 = 0.0;
  render_intrinsics_.k3 = render_intrinsics_.k4 = render_intrinsics_.kappa = 0.0;
  if (intrinsics_.model != DistortionModel::kNone) PrepareDistortionMaps();
}

void SyntheticCamera::PrepareDistortionMaps() {
  // Undistorted pixel position of every output pixel, in a pinhole image with the same focal
  // length; the rendered image is grown to contain them all.
  const int w = intrinsics_.width, h = intrinsics_.height;
  map_x_.create(h, w, CV_32F);
  map_y_.create(h, w, CV_32F);
  double xmin = 0, xmax = w - 1, ymin = 0, ymax = h - 1;
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const Eigen::Vector3d ray = *intrinsics_.Unproject({x, y});  // checked in IsValid
      const double ux = intrinsics_.fx * ray.x() + intrinsics_.cx;
      const double uy = intrinsics_.fy * ray.y() + intrinsics_.cy;
      map_x_.at<float>(y, x) = static_cast<float>(ux);
      map_y_.at<float>(y, x) = static_cast<float>(uy);
      xmin = std::min(xmin, ux);
      xmax = std::max(xmax, ux);
      ymin = std::min(ymin, uy);
      ymax = std::max(ymax, uy);
    }
  }
  const int left = static_cast<int>(std::ceil(-xmin)) + 2, top = static_cast<int>(std::ceil(-ymin)) + 2;
  render_intrinsics_.width = static_cast<int>(std::ceil(xmax)) + left + 3;
  render_intrinsics_.height = static_cast<int>(std::ceil(ymax)) + top + 3;
  render_intrinsics_.cx = intrinsics_.cx + left;
  render_intrinsics_.cy = intrinsics_.cy + top;
  map_x_ += static_cast<float>(left);
  map_y_ += static_cast<float>(top);
}

Pose SyntheticCamera::CamFromWorldAt(double t) const {
  const SyntheticCameraOptions& o = options_;
  const Pose on_path = path_.CamFromWorldAt(t);
  Eigen::Vector3d centre = on_path.Center();
  if (o.hold.frames > 0) {
    // The centre's clock stops during the hold and runs late by its length afterwards.
    const double start = TimeOf(o.hold.start), length = TimeOf(o.hold.frames);
    if (t >= start) centre = path_.CamFromWorldAt(t >= start + length ? t - length : start).Center();
  }
  Eigen::Matrix3d cam_from_world = on_path.rotation().toRotationMatrix();
  if (o.whip.frames > 0) {
    const double start = TimeOf(o.whip.start), length = TimeOf(o.whip.frames);
    if (t > start && t < start + length) {
      const double s = std::sin(M_PI * (t - start) / length);
      const double angle = o.whip_degrees * M_PI / 180.0 * s * s;
      // About the camera's own vertical (image y) axis: the view pans sideways and comes back.
      cam_from_world = Eigen::AngleAxisd(angle, Eigen::Vector3d::UnitY()).toRotationMatrix() * cam_from_world;
    }
  }
  return Pose(cam_from_world, -(cam_from_world * centre));
}

SyntheticCamera::Rendered SyntheticCamera::Render(std::int64_t index) {
  const double t = TimeOf(index);
  const Pose cam_from_world = CamFromWorldAt(t);

  // Motion blur: average an odd number of renders spread over the exposure; the middle one is at
  // the frame's own time and provides the depth map.
  const int blur_samples = options_.motion_blur > 0.0
                               ? 2 * static_cast<int>(std::ceil(options_.motion_blur * 4.0)) + 1
                               : 1;
  const double exposure = options_.motion_blur / options_.frame_rate;
  cv::Mat image, accumulated;
  cv::Mat depth;
  for (int k = 0; k < blur_samples; ++k) {
    // Visit offsets ..., -1, +1, ..., 0: the centre last, so its buffers give the depth map.
    const int half = blur_samples / 2;
    const int offset = k < half ? k - half : (k < 2 * half ? k - half + 1 : 0);
    const double ts = blur_samples == 1 ? t : t + exposure * offset / (blur_samples - 1);
    const Pose pose = offset == 0 ? cam_from_world : CamFromWorldAt(ts);
    rasterizer_.Render(*scene_, pose, render_intrinsics_, &image);
    if (blur_samples == 1) break;
    if (accumulated.empty()) {
      accumulated = image.clone();
    } else {
      accumulated += image;
    }
  }
  if (blur_samples > 1) image = accumulated / static_cast<double>(blur_samples);

  if (map_x_.empty()) {
    depth = rasterizer_.DepthMap();
  } else {
    cv::Mat distorted;
    cv::remap(image, distorted, map_x_, map_y_, cv::INTER_LINEAR, cv::BORDER_REPLICATE);
    image = distorted;
    depth.create(intrinsics_.height, intrinsics_.width, CV_32F);
    for (int y = 0; y < depth.rows; ++y) {
      for (int x = 0; x < depth.cols; ++x) {
        depth.at<float>(y, x) = rasterizer_.DepthAt(map_x_.at<float>(y, x), map_y_.at<float>(y, x));
      }
    }
  }

  cv::RNG rng(Mix(options_.seed, static_cast<std::uint64_t>(index)));
  double gain = 1.0;
  if (options_.flicker > 0.0) {
    // Slow drift plus frame-to-frame jitter, like auto-exposure hunting under mains lighting.
    gain += options_.flicker * (0.6 * std::sin(2.0 * M_PI * 0.37 * t + static_cast<double>(options_.seed % 7)) +
                                0.4 * rng.uniform(-1.0, 1.0));
  }
  if (options_.exposure_ramp.frames > 0 && index >= options_.exposure_ramp.start) {
    const double progress = std::min(1.0, static_cast<double>(index - options_.exposure_ramp.start + 1) /
                                              static_cast<double>(options_.exposure_ramp.frames));
    gain *= 1.0 + (options_.exposure_gain - 1.0) * progress;
  }
  if (options_.blackout.active(index)) gain = 0.0;
  if (gain != 1.0) image *= gain;
  if (options_.noise_sigma > 0.0) {
    cv::Mat noise(image.size(), CV_32F);
    rng.fill(noise, cv::RNG::NORMAL, 0.0, options_.noise_sigma);
    image += noise;
  }
  Rendered out;
  image.convertTo(out.grey, CV_8U);  // rounds and saturates
  auto truth = std::make_shared<GroundTruth>();
  truth->cam_from_world = cam_from_world;
  truth->intrinsics = intrinsics_;
  truth->depth = std::move(depth);
  truth->scene = scene_;
  out.ground_truth = std::move(truth);
  return out;
}

}  // namespace parasight::capture::synthetic
