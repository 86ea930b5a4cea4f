// The tracker against its peer, on the same frames in the same run (the tracker issue's figures):
//   synthetic  object and terrain with handheld shake and 0.5 px noise: error against the projection
//              of each feature's ground-truth 3D point, drift, track lengths, Spearman(gamma, error)
//   large      shake that moves features 30-60 px between frames: share of features kept per frame
//   hotel      features alive in every frame (target: at least 250)
//   dinosaur   mean track length, Sampson distance to the epipolar geometry of cameras.txt
//   speed      per-frame cost at 640x480 with 300 features, as a ratio to the peer
//   seeds      the synthetic comparison over seeds 1-5 at twice the frames: means and ranges
// Usage: bench_tracking_eval [--quick] [--only NAME] [--frames N]
// Environment: PARASIGHT_EVAL_SET / PARASIGHT_EVAL_PEER="name=value,..." override a few options
// (experiments), PARASIGHT_EVAL_SEED the synthetic sequences' seed (default 3), PARASIGHT_EVAL_VERBOSE
// adds loss reasons and timings, PARASIGHT_EVAL_DUMP and PARASIGHT_EVAL_TRACKS write observations
// and tracks for analysis.

#include <cstdio>
#include <cstring>
#include <fstream>
#include <set>
#include <sstream>
#include <string>

#include "parasight/common/allocation.h"
#include "parasight/capture/open_source.h"
#include "support/test_data.h"
#include "tracking_support.h"

