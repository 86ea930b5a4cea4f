#pragma once
// Shared by the tracker's evaluation program and benchmark: the peer tracker (OpenCV's
// goodFeaturesToTrack + calcOpticalFlowPyrLK with a forward-backward check, replenished like ours),
// a common per-frame record of tracks, and the measures the tracker issue asks for.

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <optional>
#include <vector>

#include <Eigen/Dense>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

#include "parasight/capture/frame.h"
#include "parasight/tracking/tracker.h"

namespace parasight::bench {

struct TrackPoint {
  std::uint64_t id;
  double x, y;
  double confidence;
  double residue = 0, min_eigenvalue = 0;
};

// What one tracker produced on one sequence.
struct TrackLog {
  std::vector<std::vector<TrackPoint>> frames;  // alive features after each frame
  std::vector<int> carried;                     // features tracked from the previous frame
  std::vector<double> milliseconds;             // per-frame cost
};

struct PeerOptions {
  int window = 21;
  int max_level = 2;  // 3 pyramid levels
  double max_forward_backward_error = 1.0;
  int min_features = 250;
  int max_features = 300;
  double quality = 0.01;
  double min_distance = 10;
  int block_size = 3;
};

class PeerTracker {
 public:
  explicit PeerTracker(PeerOptions options) : options_(options) {}

  void Track(const cv::Mat& grey, TrackLog* log) {
    const auto start = std::chrono::steady_clock::now();
    std::vector<cv::Point2f> kept;
    std::vector<std::uint64_t> kept_ids;
    if (!previous_.empty() && !points_.empty()) {
      std::vector<cv::Point2f> next, back;
      std::vector<unsigned char> status, back_status;
      std::vector<float> error, back_error;
      const cv::TermCriteria criteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 30, 0.01);
      const cv::Size window(options_.window, options_.window);
      cv::calcOpticalFlowPyrLK(previous_, grey, points_, next, status, error, window, options_.max_level, criteria);
      cv::calcOpticalFlowPyrLK(grey, previous_, next, back, back_status, back_error, window, options_.max_level, criteria);
      for (std::size_t i = 0; i < points_.size(); ++i) {
        const bool inside = next[i].x >= 0 && next[i].y >= 0 && next[i].x < grey.cols && next[i].y < grey.rows;
        if (status[i] && back_status[i] && inside &&
            cv::norm(back[i] - points_[i]) < options_.max_forward_backward_error) {
          kept.push_back(next[i]);
          kept_ids.push_back(ids_[i]);
        }
      }
    }
    const int carried = static_cast<int>(kept.size());
    if (static_cast<int>(kept.size()) < options_.min_features) {
      cv::Mat mask(grey.size(), CV_8UC1, cv::Scalar(255));
      for (const cv::Point2f& p : kept) cv::circle(mask, p, static_cast<int>(options_.min_distance), cv::Scalar(0), -1);
      std::vector<cv::Point2f> corners;
      cv::goodFeaturesToTrack(grey, corners, options_.max_features - static_cast<int>(kept.size()), options_.quality,
                              options_.min_distance, mask, options_.block_size);
      for (const cv::Point2f& c : corners) {
        kept.push_back(c);
        kept_ids.push_back(next_id_++);
      }
    }
    points_ = kept;
    ids_ = kept_ids;
    previous_ = grey.clone();
    log->milliseconds.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
    log->carried.push_back(carried);
    std::vector<TrackPoint> frame;
    for (std::size_t i = 0; i < points_.size(); ++i) frame.push_back({ids_[i], points_[i].x, points_[i].y, 0.0});
    log->frames.push_back(std::move(frame));
  }

 private:
  PeerOptions options_;
  cv::Mat previous_;
  std::vector<cv::Point2f> points_;
  std::vector<std::uint64_t> ids_;
  std::uint64_t next_id_ = 0;
};

inline void Record(const tracking::TrackedFrame& tracked, TrackLog* log) {
  std::vector<TrackPoint> frame;
  for (const tracking::Observation& o : tracked.observations) frame.push_back({o.id.value(), o.x, o.y, o.confidence, o.residue, o.min_eigenvalue});
  log->frames.push_back(std::move(frame));
  log->carried.push_back(tracked.tracked);
  log->milliseconds.push_back(tracked.timings.total_ms);
}

