#include "parasight/tracking/reobserver.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <optional>

#include <opencv2/core/utility.hpp>

namespace parasight::tracking {

Reobserver::Reobserver(const ReobserverOptions& options) : options_(options) {}

bool Reobserver::AddKeyframe(std::uint64_t frame_id, const cv::Mat& grey, const std::vector<KeyframePoint>& observed) {
  CV_Assert(grey.type() == CV_8UC1);
  if (static_cast<int>(order_.size()) >= options_.max_keyframes || keyframes_.count(frame_id) != 0) return false;
  Keyframe& keyframe = keyframes_[frame_id];
  keyframe.grey = grey.clone();
  order_.push_back(frame_id);
  cv::Mat image;
  for (const KeyframePoint& p : observed) {
    keyframe.observed.insert(p.id.value());
    if (births_.count(p.id.value()) != 0) continue;
    if (image.empty()) grey.convertTo(image, CV_32F);
    auto window = std::make_shared<ReferenceWindow>();
    if (!window->Extract(image, p.x, p.y, options_.window)) continue;
    births_[p.id.value()] = {frame_id, std::move(window)};
  }
  return true;
}

bool Reobserver::Observed(std::uint64_t frame_id, FeatureId id) const {
  auto it = keyframes_.find(frame_id);
  return it != keyframes_.end() && it->second.observed.count(id.value()) != 0;
}

void Reobserver::MarkObserved(std::uint64_t frame_id, FeatureId id) {
  auto it = keyframes_.find(frame_id);
  if (it != keyframes_.end()) it->second.observed.insert(id.value());
}

bool Reobserver::BirthFrame(FeatureId id, std::uint64_t* frame_id) const {
  auto it = births_.find(id.value());
  if (it == births_.end()) return false;
  *frame_id = it->second.frame_id;
  return true;
}

std::vector<std::uint64_t> Reobserver::Keyframes() const { return order_; }

std::vector<Reobservation> Reobserver::Find(const std::vector<Prediction>& predictions) const {
  // Grouped by keyframe: each image converted to float once.
  std::map<std::uint64_t, std::vector<const Prediction*>> by_frame;
  for (const Prediction& p : predictions) {
    if (keyframes_.count(p.frame_id) == 0 || births_.count(p.id.value()) == 0 || Observed(p.frame_id, p.id)) continue;
    by_frame[p.frame_id].push_back(&p);
  }
  std::vector<std::pair<std::uint64_t, std::vector<const Prediction*>>> groups(by_frame.begin(), by_frame.end());
  std::vector<std::vector<Reobservation>> found(groups.size());
  const double area = static_cast<double>(options_.window) * options_.window;
  cv::parallel_for_(cv::Range(0, static_cast<int>(groups.size())), [&](const cv::Range& range) {
    for (int g = range.start; g < range.end; ++g) {
      const auto& [frame_id, group] = groups[static_cast<std::size_t>(g)];
      cv::Mat image;
      keyframes_.at(frame_id).grey.convertTo(image, CV_32F);
      for (const Prediction* p : group) {
        const ReferenceWindow& birth = *births_.at(p->id.value()).window;
        const std::optional<Eigen::Vector2d> seed =
            BestIntegerOffset(birth.patch(), image, p->pixel.x(), p->pixel.y(), options_.search_radius);
        if (!seed) continue;
        AffineWarp start;
        start.centre = *seed;
        const AffineAlignmentResult a = birth.Align(image, start, options_.affine);
        if (!a.ok) continue;
        const Eigen::Vector2d& c = a.warp.centre;
        if (c.x() < 0 || c.y() < 0 || c.x() > image.cols - 1 || c.y() > image.rows - 1) continue;
        if ((c - p->pixel).norm() > options_.max_offset) continue;
        if (std::sqrt(a.residue / area) > options_.max_residue_rms) continue;
        if (!StretchWithin(a.warp.a, options_.max_distortion)) continue;
        StructureTensor tensor;
        if (!TensorAt(image, c.x(), c.y(), options_.window, &tensor) ||
            tensor.MinEigenvalue() / area < options_.min_eigenvalue_per_pixel) {
          continue;
        }
        found[static_cast<std::size_t>(g)].push_back(
            {frame_id, p->id, c.x(), c.y(), Confidence(tensor.MinEigenvalue(), a.residue)});
      }
    }
  });
  std::vector<Reobservation> out;
  for (auto& f : found) out.insert(out.end(), f.begin(), f.end());
  return out;
}

bool ReobserverOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "re-observation: " + why;
    return false;
  };
  if (window < 3 || window % 2 == 0) return fail("window must be odd and at least 3, not " + std::to_string(window));
  if (max_keyframes < 0 || search_radius < 0) return fail("max_keyframes and search_radius must be >= 0");
  if (!(max_offset > 0) || !(max_residue_rms > 0)) return fail("max_offset and max_residue_rms must be positive");
  if (!(max_distortion >= 1)) return fail("max_distortion must be at least 1 (the largest stretch of the warp)");
  if (!(min_eigenvalue_per_pixel >= 0)) return fail("min_eigenvalue_per_pixel must be >= 0");
  std::string why;
  if (!affine.IsValid(&why)) return fail(why);
  return true;
}

}  // namespace parasight::tracking