namespace {

using namespace parasight;
using namespace parasight::bench;

struct Sequence {
  std::vector<capture::Frame> frames;
};

Sequence Load(const std::string& uri, int max_frames) {
  Sequence s;
  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(uri);
  if (!source.ok()) {
    std::fprintf(stderr, "%s: %s\n", uri.c_str(), source.status().ToString().c_str());
    return s;
  }
  (void)(*source)->Start();
  while (static_cast<int>(s.frames.size()) < max_frames) {
    Expected<capture::Frame> frame = (*source)->Next(std::chrono::milliseconds(5000));
    if (!frame.ok()) break;
    s.frames.push_back(std::move(*frame));
  }
  return s;
}

// Where a ground-truth point projects in a frame, and whether it is seen there: on a pixel of the
// image (and at least `border` pixels in, when given) and not behind the frame's depth map (a 2 %
// margin).
struct Projection {
  Eigen::Vector2d at = Eigen::Vector2d::Zero();
  bool in_image = false;
  bool visible = false;
};
Projection Project(const capture::GroundTruth& gt, const Eigen::Vector3d& point, double border = 0) {
  Projection p;
  const std::optional<Eigen::Vector2d> q = gt.Project(point);
  if (!q) return p;
  p.at = *q;
  const int c = static_cast<int>(std::lround(q->x()));
  const int r = static_cast<int>(std::lround(q->y()));
  p.in_image = c >= 0 && r >= 0 && c < gt.depth.cols && r < gt.depth.rows &&
               (border <= 0 || (q->x() >= border && q->y() >= border && q->x() <= gt.depth.cols - 1 - border &&
                                q->y() <= gt.depth.rows - 1 - border));
  if (!p.in_image) return p;
  const float seen = gt.depth.at<float>(r, c);
  p.visible = !(std::isfinite(seen) && seen < (gt.cam_from_world * point).z() * 0.98);
  return p;
}

// Calls `apply(name, value)` for each "name=value" of a comma-separated environment variable.
template <typename Apply>
void ForEachOverride(const char* variable, Apply apply) {
  const char* text = std::getenv(variable);
  if (text == nullptr) return;
  std::istringstream in(text);
  for (std::string item; std::getline(in, item, ',');) {
    const auto eq = item.find('=');
    if (eq != std::string::npos) apply(item.substr(0, eq), std::stod(item.substr(eq + 1)));
  }
}

// Experiment overrides: PARASIGHT_EVAL_SET="name=value,name=value" for a few options.
tracking::TrackerOptions WithOverrides(tracking::TrackerOptions options) {
  ForEachOverride("PARASIGHT_EVAL_SET", [&](const std::string& key, double v) {
    if (key == "residue") options.max_residue_rms = v;
    else if (key == "eigen") options.min_eigenvalue_per_pixel = v;
    else if (key == "fb") options.max_forward_backward_error = v;
    else if (key == "window") options.window = static_cast<int>(v);
    else if (key == "levels") options.pyramid_levels = static_cast<int>(v);
    else if (key == "k") options.flow.k = v;
    else if (key == "spacing") options.flow.grid_spacing = static_cast<int>(v);
    else if (key == "flow_window") options.flow.window = static_cast<int>(v);
    else if (key == "finest") options.flow.finest_level = static_cast<int>(v);
    else if (key == "own") options.refine_own_window_below_flow = v != 0;
    else if (key == "flow_iterations") options.flow.lk.max_iterations = static_cast<int>(v);
    else if (key == "flow_normalise") options.flow.lk.normalise_brightness = v != 0;
    else if (key == "flow_epsilon") options.flow.lk.epsilon = v;
    else if (key == "iterations") options.lk.max_iterations = static_cast<int>(v);
    else if (key == "epsilon") options.lk.epsilon = v;
    else if (key == "merge") options.merge_distance = v;
    else if (key == "distance") options.detector.min_distance = v;
    else if (key == "quality") options.detector.relative_threshold = v;
    else if (key == "align") options.align_to_reference = v != 0;
    else if (key == "affine_epsilon") options.affine.epsilon = v;
    else if (key == "affine_iterations") options.affine.max_iterations = static_cast<int>(v);
    else if (key == "ref_residue") options.max_reference_residue_rms = v;
    else if (key == "ref_correction") options.max_reference_correction = v;
    else if (key == "ref_distortion") options.max_reference_distortion = v;
    else if (key == "retry") options.retry_with_pyramidal_lk = v != 0;
    else if (key == "grid") options.detector.grid = static_cast<int>(v);
    else if (key == "cell_share") options.detector.cell_share = v;
    else if (key == "lifetime") options.detector.lifetime_horizon = v;
    else if (key == "edge_margin") options.detector.edge_margin_without_motion = v;
    else if (key == "hazard_frames") options.loss_hazard_frames = static_cast<int>(v);
    else if (key == "score_window") options.detector.score_window = static_cast<int>(v);
    else if (key == "normalise") options.lk.normalise_brightness = options.flow.lk.normalise_brightness = v != 0;
    else if (key == "pyramidal") options.initialisation = v != 0 ? tracking::MotionInitialisation::kPyramidalLk : options.initialisation;
    else std::fprintf(stderr, "unknown override %s\n", key.c_str());
  });
  return options;
}

TrackLog RunOurs(const Sequence& s, const tracking::TrackerOptions& base) {
  const tracking::TrackerOptions options = WithOverrides(base);
  tracking::Tracker tracker(options);
  TrackLog log;
  std::map<std::string, int> reasons;
  std::map<std::uint64_t, std::string> reason_of;
  tracking::TrackerTimings sum;
  long aligned = 0, renewed = 0;
  for (const capture::Frame& f : s.frames) {
    const tracking::TrackedFrame tracked = tracker.Track(f.grey, f.id, f.device_time);
    sum += tracked.timings;
    aligned += tracked.aligned;
    renewed += tracked.renewed;
    for (const tracking::LostFeature& l : tracked.lost) {
      ++reasons[tracking::LossReasonName(l.reason)];
      reason_of[l.id.value()] = tracking::LossReasonName(l.reason);
    }
    Record(tracked, &log);
  }
  if (std::getenv("PARASIGHT_EVAL_VERBOSE") != nullptr) {
    std::printf("    (ours lost:");
    for (const auto& [why, n] : reasons) std::printf(" %s %d", why.c_str(), n);
    std::map<std::string, int> inside;
    const int w = s.frames.front().grey.cols, h = s.frames.front().grey.rows;
    for (const auto& [id, obs] : TracksOf(log)) {
      const TrackObservation& o = obs.back();
      if (o.frame + 1 < static_cast<int>(s.frames.size()) && o.x > 20 && o.y > 20 && o.x < w - 20 && o.y < h - 20) {
        ++inside[reason_of.count(id) ? reason_of[id] : "?"];
      }
    }
    std::printf(" | inside:");
    for (const auto& [why, n] : inside) std::printf(" %s %d", why.c_str(), n);
    std::map<std::string, std::vector<double>> border_of;
    for (const auto& [id, obs] : TracksOf(log)) {
      const TrackObservation& o = obs.back();
      if (o.frame + 1 >= static_cast<int>(s.frames.size())) continue;
      border_of[reason_of.count(id) ? reason_of[id] : "?"].push_back(std::min(std::min(o.x, w - 1 - o.x), std::min(o.y, h - 1 - o.y)));
    }
    if (s.frames.front().ground_truth) {
      // Why inside losses happened: was the feature's ground-truth point still visible next frame?
      std::map<std::string, std::pair<int, int>> visible;  // reason -> (visible, hidden or gone)
      std::vector<double> last_errors;
      std::vector<int> reappear;
      for (const auto& [id, obs] : TracksOf(log)) {
        const TrackObservation& o = obs.back();
        if (o.frame + 1 >= static_cast<int>(s.frames.size()) || o.x <= 20 || o.y <= 20 || o.x >= w - 20 || o.y >= h - 20) continue;
        const capture::GroundTruth& birth = *s.frames[static_cast<std::size_t>(obs.front().frame)].ground_truth;
        const std::optional<Eigen::Vector3d> point = birth.LiftByRay({obs.front().x, obs.front().y});
        if (!point) continue;
        const capture::GroundTruth& at = *s.frames[static_cast<std::size_t>(o.frame)].ground_truth;
        const capture::GroundTruth& next = *s.frames[static_cast<std::size_t>(o.frame + 1)].ground_truth;
        auto seen = [&](const capture::GroundTruth& gt) { return Project(gt, *point).visible; };
        auto& counts = visible[reason_of.count(id) ? reason_of[id] : "?"];
        const bool visible_next = seen(next);
        if (visible_next) ++counts.first; else ++counts.second;
        if (!visible_next) {
          int back = -1;
          for (std::size_t k = static_cast<std::size_t>(o.frame) + 2; k < s.frames.size(); ++k) {
            if (seen(*s.frames[k].ground_truth)) { back = static_cast<int>(k) - o.frame; break; }
          }
          reappear.push_back(back);
        }
        if (const std::optional<Eigen::Vector2d> q = at.Project(*point)) last_errors.push_back(std::hypot(q->x() - o.x, q->y() - o.y));
      }
      std::printf(" | inside, point visible/hidden next frame:");
      for (const auto& [why, c] : visible) std::printf(" %s %d/%d", why.c_str(), c.first, c.second);
      std::printf(" (last error median %.2f px) reappear after:", Quantile(last_errors, 0.5));
      for (int r : reappear) std::printf(" %d", r);
    }
    std::printf(" | border distance median/p90:");
    for (auto& [why, d] : border_of) std::printf(" %s %.1f/%.1f", why.c_str(), Quantile(d, 0.5), Quantile(d, 0.9));
    const double n = static_cast<double>(s.frames.size());
    std::printf(") aligned %ld renewed %ld; ms/frame: pyramid %.2f init %.2f refine %.2f fb %.2f align %.2f detect %.2f total %.2f\n",
                aligned, renewed, sum.pyramid_ms / n, sum.initialisation_ms / n, sum.refinement_ms / n,
                sum.forward_backward_ms / n, sum.alignment_ms / n, sum.detection_ms / n, sum.total_ms / n);
  }
  return log;
}

PeerOptions WithPeerOverrides(PeerOptions options) {
  ForEachOverride("PARASIGHT_EVAL_PEER", [&](const std::string& key, double v) {
    if (key == "distance") options.min_distance = v;
    else if (key == "block") options.block_size = static_cast<int>(v);
    else if (key == "quality") options.quality = v;
    else if (key == "window") options.window = static_cast<int>(v);
    else std::fprintf(stderr, "unknown peer override %s\n", key.c_str());
  });
  return options;
}

TrackLog RunPeer(const Sequence& s, const PeerOptions& base) {
  PeerTracker tracker(WithPeerOverrides(base));
  TrackLog log;
  for (const capture::Frame& f : s.frames) tracker.Track(f.grey, &log);
  return log;
}

struct LengthStats {
  double mean = 0, median = 0, p90 = 0;
  std::size_t tracks = 0;
};
LengthStats Lengths(const TrackLog& log) {
  std::vector<double> lengths;
  for (const auto& [id, obs] : TracksOf(log)) lengths.push_back(static_cast<double>(obs.size()));
  return {Mean(lengths), Quantile(lengths, 0.5), Quantile(lengths, 0.9), lengths.size()};
}

struct GroundTruthStats {
  double median = 0, p90 = 0, drift_share = 0, spearman = 0;
  // Mean number of frames a track follows its ground-truth point before it is first more than
  // 2 px off (all its frames when never): the length of the part of a track that is right.
  double mean_length_within_2px = 0;
  // The same, but a track also stops being right at the first frame its point is hidden (a track
  // that carries on there follows the occluder; the measure above skips hidden frames).
  double mean_length_on_point = 0;
  // Share of the observations after a track's first (inside the image) whose point is hidden
  // there: the track is on whatever hides it.
  double hidden_share = 0;
  std::size_t measured = 0;
};

// Error of every observation after a track's first against the projection of the 3D point the
// track started on; observations whose point is hidden in that frame are left out.
GroundTruthStats AgainstGroundTruth(const Sequence& s, const TrackLog& log) {
  GroundTruthStats stats;
  std::vector<double> errors, confidences;
  std::size_t tracks = 0, drifted = 0;
  std::vector<double> right_lengths, on_point_lengths;
  std::size_t hidden = 0, in_image = 0;
  // PARASIGHT_EVAL_DUMP: our observations only (the peer's carry no eigenvalue).
  const char* dump_path = std::getenv("PARASIGHT_EVAL_DUMP");
  const bool ours = !log.frames.empty() && !log.frames.front().empty() && log.frames.front().front().min_eigenvalue > 0;
  FILE* dump = dump_path != nullptr && ours ? std::fopen(dump_path, "a") : nullptr;
  for (const auto& [id, obs] : TracksOf(log)) {
    if (obs.size() < 2) continue;
    const capture::GroundTruth& birth = *s.frames[static_cast<std::size_t>(obs.front().frame)].ground_truth;
    const std::optional<Eigen::Vector3d> point = birth.LiftByRay({obs.front().x, obs.front().y});
    if (!point) continue;
    bool drift = false;
    bool any = false;
    std::size_t right = obs.size();
    std::size_t on_point = obs.size();
    auto off_point = [&](std::size_t k) { on_point = std::min(on_point, k); };
    for (std::size_t k = 1; k < obs.size(); ++k) {
      const Projection projected = Project(*s.frames[static_cast<std::size_t>(obs[k].frame)].ground_truth, *point);
      if (!projected.in_image) continue;
      ++in_image;
      if (!projected.visible) {  // hidden behind something
        ++hidden;
        off_point(k);
        continue;
      }
      const double e = std::hypot(obs[k].x - projected.at.x(), obs[k].y - projected.at.y());
      errors.push_back(e);
      confidences.push_back(obs[k].confidence);
      if (dump != nullptr) std::fprintf(dump, "%llu,%d,%d,%.3f,%.3f,%.6g,%.6g,%.6g,%.5f\n", static_cast<unsigned long long>(id), obs[k].frame, static_cast<int>(k), obs[k].x, obs[k].y, obs[k].confidence, obs[k].residue, obs[k].min_eigenvalue, e);
      any = true;
      if (e > 2.0 && !drift) right = k;
      if (e > 2.0) off_point(k);
      if (e > 2.0) drift = true;
    }
    if (any) {
      ++tracks;
      drifted += drift;
      right_lengths.push_back(static_cast<double>(right));
      on_point_lengths.push_back(static_cast<double>(on_point));
    }
  }
  if (dump != nullptr) std::fclose(dump);
  stats.median = Quantile(errors, 0.5);
  stats.p90 = Quantile(errors, 0.9);
  stats.drift_share = tracks ? static_cast<double>(drifted) / static_cast<double>(tracks) : 0;
  stats.measured = errors.size();
  stats.spearman = Spearman(confidences, errors);
  stats.mean_length_within_2px = Mean(right_lengths);
  stats.mean_length_on_point = Mean(on_point_lengths);
  stats.hidden_share = in_image ? static_cast<double>(hidden) / static_cast<double>(in_image) : 0;
  return stats;
}

struct KeptStats {
  double mean = 0, min = 1;
};
KeptStats Kept(const TrackLog& log) {
  KeptStats k;
  std::vector<double> shares;
  for (std::size_t f = 1; f < log.frames.size(); ++f) {
    if (log.frames[f - 1].empty()) continue;
    const double share = static_cast<double>(log.carried[f]) / static_cast<double>(log.frames[f - 1].size());
    shares.push_back(share);
    k.min = std::min(k.min, share);
  }
  k.mean = Mean(shares);
  return k;
}

// Share of features kept among those that stayed trackable: alive in frame f-1, and whose 3D point
// (lifted from the tracked position) projects into frame f inside the image and unoccluded.
KeptStats KeptTrackable(const Sequence& s, const TrackLog& log) {
  KeptStats k;
  std::vector<double> shares;
  for (std::size_t f = 1; f < log.frames.size(); ++f) {
    const capture::GroundTruth& before = *s.frames[f - 1].ground_truth;
    const capture::GroundTruth& after = *s.frames[f].ground_truth;
    std::set<std::uint64_t> now;
    for (const TrackPoint& p : log.frames[f]) now.insert(p.id);
    int trackable = 0, kept = 0;
    for (const TrackPoint& p : log.frames[f - 1]) {
      const std::optional<Eigen::Vector3d> point = before.LiftByRay({p.x, p.y});
      if (!point) continue;
      if (!Project(after, *point, 8).visible) continue;
      ++trackable;
      kept += now.count(p.id) != 0;
    }
    if (trackable == 0) continue;
    const double share = static_cast<double>(kept) / trackable;
    shares.push_back(share);
    k.min = std::min(k.min, share);
  }
  k.mean = Mean(shares);
  return k;
}

// Median image motion of ground-truth points between consecutive frames, pixels.
double MedianMotion(const Sequence& s) {
  std::vector<double> motion;
  for (std::size_t f = 1; f < s.frames.size(); ++f) {
    const capture::GroundTruth& a = *s.frames[f - 1].ground_truth;
    const capture::GroundTruth& b = *s.frames[f].ground_truth;
    for (int y = 40; y < a.depth.rows; y += 80) {
      for (int x = 40; x < a.depth.cols; x += 80) {
        const std::optional<Eigen::Vector3d> p = a.LiftByDepth(x, y);
        if (!p) continue;
        const std::optional<Eigen::Vector2d> q = b.Project(*p);
        if (q) motion.push_back(std::hypot(q->x() - x, q->y() - y));
      }
    }
  }
  return Quantile(motion, 0.5);
}

int MinAlive(const TrackLog& log) {
  int m = 1 << 30;
  for (const auto& f : log.frames) m = std::min(m, static_cast<int>(f.size()));
  return m;
}

// Tracks that ended before the last frame well inside the image (not by leaving the view).
int EndedInside(const TrackLog& log, int width, int height) {
  int ended = 0;
  const int last = static_cast<int>(log.frames.size()) - 1;
  for (const auto& [id, obs] : TracksOf(log)) {
    const TrackObservation& o = obs.back();
    if (o.frame < last && o.x > 20 && o.y > 20 && o.x < width - 20 && o.y < height - 20) ++ended;
  }
  return ended;
}

void PrintLengths(const char* who, const TrackLog& log, int width = 640, int height = 480) {
  const LengthStats l = Lengths(log);
  std::printf("    %-22s tracks %5zu  length mean %6.2f  median %5.1f  p90 %5.1f  alive min %3d  lost inside %d\n", who,
              l.tracks, l.mean, l.median, l.p90, MinAlive(log), EndedInside(log, width, height));
  if (std::getenv("PARASIGHT_EVAL_VERBOSE") != nullptr && !log.frames.empty()) {
    std::set<std::uint64_t> first;
    for (const TrackPoint& p : log.frames.front()) first.insert(p.id);
    std::printf("    %-22s first-frame features alive at 25%%/50%%/75%%/100%%:", "");
    for (double q : {0.25, 0.5, 0.75, 1.0}) {
      const auto f = static_cast<std::size_t>(q * static_cast<double>(log.frames.size() - 1));
      int alive = 0;
      for (const TrackPoint& p : log.frames[f]) alive += first.count(p.id) != 0;
      std::printf(" %d", alive);
    }
    double edge = 0;
    int ended = 0;
    for (const auto& [id, obs] : TracksOf(log)) {
      const TrackObservation& o = obs.back();
      if (o.frame + 1 >= static_cast<int>(log.frames.size())) continue;
      edge += std::min(std::min(o.x, width - 1 - o.x), std::min(o.y, height - 1 - o.y));
      ++ended;
    }
    double mx = 0, my = 0;
    for (const TrackPoint& p : log.frames.front()) {
      mx += p.x;
      my += p.y;
    }
    const double count = static_cast<double>(log.frames.front().size());
    std::printf("; ended tracks' last distance to the border %.1f px; first features' mean position (%.0f, %.0f)\n",
                ended ? edge / ended : 0.0, mx / count, my / count);
  }
}

// PARASIGHT_EVAL_TRACKS=PREFIX: each run's tracks as PREFIX-SCENE-WHO.txt, one line per track
// with its frame, x, y triples (for analysis outside the benchmark).
void WriteTrackLog(const TrackLog& log, const std::string& scene, const std::string& who) {
  const char* prefix = std::getenv("PARASIGHT_EVAL_TRACKS");
  if (prefix == nullptr) return;
  std::ofstream out(std::string(prefix) + "-" + scene + "-" + who + ".txt");
  for (const auto& [id, obs] : TracksOf(log)) {
    out << id;
    for (const TrackObservation& o : obs) out << ' ' << o.frame << ' ' << o.x << ' ' << o.y;
    out << '\n';
  }
}

// The synthetic comparison's sequences: handheld shake 2, 0.5 grey levels of noise.
std::string SyntheticUri(const std::string& scene, const std::string& seed, int frames) {
  return "synthetic:" + scene + "?noise=0.5&shake=2&seed=" + seed + "&frames=" + std::to_string(frames);
}

void Synthetic(int frames) {
  std::printf("synthetic (noise 0.5, shake 2, %d frames)\n", frames);
  for (const char* scene : {"object", "terrain"}) {
    const char* seed = std::getenv("PARASIGHT_EVAL_SEED");
    const Sequence s = Load(SyntheticUri(scene, seed ? seed : "3", frames), frames);
    const TrackLog ours = RunOurs(s, {});
    const TrackLog peer = RunPeer(s, {});
    // Ours with the peer's ranking (3x3 windows, no grid): the same first features as the peer, so
    // that the difference in length is the tracking's, not the placement's.
    tracking::TrackerOptions peer_ranking;
    peer_ranking.detector.score_window = 3;
    peer_ranking.detector.grid = 0;
    const TrackLog ours_peer_ranking = RunOurs(s, peer_ranking);
    tracking::TrackerOptions no_spread;
    no_spread.detector.grid = 0;
    const TrackLog ours_no_spread = RunOurs(s, no_spread);
    WriteTrackLog(ours, scene, "ours");
    WriteTrackLog(peer, scene, "peer");
    std::printf("  %s: median image motion %.1f px/frame\n", scene, MedianMotion(s));
    for (auto [who, log] : {std::pair<const char*, const TrackLog*>{"ours", &ours},
                            {"ours, peer's ranking", &ours_peer_ranking}, {"ours without the spread", &ours_no_spread},
                            {"peer 21x21 L3", &peer}}) {
      const GroundTruthStats g = AgainstGroundTruth(s, *log);
      PrintLengths(who, *log);
      std::printf("    %-22s error median %.3f px  p90 %.3f px  drift>2px %.1f%% of tracks  (%zu obs)  length within 2 px %.2f"
                  "  on its visible point %.2f  on hidden points %.1f%% of obs",
                  "", g.median, g.p90, 100 * g.drift_share, g.measured, g.mean_length_within_2px, g.mean_length_on_point,
                  100 * g.hidden_share);
      if (log != &peer) std::printf("  spearman(gamma, error) %.3f", g.spearman);
      std::printf("\n");
    }
  }
}

// The synthetic comparison over several seeds (paths, shakes and noise) and longer sequences:
// a track's length over a short sequence moves in steps (each replenishment adds about 50
// tracks), so one seed of 150 frames says little about a difference of a few frames.
void SyntheticSeeds(int frames, int seeds) {
  std::printf("synthetic over seeds 1-%d (noise 0.5, shake 2, %d frames): mean over the seeds [range]\n", seeds, frames);
  struct Row {
    std::vector<double> tracks, length, on_point, error, drift, hidden, spearman;
  };
  for (const char* scene : {"object", "terrain"}) {
    Row ours_row, peer_row;
    for (int seed = 1; seed <= seeds; ++seed) {
      const Sequence s = Load(SyntheticUri(scene, std::to_string(seed), frames), frames);
      if (s.frames.empty()) return;
      const TrackLog ours = RunOurs(s, {});
      const TrackLog peer = RunPeer(s, {});
      for (auto [log, row] : {std::pair<const TrackLog*, Row*>{&ours, &ours_row}, {&peer, &peer_row}}) {
        const LengthStats l = Lengths(*log);
        const GroundTruthStats g = AgainstGroundTruth(s, *log);
        row->tracks.push_back(static_cast<double>(l.tracks));
        row->length.push_back(l.mean);
        row->on_point.push_back(g.mean_length_on_point);
        row->error.push_back(g.median);
        row->drift.push_back(100 * g.drift_share);
        row->hidden.push_back(100 * g.hidden_share);
        row->spearman.push_back(g.spearman);
      }
    }
    auto range = [](const std::vector<double>& v, const char* format) {
      char buffer[96];
      const auto [lo, hi] = std::minmax_element(v.begin(), v.end());
      std::string f = std::string(format) + " [" + format + "-" + format + "]";
      std::snprintf(buffer, sizeof buffer, f.c_str(), Mean(v), *lo, *hi);
      return std::string(buffer);
    };
    std::printf("  %s\n", scene);
    for (auto [who, row] : {std::pair<const char*, const Row*>{"ours", &ours_row}, {"peer 21x21 L3", &peer_row}}) {
      std::printf("    %-14s tracks %s  length %s  on its visible point %s  error median %s px  drift>2px %s%%"
                  "  on hidden points %s%%",
                  who, range(row->tracks, "%.0f").c_str(), range(row->length, "%.1f").c_str(),
                  range(row->on_point, "%.1f").c_str(), range(row->error, "%.3f").c_str(),
                  range(row->drift, "%.1f").c_str(), range(row->hidden, "%.1f").c_str());
      if (row == &ours_row) std::printf("  spearman %s", range(row->spearman, "%.3f").c_str());
      std::printf("\n");
    }
  }
}

void LargeMotion(int frames) {
  // A handheld camera shaken hard (mostly pan and tilt) and sampled at 4 fps: about 34 px median
  // motion between frames, 30-60 px for most features.
  const char* override_uri = std::getenv("PARASIGHT_EVAL_LARGE_URI");
  const std::string uri = override_uri ? override_uri : "synthetic:object?noise=0.5&shake=14&fps=4&roll=0.3&seed=5";
  std::printf("large motion (%s)\n", uri.c_str());
  const Sequence s = Load(uri + "&frames=" + std::to_string(frames), frames);
  std::printf("  median image motion %.1f px/frame\n", MedianMotion(s));
  const TrackLog ours = RunOurs(s, {});
  if (std::getenv("PARASIGHT_EVAL_VERBOSE") != nullptr) {
    std::printf("    per frame (motion px: ours kept %%):");
    for (std::size_t f = 1; f < s.frames.size(); ++f) {
      Sequence pair;
      pair.frames = {s.frames[f - 1], s.frames[f]};
      std::printf(" %.0f:%.0f", MedianMotion(pair),
                  100.0 * ours.carried[f] / std::max<std::size_t>(1, ours.frames[f - 1].size()));
    }
    std::printf("\n");
  }
  tracking::TrackerOptions pyramidal;
  pyramidal.initialisation = tracking::MotionInitialisation::kPyramidalLk;
  const TrackLog ours_pyr = RunOurs(s, pyramidal);
  const TrackLog peer = RunPeer(s, {});
  PeerOptions peer5;
  peer5.max_level = 4;
  const TrackLog peer_l5 = RunPeer(s, peer5);
  for (auto [who, log] : {std::pair<const char*, const TrackLog*>{"ours (sparse flow)", &ours},
                          {"ours (pyramidal LK)", &ours_pyr}, {"peer 21x21 L3", &peer}, {"peer 21x21 L5", &peer_l5}}) {
    const KeptStats k = Kept(*log);
    const KeptStats t = KeptTrackable(s, *log);
    const GroundTruthStats g = AgainstGroundTruth(s, *log);
    std::printf("    %-22s kept per frame mean %5.1f%%  min %5.1f%%; of those still in view mean %5.1f%%  min %5.1f%%;"
                "  error median %.3f px  drift %.1f%%\n",
                who, 100 * k.mean, 100 * k.min, 100 * t.mean, 100 * t.min, g.median, 100 * g.drift_share);
  }
}

void Hotel() {
  const std::string path = parasight::testing::SharedDataPath("hotel");
  if (path.empty()) {
    std::printf("hotel: ../shared/data/hotel is absent, skipped\n");
    return;
  }
  const Sequence s = Load("replay:" + path, 1000);
  std::printf("hotel (%zu frames)\n", s.frames.size());
  const TrackLog ours = RunOurs(s, {});
  const TrackLog peer = RunPeer(s, {});
  PrintLengths("ours", ours);
  PrintLengths("peer 21x21 L3", peer);
}

std::vector<Eigen::Matrix<double, 3, 4>> ReadCameras(const std::string& path) {
  std::vector<Eigen::Matrix<double, 3, 4>> cameras;
  std::ifstream in(path);
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    int index;
    fields >> index;
    Eigen::Matrix<double, 3, 4> P;
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 4; ++c) fields >> P(r, c);
    }
    cameras.push_back(P);
  }
  return cameras;
}

