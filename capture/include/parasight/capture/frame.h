#pragma once
// The unit every source delivers: an 8-bit grey image for tracking plus what is known about it.

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "parasight/common/ids.h"
#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/time.h"

namespace parasight::capture {

enum class PixelFormat { kUnknown, kGrey, kYuyv, kNv12, kMjpeg, kBgr24, kRgb24 };
const char* PixelFormatName(PixelFormat format);

struct FrameFlags {
  // Frames the device produced but we never received, counted from gaps in its sequence numbers.
  std::uint32_t dropped_before = 0;
  // The payload could not be fully decoded (the grey image is still valid when set together with
  // `repeated`, which means the previous good image was delivered again).
  bool corrupt = false;
  bool repeated = false;
  // First frame after the source was (re)opened, e.g. after an unplug and replug.
  bool new_segment = false;
};

// A frame the source read but could not decode and skipped (a truncated PNG, a corrupt video
// frame). It keeps its frame id: the next delivered frame's id leaves the gap.
struct SkippedFrame {
  std::uint64_t id = 0;
  std::string why;  // names the file
};

// Exact scene geometry for the synthetic camera: lets any consumer lift a pixel to its 3D point.
class SceneGeometry {
 public:
  virtual ~SceneGeometry() = default;
  // Distance along the unit `direction` from `origin` (world coordinates) to the first surface,
  // or empty when the ray escapes the scene. Thread-safe (const, no shared mutable state).
  virtual std::optional<double> Intersect(const Eigen::Vector3d& origin,
                                          const Eigen::Vector3d& direction) const = 0;
};

// What the synthetic camera knows about a frame it rendered.
struct GroundTruth {
  Pose cam_from_world;
  Intrinsics intrinsics;
  // Depth along the optical axis (camera z) at every pixel centre, CV_32F; NaN where the ray
  // escapes the scene.
  cv::Mat depth;
  std::shared_ptr<const SceneGeometry> scene;

  // The world point seen at `pixel` (any sub-pixel position), by an exact ray query.
  std::optional<Eigen::Vector3d> LiftByRay(const Eigen::Vector2d& pixel) const;
  // The world point seen at the centre of pixel (column, row), from the depth map.
  std::optional<Eigen::Vector3d> LiftByDepth(int column, int row) const;
  // Pixel of a world point; empty when it is behind the camera.
  std::optional<Eigen::Vector2d> Project(const Eigen::Vector3d& point_in_world) const;
};

struct Frame {
  FrameId id;                    // 0, 1, 2, ... in delivery order within a session
  std::uint64_t sequence = 0;    // the device's own sequence number
  DeviceTime device_time;        // device clock (or recorded time, or index / fps)
  SteadyTime received;           // when this process got it
  PixelFormat format = PixelFormat::kUnknown;  // as captured, before conversion to grey
  int width = 0;
  int height = 0;
  cv::Mat grey;                  // CV_8UC1, always present
  cv::Mat colour;                // CV_8UC3 BGR, only when the source was asked for colour
  FrameFlags flags;
  std::vector<SkippedFrame> skipped_before;  // frames skipped since the previous delivered one
  // The bytes exactly as the device delivered them (MJPEG as captured, packed YUYV, ...), kept by
  // camera and recording sources so a recording replays bit-identical; empty for rendered frames.
  // `payload_stride` is bytes per row of the first plane for raw formats (0 = packed).
  std::shared_ptr<const std::vector<std::uint8_t>> payload;
  std::uint32_t payload_stride = 0;
  std::shared_ptr<const GroundTruth> ground_truth;  // synthetic sources only
};

}  // namespace parasight::capture
