#pragma once
// Textured triangle scenes for the synthetic camera: `room`, `object`, `terrain`, and `board` (a
// calibration chessboard lying on a desk, for `parasight calibrate`).
//
// World coordinates are metres with z up. Every triangle carries an affine map from a world point
// on its plane to texel coordinates, so texturing is exact under perspective (the renderer
// interpolates it projectively) and the same scene answers exact ray queries.

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "parasight/capture/frame.h"

namespace parasight::capture::synthetic {

// An 8-bit grey texture with its mip chain; the side is a power of two and coordinates wrap.
class Texture {
 public:
  // `level0` must be CV_8UC1, square, with a power-of-two side of at least 4.
  explicit Texture(const cv::Mat& level0);
  int size() const { return levels_.front().cols; }
  int level_count() const { return static_cast<int>(levels_.size()); }
  const cv::Mat& level(int i) const { return levels_[static_cast<std::size_t>(i)]; }

 private:
  std::vector<cv::Mat> levels_;
};

struct Triangle {
  std::array<int, 3> vertices{};  // indices into Mesh::vertices
  int texture = 0;                // index into Scene::textures
  // Level-0 texel coordinates of a world point X on this triangle's plane: uv = A * [X; 1].
  Eigen::Matrix<double, 2, 4> uv_from_world = Eigen::Matrix<double, 2, 4>::Zero();
  float shade = 1.0F;             // Lambertian brightness factor, fixed per face
};

struct Mesh {
  std::vector<Eigen::Vector3d> vertices;
  std::vector<Triangle> triangles;
};

enum class SceneKind { kRoom, kObject, kTerrain, kBoard, kMarker, kCharuco };
std::optional<SceneKind> ParseSceneKind(std::string_view name);
const char* SceneKindName(SceneKind kind);

// The `board` scene's chessboard: OpenCV's classic 9 x 6 inner corners of 25 mm squares (10 x 7
// squares inside a white margin one square wide), lying on the desk plane z = 0, centred on the
// origin, its x axis along the world's x.
struct BoardPattern {
  int corners_across = 9;
  int corners_down = 6;
  double square_metres = 0.025;
  // World position of inner corner (column, row), row-major from the corner at -x, +y.
  Eigen::Vector3d Corner(int column, int row) const {
    return {(column - 0.5 * (corners_across - 1)) * square_metres, (0.5 * (corners_down - 1) - row) * square_metres, 0.0};
  }
};
inline constexpr BoardPattern kBoardPattern{};

// The `marker` scene's ArUco marker (OpenCV's DICT_4X4_50, id 7, 100 mm including its black
// border, in a white margin a sixth of that wide) lying on the desk plane z = 0, centred on the
// origin, its top edge towards +y; drawn only where the build has OpenCV's aruco module.
struct MarkerPattern {
  const char* dictionary = "4x4_50";
  int id = 7;
  double side_metres = 0.1;
  // World position of corner k, clockwise from the top-left as printed (as cv::aruco returns them).
  Eigen::Vector3d Corner(int k) const {
    const double h = 0.5 * side_metres;
    const double x[4] = {-h, h, h, -h}, y[4] = {h, h, -h, -h};
    return {x[k], y[k], 0.0};
  }
};
inline constexpr MarkerPattern kMarkerPattern{};

// The `charuco` scene's board: the board scene's 10 x 7 squares of 25 mm (9 x 6 inner corners) with
// an ArUco marker of 18 mm (DICT_4X4_50) in each white square, as OpenCV's CharucoBoard draws it, in
// the same white margin on the same desk; drawn only where the build has OpenCV's aruco module.
struct CharucoPattern {
  int squares_across = 10;
  int squares_down = 7;
  double square_metres = 0.025;
  double marker_metres = 0.018;
  const char* dictionary = "4x4_50";
};
inline constexpr CharucoPattern kCharucoPattern{};

class Scene final : public SceneGeometry {
 public:
  Scene(SceneKind kind, Mesh mesh, std::vector<Texture> textures, float background,
        double characteristic_size);

  SceneKind kind() const { return kind_; }
  const Mesh& mesh() const { return mesh_; }
  const std::vector<Texture>& textures() const { return textures_; }
  // Grey level (0-255) where a ray leaves the scene.
  float background() const { return background_; }
  // The scale errors are quoted against, in metres: the room's length, the building's footprint
  // diagonal, the diameter of the terrain flight circle.
  double characteristic_size() const { return characteristic_size_; }

  std::optional<double> Intersect(const Eigen::Vector3d& origin,
                                  const Eigen::Vector3d& direction) const override;

  // `count` points spread over the surfaces (area-weighted), with their texture's grey level, for
  // writing the scene as a point cloud. Deterministic for a given seed.
  struct SurfacePoint {
    Eigen::Vector3d position;
    std::uint8_t grey = 0;
  };
  std::vector<SurfacePoint> SampleSurface(int count, std::uint64_t seed) const;

 private:
  // A uniform 2D grid over x-y holding the triangles that overlap each cell; ray queries walk the
  // cells the ray crosses (terrain has ~18k triangles, so brute force would be too slow).
  void BuildGrid();
  std::optional<double> IntersectTriangle(int index, const Eigen::Vector3d& origin,
                                          const Eigen::Vector3d& direction) const;

  SceneKind kind_;
  Mesh mesh_;
  std::vector<Texture> textures_;
  float background_;
  double characteristic_size_;
  Eigen::Vector2d grid_min_ = Eigen::Vector2d::Zero();
  double grid_cell_ = 1.0;
  int grid_nx_ = 1;
  int grid_ny_ = 1;
  std::vector<std::vector<int>> grid_cells_;
};

// Builds the scene; textures and object placement depend on `seed` only.
std::shared_ptr<const Scene> BuildScene(SceneKind kind, std::uint64_t seed);
// Whether this build can draw the marker and charuco scenes (OpenCV's aruco module).
bool MarkerSceneAvailable();

}  // namespace parasight::capture::synthetic
