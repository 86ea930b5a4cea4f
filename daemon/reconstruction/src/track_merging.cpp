#include "parasight/reconstruction/track_merging.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <map>
#include <set>
#include <unordered_map>

namespace parasight::reconstruction {

bool IsRevisit(const std::vector<int>& sorted_observed, int index, int min_gap) {
  const auto next = std::lower_bound(sorted_observed.begin(), sorted_observed.end(), index);
  return !((next != sorted_observed.end() && *next - index < min_gap) ||
           (next != sorted_observed.begin() && index - *(next - 1) < min_gap));
}

std::vector<std::pair<int, int>> MergeRevisitedPoints(BundleProblem* problem, const TrackMergingOptions& options) {
  const double cell = std::max(options.search_radius_px, 0.5);
  auto key = [&](const Eigen::Vector2d& p) {
    return (static_cast<std::int64_t>(std::floor(p.y() / cell)) << 32) + static_cast<std::int64_t>(std::floor(p.x() / cell));
  };
  const std::size_t cameras = problem->cameras.size();
  const std::size_t points = problem->points.size();
  // Per camera a grid of its observations; per point its observations in camera order.
  std::vector<std::unordered_map<std::int64_t, std::vector<int>>> grids(cameras);
  std::vector<std::vector<int>> of_point(points);
  for (int i = 0; i < static_cast<int>(problem->observations.size()); ++i) {
    const BundleObservation& o = problem->observations[static_cast<std::size_t>(i)];
    if (o.dropped || o.camera < 0 || o.point < 0) continue;
    grids[static_cast<std::size_t>(o.camera)][key(o.pixel)].push_back(i);
    of_point[static_cast<std::size_t>(o.point)].push_back(i);
  }
  auto camera_of = [&](int observation) { return problem->observations[static_cast<std::size_t>(observation)].camera; };
  std::vector<std::vector<int>> cameras_of(points);
  for (std::size_t p = 0; p < points; ++p) {
    for (int i : of_point[p]) cameras_of[p].push_back(camera_of(i));
    std::sort(cameras_of[p].begin(), cameras_of[p].end());
  }
  auto project = [&](int camera, const Eigen::Vector3d& x, Eigen::Vector2d* pixel) {
    const BundleCamera& c = problem->cameras[static_cast<std::size_t>(camera)];
    const Eigen::Vector3d in_camera = c.cam_from_world * x;
    if (!(in_camera.z() > 0)) return false;
    *pixel = problem->intrinsics[static_cast<std::size_t>(c.intrinsics)].Project(in_camera);
    return std::isfinite(pixel->x()) && std::isfinite(pixel->y());
  };
  // Candidates, counted by the revisiting cameras in which they coincide.
  std::map<std::pair<int, int>, int> votes;
  for (int p = 0; p < static_cast<int>(points); ++p) {
    const std::vector<int>& own = cameras_of[static_cast<std::size_t>(p)];
    if (static_cast<int>(own.size()) < options.min_observations) continue;
    const Eigen::Vector3d& x = problem->points[static_cast<std::size_t>(p)].position;
    for (int c = 0; c < static_cast<int>(cameras); ++c) {
      if (!IsRevisit(own, c, options.min_gap_cameras)) continue;
      Eigen::Vector2d q;
      if (!project(c, x, &q)) continue;
      const auto cx = static_cast<std::int64_t>(std::floor(q.x() / cell));
      const auto cy = static_cast<std::int64_t>(std::floor(q.y() / cell));
      for (std::int64_t dy = -1; dy <= 1; ++dy) {
        for (std::int64_t dx = -1; dx <= 1; ++dx) {
          auto it = grids[static_cast<std::size_t>(c)].find(((cy + dy) << 32) + (cx + dx));
          if (it == grids[static_cast<std::size_t>(c)].end()) continue;
          for (int i : it->second) {
            const BundleObservation& o = problem->observations[static_cast<std::size_t>(i)];
            if (o.point != p && (o.pixel - q).norm() <= options.search_radius_px) ++votes[{std::min(p, o.point), std::max(p, o.point)}];
          }
        }
      }
    }
  }
  std::unordered_map<int, std::pair<int, int>> best;  // point -> (partner, votes)
  for (const auto& [pair, n] : votes) {
    for (const auto& [self, other] : {std::pair{pair.first, pair.second}, std::pair{pair.second, pair.first}}) {
      auto it = best.find(self);
      if (it == best.end() || n > it->second.second) best[self] = {other, n};
    }
  }
  auto consistent = [&](int a, int b) {
    std::vector<int> common;
    std::set_intersection(cameras_of[static_cast<std::size_t>(a)].begin(), cameras_of[static_cast<std::size_t>(a)].end(),
                          cameras_of[static_cast<std::size_t>(b)].begin(), cameras_of[static_cast<std::size_t>(b)].end(),
                          std::back_inserter(common));
    if (!common.empty()) return false;
    for (const auto& [from, to] : {std::pair{a, b}, std::pair{b, a}}) {
      const Eigen::Vector3d& x = problem->points[static_cast<std::size_t>(from)].position;
      for (int i : of_point[static_cast<std::size_t>(to)]) {
        const BundleObservation& o = problem->observations[static_cast<std::size_t>(i)];
        Eigen::Vector2d q;
        if (!project(o.camera, x, &q) || (q - o.pixel).norm() > options.max_error_px) return false;
      }
    }
    return true;
  };
  // Strongest candidates first; each point merged at most once per call.
  std::vector<std::pair<std::pair<int, int>, int>> ranked(votes.begin(), votes.end());
  std::stable_sort(ranked.begin(), ranked.end(), [](const auto& l, const auto& r) { return l.second > r.second; });
  std::vector<std::pair<int, int>> merged;
  std::set<int> taken;
  for (const auto& [pair, n] : ranked) {
    const auto [a, b] = pair;
    if (taken.count(a) != 0 || taken.count(b) != 0) continue;
    if (static_cast<int>(cameras_of[static_cast<std::size_t>(a)].size()) < options.min_observations ||
        static_cast<int>(cameras_of[static_cast<std::size_t>(b)].size()) < options.min_observations) {
      continue;
    }
    if (best[a].first != b || best[b].first != a || !consistent(a, b)) continue;
    for (int i : of_point[static_cast<std::size_t>(b)]) problem->observations[static_cast<std::size_t>(i)].point = a;
    taken.insert(a);
    taken.insert(b);
    merged.emplace_back(a, b);
  }
  return merged;
}

bool TrackMergingOptions::IsValid(std::string* error) const {
  if (min_gap_cameras >= 1 && search_radius_px > 0 && max_error_px > 0 && min_observations >= 1) return true;
  if (error) *error = "track merging: min_gap_cameras and min_observations at least 1, search_radius_px and max_error_px positive";
  return false;
}

}  // namespace parasight::reconstruction
