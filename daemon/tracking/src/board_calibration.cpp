#include "parasight/tracking/board_calibration.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace parasight::tracking {
namespace {

double Median(std::vector<double> values) {
  if (values.empty()) return 0.0;
  const auto middle = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), middle, values.end());
  return *middle;
}

// Median distance between corresponding corners, or between the corners and the reversed list
// (the detector may start from either end of the board): the smaller.
double MedianCornerMotion(const std::vector<cv::Point2f>& a, const std::vector<cv::Point2f>& b) {
  std::vector<double> forward, backward;
  for (std::size_t i = 0; i < a.size(); ++i) {
    forward.push_back(cv::norm(a[i] - b[i]));
    backward.push_back(cv::norm(a[i] - b[b.size() - 1 - i]));
  }
  return std::min(Median(forward), Median(backward));
}

// Per-view RMS reprojection error of a solved camera.
std::vector<double> ViewErrors(const std::vector<std::vector<cv::Point3f>>& objects,
                               const std::vector<std::vector<cv::Point2f>>& images, const std::vector<cv::Mat>& rvecs,
                               const std::vector<cv::Mat>& tvecs, const cv::Mat& camera, const cv::Mat& distortion,
                               bool fisheye) {
  std::vector<double> errors;
  for (std::size_t v = 0; v < objects.size(); ++v) {
    std::vector<cv::Point2f> projected;
    if (fisheye) {
      cv::fisheye::projectPoints(objects[v], projected, rvecs[v], tvecs[v], camera, distortion);
    } else {
      cv::projectPoints(objects[v], rvecs[v], tvecs[v], camera, distortion, projected);
    }
    double sum = 0;
    for (std::size_t i = 0; i < projected.size(); ++i) {
      const cv::Point2f d = projected[i] - images[v][i];
      sum += d.x * d.x + d.y * d.y;
    }
    errors.push_back(std::sqrt(sum / static_cast<double>(std::max<std::size_t>(1, projected.size()))));
  }
  return errors;
}

struct Solve {
  double rms = 0;
  cv::Mat camera, distortion, deviations;
  std::vector<double> view_rms;
};

Expected<Solve> RunSolve(CalibrationModel model, const std::vector<std::vector<cv::Point3f>>& objects,
                         const std::vector<std::vector<cv::Point2f>>& images, cv::Size size) {
  Solve s;
  std::vector<cv::Mat> rvecs, tvecs;
  try {
    if (model == CalibrationModel::kFisheye) {
      s.camera = cv::Mat::eye(3, 3, CV_64F);
      s.distortion = cv::Mat::zeros(4, 1, CV_64F);
      const int flags = cv::fisheye::CALIB_RECOMPUTE_EXTRINSIC | cv::fisheye::CALIB_FIX_SKEW;
      s.rms = cv::fisheye::calibrate(objects, images, size, s.camera, s.distortion, rvecs, tvecs, flags,
                                     cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 200, 1e-10));
    } else {
      const int flags = model == CalibrationModel::kRational8 ? cv::CALIB_RATIONAL_MODEL : 0;
      cv::Mat extrinsic_deviations, view_errors;
      s.rms = cv::calibrateCamera(objects, images, size, s.camera, s.distortion, rvecs, tvecs, s.deviations,
                                  extrinsic_deviations, view_errors, flags,
                                  cv::TermCriteria(cv::TermCriteria::COUNT + cv::TermCriteria::EPS, 100, 1e-10));
    }
  } catch (const cv::Exception& e) {
    return Status(StatusCode::kNumerical, std::string("the calibration solve failed: ") + e.what());
  }
  if (!std::isfinite(s.rms)) return Status(StatusCode::kNumerical, "the calibration solve did not converge");
  s.view_rms = ViewErrors(objects, images, rvecs, tvecs, s.camera, s.distortion, model == CalibrationModel::kFisheye);
  return s;
}

}  // namespace

