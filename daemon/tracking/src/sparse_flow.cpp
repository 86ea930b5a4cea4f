#include "parasight/tracking/sparse_flow.h"

#include <algorithm>
#include <cmath>

namespace parasight::tracking {

HierarchicalFlow::HierarchicalFlow(const ImagePyramid& from, const ImagePyramid& to,
                                   const HierarchicalFlowOptions& options)
    : from_(from), to_(to), options_(options) {
  const int levels = std::min(from.levels(), to.levels());
  finest_ = std::clamp(options.finest_level, 0, levels - 1);
  grids_.resize(static_cast<std::size_t>(levels));
  const int margin = options.window / 2 + 2;
  for (int l = finest_; l < levels; ++l) {
    Grid& grid = grids_[static_cast<std::size_t>(l)];
    const cv::Mat& image = from.level(l);
    grid.offset = margin;
    grid.nx = std::max(1, (image.cols - 2 * margin) / options.grid_spacing + 1);
    grid.ny = std::max(1, (image.rows - 2 * margin) / options.grid_spacing + 1);
    grid.nodes.assign(static_cast<std::size_t>(grid.nx) * grid.ny, Node{});
  }
}

const HierarchicalFlow::Node& HierarchicalFlow::GridNode(int level, int i, int j) {
  Grid& grid = grids_[static_cast<std::size_t>(level)];
  Node& node = grid.nodes[static_cast<std::size_t>(j) * grid.nx + i];
  if (node.done) return node;
  ++evaluated_;
  const double px = grid.offset + i * options_.grid_spacing;
  const double py = grid.offset + j * options_.grid_spacing;
  const bool coarsest = level + 1 >= static_cast<int>(grids_.size());
  FlowPrior prior;
  prior.k = options_.k;
  double start_x = px;
  double start_y = py;
  if (!coarsest) {
    const FlowEstimate coarse = Interpolate(level + 1, px / 2, py / 2);
    start_x = px + 2 * coarse.u;
    start_y = py + 2 * coarse.v;
    prior.x = start_x;
    prior.y = start_y;
    prior.confidence = coarse.confidence;
  }
  node.u = static_cast<float>(start_x - px);
  node.v = static_cast<float>(start_y - py);
  node.confidence = static_cast<float>(options_.k * prior.confidence);
  if (scratch_.Extract(from_.level(level), px, py, options_.window)) {
    const LucasKanadeResult r = TrackPatch(scratch_, to_.level(level), start_x, start_y, options_.lk,
                                           coarsest ? nullptr : &prior);
    if (r.ok) {
      node.u = static_cast<float>(r.x - px);
      node.v = static_cast<float>(r.y - py);
      node.confidence = static_cast<float>(r.confidence);
    }
  }
  node.done = true;
  return node;
}

FlowEstimate HierarchicalFlow::Interpolate(int level, double x, double y) {
  const Grid& grid = grids_[static_cast<std::size_t>(level)];
  const double s = options_.grid_spacing;
  const double gx = std::clamp((x - grid.offset) / s, 0.0, static_cast<double>(grid.nx - 1));
  const double gy = std::clamp((y - grid.offset) / s, 0.0, static_cast<double>(grid.ny - 1));
  const int i = std::min(static_cast<int>(gx), std::max(grid.nx - 2, 0));
  const int j = std::min(static_cast<int>(gy), std::max(grid.ny - 2, 0));
  const int i1 = std::min(i + 1, grid.nx - 1);
  const int j1 = std::min(j + 1, grid.ny - 1);
  const double a = std::clamp(gx - i, 0.0, 1.0);
  const double b = std::clamp(gy - j, 0.0, 1.0);
  const Node* corners[4] = {&GridNode(level, i, j), &GridNode(level, i, j1), &GridNode(level, i1, j),
                            &GridNode(level, i1, j1)};
  // eq. (87): interpolation weights scale the confidences; eq. (88): fuse by confidence.
  const double weights[4] = {(1 - a) * (1 - b), (1 - a) * b, a * (1 - b), a * b};
  FlowEstimate out;
  double plain_u = 0, plain_v = 0;
  for (int c = 0; c < 4; ++c) {
    const double gamma = weights[c] * corners[c]->confidence;
    out.confidence += gamma;
    out.u += gamma * corners[c]->u;
    out.v += gamma * corners[c]->v;
    plain_u += weights[c] * corners[c]->u;
    plain_v += weights[c] * corners[c]->v;
  }
  if (out.confidence > 0) {
    out.u /= out.confidence;
    out.v /= out.confidence;
  } else {  // no confidence anywhere around: the plain bilinear flow
    out.u = plain_u;
    out.v = plain_v;
  }
  return out;
}

FlowEstimate HierarchicalFlow::At(double x, double y) {
  const double scale = std::ldexp(1.0, finest_);
  FlowEstimate flow = Interpolate(finest_, x / scale, y / scale);
  flow.u *= scale;
  flow.v *= scale;
  return flow;
}

FlowEstimate PyramidalFlow(const ImagePyramid& from, const ImagePyramid& to, double x, double y, int window,
                           int finest_level, const LucasKanadeOptions& options, int top_level, FlowEstimate initial) {
  const int levels = std::min(from.levels(), to.levels());
  const int finest = std::clamp(finest_level, 0, levels - 1);
  const int top = top_level < 0 ? levels - 1 : std::clamp(top_level, finest, levels - 1);
  thread_local PatchTemplate patch;
  const double top_scale = std::ldexp(1.0, top);
  double u = initial.u / top_scale, v = initial.v / top_scale;  // in the current level's pixels
  double confidence = initial.confidence;
  for (int l = top; l >= finest; --l) {
    const double scale = std::ldexp(1.0, l);
    const double lx = x / scale;
    const double ly = y / scale;
    if (patch.Extract(from.level(l), lx, ly, window)) {
      const LucasKanadeResult r = TrackPatch(patch, to.level(l), lx + u, ly + v, options);
      if (r.ok) {
        u = r.x - lx;
        v = r.y - ly;
        confidence = r.confidence;
      }
    }
    if (l > finest) {
      u *= 2;
      v *= 2;
    }
  }
  const double scale = std::ldexp(1.0, finest);
  return {u * scale, v * scale, confidence};
}

bool HierarchicalFlowOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "sparse flow: " + why;
    return false;
  };
  if (window < 3 || window % 2 == 0) return fail("window must be odd and at least 3, not " + std::to_string(window));
  if (grid_spacing < 1) return fail("grid_spacing must be at least 1, not " + std::to_string(grid_spacing));
  if (!(k >= 0 && k <= 1)) return fail("k must be in [0, 1], not " + std::to_string(k));
  if (finest_level < 0) return fail("finest_level must be >= 0, not " + std::to_string(finest_level));
  std::string why;
  if (!lk.IsValid(&why)) return fail(why);
  return true;
}

}  // namespace parasight::tracking