struct EpipolarStats {
  double median = 0, p90 = 0;
  std::size_t pairs = 0;
};
EpipolarStats Epipolar(const TrackLog& log, const std::vector<Eigen::Matrix<double, 3, 4>>& cameras) {
  std::vector<double> distances;
  for (const auto& [id, obs] : TracksOf(log)) {
    for (std::size_t k = 1; k < obs.size(); ++k) {
      const auto a = static_cast<std::size_t>(obs[k - 1].frame);
      const auto b = static_cast<std::size_t>(obs[k].frame);
      const Eigen::Matrix3d F = FundamentalFromCameras(cameras[a], cameras[b]);
      distances.push_back(SampsonDistance(F, {obs[k - 1].x, obs[k - 1].y}, {obs[k].x, obs[k].y}));
    }
  }
  return {Quantile(distances, 0.5), Quantile(distances, 0.9), distances.size()};
}

TrackLog ReadPublishedTracks(const std::string& path) {
  TrackLog log;
  std::ifstream in(path);
  std::uint64_t id = 0;
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::string xs, ys;
    for (std::size_t f = 0; fields >> xs >> ys; ++f) {
      if (log.frames.size() <= f) log.frames.resize(f + 1);
      if (xs != "nan") log.frames[f].push_back({id, std::stod(xs), std::stod(ys), 0});
    }
    ++id;
  }
  log.carried.assign(log.frames.size(), 0);
  return log;
}

