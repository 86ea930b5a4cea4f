#include "parasight/capture/synthetic/scene.h"

#ifdef PARASIGHT_HAVE_ARUCO
#include <opencv2/aruco.hpp>
#include <opencv2/aruco/charuco.hpp>
#endif

#include <algorithm>
#include <cmath>
#include <limits>

#include <opencv2/imgproc.hpp>

namespace parasight::capture::synthetic {
namespace {

constexpr int kTextureSize = 2048;
constexpr int kClutterTexture = 0;
constexpr int kFacadeTexture = 1;
constexpr int kTerrainTexture = 2;
constexpr int kBoardTexture = 3;  // the board scene only
constexpr int kBoardTextureSize = 1024;

// Smooth random field in [lo, hi]: a small random image upsampled with bicubic interpolation.
cv::Mat SmoothNoise(cv::RNG& rng, int size, int cells, double lo, double hi) {
  cv::Mat small(cells, cells, CV_32F);
  rng.fill(small, cv::RNG::UNIFORM, lo, hi);
  cv::Mat big;
  cv::resize(small, big, cv::Size(size, size), 0, 0, cv::INTER_CUBIC);
  return big;
}

cv::Point RandomPoint(cv::RNG& rng, int size) { return {rng.uniform(0, size), rng.uniform(0, size)}; }

// Many small high-contrast shapes over a smooth base: every 10-20 texels has a corner to track.
cv::Mat ClutterTexture(cv::RNG& rng) {
  const int n = kTextureSize;
  cv::Mat base = SmoothNoise(rng, n, 12, 70, 190) + SmoothNoise(rng, n, 96, -25, 25);
  cv::Mat tex;
  base.convertTo(tex, CV_8U);
  for (int i = 0; i < 9000; ++i) {
    const cv::Scalar grey(rng.uniform(0, 256));
    const cv::Point c = RandomPoint(rng, n);
    switch (rng.uniform(0, 4)) {
      case 0:
        cv::circle(tex, c, rng.uniform(3, 22), grey, cv::FILLED, cv::LINE_AA);
        break;
      case 1: {
        const cv::RotatedRect r(c, cv::Size2f(rng.uniform(5.F, 40.F), rng.uniform(5.F, 40.F)),
                                rng.uniform(0.F, 180.F));
        cv::Point2f p[4];
        r.points(p);
        std::vector<cv::Point> poly(p, p + 4);
        cv::fillConvexPoly(tex, poly, grey, cv::LINE_AA);
        break;
      }
      case 2:
        cv::line(tex, c, c + cv::Point(rng.uniform(-40, 40), rng.uniform(-40, 40)), grey,
                 rng.uniform(1, 5), cv::LINE_AA);
        break;
      default: {
        std::vector<cv::Point> tri = {c, c + cv::Point(rng.uniform(-30, 30), rng.uniform(-30, 30)),
                                      c + cv::Point(rng.uniform(-30, 30), rng.uniform(-30, 30))};
        cv::fillConvexPoly(tex, tri, grey, cv::LINE_AA);
      }
    }
  }
  cv::GaussianBlur(tex, tex, cv::Size(0, 0), 0.7);
  return tex;
}

// Plaster with a grid of windows (each with its own panes, frames and blinds) and stains.
cv::Mat FacadeTexture(cv::RNG& rng) {
  const int n = kTextureSize;
  cv::Mat base = SmoothNoise(rng, n, 16, 120, 200) + SmoothNoise(rng, n, 256, -18, 18);
  cv::Mat tex;
  base.convertTo(tex, CV_8U);
  for (int i = 0; i < 1500; ++i) {  // stains and bricks
    const cv::Point c = RandomPoint(rng, n);
    cv::ellipse(tex, c, cv::Size(rng.uniform(2, 14), rng.uniform(2, 8)), rng.uniform(0, 180), 0,
                360, cv::Scalar(rng.uniform(60, 230)), cv::FILLED, cv::LINE_AA);
  }
  const int pitch = 128;  // texels between windows: 1.6 m at the building's 80 texels per metre
  for (int y = 16; y + 100 < n; y += pitch) {
    for (int x = 20; x + 80 < n; x += pitch) {
      const int w = rng.uniform(56, 80), h = rng.uniform(72, 100);
      const cv::Rect outer(x, y, w, h);
      cv::rectangle(tex, outer, cv::Scalar(rng.uniform(20, 60)), cv::FILLED, cv::LINE_AA);
      const int panes_x = rng.uniform(1, 4), panes_y = rng.uniform(1, 4);
      for (int py = 0; py < panes_y; ++py) {
        for (int px = 0; px < panes_x; ++px) {
          const int pw = (w - 6) / panes_x, ph = (h - 6) / panes_y;
          const cv::Rect pane(x + 3 + px * pw + 2, y + 3 + py * ph + 2, pw - 4, ph - 4);
          cv::rectangle(tex, pane, cv::Scalar(rng.uniform(40, 250)), cv::FILLED, cv::LINE_AA);
          if (rng.uniform(0, 3) == 0) {  // a half-drawn blind
            cv::Rect blind = pane;
            blind.height = rng.uniform(2, std::max(3, pane.height));
            cv::rectangle(tex, blind, cv::Scalar(rng.uniform(150, 240)), cv::FILLED, cv::LINE_AA);
          }
        }
      }
      cv::rectangle(tex, outer, cv::Scalar(rng.uniform(200, 255)), 2, cv::LINE_AA);
    }
  }
  cv::GaussianBlur(tex, tex, cv::Size(0, 0), 0.7);
  return tex;
}

// Fields with furrows, rocks, tracks and fractal brightness: an aerial view.
cv::Mat TerrainTexture(cv::RNG& rng) {
  const int n = kTextureSize;
  cv::Mat base = SmoothNoise(rng, n, 8, 80, 170) + SmoothNoise(rng, n, 64, -30, 30) +
                 SmoothNoise(rng, n, 512, -20, 20);
  cv::Mat tex;
  base.convertTo(tex, CV_8U);
  for (int i = 0; i < 160; ++i) {  // fields: convex patches with stripes
    const cv::Point c = RandomPoint(rng, n);
    std::vector<cv::Point> poly;
    const int r = rng.uniform(40, 160);
    for (int k = 0; k < 6; ++k) {
      const double a = k * CV_PI / 3 + rng.uniform(-0.3, 0.3);
      poly.emplace_back(c.x + static_cast<int>(r * std::cos(a)), c.y + static_cast<int>(r * std::sin(a)));
    }
    const int g = rng.uniform(50, 210);
    cv::fillConvexPoly(tex, poly, cv::Scalar(g), cv::LINE_AA);
    // Furrows inside the field, drawn in the field's bounding box only.
    const cv::Rect box = cv::boundingRect(poly) & cv::Rect(0, 0, n, n);
    if (box.area() == 0) continue;
    cv::Mat mask = cv::Mat::zeros(box.size(), CV_8U);
    std::vector<cv::Point> local;
    for (const cv::Point& p : poly) local.push_back(p - box.tl());
    cv::fillConvexPoly(mask, local, cv::Scalar(255));
    cv::Mat stripes = cv::Mat::zeros(box.size(), CV_8U);
    const double angle = rng.uniform(0.0, CV_PI);
    const cv::Point2d dir(std::cos(angle), std::sin(angle));
    const cv::Point2d centre(box.width / 2.0, box.height / 2.0);
    const int spacing = rng.uniform(6, 16);
    for (int s = -r; s < r; s += spacing) {
      const cv::Point2d o = centre + cv::Point2d(-dir.y, dir.x) * s;
      cv::line(stripes, o - dir * r, o + dir * r, cv::Scalar(255), 2, cv::LINE_AA);
    }
    cv::bitwise_and(stripes, mask, stripes);
    cv::Mat roi = tex(box);
    roi.setTo(cv::Scalar(std::clamp(g + rng.uniform(-45, 45), 0, 255)), stripes);
  }
  for (int i = 0; i < 7000; ++i) {  // rocks and bushes
    cv::circle(tex, RandomPoint(rng, n), rng.uniform(2, 9), cv::Scalar(rng.uniform(0, 256)),
               cv::FILLED, cv::LINE_AA);
  }
  for (int i = 0; i < 25; ++i) {  // tracks
    cv::line(tex, RandomPoint(rng, n), RandomPoint(rng, n), cv::Scalar(rng.uniform(150, 240)),
             rng.uniform(3, 8), cv::LINE_AA);
  }
  cv::GaussianBlur(tex, tex, cv::Size(0, 0), 0.7);
  return tex;
}

// The chessboard with its white margin, filling the whole texture: texel (u, v) covers board units
// [u, u+1) x [v, v+1) scaled to the board's squares plus margin. Each texel is the exact share of
// black inside it (4 x 4 samples), so edges and corners land where the geometry puts them.
cv::Mat BoardTexture(const BoardPattern& board) {
  const int n = kBoardTextureSize;
  const int squares_across = board.corners_across + 1, squares_down = board.corners_down + 1;
  const double units_across = squares_across + 2.0, units_down = squares_down + 2.0;  // with the margin
  cv::Mat tex(n, n, CV_8U);
  for (int v = 0; v < n; ++v) {
    for (int u = 0; u < n; ++u) {
      int black = 0;
      for (int sv = 0; sv < 4; ++sv) {
        for (int su = 0; su < 4; ++su) {
          const double x = (u + (su + 0.5) / 4.0) / n * units_across - 1.0;  // squares from the board's corner
          const double y = (v + (sv + 0.5) / 4.0) / n * units_down - 1.0;
          if (x < 0 || y < 0 || x >= squares_across || y >= squares_down) continue;
          black += ((static_cast<int>(x) + static_cast<int>(y)) % 2 == 0) ? 1 : 0;
        }
      }
      tex.at<std::uint8_t>(v, u) = static_cast<std::uint8_t>(std::lround(235.0 - (235.0 - 20.0) * black / 16.0));
    }
  }
  return tex;
}

// Incremental mesh construction.
class MeshBuilder {
 public:
  explicit MeshBuilder(cv::RNG& rng) : rng_(rng) {}

