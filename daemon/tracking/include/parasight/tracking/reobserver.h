#pragma once
// Re-observation of map points in old keyframes (loop closure after a replay): the frame-to-frame
// tracker loses a point when it leaves the view and, when the camera comes back to it (a turntable's
// last frames before its first, a robot revisiting a room), it is tracked again under a new id that
// nothing connects to the old one. Once the map is solved, each point's predicted position in every
// keyframe that did not observe it is known to a pixel or two; there its window at birth (the first
// keyframe that observed it) is aligned by an affine warp, and a close match becomes a new
// observation of the old point.
//
// The keyframes' images are kept (8-bit, up to `max_keyframes`); the search is in the caller's
// hands: it passes predictions, this class matches windows. Threading: AddKeyframe and Find from
// one thread at a time (the pipeline adds while tracking and finds after the replay); Find runs
// its matches on OpenCV's thread pool.

#include <cstdint>
#include <memory>
#include <string>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "parasight/common/ids.h"
#include "parasight/tracking/affine_alignment.h"

namespace parasight::tracking {

struct ReobserverOptions {
  int window = 13;            // the tracker's window
  int max_keyframes = 1000;   // images kept (8-bit: 0.3 MB each at 640x480); later keyframes are not kept
  int search_radius = 3;      // pixels around the prediction searched by sum of squared differences
  double max_offset = 2.5;    // pixels between the match and the prediction
  double max_residue_rms = 12.0;  // grey levels after gain and bias (the tracker's re-find test)
  double max_distortion = 1.5;    // largest stretch of the affine warp (or 1 / the smallest)
  double min_eigenvalue_per_pixel = 0.5;
  AffineAlignmentOptions affine;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct KeyframePoint {
  FeatureId id;
  double x = 0, y = 0;
};

struct Prediction {
  std::uint64_t frame_id = 0;
  FeatureId id;
  Eigen::Vector2d pixel = Eigen::Vector2d::Zero();
};

struct Reobservation {
  std::uint64_t frame_id = 0;
  FeatureId id;
  double x = 0, y = 0;
  double confidence = 0;  // gamma = lambda_min / log E of the match (eq. 86)
};

class Reobserver {
 public:
  explicit Reobserver(const ReobserverOptions& options = {});

  // A keyframe's image (CV_8UC1) and the features it observed. Features seen for the first time
  // get their birth window here. False when the keyframe was not kept (max_keyframes reached).
  bool AddKeyframe(std::uint64_t frame_id, const cv::Mat& grey, const std::vector<KeyframePoint>& observed);

  bool Observed(std::uint64_t frame_id, FeatureId id) const;
  // Records an observation found by Find() (so that a later round does not look for it again).
  void MarkObserved(std::uint64_t frame_id, FeatureId id);
  // The keyframe the feature's birth window was taken from; false when it has none.
  bool BirthFrame(FeatureId id, std::uint64_t* frame_id) const;
  std::vector<std::uint64_t> Keyframes() const;  // kept ones, in order

  // Matches each prediction's birth window near its predicted position; predictions for frames
  // not kept, features without a birth window, or already observed pairs are skipped.
  std::vector<Reobservation> Find(const std::vector<Prediction>& predictions) const;

 private:
  struct Keyframe {
    cv::Mat grey;  // 8-bit, as captured
    std::unordered_set<FeatureId::Value> observed;
  };
  struct Birth {
    std::uint64_t frame_id = 0;
    std::shared_ptr<const ReferenceWindow> window;
  };
  ReobserverOptions options_;
  std::vector<std::uint64_t> order_;
  std::unordered_map<std::uint64_t, Keyframe> keyframes_;
  std::unordered_map<FeatureId::Value, Birth> births_;
};

}  // namespace parasight::tracking