Expected<ChessboardSpec> ChessboardSpec::Parse(const std::string& text) {
  ChessboardSpec spec;
  int across = 0, down = 0, used = 0;
  double square_mm = 0;
  const std::string prefix = "chessboard:";
  if (text.rfind(prefix, 0) != 0 ||
      std::sscanf(text.c_str() + prefix.size(), "%dx%d:%lf%n", &across, &down, &square_mm, &used) != 3 ||
      prefix.size() + static_cast<std::size_t>(used) != text.size()) {
    return InvalidArgument("board '" + text + "': expected chessboard:COLSxROWS:SQUARE_MM (inner corners, e.g. chessboard:9x6:25)");
  }
  if (across < 3 || down < 3 || across > 100 || down > 100) {
    return InvalidArgument("board '" + text + "': a chessboard needs 3 to 100 inner corners along each side");
  }
  if (across == down) {
    // A square pattern looks the same turned a quarter: the corners' order would be ambiguous.
    return InvalidArgument("board '" + text + "': the two sides need different corner counts (a square board is ambiguous)");
  }
  if (!(square_mm > 0.0 && square_mm < 10000.0)) {
    return InvalidArgument("board '" + text + "': the square size must be a positive number of millimetres");
  }
  spec.corners_across = across;
  spec.corners_down = down;
  spec.square_metres = square_mm / 1000.0;
  return spec;
}

std::string ChessboardSpec::ToString() const {
  char text[80];
  std::snprintf(text, sizeof text, "chessboard:%dx%d:%g", corners_across, corners_down, square_metres * 1000.0);
  return text;
}

std::vector<cv::Point3f> ChessboardSpec::ObjectPoints() const {
  std::vector<cv::Point3f> points;
  for (int r = 0; r < corners_down; ++r) {
    for (int c = 0; c < corners_across; ++c) {
      points.emplace_back(static_cast<float>(c * square_metres), static_cast<float>(r * square_metres), 0.0F);
    }
  }
  return points;
}

const char* CalibrationModelName(CalibrationModel model) {
  switch (model) {
    case CalibrationModel::kBrown5: return "brown";
    case CalibrationModel::kRational8: return "rational";
    case CalibrationModel::kFisheye: return "fisheye";
  }
  return "unknown";
}

bool BoardCalibratorOptions::IsValid(std::string* error) const {
  auto fail = [&](const char* why) {
    if (error) *error = why;
    return false;
  };
  if (board.corners_across < 3 || board.corners_down < 3) return fail("calibration: the board needs at least 3 x 3 inner corners");
  if (!(board.square_metres > 0)) return fail("calibration: the board's square size must be positive");
  if (min_views < 3) return fail("calibration: min_views must be at least 3");
  if (max_views < min_views) return fail("calibration: max_views must be at least min_views");
  if (!(min_novelty >= 0)) return fail("calibration: min_novelty must be >= 0");
  if (!(max_corner_motion_px > 0)) return fail("calibration: max_corner_motion_px must be positive");
  if (!(outlier_view_ratio > 1)) return fail("calibration: outlier_view_ratio must be greater than 1");
  if (detect_below_width < 16) return fail("calibration: detect_below_width must be at least 16 pixels");
  return true;
}

std::string BoardCalibratorSummary::Describe() const {
  char line[320];
  std::snprintf(line, sizeof line,
                "%d frames, board found in %d, %d views kept (%d passed over as like a kept view, %d as moving, %d with "
                "enough views), image coverage %.0f %%",
                frames, boards_found, views_kept, passed_over_similar, passed_over_motion, passed_over_full, 100 * coverage);
  return line;
}

std::string CalibrationResult::Describe() const {
  std::string out;
  char line[200];
  std::snprintf(line, sizeof line, "RMS %.3f px over %d views (%d dropped as outliers)\n", rms_px, views_used, views_dropped);
  out += line;
  for (std::size_t i = 0; i < parameters.size(); ++i) {
    if (i < standard_deviations.size()) {
      std::snprintf(line, sizeof line, "  %-3s %12.6g +- %.3g\n", parameter_names[i].c_str(), parameters[i], standard_deviations[i]);
    } else {
      std::snprintf(line, sizeof line, "  %-3s %12.6g\n", parameter_names[i].c_str(), parameters[i]);
    }
    out += line;
  }
  return out;
}

