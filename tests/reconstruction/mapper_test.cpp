// The streaming mapper on the low-fill synthetic sequence: frames arrive one at a time, blocks are
// solved as windows fill, the map keeps stable ids, and the live pose agrees with the map.

#include <gtest/gtest.h>

#include <map>
#include <random>
#include <set>

#include <Eigen/Geometry>

#include "low_fill_sequence.h"
#include "parasight/reconstruction/live_points.h"
#include "parasight/reconstruction/mapper.h"
#include "parasight/reconstruction/similarity.h"

namespace parasight::reconstruction {
namespace {

using testing::MakeSequence;
using testing::Sequence;

MapperFrame FrameOf(const Sequence& s, int f) {
  MapperFrame frame;
  frame.frame_id = static_cast<std::uint64_t>(100 + f);  // ids need not start at zero
  frame.time_ns = static_cast<std::int64_t>(f) * 33'000'000;
  for (int p = 0; p < s.pixels.points(); ++p) {
    if (s.pixels.confidence(f, p) <= 0) continue;
    frame.observations.push_back({static_cast<std::uint64_t>(p), {s.pixels.u(f, p), s.pixels.v(f, p)}, 1.0});
  }
  return frame;
}

// Every frame of `s` through a mapper, blocks solved as they become ready (no Finish): the map a
// live pose would see. Null when a step fails.
std::shared_ptr<const MapSnapshot> StreamAll(const Sequence& s) {
  Mapper mapper(s.intrinsics, {});
  for (int f = 0; f < s.pixels.frames(); ++f) {
    if (!mapper.AddFrame(FrameOf(s, f)).ok()) return nullptr;
    while (mapper.HasBlockReady()) {
      if (!mapper.SolveNextBlock().ok()) return nullptr;
    }
  }
  return mapper.snapshot();
}

double CentreRmsOverRadius(const MapSnapshot& map, const std::vector<Pose>& truth) {
  std::vector<Eigen::Vector3d> ours, theirs;
  for (const auto& [id, camera] : map.cameras) {
    ours.push_back(camera.cam_from_world.Center());
    theirs.push_back(truth[id - 100].Center());
  }
  Expected<Similarity> s = AlignSimilarity(ours, theirs);
  if (!s.ok()) return 1e9;
  double sum = 0;
  for (std::size_t i = 0; i < ours.size(); ++i) sum += ((*s)(ours[i]) - theirs[i]).squaredNorm();
  return std::sqrt(sum / static_cast<double>(ours.size())) / 8.0;
}

// Each Options struct of the map says why a setting it cannot work with is wrong: the mapper's,
// the windows' (and so the factorizer's and the refiner's), the resection's.
TEST(Mapper, TheDefaultsAreValidAndSettingsTheMapperCannotWorkWithAreRefusedWithTheReason) {
  std::string why;
  EXPECT_TRUE(MapperOptions().IsValid(&why)) << why;
  EXPECT_TRUE(WindowedOptions().IsValid(&why)) << why;
  EXPECT_TRUE(RefinerOptions().IsValid(&why)) << why;
  EXPECT_TRUE(ResectionOptions().IsValid(&why)) << why;
  auto refused = [](auto options, auto change, const std::string& named) {
    change(options);
    std::string reason;
    EXPECT_FALSE(options.IsValid(&reason)) << named;
    EXPECT_NE(reason.find(named), std::string::npos) << reason;
  };
  refused(MapperOptions(), [](MapperOptions& o) { o.windows.overlap = o.windows.window; }, "overlap between 1 and window - 1");
  refused(MapperOptions(), [](MapperOptions& o) { o.bootstrap_window = 2; }, "bootstrap_window");
  refused(MapperOptions(), [](MapperOptions& o) { o.min_track_survival = 1.5; }, "min_track_survival");
  refused(MapperOptions(), [](MapperOptions& o) { o.windows.refiner.threads = 0; }, "refiner: threads");
  refused(MapperOptions(), [](MapperOptions& o) { o.resection.min_points = 2; }, "resection: min_points");
  refused(MapperOptions(), [](MapperOptions& o) { o.relink_min_links = 1; }, "relink_min_links");
  refused(WindowedOptions(), [](WindowedOptions& o) { o.focal_search_factors = {1.0, -2.0}; }, "focal_search_factors");
  refused(RefinerOptions(), [](RefinerOptions& o) { o.pre_release_function_tolerance = 2; }, "pre_release_function_tolerance");
  refused(ResectionOptions(), [](ResectionOptions& o) { o.inlier_px = 0; }, "inlier_px");
  // The structs they hold, each through its holder.
  refused(MapperOptions(), [](MapperOptions& o) { o.loops.max_correction_deg = 0; }, "max_correction_deg");
  refused(MapperOptions(), [](MapperOptions& o) { o.loops.resection.min_inlier_fraction = 2; }, "min_inlier_fraction");
  refused(MapperOptions(), [](MapperOptions& o) { o.loops.resection.resection.inlier_px = -1; }, "inlier_px");
  refused(MapperOptions(), [](MapperOptions& o) { o.windows.merging.search_radius_px = 0; }, "track merging");
  refused(MapperOptions(), [](MapperOptions& o) { o.windows.rotation_focal.sharpness = 1; }, "sharpness");
  refused(MapperOptions(), [](MapperOptions& o) { o.windows.rotation_focal.max_factor = 0.1; }, "min_factor < max_factor");
  EXPECT_TRUE(LivePointsOptions().IsValid(&why)) << why;
  refused(LivePointsOptions(), [](LivePointsOptions& o) { o.min_views = 1; }, "min_views");
}

TEST(Mapper, BuildsTheMapBlockByBlockAsFramesArriveAndMatchesTheTruth) {
  const Sequence s = MakeSequence(40, 2000, 0.3, 3);
  Mapper mapper(s.intrinsics, {});
  std::set<std::uint64_t> cameras_seen, points_seen;
  std::uint64_t last_version = 0;
  int accepted = 0;
  for (int f = 0; f < 40; ++f) {
    ASSERT_TRUE(mapper.AddFrame(FrameOf(s, f)).ok());
    while (mapper.HasBlockReady()) {
      Expected<MapUpdate> update = mapper.SolveNextBlock();
      ASSERT_TRUE(update.ok()) << update.status().ToString();
      if (!update->block.accepted) continue;
      ++accepted;
      for (std::uint64_t id : update->cameras_added) EXPECT_TRUE(cameras_seen.insert(id).second) << "camera added twice";
      for (std::uint64_t id : update->points_added) EXPECT_TRUE(points_seen.insert(id).second) << "point added twice";
      for (std::uint64_t id : update->points_removed) points_seen.erase(id);
      for (std::uint64_t id : update->cameras_updated) EXPECT_TRUE(cameras_seen.count(id)) << "updated before added";
      const auto map = mapper.snapshot();
      EXPECT_GT(map->version, last_version);
      last_version = map->version;
      EXPECT_EQ(map->cameras.size(), cameras_seen.size());
      EXPECT_EQ(map->points.size(), points_seen.size());
      // The newest camera is already close to the truth, before the final refinement.
      EXPECT_LT(CentreRmsOverRadius(*map, s.truth), 0.02) << "after block ending at " << update->block.last_frame;
    }
  }
  EXPECT_GE(accepted, 8);
  Expected<MapUpdate> last = mapper.Finish();
  ASSERT_TRUE(last.ok()) << last.status().ToString();
  const auto map = mapper.snapshot();
  EXPECT_EQ(map->cameras.size(), 40u);
  EXPECT_EQ(map->cameras.begin()->first, 100u);
  EXPECT_LT(CentreRmsOverRadius(*map, s.truth), 0.005);
  EXPECT_LT(map->rms_px, 0.6);
  EXPECT_NEAR(map->intrinsics.fx / s.intrinsics.fx, 1.0, 0.02);
}

// Long windows (40 frames) would leave a live camera without a pose for 40 frames: the first block
// is tried at 12 frames, and while it has not turned enough, again every 4 frames from the same
// first frame. The sequence turns 6.9 deg per frame: 12 frames span 76 deg, 16 span 103 deg.
TEST(Mapper, TheFirstBlockIsTriedEarlyAndAgainWithMoreFramesUntilItHasTurnedEnough) {
  const Sequence s = MakeSequence(40, 2000, 0.3, 3);
  MapperOptions options;
  options.windows.window = 40;
  options.windows.overlap = 10;
  options.bootstrap_window = 12;
  options.bootstrap_step = 4;
  options.bootstrap_min_rotation_deg = 90;
  Mapper mapper(s.intrinsics, options);
  std::vector<std::pair<int, BlockReport>> tried;  // frames added when solved, the block
  std::size_t first_map_cameras = 0;
  double first_map_error = 1e9;
  for (int f = 0; f < 24; ++f) {
    ASSERT_TRUE(mapper.AddFrame(FrameOf(s, f)).ok());
    while (mapper.HasBlockReady()) {
      Expected<MapUpdate> update = mapper.SolveNextBlock();
      ASSERT_TRUE(update.ok()) << update.status().ToString();
      tried.push_back({f + 1, update->block});
      if (update->block.accepted && first_map_cameras == 0) {
        first_map_cameras = mapper.snapshot()->cameras.size();
        first_map_error = CentreRmsOverRadius(*mapper.snapshot(), s.truth);
      }
    }
  }
  ASSERT_GE(tried.size(), 2u);
  EXPECT_EQ(tried[0].first, 12);
  EXPECT_FALSE(tried[0].second.accepted);
  EXPECT_NE(tried[0].second.message.find("turns"), std::string::npos) << tried[0].second.message;
  EXPECT_EQ(tried[1].first, 16);
  EXPECT_TRUE(tried[1].second.accepted) << tried[1].second.message;
  EXPECT_EQ(tried[1].second.first_frame, 100);  // the frames of the refused try were kept
  EXPECT_EQ(tried[1].second.last_frame, 115);
  EXPECT_EQ(first_map_cameras, 16u);
  EXPECT_LT(first_map_error, 0.02);
}

TEST(Mapper, LateObservationsJoinTheirFramesOnceAndTheMapIsRefinedWithThem) {
  const Sequence s = MakeSequence(40, 2000, 0.3, 3);
  Mapper mapper(s.intrinsics, {});
  // Observations of frames 30-39 held back: what the re-observation would find after the replay.
  std::vector<std::pair<std::uint64_t, TrackObservation>> held_back;
  for (int f = 0; f < 40; ++f) {
    MapperFrame frame = FrameOf(s, f);
    if (f >= 30) {
      std::vector<TrackObservation> kept;
      for (const TrackObservation& o : frame.observations) {
        if (o.track % 4 == 0) {
          held_back.push_back({frame.frame_id, o});
        } else {
          kept.push_back(o);
        }
      }
      frame.observations = std::move(kept);
    }
    ASSERT_TRUE(mapper.AddFrame(std::move(frame)).ok());
    while (mapper.HasBlockReady()) ASSERT_TRUE(mapper.SolveNextBlock().ok());
  }
  ASSERT_TRUE(mapper.Finish().ok());
  const auto before = mapper.snapshot();
  std::vector<std::pair<std::uint64_t, TrackObservation>> late;
  std::size_t expected = 0;
  for (const auto& [frame_id, o] : held_back) {
    if (before->points.count(o.track) == 0) continue;
    late.push_back({frame_id, o});
    ++expected;
  }
  ASSERT_GT(expected, 40u);  // 53: the low-fill sequence sees each point in a few frames
  late.push_back({999, late.front().second});                                  // a frame the map does not hold
  late.push_back({late.front().first, {123456789, Eigen::Vector2d(5, 5), 1.0}});  // a track it has no point for
  int added = 0;
  Expected<MapUpdate> update = mapper.AddLateObservations(late, 10, &added);
  ASSERT_TRUE(update.ok()) << update.status().ToString();
  EXPECT_EQ(added, static_cast<int>(expected));
  EXPECT_FALSE(update->points_updated.empty());
  const auto after = mapper.snapshot();
  EXPECT_GT(after->version, before->version);
  int more_observed = 0;
  for (const auto& [track, point] : after->points) {
    auto it = before->points.find(track);
    if (it != before->points.end() && point.observations > it->second.observations) ++more_observed;
  }
  EXPECT_GT(more_observed, 20);
  EXPECT_LT(CentreRmsOverRadius(*after, s.truth), 0.005);
  // The same observations again: already there, nothing added, nothing refined.
  int again = -1;
  ASSERT_TRUE(mapper.AddLateObservations(late, 10, &again).ok());
  EXPECT_EQ(again, 0);
  EXPECT_EQ(mapper.snapshot()->version, after->version);
}

// A tracker that lost a third of its features at frame 20 and found them again under new ids, and
// links from appearance between the two ids of each (as tracking::LoopFinder gives), with as many
// wrong links beside them: Finish() joins each pair into the older track and leaves the wrong ones
// out, and the map stays as accurate.
TEST(Mapper, LinkedTracksOfOneScenePointAreJoinedAtTheFinishAndWrongLinksAreLeftOut) {
  const Sequence s = MakeSequence(40, 2000, 0.3, 3);
  constexpr std::uint64_t kRenamed = 1'000'000;
  auto renamed = [&](std::uint64_t track, int f) { return f >= 20 && track % 3 == 0; };
  std::map<std::uint64_t, std::uint64_t> seen_before;  // track -> the newest frame id observing it before the loss
  std::map<std::uint64_t, std::vector<std::uint64_t>> seen_in;  // frame id -> the renamed tracks it observes
  Mapper mapper(s.intrinsics, {});
  for (int f = 0; f < 40; ++f) {
    MapperFrame frame = FrameOf(s, f);
    for (TrackObservation& o : frame.observations) {
      if (renamed(o.track, f)) {
        seen_in[frame.frame_id].push_back(o.track);
        o.track += kRenamed;
      } else if (f < 20 && o.track % 3 == 0) {
        seen_before[o.track] = frame.frame_id;
      }
    }
    ASSERT_TRUE(mapper.AddFrame(std::move(frame)).ok());
    while (mapper.HasBlockReady()) ASSERT_TRUE(mapper.SolveNextBlock().ok());
  }
  // Links as the appearance search gives them: per newer keyframe, every feature it matched.
  // (Only tracks the map has points for under both ids: the others have nothing to join.)
  const auto streamed = mapper.snapshot();
  std::vector<TrackLink> links;
  std::set<std::uint64_t> linked;
  for (int f : {21, 22, 23}) {
    for (std::uint64_t track : seen_in[static_cast<std::uint64_t>(100 + f)]) {
      auto old_frame = seen_before.find(track);
      if (old_frame == seen_before.end() || streamed->points.count(track) == 0) continue;
      linked.insert(track);
      links.push_back({old_frame->second, static_cast<std::uint64_t>(100 + f), track, track + kRenamed});
    }
  }
  const std::vector<std::uint64_t> both(linked.begin(), linked.end());
  ASSERT_GT(both.size(), 20u);
  const std::size_t right = links.size();
  for (std::size_t i = 0; i < right; ++i) {  // each old track also linked to another's new id
    TrackLink wrong = links[i];
    wrong.new_track = links[(i + 7) % right].new_track;
    wrong.new_frame_id = links[(i + 7) % right].new_frame_id;
    links.push_back(wrong);
  }
  int calls = 0;
  Expected<MapUpdate> last = mapper.Finish([&](const std::map<std::uint64_t, Pose>& poses) {
    ++calls;
    EXPECT_EQ(poses.size(), 40u);  // every camera, by frame id
    return links;
  });
  ASSERT_TRUE(last.ok()) << last.status().ToString();
  EXPECT_EQ(calls, 1);

  EXPECT_EQ(last->loops.links, static_cast<int>(links.size()));
  EXPECT_GE(last->loops.corrections, 1);
  EXPECT_LT(last->loops.largest_correction_deg, 0.5);  // no drift to speak of here
  const auto map = mapper.snapshot();
  int joined = 0, left_apart = 0;
  for (std::uint64_t track : both) {
    // Joined: the old point now has the new track's views, and the new id is gone.
    auto point = map->points.find(track);
    if (point != map->points.end() && point->second.observations > streamed->points.at(track).observations &&
        map->points.count(track + kRenamed) == 0) {
      ++joined;
    }
    left_apart += map->points.count(track + kRenamed) != 0;
  }
  EXPECT_GE(last->loops.tracks_joined, joined);
  EXPECT_GE(joined, static_cast<int>(both.size()) * 9 / 10);
  EXPECT_LE(left_apart, static_cast<int>(both.size()) / 10);
  EXPECT_LT(CentreRmsOverRadius(*map, s.truth), 0.005);
  EXPECT_LT(map->rms_px, 0.6);  // a wrong join would leave a point with views metres apart
}

TEST(Mapper, LiveResectionOfAFrameAgreesWithTheMapsCamera) {
  const Sequence s = MakeSequence(30, 2000, 0.3, 4);
  const std::shared_ptr<const MapSnapshot> map = StreamAll(s);
  ASSERT_TRUE(map);
  ASSERT_FALSE(map->empty());
  // A frame inside the map, resected from its own tracks and started from its neighbour's pose.
  const std::uint64_t id = 100 + 20;
  ASSERT_TRUE(map->cameras.count(id) && map->cameras.count(id - 1));
  Expected<ResectionSummary> live = LocalizeFrame(*map, FrameOf(s, 20).observations, map->cameras.at(id - 1).cam_from_world);
  ASSERT_TRUE(live.ok()) << live.status().ToString();
  EXPECT_EQ(live->status, ResectionStatus::kTracking);
  const Pose& mapped = map->cameras.at(id).cam_from_world;
  const double scale = (map->cameras.at(100 + 27).cam_from_world.Center() - map->cameras.at(100).cam_from_world.Center()).norm();
  EXPECT_LT((live->cam_from_world.Center() - mapped.Center()).norm(), 0.01 * scale);
  EXPECT_LT(live->cam_from_world.rotation().angularDistance(mapped.rotation()), 0.2 * 3.14159 / 180);
  EXPECT_LT(live->rms_px, 1.0);
}

TEST(Mapper, LiveResectionFromAFarAwayStartRecoversThroughTheLinearPose) {
  const Sequence s = MakeSequence(30, 2000, 0.3, 7);
  const std::shared_ptr<const MapSnapshot> map = StreamAll(s);
  ASSERT_TRUE(map);
  const std::uint64_t id = 100 + 24;
  ASSERT_TRUE(map->cameras.count(id));
  // Started from the first camera, about 170 degrees of orbit away: Newton alone cannot get there.
  ResectionProblem problem;
  for (const TrackObservation& o : FrameOf(s, 24).observations) {
    if (auto it = map->points.find(o.track); it != map->points.end()) {
      problem.points.push_back(it->second.position);
      problem.pixels.push_back(o.pixel);
    }
  }
  Expected<ResectionSummary> newton_only = Resect(problem, map->intrinsics, map->cameras.at(100).cam_from_world);
  ASSERT_TRUE(newton_only.ok());
  EXPECT_EQ(newton_only->status, ResectionStatus::kLost) << "the start is not far enough to need the linear pose";
  Expected<ResectionSummary> live = LocalizeFrame(*map, FrameOf(s, 24).observations, map->cameras.at(100).cam_from_world);
  ASSERT_TRUE(live.ok()) << live.status().ToString();
  EXPECT_EQ(live->status, ResectionStatus::kTracking);
  EXPECT_LT(live->cam_from_world.rotation().angularDistance(map->cameras.at(id).cam_from_world.rotation()), 0.5 * 3.14159 / 180);
}

// A camera that walks sideways 12 cm a frame for 36 frames (parallax for the blocks), then stops and turns
// in place 1.5 deg a frame for 60 more, until none of the first points is in view. Points 5-9 m
// away all around; every visible point is tracked, with `noise_px` of Gaussian noise and a random
// walk of `drift_px` a frame per track (a tracker's drift).
struct TurnInPlace {
  std::vector<MapperFrame> frames;
  std::vector<Pose> truth;
  std::vector<Eigen::Vector3d> points;  // by track id
  Intrinsics intrinsics = Intrinsics::FromFieldOfView(640, 480, 60);
};

TurnInPlace MakeTurnInPlace(double noise_px = 0.3, double drift_px = 0) {
  TurnInPlace t;
  std::mt19937 random(11);
  std::uniform_real_distribution<double> unit(0, 1);
  std::normal_distribution<double> noise(0, noise_px), drift_step(0, drift_px);
  std::vector<Eigen::Vector3d> points;
  for (int p = 0; p < 2000; ++p) {
    const double azimuth = 2 * 3.14159265358979 * unit(random), elevation = 0.8 * (unit(random) - 0.5), range = 5 + 4 * unit(random);
    points.emplace_back(range * std::cos(elevation) * std::sin(azimuth), range * std::sin(elevation), range * std::cos(elevation) * std::cos(azimuth));
  }
  const double degree = 3.14159265358979 / 180;
  std::vector<Eigen::Vector2d> drift(points.size(), Eigen::Vector2d::Zero());
  for (int f = 0; f < 96; ++f) {
    const int walk = std::min(f, 35);
    const double yaw = 0.5 * degree * walk + 1.5 * degree * std::max(0, f - 35);
    const Eigen::Quaterniond world_from_cam(Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitY()));
    const Eigen::Vector3d centre(0.12 * walk, 0.02 * walk, 0);
    const Pose cam_from_world = Pose(world_from_cam, centre).Inverse();
    t.truth.push_back(cam_from_world);
    MapperFrame frame;
    frame.frame_id = static_cast<std::uint64_t>(f);
    frame.time_ns = static_cast<std::int64_t>(f) * 33'000'000;
    for (std::size_t p = 0; p < points.size(); ++p) {
      const Eigen::Vector3d x = cam_from_world * points[p];
      if (x.z() < 0.5) continue;
      if (drift_px > 0) drift[p] += Eigen::Vector2d(drift_step(random), drift_step(random));
      const Eigen::Vector2d pixel =
          t.intrinsics.Project(x) + Eigen::Vector2d(noise(random), noise(random)) + drift[p];
      if (pixel.x() < 5 || pixel.y() < 5 || pixel.x() > 634 || pixel.y() > 474) continue;
      frame.observations.push_back({static_cast<std::uint64_t>(p), pixel, 1.0});
    }
    t.frames.push_back(std::move(frame));
  }
  t.points = points;
  return t;
}

// Every frame of `t` to `mapper`, each block solved as it becomes ready (the streaming mapper).
void FeedTurnInPlace(const TurnInPlace& t, Mapper* mapper) {
  for (const MapperFrame& frame : t.frames) {
    EXPECT_TRUE(mapper->AddFrame(frame).ok());
    while (mapper->HasBlockReady()) {
      const Expected<MapUpdate> update = mapper->SolveNextBlock();
      EXPECT_TRUE(update.ok()) << update.status().ToString();
    }
  }
}

// How many of the turn's frames (36-95) the map holds after Finish(), and their largest rotation
// error relative to frame 36.
std::pair<std::size_t, double> MapTurnInPlace(const TurnInPlace& t, MapperOptions options) {
  Mapper mapper(t.intrinsics, options);
  FeedTurnInPlace(t, &mapper);
  if (!mapper.Finish().ok()) return {0, 180.0};
  const auto map = mapper.snapshot();
  const auto start = map->cameras.find(36);
  if (start == map->cameras.end()) return {0, 180.0};
  std::size_t posed = 0;
  double worst = 0;
  for (const auto& [id, camera] : map->cameras) {
    if (id < 36) continue;
    ++posed;
    const Eigen::Quaterniond estimated = camera.cam_from_world.rotation() * start->second.cam_from_world.rotation().inverse();
    const Eigen::Quaterniond truth = t.truth[id].rotation() * t.truth[36].rotation().inverse();
    worst = std::max(worst, estimated.angularDistance(truth) * 180 / 3.14159265358979);
  }
  return {posed, worst};
}

// The median, over the map points frame `index` sees, of their depth in the map over their true
// depth: the map's scale there.
double MapScaleSeenFrom(const MapSnapshot& map, const TurnInPlace& t, std::size_t index) {
  const Pose& camera = map.cameras.at(index).cam_from_world;
  std::vector<double> ratios;
  for (const TrackObservation& o : t.frames[index].observations) {
    const auto point = map.points.find(o.track);
    if (point == map.points.end()) continue;
    ratios.push_back((camera * point->second.position).z() / (t.truth[index] * t.points[o.track]).z());
  }
  if (ratios.empty()) return 0;
  std::nth_element(ratios.begin(), ratios.begin() + static_cast<std::ptrdiff_t>(ratios.size() / 2),
                   ratios.end());
  return ratios[ratios.size() / 2];
}

// The map's scale at frame `index` of the turn over its scale where the walk ended, as the live
// mapper leaves it (before Finish()'s whole-map refinement).
double ScaleOverTheTurn(const TurnInPlace& t, MapperOptions options, std::size_t index) {
  Mapper mapper(t.intrinsics, options);
  FeedTurnInPlace(t, &mapper);
  const auto map = mapper.snapshot();
  if (!map || map->cameras.count(35) == 0 || map->cameras.count(index) == 0) return 0;
  return MapScaleSeenFrom(*map, t, index) / MapScaleSeenFrom(*map, t, 35);
}

// Two thirds into the turn, while points the walk triangulated are still in view.
TEST(Mapper, PointsFirstSeenWhileTheCameraTurnsInPlaceKeepTheMapsScale) {
  const TurnInPlace t = MakeTurnInPlace();
  const double scale = ScaleOverTheTurn(t, {}, 72);
  EXPECT_GT(scale, 0.9);
  EXPECT_LT(scale, 1.1);
  // Not yet held: with more noise or drifting tracks (MakeTurnInPlace(0.5) or (0.3, 0.05)) the
  // scale is lost before frame 72, and here too later in the turn, once only the turn's own points
  // are in view: the local refinements move them along their rays, where nothing in the pixels
  // holds their depth.
}

TEST(Mapper, ACameraThatStopsAndTurnsInPlaceKeepsBeingPosedFromLowParallaxPoints) {
  const TurnInPlace t = MakeTurnInPlace();
  const auto [posed, worst_deg] = MapTurnInPlace(t, {});
  EXPECT_EQ(posed, 60u);
  EXPECT_LT(worst_deg, 1.0);
  // Without the low-parallax points (and without the rotation-only poses, below) the turn runs
  // out of map points and the map stops.
  MapperOptions without;
  without.low_parallax_points = false;
  without.rotation_only_fallback = false;
  EXPECT_LT(MapTurnInPlace(t, without).first, 60u);
}

TEST(Mapper, FramesTheMapCannotResectArePosedByTheTurnTheirTracksShowFromTheFrameBefore) {
  // No low-parallax points: once the turn has left the triangulated points behind, resection has
  // nothing to work with, and only the rotation from the previous frame's shared tracks poses.
  const TurnInPlace t = MakeTurnInPlace();
  MapperOptions options;
  options.low_parallax_points = false;
  const auto [posed, worst_deg] = MapTurnInPlace(t, options);
  EXPECT_EQ(posed, 60u);
  EXPECT_LT(worst_deg, 1.0);
  options.rotation_only_fallback = false;
  EXPECT_LT(MapTurnInPlace(t, options).first, 60u);
}

// A camera circling an object (4.5 deg a frame, every point in view tracked) whose lens is covered
// for frames [kDark, kDark + 4): the tracker starts over after it, under new track ids.
struct CoveredOrbit {
  static constexpr int kFrames = 90, kDark = 30;
  static constexpr std::uint64_t kRenamed = 1'000'000;
  std::vector<MapperFrame> frames;
  std::vector<Pose> truth;
  Intrinsics intrinsics = Intrinsics::FromFieldOfView(640, 480, 50);
};

CoveredOrbit MakeCoveredOrbit() {
  CoveredOrbit o;
  std::mt19937 random(5);
  std::uniform_real_distribution<double> unit(-1, 1);
  std::normal_distribution<double> noise(0, 0.3);
  std::vector<Eigen::Vector3d> points;
  for (int p = 0; p < 400; ++p) points.emplace_back(unit(random), unit(random), unit(random));
  for (int f = 0; f < CoveredOrbit::kFrames; ++f) {
    const double angle = 4.5 * 3.14159265358979 / 180 * f;
    o.truth.push_back(Pose::CamFromWorldLookAt({6 * std::cos(angle), 6 * std::sin(angle), 1.5}, {0, 0, 0}, {0, 0, 1}));
    MapperFrame frame;
    frame.frame_id = static_cast<std::uint64_t>(f);
    frame.time_ns = static_cast<std::int64_t>(f) * 33'000'000;
    if (f < CoveredOrbit::kDark || f >= CoveredOrbit::kDark + 4) {
      for (std::size_t p = 0; p < points.size(); ++p) {
        const Eigen::Vector2d pixel = o.intrinsics.Project(o.truth.back() * points[p]) + Eigen::Vector2d(noise(random), noise(random));
        const std::uint64_t track = p + (f >= CoveredOrbit::kDark ? CoveredOrbit::kRenamed : 0);
        frame.observations.push_back({track, pixel, 1.0});
      }
    }
    o.frames.push_back(std::move(frame));
  }
  return o;
}

// Appearance links as the loop finder gives them (every point both keyframes see), from keyframe
// `from_frame` on; none before (the appearance search failed there), and one wrong link in five.
RelinkSource TrueLinksFrom(std::uint64_t from_frame, int* calls) {
  return [from_frame, calls](std::uint64_t new_frame, const std::vector<std::uint64_t>& old_frames) {
    ++*calls;
    std::vector<TrackLink> links;
    if (new_frame < from_frame) return links;
    for (std::uint64_t old_frame : old_frames) {
      if (old_frame >= CoveredOrbit::kDark) continue;  // the same ids: the tracker connects those
      for (std::uint64_t p = 0; p < 400; ++p) {
        const std::uint64_t old_track = p % 5 == 4 ? (p * 7 + 3) % 400 : p;
        links.push_back({old_frame, new_frame, old_track, p + CoveredOrbit::kRenamed});
      }
    }
    return links;
  };
}

std::shared_ptr<const MapSnapshot> MapCoveredOrbit(const CoveredOrbit& o, MapperOptions options, const RelinkSource& relink,
                                                   std::vector<MapUpdate>* updates) {
  Mapper mapper(o.intrinsics, options);
  if (relink) mapper.SetRelinkSource(relink);
  for (const MapperFrame& frame : o.frames) {
    EXPECT_TRUE(mapper.AddFrame(frame).ok());
    while (mapper.HasBlockReady()) {
      Expected<MapUpdate> update = mapper.SolveNextBlock();
      EXPECT_TRUE(update.ok()) << update.status().ToString();
      if (update.ok()) updates->push_back(*update);
    }
  }
  Expected<MapUpdate> last = mapper.Finish();
  EXPECT_TRUE(last.ok()) << last.status().ToString();
  if (last.ok()) updates->push_back(*last);
  return mapper.snapshot();
}

// Camera-centre RMS over the orbit's radius after one similarity onto the truth, over the cameras of
// `segment` (-1: all).
double OrbitCentreError(const MapSnapshot& map, const std::vector<Pose>& truth, int segment) {
  std::vector<Eigen::Vector3d> ours, theirs;
  for (const auto& [id, camera] : map.cameras) {
    if (segment >= 0 && camera.segment != segment) continue;
    ours.push_back(camera.cam_from_world.Center());
    theirs.push_back(truth[id].Center());
  }
  Expected<Similarity> s = AlignSimilarity(ours, theirs);
  if (!s.ok()) return 1e9;
  double sum = 0;
  for (std::size_t i = 0; i < ours.size(); ++i) sum += ((*s)(ours[i]) - theirs[i]).squaredNorm();
  return std::sqrt(sum / static_cast<double>(ours.size())) / 6.0;
}

TEST(Mapper, AfterEveryTrackIsLostANewSegmentCarriesOnAndTheMapWithoutSegmentsStops) {
  const CoveredOrbit o = MakeCoveredOrbit();
  MapperOptions options;
  options.relink_below = 0;  // no appearance links at all: the segments never join
  std::vector<MapUpdate> updates;
  const auto map = MapCoveredOrbit(o, options, {}, &updates);
  // Every frame but the four dark ones is posed, in two segments, each right in its own world.
  EXPECT_EQ(map->cameras.size(), static_cast<std::size_t>(CoveredOrbit::kFrames - 4));
  EXPECT_EQ(map->segments, 2);
  EXPECT_EQ(map->segment, 1);
  const bool started = std::any_of(updates.begin(), updates.end(), [](const MapUpdate& u) { return u.segment_started == 1; });
  EXPECT_TRUE(started);
  for (const auto& [id, camera] : map->cameras) EXPECT_EQ(camera.segment, id < CoveredOrbit::kDark ? 0 : 1) << "frame " << id;
  for (const auto& [track, point] : map->points) EXPECT_EQ(point.segment, track >= CoveredOrbit::kRenamed ? 1 : 0);
  EXPECT_LT(OrbitCentreError(*map, o.truth, 0), 0.005);
  EXPECT_LT(OrbitCentreError(*map, o.truth, 1), 0.005);
  // The live pose is in the newest segment: a frame after the gap is resected against its points.
  Expected<ResectionSummary> live = LocalizeFrame(*map, o.frames.back().observations, map->cameras.rbegin()->second.cam_from_world);
  ASSERT_TRUE(live.ok());
  EXPECT_EQ(live->status, ResectionStatus::kTracking);

  options.new_segments = false;
  updates.clear();
  const auto stopped = MapCoveredOrbit(o, options, {}, &updates);
  EXPECT_LE(stopped->cameras.size(), static_cast<std::size_t>(CoveredOrbit::kDark + 2));
}

TEST(Mapper, ASegmentJoinsTheOlderOneOnceAppearanceLinksPoseItsKeyframesThereAndTheJoinedMapMatchesTheTruth) {
  const CoveredOrbit o = MakeCoveredOrbit();
  int calls = 0;
  std::vector<MapUpdate> updates;
  // Appearance fails until frame 60: the relink at the gap finds nothing, a segment starts, and
  // its later blocks find the links.
  const auto map = MapCoveredOrbit(o, {}, TrueLinksFrom(60, &calls), &updates);
  EXPECT_GT(calls, 0);
  EXPECT_EQ(map->segments, 1);
  EXPECT_EQ(map->segment, 0);
  const auto join = std::find_if(updates.begin(), updates.end(), [](const MapUpdate& u) { return !u.segments_joined.empty(); });
  ASSERT_NE(join, updates.end());
  EXPECT_EQ(join->segments_joined.front(), std::make_pair(1, 0));
  EXPECT_NE(join->block.message.find("joined map segment 1 to segment 0"), std::string::npos) << join->block.message;
  EXPECT_EQ(map->cameras.size(), static_cast<std::size_t>(CoveredOrbit::kFrames - 4));
  for (const auto& [id, camera] : map->cameras) EXPECT_EQ(camera.segment, 0);
  // One similarity takes every camera, both sides of the gap, onto the truth.
  EXPECT_LT(OrbitCentreError(*map, o.truth, -1), 0.005);
  // The rightly linked tracks are one point each, under the older id; the wrongly linked ones (one
  // in five) are left apart.
  int renamed_left = 0;
  for (const auto& [track, point] : map->points) renamed_left += track >= CoveredOrbit::kRenamed;
  EXPECT_LE(renamed_left, 400 / 5 + 10);
  EXPECT_LT(map->rms_px, 0.6);
}

TEST(Mapper, AChainOfTurnsCarriesAPoseAcrossFramesAndEndsAfterTooManyMisses) {
  const TurnInPlace t = MakeTurnInPlace();
  std::vector<const std::vector<TrackObservation>*> frames;
  for (int f = 40; f <= 70; ++f) frames.push_back(&t.frames[static_cast<std::size_t>(f)].observations);
  const std::vector<TrackObservation> nothing;
  frames[10] = &nothing;  // a frame whose turn cannot be found is passed over
  const std::optional<Pose> carried = PoseByTurns(t.truth[40], frames, t.intrinsics);
  ASSERT_TRUE(carried.has_value());
  // 45 degrees of turning in place, carried to within a fraction of a degree.
  EXPECT_LT(carried->rotation().angularDistance(t.truth[70].rotation()) * 180 / M_PI, 0.3);
  EXPECT_LT((carried->Center() - t.truth[70].Center()).norm(), 0.05);
  for (int k = 10; k < 14; ++k) frames[static_cast<std::size_t>(k)] = &nothing;  // four misses in a row
  EXPECT_FALSE(PoseByTurns(t.truth[40], frames, t.intrinsics).has_value());
}

TEST(Mapper, ThinnedWaitingFramesKeepTheOldestAndNewestAndTheMapStaysOneAndRight) {
  const CoveredOrbit o = MakeCoveredOrbit();
  Mapper mapper(o.intrinsics, {});
  EXPECT_EQ(mapper.ThinPending(4), 0u);  // nothing before the first block
  // A mapper that falls behind after its first blocks: the frames after them wait, then are thinned.
  for (int f = 0; f < CoveredOrbit::kDark; ++f) {
    ASSERT_TRUE(mapper.AddFrame(o.frames[static_cast<std::size_t>(f)]).ok());
    while (f < 12 && mapper.HasBlockReady()) ASSERT_TRUE(mapper.SolveNextBlock().ok());
  }
  const std::size_t waiting = mapper.pending_frames();
  ASSERT_GT(waiting, 12u);
  const std::size_t dropped = mapper.ThinPending(waiting / 2);
  EXPECT_GE(dropped, waiting / 2 - 4);  // (the frames shared with the last window are not dropped)
  EXPECT_EQ(mapper.ThinPending(waiting), 0u);  // no more than that many waiting now
  while (mapper.HasBlockReady()) ASSERT_TRUE(mapper.SolveNextBlock().ok());
  ASSERT_TRUE(mapper.Finish().ok());
  const auto map = mapper.snapshot();
  EXPECT_EQ(map->segments, 1);
  EXPECT_EQ(map->cameras.size(), static_cast<std::size_t>(CoveredOrbit::kDark) - dropped);
  EXPECT_EQ(map->cameras.rbegin()->first, static_cast<std::uint64_t>(CoveredOrbit::kDark - 1));  // the newest is kept
  EXPECT_LT(OrbitCentreError(*map, o.truth, -1), 0.005);
}

TEST(Mapper, AnEmptyMapCannotLocalizeAndOutOfOrderFramesAreRefused) {
  const Sequence s = MakeSequence(10, 500, 0.3, 5);
  Mapper mapper(s.intrinsics, {});
  EXPECT_EQ(LocalizeFrame(*mapper.snapshot(), FrameOf(s, 0).observations, Pose()).status().code(),
            StatusCode::kFailedPrecondition);
  ASSERT_TRUE(mapper.AddFrame(FrameOf(s, 1)).ok());
  EXPECT_EQ(mapper.AddFrame(FrameOf(s, 0)).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(mapper.SolveNextBlock().status().code(), StatusCode::kFailedPrecondition);
}

TEST(Mapper, AWindowWithTooFewPointsIsRejectedAndLeavesTheMapEmpty) {
  const Sequence s = MakeSequence(12, 15, 0.3, 6);  // 15 points over 12 frames: too few per window
  Mapper mapper(s.intrinsics, {});
  for (int f = 0; f < 12; ++f) ASSERT_TRUE(mapper.AddFrame(FrameOf(s, f)).ok());
  ASSERT_TRUE(mapper.HasBlockReady());
  Expected<MapUpdate> update = mapper.SolveNextBlock();
  ASSERT_TRUE(update.ok());
  EXPECT_FALSE(update->block.accepted);
  EXPECT_NE(update->block.message.find("too few points"), std::string::npos) << update->block.message;
  EXPECT_TRUE(mapper.snapshot()->empty());
  EXPECT_EQ(mapper.Finish().status().code(), StatusCode::kNumerical);
}

}  // namespace
}  // namespace parasight::reconstruction
