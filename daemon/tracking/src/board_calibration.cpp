#include "parasight/tracking/board_calibration.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <numeric>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#ifdef PARASIGHT_HAVE_ARUCO
#include <opencv2/aruco/charuco.hpp>
#endif

#include "parasight/tracking/marker.h"

namespace parasight::tracking {
namespace {

double Median(std::vector<double> values) {
  if (values.empty()) return 0.0;
  const auto middle = values.begin() + static_cast<std::ptrdiff_t>(values.size() / 2);
  std::nth_element(values.begin(), middle, values.end());
  return *middle;
}

// Median distance between corresponding corners, or between the corners and the reversed list
// (a chessboard's detector may start from either end of the board): the smaller. Corners known by
// id (ChArUco) are matched by id; nothing shared gives 0.
double MedianCornerMotion(const BoardCorners& a, const BoardCorners& b, bool by_id) {
  std::vector<double> forward, backward;
  if (by_id) {
    for (std::size_t i = 0; i < a.ids.size(); ++i) {
      const auto j = std::find(b.ids.begin(), b.ids.end(), a.ids[i]);
      if (j != b.ids.end()) forward.push_back(cv::norm(a.pixels[i] - b.pixels[static_cast<std::size_t>(j - b.ids.begin())]));
    }
    return Median(forward);
  }
  if (a.pixels.size() != b.pixels.size()) return 0.0;
  for (std::size_t i = 0; i < a.pixels.size(); ++i) {
    forward.push_back(cv::norm(a.pixels[i] - b.pixels[i]));
    backward.push_back(cv::norm(a.pixels[i] - b.pixels[b.pixels.size() - 1 - i]));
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

// One standard deviation of each of fx fy cx cy k1..k4 after a fisheye solve, which OpenCV does
// not give: the Gauss-Newton normal matrix of every corner's reprojection at the solution
// (cv::fisheye::projectPoints's Jacobian), each view's pose eliminated by its Schur complement,
// inverted and scaled by the residual variance over the degrees of freedom left, as
// cv::calibrateCamera computes its own.
cv::Mat FisheyeDeviations(const std::vector<std::vector<cv::Point3f>>& objects,
                          const std::vector<std::vector<cv::Point2f>>& images, const std::vector<cv::Mat>& rvecs,
                          const std::vector<cv::Mat>& tvecs, const cv::Mat& camera, const cv::Mat& distortion) {
  constexpr int kIntrinsics = 8;  // fx fy cx cy k1 k2 k3 k4 (skew fixed)
  constexpr int kPose = 6;        // the view's rotation vector and translation
  cv::Mat reduced = cv::Mat::zeros(kIntrinsics, kIntrinsics, CV_64F);
  double squared_error = 0;
  std::size_t residuals = 0;
  for (std::size_t v = 0; v < objects.size(); ++v) {
    std::vector<cv::Point2f> projected;
    cv::Mat jacobian;  // 2n x 15: focal 2, centre 2, k 4, rotation 3, translation 3, skew 1
    cv::fisheye::projectPoints(objects[v], projected, rvecs[v], tvecs[v], camera, distortion, 0.0, jacobian);
    const cv::Mat intrinsic = jacobian.colRange(0, kIntrinsics);
    const cv::Mat pose = jacobian.colRange(kIntrinsics, kIntrinsics + kPose);
    const cv::Mat cross = intrinsic.t() * pose;
    cv::Mat pose_inverse;
    if (cv::invert(pose.t() * pose, pose_inverse, cv::DECOMP_CHOLESKY) == 0) return cv::Mat();
    reduced += intrinsic.t() * intrinsic - cross * pose_inverse * cross.t();
    for (std::size_t i = 0; i < projected.size(); ++i) {
      const cv::Point2f d = projected[i] - images[v][i];
      squared_error += static_cast<double>(d.x) * d.x + static_cast<double>(d.y) * d.y;
    }
    residuals += 2 * projected.size();
  }
  const std::size_t parameters = kIntrinsics + kPose * objects.size();
  cv::Mat covariance;
  if (residuals <= parameters || cv::invert(reduced, covariance, cv::DECOMP_CHOLESKY) == 0) return cv::Mat();
  const double variance = squared_error / static_cast<double>(residuals - parameters);
  cv::Mat deviations(kIntrinsics, 1, CV_64F);
  for (int i = 0; i < kIntrinsics; ++i) deviations.at<double>(i) = std::sqrt(std::max(0.0, covariance.at<double>(i, i) * variance));
  return deviations;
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
  if (model == CalibrationModel::kFisheye) s.deviations = FisheyeDeviations(objects, images, rvecs, tvecs, s.camera, s.distortion);
  return s;
}

Expected<ChessboardSpec> ParseCharuco(const std::string& text) {
  ChessboardSpec spec;
  spec.kind = ChessboardSpec::Kind::kCharuco;
  int squares_across = 0, squares_down = 0, used = 0;
  double square_mm = 0, marker_mm = 0;
  const std::string prefix = "charuco:";
  const auto usage = [&](const std::string& why) {
    return InvalidArgument("board '" + text + "': " + why +
                           " (expected charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT], squares, e.g. charuco:10x7:25:18:4x4_50)");
  };
  if (std::sscanf(text.c_str() + prefix.size(), "%dx%d:%lf:%lf%n", &squares_across, &squares_down, &square_mm, &marker_mm, &used) != 4) {
    return usage("four fields");
  }
  const std::string rest = text.substr(prefix.size() + static_cast<std::size_t>(used));
  if (!rest.empty()) {
    if (rest[0] != ':') return usage("a dictionary after ':'");
    spec.dictionary = ArucoDictionaryName(rest.substr(1));
    if (ArucoDictionaryId(spec.dictionary) < 0) return usage("unknown dictionary '" + rest.substr(1) + "'");
  }
  if (squares_across < 3 || squares_down < 3 || squares_across > 100 || squares_down > 100) {
    return usage("a ChArUco board needs 3 to 100 squares along each side");
  }
  if (!(square_mm > 0.0 && square_mm < 10000.0) || !(marker_mm > 0.0 && marker_mm < square_mm)) {
    return usage("the square must be a positive number of millimetres and the marker smaller than the square");
  }
  // Markers sit in the white squares: half of them, each a different code of the dictionary.
  if (squares_across * squares_down / 2 > ArucoDictionaryCodes(spec.dictionary)) {
    return usage("the board has more markers than the dictionary " + spec.dictionary + " has codes");
  }
  spec.corners_across = squares_across - 1;
  spec.corners_down = squares_down - 1;
  spec.square_metres = square_mm / 1000.0;
  spec.marker_metres = marker_mm / 1000.0;
  return spec;
}

}  // namespace

Expected<ChessboardSpec> ChessboardSpec::Parse(const std::string& text) {
  if (text.rfind("charuco:", 0) == 0) return ParseCharuco(text);
  ChessboardSpec spec;
  int across = 0, down = 0, used = 0;
  double square_mm = 0;
  const std::string prefix = "chessboard:";
  if (text.rfind(prefix, 0) != 0 ||
      std::sscanf(text.c_str() + prefix.size(), "%dx%d:%lf%n", &across, &down, &square_mm, &used) != 3 ||
      prefix.size() + static_cast<std::size_t>(used) != text.size()) {
    return InvalidArgument("board '" + text +
                           "': expected chessboard:COLSxROWS:SQUARE_MM (inner corners, e.g. chessboard:9x6:25) or "
                           "charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT] (squares, e.g. charuco:10x7:25:18)");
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
  char text[120];
  if (kind == Kind::kCharuco) {
    std::snprintf(text, sizeof text, "charuco:%dx%d:%g:%g:%s", corners_across + 1, corners_down + 1, square_metres * 1000.0,
                  marker_metres * 1000.0, dictionary.c_str());
  } else {
    std::snprintf(text, sizeof text, "chessboard:%dx%d:%g", corners_across, corners_down, square_metres * 1000.0);
  }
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
  if (board.kind == ChessboardSpec::Kind::kCharuco && !(board.marker_metres > 0 && board.marker_metres < board.square_metres)) {
    return fail("calibration: a ChArUco board's markers must be smaller than its squares");
  }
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
  if (board.kind == ChessboardSpec::Kind::kCharuco) {
    Expected<std::optional<BoardCorners>> found = FindBoardCorners(grey, board, detect_below_width, board.Corners());
    if (!found.ok() || !*found || (*found)->pixels.size() != static_cast<std::size_t>(board.Corners())) return std::nullopt;
    std::vector<cv::Point2f> ordered(static_cast<std::size_t>(board.Corners()));
    for (std::size_t i = 0; i < (*found)->ids.size(); ++i) ordered[static_cast<std::size_t>((*found)->ids[i])] = (*found)->pixels[i];
    return ordered;
  }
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

Expected<std::optional<BoardCorners>> FindBoardCorners(const cv::Mat& grey, const ChessboardSpec& board, int detect_below_width,
                                                       int min_charuco_corners) {
  if (grey.empty() || grey.type() != CV_8UC1) return InvalidArgument("FindBoardCorners: needs an 8-bit grey image");
  if (board.kind == ChessboardSpec::Kind::kChessboard) {
    std::optional<std::vector<cv::Point2f>> corners = FindChessboard(grey, board, detect_below_width);
    if (!corners) return std::optional<BoardCorners>{};
    BoardCorners out;
    out.pixels = std::move(*corners);
    out.ids.resize(out.pixels.size());
    std::iota(out.ids.begin(), out.ids.end(), 0);
    return std::optional<BoardCorners>(std::move(out));
  }
#ifdef PARASIGHT_HAVE_ARUCO
  const cv::Ptr<cv::aruco::Dictionary> dictionary = cv::aruco::getPredefinedDictionary(ArucoDictionaryId(board.dictionary));
  const cv::Ptr<cv::aruco::CharucoBoard> charuco =
      cv::aruco::CharucoBoard::create(board.corners_across + 1, board.corners_down + 1, static_cast<float>(board.square_metres),
                                      static_cast<float>(board.marker_metres), dictionary);
  std::vector<std::vector<cv::Point2f>> marker_corners;
  std::vector<int> marker_ids;
  cv::aruco::detectMarkers(grey, dictionary, marker_corners, marker_ids);
  if (marker_ids.empty()) return std::optional<BoardCorners>{};
  // Each corner between two markers is placed through their local homography and refined on the
  // image (OpenCV's interpolation, with its corner refinement).
  std::vector<cv::Point2f> corners;
  std::vector<int> ids;
  cv::aruco::interpolateCornersCharuco(marker_corners, marker_ids, grey, charuco, corners, ids);
  if (static_cast<int>(ids.size()) < std::max(4, min_charuco_corners)) return std::optional<BoardCorners>{};
  BoardCorners out;
  out.pixels = std::move(corners);
  out.ids = std::move(ids);
  return std::optional<BoardCorners>(std::move(out));
#else
  (void)detect_below_width;
  (void)min_charuco_corners;
  return ArucoMissing("a ChArUco board");
#endif
}

BoardCalibrator::BoardCalibrator(BoardCalibratorOptions options) : options_(std::move(options)) {}

std::optional<BoardCalibrator::Descriptor> BoardCalibrator::Describe(const BoardCorners& seen) const {
  const int across = options_.board.corners_across, down = options_.board.corners_down;
  const std::size_t all = static_cast<std::size_t>(across * down);
  std::vector<cv::Point2f> c;
  if (seen.pixels.size() == all) {
    c.resize(all);
    for (std::size_t i = 0; i < all; ++i) c[static_cast<std::size_t>(seen.ids[i])] = seen.pixels[i];
  } else {
    // Part of a ChArUco board: the whole board where the homography of its visible corners puts it.
    const std::vector<cv::Point3f> object = options_.board.ObjectPoints();
    std::vector<cv::Point2f> plane;
    for (int id : seen.ids) plane.emplace_back(object[static_cast<std::size_t>(id)].x, object[static_cast<std::size_t>(id)].y);
    const cv::Mat h = cv::findHomography(plane, seen.pixels, 0);
    if (h.empty()) return std::nullopt;
    std::vector<cv::Point2f> whole;
    for (const cv::Point3f& p : object) whole.emplace_back(p.x, p.y);
    cv::perspectiveTransform(whole, c, h);
  }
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
  Expected<std::optional<BoardCorners>> found = FindBoardCorners(grey, options_.board, options_.detect_below_width);
  const BoardCorners previous = std::move(previous_corners_);
  previous_corners_ = {};
  if (!found.ok()) {
    decision.why = found.status().message();
    return decision;
  }
  if (!*found) {
    decision.why = options_.board.kind == ChessboardSpec::Kind::kCharuco ? "too few board corners in view" : "no whole board in view";
    return decision;
  }
  const BoardCorners& corners = **found;
  decision.found = true;
  ++summary_.boards_found;
  previous_corners_ = corners;
  const bool by_id = options_.board.kind == ChessboardSpec::Kind::kCharuco;
  if (!previous.pixels.empty() && MedianCornerMotion(corners, previous, by_id) > options_.max_corner_motion_px) {
    ++summary_.passed_over_motion;
    decision.why = "the board moves too fast (blur and the rolling shutter bend it)";
    return decision;
  }
  const std::optional<Descriptor> described = Describe(corners);
  if (!described) {
    decision.why = "where the board lies cannot be told from its visible corners";
    return decision;
  }
  const Descriptor d = *described;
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
  views_.push_back(corners);
  descriptors_.push_back(d);
  UpdateCoverage(corners.pixels);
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
  std::vector<std::vector<cv::Point3f>> objects;
  std::vector<std::vector<cv::Point2f>> images;
  for (const BoardCorners& view : views_) {
    std::vector<cv::Point3f> object;
    for (int id : view.ids) object.push_back(board[static_cast<std::size_t>(id)]);
    objects.push_back(std::move(object));
    images.push_back(view.pixels);
  }
  Expected<Solve> solve = RunSolve(options_.model, objects, images, image_size_);
  if (!solve.ok()) return solve.status();
  CalibrationResult result;
  // A view far worse than the rest (a misdetected board, a frame torn by the rolling shutter) pulls
  // the solve towards itself: dropped, and the rest solved again.
  const double median = Median(solve->view_rms);
  std::vector<std::vector<cv::Point2f>> kept;
  std::vector<std::vector<cv::Point3f>> kept_objects;
  for (std::size_t v = 0; v < images.size(); ++v) {
    if (solve->view_rms[v] > options_.outlier_view_ratio * median) continue;
    kept.push_back(images[v]);
    kept_objects.push_back(objects[v]);
  }
  if (kept.size() < images.size() && static_cast<int>(kept.size()) >= options_.min_views) {
    result.views_dropped = static_cast<int>(images.size() - kept.size());
    images = std::move(kept);
    objects = std::move(kept_objects);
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
    // fx fy cx cy k1..k4, in the order of parameter_names; none when the normal matrix is singular.
    for (int i = 0; i < solve->deviations.rows; ++i) result.standard_deviations.push_back(solve->deviations.at<double>(i));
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
