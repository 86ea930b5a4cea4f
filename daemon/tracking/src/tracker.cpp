#include "parasight/tracking/tracker.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <optional>

#include <opencv2/core/utility.hpp>

namespace parasight::tracking {
namespace {

using Clock = std::chrono::steady_clock;

double MillisecondsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// A feature is followed while its centre is in the image (its window may cross the border, which
// is replicated), as OpenCV's pyramidal tracker does.
bool InsideImage(const cv::Mat& image, double x, double y, int /*window*/) {
  return x >= 0 && y >= 0 && x <= image.cols - 1 && y <= image.rows - 1;
}

// Runs body(i) for every i in [0, n) on OpenCV's thread pool (one thread under
// cv::setNumThreads(1)); the calls must be independent of each other.
template <typename Body>
void ForEachIndex(std::size_t n, const Body& body) {
  if (n == 0) return;
  const int stripes = std::max(1, cv::getNumThreads() * 4);
  cv::parallel_for_(
      cv::Range(0, static_cast<int>(n)),
      [&](const cv::Range& range) {
        for (int i = range.start; i < range.end; ++i) body(static_cast<std::size_t>(i));
      },
      stripes);
}

}  // namespace

const char* LossReasonName(LossReason reason) {
  switch (reason) {
    case LossReason::kResidue: return "residue";
    case LossReason::kLowTexture: return "low texture";
    case LossReason::kLeftImage: return "left image";
    case LossReason::kForwardBackward: return "forward-backward";
    case LossReason::kNotConverged: return "not converged";
    case LossReason::kMerged: return "merged";
  }
  return "unknown";
}

bool TrackerOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "tracker: " + why;
    return false;
  };
  if (window % 2 == 0 || window < 5 || window > 31) return fail("window must be odd, 5-31 pixels, not " + std::to_string(window));
  if (pyramid_levels < 1 || pyramid_levels > 8) return fail("pyramid levels must be 1-8, not " + std::to_string(pyramid_levels));
  if (min_features < 1 || min_features > max_features) {
    return fail("min_features must be between 1 and max_features (" + std::to_string(min_features) + " and " +
                std::to_string(max_features) + ")");
  }
  if (!(max_residue_rms > 0) || !(refind_max_residue_rms > 0) || !(max_reference_residue_rms > 0)) {
    return fail("residue limits must be positive");
  }
  if (!(min_eigenvalue_per_pixel >= 0)) return fail("min_eigenvalue_per_pixel must be >= 0");
  if (!(max_forward_backward_error > 0) || !(merge_distance >= 0)) return fail("forward-backward error must be positive, merge distance >= 0");
  if (refind_search_radius < 0 || !(refind_max_offset > 0) || refind_memory_frames < 0) {
    return fail("re-finding: search radius and memory must be >= 0, the offset positive");
  }
  if (!(refind_seed_max_residue_factor >= 0)) return fail("re-finding: the seed's residue factor must be >= 0 (0: refine every proposal)");
  if (refind_max_proposals < 0) return fail("re-finding: refind_max_proposals must be >= 0 (0: no limit)");
  // The detector runs with the tracker's window (the constructor sets it), so its own is not checked.
  FeatureDetectorOptions detector_as_run = detector;
  detector_as_run.window = window;
  std::string why;
  if (!detector_as_run.IsValid(&why) || !flow.IsValid(&why) || !lk.IsValid(&why) || !affine.IsValid(&why)) return fail(why);
  return true;
}

Tracker::Tracker(const TrackerOptions& options) : options_(options) {
  // A precondition (TrackerOptions::IsValid); parasightd, the pipeline and the commands check it
  // where the settings come in, with the reason, before a tracker exists.
  CV_Assert(options.IsValid());
  options_.detector.window = options.window;
}

void Tracker::Reset() {
  previous_ = ImagePyramid();
  features_.clear();
  memory_.clear();
  proposals_.clear();
  inside_losses_.clear();
  detect_in_ = cv::Mat();
}

