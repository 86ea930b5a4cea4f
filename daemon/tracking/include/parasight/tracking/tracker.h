#pragma once
// The feature tracker (Poelman 1995, chapter 3): keeps a few hundred features alive from frame to
// frame with a confidence for every measurement.
//
// Per frame: a pyramid of the new image; each live feature's motion initialised by the hierarchical
// confidence-weighted sparse flow (or, as an option, per-feature pyramidal Lucas-Kanade); refined by
// iterative Lucas-Kanade at full resolution; dropped when its residue is too high, its window lost
// its texture, it left the image, it failed the forward-backward check or it merged into an older
// feature; re-found where the caller predicts lost features to be; and new features detected whenever
// fewer than `min_features` are alive, up to `max_features`. Ids are never reused.
//
// Threading: a Tracker is used from one thread. Within Track() the per-feature work runs on
// OpenCV's thread pool (cv::setNumThreads limits it); results do not depend on the thread count.

#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "parasight/common/ids.h"
#include "parasight/common/time.h"
#include "parasight/tracking/affine_alignment.h"
#include "parasight/tracking/feature_detector.h"
#include "parasight/tracking/image_pyramid.h"
#include "parasight/tracking/lucas_kanade.h"
#include "parasight/tracking/sparse_flow.h"

namespace parasight::tracking {

enum class MotionInitialisation {
  kHierarchicalFlow,  // thesis 3.3.1: confidence-weighted sparse flow, interpolated at each feature
  kPyramidalLk,       // each feature's own window tracked coarse to fine
};

enum class LossReason { kResidue, kLowTexture, kLeftImage, kForwardBackward, kNotConverged, kMerged };
const char* LossReasonName(LossReason reason);

struct TrackerOptions {
  int window = 13;          // feature window side, pixels (the thesis uses 11-15)
  int pyramid_levels = 5;   // including full resolution; 5 follows motions of 60+ pixels
  MotionInitialisation initialisation = MotionInitialisation::kHierarchicalFlow;
  // A feature whose hierarchical-flow track fails (no convergence, residue or forward-backward)
  // is tracked once more from per-feature pyramidal Lucas-Kanade, forward and backward, and kept
  // when that passes every test: where the flow grid mixes two motions (an occluding edge, a
  // 60 px shake with roll) the feature's own window can still find it.
  bool retry_with_pyramidal_lk = true;
  HierarchicalFlowOptions flow;
  // After the sparse flow, each feature's own window refines the estimate at the pyramid levels
  // below flow.finest_level (and above 0) before the full-resolution iterations: the flow carries
  // the feature across large motions and flat surroundings, its own window then decides at motion
  // boundaries, where interpolated flow mixes the motions of both sides.
  bool refine_own_window_below_flow = true;
  LucasKanadeOptions lk;    // the final full-resolution iterations
  // Drift correction (Shi and Tomasi 1994): each feature keeps its window from the frame it was
  // born in (its reference); after the frame-to-frame step the reference is aligned to the new
  // image by an affine warp and the feature's position taken from that alignment, so the small
  // errors of successive steps do not add up. The reference is renewed at the frame-to-frame
  // position when the alignment fails, its residue exceeds max_reference_residue_rms, it lands
  // farther than max_reference_correction from the frame-to-frame position or its warp has
  // stretched the window by more than max_reference_distortion (the surface has turned too far).
  bool align_to_reference = true;
  AffineAlignmentOptions affine;
  double max_reference_residue_rms = 20.0;  // grey levels, RMS after gain and bias
  double max_reference_correction = 1.0;    // pixels
  double max_reference_distortion = 1.5;    // largest singular value of A, or 1 / its smallest
  // Loss tests.
  double max_residue_rms = 40.0;          // grey levels, RMS over the window (after gain and bias)
  double min_eigenvalue_per_pixel = 0.5;  // lambda_min / window area at the new position (grey^2/px^2)
  bool forward_backward = true;
  double max_forward_backward_error = 1.0;  // pixels
  double merge_distance = 2.0;              // two features closer than this: the younger goes
  // Replenishment.
  int min_features = 250;
  int max_features = 300;
  // Its loss_hazard is set at each replenishment to the share of tracked features lost inside
  // the image per frame over the last loss_hazard_frames frames.
  FeatureDetectorOptions detector;
  int loss_hazard_frames = 64;
  // Re-finding.
  int refind_memory_frames = 150;  // how long a lost feature's template is kept
  // Pixels searched around a predicted position for a seed; a re-found feature must end within
  // refind_max_offset of the prediction anyway, so a wider search only costs (each offset is a
  // window match: 360 proposals a frame on TUM fr1_rpy took 12 ms at 6 px, 6.7 ms at 3).
  int refind_search_radius = 3;
  // A re-found feature must match its remembered window more closely than a tracked one (a point
  // predicted behind an occluding surface otherwise "re-finds" on that surface), and land near the
  // prediction: the pose that predicted it is good to a pixel or two.
  double refind_max_residue_rms = 12.0;  // grey levels, after gain and bias (tracking allows 40)
  double refind_max_offset = 3.0;        // pixels from the predicted position
  // A proposal whose best integer offset already differs from the template by more than this
  // many times refind_max_residue_rms is not refined: a sub-pixel step lowers the residue of a
  // true match from at most about twice the threshold, and two thirds of the proposals on a
  // hand-held sequence (TUM fr1_rpy, a hundred or more a frame) fail on their residue. 0: refine every one.
  double refind_seed_max_residue_factor = 2.0;
  // At most this many proposals are searched in a frame, the most recently lost features first
  // (0: every one). A feature lost a frame ago comes back about 60 times as often as one lost
  // two seconds ago and each search costs the same, so a budget bounds the frame's time where
  // that matters (a live source) and keeps most of the features that come back.
  int refind_max_proposals = 0;