void Dinosaur() {
  const std::string path = parasight::testing::SharedDataPath("dinosaur");
  if (path.empty()) {
    std::printf("dinosaur: ../shared/data/dinosaur is absent, skipped\n");
    return;
  }
  const Sequence s = Load("replay:" + path, 1000);
  const auto cameras = ReadCameras(path + "/cameras.txt");
  std::printf("dinosaur (%zu frames)\n", s.frames.size());
  const TrackLog ours = RunOurs(s, {});
  const TrackLog peer = RunPeer(s, {});
  const TrackLog published = ReadPublishedTracks(path + "/tracks.txt");
  for (auto [who, log] : {std::pair<const char*, const TrackLog*>{"ours", &ours}, {"peer 21x21 L3", &peer},
                          {"published tracks", &published}}) {
    const LengthStats l = Lengths(*log);
    const EpipolarStats e = Epipolar(*log, cameras);
    std::printf("    %-22s tracks %5zu  length mean %5.2f  sampson median %.3f px  p90 %.3f px  (%zu pairs)\n", who,
                l.tracks, l.mean, e.median, e.p90, e.pairs);
  }
  // At half size (2x2 area average): pixel centres map as x/2 - 1/4, so the cameras are scaled so.
  Sequence half;
  for (const capture::Frame& frame : s.frames) {
    capture::Frame small = frame;
    cv::resize(frame.grey, small.grey, cv::Size(frame.grey.cols / 2, frame.grey.rows / 2), 0, 0, cv::INTER_AREA);
    half.frames.push_back(std::move(small));
  }
  Eigen::Matrix3d to_half;
  to_half << 0.5, 0, -0.25, 0, 0.5, -0.25, 0, 0, 1;
  std::vector<Eigen::Matrix<double, 3, 4>> half_cameras;
  for (const auto& P : cameras) half_cameras.push_back(to_half * P);
  std::printf("dinosaur at half size (%dx%d)\n", half.frames.front().grey.cols, half.frames.front().grey.rows);
  const TrackLog ours_half = RunOurs(half, {});
  const TrackLog peer_half = RunPeer(half, {});
  for (auto [who, log] : {std::pair<const char*, const TrackLog*>{"ours", &ours_half}, {"peer 21x21 L3", &peer_half}}) {
    const LengthStats l = Lengths(*log);
    const EpipolarStats e = Epipolar(*log, half_cameras);
    std::printf("    %-22s tracks %5zu  length mean %5.2f  sampson median %.3f px  p90 %.3f px  (%zu pairs)\n", who,
                l.tracks, l.mean, e.median, e.p90, e.pairs);
  }
}

