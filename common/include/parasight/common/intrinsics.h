#pragma once
// Pinhole intrinsics with one of four lens models, on the undistorted normalized image point
// x_u = (X/Z, Y/Z) with r = |x_u|; the pixel is (fx x_d + cx, fy y_d + cy):
//
//  - none:       x_d = x_u
//  - Brown-Conrady, as OpenCV's calibration writes it (k1 k2 p1 p2 [k3 [k4 k5 k6]]):
//        x_d = x_u (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)
//              + (2 p1 x y + p2 (r^2 + 2 x^2),  p1 (r^2 + 2 y^2) + 2 p2 x y)
//  - fisheye, OpenCV's cv::fisheye (equidistant, k1..k4): theta = atan(r),
//        theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8),  x_d = x_u theta_d / r
//  - Poelman's "3D" model (4.3.2, eq. 132-133): x_d = x_u / (1 + kappa r^2)
//
// Poelman bases the distortion on the *undistorted* radius so that the forward projection is a
// division and its inverse has the closed form of eq. (136). kappa is in normalized coordinates
// (unit focal length), like k1.
//
// A polynomial lens model is only a lens inside the radius where the radial map r -> r_d stops
// growing (beyond it the model folds back and two rays land on one pixel). ValidRadius() finds that
// radius from the coefficients; Undistort() refuses points beyond it.
//
// Pixel convention: the centre of the top-left pixel is (0, 0), as in OpenCV.

#include <array>
#include <cmath>
#include <limits>
#include <optional>
#include <string>

#include <Eigen/Core>

namespace parasight {

enum class DistortionModel { kNone, kBrown, kPoelman3D, kFisheye };

inline const char* DistortionModelName(DistortionModel model) {
  switch (model) {
    case DistortionModel::kNone: return "none";
    case DistortionModel::kBrown: return "brown";
    case DistortionModel::kPoelman3D: return "poelman3d";
    case DistortionModel::kFisheye: return "fisheye";
  }
  return "unknown";
}

// The most distortion coefficients a model has (Brown's rational form).
inline constexpr int kMaxDistortionCoefficients = 8;
using DistortionCoefficients = std::array<double, kMaxDistortionCoefficients>;
using DistortionJacobian = Eigen::Matrix<double, 2, kMaxDistortionCoefficients>;

struct Intrinsics {
  int width = 0;
  int height = 0;
  double fx = 0.0;
  double fy = 0.0;
  double cx = 0.0;
  double cy = 0.0;
  DistortionModel model = DistortionModel::kNone;
  // Brown: OpenCV's k1 k2 p1 p2 k3 k4 k5 k6. Fisheye: k1 k2 k3 k4 (theta^3 .. theta^9); p1, p2,
  // k5, k6 unused.
  double k1 = 0.0;
  double k2 = 0.0;
  double p1 = 0.0;
  double p2 = 0.0;
  double k3 = 0.0;
  double k4 = 0.0;
  double k5 = 0.0;
  double k6 = 0.0;
  double kappa = 0.0;  // Poelman 3D

  // A pinhole camera with the principal point at the image centre and the given horizontal
  // field of view; square pixels, no distortion.
  static Intrinsics FromFieldOfView(int width, int height, double horizontal_fov_degrees) {
    Intrinsics k;
    k.width = width;
    k.height = height;
    k.fx = k.fy = 0.5 * width / std::tan(0.5 * horizontal_fov_degrees * M_PI / 180.0);
    k.cx = 0.5 * (width - 1);
    k.cy = 0.5 * (height - 1);
    return k;
  }

  // The same camera delivering `new_width` x `new_height` images (a binned or scaled mode of the
  // calibrated one, same field of view): focal lengths and principal point scaled, pixel centres
  // kept at +0.5; the lens coefficients act on normalized coordinates and stay.
  Intrinsics ScaledTo(int new_width, int new_height) const {
    Intrinsics k = *this;
    const double sx = static_cast<double>(new_width) / width, sy = static_cast<double>(new_height) / height;
    k.fx = fx * sx;
    k.fy = fy * sy;
    k.cx = (cx + 0.5) * sx - 0.5;
    k.cy = (cy + 0.5) * sy - 0.5;
    k.width = new_width;
    k.height = new_height;
    return k;
  }

  bool IsValid(std::string* error) const {
    auto fail = [&](const char* why) {
      if (error) *error = why;
      return false;
    };
    if (width <= 0 || height <= 0) return fail("image size must be positive");
    if (!(fx > 0.0) || !(fy > 0.0)) return fail("focal lengths must be positive");
    if (!std::isfinite(cx) || !std::isfinite(cy)) return fail("principal point must be finite");
    for (double d : {k1, k2, p1, p2, k3, k4, k5, k6, kappa}) {
      if (!std::isfinite(d)) return fail("distortion coefficients must be finite");
    }
    return true;
  }