  // A planar quad p0-p1-p2-p3 (in order around its boundary). Texture axes run along p0->p1 and
  // p0->p3 at `texels_per_metre`, with a random offset so that no two faces look the same.
  void AddQuad(const Eigen::Vector3d& p0, const Eigen::Vector3d& p1, const Eigen::Vector3d& p2,
               const Eigen::Vector3d& p3, int texture, double texels_per_metre) {
    const Eigen::Vector3d eu = (p1 - p0).normalized();
    const Eigen::Vector3d ev = (p3 - p0 - (p3 - p0).dot(eu) * eu).normalized();
    Eigen::Matrix<double, 2, 4> uv;
    const double ou = rng_.uniform(0.0, static_cast<double>(kTextureSize));
    const double ov = rng_.uniform(0.0, static_cast<double>(kTextureSize));
    uv.row(0) << texels_per_metre * eu.transpose(), ou - texels_per_metre * eu.dot(p0);
    uv.row(1) << texels_per_metre * ev.transpose(), ov - texels_per_metre * ev.dot(p0);
    const int i0 = AddVertex(p0), i1 = AddVertex(p1), i2 = AddVertex(p2), i3 = AddVertex(p3);
    AddTriangle({i0, i1, i2}, texture, uv);
    AddTriangle({i0, i2, i3}, texture, uv);
  }