// `threads` 0: OpenCV's default (its parallel_for spreads the peer's calcOpticalFlowPyrLK, corner
// detection and pyramids over the cores); 1: every OpenCV call on one thread, as our tracker is
// (parasightd gives the tracker one thread of its own).
void SpeedWithThreads(const Sequence& s, int frames, int threads) {
  const int previous_threads = cv::getNumThreads();
  if (threads > 0) cv::setNumThreads(threads);
  const tracking::TrackerOptions ours_options = WithOverrides({});
  PeerOptions same;
  same.window = ours_options.window;
  same.max_level = ours_options.pyramid_levels - 1;
  std::printf("speed (640x480, %d frames, min/max features 250/300), OpenCV threads: %s\n", frames,
              (threads > 0 ? std::to_string(threads) : std::to_string(cv::getNumThreads()) + " (default)").c_str());
  // Alternate the runs so both see the same machine load; the ratio is taken per round (the two
  // runs of a round are seconds apart) and its median reported.
  std::vector<double> ours_ms, peer_ms, peer_ref_ms, ratio, ratio_ref;
  for (int round = 0; round < 5; ++round) {
    ours_ms.push_back(Mean(RunOurs(s, ours_options).milliseconds));
    peer_ms.push_back(Mean(RunPeer(s, same).milliseconds));
    peer_ref_ms.push_back(Mean(RunPeer(s, {}).milliseconds));
    ratio.push_back(ours_ms.back() / peer_ms.back());
    ratio_ref.push_back(ours_ms.back() / peer_ref_ms.back());
  }
  std::printf("    ours %.2f ms/frame  peer (window %d, %d levels) %.2f ms/frame  ratio %.2f (rounds %.2f..%.2f)\n",
              Quantile(ours_ms, 0.5), same.window, same.max_level + 1, Quantile(peer_ms, 0.5), Quantile(ratio, 0.5),
              *std::min_element(ratio.begin(), ratio.end()), *std::max_element(ratio.begin(), ratio.end()));
  std::printf("    peer reference (21x21, 3 levels) %.2f ms/frame  ratio %.2f\n", Quantile(peer_ref_ms, 0.5),
              Quantile(ratio_ref, 0.5));
  cv::setNumThreads(previous_threads);
}

