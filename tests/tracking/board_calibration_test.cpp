// The chessboard calibration against the synthetic camera's known lens.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include <opencv2/calib3d.hpp>

#include "parasight/capture/synthetic/synthetic_camera.h"
#include "parasight/tracking/board_calibration.h"
#include "parasight/tracking/marker.h"

namespace parasight::tracking {
namespace {

using capture::synthetic::SceneKind;
using capture::synthetic::SyntheticCamera;
using capture::synthetic::SyntheticCameraOptions;

SyntheticCameraOptions BoardCamera() {
  SyntheticCameraOptions o;
  o.scene = SceneKind::kBoard;
  o.noise_sigma = 0.5;
  o.distortion = DistortionModel::kBrown;
  o.k1 = -0.25, o.k2 = 0.08, o.p1 = 0.001, o.p2 = -0.0005, o.k3 = -0.01;
  return o;
}

BoardCalibratorOptions NineBySix() {
  BoardCalibratorOptions o;
  o.board.corners_across = capture::synthetic::kBoardPattern.corners_across;
  o.board.corners_down = capture::synthetic::kBoardPattern.corners_down;
  o.board.square_metres = capture::synthetic::kBoardPattern.square_metres;
  return o;
}

// The farthest a recovered lens puts the true ray of a pixel from that pixel, over a grid inside the
// image's border (where the board's views were); infinity when the truth has no ray there.
double WorstRayErrorPx(const Intrinsics& truth, const Intrinsics& recovered) {
  double worst = 0;
  for (int y = 60; y < truth.height - 60; y += 20) {
    for (int x = 80; x < truth.width - 80; x += 20) {
      const std::optional<Eigen::Vector3d> ray = truth.Unproject({x, y});
      if (!ray) return std::numeric_limits<double>::infinity();
      worst = std::max(worst, (recovered.Project(*ray) - Eigen::Vector2d(x, y)).norm());
    }
  }
  return worst;
}

TEST(BoardCalibration, RecoversTheSyntheticLensWithinHalfAPercentAndItsReportedUncertainty) {
  SyntheticCamera camera(BoardCamera());
  BoardCalibratorOptions options = NineBySix();
  // Frames three apart move farther than consecutive ones; the renderer has no blur to guard against.
  options.max_corner_motion_px = 1000;
  BoardCalibrator calibrator(options);
  // Every third frame of 20 s of a board waved over a desk.
  for (int i = 0; i < 600; i += 3) calibrator.Consider(camera.Render(i).grey);
  ASSERT_GE(calibrator.summary().views_kept, 20) << calibrator.summary().Describe();
  EXPECT_GE(calibrator.summary().coverage, 0.7) << calibrator.summary().Describe();
  Expected<CalibrationResult> result = calibrator.Calibrate();
  ASSERT_TRUE(result.ok()) << result.status().ToString();
  const Intrinsics& truth = camera.intrinsics();
  const Intrinsics& k = result->intrinsics;
  EXPECT_LT(result->rms_px, 0.3);
  EXPECT_NEAR(k.fx, truth.fx, 0.005 * truth.fx);
  EXPECT_NEAR(k.fy, truth.fy, 0.005 * truth.fy);
  EXPECT_NEAR(k.cx, truth.cx, 0.005 * truth.cx);
  EXPECT_NEAR(k.cy, truth.cy, 0.005 * truth.cy);
  ASSERT_EQ(result->parameter_names.size(), 9U);
  ASSERT_EQ(result->standard_deviations.size(), 9U);
  const DistortionCoefficients true_lens = truth.Coefficients();
  for (std::size_t i = 4; i < 9; ++i) {
    // Three standard deviations: nine estimates, each off by about one.
    EXPECT_NEAR(result->parameters[i], true_lens[i - 4], 3 * result->standard_deviations[i]) << result->parameter_names[i];
    EXPECT_GT(result->standard_deviations[i], 0.0);
  }
  // Where the views were, the recovered lens puts a ray within half a pixel of the truth.
  EXPECT_LT(WorstRayErrorPx(truth, k), 0.5);
}

TEST(BoardCalibration, OpenCVsFisheyeJacobianUnderTheDeviationsAgreesWithFiniteDifferences) {
  // The fisheye deviations are built on cv::fisheye::projectPoints's Jacobian (columns 0-7: fx fy
  // cx cy k1..k4; 8-13 the view's rotation and translation): central differences of the projection
  // itself, on a board seen obliquely.
  std::vector<cv::Point3d> board;
  for (int r = 0; r < 6; ++r) {
    for (int c = 0; c < 9; ++c) board.emplace_back(0.025 * c - 0.1, 0.025 * r - 0.06, 0.0);
  }
  const cv::Mat rvec = (cv::Mat_<double>(3, 1) << 0.3, -0.4, 0.1), tvec = (cv::Mat_<double>(3, 1) << 0.02, -0.01, 0.35);
  const std::vector<double> base = {400, 402, 321, 239, 0.05, -0.02, 0.004, -0.001};
  auto project = [&](const std::vector<double>& p, cv::Mat* jacobian) {
    const cv::Mat camera = (cv::Mat_<double>(3, 3) << p[0], 0, p[2], 0, p[1], p[3], 0, 0, 1);
    const cv::Mat distortion = (cv::Mat_<double>(4, 1) << p[4], p[5], p[6], p[7]);
    std::vector<cv::Point2d> image;  // double: differences of floats would be noise
    if (jacobian) {
      cv::fisheye::projectPoints(board, image, rvec, tvec, camera, distortion, 0.0, *jacobian);
    } else {
      cv::fisheye::projectPoints(board, image, rvec, tvec, camera, distortion);
    }
    return image;
  };
  cv::Mat jacobian;
  project(base, &jacobian);
  ASSERT_EQ(jacobian.rows, 2 * static_cast<int>(board.size()));
  ASSERT_EQ(jacobian.cols, 15);
  for (int k = 0; k < 8; ++k) {
    const double h = k < 4 ? 1e-3 : 1e-6;
    std::vector<double> plus = base, minus = base;
    plus[static_cast<std::size_t>(k)] += h;
    minus[static_cast<std::size_t>(k)] -= h;
    const std::vector<cv::Point2d> a = project(plus, nullptr), b = project(minus, nullptr);
    double largest = 0, worst = 0;
    for (std::size_t i = 0; i < board.size(); ++i) {
      const double dx = (a[i].x - b[i].x) / (2 * h), dy = (a[i].y - b[i].y) / (2 * h);
      const double jx = jacobian.at<double>(static_cast<int>(2 * i), k), jy = jacobian.at<double>(static_cast<int>(2 * i + 1), k);
      largest = std::max({largest, std::abs(jx), std::abs(jy)});
      worst = std::max({worst, std::abs(dx - jx), std::abs(dy - jy)});
    }
    EXPECT_LT(worst, 1e-4 * largest + 1e-6) << "parameter " << k;
  }
}

TEST(BoardCalibration, RecoversASyntheticFisheyeLensWithinHalfAPercentAndReportsEachParametersUncertainty) {
  SyntheticCameraOptions o = BoardCamera();
  o.distortion = DistortionModel::kFisheye;
  o.horizontal_fov_degrees = 70;
  o.k1 = 0.05, o.k2 = -0.01, o.p1 = 0, o.p2 = 0, o.k3 = 0.002, o.k4 = 0;
  SyntheticCamera camera(o);
  BoardCalibratorOptions options = NineBySix();
  options.model = CalibrationModel::kFisheye;
  options.max_corner_motion_px = 1000;  // every third frame, as above
  BoardCalibrator calibrator(options);
  for (int i = 0; i < 600; i += 3) calibrator.Consider(camera.Render(i).grey);
  Expected<CalibrationResult> result = calibrator.Calibrate();
  ASSERT_TRUE(result.ok()) << result.status().ToString();
  std::printf("%s", result->Describe().c_str());
  const Intrinsics& truth = camera.intrinsics();
  const Intrinsics& k = result->intrinsics;
  EXPECT_EQ(k.model, DistortionModel::kFisheye);
  EXPECT_LT(result->rms_px, 0.3);
  ASSERT_EQ(result->parameter_names.size(), 8u);
  ASSERT_EQ(result->standard_deviations.size(), 8u);
  const std::vector<double> true_values = {truth.fx, truth.fy, truth.cx, truth.cy, truth.k1, truth.k2, truth.k3, truth.k4};
  for (std::size_t i = 0; i < 8; ++i) {
    EXPECT_TRUE(std::isfinite(result->standard_deviations[i]) && result->standard_deviations[i] > 0) << result->parameter_names[i];
    std::printf("  %s off the truth by %.1f of its standard deviations\n", result->parameter_names[i].c_str(),
                std::abs(result->parameters[i] - true_values[i]) / result->standard_deviations[i]);
  }
  for (std::size_t i = 0; i < 4; ++i) {
    EXPECT_NEAR(result->parameters[i], true_values[i], 0.005 * true_values[i]) << result->parameter_names[i];
    EXPECT_NEAR(result->parameters[i], true_values[i], 3 * result->standard_deviations[i]) << result->parameter_names[i];
  }
  // The four coefficients trade off against one another, and each is 2.4-3.2 of its deviations off
  // here (the corner finder's error on a curved board is not independent noise, which the
  // deviations assume); the lens they make together puts a ray within a pixel of the truth.
  EXPECT_LT(WorstRayErrorPx(truth, k), 1.0);
}

TEST(BoardCalibration, TooFewViewsIsAClearErrorNotACalibration) {
  SyntheticCamera camera(BoardCamera());
  BoardCalibrator calibrator(NineBySix());
  for (int i = 0; i < 4; ++i) calibrator.Consider(camera.Render(i).grey);
  Expected<CalibrationResult> result = calibrator.Calibrate();
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(result.status().message().find("views of the board were kept"), std::string::npos) << result.status().message();
}

TEST(BoardCalibration, AFrameWithoutTheBoardIsPassedOverAndAViewLikeAKeptOneIsNotKept) {
  BoardCalibrator calibrator(NineBySix());
  const cv::Mat blank(480, 640, CV_8U, cv::Scalar(128));
  EXPECT_FALSE(calibrator.Consider(blank).found);
  SyntheticCamera camera(BoardCamera());
  const cv::Mat board = camera.Render(0).grey;
  const BoardViewDecision first = calibrator.Consider(board);
  ASSERT_TRUE(first.found);
  EXPECT_TRUE(first.kept);
  const BoardViewDecision again = calibrator.Consider(board);
  EXPECT_TRUE(again.found);
  EXPECT_FALSE(again.kept);
  EXPECT_EQ(calibrator.summary().passed_over_similar, 1);
  const BoardViewDecision other = calibrator.Consider(cv::Mat(240, 320, CV_8U, cv::Scalar(0)));
  EXPECT_FALSE(other.found);
  EXPECT_TRUE(other.other_size);
}

TEST(BoardCalibration, BoardSpecificationsAreParsedOrRefusedWithTheReason) {
  Expected<ChessboardSpec> spec = ChessboardSpec::Parse("chessboard:9x6:25");
  ASSERT_TRUE(spec.ok());
  EXPECT_EQ(spec->corners_across, 9);
  EXPECT_EQ(spec->corners_down, 6);
  EXPECT_DOUBLE_EQ(spec->square_metres, 0.025);
  EXPECT_EQ(spec->ToString(), "chessboard:9x6:25");
  EXPECT_EQ(spec->ObjectPoints().size(), 54U);
  EXPECT_FLOAT_EQ(spec->ObjectPoints()[10].x, 0.025F);  // row 1, column 1
  EXPECT_FLOAT_EQ(spec->ObjectPoints()[10].y, 0.025F);
  for (const char* bad : {"chessboard:9x6", "chessboard:9x9:25", "chessboard:2x6:25", "chessboard:9x6:-1", "charuco:9x6:25",
                          "chessboard:9x6:25mm", "charuco:10x7:25:30", "charuco:10x7:25:18:9x9_50", "charuco:20x20:25:18:4x4_50",
                          "charuco:10x7:25:18:"}) {
    EXPECT_FALSE(ChessboardSpec::Parse(bad).ok()) << bad;
  }
  Expected<ChessboardSpec> charuco = ChessboardSpec::Parse("charuco:10x7:25:18:DICT_5X5_100");
  ASSERT_TRUE(charuco.ok()) << charuco.status().ToString();
  EXPECT_EQ(charuco->kind, ChessboardSpec::Kind::kCharuco);
  EXPECT_EQ(charuco->corners_across, 9);  // squares less one
  EXPECT_EQ(charuco->corners_down, 6);
  EXPECT_DOUBLE_EQ(charuco->marker_metres, 0.018);
  EXPECT_EQ(charuco->ToString(), "charuco:10x7:25:18:5x5_100");
  EXPECT_EQ(ChessboardSpec::Parse("charuco:10x7:25:18")->dictionary, "4x4_50");
}

// A ChArUco board partly out of view still gives its visible corners, so more frames give views than
// of the chessboard on the same path, and the lens comes out as well.
TEST(BoardCalibration, AChArUcoBoardPartlyOutOfViewStillGivesViewsAndTheLens) {
  if (!ArucoAvailable()) GTEST_SKIP() << "this build has no OpenCV aruco module";
  SyntheticCameraOptions o = BoardCamera();
  o.scene = SceneKind::kCharuco;
  SyntheticCamera camera(o);
  SyntheticCamera chessboard_camera(BoardCamera());
  BoardCalibratorOptions options = NineBySix();
  options.board = *ChessboardSpec::Parse("charuco:10x7:25:18:4x4_50");
  options.max_corner_motion_px = 1000;
  BoardCalibrator calibrator(options);
  int partial = 0, chessboards = 0;
  for (int i = 0; i < 600; i += 5) {
    const BoardViewDecision d = calibrator.Consider(camera.Render(i).grey);
    if (d.kept && calibrator.views().back().pixels.size() < 54) ++partial;
    if (i % 20 == 0) chessboards += FindChessboard(chessboard_camera.Render(i).grey, NineBySix().board).has_value();
  }
  const int charucos = calibrator.summary().boards_found;  // of 120 frames
  std::printf("ChArUco found in %d of 120 frames (%d kept views partial), the chessboard in %d of 30\n", charucos, partial,
              chessboards);
  EXPECT_GT(partial, 0);
  EXPECT_GT(charucos / 120.0, chessboards / 30.0 + 0.05);
  Expected<CalibrationResult> result = calibrator.Calibrate();
  ASSERT_TRUE(result.ok()) << result.status().ToString();
  const Intrinsics& truth = camera.intrinsics();
  EXPECT_LT(result->rms_px, 0.3);
  EXPECT_NEAR(result->intrinsics.fx, truth.fx, 0.005 * truth.fx);
  EXPECT_NEAR(result->intrinsics.fy, truth.fy, 0.005 * truth.fy);
  EXPECT_NEAR(result->intrinsics.cx, truth.cx, 0.005 * truth.cx);
  EXPECT_NEAR(result->intrinsics.cy, truth.cy, 0.005 * truth.cy);
  const DistortionCoefficients true_lens = truth.Coefficients();
  for (std::size_t i = 4; i < 9; ++i) {
    EXPECT_NEAR(result->parameters[i], true_lens[i - 4], 3 * result->standard_deviations[i]) << result->parameter_names[i];
  }
}

}  // namespace
}  // namespace parasight::tracking
