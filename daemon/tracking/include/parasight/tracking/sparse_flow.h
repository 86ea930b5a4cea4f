#pragma once
// Hierarchical confidence-weighted sparse optical flow (Poelman 1995, section 3.3.1, eqs. 87-89),
// and the per-feature pyramidal Lucas-Kanade initialisation it is compared with.
//
// The flow is computed on a regular grid at every pyramid level from the coarsest down to
// `finest_level`. A grid point's window is tracked with Lucas-Kanade starting from the flow
// interpolated from the four surrounding grid points of the coarser level (eqs. 87-88), and at every
// iteration the estimate is fused with that interpolated flow by confidence (eq. 89): where the image
// has texture the level's own measurement wins, in flat regions the coarser level's flow is inherited.
// Features are then initialised by interpolating the finest flow level at their positions.
//
// Grid points are evaluated lazily and memoised: only the grid cells around the queried features
// (and, recursively, the coarser cells they depend on) are computed, so the cost follows the number
// of features, not the image size; the result is the same as evaluating the whole grid.

#include <string>
#include <vector>

#include "parasight/tracking/image_pyramid.h"
#include "parasight/tracking/lucas_kanade.h"

namespace parasight::tracking {

struct HierarchicalFlowOptions {
  int window = 21;         // grid windows, in level pixels (large: the coarse levels are small and smooth)
  int grid_spacing = 8;    // grid step, in level pixels (the same at every level)
  double k = 0.5;          // inter-level weight of eq. (89); 0 = initialise only, 1 = inherit only
  int finest_level = 4;    // the finest level with a flow grid (features refine below it)
  // Coarse levels only initialise: no brightness matching there (it costs a pass per iteration);
  // the full-resolution iterations do it.
  LucasKanadeOptions lk{.max_iterations = 10, .epsilon = 0.03, .normalise_brightness = false};

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct FlowEstimate {
  double u = 0, v = 0;     // displacement, in level-0 pixels
  double confidence = 0;
};

class HierarchicalFlow {
 public:
  HierarchicalFlow(const ImagePyramid& from, const ImagePyramid& to, const HierarchicalFlowOptions& options);

  // The flow at level-0 position (x, y), interpolated from the finest flow level (eqs. 87-88).
  FlowEstimate At(double x, double y);
  // Grid points computed so far, over all levels (for the cost accounting in benchmarks).
  int evaluated_nodes() const { return evaluated_; }

 private:
  struct Node {
    float u = 0, v = 0, confidence = 0;
    bool done = false;
  };
  struct Grid {
    int offset = 0, nx = 0, ny = 0;
    std::vector<Node> nodes;
  };
  FlowEstimate Interpolate(int level, double x, double y);  // level coordinates, level-l flow
  const Node& GridNode(int level, int i, int j);

  const ImagePyramid& from_;
  const ImagePyramid& to_;
  HierarchicalFlowOptions options_;
  int finest_ = 1;
  std::vector<Grid> grids_;
  int evaluated_ = 0;
  PatchTemplate scratch_;
};

// Per-feature pyramidal Lucas-Kanade (the usual coarse-to-fine scheme): the feature's own window is
// tracked at every level from the coarsest down to `finest_level`, each level starting from the
// coarser result. Returns the level-0 displacement estimate (zero confidence when it failed).
// `top_level` (-1 = the coarsest) and `initial` (a level-0 displacement, e.g. from the sparse flow)
// let it refine an estimate over the finer levels only.
FlowEstimate PyramidalFlow(const ImagePyramid& from, const ImagePyramid& to, double x, double y, int window,
                           int finest_level, const LucasKanadeOptions& options, int top_level = -1,
                           FlowEstimate initial = {});

}  // namespace parasight::tracking
