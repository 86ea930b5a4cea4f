#pragma once
// Long sequences from tracks (thesis 5.1.2): overlapping windows of frames, each factorized on its
// own (FactorizeBlock: weighted paraperspective factorization), checked, pasted onto the map by the
// robust similarity that makes shared points and camera centres coincide, then refined with Ceres
// (intrinsics fixed first, the focal length released once shape and motion have converged).

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "parasight/reconstruction/factorizer.h"
#include "parasight/reconstruction/rotation_focal.h"
#include "parasight/reconstruction/measurement_block.h"
#include "parasight/reconstruction/projective.h"
#include "parasight/reconstruction/refiner.h"
#include "parasight/reconstruction/track_merging.h"

namespace parasight::reconstruction {

enum class BlockModel { kParaperspective, kProjective, kAuto };
const char* BlockModelName(BlockModel model);

struct WindowedOptions {
  // After the refinement over everything: rounds of joining the tracks of one point across a loop
  // (track_merging.h), each followed by the refinement again; 0 = none. Read by
  // ReconstructWindows (a whole track matrix, `parasight reconstruct --tracks`); the streaming
  // Mapper joins revisits by loop closure and re-observation instead (mapper.h, the pipeline).
  int merge_rounds = 2;
  int merge_refinement_iterations = 10;  // per solve of the refinement after a round (it starts converged)
  // Whether the refinements after the rounds release the intrinsics again. They were released in
  // the refinement before; releasing them again lets the focal length and the depth trade along
  // their shallow valley on a long lens, which costs accuracy and time.
  bool merge_refines_intrinsics = false;
  TrackMergingOptions merging;
  int window = 8;               // frames per block
  int overlap = 4;              // frames shared by neighbouring blocks
  int min_views_in_window = 3;  // a point joins a block when seen this often in it
  int min_points_in_window = 20;
  int block_refinement_iterations = 10;  // Ceres iterations per block before its quality check
  // The depth-reversal test (2.3.8) decides between a block's two mirror solutions by their
  // perspective error, which differs at second order: when the rejected one is within this factor
  // of the chosen one, both are refined and the lower reprojection error wins. Only for the block
  // that starts the map: a later block mirrored in depth disagrees with the map and is not pasted,
  // but a mirrored first block would be the map (a short first block with a few degrees of turn
  // can be that close: 0.02058 against 0.02043 on the synthetic object). 0 turns it off.
  double mirror_ambiguity_ratio = 1.1;
  double max_block_rms_px = 6.0;  // reprojection RMS of a refined block above which it is not pasted (at the start focal)
  // Each block is refined by bundle adjustment right after its decomposition, which therefore
  // need not converge to VarPro's default 1e-12 (kept there for comparing with published optima):
  // 1e-6 here. The same maps to the last digit on the dinosaur's tracks (factorization 0.19 ->
  // 0.15 s); on synthetic:terrain the live windows had taken 100-220 iterations for their last 1 %
  // of cost, and the replay ran 26 -> 36 fps.
  FactorizerOptions factorizer = [] {
    FactorizerOptions f;
    f.varpro.function_tolerance = 1e-6;
    return f;
  }();
  // Which factorization a block gets. kParaperspective: Poelman 2.3 only. kProjective: the
  // projective factorization (4.1) started from the paraperspective block, that block itself when
  // the projective normalization refuses. kAuto: the paraperspective block, and the projective one
  // too when the paraperspective block's foreshortening (mean |k_f . s_p| / z_f over its
  // observations) is at least projective_foreshortening; both are refined and the lower
  // reprojection RMS wins.
  BlockModel block_model = BlockModel::kParaperspective;
  double projective_foreshortening = 0.05;
  ProjectiveOptions projective;
  RefinerOptions refiner;       // the final refinement
  bool refine_focal = true;     // release the focal length in the final refinement
  // Release the lens's distortion coefficients too (off: a calibration's lens is trusted as given).
  bool refine_distortion = false;
  int min_views_to_triangulate = 2;
  // When the focal length is only a guess (a webcam without calibration): factorize and refine the
  // first window at the guess times each of `focal_search_factors` and start from the focal length
  // whose refined block reprojects best; the refinements then take it the rest of the way. The
  // streaming mapper first asks the first window's tracks for the focal length of a rotating camera
  // (rotation_focal.h) and uses it when they give a clear one.
  bool search_focal = false;
  std::vector<double> focal_search_factors = {0.5, 0.71, 1.0, 1.41, 2.0, 2.83, 4.0, 5.66, 8.0};
  RotationFocalOptions rotation_focal;

  // False (and `error` says which, when given) for settings the windows cannot be solved with.
  bool IsValid(std::string* error = nullptr) const;
};

struct BlockReport {
  int first_frame = 0, last_frame = 0, points = 0;
  bool accepted = false;
  double rms_px = 0;
  double factorize_seconds = 0;
  // The depth-reversal test was ambiguous (mirror_ambiguity_ratio) and the other mirror solution
  // was factorized and refined too (the lower reprojection error kept).
  bool refined_both_mirrors = false;
  // Accepted, but its frames were posed by resection against the map because its factorization
  // failed its check (message: why).
  bool extended_from_map = false;
  std::string block_model = "paraperspective";  // the factorization the block's cameras came from
  double foreshortening = 0;                    // of its paraperspective block (see block_model)
  std::string message;
  // One line, outcome first: "pasted", "extended from the map (why its factorization was not
  // used)", "refused: why".
  std::string Outcome() const {
    if (extended_from_map) return "extended from the map (" + message + ")";
    const std::string model = block_model == "paraperspective" ? "" : " [" + block_model + " block]";
    if (accepted) return (message.empty() ? "pasted" : "pasted (" + message + ")") + model;
    return "refused: " + (message.empty() ? std::string("no reason given") : message);
  }
};

struct WindowedSummary {
  std::vector<BlockReport> blocks;
  double start_focal = 0;  // after the search, if any
  int frames_posed = 0;
  int points = 0;
  RefinerSummary refinement;
  double factorize_seconds = 0, paste_seconds = 0, refine_seconds = 0, total_seconds = 0;
  int tracks_merged = 0;  // merge_rounds: tracks joined to another (their point is the other's)
};

struct Reconstruction {
  std::vector<std::optional<Pose>> cam_from_world;   // per frame
  std::vector<std::optional<Eigen::Vector3d>> points;  // per track (column of the block)
  Intrinsics intrinsics;
  std::vector<BundleObservation> observations;     // as refined (dropped ones flagged)
};

// `pixels`: frames x tracks in pixels with confidences (0 = not seen). kNumerical when not even one
// block could be factorized.
Expected<Reconstruction> ReconstructWindows(const MeasurementBlock& pixels, const Intrinsics& initial,
                                            const WindowedOptions& options, WindowedSummary* summary);

}  // namespace parasight::reconstruction
