#pragma once
// The rotation between two views of a camera that turned about its optical centre, from the rays
// of the tracks both views see. It poses a frame the map cannot resect (a fast whip leaves too few
// tracked map points) from the frame before it: on hand-held footage such frames turn far more than
// they translate, and the map's next points then come from these poses.

#include <string>
#include <vector>

#include <Eigen/Core>

namespace parasight::reconstruction {

struct RotationOnlyOptions {
  int min_inliers = 12;           // fewer shared tracks agreeing with one rotation: not found
  double inlier_px = 2.0;         // a ray agrees when the rotation maps it within this many pixels
  double min_inlier_share = 0.6;  // ... and at least this share of the shared tracks agree
  int rounds = 6;                 // reweighting rounds (errors clipped at 2.5 medians)

  // False (and `error` says what is allowed, when given) for settings no fit can run with.
  bool IsValid(std::string* error = nullptr) const {
    const bool valid = min_inliers >= 2 && inlier_px > 0 && min_inlier_share >= 0 && min_inlier_share <= 1 && rounds >= 1;
    if (!valid && error) *error = "min_inliers >= 2, inlier_px > 0, min_inlier_share in [0, 1], rounds >= 1";
    return valid;
  }
};

struct RotationOnlySummary {
  bool found = false;
  Eigen::Matrix3d second_from_first = Eigen::Matrix3d::Identity();  // rays: second = R * first
  int shared = 0;
  int inliers = 0;
  double rms_px = 0;  // over the inliers
};

// The weighted least-squares rotation R taking unit rays p onto q (q = R p; Kabsch).
Eigen::Matrix3d RotationTakingRays(const std::vector<Eigen::Vector3d>& p, const std::vector<Eigen::Vector3d>& q,
                                   const std::vector<double>& weight);

// The reweighted fit under both EstimateRotationOnly and the rotation-based focal length search
// (rotation_focal.h): `rounds` weighted Kabsch fits, each followed by the rays' errors in pixels
// at `focal_px` and new weights, clip / error for a ray past clip = max(min_clip_px, 2.5 medians)
// (a slipped track or a moving object counts as a clipped error, and no more).
struct TurnFit {
  Eigen::Matrix3d second_from_first = Eigen::Matrix3d::Identity();
  std::vector<double> error_px;  // per ray, at the last fit (1e6 for a ray turned behind the camera)
  double clip_px = 0;            // the last round's clip
};
TurnFit FitTurnRobustly(const std::vector<Eigen::Vector3d>& first, const std::vector<Eigen::Vector3d>& second, double focal_px,
                        int rounds, double min_clip_px);

// `first` and `second`: the same tracks' rays (any length, z > 0) in the two views; `focal_px`
// turns ray errors into pixels.
RotationOnlySummary EstimateRotationOnly(const std::vector<Eigen::Vector3d>& first, const std::vector<Eigen::Vector3d>& second,
                                         double focal_px, const RotationOnlyOptions& options = {});

}  // namespace parasight::reconstruction
