#pragma once
// Feature selection (Poelman 1995, section 3.2; Tomasi and Kanade): square windows ranked by the
// smaller eigenvalue of G = sum grad I grad I^T; among overlapping candidates only the best; the
// neighbourhoods of live features blocked out; flat regions rejected by a threshold relative to the
// best window in the image.

#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

namespace parasight::tracking {

struct FeatureDetectorOptions {
  int window = 13;            // side of the square window G is summed over (odd)
  int score_window = 0;       // window for ranking candidates (0 = `window`)
  // Candidates closer than this compete; only the best survives. The thesis keeps windows from
  // overlapping at all (distance = window); 10 px lets 13 px windows overlap a little, which on the
  // dinosaur gives longer tracks at a lower epipolar error (docs/tracking.md).
  double min_distance = 10;
  // An image narrower than this many pixels has min_distance scaled down in proportion (360 px
  // wide: 5.6 px), so that a small image holds as many features as a large one of the same scene
  // (the dinosaur at half size held a quarter as many with 10 px). 0: never scaled.
  int min_distance_full_width = 640;
  double MinDistanceFor(int image_width) const {
    if (min_distance_full_width <= 0 || image_width >= min_distance_full_width) return min_distance;
    return min_distance * static_cast<double>(image_width) / min_distance_full_width;
  }
  double relative_threshold = 0.01;  // lambda_min must reach this fraction of the image's best
  // ... and the window's gradient along its weakest direction must reach this RMS, in grey levels
  // per pixel, whatever the rest of the image holds: a covered lens or a dark room is only sensor
  // noise (0.5 grey levels of it is 0.2 here), and features there are tracked noise.
  double min_gradient = 1.0;
  // Even spread: the image is cut into grid x grid cells and, in a first pass, no cell takes more
  // than cell_share times its even share of the features (live plus new); the best of the rest
  // fill what is left. Without it one strongly textured region takes most slots and its features
  // leave the view together (the synthetic object's busy background wall, docs/tracking.md).
  // 0 turns it off.
  int grid = 4;
  double cell_share = 1.5;
  // Expected time in view: when the image motion of live features is known (FeatureMotion), a
  // candidate's score is scaled by min(1, T / lifetime_horizon) (or by the expected stay, see
  // loss_hazard), T the frames until the local motion (the 4 nearest live features',
  // inverse-distance weighted, on 16 px cells) carries it out of the image at its present rate.
  // A feature born where the view is leaving dies within a few frames and its replacement starts
  // another short track (on the synthetic terrain the image's lower third leaves the view first).
  // 0 turns it off (and the edge margin below with it).
  double lifetime_horizon = 400;
  // Losses other than by leaving the image, per feature per frame (occlusion, appearance
  // changes): with such a hazard h a feature that would leave the image after T frames is
  // expected to stay (1 - exp(-h T)) / h frames, and that, relative to its value at the horizon,
  // is the weight. 0: the weight is T / lifetime_horizon. The tracker sets it from its own losses.
  double loss_hazard = 0;
  // Before any motion is known (the first frame, after a reset) a candidate's score is scaled by
  // min(1, d / edge_margin_without_motion), d its distance to the nearest image edge: whichever
  // way the camera moves, features near an edge leave first. 0 turns it off.
  double edge_margin_without_motion = 100;
  int border = 2;             // pixels kept free at the image edges (windows may cross the border:
                              // features entering the view are caught early, as they live longest)

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct DetectedFeature {
  double x = 0, y = 0;
  double score = 0;  // lambda_min in cv::cornerMinEigenVal's normalisation (only compared)
};

// A live feature's position and its image motion per frame.
struct FeatureMotion {
  Eigen::Vector2d position;
  Eigen::Vector2d velocity;
};

// Up to `max_count` new features in `grey` (CV_8UC1), none within `min_distance` of another or of
// any position in `occupied`: best first within each cell's share (options.grid), then the best
// of the rest.
std::vector<DetectedFeature> DetectFeatures(const cv::Mat& grey, const std::vector<Eigen::Vector2d>& occupied,
                                            int max_count, const FeatureDetectorOptions& options,
                                            const std::vector<FeatureMotion>& motion = {});

}  // namespace parasight::tracking