  // An axis-aligned box on the ground (z = z0), optionally without its bottom face.
  void AddBox(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi, int texture, double density) {
    const double x0 = lo.x(), y0 = lo.y(), z0 = lo.z(), x1 = hi.x(), y1 = hi.y(), z1 = hi.z();
    using V = Eigen::Vector3d;
    AddQuad(V(x0, y0, z0), V(x1, y0, z0), V(x1, y0, z1), V(x0, y0, z1), texture, density);
    AddQuad(V(x1, y0, z0), V(x1, y1, z0), V(x1, y1, z1), V(x1, y0, z1), texture, density);
    AddQuad(V(x1, y1, z0), V(x0, y1, z0), V(x0, y1, z1), V(x1, y1, z1), texture, density);
    AddQuad(V(x0, y1, z0), V(x0, y0, z0), V(x0, y0, z1), V(x0, y1, z1), texture, density);
    AddQuad(V(x0, y0, z1), V(x1, y0, z1), V(x1, y1, z1), V(x0, y1, z1), texture, density);
  }

  int AddVertex(const Eigen::Vector3d& p) {
    mesh_.vertices.push_back(p);
    return static_cast<int>(mesh_.vertices.size()) - 1;
  }

  void AddTriangle(std::array<int, 3> v, int texture, const Eigen::Matrix<double, 2, 4>& uv) {
    const Eigen::Vector3d& a = mesh_.vertices[static_cast<std::size_t>(v[0])];
    const Eigen::Vector3d& b = mesh_.vertices[static_cast<std::size_t>(v[1])];
    const Eigen::Vector3d& c = mesh_.vertices[static_cast<std::size_t>(v[2])];
    const Eigen::Vector3d normal = (b - a).cross(c - a);
    if (normal.squaredNorm() < 1e-18) return;  // degenerate: nothing to draw
    // Light from a fixed sun; faces are two-sided, so the absolute cosine is used.
    static const Eigen::Vector3d kSun = Eigen::Vector3d(0.45, 0.3, 0.84).normalized();
    const double cosine = std::abs(normal.normalized().dot(kSun));
    Triangle t;
    t.vertices = v;
    t.texture = texture;
    t.uv_from_world = uv;
    t.shade = static_cast<float>(0.55 + 0.45 * cosine);
    mesh_.triangles.push_back(t);
  }

  Mesh Take() { return std::move(mesh_); }