std::optional<std::vector<cv::Point2f>> FindChessboard(const cv::Mat& grey, const ChessboardSpec& board, int detect_below_width) {
  if (grey.empty() || grey.type() != CV_8UC1) return std::nullopt;
  const cv::Size pattern(board.corners_across, board.corners_down);
  std::vector<cv::Point2f> corners;
  // The detector's cost grows with the clutter around the board (a few frames a second at 640 x 480
  // on a busy desk): it runs on a half-size image, and the corners are refined at full size below.
  const int flags = cv::CALIB_CB_ADAPTIVE_THRESH | cv::CALIB_CB_NORMALIZE_IMAGE | cv::CALIB_CB_FAST_CHECK;
  bool found = false;
  if (grey.cols >= 2 * detect_below_width) {
    cv::Mat half;
    cv::resize(grey, half, cv::Size(grey.cols / 2, grey.rows / 2), 0, 0, cv::INTER_AREA);
    found = cv::findChessboardCorners(half, pattern, corners, flags);
    // Half-size pixel centres sit at full-size (2 x + 0.5).
    for (cv::Point2f& p : corners) p = p * 2.0F + cv::Point2f(0.5F, 0.5F);
  } else {
    found = cv::findChessboardCorners(grey, pattern, corners, flags);
  }
  if (!found || corners.size() != static_cast<std::size_t>(pattern.area())) return std::nullopt;
  // The refinement window must stay inside one square: under half the corner spacing.
  double spacing = 1e9;
  for (int i = 0; i + 1 < board.corners_across; ++i) {
    spacing = std::min(spacing, static_cast<double>(cv::norm(corners[static_cast<std::size_t>(i + 1)] - corners[static_cast<std::size_t>(i)])));
  }
  const int half_window = std::clamp(static_cast<int>(0.4 * spacing), 2, 11);
  cv::cornerSubPix(grey, corners, cv::Size(half_window, half_window), cv::Size(-1, -1),
                   cv::TermCriteria(cv::TermCriteria::EPS + cv::TermCriteria::COUNT, 40, 0.01));
  return corners;
}

BoardCalibrator::BoardCalibrator(BoardCalibratorOptions options) : options_(std::move(options)) {}

BoardCalibrator::Descriptor BoardCalibrator::Describe(const std::vector<cv::Point2f>& c) const {
  const int across = options_.board.corners_across, down = options_.board.corners_down;
  const cv::Point2f a = c[0], b = c[static_cast<std::size_t>(across - 1)];
  const cv::Point2f d = c[static_cast<std::size_t>((down - 1) * across)], e = c[c.size() - 1];
  cv::Point2f centre(0, 0);
  for (const cv::Point2f& p : c) centre += p;
  centre *= 1.0F / static_cast<float>(c.size());
  // The outer corners' quadrilateral a-b-e-d: its area (shoelace) and the angle at a.
  const std::vector<cv::Point2f> quad = {a, b, e, d};
  const double area = std::abs(cv::contourArea(quad));
  const cv::Point2f ab = b - a, ad = d - a;
  const double angle = std::acos(std::clamp(ab.dot(ad) / (cv::norm(ab) * cv::norm(ad) + 1e-12), -1.0, 1.0));
  Descriptor out;
  out.x = centre.x / image_size_.width;
  out.y = centre.y / image_size_.height;
  out.size = std::sqrt(area / (static_cast<double>(image_size_.width) * image_size_.height));
  out.skew = std::min(1.0, 2.0 * std::abs(M_PI / 2 - angle));
  return out;
}

void BoardCalibrator::UpdateCoverage(const std::vector<cv::Point2f>& corners) {
  for (const cv::Point2f& p : corners) {
    const int cx = std::clamp(static_cast<int>(8.0 * p.x / image_size_.width), 0, 7);
    const int cy = std::clamp(static_cast<int>(6.0 * p.y / image_size_.height), 0, 5);
    covered_[static_cast<std::size_t>(cy * 8 + cx)] = true;
  }
  summary_.coverage = static_cast<double>(std::count(covered_.begin(), covered_.end(), true)) / 48.0;
}

BoardViewDecision BoardCalibrator::Consider(const cv::Mat& grey) {
  BoardViewDecision decision;
  ++summary_.frames;
  if (grey.empty() || grey.type() != CV_8UC1) {
    decision.why = "not an 8-bit grey image";
    return decision;
  }
  if (image_size_.area() == 0) image_size_ = grey.size();
  if (grey.size() != image_size_) {
    decision.other_size = true;
    decision.why = "the frame's size differs from the first frame's";
    return decision;
  }
  std::optional<std::vector<cv::Point2f>> corners = FindChessboard(grey, options_.board, options_.detect_below_width);
  const std::vector<cv::Point2f> previous = std::move(previous_corners_);
  previous_corners_.clear();
  if (!corners) {
    decision.why = "no whole board in view";
    return decision;
  }
  decision.found = true;
  ++summary_.boards_found;
  previous_corners_ = *corners;
  if (previous.size() == corners->size() && MedianCornerMotion(*corners, previous) > options_.max_corner_motion_px) {
    ++summary_.passed_over_motion;
    decision.why = "the board moves too fast (blur and the rolling shutter bend it)";
    return decision;
  }
  const Descriptor d = Describe(*corners);
  for (const Descriptor& kept : descriptors_) {
    const double distance = std::abs(d.x - kept.x) + std::abs(d.y - kept.y) + std::abs(d.size - kept.size) + std::abs(d.skew - kept.skew);
    if (distance < options_.min_novelty) {
      ++summary_.passed_over_similar;
      decision.why = "like a view already kept";
      return decision;
    }
  }
  if (static_cast<int>(views_.size()) >= options_.max_views) {
    ++summary_.passed_over_full;
    decision.why = "enough views kept";
    return decision;
  }
  views_.push_back(*corners);
  descriptors_.push_back(d);
  UpdateCoverage(*corners);
  summary_.views_kept = static_cast<int>(views_.size());
  decision.kept = true;
  return decision;
}