void Speed(int frames) {
  const Sequence s = Load("synthetic:object?noise=0.5&shake=2&seed=9&frames=" + std::to_string(frames), frames);
  for (int threads : {0, 1}) SpeedWithThreads(s, frames, threads);
}

}  // namespace

int main(int argc, char** argv) {
  parasight::RecycleLargeAllocations();  // as parasight and parasightd do: the timings are theirs
  bool quick = false;
  std::string only;
  int frames = 150;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--quick") == 0) quick = true;
    else if (std::strcmp(argv[i], "--only") == 0 && i + 1 < argc) only = argv[++i];
    else if (std::strcmp(argv[i], "--frames") == 0 && i + 1 < argc) frames = std::atoi(argv[++i]);
    else {
      std::fprintf(stderr, "usage: %s [--quick] [--only synthetic|seeds|large|hotel|dinosaur|speed] [--frames N]\n",
                   argv[0]);
      return 2;
    }
  }
  if (quick) frames = 12;
  auto want = [&](const char* name) { return only.empty() || only == name; };
  if (want("synthetic")) Synthetic(frames);
  if (!quick && want("seeds")) SyntheticSeeds(2 * frames, 5);
  if (want("large")) LargeMotion(frames);
  if (!quick && want("hotel")) Hotel();
  if (!quick && want("dinosaur")) Dinosaur();
  if (want("speed")) Speed(quick ? 10 : 100);
  return 0;
}
