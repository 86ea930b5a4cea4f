#include "parasight/reconstruction/metric_scale.h"

#include <algorithm>
#include <cmath>
#include <optional>
#include <random>
#include <string>

#include <Eigen/SVD>

#include "statistics.h"

namespace parasight::reconstruction {
namespace {

using detail::Median;

struct Triangulated {
  Eigen::Vector3d position;
  double ray_angle_degrees = 0;
};

// Linear triangulation (DLT on normalized rays), then the checks: in front of every camera, enough
// parallax, and a small reprojection error.
std::optional<Triangulated> TriangulateCorner(const std::vector<BoardSighting>& sightings,
                                              const std::vector<Eigen::Vector3d>& rays_of_corner,
                                              const Intrinsics& intrinsics, const MetricScaleOptions& options,
                                              std::size_t corner) {
  Eigen::MatrixXd a(2 * sightings.size(), 4);
  for (std::size_t s = 0; s < sightings.size(); ++s) {
    const Eigen::Matrix3d r = sightings[s].cam_from_world.rotation().toRotationMatrix();
    const Eigen::Vector3d t = sightings[s].cam_from_world.translation();
    Eigen::Matrix<double, 3, 4> p;
    p << r, t;
    const Eigen::Vector3d& ray = rays_of_corner[s];
    a.row(static_cast<Eigen::Index>(2 * s)) = ray.x() * p.row(2) - p.row(0);
    a.row(static_cast<Eigen::Index>(2 * s + 1)) = ray.y() * p.row(2) - p.row(1);
  }
  const Eigen::JacobiSVD<Eigen::MatrixXd> svd(a, Eigen::ComputeFullV);
  const Eigen::Vector4d h = svd.matrixV().col(3);
  if (std::abs(h.w()) < 1e-12) return std::nullopt;
  Triangulated out;
  out.position = h.head<3>() / h.w();
  double squared = 0;
  std::vector<Eigen::Vector3d> directions;
  for (const BoardSighting& s : sightings) {
    const Eigen::Vector3d in_camera = s.cam_from_world * out.position;
    if (!(in_camera.z() > 0)) return std::nullopt;
    const Eigen::Vector2d error = intrinsics.Project(in_camera) - s.corners[corner];
    squared += error.squaredNorm();
    directions.push_back((out.position - s.cam_from_world.Center()).normalized());
  }
  if (std::sqrt(squared / static_cast<double>(sightings.size())) > options.max_reprojection_px) return std::nullopt;
  double widest = 0;
  for (std::size_t i = 0; i < directions.size(); ++i) {
    for (std::size_t j = i + 1; j < directions.size(); ++j) {
      widest = std::max(widest, std::acos(std::clamp(directions[i].dot(directions[j]), -1.0, 1.0)));
    }
  }
  out.ray_angle_degrees = widest * 180.0 / M_PI;
  return out;
}

// Two of the object's points and their printed distance.
struct KnownLength {
  std::size_t a, b;
  double metres;
};

// The scale from an object whose `points` points are in every sighting: each point triangulated
// with the map's poses, each known length against the map's, the median of those ratios.
// `what` names the object in messages ("board", "marker"); at least `min_lengths` lengths must be
// measured.
Expected<MetricScale> ScaleFromKnownLengths(const std::vector<BoardSighting>& sightings, const Intrinsics& intrinsics,
                                            std::size_t points, const std::vector<KnownLength>& lengths, std::size_t min_lengths,
                                            const std::string& what, const MetricScaleOptions& options) {
  for (const BoardSighting& s : sightings) {
    if (s.corners.size() != points) {
      return InvalidArgument("metric scale: a sighting has " + std::to_string(s.corners.size()) + " corners, the " + what + " " +
                             std::to_string(points));
    }
  }
  if (static_cast<int>(sightings.size()) < options.min_sightings) {
    return Status(StatusCode::kFailedPrecondition, "the " + what + " was found in " + std::to_string(sightings.size()) +
                                                       " posed frames; " + std::to_string(options.min_sightings) +
                                                       " are needed to fix the scale");
  }
  // Rays through every detection, undistorted by the map's lens.
  std::vector<std::vector<Eigen::Vector3d>> rays(points, std::vector<Eigen::Vector3d>(sightings.size()));
  for (std::size_t s = 0; s < sightings.size(); ++s) {
    for (std::size_t c = 0; c < points; ++c) {
      const std::optional<Eigen::Vector3d> ray = intrinsics.Unproject(sightings[s].corners[c]);
      if (!ray) return Status(StatusCode::kFailedPrecondition, "a " + what + " corner lies beyond the lens model's valid radius");
      rays[c][s] = *ray;
    }
  }
  std::vector<std::optional<Eigen::Vector3d>> positions(points);
  std::vector<double> angles;
  int parallax_refused = 0;
  for (std::size_t c = 0; c < points; ++c) {
    const std::optional<Triangulated> t = TriangulateCorner(sightings, rays[c], intrinsics, options, c);
    if (!t) continue;
    angles.push_back(t->ray_angle_degrees);
    if (t->ray_angle_degrees < options.min_ray_angle_degrees) {
      ++parallax_refused;
      continue;
    }
    positions[c] = t->position;
  }
  std::vector<double> ratios;
  for (const KnownLength& l : lengths) {
    if (!positions[l.a] || !positions[l.b]) continue;
    const double length = (*positions[l.a] - *positions[l.b]).norm();
    if (length > 0) ratios.push_back(l.metres / length);
  }
  MetricScale out;
  out.sightings = static_cast<int>(sightings.size());
  out.corners_used = static_cast<int>(std::count_if(positions.begin(), positions.end(), [](const auto& p) { return p.has_value(); }));
  if (!angles.empty()) out.ray_angle_degrees = Median(angles);
  if (ratios.size() < min_lengths) {
    return Status(StatusCode::kFailedPrecondition,
                  "only " + std::to_string(out.corners_used) + " of the " + what + "'s " + std::to_string(points) +
                      " corners could be placed (" + std::to_string(parallax_refused) + " seen from too nearly one place: show the " +
                      what + " from views further apart)");
  }
  out.metres_per_unit = Median(ratios);
  std::vector<double> deviations;
  for (double r : ratios) deviations.push_back(std::abs(r - out.metres_per_unit));
  out.spread_percent = 100.0 * 1.4826 * Median(deviations) / out.metres_per_unit;
  return out;
}

}  // namespace

bool MetricScaleOptions::IsValid(std::string* error) const {
  auto fail = [&](const char* why) {
    if (error) *error = why;
    return false;
  };
  if (min_sightings < 2) return fail("metric scale: min_sightings must be at least 2");
  if (!(min_ray_angle_degrees > 0 && min_ray_angle_degrees < 90)) return fail("metric scale: min_ray_angle_degrees must be in (0, 90)");
  if (!(max_reprojection_px > 0)) return fail("metric scale: max_reprojection_px must be positive");
  return true;
}

Expected<MetricScale> ScaleFromBoard(const std::vector<BoardSighting>& sightings, const Intrinsics& intrinsics,
                                     const BoardGeometry& board, const MetricScaleOptions& options) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  if (board.corners_across < 2 || board.corners_down < 2 || !(board.square_metres > 0)) {
    return InvalidArgument("metric scale: the board needs 2 x 2 corners and a positive square size");
  }
  const std::size_t corners = static_cast<std::size_t>(board.corners_across * board.corners_down);
  // One length per pair of neighbouring corners (along rows and along columns).
  std::vector<KnownLength> lengths;
  for (int r = 0; r < board.corners_down; ++r) {
    for (int c = 0; c < board.corners_across; ++c) {
      const std::size_t i = static_cast<std::size_t>(r * board.corners_across + c);
      if (c + 1 < board.corners_across) lengths.push_back({i, i + 1, board.square_metres});
      if (r + 1 < board.corners_down) lengths.push_back({i, i + static_cast<std::size_t>(board.corners_across), board.square_metres});
    }
  }
  return ScaleFromKnownLengths(sightings, intrinsics, corners, lengths, corners / 2, "board", options);
}