  // False, with the reason in *error, for settings the tracker cannot run with (an even or tiny
  // window, no pyramid, fewer features wanted than kept, non-positive thresholds). The Tracker
  // requires valid options; callers taking settings from users check here first.
  bool IsValid(std::string* error = nullptr) const;
};

struct Observation {
  FeatureId id;
  double x = 0, y = 0;      // pixels, x = column, y = row
  double confidence = 0;    // gamma = lambda_min / log E (eq. 86)
  double residue = 0;       // E, the sum of squared differences over the window
  double min_eigenvalue = 0;
};

struct LostFeature {
  FeatureId id;
  LossReason reason;
};

struct TrackerTimings {
  double pyramid_ms = 0, initialisation_ms = 0, refinement_ms = 0, forward_backward_ms = 0,
         alignment_ms = 0, refind_ms = 0, detection_ms = 0, total_ms = 0;

  // Stage by stage, for sums over frames.
  TrackerTimings& operator+=(const TrackerTimings& o) {
    pyramid_ms += o.pyramid_ms;
    initialisation_ms += o.initialisation_ms;
    refinement_ms += o.refinement_ms;
    forward_backward_ms += o.forward_backward_ms;
    alignment_ms += o.alignment_ms;
    refind_ms += o.refind_ms;
    detection_ms += o.detection_ms;
    total_ms += o.total_ms;
    return *this;
  }
};

struct TrackedFrame {
  FrameId frame;
  DeviceTime time;
  std::vector<Observation> observations;  // every feature alive after this frame
  std::vector<FeatureId> born;
  std::vector<FeatureId> resumed;         // lost features re-found at a predicted position
  std::vector<LostFeature> lost;
  int tracked = 0;                        // carried over from the previous frame
  int flow_nodes = 0;                     // sparse-flow grid points evaluated (cost accounting)
  int retried = 0;                        // second attempts (TrackerOptions::retry_with_pyramidal_lk)
  int recovered = 0;                      // of which passed every test and kept the feature
  int aligned = 0;                        // positions corrected against the reference window
  int renewed = 0;                        // references renewed (alignment failed or none yet)
  TrackerTimings timings;
  int alive() const { return static_cast<int>(observations.size()); }
};

class Tracker {
 public:
  explicit Tracker(const TrackerOptions& options = {});

