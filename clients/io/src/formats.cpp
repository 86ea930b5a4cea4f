#include "parasight/io/formats.h"

#include <cmath>
#include <map>
#include <cstdio>
#include <cstdlib>
#include <sstream>

#include <opencv2/core.hpp>

namespace parasight::io {

std::string FormatTum(const std::vector<StampedPose>& poses) {
  std::string out = "# time tx ty tz qx qy qz qw (camera-to-world)\n";
  char line[256];
  for (const StampedPose& p : poses) {
    const Pose world_from_cam = p.cam_from_world.Inverse();
    const Eigen::Vector3d& t = world_from_cam.translation();
    const Eigen::Quaterniond& q = world_from_cam.rotation();
    std::snprintf(line, sizeof line, "%.6f %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", p.time, t.x(), t.y(),
                  t.z(), q.x(), q.y(), q.z(), q.w());
    out += line;
  }
  return out;
}

Expected<std::vector<StampedPose>> ParseTum(const std::string& text) {
  std::vector<StampedPose> poses;
  std::istringstream in(text);
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    double v[8];
    for (double& x : v) {
      if (!(fields >> x)) {
        return InvalidArgument("TUM line " + std::to_string(number) + ": expected 8 numbers");
      }
    }
    const Eigen::Quaterniond q(v[7], v[4], v[5], v[6]);
    if (std::abs(q.norm() - 1.0) > 1e-3) {
      return InvalidArgument("TUM line " + std::to_string(number) + ": quaternion is not unit length");
    }
    poses.push_back({v[0], Pose(q, Eigen::Vector3d(v[1], v[2], v[3])).Inverse()});
  }
  return poses;
}

std::string FormatPly(const std::vector<ColouredPoint>& points) {
  std::string out = "ply\nformat ascii 1.0\ncomment written by parasight\nelement vertex " +
                    std::to_string(points.size()) +
                    "\nproperty double x\nproperty double y\nproperty double z\n"
                    "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n";
  char line[160];
  for (const ColouredPoint& p : points) {
    std::snprintf(line, sizeof line, "%.6f %.6f %.6f %u %u %u\n", p.position.x(), p.position.y(),
                  p.position.z(), p.r, p.g, p.b);
    out += line;
  }
  return out;
}

std::string FormatOpenCvCalibration(const Intrinsics& k) {
  cv::FileStorage fs(".yaml", cv::FileStorage::WRITE | cv::FileStorage::MEMORY);
  fs << "image_width" << k.width;
  fs << "image_height" << k.height;
  const cv::Matx33d camera(k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1);
  fs << "camera_matrix" << cv::Mat(camera);
  const cv::Matx<double, 1, 5> dist(k.model == DistortionModel::kBrown ? k.k1 : 0.0,
                                    k.model == DistortionModel::kBrown ? k.k2 : 0.0, 0, 0, 0);
  fs << "distortion_coefficients" << cv::Mat(dist);
  switch (k.model) {
    case DistortionModel::kNone: fs << "distortion_model" << "none"; break;
    case DistortionModel::kBrown: fs << "distortion_model" << "plumb_bob"; break;
    case DistortionModel::kPoelman3D:
      fs << "distortion_model" << "poelman3d";
      fs << "kappa" << k.kappa;
      break;
  }
  return fs.releaseAndGetString();
}

