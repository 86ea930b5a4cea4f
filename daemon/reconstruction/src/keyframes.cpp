#include "parasight/reconstruction/keyframes.h"

#include <algorithm>
#include <cstdio>
#include <cstring>

namespace parasight::reconstruction {

bool KeyframeSelectorOptions::IsValid(std::string* error) const {
  auto fail = [&](const char* why) {
    if (error) *error = why;
    return false;
  };
  if (!(min_motion_px > 0.0)) return fail("keyframes: min_motion_px must be positive");
  if (!(min_shared_tracks >= 0.0 && min_shared_tracks <= 1.0)) return fail("keyframes: min_shared_tracks must be in [0, 1]");
  if (max_interval < 1) return fail("keyframes: max_interval must be at least 1");
  if (fixed_interval < 0) return fail("keyframes: fixed_interval must be >= 0 (0: by image motion)");
  if (min_tracks < 0) return fail("keyframes: min_tracks must be >= 0");
  return true;
}

std::string KeyframeSelectorSummary::Describe(const KeyframeSelectorOptions& o) const {
  char line[400];
  if (o.fixed_interval > 0) {
    std::snprintf(line, sizeof line, "%d keyframes of %d frames: every %d-th frame (fixed interval)", keyframes, frames,
                  o.fixed_interval);
  } else {
    std::snprintf(line, sizeof line,
                  "%d keyframes of %d frames: %d by image motion >= %.1f px, %d by track survival < %.0f %%, %d by the "
                  "longest interval (%d frames), and the first",
                  keyframes, frames, by_motion, o.min_motion_px, by_track_survival, 100 * o.min_shared_tracks, by_max_interval,
                  o.max_interval);
  }
  if (without_tracks > 0) {
    const std::size_t used = std::strlen(line);
    std::snprintf(line + used, sizeof line - used, "; %d frames tracking fewer than %d features were not keyframes", without_tracks,
                  o.min_tracks);
  }
  return line;
}

KeyframeSelector::KeyframeSelector(KeyframeSelectorOptions options) : options_(options) {}

KeyframeDecision KeyframeSelector::Consider(const std::vector<TrackObservation>& observations) {
  KeyframeDecision d;
  const bool first = summary_.keyframes == 0;
  ++summary_.frames;
  ++since_last_;
  if (static_cast<int>(observations.size()) < options_.min_tracks) {
    ++summary_.without_tracks;
  } else if (first) {
    d.keyframe = true;
    d.reason = KeyframeReason::kFirst;
  } else if (options_.fixed_interval > 0) {
    if (since_last_ >= options_.fixed_interval) {
      d.keyframe = true;
      d.reason = KeyframeReason::kFixedInterval;
      ++summary_.by_fixed_interval;
    }
  } else {
    std::vector<double> motion;
    motion.reserve(observations.size());
    for (const TrackObservation& o : observations) {
      auto it = last_keyframe_.find(o.track);
      if (it != last_keyframe_.end()) motion.push_back((o.pixel - it->second).norm());
    }
    d.shared = last_keyframe_.empty() ? 0.0 : static_cast<double>(motion.size()) / static_cast<double>(last_keyframe_.size());
    if (!motion.empty()) {
      std::nth_element(motion.begin(), motion.begin() + static_cast<std::ptrdiff_t>(motion.size() / 2), motion.end());
      d.motion_px = motion[motion.size() / 2];
    }
    if (d.motion_px >= options_.min_motion_px) {
      d.keyframe = true;
      d.reason = KeyframeReason::kMotion;
      ++summary_.by_motion;
    } else if (d.shared < options_.min_shared_tracks) {
      d.keyframe = true;
      d.reason = KeyframeReason::kTrackSurvival;
      ++summary_.by_track_survival;
    } else if (since_last_ >= options_.max_interval) {
      d.keyframe = true;
      d.reason = KeyframeReason::kMaxInterval;
      ++summary_.by_max_interval;
    }
  }
  if (d.keyframe) {
    ++summary_.keyframes;
    since_last_ = 0;
    last_keyframe_.clear();
    for (const TrackObservation& o : observations) last_keyframe_[o.track] = o.pixel;
  }
  return d;
}

}  // namespace parasight::reconstruction
