#include "parasight/reconstruction/measurement_block.h"

#include <cmath>

namespace parasight::reconstruction {

double MeasurementBlock::FillFraction() const {
  const double total = static_cast<double>(confidence.size());
  return total > 0 ? static_cast<double>((confidence.array() > 0.0).count()) / total : 0.0;
}

Status MeasurementBlock::Validate() const {
  if (u.rows() != v.rows() || u.cols() != v.cols() || u.rows() != confidence.rows() ||
      u.cols() != confidence.cols()) {
    return InvalidArgument("measurement block: u, v and confidence differ in size");
  }
  for (int f = 0; f < frames(); ++f) {
    for (int p = 0; p < points(); ++p) {
      const double c = confidence(f, p);
      if (!(c >= 0.0) || !std::isfinite(c)) return InvalidArgument("measurement block: confidences must be >= 0");
      if (c > 0.0 && (!std::isfinite(u(f, p)) || !std::isfinite(v(f, p)))) {
        return InvalidArgument("measurement block: an observation with confidence > 0 is not finite");
      }
    }
  }
  return Status::Ok();
}

Expected<MeasurementBlock> MeasurementBlock::Normalized(const Intrinsics& intrinsics, int* outside_lens) const {
  std::string why;
  if (!intrinsics.IsValid(&why)) return InvalidArgument("intrinsics: " + why);
  if (outside_lens) *outside_lens = 0;
  MeasurementBlock out = *this;
  for (int f = 0; f < frames(); ++f) {
    for (int p = 0; p < points(); ++p) {
      if (!(confidence(f, p) > 0.0)) continue;
      const std::optional<Eigen::Vector3d> ray = intrinsics.Unproject({u(f, p), v(f, p)});
      if (!ray) {
        out.confidence(f, p) = 0.0;
        out.u(f, p) = out.v(f, p) = 0.0;
        if (outside_lens) ++*outside_lens;
        continue;
      }
      out.u(f, p) = ray->x();
      out.v(f, p) = ray->y();
    }
  }
  return out;
}

LowRankProblem MeasurementBlock::ToAffineProblem() const {
  const int f = frames(), p = points();
  LowRankProblem problem;
  problem.rank = 3;
  problem.affine = true;
  problem.values.resize(2 * f, p);
  problem.weights.resize(2 * f, p);
  problem.values.topRows(f) = u;
  problem.values.bottomRows(f) = v;
  problem.weights.topRows(f) = confidence;
  problem.weights.bottomRows(f) = confidence;
  for (int i = 0; i < 2 * f; ++i) {
    for (int j = 0; j < p; ++j) {
      if (!(problem.weights(i, j) > 0.0)) problem.values(i, j) = 0.0;
    }
  }
  return problem;
}

}  // namespace parasight::reconstruction
