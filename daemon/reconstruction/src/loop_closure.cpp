// Mapper::CloseLoops (loop_closure.h): resect each newer keyframe against the old points its links
// name, spread the correction over the drifted part of the map, join the linked tracks.

#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>

#include <unordered_set>

#include "parasight/reconstruction/mapper.h"
#include "parasight/reconstruction/rotation_only.h"

namespace parasight::reconstruction {

namespace {

// The rigid map x -> R^alpha (x - c) + c + alpha (W(c) - c): `alpha` of the correction W, turning
// about c (the newer camera's centre: a hand-held camera's drift is mostly a turn about itself).
Pose Fraction(const Pose& correction, const Eigen::Vector3d& centre, double alpha) {
  const Eigen::AngleAxisd turn(correction.rotation());
  const Eigen::Quaterniond q(Eigen::AngleAxisd(alpha * turn.angle(), turn.axis()));
  const Eigen::Vector3d shift = correction * centre - centre;
  return Pose(q, centre + alpha * shift - q * centre);
}

double Share(std::size_t index, std::size_t older, std::size_t newer) {
  if (index <= older) return 0.0;
  if (index >= newer) return 1.0;
  return static_cast<double>(index - older) / static_cast<double>(newer - older);
}

}  // namespace

namespace {

// The camera rotation (cam_from_world, the camera at `centre`) that maps the most of the problem's
// points onto their pixels within `max_px`, by two-correspondence samples.
std::optional<Eigen::Quaterniond> TurnExplainingMost(const ResectionProblem& problem, const Intrinsics& intrinsics,
                                                     const Eigen::Vector3d& centre, const RobustResectionOptions& options) {
  std::vector<Eigen::Vector3d> world, camera;  // unit rays: the point from the centre; observed
  for (std::size_t k = 0; k < problem.points.size(); ++k) {
    const std::optional<Eigen::Vector3d> ray = intrinsics.Unproject(problem.pixels[k]);
    const Eigen::Vector3d to_point = problem.points[k] - centre;
    if (!ray || !(to_point.norm() > 0)) continue;
    world.push_back(to_point.normalized());
    camera.push_back(ray->normalized());
  }
  if (static_cast<int>(world.size()) < options.min_inliers) return std::nullopt;
  const double max_angle = options.sample_inlier_px / intrinsics.fx;
  auto fit = [&](const std::vector<std::size_t>& use) {  // camera = R world, on the rays `use` names
    std::vector<double> weight(world.size(), 0.0);
    for (std::size_t k : use) weight[k] = 1.0;
    return RotationTakingRays(world, camera, weight);
  };
  auto explained = [&](const Eigen::Matrix3d& r) {
    std::vector<std::size_t> in;
    for (std::size_t k = 0; k < world.size(); ++k) {
      if (std::acos(std::clamp((r * world[k]).dot(camera[k]), -1.0, 1.0)) <= max_angle) in.push_back(k);
    }
    return in;
  };
  std::mt19937 random(12345);  // a fixed seed: replays give the same map every time
  std::uniform_int_distribution<std::size_t> pick(0, world.size() - 1);
  std::vector<std::size_t> best;
  for (int round = 0; round < options.sample_rounds; ++round) {
    const std::size_t a = pick(random), b = pick(random);
    if (a == b || std::abs(world[a].dot(world[b])) > 0.9999) continue;
    std::vector<std::size_t> in = explained(fit({a, b}));
    if (in.size() > best.size()) best = std::move(in);
  }
  if (static_cast<int>(best.size()) < options.min_inliers) return std::nullopt;
  return Eigen::Quaterniond(fit(explained(fit(best))));
}

}  // namespace

std::optional<RobustResection> ResectRobustly(const ResectionProblem& problem, const Intrinsics& intrinsics,
                                              const Eigen::Vector3d& centre, const RobustResectionOptions& options) {
  if (problem.points.size() != problem.pixels.size() || static_cast<int>(problem.points.size()) < options.min_inliers) return std::nullopt;
  const std::optional<Eigen::Quaterniond> turned = TurnExplainingMost(problem, intrinsics, centre, options);
  if (!turned) return std::nullopt;
  const Pose start(*turned, -(*turned * centre));
  ResectionProblem explained;
  for (std::size_t k = 0; k < problem.points.size(); ++k) {
    const Eigen::Vector3d in_camera = start * problem.points[k];
    if (in_camera.z() > 0 && (intrinsics.Project(in_camera) - problem.pixels[k]).norm() <= options.sample_inlier_px) {
      explained.points.push_back(problem.points[k]);
      explained.pixels.push_back(problem.pixels[k]);
    }
  }
  if (static_cast<int>(explained.points.size()) < options.min_inliers) return std::nullopt;
  ResectionOptions resection = options.resection;
  resection.max_iterations = std::max(resection.max_iterations, 30);  // it may start degrees off
  resection.min_points = options.min_inliers;
  Expected<ResectionSummary> resected = Resect(explained, intrinsics, start, resection);
  if (!resected.ok() || resected->status != ResectionStatus::kTracking) return std::nullopt;
  RobustResection out;
  out.cam_from_world = resected->cam_from_world;
  double squared = 0;
  for (std::size_t k = 0; k < problem.points.size(); ++k) {
    const Eigen::Vector3d in_camera = out.cam_from_world * problem.points[k];
    if (!(in_camera.z() > 0)) continue;
    const double e = (intrinsics.Project(in_camera) - problem.pixels[k]).norm();
    if (e <= options.inlier_px) {
      out.inliers.push_back(k);
      squared += e * e;
    }
  }
  const auto count = static_cast<double>(out.inliers.size());
  if (static_cast<int>(out.inliers.size()) < options.min_inliers || count < options.min_inlier_fraction * static_cast<double>(problem.points.size())) {
    return std::nullopt;
  }
  out.rms_px = std::sqrt(squared / count);
  if (out.rms_px > options.max_rms_px) return std::nullopt;
  return out;
}

void Mapper::CloseLoops(const std::vector<TrackLink>& links, MapUpdate* update) {
  LoopClosureSummary& summary = update->loops;
  summary = {};
  struct AddTime {
    std::chrono::steady_clock::time_point start = std::chrono::steady_clock::now();
    LoopClosureSummary* summary;
    ~AddTime() { summary->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(); }
  } add_time{.summary = &summary};
  summary.links = static_cast<int>(links.size());
  const LoopClosureOptions& options = options_.loops;
  struct Link {
    std::size_t older = 0;
    std::uint64_t old_track = 0, new_track = 0;
    Eigen::Vector2d pixel;  // of the new track in the newer keyframe
  };
  std::map<std::size_t, std::vector<Link>> by_newer;
  for (const TrackLink& l : links) {
    const std::optional<std::size_t> older = FrameIndex(l.old_frame_id), newer = FrameIndex(l.new_frame_id);
    if (!older || !newer || *older >= *newer || cameras_.count(*older) == 0 || cameras_.count(*newer) == 0) continue;
    // (Segments that never joined are in worlds of their own: no loop between them.)
    if (CameraSegment(*older) != CameraSegment(*newer) || PointIn(l.old_track, CameraSegment(*newer)) == nullptr) continue;
    const auto& seen = frames_[*newer].observations;
    auto o = std::find_if(seen.begin(), seen.end(), [&](const TrackObservation& t) { return t.track == l.new_track; });
    if (o == seen.end() || !(o->confidence > 0)) continue;
    by_newer[*newer].push_back({*older, l.old_track, l.new_track, o->pixel});
  }
  if (by_newer.empty()) return;

  // The posed frames observing each map point, for its share of a correction (the median one) and
  // which track of a joined pair is older.
  std::unordered_map<std::uint64_t, std::vector<std::size_t>> seen_in;
  for (const auto& [index, pose] : cameras_) {
    for (const TrackObservation& o : frames_[index].observations) {
      if (points_.count(o.track) != 0) seen_in[o.track].push_back(index);
    }
  }
  auto median_frame = [&](std::uint64_t track) -> std::optional<std::size_t> {
    auto it = seen_in.find(track);
    if (it == seen_in.end() || it->second.empty()) return std::nullopt;
    return it->second[it->second.size() / 2];
  };

  std::vector<std::pair<std::uint64_t, std::uint64_t>> joins;  // (old track, new track)
  for (const auto& [newer, group] : by_newer) {
    if (static_cast<int>(group.size()) < options.resection.min_inliers) continue;
    ResectionProblem problem;
    for (const Link& l : group) {
      problem.points.push_back(points_.at(l.old_track).position);
      problem.pixels.push_back(l.pixel);
    }
    const Pose drifted = cameras_.at(newer);
    // Links are appearance matches: many are wrong, too many for the resection's robust loss alone.
    RobustResectionOptions robust = options.resection;
    robust.resection = options_.resection;
    const std::optional<RobustResection> resected = ResectRobustly(problem, intrinsics_, drifted.Center(), robust);
    if (!resected) continue;
    ++summary.keyframes_resected;
    const std::vector<std::size_t>& inliers = resected->inliers;
    // Old world <- drifted world: where the newer camera's view of the old points puts it.
    const Pose correction = resected->cam_from_world.Inverse() * drifted;
    const double angle_deg = correction.rotation().angularDistance(Eigen::Quaterniond::Identity()) * 180.0 / M_PI;
    if (angle_deg > options.max_correction_deg) continue;
    std::size_t older = newer;
    for (std::size_t k : inliers) older = std::min(older, group[k].older);
    const int segment = CameraSegment(newer);
    for (auto& [index, pose] : cameras_) {
      const double share = Share(index, older, newer);
      if (share == 0.0 || CameraSegment(index) != segment) continue;
      pose = pose * Fraction(correction, drifted.Center(), share).Inverse();
      update->cameras_updated.push_back(frames_[index].frame_id);
    }
    for (auto& [track, point] : points_) {
      const std::optional<std::size_t> median = median_frame(track);
      if (!median || point.segment != segment) continue;
      const double share = Share(*median, older, newer);
      if (share == 0.0) continue;
      point.position = Fraction(correction, drifted.Center(), share) * point.position;
      update->points_updated.push_back(track);
    }
    ++summary.corrections;
    summary.largest_correction_deg = std::max(summary.largest_correction_deg, angle_deg);
    for (std::size_t k : inliers) joins.emplace_back(group[k].old_track, group[k].new_track);
  }

  JoinTracks(joins, update, &summary.tracks_joined);
}

void Mapper::JoinTracks(const std::vector<std::pair<std::uint64_t, std::uint64_t>>& joins, MapUpdate* update, int* joined) {
  // The posed frames observing each track, for which of a joined pair is older.
  std::unordered_map<std::uint64_t, std::vector<std::size_t>> seen_in;
  for (const auto& [index, pose] : cameras_) {
    for (const TrackObservation& o : frames_[index].observations) {
      if (points_.count(o.track) != 0) seen_in[o.track].push_back(index);
    }
  }
  // Join the linked tracks: each group of linked tracks becomes its earliest-seen track. `parent`
  // holds the absorbed tracks only; a track not in it is kept.
  std::unordered_map<std::uint64_t, std::uint64_t> parent;
  auto find = [&](std::uint64_t t) {
    for (auto it = parent.find(t); it != parent.end(); it = parent.find(t)) t = it->second;
    return t;
  };
  auto first_seen = [&](std::uint64_t t) {
    auto it = seen_in.find(t);
    return it == seen_in.end() || it->second.empty() ? frames_.size() : it->second.front();
  };
  for (const auto& [a, b] : joins) {
    std::uint64_t ra = find(a), rb = find(b);
    if (ra == rb) continue;
    if (std::make_pair(first_seen(rb), rb) < std::make_pair(first_seen(ra), ra)) std::swap(ra, rb);
    parent[rb] = ra;
  }
  if (parent.empty()) return;
  for (MapperFrame& frame : frames_) {
    // A frame that sees two tracks of one group (a wrong link) keeps the kept track's view, or
    // the first.
    std::unordered_set<std::uint64_t> roots;
    std::vector<TrackObservation> kept;
    kept.reserve(frame.observations.size());
    for (const TrackObservation& o : frame.observations) {
      if (find(o.track) == o.track) {
        roots.insert(o.track);
        kept.push_back(o);
      }
    }
    for (TrackObservation o : frame.observations) {
      const std::uint64_t root = find(o.track);
      if (root == o.track || !roots.insert(root).second) continue;
      o.track = root;
      kept.push_back(o);
    }
    frame.observations = std::move(kept);
  }
  for (const auto& [track, unused] : parent) {
    const std::uint64_t root = find(track);
    ++*joined;
    if (auto p = points_.find(track); p != points_.end()) {
      points_.try_emplace(root, p->second);
      points_.erase(p);
      update->points_removed.push_back(track);
    }
    if (auto c = colours_.find(track); c != colours_.end()) colours_.try_emplace(root, c->second);
    update->points_updated.push_back(root);
  }
  // The tracker's later observations of an absorbed track go on under the kept one.
  for (auto& [tracker_id, map_track] : aliases_) map_track = find(map_track);
  for (const auto& [track, unused] : parent) aliases_[track] = find(track);
}

bool RobustResectionOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "robust resection: " + why;
    return false;
  };
  if (min_inliers < 4 || sample_rounds < 1) return fail("min_inliers must be at least 4 and sample_rounds at least 1");
  if (!(sample_inlier_px > 0) || !(inlier_px > 0) || !(max_rms_px > 0)) return fail("sample_inlier_px, inlier_px and max_rms_px must be positive");
  if (!(min_inlier_fraction >= 0 && min_inlier_fraction <= 1)) return fail("min_inlier_fraction must be in [0, 1]");
  std::string why;
  if (!resection.IsValid(&why)) return fail(why);
  return true;
}

bool LoopClosureOptions::IsValid(std::string* error) const {
  if (!(max_correction_deg > 0 && max_correction_deg <= 180)) {
    if (error) *error = "loops: max_correction_deg must be in (0, 180]";
    return false;
  }
  std::string why;
  if (!resection.IsValid(&why)) {
    if (error) *error = "loops: " + why;
    return false;
  }
  return true;
}

}  // namespace parasight::reconstruction
