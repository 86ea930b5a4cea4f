#pragma once
// The streaming form of the windowed reconstruction (thesis 5.1.2, DESIGN.md "recon thread"):
// tracked frames arrive one by one; every (window - overlap) frames the newest window is factorized
// on its own, checked, pasted onto the map by the robust similarity over shared points and camera
// centres, the points no block covered are triangulated, and the recent blocks are refined with
// Ceres while older cameras stay fixed. Each solved block yields an immutable MapSnapshot (swapped
// in by the caller, so the live pose reads a consistent map while the next block is solved) and a
// MapUpdate naming what changed. Finish() solves the tail and refines everything, the focal length
// released (4.4.1.6).
//
// Ids: cameras by the frame id given to AddFrame, points by track (feature) id, both stable.

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>

#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"
#include "parasight/reconstruction/resection.h"
#include "parasight/reconstruction/windowed.h"

namespace parasight::reconstruction {

struct TrackObservation {
  std::uint64_t track = 0;
  Eigen::Vector2d pixel = Eigen::Vector2d::Zero();  // distorted pixels, as tracked
  double confidence = 1.0;
};

struct MapperFrame {
  std::uint64_t frame_id = 0;
  std::int64_t time_ns = 0;
  std::vector<TrackObservation> observations;
};

struct MapPointEstimate {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  int observations = 0;  // in the frames the map holds
  double rms_px = 0;     // reprojection RMS over them at the last refinement that moved it
};

struct MapCameraEstimate {
  std::int64_t time_ns = 0;
  Pose cam_from_world;
};

struct MapSnapshot {
  std::uint64_t version = 0;  // 0: empty
  Intrinsics intrinsics;
  std::map<std::uint64_t, MapCameraEstimate> cameras;          // by frame id
  std::unordered_map<std::uint64_t, MapPointEstimate> points;  // by track id
  int blocks_accepted = 0;
  double rms_px = 0;  // over the observations of the last refinement
  bool empty() const { return cameras.empty(); }
};

struct MapperOptions {
  WindowedOptions windows;      // window, overlap, per-block factorization and check
  int local_blocks = 3;         // the newest blocks refined together after each paste
  int local_iterations = 15;
  // The frames before the local blocks whose cameras anchor the local refinement (held fixed).
  int anchor_frames = 8;
  // Release the focal length in one refinement of the whole map after this many accepted blocks
  // (a webcam's focal length is usually a guess); 0 = only in Finish().
  int release_focal_after_blocks = 4;
  int final_iterations = 50;
  // Points are triangulated once seen in this many posed frames.
  int min_views_to_triangulate = 3;
};

struct MapUpdate {
  BlockReport block;
  std::vector<std::uint64_t> points_added, points_updated, points_removed;
  std::vector<std::uint64_t> cameras_added, cameras_updated;
  bool intrinsics_changed = false;
  double seconds = 0;
};

class Mapper {
 public:
  Mapper(const Intrinsics& initial, MapperOptions options);

  // Frames must arrive in increasing frame-id order; observations may be empty.
  Status AddFrame(MapperFrame frame);
  // Whether enough new frames have arrived for the next window.
  bool HasBlockReady() const;
  // Solves the next window (kFailedPrecondition when none is ready). A rejected block is not an
  // error: the update's block says why and the map is unchanged.
  Expected<MapUpdate> SolveNextBlock();
  // Solves the frames after the last window and refines the whole map with the focal length
  // released. kNumerical when no block was ever accepted.
  Expected<MapUpdate> Finish();

  std::shared_ptr<const MapSnapshot> snapshot() const { return snapshot_; }
  std::size_t frames() const { return frames_.size(); }
  std::size_t pending_frames() const { return frames_.size() - std::min(frames_.size(), next_first_); }

 private:
  struct PointState {
    Eigen::Vector3d position;
    int observations = 0;
    double rms_px = 0;
  };
  Expected<MapUpdate> SolveWindow(std::size_t first, std::size_t last);
  void TriangulateNewPoints(std::size_t first, std::size_t last, MapUpdate* update);
  // Bundle adjustment of cameras in frames [free_first, frames) and their points; cameras in the
  // `anchor_frames` before held fixed. `whole` = every camera and point, the focal length released.
  Status RefineRange(std::size_t free_first, bool whole, int iterations, MapUpdate* update);
  void Publish(double rms_px);

  Intrinsics intrinsics_;
  MapperOptions options_;
  std::vector<MapperFrame> frames_;
  std::map<std::size_t, Pose> cameras_;  // by frame index
  std::unordered_map<std::uint64_t, PointState> points_;
  std::size_t next_first_ = 0;      // first frame index of the next window
  std::size_t solved_until_ = 0;    // frames [0, solved_until_) have been in a window
  std::vector<std::size_t> accepted_firsts_;
  bool focal_released_ = false;
  std::uint64_t version_ = 0;
  std::shared_ptr<const MapSnapshot> snapshot_;
};

// The live pose (DESIGN.md "pose (same thread)"): resection of the frame's tracked features that
// have map points, started from `start`. kFailedPrecondition for an empty map.
Expected<ResectionSummary> LocalizeFrame(const MapSnapshot& map, const std::vector<TrackObservation>& observations,
                                         const Pose& start, const ResectionOptions& options = {});

}  // namespace parasight::reconstruction
