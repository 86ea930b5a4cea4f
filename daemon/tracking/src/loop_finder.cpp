#include "parasight/tracking/loop_finder.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <unordered_set>

#include <opencv2/calib3d.hpp>
#include <opencv2/features2d.hpp>

namespace parasight::tracking {

LoopFinder::LoopFinder(const LoopFinderOptions& options) : options_(options) {}

DescribedFeatures LoopFinder::Describe(const cv::Mat& grey, const std::vector<KeyframePoint>& observed) const {
  CV_Assert(grey.type() == CV_8UC1);
  DescribedFeatures described;
  std::vector<cv::KeyPoint> points;
  std::vector<FeatureId> ids;
  const double border = options_.border_px;
  for (const KeyframePoint& p : observed) {
    if (p.x < border || p.y < border || p.x > grey.cols - 1 - border || p.y > grey.rows - 1 - border) continue;
    // class_id carries the index back: ORB drops keypoints it cannot describe.
    points.emplace_back(static_cast<float>(p.x), static_cast<float>(p.y), 31.0f, -1.0f, 0.0f, 0, static_cast<int>(ids.size()));
    ids.push_back(p.id);
  }
  if (points.empty()) return described;
  // Upright descriptors at the tracked positions (no detection): the tracker chose the corners,
  // and a hand-held camera's roll between two views of one place is mostly small.
  static thread_local cv::Ptr<cv::ORB> orb = cv::ORB::create();
  orb->compute(grey, points, described.descriptors);
  for (const cv::KeyPoint& k : points) {
    described.ids.push_back(ids[static_cast<std::size_t>(k.class_id)]);
    described.pixels.push_back(k.pt);
  }
  return described;
}

bool LoopFinder::AddKeyframe(std::uint64_t frame_id, const cv::Mat& grey, const std::vector<KeyframePoint>& observed) {
  if (static_cast<int>(keyframes_.size()) >= options_.max_keyframes) return false;
  Keyframe keyframe;
  keyframe.frame_id = frame_id;
  keyframe.features = Describe(grey, observed);
  for (const KeyframePoint& p : observed) keyframe.all_ids.insert(p.id.value());
  keyframes_.push_back(std::move(keyframe));
  return true;
}

std::vector<std::pair<int, int>> LoopFinder::RatioMatches(const DescribedFeatures& older, const DescribedFeatures& newer) const {
  std::vector<std::pair<int, int>> out;
  if (older.descriptors.empty() || newer.descriptors.empty()) return out;
  // Each newer descriptor's two nearest older ones: a match is kept when the nearest is clearly
  // nearer than the second (Lowe's ratio) and no other newer descriptor claims the same older one.
  cv::BFMatcher matcher(cv::NORM_HAMMING);
  std::vector<std::vector<cv::DMatch>> nearest;
  matcher.knnMatch(newer.descriptors, older.descriptors, nearest, 2);
  std::vector<int> claims(static_cast<std::size_t>(older.descriptors.rows), 0);
  for (const std::vector<cv::DMatch>& n : nearest) {
    if (n.empty() || n[0].distance > options_.max_hamming_distance) continue;
    if (n.size() > 1 && n[0].distance > options_.max_distance_ratio * n[1].distance) continue;
    ++claims[static_cast<std::size_t>(n[0].trainIdx)];
    out.emplace_back(n[0].trainIdx, n[0].queryIdx);
  }
  std::erase_if(out, [&](const std::pair<int, int>& m) {
    // Claimed twice, or the same track in both (the tracker already connects them).
    return claims[static_cast<std::size_t>(m.first)] != 1 || older.ids[static_cast<std::size_t>(m.first)] == newer.ids[static_cast<std::size_t>(m.second)];
  });
  return out;
}

std::vector<std::pair<int, int>> LoopFinder::Match(const Keyframe& older_keyframe, const Keyframe& newer_keyframe) const {
  std::vector<std::pair<int, int>> kept;
  const DescribedFeatures& older = older_keyframe.features;
  const DescribedFeatures& newer = newer_keyframe.features;
  if (older.descriptors.rows < options_.min_inliers || newer.descriptors.rows < options_.min_inliers) return kept;
  std::vector<cv::Point2f> a, b;
  const std::vector<std::pair<int, int>> candidates = RatioMatches(older, newer);
  for (const auto& [i, j] : candidates) {
    a.push_back(older.pixels[static_cast<std::size_t>(i)]);
    b.push_back(newer.pixels[static_cast<std::size_t>(j)]);
  }
  if (static_cast<int>(candidates.size()) < options_.min_inliers) return kept;
  std::vector<unsigned char> inlier;
  cv::Mat f = cv::findFundamentalMat(a, b, cv::FM_RANSAC, options_.ransac_px, 0.99, options_.ransac_iterations, inlier);
  if (f.empty() || inlier.size() != candidates.size()) return kept;
  for (std::size_t i = 0; i < candidates.size(); ++i) {
    if (inlier[i]) kept.push_back(candidates[i]);
  }
  if (static_cast<int>(kept.size()) < options_.min_inliers) kept.clear();
  return kept;
}

std::vector<LoopLink> LoopFinder::Find(const std::map<std::uint64_t, Pose>& cam_from_world, LoopFinderSummary* summary) const {
  const auto start = std::chrono::steady_clock::now();
  LoopFinderSummary local;
  LoopFinderSummary& s = summary ? *summary : local;
  s = {};
  s.keyframes = static_cast<int>(keyframes_.size());
  // Optical axes in world coordinates of the posed keyframes (index into keyframes_).
  std::vector<int> posed;
  std::vector<Eigen::Vector3d> axis;
  for (int i = 0; i < static_cast<int>(keyframes_.size()); ++i) {
    auto it = cam_from_world.find(keyframes_[static_cast<std::size_t>(i)].frame_id);
    if (it == cam_from_world.end()) continue;
    posed.push_back(i);
    axis.push_back(it->second.rotation().conjugate() * Eigen::Vector3d::UnitZ());
  }
  const double min_cosine = std::cos(options_.max_axis_angle_deg * M_PI / 180.0);
  std::vector<LoopLink> links;
  for (std::size_t n = 0; n < posed.size(); ++n) {
    const Keyframe& newer = keyframes_[static_cast<std::size_t>(posed[n])];
    // Older keyframes by viewing direction, nearest first.
    std::vector<std::pair<double, std::size_t>> near;
    for (std::size_t o = 0; o < n; ++o) {
      if (posed[n] - posed[o] < options_.min_gap_keyframes) break;  // posed is increasing
      const double cosine = axis[n].dot(axis[o]);
      if (cosine >= min_cosine) near.emplace_back(-cosine, o);
    }
    std::sort(near.begin(), near.end());
    int tried = 0;
    for (const auto& [negative_cosine, o] : near) {
      if (tried >= options_.candidates_per_keyframe) break;
      const Keyframe& older = keyframes_[static_cast<std::size_t>(posed[o])];
      int shared = 0;
      for (FeatureId::Value id : newer.all_ids) shared += older.all_ids.count(id) != 0;
      if (shared > options_.max_shared_fraction * static_cast<double>(newer.all_ids.size())) continue;
      ++tried;
      ++s.pairs_tested;
      const std::vector<std::pair<int, int>> kept = Match(older, newer);
      if (kept.empty()) continue;
      ++s.pairs_linked;
      for (const auto& [i, j] : kept) {
        links.push_back({older.frame_id, newer.frame_id, older.features.ids[static_cast<std::size_t>(i)], newer.features.ids[static_cast<std::size_t>(j)]});
      }
    }
  }
  s.links = static_cast<int>(links.size());
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return links;
}

std::vector<LoopLink> LoopFinder::LinkTo(std::uint64_t new_frame_id, const std::vector<std::uint64_t>& old_frame_ids) const {
  auto find = [&](std::uint64_t id) -> const Keyframe* {
    auto it = std::lower_bound(keyframes_.begin(), keyframes_.end(), id,
                               [](const Keyframe& k, std::uint64_t frame) { return k.frame_id < frame; });
    return it != keyframes_.end() && it->frame_id == id ? &*it : nullptr;
  };
  std::vector<LoopLink> links;
  const Keyframe* newer = find(new_frame_id);
  if (newer == nullptr) return links;
  for (std::uint64_t old_id : old_frame_ids) {
    const Keyframe* older = find(old_id);
    if (older == nullptr || older == newer) continue;
    for (const auto& [i, j] : Match(*older, *newer)) {
      links.push_back({older->frame_id, newer->frame_id, older->features.ids[static_cast<std::size_t>(i)],
                       newer->features.ids[static_cast<std::size_t>(j)]});
    }
  }
  return links;
}

bool LoopFinderOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "loop finder: " + why;
    return false;
  };
  if (min_gap_keyframes < 1 || candidates_per_keyframe < 1) return fail("min_gap_keyframes and candidates_per_keyframe must be at least 1");
  if (!(max_axis_angle_deg > 0 && max_axis_angle_deg <= 180)) return fail("max_axis_angle_deg must be in (0, 180]");
  if (!(max_shared_fraction >= 0 && max_shared_fraction <= 1)) return fail("max_shared_fraction must be in [0, 1]");
  if (max_hamming_distance < 0 || max_hamming_distance > 256) return fail("max_hamming_distance must be 0-256 (of 256 bits)");
  if (!(max_distance_ratio > 0 && max_distance_ratio <= 1)) return fail("max_distance_ratio must be in (0, 1]");
  if (!(ransac_px > 0) || ransac_iterations < 1 || min_inliers < 8) {
    return fail("ransac_px must be positive, ransac_iterations at least 1, min_inliers at least 8 (a fundamental matrix)");
  }
  if (border_px < 0 || max_keyframes < 0) return fail("border_px and max_keyframes must be >= 0");
  return true;
}

}  // namespace parasight::tracking
