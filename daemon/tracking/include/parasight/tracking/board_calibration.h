#pragma once
// Camera calibration from a chessboard seen in a stream of frames: the board's inner corners are
// found in each frame (OpenCV's detector, refined to a tenth of a pixel), a frame is kept as a view
// when its board sits somewhere (position, size, tilt) the kept views do not already cover, and
// OpenCV's calibration then solves the pinhole camera with Brown-Conrady distortion (5 or the
// rational 8 coefficients) or the fisheye model over the kept views, dropping views that disagree
// with the rest. What OpenCV's samples leave to the user (which frames to keep, when there are
// enough, how sure each parameter is) is what this class decides and reports.
//
// Not thread-safe; one calibrator per stream of frames.

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "parasight/common/intrinsics.h"
#include "parasight/common/status.h"

namespace parasight::tracking {

// A printed calibration board: a chessboard, or a ChArUco board (a chessboard with an ArUco marker
// in each white square, OpenCV's aruco module: every corner is known by the markers around it, so a
// board partly out of view or partly covered still gives its visible corners). Sizes count inner
// corners along each side; the square's side is in metres.
struct ChessboardSpec {
  enum class Kind { kChessboard, kCharuco };
  Kind kind = Kind::kChessboard;
  int corners_across = 9;
  int corners_down = 6;
  double square_metres = 0.025;
  double marker_metres = 0;           // ChArUco: each marker's side
  std::string dictionary = "4x4_50";  // ChArUco: the markers' dictionary (marker.h's names)

  // "chessboard:COLSxROWS:SQUARE_MM", COLS and ROWS counting inner corners (OpenCV's pattern size),
  // e.g. "chessboard:9x6:25" for OpenCV's sample board of 25 mm squares; or
  // "charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT]", COLS and ROWS counting squares (as ChArUco
  // generators and OpenCV's CharucoBoard do), e.g. "charuco:10x7:25:18:4x4_50".
  static Expected<ChessboardSpec> Parse(const std::string& text);
  std::string ToString() const;
  int Corners() const { return corners_across * corners_down; }
  // The inner corners on the board's plane (z = 0), row-major, in metres; corner id = row x
  // corners_across + column (OpenCV's ChArUco corner ids).
  std::vector<cv::Point3f> ObjectPoints() const;
};

// The board's inner corners in an 8-bit grey image, row-major and refined to a tenth of a pixel, or
// nothing when the whole board is not in view. Images at least 2 x `detect_below_width` wide are
// searched at half size (the search is what costs; a board worth using is large). A ChArUco board
// counts as whole when every corner was found.
std::optional<std::vector<cv::Point2f>> FindChessboard(const cv::Mat& grey, const ChessboardSpec& board,
                                                       int detect_below_width = 320);

// The corners of a board in view, each with its id (ChessboardSpec::ObjectPoints' index).
struct BoardCorners {
  std::vector<cv::Point2f> pixels;
  std::vector<int> ids;
};

// A chessboard's corners when it is wholly in view; a ChArUco board's visible corners when at least
// `min_charuco_corners` of them are found (kUnsupported without OpenCV's aruco module).
Expected<std::optional<BoardCorners>> FindBoardCorners(const cv::Mat& grey, const ChessboardSpec& board,
                                                       int detect_below_width = 320, int min_charuco_corners = 12);

enum class CalibrationModel {
  kBrown5,     // k1 k2 p1 p2 k3: OpenCV's default, for most webcams and camcorders
  kRational8,  // k1 k2 p1 p2 k3 k4 k5 k6: wide lenses with strong barrel distortion
  kFisheye,    // cv::fisheye, equidistant k1..k4: lenses beyond ~120 degrees
};
const char* CalibrationModelName(CalibrationModel model);

struct BoardCalibratorOptions {
  ChessboardSpec board;
  CalibrationModel model = CalibrationModel::kBrown5;
  // Views kept at most; later novel views are passed over once this many are kept (the solve's cost
  // grows with them and 30-40 well-spread views pin a webcam's lens).
  int max_views = 40;
  // Fewest views the solve accepts (OpenCV needs 3; fewer than 10 leaves the distortion loose).
  int min_views = 10;
  // How far (sum of the differences in board centre x and y as shares of the image, board size as a
  // share of the image, and skew) a view must be from every kept view to be kept.
  double min_novelty = 0.15;
  // A board whose corners moved more than this (median, pixels) since the previous frame is passed
  // over: motion blur and a rolling shutter bend it.
  double max_corner_motion_px = 8.0;
  // Frames at least twice this wide are searched for the board at half size (the corners are then
  // refined at full size): the search is what costs, and a board a calibration can use is large.
  int detect_below_width = 320;
  // After the first solve, views whose RMS exceeds this multiple of the median view's are dropped
  // and the solve is repeated once.
  double outlier_view_ratio = 3.0;

  bool IsValid(std::string* error) const;
};

// What happened to one frame.
struct BoardViewDecision {
  bool found = false;  // every inner corner (ChArUco: enough of them) was found
  bool kept = false;
  bool other_size = false;  // the frame's size is not the first frame's (it was not searched)
  std::string why;     // why a found board was not kept
};

struct BoardCalibratorSummary {
  int frames = 0;
  int boards_found = 0;
  int views_kept = 0;
  int passed_over_similar = 0;  // found but too close to a kept view
  int passed_over_motion = 0;   // found but moving too fast
  int passed_over_full = 0;     // found and novel, but max_views were already kept
  double coverage = 0;          // share of the image's 8 x 6 cells with a kept corner in them
  std::string Describe() const;
};

struct CalibrationResult {
  Intrinsics intrinsics;
  double rms_px = 0;                    // over every corner of the views used
  int views_used = 0;
  int views_dropped = 0;                // as outliers after the first solve
  std::vector<double> view_rms_px;      // per view used
  // One standard deviation of each estimated parameter, named as in `parameter_names`: from the
  // solve's Jacobian and residual (OpenCV's for the pinhole models; computed the same way for the
  // fisheye model, where OpenCV gives none).
  std::vector<std::string> parameter_names;
  std::vector<double> parameters;
  std::vector<double> standard_deviations;
  std::string Describe() const;
};

class BoardCalibrator {
 public:
  explicit BoardCalibrator(BoardCalibratorOptions options);

  // Looks for the board in an 8-bit grey frame; every frame must have the first one's size.
  BoardViewDecision Consider(const cv::Mat& grey);
  // Solves over the kept views; fails with a clear status when too few were kept or the solve fails.
  Expected<CalibrationResult> Calibrate() const;

  const BoardCalibratorSummary& summary() const { return summary_; }
  const BoardCalibratorOptions& options() const { return options_; }
  // The kept views' corners with their ids, in the order they were kept.
  const std::vector<BoardCorners>& views() const { return views_; }

 private:
  struct Descriptor {
    double x, y, size, skew;
  };
  // Where the whole board lies in the image (a partly seen ChArUco board is completed through the
  // homography of its visible corners); nothing when that cannot be told.
  std::optional<Descriptor> Describe(const BoardCorners& corners) const;
  void UpdateCoverage(const std::vector<cv::Point2f>& corners);

  BoardCalibratorOptions options_;
  BoardCalibratorSummary summary_;
  cv::Size image_size_;
  std::vector<BoardCorners> views_;
  std::vector<Descriptor> descriptors_;
  BoardCorners previous_corners_;  // the previous frame's board, when it had one
  std::array<bool, 48> covered_{};
};

}  // namespace parasight::tracking
