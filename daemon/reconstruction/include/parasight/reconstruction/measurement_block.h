#pragma once
// A block of tracked observations: frames x points, an image position and a confidence per
// observation (0 where the point was not seen), and its conversion to the measurement matrix of
// Poelman's factorization: rows 0..F-1 are the u (x) coordinates of each frame, rows F..2F-1 the
// v (y) coordinates, one column per point, with the confidences as weights (eq. 92).

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/status.h"
#include "parasight/reconstruction/low_rank.h"

namespace parasight::reconstruction {

struct MeasurementBlock {
  Eigen::MatrixXd u;           // F x P image x (column), pixels or normalized
  Eigen::MatrixXd v;           // F x P image y (row)
  Eigen::MatrixXd confidence;  // F x P, >= 0; 0 = not seen

  int frames() const { return static_cast<int>(u.rows()); }
  int points() const { return static_cast<int>(u.cols()); }
  double FillFraction() const;
  Status Validate() const;

  // Paraperspective needs standard camera parameters (2.3.9): principal point at the origin,
  // unit focal length and aspect ratio, no distortion. Returns the block in those coordinates; an
  // error for invalid intrinsics. An observation the lens model cannot invert (beyond its valid
  // radius) is dropped (confidence 0) and counted in *outside_lens.
  Expected<MeasurementBlock> Normalized(const Intrinsics& intrinsics, int* outside_lens = nullptr) const;

  // The weighted affine problem W ~ M S + T 1^T (rank 3 plus translation) in Poelman's layout.
  LowRankProblem ToAffineProblem() const;
};

}  // namespace parasight::reconstruction