bool Tracker::ProposeRefind(FeatureId id, const Eigen::Vector2d& predicted) {
  if (memory_.count(id.value()) == 0) return false;
  proposals_.emplace_back(id, predicted);
  return true;
}

void Tracker::LimitRefindProposals() {
  const int budget = options_.refind_max_proposals;
  if (budget <= 0 || static_cast<int>(proposals_.size()) <= budget) return;
  // The frame each proposal's feature was lost in (unknown ids: never searched anyway).
  std::vector<std::pair<std::int64_t, std::size_t>> by_recency;
  by_recency.reserve(proposals_.size());
  for (std::size_t i = 0; i < proposals_.size(); ++i) {
    auto it = memory_.find(proposals_[i].first.value());
    by_recency.emplace_back(it == memory_.end() ? std::numeric_limits<std::int64_t>::min() : it->second.lost_frame, i);
  }
  // Most recently lost first; ties in the caller's order. The kept ones keep the caller's order,
  // which decides who claims a place first.
  std::nth_element(by_recency.begin(), by_recency.begin() + budget, by_recency.end(), [](const auto& a, const auto& b) {
    return a.first != b.first ? a.first > b.first : a.second < b.second;
  });
  std::vector<bool> keep(proposals_.size(), false);
  for (int k = 0; k < budget; ++k) keep[by_recency[static_cast<std::size_t>(k)].second] = true;
  std::size_t kept = 0;
  for (std::size_t i = 0; i < proposals_.size(); ++i) {
    if (keep[i]) proposals_[kept++] = proposals_[i];
  }
  proposals_.resize(kept);
}

std::vector<FeatureId> Tracker::RefindableIds() const {
  std::vector<FeatureId> ids;
  ids.reserve(memory_.size());
  for (const auto& [value, memory] : memory_) ids.emplace_back(value);
  std::sort(ids.begin(), ids.end());
  return ids;
}

FlowEstimate Tracker::CoarseFlow(HierarchicalFlow& flow, double x, double y) const {
  if (options_.initialisation == MotionInitialisation::kPyramidalLk) return {};
  return flow.At(x, y);
}

FlowEstimate Tracker::RefineFlow(const FlowEstimate& coarse, const ImagePyramid& from, const ImagePyramid& to, double x,
                                 double y) const {
  if (options_.initialisation == MotionInitialisation::kPyramidalLk) {
    return PyramidalFlow(from, to, x, y, options_.window, 1, options_.flow.lk);
  }
  const int flow_level = std::min(options_.flow.finest_level, from.levels() - 1);
  if (options_.refine_own_window_below_flow && flow_level > 1) {
    return PyramidalFlow(from, to, x, y, options_.window, 1, options_.flow.lk, flow_level - 1, coarse);
  }
  return coarse;
}

void Tracker::RenewReference(Feature* feature, const cv::Mat& image) const {
  feature->shape = Eigen::Matrix2d::Identity();
  feature->reference.reset();
  if (!options_.align_to_reference) return;
  auto reference = std::make_shared<ReferenceWindow>();
  if (reference->Extract(image, feature->x, feature->y, options_.window)) feature->reference = std::move(reference);
}

bool Tracker::LostInsideImage(const Feature& feature, const cv::Size& size) const {
  // At the edge, the time in view is what ended the track.
  const double margin = options_.window;
  return feature.x >= margin && feature.y >= margin && feature.x <= size.width - 1 - margin &&
         feature.y <= size.height - 1 - margin;
}

double Tracker::InsideLossHazard() const {
  double lost = 0, tracked = 0;
  for (const auto& [l, t] : inside_losses_) {
    lost += l;
    tracked += t;
  }
  return tracked > 0 ? lost / tracked : 0.0;
}

void Tracker::Remember(const Feature& feature, const cv::Mat& previous_level0) {
  Memory memory;
  if (!memory.patch.Extract(previous_level0, feature.x, feature.y, options_.window)) return;
  memory.lost_frame = frame_index_;
  memory.born_frame = feature.born_frame;
  memory_[feature.id.value()] = std::move(memory);
}

