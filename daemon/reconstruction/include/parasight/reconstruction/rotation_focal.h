#pragma once
// The focal length of an uncalibrated camera that turns more than it moves (a hand-held webcam
// panned and tilted in place): between two views of such a camera the image motion is a rotation
// seen through K, x' ~ K R K^-1 x, and only the right focal length lets one rotation explain every
// track (Hartley's self-calibration of a rotating camera). For each candidate focal length the
// best rotation of each frame pair is fitted to the tracks' rays (weighted Kabsch, a few rounds of
// down-weighting the worst), and its reprojection misfit in pixels is the candidate's score.
//
// The estimate is trusted only when the score has a clear minimum: it must rise by
// `sharpness` times at focal/1.5 and at focal*1.5. Footage with real parallax (a turntable, a
// walk past a building) explains no rotation well, and footage that barely moves explains every
// rotation equally; both are left to the factorization's own focal search.

#include <string>

#include "parasight/reconstruction/measurement_block.h"

namespace parasight::reconstruction {

struct RotationFocalOptions {
  double min_factor = 0.25;  // the search range, times the guess
  double max_factor = 4.0;
  int candidates = 48;       // log-spaced in the range, then refined around the best
  int min_shared_tracks = 30;
  // Frame pairs scored: (0, k) for every k >= pair_gap and (k, k + pair_gap) along the window.
  int pair_gap = 3;
  double sharpness = 1.3;
  double max_misfit_px = 6.0;  // a larger misfit at the minimum: the motion is not a rotation

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct RotationFocalSummary {
  bool found = false;     // a clear minimum below max_misfit_px
  double focal_px = 0;    // the minimum (also when not found)
  double misfit_px = 0;   // RMS reprojection misfit of the pairs' rotations there
  double misfit_below = 0, misfit_above = 0;  // at focal/1.5 and focal*1.5
  int pairs = 0;
  std::string Describe() const;
};

// `pixels`: frames x tracks in pixels (MeasurementBlock); (cx, cy) the principal point; `guess` the
// focal length the range is centred on.
RotationFocalSummary EstimateFocalFromRotation(const MeasurementBlock& pixels, double cx, double cy, double guess,
                                               const RotationFocalOptions& options = {});

}  // namespace parasight::reconstruction
