#pragma once
// Keyframed paths of a virtual camera (Kyung, Kim & Hong 1996, section 7): between two keyframes
// the camera is driven through the lens so that chosen control points move along straight lines in
// its image, from where the first keyframe shows them to where the second does.
//   - 7.1: a forward control (from the first keyframe's camera, the control points' goals stepped
//     linearly toward their positions in the second) and a backward control (from the second toward
//     the first) are blended, (1 - B) forward + B backward with B(t) = 3t^2 - 2t^3 (focal length and
//     translation linearly, rotation by slerp), so the path passes through both keyframes exactly;
//   - 7.2: the blended frames are then corrected toward the correction curves (the straight lines)
//     with an acceleration penalty, alternating odd and even frames. Departure: each frame's data
//     term takes one through-the-lens Newton step (view_control.h) instead of the paper's gradient
//     step, whose size would have to be tuned per scene; the penalty pulls each frame toward the
//     mean of its neighbours (the paper's nabla C). Keyframes are never moved.
// Without control points the keyframes are interpolated by the same blend alone.

#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"

namespace parasight::reconstruction {

struct PathCamera {
  Pose cam_from_world;
  double focal_px = 0;  // fx (fy keeps the virtual camera's ratio); 0: the virtual camera's own
};

struct PathKeyframe {
  int frame = 0;  // increasing; the path has a camera for every frame from the first to the last
  PathCamera camera;
};

struct CameraPathOptions {
  std::vector<Eigen::Vector3d> control_points;  // world; each must be in front of every keyframe
  int newton_iterations = 10;     // per frame of the forward and backward controls
  int correction_rounds = 10;     // 0: blend only
  double acceleration_weight = 0.2;  // k_c: how strongly a frame is pulled toward its neighbours' mean

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct CameraPathSummary {
  std::vector<PathCamera> frames;  // frames[i] is frame keyframes.front().frame + i
  // Largest distance of a control point's image from its correction curve (the straight line
  // between its keyframe positions), before and after the correction.
  double max_trace_error_blended_px = 0;
  double max_trace_error_px = 0;
};

// kInvalidArgument for fewer than two keyframes, frames not increasing, invalid options, or a control
// point behind a keyframe's camera.
Expected<CameraPathSummary> BuildCameraPath(const Intrinsics& virtual_camera, const std::vector<PathKeyframe>& keyframes,
                                            const CameraPathOptions& options = {});

}  // namespace parasight::reconstruction
