#include "parasight/reconstruction/camera_path.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Geometry>

#include "parasight/reconstruction/view_control.h"

namespace parasight::reconstruction {
namespace {

Intrinsics WithFocal(const Intrinsics& k, double focal) {
  Intrinsics out = k;
  if (focal > 0) {
    out.fy = k.fy * focal / k.fx;
    out.fx = focal;
  }
  return out;
}

Eigen::Vector2d Project(const Intrinsics& k, const PathCamera& c, const Eigen::Vector3d& p) {
  const Intrinsics f = WithFocal(k, c.focal_px);
  const Eigen::Vector3d x = c.cam_from_world * p;
  return {f.cx + f.fx * x.x() / x.z(), f.cy + f.fy * x.y() / x.z()};
}

// (1 - w) a + w b: focal and centre linearly, rotation by slerp.
PathCamera Mix(const PathCamera& a, const PathCamera& b, double w) {
  const Eigen::Vector3d centre = (1 - w) * a.cam_from_world.Center() + w * b.cam_from_world.Center();
  const Eigen::Quaterniond q = a.cam_from_world.rotation().slerp(w, b.cam_from_world.rotation()).normalized();
  PathCamera out;
  out.cam_from_world = Pose(q, -(q * centre));
  out.focal_px = (1 - w) * a.focal_px + w * b.focal_px;
  return out;
}

double Blend(double t) { return t * t * (3 - 2 * t); }  // B(0) = 0, B(1) = 1, flat at both ends

// KKH section 6's Camera-Control: from `start`, the control points' goals stepped linearly from
// where `start` shows them to `goal` over `steps` frames, one Newton solve per frame. The focal
// length is held (section 7.3: it diverges easily at singular configurations).
std::vector<PathCamera> Control(const Intrinsics& k, const PathCamera& start, const std::vector<Eigen::Vector3d>& points,
                                const std::vector<Eigen::Vector2d>& goal, int steps, int iterations) {
  std::vector<PathCamera> out{start};
  std::vector<Eigen::Vector2d> h;
  for (const Eigen::Vector3d& p : points) h.push_back(Project(k, start, p));
  PathCamera x = start;
  ViewControlOptions options;
  options.max_iterations = iterations;
  options.release_focal = false;
  for (int j = 1; j <= steps; ++j) {
    std::vector<ViewGoal> goals;
    for (std::size_t i = 0; i < points.size(); ++i) {
      h[i] += (goal[i] - h[i]) / static_cast<double>(steps - j + 1);
      goals.push_back({points[i], h[i]});
    }
    Expected<ViewControlSummary> s = SolveView(WithFocal(k, x.focal_px), x.cam_from_world, goals, options);
    if (s.ok()) x.cam_from_world = s->cam_from_world;  // a point passing behind: keep the last camera
    out.push_back(x);
  }
  return out;
}

}  // namespace

Expected<CameraPathSummary> BuildCameraPath(const Intrinsics& virtual_camera, const std::vector<PathKeyframe>& keyframes_in,
                                            const CameraPathOptions& options) {
  if (keyframes_in.size() < 2) return InvalidArgument("camera path: at least two keyframes are needed");
  std::string why;
  if (!virtual_camera.IsValid(&why)) return InvalidArgument("camera path: " + why);
  if (!options.IsValid(&why)) return InvalidArgument("camera path: " + why);
  std::vector<PathKeyframe> keyframes = keyframes_in;
  for (PathKeyframe& kf : keyframes) {
    if (!(kf.camera.focal_px > 0)) kf.camera.focal_px = virtual_camera.fx;
  }
  for (std::size_t i = 1; i < keyframes.size(); ++i) {
    if (keyframes[i].frame <= keyframes[i - 1].frame) return InvalidArgument("camera path: keyframe frames must increase");
  }
  for (std::size_t k = 0; k < keyframes.size(); ++k) {
    for (const Eigen::Vector3d& p : options.control_points) {
      if (!((keyframes[k].camera.cam_from_world * p).z() > 1e-9)) {
        return InvalidArgument("camera path: a control point is behind the camera of keyframe " + std::to_string(k));
      }
    }
  }
  const std::vector<Eigen::Vector3d>& points = options.control_points;
  CameraPathSummary summary;
  summary.frames.push_back(keyframes.front().camera);
  for (std::size_t seg = 0; seg + 1 < keyframes.size(); ++seg) {
    const PathCamera& a = keyframes[seg].camera;
    const PathCamera& b = keyframes[seg + 1].camera;
    const int n = keyframes[seg + 1].frame - keyframes[seg].frame;
    std::vector<Eigen::Vector2d> ha, hb;
    for (const Eigen::Vector3d& p : points) {
      ha.push_back(Project(virtual_camera, a, p));
      hb.push_back(Project(virtual_camera, b, p));
    }
    // 7.1: forward from a toward b's image, backward from b toward a's, blended.
    std::vector<PathCamera> forward, backward;
    if (!points.empty()) {
      forward = Control(virtual_camera, a, points, hb, n, options.newton_iterations);
      backward = Control(virtual_camera, b, points, ha, n, options.newton_iterations);
      std::reverse(backward.begin(), backward.end());  // backward[i] is frame i of the segment
    }
    std::vector<PathCamera> segment(static_cast<std::size_t>(n + 1));
    segment.front() = a;
    segment.back() = b;
    for (int i = 1; i < n; ++i) {
      const double w = Blend(static_cast<double>(i) / n);
      PathCamera blended = points.empty() ? Mix(a, b, w) : Mix(forward[static_cast<std::size_t>(i)], backward[static_cast<std::size_t>(i)], w);
      blended.focal_px = (1 - w) * a.focal_px + w * b.focal_px;
      segment[static_cast<std::size_t>(i)] = blended;
    }
    // The correction curves: straight lines from a's image of each control point to b's.
    auto curve = [&](int i, std::size_t p) { return ha[p] + (hb[p] - ha[p]) * (static_cast<double>(i) / n); };
    auto trace_error = [&] {
      double worst = 0;
      for (int i = 1; i < n; ++i) {
        for (std::size_t p = 0; p < points.size(); ++p) {
          worst = std::max(worst, (Project(virtual_camera, segment[static_cast<std::size_t>(i)], points[p]) - curve(i, p)).norm());
        }
      }
      return worst;
    };
    summary.max_trace_error_blended_px = std::max(summary.max_trace_error_blended_px, trace_error());
    // 7.2: odd frames, then even ones, each a Newton step toward its curve point and a pull toward
    // its neighbours' mean.
    ViewControlOptions step;
    step.max_iterations = 1;
    step.release_focal = false;
    for (int round = 0; round < options.correction_rounds && !points.empty(); ++round) {
      for (int parity = 1; parity >= 0; --parity) {
        for (int i = 2 - parity; i < n; i += 2) {
          PathCamera& x = segment[static_cast<std::size_t>(i)];
          std::vector<ViewGoal> goals;
          for (std::size_t p = 0; p < points.size(); ++p) goals.push_back({points[p], curve(i, p)});
          Expected<ViewControlSummary> s = SolveView(WithFocal(virtual_camera, x.focal_px), x.cam_from_world, goals, step);
          if (s.ok()) x.cam_from_world = s->cam_from_world;
          const PathCamera mean = Mix(segment[static_cast<std::size_t>(i - 1)], segment[static_cast<std::size_t>(i + 1)], 0.5);
          x = Mix(x, mean, options.acceleration_weight);
        }
      }
    }
    summary.max_trace_error_px = std::max(summary.max_trace_error_px, trace_error());
    summary.frames.insert(summary.frames.end(), segment.begin() + 1, segment.end());
  }
  return summary;
}

bool CameraPathOptions::IsValid(std::string* error) const {
  if (newton_iterations >= 1 && correction_rounds >= 0 && acceleration_weight >= 0 && acceleration_weight <= 1) return true;
  if (error) *error = "newton_iterations must be at least 1, correction_rounds >= 0, acceleration_weight in [0, 1]";
  return false;
}

}  // namespace parasight::reconstruction