Expected<MetricScale> ScaleFromMarker(const std::vector<BoardSighting>& sightings, const Intrinsics& intrinsics,
                                      double side_metres, const MetricScaleOptions& options) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  if (!(side_metres > 0)) return InvalidArgument("metric scale: the marker needs a positive side");
  // Its four sides; the diagonals are the same points again and would only weight them twice.
  const std::vector<KnownLength> sides = {{0, 1, side_metres}, {1, 2, side_metres}, {2, 3, side_metres}, {3, 0, side_metres}};
  return ScaleFromKnownLengths(sightings, intrinsics, 4, sides, 3, "marker", options);
}

bool CameraHeightOptions::IsValid(std::string* error) const {
  auto fail = [&](const char* why) {
    if (error) *error = why;
    return false;
  };
  if (iterations < 1) return fail("camera height: iterations must be at least 1");
  if (!(inlier_share_of_extent > 0 && inlier_share_of_extent < 1)) return fail("camera height: inlier_share_of_extent must be in (0, 1)");
  if (!(min_inlier_share > 0 && min_inlier_share <= 1)) return fail("camera height: min_inlier_share must be in (0, 1]");
  if (!(min_cameras_on_one_side > 0.5 && min_cameras_on_one_side <= 1)) {
    return fail("camera height: min_cameras_on_one_side must be in (0.5, 1]");
  }
  return true;
}