TrackedFrame Tracker::Track(const cv::Mat& grey, FrameId frame, DeviceTime time) {
  TrackedFrame out = TrackWithoutDetecting(grey, frame, time);
  DetectNewFeatures(&out);
  return out;
}

TrackedFrame Tracker::TrackWithoutDetecting(const cv::Mat& grey, FrameId frame, DeviceTime time) {
  CV_Assert(grey.type() == CV_8UC1);
  if (!detect_in_.empty()) DetectNewFeatures(nullptr);  // the previous frame's detection was skipped
  const auto start = Clock::now();
  TrackedFrame out;
  out.frame = frame;
  out.time = time;
  const int window = options_.window;
  const double area = static_cast<double>(window) * window;

  auto stage = Clock::now();
  ImagePyramid current(grey, options_.pyramid_levels);
  out.timings.pyramid_ms = MillisecondsSince(stage);
  const cv::Mat& image = current.level(0);
  if (!previous_.empty() && previous_.level(0).size() != image.size()) {
    // A new frame size (a reconnected camera in another mode): nothing carries over.
    for (const Feature& f : features_) out.lost.push_back({f.id, LossReason::kLeftImage});
    features_.clear();
    memory_.clear();
    inside_losses_.clear();
    previous_ = ImagePyramid();
  }

  std::vector<Feature> survivors;
  std::vector<Observation> observations;
  std::vector<double> residues;
  if (!previous_.empty() && !features_.empty()) {
    const cv::Mat& before = previous_.level(0);
    const std::size_t count = features_.size();
    int lost_inside = 0;  // losses away from the image edge (the hazard that weighs time in view)
    // 1. Initial motion of every feature: the sparse flow's grid is evaluated lazily and memoised,
    // so it is queried on this thread; each feature's own-window refinement then runs in parallel.
    stage = Clock::now();
    std::vector<FlowEstimate> coarse(count);
    HierarchicalFlow forward(previous_, current, options_.flow);
    for (std::size_t i = 0; i < count; ++i) coarse[i] = CoarseFlow(forward, features_[i].x, features_[i].y);
    std::vector<Eigen::Vector2d> starts(count);
    ForEachIndex(count, [&](std::size_t i) {
      const Feature& f = features_[i];
      const FlowEstimate flow = RefineFlow(coarse[i], previous_, current, f.x, f.y);
      starts[i] = Eigen::Vector2d(f.x + flow.u, f.y + flow.v);
    });
    out.flow_nodes = forward.evaluated_nodes();
    out.timings.initialisation_ms = MillisecondsSince(stage);

    // 2. Full-resolution Lucas-Kanade and the per-feature tests.
    stage = Clock::now();
    // What happened to one feature in steps 2, 3 and 3b; filled in parallel, gathered in order.
    struct Outcome {
      bool alive = false;
      LossReason reason = LossReason::kNotConverged;
      bool remember = false;   // keep the window for re-finding
      LucasKanadeResult result;
      double min_eigenvalue = 0;
      bool checked_backward = false;  // by the second attempt, which runs the forward-backward test itself
      bool retried = false, recovered = false, aligned = false;
      Feature moved;
    };
    std::vector<Outcome> outcomes(count);
    // The second attempt of `retry_with_pyramidal_lk`: every test of steps 2 and 3 again, with
    // both directions initialised by the feature's own pyramidal Lucas-Kanade.
    const bool retry = options_.retry_with_pyramidal_lk && options_.initialisation != MotionInitialisation::kPyramidalLk;
    auto track_again = [&](const Feature& f, Outcome* o) {
      o->retried = true;
      thread_local PatchTemplate from, to;
      if (!from.Extract(before, f.x, f.y, window)) return false;
      const FlowEstimate ahead = PyramidalFlow(previous_, current, f.x, f.y, window, 1, options_.flow.lk);
      const LucasKanadeResult r = TrackPatch(from, image, f.x + ahead.u, f.y + ahead.v, options_.lk);
      if (!r.ok || !InsideImage(image, r.x, r.y, window) || std::sqrt(r.residue / area) > options_.max_residue_rms) {
        return false;
      }
      if (!to.Extract(image, r.x, r.y, window) || to.min_eigenvalue() / area < options_.min_eigenvalue_per_pixel) return false;
      if (options_.forward_backward) {
        const FlowEstimate back_flow = PyramidalFlow(current, previous_, r.x, r.y, window, 1, options_.flow.lk);
        const LucasKanadeResult back = TrackPatch(to, before, r.x + back_flow.u, r.y + back_flow.v, options_.lk);
        if (!back.ok || std::hypot(back.x - f.x, back.y - f.y) > options_.max_forward_backward_error) return false;
      }
      o->result = r;
      o->min_eigenvalue = to.min_eigenvalue();
      o->checked_backward = true;
      o->recovered = true;
      o->alive = true;
      return true;
    };
    auto lose = [](Outcome* o, LossReason reason, bool remember) {
      o->alive = false;
      o->reason = reason;
      o->remember = remember;
    };
    ForEachIndex(count, [&](std::size_t i) {
      const Feature& f = features_[i];
      Outcome& o = outcomes[i];
      thread_local PatchTemplate patch;
      if (!patch.Extract(before, f.x, f.y, window)) return lose(&o, LossReason::kLeftImage, false);
      const LucasKanadeResult r = TrackPatch(patch, image, starts[i].x(), starts[i].y(), options_.lk);
      if (retry && ((!r.ok && InsideImage(image, starts[i].x(), starts[i].y(), window)) ||
                    (r.ok && InsideImage(image, r.x, r.y, window) && std::sqrt(r.residue / area) > options_.max_residue_rms))) {
        if (track_again(f, &o)) return;
      }
      if (!r.ok || !InsideImage(image, r.x, r.y, window)) {
        const bool left = !r.ok ? !InsideImage(image, starts[i].x(), starts[i].y(), window) : true;
        return lose(&o, left ? LossReason::kLeftImage : LossReason::kNotConverged, true);
      }
      if (std::sqrt(r.residue / area) > options_.max_residue_rms) return lose(&o, LossReason::kResidue, true);
      // lambda_min at the new position: from the backward template when the forward-backward check
      // extracts it anyway (step 3), else here.
      if (!options_.forward_backward) {
        StructureTensor tensor;
        if (!TensorAt(image, r.x, r.y, window, &tensor) ||
            tensor.MinEigenvalue() / area < options_.min_eigenvalue_per_pixel) {
          return lose(&o, LossReason::kLowTexture, true);
        }
        o.min_eigenvalue = tensor.MinEigenvalue();
      }
      o.alive = true;
      o.result = r;
    });
    out.timings.refinement_ms = MillisecondsSince(stage);

    // 3. Forward-backward: track the new window back into the previous frame, initialised the same
    // way but independently (from the new position, by the backward flow).
    stage = Clock::now();
    if (options_.forward_backward) {
      HierarchicalFlow backward(current, previous_, options_.flow);
      std::vector<FlowEstimate> back_coarse(count);
      for (std::size_t i = 0; i < count; ++i) {
        if (outcomes[i].alive && !outcomes[i].checked_backward) {
          back_coarse[i] = CoarseFlow(backward, outcomes[i].result.x, outcomes[i].result.y);
        }
      }
      ForEachIndex(count, [&](std::size_t i) {
        Outcome& o = outcomes[i];
        if (!o.alive || o.checked_backward) return;
        const Feature& f = features_[i];
        const LucasKanadeResult& r = o.result;
        thread_local PatchTemplate patch;
        if (!patch.Extract(image, r.x, r.y, window) || patch.min_eigenvalue() / area < options_.min_eigenvalue_per_pixel) {
          return lose(&o, LossReason::kLowTexture, true);
        }
        o.min_eigenvalue = patch.min_eigenvalue();
        const FlowEstimate flow = RefineFlow(back_coarse[i], current, previous_, r.x, r.y);
        const LucasKanadeResult back = TrackPatch(patch, before, r.x + flow.u, r.y + flow.v, options_.lk);
        if (!back.ok || std::hypot(back.x - f.x, back.y - f.y) > options_.max_forward_backward_error) {
          if (retry && track_again(f, &o)) return;
          lose(&o, LossReason::kForwardBackward, true);
        }
      });
      out.flow_nodes += backward.evaluated_nodes();
    }
    out.timings.forward_backward_ms = MillisecondsSince(stage);

    // 3b. Drift correction against each feature's reference window.
    stage = Clock::now();
    ForEachIndex(count, [&](std::size_t i) {
      Outcome& o = outcomes[i];
      if (!o.alive) return;
      Feature& m = o.moved;
      m = features_[i];
      LucasKanadeResult& r = o.result;
      m.x = r.x;
      m.y = r.y;
      if (!options_.align_to_reference) return;
      if (m.reference != nullptr) {
        AffineWarp from_step;
        from_step.a = m.shape;
        from_step.centre = Eigen::Vector2d(r.x, r.y);
        const AffineAlignmentResult a = m.reference->Align(image, from_step, options_.affine);
        if (a.ok && std::sqrt(a.residue / area) <= options_.max_reference_residue_rms &&
            (a.warp.centre - from_step.centre).norm() <= options_.max_reference_correction &&
            InsideImage(image, a.warp.centre.x(), a.warp.centre.y(), window)) {
          if (StretchWithin(a.warp.a, options_.max_reference_distortion)) {
            o.aligned = true;
            m.shape = a.warp.a;
            m.x = r.x = a.warp.centre.x();
            m.y = r.y = a.warp.centre.y();
            // The measurement is now this alignment: its residue is the E of the confidence.
            r.residue = a.residue;
          }
        }
      }
      if (!o.aligned) RenewReference(&m, image);
    });
    out.timings.alignment_ms = MillisecondsSince(stage);

    // Gathered in feature order: losses, re-finding memory and counters exactly as a serial pass.
    std::vector<std::size_t> candidates;
    candidates.reserve(count);
    for (std::size_t i = 0; i < count; ++i) {
      Outcome& o = outcomes[i];
      out.retried += o.retried;
      out.recovered += o.recovered;
      if (o.alive) {
        out.aligned += o.aligned;
        out.renewed += options_.align_to_reference && !o.aligned;
        candidates.push_back(i);
        continue;
      }
      out.lost.push_back({features_[i].id, o.reason});
      lost_inside += LostInsideImage(features_[i], image.size());
      if (o.remember) Remember(features_[i], before);
    }

    // 4. Merges: two windows that converged onto the same spot track the same thing; the older
    // feature keeps it (features_ is in birth order).
    std::vector<Eigen::Vector2d> kept_positions;
    const double merge2 = options_.merge_distance * options_.merge_distance;
    const double cell = std::max(options_.merge_distance, 1.0);
    std::unordered_map<std::int64_t, std::vector<std::size_t>> cells;
    auto cell_key = [&](double x, double y) {
      return (static_cast<std::int64_t>(std::floor(y / cell)) << 32) + static_cast<std::int64_t>(std::floor(x / cell));
    };
    for (const std::size_t i : candidates) {
      Outcome& candidate = outcomes[i];
      const Feature& f = features_[i];
      const LucasKanadeResult& r = candidate.result;
      bool merged = false;
      const auto cx = static_cast<std::int64_t>(std::floor(r.x / cell));
      const auto cy = static_cast<std::int64_t>(std::floor(r.y / cell));
      for (std::int64_t dy = -1; dy <= 1 && !merged; ++dy) {
        for (std::int64_t dx = -1; dx <= 1 && !merged; ++dx) {
          auto it = cells.find(((cy + dy) << 32) + (cx + dx));
          if (it == cells.end()) continue;
          for (std::size_t other : it->second) {
            const Eigen::Vector2d& p = kept_positions[other];
            if ((p.x() - r.x) * (p.x() - r.x) + (p.y() - r.y) * (p.y() - r.y) < merge2) merged = true;
          }
        }
      }
      if (merged) {
        out.lost.push_back({f.id, LossReason::kMerged});
        lost_inside += LostInsideImage(f, image.size());
        continue;
      }
      cells[cell_key(r.x, r.y)].push_back(kept_positions.size());
      kept_positions.emplace_back(r.x, r.y);
      {
        Feature& moved = candidate.moved;
        const Eigen::Vector2d step(r.x - f.x, r.y - f.y);
        moved.velocity = moved.moves == 0 ? step : 0.8 * moved.velocity + 0.2 * step;
        ++moved.moves;
      }
      survivors.push_back(std::move(candidate.moved));
      Observation o;
      o.id = f.id;
      o.x = r.x;
      o.y = r.y;
      o.residue = r.residue;
      o.min_eigenvalue = candidate.min_eigenvalue;
      o.confidence = Confidence(o.min_eigenvalue, r.residue);
      observations.push_back(o);
      residues.push_back(r.residue);
    }
    out.tracked = static_cast<int>(survivors.size());
    inside_losses_.push_back({lost_inside, static_cast<int>(count)});
    if (static_cast<int>(inside_losses_.size()) > options_.loss_hazard_frames) inside_losses_.pop_front();
  } else {
    for (const Feature& f : features_) out.lost.push_back({f.id, LossReason::kLeftImage});
  }
  if (!residues.empty()) {
    std::nth_element(residues.begin(), residues.begin() + residues.size() / 2, residues.end());
    typical_residue_ = residues[residues.size() / 2];
  }

  // 5. Re-finding lost features where the caller predicts them.
  stage = Clock::now();
  // Each proposal is searched and refined on its own (in parallel), then accepted in order, so
  // that one re-found earlier in the list claims its place before a later one that clashes.
  struct Refound {
    bool ok = false;
    LucasKanadeResult result;
    double min_eigenvalue = 0;
  };
  std::vector<Refound> refound(proposals_.size());
  const double seed_max_ssd = options_.refind_seed_max_residue_factor > 0
                                  ? std::pow(options_.refind_seed_max_residue_factor * options_.refind_max_residue_rms, 2) * area
                                  : std::numeric_limits<double>::infinity();
  LimitRefindProposals();
  ForEachIndex(proposals_.size(), [&](std::size_t i) {
    const auto& [id, predicted] = proposals_[i];
    auto it = memory_.find(id.value());
    if (it == memory_.end()) return;
    double seed_ssd = 0;
    const std::optional<Eigen::Vector2d> seed =
        BestIntegerOffset(it->second.patch, image, predicted.x(), predicted.y(), options_.refind_search_radius, &seed_ssd);
    if (!seed || seed_ssd > seed_max_ssd) return;
    const LucasKanadeResult r = TrackPatch(it->second.patch, image, seed->x(), seed->y(), options_.lk);
    if (!r.ok || !InsideImage(image, r.x, r.y, window)) return;
    if (std::sqrt(r.residue / area) > options_.refind_max_residue_rms) return;
    if (std::hypot(r.x - predicted.x(), r.y - predicted.y()) > options_.refind_max_offset) return;
    StructureTensor tensor;
    if (!TensorAt(image, r.x, r.y, window, &tensor) || tensor.MinEigenvalue() / area < options_.min_eigenvalue_per_pixel) {
      return;
    }
    refound[i] = {true, r, tensor.MinEigenvalue()};
  });
  for (std::size_t i = 0; i < proposals_.size(); ++i) {
    if (!refound[i].ok) continue;
    const FeatureId id = proposals_[i].first;
    auto it = memory_.find(id.value());
    if (it == memory_.end()) continue;  // proposed twice and already re-found
    const LucasKanadeResult& r = refound[i].result;
    bool clash = false;
    for (const Feature& f : survivors) {
      if (std::hypot(f.x - r.x, f.y - r.y) < std::max(options_.merge_distance, options_.detector.MinDistanceFor(image.cols) / 2)) {
        clash = true;
        break;
      }
    }
    if (clash) continue;
    Feature resumed;
    resumed.id = id;
    resumed.x = r.x;
    resumed.y = r.y;
    resumed.born_frame = it->second.born_frame;
    RenewReference(&resumed, image);
    survivors.push_back(std::move(resumed));
    const double min_eigenvalue = refound[i].min_eigenvalue;
    Observation o{id, r.x, r.y, Confidence(min_eigenvalue, r.residue), r.residue, min_eigenvalue};
    observations.push_back(o);
    out.resumed.push_back(id);
    memory_.erase(it);
  }
  proposals_.clear();
  out.timings.refind_ms = MillisecondsSince(stage);

  // Forget templates too old to be re-found.
  for (auto it = memory_.begin(); it != memory_.end();) {
    if (frame_index_ - it->second.lost_frame > options_.refind_memory_frames) {
      it = memory_.erase(it);
    } else {
      ++it;
    }
  }
  features_ = std::move(survivors);
  out.observations = std::move(observations);
  previous_ = std::move(current);
  ++frame_index_;
  detect_in_ = grey;
  out.timings.total_ms = MillisecondsSince(start);
  return out;
}