 private:
  cv::RNG& rng_;
  Mesh mesh_;
};

Mesh BuildRoom(cv::RNG& rng) {
  MeshBuilder b(rng);
  using V = Eigen::Vector3d;
  const double hx = 4.0, hy = 3.0, h = 2.8, density = 200.0;
  b.AddQuad(V(-hx, -hy, 0), V(hx, -hy, 0), V(hx, hy, 0), V(-hx, hy, 0), kClutterTexture, density);
  b.AddQuad(V(-hx, -hy, h), V(hx, -hy, h), V(hx, hy, h), V(-hx, hy, h), kClutterTexture, density);
  b.AddQuad(V(-hx, -hy, 0), V(hx, -hy, 0), V(hx, -hy, h), V(-hx, -hy, h), kClutterTexture, density);
  b.AddQuad(V(hx, -hy, 0), V(hx, hy, 0), V(hx, hy, h), V(hx, -hy, h), kClutterTexture, density);
  b.AddQuad(V(hx, hy, 0), V(-hx, hy, 0), V(-hx, hy, h), V(hx, hy, h), kClutterTexture, density);
  b.AddQuad(V(-hx, hy, 0), V(-hx, -hy, 0), V(-hx, -hy, h), V(-hx, hy, h), kClutterTexture, density);
  // Boxes stand outside the camera's ellipse (semi-axes 1.5 x 1.0 m, see CameraPath) so the
  // camera never enters one.
  for (int i = 0; i < 8; ++i) {
    for (int attempt = 0; attempt < 100; ++attempt) {
      const double sx = rng.uniform(0.4, 1.2), sy = rng.uniform(0.4, 1.2), sz = rng.uniform(0.3, 1.6);
      const double cx = rng.uniform(-hx + sx, hx - sx), cy = rng.uniform(-hy + sy, hy - sy);
      const double ex = std::abs(cx) - sx / 2, ey = std::abs(cy) - sy / 2;
      if ((ex / 2.2) * (ex / 2.2) + (ey / 1.6) * (ey / 1.6) < 1.0) continue;
      b.AddBox(V(cx - sx / 2, cy - sy / 2, 0), V(cx + sx / 2, cy + sy / 2, sz), kClutterTexture,
               density);
      break;
    }
  }
  return b.Take();
}

Mesh BuildObject(cv::RNG& rng) {
  MeshBuilder b(rng);
  using V = Eigen::Vector3d;
  // Ground and a distant backdrop so that the background is textured too (like the hotel's).
  b.AddQuad(V(-90, -90, 0), V(90, -90, 0), V(90, 90, 0), V(-90, 90, 0), kTerrainTexture, 40.0);
  const int segments = 48;
  const double radius = 75.0, height = 30.0;
  for (int i = 0; i < segments; ++i) {
    const double a0 = 2 * M_PI * i / segments, a1 = 2 * M_PI * (i + 1) / segments;
    const V p0(radius * std::cos(a0), radius * std::sin(a0), 0);
    const V p1(radius * std::cos(a1), radius * std::sin(a1), 0);
    b.AddQuad(p0, p1, p1 + V(0, 0, height), p0 + V(0, 0, height), kClutterTexture, 24.0);
  }
  const double density = 80.0;
  // Main block with a gabled roof along x.
  b.AddBox(V(-6, -4, 0), V(6, 4, 9), kFacadeTexture, density);
  b.AddQuad(V(-6, -4, 9), V(6, -4, 9), V(6, 0, 12), V(-6, 0, 12), kClutterTexture, density);
  b.AddQuad(V(-6, 4, 9), V(6, 4, 9), V(6, 0, 12), V(-6, 0, 12), kClutterTexture, density);
  Eigen::Matrix<double, 2, 4> gable;
  gable << 0, density, 0, 11.0, 0, 0, density, 29.0;
  for (double x : {-6.0, 6.0}) {
    const int a = b.AddVertex(V(x, -4, 9)), c = b.AddVertex(V(x, 4, 9)), d = b.AddVertex(V(x, 0, 12));
    b.AddTriangle({a, c, d}, kFacadeTexture, gable);
  }
  // A lower wing, a tower and an entrance canopy: depth discontinuities and occlusions.
  b.AddBox(V(6, -5, 0), V(12, 5, 5), kFacadeTexture, density);
  b.AddBox(V(-9, 2, 0), V(-5, 6, 16), kFacadeTexture, density);
  b.AddBox(V(-2, -6.5, 2.6), V(2, -4, 3.0), kClutterTexture, density);
  return b.Take();
}

// Height of the terrain: rolling hills plus a few seeded bumps.
struct HeightField {
  std::vector<std::array<double, 4>> bumps;  // x, y, radius, height
  double operator()(double x, double y) const {
    double h = 9.0 * std::sin(x / 47.0) * std::cos(y / 61.0) + 5.0 * std::sin((x + y) / 23.0);
    for (const auto& b : bumps) {
      const double d2 = ((x - b[0]) * (x - b[0]) + (y - b[1]) * (y - b[1])) / (b[2] * b[2]);
      h += b[3] * std::exp(-d2);
    }
    return h;
  }
};

Mesh BuildTerrain(cv::RNG& rng) {
  MeshBuilder b(rng);
  HeightField height;
  for (int i = 0; i < 40; ++i) {
    height.bumps.push_back({rng.uniform(-300.0, 300.0), rng.uniform(-300.0, 300.0),
                            rng.uniform(10.0, 45.0), rng.uniform(-8.0, 20.0)});
  }
  const int cells = 80;
  const double half = 300.0, step = 2 * half / cells, density = 8.0;
  Eigen::Matrix<double, 2, 4> uv;  // planar projection from above
  uv << density, 0, 0, 1024.0, 0, density, 0, 1024.0;
  std::vector<int> index((cells + 1) * (cells + 1));
  for (int j = 0; j <= cells; ++j) {
    for (int i = 0; i <= cells; ++i) {
      const double x = -half + i * step, y = -half + j * step;
      index[static_cast<std::size_t>(j * (cells + 1) + i)] = b.AddVertex(Eigen::Vector3d(x, y, height(x, y)));
    }
  }
  for (int j = 0; j < cells; ++j) {
    for (int i = 0; i < cells; ++i) {
      auto at = [&](int di, int dj) { return index[static_cast<std::size_t>((j + dj) * (cells + 1) + i + di)]; };
      b.AddTriangle({at(0, 0), at(1, 0), at(1, 1)}, kTerrainTexture, uv);
      b.AddTriangle({at(0, 0), at(1, 1), at(0, 1)}, kTerrainTexture, uv);
    }
  }
  return b.Take();
}

// A print of half-size `half_x` x `half_y` metres (board or marker with their margin) lying on a
// cluttered desk at the origin: texel (0, 0) at its -x, +y corner, u along +x and v along -y (rows
// run down the image when the camera looks at it with +y up), the whole texture over the print.
Mesh BuildDeskWithPrint(cv::RNG& rng, double half_x, double half_y) {
  MeshBuilder b(rng);
  using V = Eigen::Vector3d;
  // The desk, 2 mm under the print so the two never fight over a pixel.
  b.AddQuad(V(-1.0, -0.8, -0.002), V(1.0, -0.8, -0.002), V(1.0, 0.8, -0.002), V(-1.0, 0.8, -0.002), kClutterTexture, 1500.0);
  Eigen::Matrix<double, 2, 4> uv = Eigen::Matrix<double, 2, 4>::Zero();
  uv(0, 0) = kBoardTextureSize / (2.0 * half_x);
  uv(0, 3) = kBoardTextureSize / 2.0;
  uv(1, 1) = -kBoardTextureSize / (2.0 * half_y);
  uv(1, 3) = kBoardTextureSize / 2.0;
  const int a = b.AddVertex(V(-half_x, half_y, 0)), c = b.AddVertex(V(half_x, half_y, 0));
  const int d = b.AddVertex(V(half_x, -half_y, 0)), e = b.AddVertex(V(-half_x, -half_y, 0));
  b.AddTriangle({a, c, d}, kBoardTexture, uv);
  b.AddTriangle({a, d, e}, kBoardTexture, uv);
  return b.Take();
}

// A chessboard (kBoardPattern) on a cluttered desk: a hand-held webcam pointed at a printed board.
Mesh BuildBoard(cv::RNG& rng, const BoardPattern& board) {
  return BuildDeskWithPrint(rng, 0.5 * (board.corners_across + 3) * board.square_metres,
                            0.5 * (board.corners_down + 3) * board.square_metres);
}

#ifdef PARASIGHT_HAVE_ARUCO
// OpenCV's dictionary of a pattern's markers (the scenes use DICT_4X4_50 only).
cv::Ptr<cv::aruco::Dictionary> PatternDictionary(const char* name) {
  CV_Assert(std::string(name) == "4x4_50");
  return cv::aruco::getPredefinedDictionary(cv::aruco::DICT_4X4_50);
}
#endif

// The marker in its white margin, filling the whole texture; its cells land on whole texels (a 4x4
// marker is 6 cells with its border, drawn 768 texels wide in the 1024 of marker and margin).
cv::Mat MarkerTexture(const MarkerPattern& marker) {
  const int n = kBoardTextureSize, inner = n * 3 / 4;
  cv::Mat tex(n, n, CV_8U, cv::Scalar(235));
#ifdef PARASIGHT_HAVE_ARUCO
  cv::Mat bits;
  PatternDictionary(marker.dictionary)->drawMarker(marker.id, inner, bits, 1);
  cv::Mat grey;
  bits.convertTo(grey, CV_8U, (235.0 - 20.0) / 255.0, 20.0);
  grey.copyTo(tex(cv::Rect((n - inner) / 2, (n - inner) / 2, inner, inner)));
#else
  (void)marker;
#endif
  return tex;
}

// The ChArUco board with the chessboard's white margin (one square), filling the whole texture as
// BoardTexture does: OpenCV draws it at 64 pixels a square, and the drawing is averaged down.
cv::Mat CharucoTexture(const CharucoPattern& board) {
  const int n = kBoardTextureSize;
  cv::Mat tex(n, n, CV_8U, cv::Scalar(235));
#ifdef PARASIGHT_HAVE_ARUCO
  const int per_square = 64;
  const cv::Ptr<cv::aruco::CharucoBoard> charuco = cv::aruco::CharucoBoard::create(
      board.squares_across, board.squares_down, static_cast<float>(board.square_metres), static_cast<float>(board.marker_metres),
      PatternDictionary(board.dictionary));
  cv::Mat drawn;
  charuco->draw(cv::Size((board.squares_across + 2) * per_square, (board.squares_down + 2) * per_square), drawn, per_square, 1);
  cv::Mat grey;
  drawn.convertTo(grey, CV_8U, (235.0 - 20.0) / 255.0, 20.0);
  cv::resize(grey, tex, cv::Size(n, n), 0, 0, cv::INTER_AREA);
#else
  (void)board;
#endif
  return tex;
}

// An ArUco marker (kMarkerPattern) on the board scene's cluttered desk.
Mesh BuildMarker(cv::RNG& rng, const MarkerPattern& marker) {
  const double half = 0.5 * marker.side_metres * 4.0 / 3.0;  // marker and margin
  return BuildDeskWithPrint(rng, half, half);
}

}  // namespace

bool MarkerSceneAvailable() {
#ifdef PARASIGHT_HAVE_ARUCO
  return true;
#else
  return false;
#endif
}

Texture::Texture(const cv::Mat& level0) {
  CV_Assert(level0.type() == CV_8UC1 && level0.rows == level0.cols && level0.cols >= 4 &&
            (level0.cols & (level0.cols - 1)) == 0);
  levels_.push_back(level0.clone());
  while (levels_.back().cols > 4) {
    cv::Mat next;
    cv::resize(levels_.back(), next, cv::Size(levels_.back().cols / 2, levels_.back().rows / 2), 0, 0,
               cv::INTER_AREA);
    levels_.push_back(next);
  }
}

std::optional<SceneKind> ParseSceneKind(std::string_view name) {
  if (name == "room") return SceneKind::kRoom;
  if (name == "object") return SceneKind::kObject;
  if (name == "terrain") return SceneKind::kTerrain;
  if (name == "board") return SceneKind::kBoard;
  if (name == "marker") return SceneKind::kMarker;
  if (name == "charuco") return SceneKind::kCharuco;
  return std::nullopt;
}

const char* SceneKindName(SceneKind kind) {
  switch (kind) {
    case SceneKind::kRoom: return "room";
    case SceneKind::kObject: return "object";
    case SceneKind::kTerrain: return "terrain";
    case SceneKind::kBoard: return "board";
    case SceneKind::kMarker: return "marker";
    case SceneKind::kCharuco: return "charuco";
  }
  return "unknown";
}

Scene::Scene(SceneKind kind, Mesh mesh, std::vector<Texture> textures, float background,
             double characteristic_size)
    : kind_(kind),
      mesh_(std::move(mesh)),
      textures_(std::move(textures)),
      background_(background),
      characteristic_size_(characteristic_size) {
  BuildGrid();
}

void Scene::BuildGrid() {
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(std::numeric_limits<double>::max());
  Eigen::Vector2d hi = -lo;
  for (const Eigen::Vector3d& v : mesh_.vertices) {
    lo = lo.cwiseMin(v.head<2>());
    hi = hi.cwiseMax(v.head<2>());
  }
  const Eigen::Vector2d extent = (hi - lo).cwiseMax(1e-6);
  // About 4 triangles per cell on average, at most 256 cells a side.
  const double cells = std::clamp(std::sqrt(mesh_.triangles.size() / 4.0), 1.0, 256.0);
  grid_cell_ = std::max(extent.x(), extent.y()) / cells;
  grid_min_ = lo - Eigen::Vector2d::Constant(1e-6);
  grid_nx_ = static_cast<int>(std::ceil(extent.x() / grid_cell_)) + 1;
  grid_ny_ = static_cast<int>(std::ceil(extent.y() / grid_cell_)) + 1;
  grid_cells_.assign(static_cast<std::size_t>(grid_nx_ * grid_ny_), {});
  for (int t = 0; t < static_cast<int>(mesh_.triangles.size()); ++t) {
    Eigen::Vector2d tlo = Eigen::Vector2d::Constant(std::numeric_limits<double>::max()), thi = -tlo;
    for (int v : mesh_.triangles[static_cast<std::size_t>(t)].vertices) {
      tlo = tlo.cwiseMin(mesh_.vertices[static_cast<std::size_t>(v)].head<2>());
      thi = thi.cwiseMax(mesh_.vertices[static_cast<std::size_t>(v)].head<2>());
    }
    const int i0 = static_cast<int>((tlo.x() - grid_min_.x()) / grid_cell_);
    const int i1 = static_cast<int>((thi.x() - grid_min_.x()) / grid_cell_);
    const int j0 = static_cast<int>((tlo.y() - grid_min_.y()) / grid_cell_);
    const int j1 = static_cast<int>((thi.y() - grid_min_.y()) / grid_cell_);
    for (int j = std::max(0, j0); j <= std::min(grid_ny_ - 1, j1); ++j) {
      for (int i = std::max(0, i0); i <= std::min(grid_nx_ - 1, i1); ++i) {
        grid_cells_[static_cast<std::size_t>(j * grid_nx_ + i)].push_back(t);
      }
    }
  }
}

std::optional<double> Scene::IntersectTriangle(int index, const Eigen::Vector3d& origin,
                                               const Eigen::Vector3d& direction) const {
  // Moller-Trumbore, two-sided.
  const Triangle& tri = mesh_.triangles[static_cast<std::size_t>(index)];
  const Eigen::Vector3d& a = mesh_.vertices[static_cast<std::size_t>(tri.vertices[0])];
  const Eigen::Vector3d e1 = mesh_.vertices[static_cast<std::size_t>(tri.vertices[1])] - a;
  const Eigen::Vector3d e2 = mesh_.vertices[static_cast<std::size_t>(tri.vertices[2])] - a;
  const Eigen::Vector3d p = direction.cross(e2);
  const double det = e1.dot(p);
  if (std::abs(det) < 1e-14 * e1.norm() * e2.norm()) return std::nullopt;
  const double inv = 1.0 / det;
  const Eigen::Vector3d s = origin - a;
  const double u = s.dot(p) * inv;
  if (u < 0.0 || u > 1.0) return std::nullopt;
  const Eigen::Vector3d q = s.cross(e1);
  const double v = direction.dot(q) * inv;
  if (v < 0.0 || u + v > 1.0) return std::nullopt;
  const double t = e2.dot(q) * inv;
  if (t <= 1e-9) return std::nullopt;
  return t;
}

std::optional<double> Scene::Intersect(const Eigen::Vector3d& origin,
                                       const Eigen::Vector3d& direction) const {
  // 2D DDA over the grid in x-y. A cell's triangles may extend beyond it, so a hit is accepted
  // only once the walk has passed the hit's x-y position (t_hit <= t at which we leave the cell).
  const Eigen::Vector2d o = (origin.head<2>() - grid_min_) / grid_cell_;
  const Eigen::Vector2d d = direction.head<2>() / grid_cell_;
  // Clip the ray to the grid rectangle.
  double t_enter = 0.0, t_exit = std::numeric_limits<double>::infinity();
  const double size[2] = {static_cast<double>(grid_nx_), static_cast<double>(grid_ny_)};
  for (int k = 0; k < 2; ++k) {
    if (std::abs(d[k]) < 1e-300) {
      if (o[k] < 0.0 || o[k] >= size[k]) return std::nullopt;
      continue;
    }
    double ta = (0.0 - o[k]) / d[k], tb = (size[k] - o[k]) / d[k];
    if (ta > tb) std::swap(ta, tb);
    t_enter = std::max(t_enter, ta);
    t_exit = std::min(t_exit, tb);
  }
  if (t_enter > t_exit) return std::nullopt;
  const Eigen::Vector2d start = o + d * t_enter;
  int i = std::clamp(static_cast<int>(std::floor(start.x())), 0, grid_nx_ - 1);
  int j = std::clamp(static_cast<int>(std::floor(start.y())), 0, grid_ny_ - 1);
  const int step_i = d.x() > 0 ? 1 : -1, step_j = d.y() > 0 ? 1 : -1;
  const double inf = std::numeric_limits<double>::infinity();
  const double delta_i = std::abs(d.x()) > 1e-300 ? std::abs(1.0 / d.x()) : inf;
  const double delta_j = std::abs(d.y()) > 1e-300 ? std::abs(1.0 / d.y()) : inf;
  double next_i = std::abs(d.x()) > 1e-300 ? ((d.x() > 0 ? i + 1 : i) - o.x()) / d.x() : inf;
  double next_j = std::abs(d.y()) > 1e-300 ? ((d.y() > 0 ? j + 1 : j) - o.y()) / d.y() : inf;
  double best = inf;
  std::vector<int> tested;  // triangles spanning several cells are tested once
  while (true) {
    for (int t : grid_cells_[static_cast<std::size_t>(j * grid_nx_ + i)]) {
      if (std::find(tested.begin(), tested.end(), t) != tested.end()) continue;
      tested.push_back(t);
      if (auto hit = IntersectTriangle(t, origin, direction); hit && *hit < best) best = *hit;
    }
    const double leave = std::min({next_i, next_j, t_exit});
    if (best <= leave) break;
    if (leave >= t_exit) break;
    if (next_i < next_j) {
      i += step_i;
      next_i += delta_i;
      if (i < 0 || i >= grid_nx_) break;
    } else {
      j += step_j;
      next_j += delta_j;
      if (j < 0 || j >= grid_ny_) break;
    }
  }
  if (best == inf) return std::nullopt;
  return best;
}

std::vector<Scene::SurfacePoint> Scene::SampleSurface(int count, std::uint64_t seed) const {
  std::vector<double> cumulative;
  cumulative.reserve(mesh_.triangles.size());
  double total = 0.0;
  for (const Triangle& t : mesh_.triangles) {
    const Eigen::Vector3d& a = mesh_.vertices[static_cast<std::size_t>(t.vertices[0])];
    total += 0.5 * (mesh_.vertices[static_cast<std::size_t>(t.vertices[1])] - a)
                       .cross(mesh_.vertices[static_cast<std::size_t>(t.vertices[2])] - a)
                       .norm();
    cumulative.push_back(total);
  }
  cv::RNG rng(seed ^ 0x5eedULL);
  std::vector<SurfacePoint> points;
  points.reserve(static_cast<std::size_t>(std::max(count, 0)));
  for (int n = 0; n < count && total > 0.0; ++n) {
    const double pick = rng.uniform(0.0, total);
    const auto it = std::lower_bound(cumulative.begin(), cumulative.end(), pick);
    const Triangle& t = mesh_.triangles[static_cast<std::size_t>(it - cumulative.begin())];
    double u = rng.uniform(0.0, 1.0), v = rng.uniform(0.0, 1.0);
    if (u + v > 1.0) {
      u = 1.0 - u;
      v = 1.0 - v;
    }
    const Eigen::Vector3d& a = mesh_.vertices[static_cast<std::size_t>(t.vertices[0])];
    const Eigen::Vector3d p = a + u * (mesh_.vertices[static_cast<std::size_t>(t.vertices[1])] - a) +
                              v * (mesh_.vertices[static_cast<std::size_t>(t.vertices[2])] - a);
    const Eigen::Vector2d uv = t.uv_from_world * p.homogeneous();
    const cv::Mat& tex = textures_[static_cast<std::size_t>(t.texture)].level(0);
    const int mask = tex.cols - 1;
    const int x = static_cast<int>(std::floor(uv.x())) & mask, y = static_cast<int>(std::floor(uv.y())) & mask;
    const double grey = tex.at<std::uint8_t>(y, x) * t.shade;
    points.push_back({p, static_cast<std::uint8_t>(std::clamp(grey, 0.0, 255.0))});
  }
  return points;
}

std::shared_ptr<const Scene> BuildScene(SceneKind kind, std::uint64_t seed) {
  cv::RNG rng(seed * 0x9E3779B97F4A7C15ULL + static_cast<std::uint64_t>(kind) + 1);
  std::vector<Texture> textures;
  textures.emplace_back(ClutterTexture(rng));
  textures.emplace_back(FacadeTexture(rng));
  textures.emplace_back(TerrainTexture(rng));
  switch (kind) {
    case SceneKind::kRoom:
      return std::make_shared<Scene>(kind, BuildRoom(rng), std::move(textures), 128.0F, 8.0);
    case SceneKind::kObject:
      return std::make_shared<Scene>(kind, BuildObject(rng), std::move(textures), 200.0F,
                                     std::hypot(21.0, 12.5));
    case SceneKind::kTerrain:
      return std::make_shared<Scene>(kind, BuildTerrain(rng), std::move(textures), 230.0F, 300.0);
    case SceneKind::kBoard:
      textures.emplace_back(BoardTexture(kBoardPattern));
      return std::make_shared<Scene>(kind, BuildBoard(rng, kBoardPattern), std::move(textures), 128.0F,
                                     (kBoardPattern.corners_across + 3) * kBoardPattern.square_metres);
    case SceneKind::kCharuco: {
      // The chessboard's mesh (the same squares and margin) with the ChArUco drawing on it.
      textures.emplace_back(CharucoTexture(kCharucoPattern));
      return std::make_shared<Scene>(kind, BuildBoard(rng, kBoardPattern), std::move(textures), 128.0F,
                                     (kBoardPattern.corners_across + 3) * kBoardPattern.square_metres);
    }
    case SceneKind::kMarker:
      textures.emplace_back(MarkerTexture(kMarkerPattern));
      return std::make_shared<Scene>(kind, BuildMarker(rng, kMarkerPattern), std::move(textures), 128.0F,
                                     kMarkerPattern.side_metres * 4.0 / 3.0);
  }
  return nullptr;
}

}  // namespace parasight::capture::synthetic