  // How many of Coefficients() the model uses (none 0, Poelman 1, fisheye 4, Brown 8).
  int CoefficientCount() const {
    switch (model) {
      case DistortionModel::kNone: return 0;
      case DistortionModel::kPoelman3D: return 1;
      case DistortionModel::kFisheye: return 4;
      case DistortionModel::kBrown: return 8;
    }
    return 0;
  }

  // The model's coefficients in its own order (Brown: k1 k2 p1 p2 k3 k4 k5 k6; fisheye: k1..k4;
  // Poelman: kappa), zero-padded: the refiner's parameter vector.
  DistortionCoefficients Coefficients() const {
    switch (model) {
      case DistortionModel::kNone: return {};
      case DistortionModel::kPoelman3D: return {kappa};
      case DistortionModel::kFisheye: return {k1, k2, k3, k4};
      case DistortionModel::kBrown: return {k1, k2, p1, p2, k3, k4, k5, k6};
    }
    return {};
  }
  void SetCoefficients(const double* d) {
    switch (model) {
      case DistortionModel::kNone: break;
      case DistortionModel::kPoelman3D: kappa = d[0]; break;
      case DistortionModel::kFisheye:
        k1 = d[0], k2 = d[1], k3 = d[2], k4 = d[3];
        break;
      case DistortionModel::kBrown:
        k1 = d[0], k2 = d[1], p1 = d[2], p2 = d[3], k3 = d[4], k4 = d[5], k5 = d[6], k6 = d[7];
        break;
    }
  }