Expected<MetricScale> ScaleFromCameraHeight(const std::vector<Eigen::Vector3d>& points, const std::vector<Eigen::Vector3d>& centres,
                                            double height_metres, const CameraHeightOptions& options) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  if (!(height_metres > 0)) return InvalidArgument("camera height: the height must be positive");
  if (points.size() < 10 || centres.size() < 3) {
    return Status(StatusCode::kFailedPrecondition, "camera height: the map needs at least 10 points and 3 cameras (it has " +
                                                       std::to_string(points.size()) + " and " + std::to_string(centres.size()) + ")");
  }
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3d& p : points) centroid += p;
  centroid /= static_cast<double>(points.size());
  std::vector<double> spread;
  for (const Eigen::Vector3d& p : points) spread.push_back((p - centroid).norm());
  const double threshold = options.inlier_share_of_extent * Median(spread);
  // A plane n.x = d with every (or nearly every) camera on its positive side.
  struct Plane {
    Eigen::Vector3d normal;
    double offset;
  };
  auto cameras_above = [&](Plane& plane) {
    int above = 0;
    for (const Eigen::Vector3d& c : centres) above += plane.normal.dot(c) - plane.offset > 0;
    if (above < static_cast<int>(centres.size()) - above) {
      plane.normal = -plane.normal;
      plane.offset = -plane.offset;
      above = static_cast<int>(centres.size()) - above;
    }
    return above;
  };
  auto on_plane = [&](const Plane& plane, const Eigen::Vector3d& p) { return std::abs(plane.normal.dot(p) - plane.offset) <= threshold; };
  auto inliers_of = [&](const Plane& plane) {
    std::vector<std::size_t> in;
    for (std::size_t i = 0; i < points.size(); ++i) {
      if (on_plane(plane, points[i])) in.push_back(i);
    }
    return in;
  };
  const std::size_t needed_cameras = static_cast<std::size_t>(std::ceil(options.min_cameras_on_one_side * static_cast<double>(centres.size())));
  std::mt19937 rng(options.seed);
  std::uniform_int_distribution<std::size_t> pick(0, points.size() - 1);
  std::optional<Plane> best;
  std::size_t best_count = 0;
  for (int it = 0; it < options.iterations; ++it) {
    const Eigen::Vector3d& a = points[pick(rng)];
    const Eigen::Vector3d& b = points[pick(rng)];
    const Eigen::Vector3d& c = points[pick(rng)];
    const Eigen::Vector3d n = (b - a).cross(c - a);
    if (!(n.norm() > 1e-12)) continue;
    Plane plane{n.normalized(), n.normalized().dot(a)};
    if (static_cast<std::size_t>(cameras_above(plane)) < needed_cameras) continue;
    const auto count = static_cast<std::size_t>(
        std::count_if(points.begin(), points.end(), [&](const Eigen::Vector3d& p) { return on_plane(plane, p); }));
    if (count > best_count) {
      best_count = count;
      best = plane;
    }
  }
  if (!best || static_cast<double>(best_count) < options.min_inlier_share * static_cast<double>(points.size())) {
    return Status(StatusCode::kFailedPrecondition,
                  "camera height: no plane holds " + std::to_string(static_cast<int>(100 * options.min_inlier_share)) +
                      " % of the map's points with the cameras above it (the best: " + std::to_string(best_count) + " of " +
                      std::to_string(points.size()) + "); the ground must be in view");
  }
  // Least squares over the inliers (the smallest principal direction), then its inliers again.
  for (int round = 0; round < 2; ++round) {
    const std::vector<std::size_t> in = inliers_of(*best);
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (std::size_t i : in) mean += points[i];
    mean /= static_cast<double>(in.size());
    Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
    for (std::size_t i : in) scatter += (points[i] - mean) * (points[i] - mean).transpose();
    const Eigen::JacobiSVD<Eigen::Matrix3d> svd(scatter, Eigen::ComputeFullU);
    Plane refined{svd.matrixU().col(2), svd.matrixU().col(2).dot(mean)};
    cameras_above(refined);
    best = refined;
  }
  const std::vector<std::size_t> in = inliers_of(*best);
  std::vector<double> heights;
  for (const Eigen::Vector3d& c : centres) {
    const double h = best->normal.dot(c) - best->offset;
    if (h > 0) heights.push_back(h);
  }
  if (heights.size() < 3) return Status(StatusCode::kFailedPrecondition, "camera height: fewer than 3 cameras above the plane");
  const double median_height = Median(heights);
  MetricScale out;
  out.metres_per_unit = height_metres / median_height;
  out.sightings = static_cast<int>(heights.size());
  out.corners_used = static_cast<int>(in.size());
  out.plane_inlier_share = static_cast<double>(in.size()) / static_cast<double>(points.size());
  std::vector<double> deviations;
  for (double h : heights) deviations.push_back(std::abs(h - median_height));
  out.spread_percent = 100.0 * 1.4826 * Median(deviations) / median_height;
  return out;
}

}  // namespace parasight::reconstruction
