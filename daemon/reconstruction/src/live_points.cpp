#include "parasight/reconstruction/live_points.h"

#include <cmath>

#include "block_steps.h"

namespace parasight::reconstruction {

LivePoints::LivePoints(LivePointsOptions options) : options_(options) {}

void LivePoints::ForgetMapped(const MapSnapshot& map) {
  for (auto it = points_.begin(); it != points_.end();) {
    if (map.points.count(it->first) != 0) {
      it = points_.erase(it);
      ++summary_.forgotten;
    } else {
      ++it;
    }
  }
}

void LivePoints::AddPosedFrame(const Pose& cam_from_world, const std::vector<TrackObservation>& observations,
                               const MapSnapshot& map) {
  PosedFrame frame{cam_from_world, {}};
  for (const TrackObservation& o : observations) {
    if (!(o.confidence > 0)) continue;
    const std::optional<Eigen::Vector3d> ray = map.intrinsics.Unproject(o.pixel);
    if (ray) frame.rays.emplace(o.track, Eigen::Vector2d(ray->x(), ray->y()));
  }
  history_.push_back(std::move(frame));
  while (static_cast<int>(history_.size()) > options_.history_frames) history_.pop_front();
  const PosedFrame& newest = history_.back();
  const double min_cos = std::cos(options_.min_parallax_deg * M_PI / 180.0);
  const double focal = map.intrinsics.fx;
  std::vector<Pose> poses;
  std::vector<Eigen::Vector2d> rays;
  for (const auto& [track, ray] : newest.rays) {
    if (map.points.count(track) != 0 || points_.count(track) != 0) continue;
    poses.clear();
    rays.clear();
    for (const PosedFrame& f : history_) {
      auto it = f.rays.find(track);
      if (it == f.rays.end()) continue;
      poses.push_back(f.cam_from_world);
      rays.push_back(it->second);
    }
    const int views = static_cast<int>(poses.size());
    // Tried when it first has enough views and every third frame after, not every frame.
    if (views < options_.min_views || (views - options_.min_views) % 3 != 0) continue;
    // Parallax between the first and the newest ray, in the world.
    auto world_ray = [](const Pose& pose, const Eigen::Vector2d& r) {
      return (pose.rotation().conjugate() * Eigen::Vector3d(r.x(), r.y(), 1.0)).normalized();
    };
    if (world_ray(poses.front(), rays.front()).dot(world_ray(poses.back(), rays.back())) > min_cos) {
      ++summary_.refused;
      continue;
    }
    const std::optional<Eigen::Vector3d> x = detail::Triangulate(poses, rays);
    if (!x) {
      ++summary_.refused;
      continue;
    }
    double squared = 0;
    for (std::size_t i = 0; i < poses.size(); ++i) {
      const Eigen::Vector3d c = poses[i] * *x;
      squared += (focal * (c.head<2>() / c.z() - rays[i])).squaredNorm();
    }
    if (!(std::sqrt(squared / static_cast<double>(poses.size())) <= options_.max_rms_px)) {
      ++summary_.refused;
      continue;
    }
    points_[track] = *x;
    order_.push_back(track);
    ++summary_.triangulated;
  }
  while (points_.size() > options_.max_points && !order_.empty()) {
    points_.erase(order_.front());
    order_.pop_front();
  }
  // order_ may name tracks already forgotten; trim it so it cannot grow without bound.
  while (order_.size() > 2 * options_.max_points) order_.pop_front();
}

void LivePoints::Clear() {
  history_.clear();
  points_.clear();
  order_.clear();
}

bool LivePointsOptions::IsValid(std::string* error) const {
  if (history_frames >= 2 && min_views >= 2 && max_points >= 1 && min_parallax_deg >= 0 && max_rms_px > 0) return true;
  if (error) *error = "live points: history_frames and min_views at least 2, max_points at least 1, min_parallax_deg >= 0, max_rms_px positive";
  return false;
}

}  // namespace parasight::reconstruction
