#include "parasight/capture/synthetic/synthetic_camera.h"

#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

namespace parasight::capture::synthetic {
namespace {

const SceneKind kAllScenes[] = {SceneKind::kRoom, SceneKind::kObject, SceneKind::kTerrain};

SyntheticCameraOptions Options(SceneKind scene) {
  SyntheticCameraOptions o;
  o.scene = scene;
  return o;
}

// Features that could be tracked: local maxima of the smaller eigenvalue of G = sum(grad grad^T)
// over an 11x11 window, at least `min_distance` apart, whose mean squared gradient in the weakest
// direction is at least `min_mean_eigenvalue` (grey levels^2 per pixel^2).
int CountTrackableCorners(const cv::Mat& grey, double min_mean_eigenvalue, int min_distance) {
  cv::Mat f, ix, iy;
  grey.convertTo(f, CV_32F);
  cv::Sobel(f, ix, CV_32F, 1, 0, 1, 0.5);  // central differences
  cv::Sobel(f, iy, CV_32F, 0, 1, 1, 0.5);
  cv::Mat gxx, gxy, gyy;
  cv::boxFilter(ix.mul(ix), gxx, CV_32F, cv::Size(11, 11));  // normalized: the window mean
  cv::boxFilter(ix.mul(iy), gxy, CV_32F, cv::Size(11, 11));
  cv::boxFilter(iy.mul(iy), gyy, CV_32F, cv::Size(11, 11));
  cv::Mat half_trace = (gxx + gyy) * 0.5, diff = (gxx - gyy) * 0.5, root;
  cv::sqrt(diff.mul(diff) + gxy.mul(gxy), root);
  const cv::Mat lambda_min = half_trace - root;
  std::vector<std::pair<float, cv::Point>> candidates;
  for (int y = 8; y < grey.rows - 8; ++y) {
    for (int x = 8; x < grey.cols - 8; ++x) {
      const float v = lambda_min.at<float>(y, x);
      if (v >= min_mean_eigenvalue) candidates.push_back({v, {x, y}});
    }
  }
  std::sort(candidates.begin(), candidates.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
  cv::Mat taken = cv::Mat::zeros(grey.size(), CV_8U);
  int count = 0;
  for (const auto& [v, p] : candidates) {
    if (taken.at<std::uint8_t>(p)) continue;
    ++count;
    cv::circle(taken, p, min_distance, cv::Scalar(1), cv::FILLED);
  }
  return count;
}

TEST(SyntheticCamera, PixelLiftedWithGroundTruthDepthProjectsBackOntoItself) {
  for (SceneKind scene : kAllScenes) {
    for (DistortionModel model : {DistortionModel::kNone, DistortionModel::kBrown, DistortionModel::kPoelman3D}) {
      SyntheticCameraOptions o = Options(scene);
      o.distortion = model;
      o.k1 = model == DistortionModel::kBrown ? -0.2 : 0.0;
      o.k2 = model == DistortionModel::kBrown ? 0.05 : 0.0;
      o.kappa = model == DistortionModel::kPoelman3D ? 0.15 : 0.0;
      SyntheticCamera camera(o);
      const auto rendered = camera.Render(7);
      const GroundTruth& truth = *rendered.ground_truth;
      double worst = 0.0;
      int lifted = 0;
      for (int y = 0; y < o.height; y += 7) {
        for (int x = 0; x < o.width; x += 7) {
          const std::optional<Eigen::Vector3d> point = truth.LiftByDepth(x, y);
          if (!point) continue;
          ++lifted;
          const std::optional<Eigen::Vector2d> back = truth.Project(*point);
          ASSERT_TRUE(back.has_value());
          worst = std::max(worst, (*back - Eigen::Vector2d(x, y)).norm());
        }
      }
      EXPECT_GT(lifted, 5000) << SceneKindName(scene);
      EXPECT_LT(worst, 1e-6) << SceneKindName(scene) << " " << DistortionModelName(model);
    }
  }
}

TEST(SyntheticCamera, RayQueryAgreesWithTheRenderedDepthAwayFromEdges) {
  for (SceneKind scene : kAllScenes) {
    SyntheticCamera camera(Options(scene));
    const auto rendered = camera.Render(30);
    const GroundTruth& truth = *rendered.ground_truth;
    int compared = 0, agreeing = 0, both_empty = 0;
    for (int y = 3; y < 480; y += 11) {
      for (int x = 5; x < 640; x += 13) {
        const std::optional<Eigen::Vector3d> by_ray = truth.LiftByRay(Eigen::Vector2d(x, y));
        const std::optional<Eigen::Vector3d> by_depth = truth.LiftByDepth(x, y);
        if (!by_ray && !by_depth) {
          ++both_empty;
          continue;
        }
        ++compared;
        if (by_ray && by_depth) {
          const double depth = (truth.cam_from_world * *by_ray).z();
          if ((*by_ray - *by_depth).norm() < 1e-4 * depth) ++agreeing;
        }
      }
    }
    // Only pixels straddling a depth edge may disagree (their nearest supersample sees the
    // other surface).
    EXPECT_GT(compared, 1500) << SceneKindName(scene);
    EXPECT_GT(static_cast<double>(agreeing) / compared, 0.97) << SceneKindName(scene);
  }
}

TEST(SyntheticCamera, RayLiftOfASubpixelPositionProjectsBackOntoIt) {
  SyntheticCameraOptions o = Options(SceneKind::kObject);
  o.distortion = DistortionModel::kBrown;
  o.k1 = -0.15;
  SyntheticCamera camera(o);
  const auto rendered = camera.Render(3);
  for (const Eigen::Vector2d& pixel : {Eigen::Vector2d(100.25, 200.75), Eigen::Vector2d(320.5, 240.125),
                                      Eigen::Vector2d(600.9, 400.1)}) {
    const std::optional<Eigen::Vector3d> point = rendered.ground_truth->LiftByRay(pixel);
    ASSERT_TRUE(point.has_value());
    EXPECT_LT((*rendered.ground_truth->Project(*point) - pixel).norm(), 1e-6);
  }
}

TEST(SyntheticCamera, TwoRendersWithTheSameSeedAreIdenticalAndOtherSeedsDiffer) {
  SyntheticCameraOptions o = Options(SceneKind::kRoom);
  o.noise_sigma = 1.0;
  o.flicker = 0.1;
  SyntheticCamera a(o), b(o);
  for (int i = 0; i < 5; ++i) (void)a.Render(i);  // b renders frame 5 without the history
  const cv::Mat fa = a.Render(5).grey, fb = b.Render(5).grey;
  EXPECT_EQ(cv::norm(fa, fb, cv::NORM_INF), 0.0);
  o.seed = 1;
  SyntheticCamera c(o);
  EXPECT_GT(cv::norm(fa, c.Render(5).grey, cv::NORM_L1) / fa.total(), 5.0);
}

TEST(SyntheticCamera, EveryFrameHasEnoughStrongCornersToTrack300Features) {
  for (SceneKind scene : kAllScenes) {
    SyntheticCameraOptions o = Options(scene);
    o.noise_sigma = 0.5;
    SyntheticCamera camera(o);
    for (int frame : {0, 150, 299}) {
      const int corners = CountTrackableCorners(camera.Render(frame).grey, 25.0, 10);
      EXPECT_GE(corners, 300) << SceneKindName(scene) << " frame " << frame;
    }
  }
}

TEST(SyntheticCamera, CornerCountRejectsAFlattenedImage) {
  // The measure above must be able to fail: blur away the texture and it does.
  SyntheticCamera camera(Options(SceneKind::kObject));
  cv::Mat blurred;
  cv::GaussianBlur(camera.Render(0).grey, blurred, cv::Size(0, 0), 6.0);
  EXPECT_LT(CountTrackableCorners(blurred, 25.0, 10), 300);
}

TEST(SyntheticCamera, NoiseHasTheRequestedSigma) {
  SyntheticCameraOptions o = Options(SceneKind::kTerrain);
  SyntheticCamera clean(o);
  o.noise_sigma = 2.0;
  SyntheticCamera noisy(o);
  cv::Mat a, b;
  clean.Render(10).grey.convertTo(a, CV_32F);
  noisy.Render(10).grey.convertTo(b, CV_32F);
  cv::Scalar mean, stddev;
  cv::meanStdDev(b - a, mean, stddev);
  // Rounding to 8 bits adds 1/12 of variance to the difference: sqrt(4 + 1/12) = 2.02.
  EXPECT_NEAR(stddev[0], 2.02, 0.08);
  EXPECT_NEAR(mean[0], 0.0, 0.05);
}

TEST(SyntheticCamera, FlickerChangesBrightnessAndBlurRemovesDetail) {
  SyntheticCameraOptions o = Options(SceneKind::kObject);
  o.shake = 3.0;
  SyntheticCamera plain(o);
  o.flicker = 0.2;
  SyntheticCamera flickering(o);
  std::vector<double> ratios;
  for (int i = 0; i < 6; ++i) {
    ratios.push_back(cv::mean(flickering.Render(i).grey)[0] / cv::mean(plain.Render(i).grey)[0]);
  }
  const auto [lo, hi] = std::minmax_element(ratios.begin(), ratios.end());
  EXPECT_GT(*hi - *lo, 0.03);

  SyntheticCameraOptions ob = Options(SceneKind::kObject);
  ob.shake = 3.0;
  ob.motion_blur = 1.0;
  SyntheticCamera blurred(ob);
  auto gradient_energy = [](const cv::Mat& grey) {
    cv::Mat gx;
    cv::Sobel(grey, gx, CV_32F, 1, 0);
    return cv::norm(gx, cv::NORM_L2SQR);
  };
  EXPECT_LT(gradient_energy(blurred.Render(40).grey), 0.98 * gradient_energy(plain.Render(40).grey));
}

TEST(SyntheticCamera, ABlackoutIsBlackAndAnExposureRampDimsTheImageAndStays) {
  SyntheticCameraOptions o = Options(SceneKind::kObject);
  SyntheticCamera plain(o);
  o.blackout = {10, 3};
  o.exposure_ramp = {20, 4};
  o.exposure_gain = 0.5;
  SyntheticCamera events(o);
  EXPECT_EQ(cv::countNonZero(events.Render(11).grey), 0);
  EXPECT_GT(cv::countNonZero(events.Render(13).grey), 1000);
  EXPECT_EQ(events.CamFromWorld(11).translation(), plain.CamFromWorld(11).translation()) << "the truth goes on";
  auto brightness = [&](int frame) { return cv::mean(events.Render(frame).grey)[0] / cv::mean(plain.Render(frame).grey)[0]; };
  EXPECT_NEAR(brightness(19), 1.0, 0.01);   // before the ramp
  EXPECT_NEAR(brightness(21), 0.75, 0.02);  // two of four frames into it
  EXPECT_NEAR(brightness(40), 0.5, 0.02);   // after it
}

TEST(SyntheticCamera, AHoldTurnsInPlaceAndAWhipSwingsAwayAndBackWithoutJumps) {
  SyntheticCameraOptions o = Options(SceneKind::kObject);
  SyntheticCamera plain(o);
  o.hold = {30, 20};
  o.whip = {80, 10};
  o.whip_degrees = 90.0;
  SyntheticCamera events(o);
  // The hold: the centre stays at frame 30's while the camera keeps turning as on the path.
  for (int i = 30; i < 50; ++i) {
    EXPECT_LT((events.CamFromWorld(i).Center() - plain.CamFromWorld(30).Center()).norm(), 1e-9) << i;
    EXPECT_LT(events.CamFromWorld(i).rotation().angularDistance(plain.CamFromWorld(i).rotation()), 1e-9) << i;
  }
  EXPECT_GT((plain.CamFromWorld(49).Center() - plain.CamFromWorld(30).Center()).norm(), 1.0) << "the path itself moves";
  // Afterwards the centre goes on from where it stopped: no jump between frames.
  const double step = (events.CamFromWorld(51).Center() - events.CamFromWorld(50).Center()).norm();
  EXPECT_LT((events.CamFromWorld(50).Center() - events.CamFromWorld(49).Center()).norm(), 3 * step);
  EXPECT_LT((events.CamFromWorld(60).Center() - plain.CamFromWorld(40).Center()).norm(), 1e-9);
  // The whip: 90 degrees away from the path at its middle, back on it when it ends.
  const double deg = 180.0 / M_PI;
  EXPECT_NEAR(events.CamFromWorld(85).rotation().angularDistance(plain.CamFromWorld(85).rotation()) * deg, 90.0, 1e-6);
  EXPECT_LT(events.CamFromWorld(90).rotation().angularDistance(plain.CamFromWorld(90).rotation()) * deg, 1e-6);
  EXPECT_LT(events.CamFromWorld(79).rotation().angularDistance(plain.CamFromWorld(79).rotation()) * deg, 1e-6);
}

TEST(SyntheticCamera, SupersamplingSmoothsButDoesNotShiftTheImage) {
  SyntheticCameraOptions o = Options(SceneKind::kRoom);
  o.supersample = 1;
  SyntheticCamera single(o);
  o.supersample = 3;
  SyntheticCamera triple(o);
  cv::Mat a, b;
  single.Render(12).grey.convertTo(a, CV_32F);
  triple.Render(12).grey.convertTo(b, CV_32F);
  // Same picture (no half-pixel shift between sample grids)...
  cv::Mat a_blur, b_blur;
  cv::GaussianBlur(a, a_blur, cv::Size(0, 0), 2.0);
  cv::GaussianBlur(b, b_blur, cv::Size(0, 0), 2.0);
  EXPECT_LT(cv::norm(a_blur, b_blur, cv::NORM_L1) / a.total(), 2.0);
  // ... with less aliasing energy at the highest frequencies.
  cv::Mat la, lb;
  cv::Laplacian(a, la, CV_32F);
  cv::Laplacian(b, lb, CV_32F);
  EXPECT_LT(cv::norm(lb, cv::NORM_L2SQR), cv::norm(la, cv::NORM_L2SQR));
}

TEST(SyntheticCameraOptions, InvalidOptionsAreRejectedWithAReason) {
  SyntheticCameraOptions o;
  std::string error;
  EXPECT_TRUE(o.IsValid(&error));
  o.supersample = 9;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("supersample"), std::string::npos);
  o = SyntheticCameraOptions();
  o.kappa = 0.2;  // without choosing the model
  EXPECT_FALSE(o.IsValid(&error));
  // The shake's range is its own struct's (the camera path's).
  o = SyntheticCameraOptions();
  o.roll = 1.5;
  EXPECT_FALSE(o.IsValid(&error));
  EXPECT_NE(error.find("roll"), std::string::npos) << error;
  EXPECT_FALSE((ShakeOptions{-1.0, 0.5}.IsValid(&error)));
  EXPECT_NE(error.find("amplitude"), std::string::npos) << error;
}

}  // namespace
}  // namespace parasight::capture::synthetic