Expected<Intrinsics> ParseOpenCvCalibration(const std::string& text) {
  try {
    cv::FileStorage fs(text, cv::FileStorage::READ | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
    if (!fs.isOpened()) return InvalidArgument("not an OpenCV calibration YAML file");
    Intrinsics k;
    fs["image_width"] >> k.width;
    fs["image_height"] >> k.height;
    cv::Mat camera, dist;
    fs["camera_matrix"] >> camera;
    fs["distortion_coefficients"] >> dist;
    if (camera.rows != 3 || camera.cols != 3) return InvalidArgument("camera_matrix must be 3x3");
    camera.convertTo(camera, CV_64F);
    k.fx = camera.at<double>(0, 0);
    k.fy = camera.at<double>(1, 1);
    k.cx = camera.at<double>(0, 2);
    k.cy = camera.at<double>(1, 2);
    std::string model;
    fs["distortion_model"] >> model;
    if (model == "poelman3d") {
      k.model = DistortionModel::kPoelman3D;
      fs["kappa"] >> k.kappa;
    } else if (!dist.empty()) {
      dist.convertTo(dist, CV_64F);
      dist = dist.reshape(1, 1);
      k.k1 = dist.at<double>(0, 0);
      k.k2 = dist.cols > 1 ? dist.at<double>(0, 1) : 0.0;
      if (k.k1 != 0.0 || k.k2 != 0.0) k.model = DistortionModel::kBrown;
    }
    std::string why;
    if (!k.IsValid(&why)) return InvalidArgument("calibration: " + why);
    return k;
  } catch (const cv::Exception& e) {
    return InvalidArgument(std::string("cannot parse calibration YAML: ") + e.what());
  }
}

Expected<MeasurementMatrix> ParseMeasurementMatrix(const std::string& text) {
  const char* p = text.c_str();
  char* end = nullptr;
  const long rows = std::strtol(p, &end, 10);
  if (end == p) return InvalidArgument("matrix file: first line must be `rows cols`");
  p = end;
  const long cols = std::strtol(p, &end, 10);
  if (end == p || rows <= 0 || cols <= 0 || rows > 1000000 || cols > 10000000 || rows * cols > 200000000L) {
    return InvalidArgument("matrix file: bad size `" + std::to_string(rows) + " " + std::to_string(cols) + "`");
  }
  p = end;
  MeasurementMatrix m;
  m.values.resize(rows, cols);
  m.observed = Eigen::MatrixXd::Zero(rows, cols);
  for (long i = 0; i < rows; ++i) {
    for (long j = 0; j < cols; ++j) {
      while (*p == ' ' || *p == '\t' || *p == '\n' || *p == '\r') ++p;
      if (*p == '\0') {
        return InvalidArgument("matrix file: ended at row " + std::to_string(i) + ", column " + std::to_string(j) +
                               " of " + std::to_string(rows) + "x" + std::to_string(cols));
      }
      const double v = std::strtod(p, &end);
      if (end == p) return InvalidArgument("matrix file: not a number at row " + std::to_string(i) + ", column " + std::to_string(j));
      p = end;
      m.values(i, j) = v;
      if (std::isfinite(v)) {
        m.observed(i, j) = 1.0;
      } else if (!std::isnan(v)) {
        return InvalidArgument("matrix file: infinite value at row " + std::to_string(i) + ", column " + std::to_string(j));
      }
    }
  }
  while (*p == ' ' || *p == '\t' || *p == '\n' || *p == '\r') ++p;
  if (*p != '\0') return InvalidArgument("matrix file: more numbers than `rows cols` announces");
  return m;
}

ColmapModel FormatColmapText(const Intrinsics& k, const std::vector<ColmapImage>& images,
                             const std::vector<ColmapPoint>& points) {
  ColmapModel model;
  std::ostringstream cameras, out_images, out_points;
  cameras.precision(17);
  out_images.precision(17);
  out_points.precision(17);
  cameras << "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
          << "# Number of cameras: 1\n";
  if (k.model == DistortionModel::kBrown && k.fx == k.fy) {
    cameras << "1 RADIAL " << k.width << " " << k.height << " " << k.fx << " " << k.cx << " " << k.cy << " " << k.k1 << " "
            << k.k2 << "\n";
  } else {
    cameras << "1 PINHOLE " << k.width << " " << k.height << " " << k.fx << " " << k.fy << " " << k.cx << " " << k.cy << "\n";
  }
  // points3D.txt needs each point's track as (IMAGE_ID, POINT2D_IDX).
  std::map<std::int64_t, std::vector<std::pair<std::size_t, std::size_t>>> tracks;
  std::size_t observations = 0;
  for (std::size_t i = 0; i < images.size(); ++i) {
    for (std::size_t j = 0; j < images[i].point_ids.size(); ++j) {
      if (images[i].point_ids[j] >= 0) {
        tracks[images[i].point_ids[j]].emplace_back(i + 1, j);
        ++observations;
      }
    }
  }
  out_images << "# Image list with two lines of data per image:\n"
             << "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n"
             << "# Number of images: " << images.size() << ", mean observations per image: "
             << (images.empty() ? 0.0 : static_cast<double>(observations) / static_cast<double>(images.size())) << "\n";
  for (std::size_t i = 0; i < images.size(); ++i) {
    const Eigen::Quaterniond& q = images[i].cam_from_world.rotation();
    const Eigen::Vector3d& t = images[i].cam_from_world.translation();
    out_images << i + 1 << " " << q.w() << " " << q.x() << " " << q.y() << " " << q.z() << " " << t.x() << " " << t.y()
               << " " << t.z() << " 1 " << images[i].name << "\n";
    for (std::size_t j = 0; j < images[i].keypoints.size(); ++j) {
      if (j > 0) out_images << " ";
      out_images << images[i].keypoints[j].x() << " " << images[i].keypoints[j].y() << " " << images[i].point_ids[j];
    }
    out_images << "\n";
  }
  out_points << "# 3D point list with one line of data per point:\n"
             << "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
             << "# Number of points: " << points.size() << "\n";
  for (const ColmapPoint& p : points) {
    out_points << p.id << " " << p.position.x() << " " << p.position.y() << " " << p.position.z() << " " << int{p.r} << " "
               << int{p.g} << " " << int{p.b} << " " << p.error;
    for (const auto& [image, index] : tracks[p.id]) out_points << " " << image << " " << index;
    out_points << "\n";
  }
  model.cameras = cameras.str();
  model.images = out_images.str();
  model.points = out_points.str();
  return model;
}

Expected<TrackTable> ParseTracks(const std::string& text) {
  std::istringstream in(text);
  std::vector<std::vector<double>> rows;
  std::size_t line_number = 0;
  for (std::string line; std::getline(in, line);) {
    ++line_number;
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::vector<double> values;
    for (std::string v; fields >> v;) {
      if (v == "nan" || v == "NaN") {
        values.push_back(std::nan(""));
        continue;
      }
      char* end = nullptr;
      const double x = std::strtod(v.c_str(), &end);
      if (*end != '\0') return InvalidArgument("tracks line " + std::to_string(line_number) + ": '" + v + "' is not a number");
      values.push_back(x);
    }
    if (values.size() % 2 != 0) return InvalidArgument("tracks line " + std::to_string(line_number) + ": an odd number of values");
    if (!rows.empty() && values.size() != rows.front().size()) {
      return InvalidArgument("tracks line " + std::to_string(line_number) + ": " + std::to_string(values.size() / 2) +
                             " frames, the first track has " + std::to_string(rows.front().size() / 2));
    }
    rows.push_back(std::move(values));
  }
  if (rows.empty() || rows.front().empty()) return InvalidArgument("no tracks");
  const auto frames = static_cast<Eigen::Index>(rows.front().size() / 2);
  const auto count = static_cast<Eigen::Index>(rows.size());
  TrackTable table;
  table.u = Eigen::MatrixXd::Zero(frames, count);
  table.v = Eigen::MatrixXd::Zero(frames, count);
  table.seen = Eigen::MatrixXd::Zero(frames, count);
  for (Eigen::Index p = 0; p < count; ++p) {
    for (Eigen::Index f = 0; f < frames; ++f) {
      const double x = rows[static_cast<std::size_t>(p)][static_cast<std::size_t>(2 * f)];
      const double y = rows[static_cast<std::size_t>(p)][static_cast<std::size_t>(2 * f + 1)];
      if (std::isnan(x) || std::isnan(y)) continue;
      table.u(f, p) = x;
      table.v(f, p) = y;
      table.seen(f, p) = 1;
    }
  }
  return table;
}

}  // namespace parasight::io