  // Undistorted normalized point -> distorted normalized point, with the Jacobians against the
  // point (2x2) and against Coefficients() (2x8; columns past CoefficientCount() are zero).
  Eigen::Vector2d Distort(const Eigen::Vector2d& u, Eigen::Matrix2d* d_point = nullptr,
                          DistortionJacobian* d_coefficients = nullptr) const {
    const double x = u.x(), y = u.y(), r2 = x * x + y * y;
    if (d_coefficients) d_coefficients->setZero();
    switch (model) {
      case DistortionModel::kNone:
        if (d_point) d_point->setIdentity();
        return u;
      case DistortionModel::kPoelman3D: {
        const double d = 1.0 + kappa * r2;
        if (d_point) *d_point = Eigen::Matrix2d::Identity() / d - (2.0 * kappa / (d * d)) * u * u.transpose();
        if (d_coefficients) d_coefficients->col(0) = -u * r2 / (d * d);
        return u / d;
      }
      case DistortionModel::kBrown: {
        const double r4 = r2 * r2, r6 = r4 * r2;
        const double a = 1.0 + k1 * r2 + k2 * r4 + k3 * r6;
        const double b = 1.0 + k4 * r2 + k5 * r4 + k6 * r6;
        const double radial = a / b;
        const double xy = x * y;
        const Eigen::Vector2d out(x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x),
                                  y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy);
        if (d_point) {
          const double da = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4, db = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4;
          const double dradial = (da * b - a * db) / (b * b);  // d radial / d r^2
          *d_point << radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x,
              2.0 * xy * dradial + 2.0 * p1 * x + 2.0 * p2 * y,  //
              2.0 * xy * dradial + 2.0 * p1 * x + 2.0 * p2 * y,
              radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
        }
        if (d_coefficients) {
          auto& J = *d_coefficients;
          const double ib = 1.0 / b, ab2 = a / (b * b);
          const double dk[6] = {r2 * ib, r4 * ib, r6 * ib, -r2 * ab2, -r4 * ab2, -r6 * ab2};  // k1 k2 k3 k4 k5 k6
          const int column[6] = {0, 1, 4, 5, 6, 7};
          for (int i = 0; i < 6; ++i) J.col(column[i]) = u * dk[i];
          J.col(2) << 2.0 * xy, r2 + 2.0 * y * y;  // p1
          J.col(3) << r2 + 2.0 * x * x, 2.0 * xy;  // p2
        }
        return out;
      }
      case DistortionModel::kFisheye: {
        const double r = std::sqrt(r2);
        if (r < 1e-12) {
          // theta_d / r -> 1 and its derivatives vanish at the centre.
          if (d_point) d_point->setIdentity();
          return u;
        }
        const double t = std::atan(r), t2 = t * t;
        const double poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)));
        const double td = t * poly;
        const double s = td / r;
        if (d_point) {
          const double dtd_dt = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
          const double ds_dr = (dtd_dt / (1.0 + r2) * r - td) / r2;
          *d_point = s * Eigen::Matrix2d::Identity() + (ds_dr / r) * u * u.transpose();
        }
        if (d_coefficients) {
          double tp = t * t2;  // theta^3, theta^5, ...
          for (int i = 0; i < 4; ++i, tp *= t2) d_coefficients->col(i) = u * (tp / r);
        }
        return s * u;
      }
    }
    return u;
  }

  // The undistorted normalized radius up to which the model is a lens: its radial map r -> r_d
  // grows monotonically (and, for Brown's rational form, its denominator stays positive). Infinite
  // for no distortion. Tangential terms are ignored: they are a few thousandths of the radial ones.
  double ValidRadius() const {
    constexpr double kInfinity = std::numeric_limits<double>::infinity();
    switch (model) {
      case DistortionModel::kNone: return kInfinity;
      case DistortionModel::kPoelman3D:
        // d r_d / d r = (1 - kappa r^2) / (1 + kappa r^2)^2: positive up to 1/sqrt(kappa); for
        // kappa < 0 the denominator vanishes at 1/sqrt(-kappa).
        return kappa == 0.0 ? kInfinity : 1.0 / std::sqrt(std::abs(kappa));
      case DistortionModel::kBrown:
      case DistortionModel::kFisheye: break;
    }
    // Scan the radial derivative outwards (up to 80 degrees off-axis for Brown, where no pinhole lens
    // reaches, and to 90 for the fisheye), then bisect the first sign change.
    const double limit = model == DistortionModel::kFisheye ? 1e6 : std::tan(80.0 * M_PI / 180.0);
    auto grows = [&](double r) { return RadialSlope(r) > 0.0; };
    const int steps = 512;
    // Even steps in the field angle, so that a fisheye's wide angles are sampled as finely as the centre.
    const double max_angle = std::atan(limit);
    double previous = 0.0;
    for (int i = 1; i <= steps; ++i) {
      const double r = std::tan(max_angle * i / steps);
      if (!grows(r)) {
        double lo = previous, hi = r;
        for (int j = 0; j < 60; ++j) {
          const double mid = 0.5 * (lo + hi);
          (grows(mid) ? lo : hi) = mid;
        }
        return lo;
      }
      previous = r;
    }
    return model == DistortionModel::kFisheye ? kInfinity : limit;
  }

  // The distorted normalized radius at ValidRadius(): image points farther from the principal point
  // (in normalized units) are outside what the model describes.
  double ValidDistortedRadius() const {
    const double r = ValidRadius();
    if (!std::isfinite(r)) {
      if (model == DistortionModel::kFisheye) {
        const double t = M_PI / 2, t2 = t * t;
        return t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
      }
      return r;
    }
    return RadialMap(r);
  }

  // Distorted normalized point -> undistorted normalized point; empty where the model has no
  // inverse (beyond the radius at which the distortion folds back on itself).
  std::optional<Eigen::Vector2d> Undistort(const Eigen::Vector2d& distorted) const {
    const double rd = distorted.norm();
    if (model == DistortionModel::kNone || rd == 0.0) return distorted;
    if (model == DistortionModel::kPoelman3D) {
      // Eq. (136): kappa rd ru^2 - ru + rd = 0, the root that tends to ru = rd as kappa -> 0.
      const double d = kappa * rd * rd;
      if (d == 0.0) return distorted;
      const double disc = 1.0 - 4.0 * d;
      if (disc < 0.0) return std::nullopt;
      // (1 - sqrt(1-4d)) / (2d) written without cancellation: 2 / (1 + sqrt(1-4d)).
      const double e = 2.0 / (1.0 + std::sqrt(disc));
      if (kappa < 0.0 && rd * e >= ValidRadius()) return std::nullopt;
      return distorted * e;
    }
    // Brown and fisheye: the radius first, then Gauss-Newton in 2-D for the tangential terms.
    std::optional<double> ru = UndistortRadius(rd);
    if (!ru) return std::nullopt;
    Eigen::Vector2d u = distorted * (*ru / rd);
    if (model == DistortionModel::kBrown && (p1 != 0.0 || p2 != 0.0)) {
      for (int i = 0; i < 20; ++i) {
        Eigen::Matrix2d J;
        const Eigen::Vector2d residual = Distort(u, &J) - distorted;
        const double det = J(0, 0) * J(1, 1) - J(0, 1) * J(1, 0);
        if (!(std::abs(det) > 0.0)) return std::nullopt;
        const Eigen::Vector2d step(( J(1, 1) * residual.x() - J(0, 1) * residual.y()) / det,
                                   (-J(1, 0) * residual.x() + J(0, 0) * residual.y()) / det);
        u -= step;
        if (step.norm() < 1e-15 * (1.0 + u.norm())) break;
      }
      if (!((Distort(u) - distorted).norm() <= 1e-9 * (1.0 + rd)) || !GrowsUpTo(u.norm())) return std::nullopt;
    }
    return u;
  }

  // Camera-frame point -> pixel. The point must be in front of the camera (z > 0).
  Eigen::Vector2d Project(const Eigen::Vector3d& point_in_camera) const {
    const Eigen::Vector2d undistorted = point_in_camera.head<2>() / point_in_camera.z();
    const Eigen::Vector2d d = Distort(undistorted);
    return {fx * d.x() + cx, fy * d.y() + cy};
  }

  // Pixel -> the ray (X/Z, Y/Z, 1) through it; empty where the distortion has no inverse.
  std::optional<Eigen::Vector3d> Unproject(const Eigen::Vector2d& pixel) const {
    const Eigen::Vector2d distorted((pixel.x() - cx) / fx, (pixel.y() - cy) / fy);
    const std::optional<Eigen::Vector2d> undistorted = Undistort(distorted);
    if (!undistorted) return std::nullopt;
    return Eigen::Vector3d(undistorted->x(), undistorted->y(), 1.0);
  }

  Eigen::Matrix3d K() const {
    Eigen::Matrix3d k;
    k << fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0;
    return k;
  }

 private:
  // The radial part of the model along one axis.
  double RadialMap(double r) const {
    const double r2 = r * r;
    if (model == DistortionModel::kNone) return r;
    if (model == DistortionModel::kPoelman3D) return r / (1.0 + kappa * r2);
    if (model == DistortionModel::kFisheye) {
      const double t = std::atan(r), t2 = t * t;
      return t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))));
    }
    return r * (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)));
  }

  // Whether the radial map grows on [0, r] (sampled: a fold narrower than r/32 would be no lens).
  bool GrowsUpTo(double r) const {
    for (int i = 1; i <= 32; ++i) {
      if (!(RadialSlope(r * i / 32.0) > 0.0)) return false;
    }
    return true;
  }

  // The undistorted radius whose distorted radius is rd, on the monotonic branch.
  std::optional<double> UndistortRadius(double rd) const {
    // Newton from ru = rd converges in a few steps for any real lens; its answer is kept when the
    // map grows all the way to it.
    double ru = rd;
    bool converged = false;
    for (int i = 0; i < 50; ++i) {
      const double slope = RadialSlope(ru);
      if (!(slope > 0.0)) break;
      const double step = (RadialMap(ru) - rd) / slope;
      ru = std::max(ru - step, 0.5 * ru);
      if (std::abs(step) < 1e-15 * (1.0 + ru)) {
        converged = true;
        break;
      }
    }
    if (converged && std::isfinite(ru) && GrowsUpTo(ru)) return ru;
    // Otherwise bisection inside the valid radius, where the map is monotonic.
    double hi = ValidRadius();
    if (!std::isfinite(hi)) hi = 1e6;
    if (!(RadialMap(hi) > rd)) return std::nullopt;
    double lo = 0.0;
    for (int i = 0; i < 200 && hi - lo > 1e-15 * (1.0 + hi); ++i) {
      const double mid = 0.5 * (lo + hi);
      (RadialMap(mid) < rd ? lo : hi) = mid;
    }
    return 0.5 * (lo + hi);
  }

  double RadialSlope(double r) const {
    const double r2 = r * r;
    switch (model) {
      case DistortionModel::kNone: return 1.0;
      case DistortionModel::kPoelman3D: {
        const double d = 1.0 + kappa * r2;
        return d > 0.0 ? (1.0 - kappa * r2) / (d * d) : -1.0;
      }
      case DistortionModel::kBrown: {
        const double r4 = r2 * r2, r6 = r4 * r2;
        const double a = 1.0 + k1 * r2 + k2 * r4 + k3 * r6, b = 1.0 + k4 * r2 + k5 * r4 + k6 * r6;
        if (!(b > 0.0)) return -1.0;
        const double da = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4, db = k4 + 2.0 * k5 * r2 + 3.0 * k6 * r4;
        // d/dr (r a/b) = a/b + 2 r^2 (a' b - a b') / b^2
        return a / b + 2.0 * r2 * (da * b - a * db) / (b * b);
      }
      case DistortionModel::kFisheye: {
        const double t = std::atan(r), t2 = t * t;
        const double dtd_dt = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
        return dtd_dt / (1.0 + r2);
      }
    }
    return 1.0;
  }
};

}  // namespace parasight
