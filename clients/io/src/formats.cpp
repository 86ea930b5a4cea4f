#include "parasight/io/formats.h"

#include "parasight/io/atomic_file.h"

#include <algorithm>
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
  switch (k.model) {
    case DistortionModel::kNone:
      fs << "distortion_coefficients" << cv::Mat(cv::Matx<double, 1, 5>::zeros());
      fs << "distortion_model" << "none";
      break;
    case DistortionModel::kBrown:
      // Five coefficients (OpenCV's default layout) unless the rational terms are in use.
      if (k.k4 != 0.0 || k.k5 != 0.0 || k.k6 != 0.0) {
        fs << "distortion_coefficients" << cv::Mat(cv::Matx<double, 1, 8>(k.k1, k.k2, k.p1, k.p2, k.k3, k.k4, k.k5, k.k6));
        fs << "distortion_model" << "rational_polynomial";
      } else {
        fs << "distortion_coefficients" << cv::Mat(cv::Matx<double, 1, 5>(k.k1, k.k2, k.p1, k.p2, k.k3));
        fs << "distortion_model" << "plumb_bob";
      }
      break;
    case DistortionModel::kFisheye:
      fs << "distortion_coefficients" << cv::Mat(cv::Matx<double, 1, 4>(k.k1, k.k2, k.k3, k.k4));
      fs << "distortion_model" << "fisheye";
      break;
    case DistortionModel::kPoelman3D:
      fs << "distortion_coefficients" << cv::Mat(cv::Matx<double, 1, 5>::zeros());
      fs << "distortion_model" << "poelman3d";
      fs << "kappa" << k.kappa;
      break;
  }
  return fs.releaseAndGetString();
}

Expected<Intrinsics> ReadOpenCvCalibration(const std::string& path) {
  Expected<std::string> yaml = ReadWholeFile(path);
  if (!yaml.ok()) return yaml.status();
  return ParseOpenCvCalibration(*yaml);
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
    if (!fs["distortion_model"].empty()) fs["distortion_model"] >> model;
    std::vector<double> d;
    if (!dist.empty()) {
      dist.convertTo(dist, CV_64F);
      dist = dist.reshape(1, 1);
      d.assign(dist.begin<double>(), dist.end<double>());
    }
    auto at = [&](std::size_t i) { return i < d.size() ? d[i] : 0.0; };
    const bool any = std::any_of(d.begin(), d.end(), [](double v) { return v != 0.0; });
    if (model == "poelman3d") {
      k.model = DistortionModel::kPoelman3D;
      fs["kappa"] >> k.kappa;
    } else if (model == "fisheye" || model == "equidistant" || model == "kannala_brandt") {
      if (d.size() != 4) {
        return InvalidArgument("calibration: the fisheye model needs 4 distortion coefficients (k1 k2 k3 k4), not " +
                               std::to_string(d.size()));
      }
      k.model = DistortionModel::kFisheye;
      k.k1 = d[0], k.k2 = d[1], k.k3 = d[2], k.k4 = d[3];
    } else if (model.empty() || model == "plumb_bob" || model == "radtan" || model == "rational_polynomial" ||
               model == "brown" || model == "none") {
      // OpenCV's layouts: k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]]; the thin-prism and tilt
      // terms are not modelled, so a calibration that uses them is refused rather than bent.
      if (!d.empty() && d.size() != 4 && d.size() != 5 && d.size() != 8 && d.size() != 12 && d.size() != 14) {
        return InvalidArgument("calibration: distortion_coefficients must have 4, 5 or 8 entries (k1 k2 p1 p2 [k3 [k4 k5 k6]]), not " +
                               std::to_string(d.size()));
      }
      for (std::size_t i = 8; i < d.size(); ++i) {
        if (d[i] != 0.0) return InvalidArgument("calibration: thin-prism and tilt coefficients (entries 9-14) are not supported");
      }
      if (any) {
        k.model = DistortionModel::kBrown;
        k.k1 = at(0), k.k2 = at(1), k.p1 = at(2), k.p2 = at(3), k.k3 = at(4), k.k4 = at(5), k.k5 = at(6), k.k6 = at(7);
      }
    } else {
      return InvalidArgument("calibration: unknown distortion_model '" + model +
                             "' (known: plumb_bob, rational_polynomial, fisheye, poelman3d, none)");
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
  cameras << "1 ";
  switch (k.model) {
    case DistortionModel::kBrown:
      if (k.k4 != 0.0 || k.k5 != 0.0 || k.k6 != 0.0 || k.k3 != 0.0) {
        cameras << "FULL_OPENCV " << k.width << " " << k.height << " " << k.fx << " " << k.fy << " " << k.cx << " " << k.cy
                << " " << k.k1 << " " << k.k2 << " " << k.p1 << " " << k.p2 << " " << k.k3 << " " << k.k4 << " " << k.k5
                << " " << k.k6 << "\n";
      } else {
        cameras << "OPENCV " << k.width << " " << k.height << " " << k.fx << " " << k.fy << " " << k.cx << " " << k.cy
                << " " << k.k1 << " " << k.k2 << " " << k.p1 << " " << k.p2 << "\n";
      }
      break;
    case DistortionModel::kFisheye:
      cameras << "OPENCV_FISHEYE " << k.width << " " << k.height << " " << k.fx << " " << k.fy << " " << k.cx << " " << k.cy
              << " " << k.k1 << " " << k.k2 << " " << k.k3 << " " << k.k4 << "\n";
      break;
    case DistortionModel::kNone:
    case DistortionModel::kPoelman3D:  // COLMAP has no such model: the pinhole part only
      cameras << "PINHOLE " << k.width << " " << k.height << " " << k.fx << " " << k.fy << " " << k.cx << " " << k.cy << "\n";
      break;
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

std::string JsonString(const std::string& text) {
  std::string out = "\"";
  for (const char c : text) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char b[8];
      std::snprintf(b, sizeof(b), "\\u%04x", static_cast<unsigned>(static_cast<unsigned char>(c)));
      out += b;
    } else {
      out += c;
    }
  }
  return out + "\"";
}

// `text` cut to 40 characters with anything unprintable (a binary file's bytes) as \xNN, so that an
// error message quoting it stays one readable line.
static std::string Printable(const std::string& text) {
  std::string out;
  for (std::size_t i = 0; i < text.size() && i < 40; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    if (c >= 0x20 && c < 0x7f) {
      out += static_cast<char>(c);
    } else {
      char hex[8];
      std::snprintf(hex, sizeof(hex), "\\x%02x", c);
      out += hex;
    }
  }
  return text.size() > 40 ? out + "..." : out;
}

Expected<TrackTable> ParseTracks(const std::string& text) {
  if (text.find('\0') != std::string::npos) {
    return InvalidArgument("this is not a tracks file: it holds binary data (a text file of 'x y' pairs was expected)");
  }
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
      if (*end != '\0') return InvalidArgument("tracks line " + std::to_string(line_number) + ": '" + Printable(v) + "' is not a number");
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