  // Tracks into `grey` (CV_8UC1; every frame the same size).
  TrackedFrame Track(const cv::Mat& grey, FrameId frame = FrameId(), DeviceTime time = DeviceTime());

  // Track() in two steps, for a caller that needs the frame's tracked features before new ones are
  // detected (the live pose: new features have no map points, so their detection can wait until
  // the pose is out). TrackWithoutDetecting() does all but the detection; DetectNewFeatures() then
  // adds the new features to the frame it returned, before the next frame is tracked. The two give
  // exactly what Track() gives.
  TrackedFrame TrackWithoutDetecting(const cv::Mat& grey, FrameId frame = FrameId(), DeviceTime time = DeviceTime());
  void DetectNewFeatures(TrackedFrame* frame);

  // Re-finding (thesis 5.1.1): where a lost feature is predicted to be in the next frame passed to
  // Track(). The tracker searches there with the feature's stored template; when it matches, the
  // feature resumes its old id. Returns false for ids it has no template for (never seen, alive, or
  // lost longer ago than refind_memory_frames).
  bool ProposeRefind(FeatureId id, const Eigen::Vector2d& predicted);
  // Lost features whose templates are still kept.
  std::vector<FeatureId> RefindableIds() const;

  const TrackerOptions& options() const { return options_; }
  void Reset();

 private:
  struct Feature {
    FeatureId id;
    double x = 0, y = 0;
    std::int64_t born_frame = 0;
    // Image motion per frame, smoothed over the last few frames (births' expected time in view).
    Eigen::Vector2d velocity = Eigen::Vector2d::Zero();
    int moves = 0;
    // align_to_reference: the reference window (shared by the per-frame copies of the feature)
    // and the affine shape it was last aligned with.
    std::shared_ptr<const ReferenceWindow> reference;
    Eigen::Matrix2d shape = Eigen::Matrix2d::Identity();
  };
  struct Memory {
    PatchTemplate patch;
    std::int64_t lost_frame = 0;
    std::int64_t born_frame = 0;
  };

  void Remember(const Feature& feature, const cv::Mat& previous_level0);
  // Whether a lost feature was away from the image edge (something other than leaving ended it).
  bool LostInsideImage(const Feature& feature, const cv::Size& size) const;
  // Losses inside the image per tracked feature per frame, over inside_losses_.
  double InsideLossHazard() const;
  // A fresh reference window for `feature` at its current position in `image` (identity shape).
  void RenewReference(Feature* feature, const cv::Mat& image) const;
  // A feature's initial motion in two parts: the sparse flow's estimate (memoising: one thread),
  // then the refinement by its own window (independent per feature: run in parallel).
  FlowEstimate CoarseFlow(HierarchicalFlow& flow, double x, double y) const;
  FlowEstimate RefineFlow(const FlowEstimate& coarse, const ImagePyramid& from, const ImagePyramid& to, double x,
                          double y) const;

  TrackerOptions options_;
  ImagePyramid previous_;
  std::vector<Feature> features_;
  std::unordered_map<FeatureId::Value, Memory> memory_;
  std::vector<std::pair<FeatureId, Eigen::Vector2d>> proposals_;
  // Keeps the refind_max_proposals most recently lost of proposals_.
  void LimitRefindProposals();
  std::uint64_t next_id_ = 0;
  std::int64_t frame_index_ = 0;
  cv::Mat detect_in_;  // the frame TrackWithoutDetecting() last took, until DetectNewFeatures()
  // Per frame of the last options_.loss_hazard_frames: features lost inside the image, features tracked.
  std::deque<std::pair<int, int>> inside_losses_;
  double typical_residue_ = 0;  // median residue of the last frame's tracks (births' confidence)
};

}  // namespace parasight::tracking