// Track id -> (frame, x, y, confidence), frames in order.
struct TrackObservation {
  int frame;
  double x, y, confidence;
  double residue = 0, min_eigenvalue = 0;
};
inline std::map<std::uint64_t, std::vector<TrackObservation>> TracksOf(const TrackLog& log) {
  std::map<std::uint64_t, std::vector<TrackObservation>> tracks;
  for (std::size_t f = 0; f < log.frames.size(); ++f) {
    for (const TrackPoint& p : log.frames[f]) tracks[p.id].push_back({static_cast<int>(f), p.x, p.y, p.confidence, p.residue, p.min_eigenvalue});
  }
  return tracks;
}

inline double Quantile(std::vector<double> values, double q) {
  if (values.empty()) return std::nan("");
  const auto k = static_cast<std::size_t>(std::clamp(q, 0.0, 1.0) * static_cast<double>(values.size() - 1));
  std::nth_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(k), values.end());
  return values[k];
}

inline double Mean(const std::vector<double>& values) {
  double sum = 0;
  for (double v : values) sum += v;
  return values.empty() ? std::nan("") : sum / static_cast<double>(values.size());
}

// Spearman's rank correlation (average ranks for ties).
inline double Spearman(const std::vector<double>& a, const std::vector<double>& b) {
  auto ranks = [](const std::vector<double>& v) {
    std::vector<std::size_t> order(v.size());
    for (std::size_t i = 0; i < v.size(); ++i) order[i] = i;
    std::sort(order.begin(), order.end(), [&](std::size_t i, std::size_t j) { return v[i] < v[j]; });
    std::vector<double> r(v.size());
    for (std::size_t i = 0; i < order.size();) {
      std::size_t j = i;
      while (j + 1 < order.size() && v[order[j + 1]] == v[order[i]]) ++j;
      for (std::size_t k = i; k <= j; ++k) r[order[k]] = 0.5 * static_cast<double>(i + j);
      i = j + 1;
    }
    return r;
  };
  const std::vector<double> ra = ranks(a), rb = ranks(b);
  const double ma = Mean(ra), mb = Mean(rb);
  double sab = 0, saa = 0, sbb = 0;
  for (std::size_t i = 0; i < ra.size(); ++i) {
    sab += (ra[i] - ma) * (rb[i] - mb);
    saa += (ra[i] - ma) * (ra[i] - ma);
    sbb += (rb[i] - mb) * (rb[i] - mb);
  }
  return sab / std::sqrt(saa * sbb);
}

// Square root of the Sampson error of a correspondence x1 <-> x2 under F (x2^T F x1 = 0), pixels.
inline double SampsonDistance(const Eigen::Matrix3d& F, const Eigen::Vector2d& x1, const Eigen::Vector2d& x2) {
  const Eigen::Vector3d a(x1.x(), x1.y(), 1), b(x2.x(), x2.y(), 1);
  const Eigen::Vector3d Fa = F * a, Ftb = F.transpose() * b;
  const double r = b.dot(Fa);
  return std::abs(r) / std::sqrt(Fa.x() * Fa.x() + Fa.y() * Fa.y() + Ftb.x() * Ftb.x() + Ftb.y() * Ftb.y());
}

// The fundamental matrix mapping image-1 points to epipolar lines in image 2: F = [e2]x P2 P1^+.
inline Eigen::Matrix3d FundamentalFromCameras(const Eigen::Matrix<double, 3, 4>& P1, const Eigen::Matrix<double, 3, 4>& P2) {
  Eigen::JacobiSVD<Eigen::Matrix<double, 3, 4>> svd(P1, Eigen::ComputeFullV);
  const Eigen::Vector4d centre = svd.matrixV().col(3);
  const Eigen::Vector3d e2 = P2 * centre;
  Eigen::Matrix3d ex;
  ex << 0, -e2.z(), e2.y(), e2.z(), 0, -e2.x(), -e2.y(), e2.x(), 0;
  const Eigen::Matrix<double, 4, 3> pinv = P1.transpose() * (P1 * P1.transpose()).inverse();
  return ex * P2 * pinv;
}

}  // namespace parasight::bench