void Tracker::DetectNewFeatures(TrackedFrame* frame) {
  if (detect_in_.empty()) return;
  const cv::Mat grey = detect_in_;
  detect_in_ = cv::Mat();
  TrackedFrame ignored;  // a frame whose caller skipped its detection: features are still added
  TrackedFrame& out = frame != nullptr ? *frame : ignored;
  const int window = options_.window;
  const double area = static_cast<double>(window) * window;
  const cv::Mat& image = previous_.level(0);  // the frame just tracked
  const std::int64_t frame_index = frame_index_ - 1;
  std::vector<Feature>& survivors = features_;
  std::vector<Observation>& observations = out.observations;
  auto occupied_positions = [&] {
    std::vector<Eigen::Vector2d> positions;
    positions.reserve(survivors.size());
    for (const Feature& f : survivors) positions.emplace_back(f.x, f.y);
    return positions;
  };
  // 6. Replenish below min_features, up to max_features.
  const auto stage = Clock::now();
  if (static_cast<int>(survivors.size()) < options_.min_features) {
    // The expected time in view only matters as far as tracks last before something other than
    // the image edge ends them (on a turntable self-occlusion ends them within a few frames
    // wherever they start).
    FeatureDetectorOptions detector = options_.detector;
    detector.loss_hazard = InsideLossHazard();
    std::vector<FeatureMotion> motions;  // features tracked for a few frames: their motion is known
    for (const Feature& f : survivors) {
      if (f.moves >= 3) motions.push_back({Eigen::Vector2d(f.x, f.y), f.velocity});
    }
    const std::vector<DetectedFeature> detected = DetectFeatures(
        grey, occupied_positions(), options_.max_features - static_cast<int>(survivors.size()), detector, motions);
    PatchTemplate patch;
    for (const DetectedFeature& d : detected) {
      if (!patch.Extract(image, d.x, d.y, window)) continue;
      const FeatureId id(next_id_++);
      Feature born;
      born.id = id;
      born.x = d.x;
      born.y = d.y;
      born.born_frame = frame_index;
      RenewReference(&born, image);
      survivors.push_back(std::move(born));
      // A new feature is where it was defined; its confidence uses the residue typical of this
      // sequence's tracks (there is no residue of its own yet).
      const double residue = typical_residue_ > 0 ? typical_residue_ : area;
      observations.push_back({id, d.x, d.y, Confidence(patch.min_eigenvalue(), residue), 0.0, patch.min_eigenvalue()});
      out.born.push_back(id);
    }
  }
  out.timings.detection_ms = MillisecondsSince(stage);
  out.timings.total_ms += out.timings.detection_ms;
}

}  // namespace parasight::tracking
