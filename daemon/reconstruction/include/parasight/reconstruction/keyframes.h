#pragma once
// Which tracked frames the mapper gets (keyframes). A fixed interval suits only the footage it was
// tuned on: a turntable moves 10 degrees a frame, a hand-held webcam turning fast moves 20 px a
// frame, a slow pan 1 px. So a frame becomes a keyframe when the image has moved enough since the
// last keyframe (the median displacement of the tracks both see), when too few of the last
// keyframe's tracks survive (the scene is being replaced), or when too many frames have passed.
//
// Not thread-safe; one selector per stream of frames.

#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>

#include "parasight/reconstruction/mapper.h"

namespace parasight::reconstruction {

struct KeyframeSelectorOptions {
  // Median image displacement (pixels) of the tracks shared with the last keyframe that makes a
  // keyframe: enough parallax and rotation between keyframes for a block, without flooding the
  // mapper with near-copies of one view.
  double min_motion_px = 3.0;
  // Fewer than this share of the last keyframe's tracks still tracked makes a keyframe, so that
  // neighbouring keyframes always share most of their points (the pasting needs them).
  double min_shared_tracks = 0.8;
  // Frames; a keyframe at least this often even when little moves. Slow footage (a pan, the
  // synthetic scenes at 30 fps) keeps its blocks dense enough for the live pose to start early.
  int max_interval = 2;
  // A fixed interval instead (every n-th frame), 0 = decide by the above.
  int fixed_interval = 0;
  // A frame tracking fewer features than this (a covered lens, a blackout, a blurred whip) is never
  // a keyframe, whatever the rules above say: it has nothing to map, and an empty row in a window
  // breaks its factorization. The first frame tracking enough afterwards is one (track survival).
  int min_tracks = 8;

  bool IsValid(std::string* error) const;
};

enum class KeyframeReason { kNone, kFirst, kMotion, kTrackSurvival, kMaxInterval, kFixedInterval };

struct KeyframeDecision {
  bool keyframe = false;
  KeyframeReason reason = KeyframeReason::kNone;
  double motion_px = 0;     // median displacement since the last keyframe
  double shared = 1.0;      // share of the last keyframe's tracks still seen
};

struct KeyframeSelectorSummary {
  int frames = 0, keyframes = 0;
  int by_motion = 0, by_track_survival = 0, by_max_interval = 0, by_fixed_interval = 0;
  int without_tracks = 0;  // frames passed over for tracking fewer than min_tracks features
  // One line for logs and reports: "150 keyframes of 300 frames: 120 by image motion >= 6 px, ...".
  std::string Describe(const KeyframeSelectorOptions& options) const;
};

class KeyframeSelector {
 public:
  explicit KeyframeSelector(KeyframeSelectorOptions options = {});

  // Called once per tracked frame, in order.
  KeyframeDecision Consider(const std::vector<TrackObservation>& observations);
  const KeyframeSelectorSummary& summary() const { return summary_; }
  const KeyframeSelectorOptions& options() const { return options_; }

 private:
  KeyframeSelectorOptions options_;
  KeyframeSelectorSummary summary_;
  std::unordered_map<std::uint64_t, Eigen::Vector2d> last_keyframe_;  // track -> pixel
  int since_last_ = 0;
};

}  // namespace parasight::reconstruction
