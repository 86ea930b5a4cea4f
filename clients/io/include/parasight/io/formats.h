#pragma once
// Text formats other tools read: TUM trajectories, PLY point clouds, OpenCV calibration YAML.

#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"

namespace parasight::io {

struct StampedPose {
  double time = 0.0;     // seconds, or the frame index for sources without timestamps
  Pose cam_from_world;
};

// A JSON string literal: quotes and backslashes escaped, control characters as \u00XX (report.json,
// session.json).
std::string JsonString(const std::string& text);

// TUM RGB-D format: one line `time tx ty tz qx qy qz qw` per pose, camera-to-world
// (the camera centre and the world_from_cam rotation), with a comment header.
std::string FormatTum(const std::vector<StampedPose>& poses);
Expected<std::vector<StampedPose>> ParseTum(const std::string& text);

struct ColouredPoint {
  Eigen::Vector3d position;
  std::uint8_t r = 0, g = 0, b = 0;
};
// ASCII PLY with x y z (double) and red green blue (uchar) per vertex.
std::string FormatPly(const std::vector<ColouredPoint>& points);

// OpenCV camera-calibration YAML (camera_matrix, distortion_coefficients, image_width,
// image_height), as written by cv::FileStorage, plus `distortion_model`: plumb_bob (Brown, 4 or 5
// coefficients k1 k2 p1 p2 [k3]), rational_polynomial (8: ... k4 k5 k6), fisheye (4: k1..k4),
// poelman3d with `kappa`, or none. Reading also takes a file without `distortion_model` (OpenCV's
// calibrateCamera output) as Brown with 4, 5, 8 (or 12/14 with zero thin-prism terms) coefficients.
std::string FormatOpenCvCalibration(const Intrinsics& intrinsics);
Expected<Intrinsics> ParseOpenCvCalibration(const std::string& text);
// The same, read from the file at `path` (ReadWholeFile's status when it cannot be read).
Expected<Intrinsics> ReadOpenCvCalibration(const std::string& path);

// Measurement matrices in the format of the low-rank factorization literature (../shared/data/lrmf):
// first line `rows cols`, then one line of `cols` numbers per row, `nan` where missing.
struct MeasurementMatrix {
  Eigen::MatrixXd values;   // NaN where missing
  Eigen::MatrixXd observed; // 1 where present, 0 where missing
};
Expected<MeasurementMatrix> ParseMeasurementMatrix(const std::string& text);

// COLMAP's text model (cameras.txt, images.txt, points3D.txt), readable by COLMAP and pycolmap.
// One camera: PINHOLE, OPENCV (k1 k2 p1 p2) or FULL_OPENCV (with k3..k6) for Brown distortion,
// OPENCV_FISHEYE for the fisheye (Poelman's model has no COLMAP equivalent: it is written as PINHOLE
// and the caller should say so).
struct ColmapImage {
  std::string name;
  Pose cam_from_world;
  std::vector<Eigen::Vector2d> keypoints;
  std::vector<std::int64_t> point_ids;  // per keypoint; -1 when it has no 3D point
};
struct ColmapPoint {
  std::int64_t id = 0;
  Eigen::Vector3d position;
  double error = 0;  // mean reprojection error, pixels
  std::uint8_t r = 128, g = 128, b = 128;
};
struct ColmapModel {
  std::string cameras, images, points;
};
ColmapModel FormatColmapText(const Intrinsics& intrinsics, const std::vector<ColmapImage>& images,
                             const std::vector<ColmapPoint>& points);

// Tracks in the layout of ../shared/data/dinosaur/tracks.txt: one line per track, one "x y" pair per
// frame, "nan nan" where unseen; '#' lines are comments. Rows: frames x tracks, confidence 1 where seen.
struct TrackTable {
  Eigen::MatrixXd u, v, seen;  // frames x tracks
};
Expected<TrackTable> ParseTracks(const std::string& text);

}  // namespace parasight::io