Expected<CalibrationResult> BoardCalibrator::Calibrate() const {
  if (static_cast<int>(views_.size()) < options_.min_views) {
    return Status(StatusCode::kFailedPrecondition,
                  "only " + std::to_string(views_.size()) + " views of the board were kept, " + std::to_string(options_.min_views) +
                      " are needed: show the board at more places and tilts (" + summary_.Describe() + ")");
  }
  const std::vector<cv::Point3f> board = options_.board.ObjectPoints();
  std::vector<std::vector<cv::Point3f>> objects(views_.size(), board);
  std::vector<std::vector<cv::Point2f>> images = views_;
  Expected<Solve> solve = RunSolve(options_.model, objects, images, image_size_);
  if (!solve.ok()) return solve.status();
  CalibrationResult result;
  // A view far worse than the rest (a misdetected board, a frame torn by the rolling shutter) pulls
  // the solve towards itself: dropped, and the rest solved again.
  const double median = Median(solve->view_rms);
  std::vector<std::vector<cv::Point2f>> kept;
  for (std::size_t v = 0; v < images.size(); ++v) {
    if (solve->view_rms[v] <= options_.outlier_view_ratio * median) kept.push_back(images[v]);
  }
  if (kept.size() < images.size() && static_cast<int>(kept.size()) >= options_.min_views) {
    result.views_dropped = static_cast<int>(images.size() - kept.size());
    images = std::move(kept);
    objects.resize(images.size());
    solve = RunSolve(options_.model, objects, images, image_size_);
    if (!solve.ok()) return solve.status();
  }
  result.rms_px = solve->rms;
  result.views_used = static_cast<int>(images.size());
  result.view_rms_px = solve->view_rms;

  Intrinsics& k = result.intrinsics;
  k.width = image_size_.width;
  k.height = image_size_.height;
  k.fx = solve->camera.at<double>(0, 0);
  k.fy = solve->camera.at<double>(1, 1);
  k.cx = solve->camera.at<double>(0, 2);
  k.cy = solve->camera.at<double>(1, 2);
  const cv::Mat d = solve->distortion.reshape(1, 1);
  auto coefficient = [&](int i) { return i < d.cols ? d.at<double>(0, i) : 0.0; };
  result.parameter_names = {"fx", "fy", "cx", "cy"};
  if (options_.model == CalibrationModel::kFisheye) {
    k.model = DistortionModel::kFisheye;
    k.k1 = coefficient(0), k.k2 = coefficient(1), k.k3 = coefficient(2), k.k4 = coefficient(3);
    for (const char* name : {"k1", "k2", "k3", "k4"}) result.parameter_names.emplace_back(name);
  } else {
    k.model = DistortionModel::kBrown;
    k.k1 = coefficient(0), k.k2 = coefficient(1), k.p1 = coefficient(2), k.p2 = coefficient(3), k.k3 = coefficient(4);
    for (const char* name : {"k1", "k2", "p1", "p2", "k3"}) result.parameter_names.emplace_back(name);
    if (options_.model == CalibrationModel::kRational8) {
      k.k4 = coefficient(5), k.k5 = coefficient(6), k.k6 = coefficient(7);
      for (const char* name : {"k4", "k5", "k6"}) result.parameter_names.emplace_back(name);
    }
    // OpenCV's order: fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6 s1..s4 tx ty.
    for (std::size_t i = 0; i < result.parameter_names.size(); ++i) {
      result.standard_deviations.push_back(solve->deviations.at<double>(static_cast<int>(i)));
    }
  }
  const DistortionCoefficients c = k.Coefficients();
  result.parameters = {k.fx, k.fy, k.cx, k.cy};
  for (std::size_t i = 4; i < result.parameter_names.size(); ++i) result.parameters.push_back(c[i - 4]);
  std::string why;
  if (!k.IsValid(&why)) return Status(StatusCode::kNumerical, "the calibration is not a usable camera: " + why);
  return result;
}

}  // namespace parasight::tracking
