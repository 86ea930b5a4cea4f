#include "scale_from.h"

#include <algorithm>
#include <cstdio>
#include <map>
#include <unordered_set>

#include "parasight/capture/open_source.h"
#include "parasight/capture/source_uri.h"
#include "parasight/io/map_files.h"
#include "parasight/tracking/board_calibration.h"

namespace parasight::cli {
namespace {

Expected<tracking::ChessboardSpec> ParseBoardScale(const std::string& scale_from) {
  const std::string prefix = "board:";
  if (scale_from.rfind(prefix, 0) != 0) {
    return InvalidArgument("--scale-from '" + scale_from + "': expected board:chessboard:COLSxROWS:SQUARE_MM");
  }
  return tracking::ChessboardSpec::Parse(scale_from.substr(prefix.size()));
}

}  // namespace

Status CheckScaleFrom(const std::string& scale_from, const std::string& source_uri) {
  Expected<tracking::ChessboardSpec> board = ParseBoardScale(scale_from);
  if (!board.ok()) return board.status();
  Expected<capture::SourceUri> uri = capture::SourceUri::Parse(source_uri);
  if (!uri.ok()) return uri.status();
  if (uri->scheme() != "replay" && uri->scheme() != "synthetic") {
    return InvalidArgument("--scale-from reads the source a second time, which a live camera cannot do: record it first "
                           "(parasight record " + source_uri + " --out cam.psrec) and reconstruct replay:cam.psrec");
  }
  return Status::Ok();
}

Expected<ScaleFromResult> ScaleMapFromBoard(const std::string& scale_from, const std::string& source_uri, v1::MapSnapshot* map,
                                            int max_frames) {
  Expected<tracking::ChessboardSpec> board = ParseBoardScale(scale_from);
  if (!board.ok()) return board.status();
  if (map->cameras_size() == 0) return Status(StatusCode::kFailedPrecondition, "the map has no cameras");
  // The largest segment: the others are in worlds (and scales) of their own.
  std::map<std::uint32_t, int> cameras_per_segment;
  for (const v1::MapCamera& c : map->cameras()) ++cameras_per_segment[c.segment()];
  const std::uint32_t segment =
      std::max_element(cameras_per_segment.begin(), cameras_per_segment.end(), [](auto& a, auto& b) { return a.second < b.second; })->first;
  std::map<std::uint64_t, Pose> posed;
  for (const v1::MapCamera& c : map->cameras()) {
    if (c.segment() == segment) posed[c.frame_id()] = io::FromMessage(c.cam_from_world());
  }
  // Candidates spread evenly over the posed frames (the search for a board costs tens of ms).
  std::unordered_set<std::uint64_t> candidates;
  const std::size_t step = std::max<std::size_t>(1, posed.size() / static_cast<std::size_t>(std::max(1, max_frames)));
  std::size_t n = 0;
  for (const auto& [frame, pose] : posed) {
    if (n++ % step == 0) candidates.insert(frame);
  }
  const Intrinsics intrinsics = io::FromMessage(map->cameras(0).intrinsics());

  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(source_uri);
  if (!source.ok()) return source.status();
  if (Status s = (*source)->Start(); !s.ok()) return s;
  std::vector<reconstruction::BoardSighting> sightings;
  const std::uint64_t last = posed.rbegin()->first;
  while (true) {
    Expected<capture::Frame> frame = (*source)->Next(std::chrono::milliseconds(5000));
    if (!frame.ok()) {
      if (frame.status().code() == StatusCode::kEndOfStream) break;
      return frame.status();
    }
    const std::uint64_t id = frame->id.value();
    if (id > last) break;
    if (candidates.count(id) == 0) continue;
    std::optional<std::vector<cv::Point2f>> corners = tracking::FindChessboard(frame->grey, *board);
    if (!corners) continue;
    reconstruction::BoardSighting s;
    s.cam_from_world = posed.at(id);
    for (const cv::Point2f& p : *corners) s.corners.emplace_back(p.x, p.y);
    sightings.push_back(std::move(s));
  }
  if (Status stopped = (*source)->Stop(); !stopped.ok()) return stopped;
  const reconstruction::BoardGeometry geometry{board->corners_across, board->corners_down, board->square_metres};
  Expected<reconstruction::MetricScale> scale = reconstruction::ScaleFromBoard(sightings, intrinsics, geometry);
  if (!scale.ok()) return scale.status();

  const double s = scale->metres_per_unit;
  for (v1::MapPoint& p : *map->mutable_points()) {
    if (p.segment() != segment) continue;
    p.mutable_position()->set_x(s * p.position().x());
    p.mutable_position()->set_y(s * p.position().y());
    p.mutable_position()->set_z(s * p.position().z());
  }
  for (v1::MapCamera& c : *map->mutable_cameras()) {
    if (c.segment() != segment) continue;
    v1::Vector3* t = c.mutable_cam_from_world()->mutable_translation();
    t->set_x(s * t->x());
    t->set_y(s * t->y());
    t->set_z(s * t->z());
  }
  ScaleFromResult result;
  result.scale = *scale;
  result.source = board->ToString() + " in " + std::to_string(scale->sightings) + " frames";
  if (cameras_per_segment.size() > 1) result.source += " (segment " + std::to_string(segment) + "; the others keep map units)";
  map->set_unit(v1::MAP_UNIT_METRES);
  map->set_scale_source(result.source);
  return result;
}

}  // namespace parasight::cli
