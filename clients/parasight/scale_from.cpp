#include "scale_from.h"

#include <algorithm>
#include <array>
#include <cstdio>
#include <map>
#include <optional>
#include <unordered_set>

#include "parasight/capture/open_source.h"
#include "parasight/capture/source_uri.h"
#include "parasight/io/map_files.h"
#include "parasight/tracking/board_calibration.h"
#include "parasight/tracking/marker.h"

namespace parasight::cli {
namespace {

// What --scale-from names: a chessboard, an ArUco marker or the camera's height above the ground.
struct ScaleObject {
  std::optional<tracking::ChessboardSpec> board;
  std::optional<tracking::MarkerSpec> marker;
  std::optional<double> camera_height_metres;
  std::string ToString() const {
    if (board) return board->ToString();
    if (marker) return "marker:" + marker->ToString();
    char text[64];
    std::snprintf(text, sizeof text, "camera height %g m", *camera_height_metres);
    return text;
  }
};

Expected<ScaleObject> ParseScaleObject(const std::string& scale_from) {
  const std::string board_prefix = "board:", marker_prefix = "marker:", height_prefix = "height:";
  ScaleObject object;
  if (scale_from.rfind(height_prefix, 0) == 0) {
    Expected<double> height = tracking::ParseLengthMetres(scale_from.substr(height_prefix.size()));
    if (!height.ok()) return InvalidArgument("--scale-from " + scale_from + ": " + height.status().message());
    object.camera_height_metres = *height;
    return object;
  }
  if (scale_from.rfind(board_prefix, 0) == 0) {
    Expected<tracking::ChessboardSpec> board = tracking::ChessboardSpec::Parse(scale_from.substr(board_prefix.size()));
    if (!board.ok()) return board.status();
    object.board = *board;
    return object;
  }
  if (scale_from.rfind(marker_prefix, 0) == 0) {
    Expected<tracking::MarkerSpec> marker = tracking::MarkerSpec::Parse(scale_from.substr(marker_prefix.size()));
    if (!marker.ok()) return marker.status();
    if (!tracking::ArucoAvailable()) return tracking::ArucoMissing("--scale-from marker:");
    object.marker = *marker;
    return object;
  }
  return InvalidArgument("--scale-from '" + scale_from +
                         "': expected board:chessboard:COLSxROWS:SQUARE_MM, marker:DICT:ID:SIZE_MM (e.g. marker:4x4_50:7:100) "
                         "or height:LENGTH (the camera's height above the ground, e.g. height:1.2m)");
}

// The object's points in one frame (the board's inner corners, the marker's four corners), or
// nothing when it is not seen whole.
Expected<std::optional<std::vector<Eigen::Vector2d>>> FindObject(const cv::Mat& grey, const ScaleObject& object) {
  std::vector<Eigen::Vector2d> points;
  if (object.board) {
    std::optional<std::vector<cv::Point2f>> corners = tracking::FindChessboard(grey, *object.board);
    if (!corners) return std::optional<std::vector<Eigen::Vector2d>>{};
    for (const cv::Point2f& p : *corners) points.emplace_back(p.x, p.y);
    return std::optional<std::vector<Eigen::Vector2d>>(std::move(points));
  }
  Expected<std::optional<std::array<cv::Point2f, 4>>> corners = tracking::FindMarker(grey, *object.marker);
  if (!corners.ok()) return corners.status();
  if (!*corners) return std::optional<std::vector<Eigen::Vector2d>>{};
  for (const cv::Point2f& p : **corners) points.emplace_back(p.x, p.y);
  return std::optional<std::vector<Eigen::Vector2d>>(std::move(points));
}

// The map's `segment` in metres: every position and translation times the scale, the unit and its
// source set.
ScaleFromResult ApplyScale(const reconstruction::MetricScale& scale, std::string source, std::uint32_t segment, bool several_segments,
                           v1::MapSnapshot* map) {
  const double s = scale.metres_per_unit;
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
  result.scale = scale;
  result.source = std::move(source);
  if (several_segments) result.source += " (segment " + std::to_string(segment) + "; the others keep map units)";
  map->set_unit(v1::MAP_UNIT_METRES);
  map->set_scale_source(result.source);
  map->set_scaled_segment(segment);
  return result;
}

}  // namespace

Status CheckScaleFrom(const std::string& scale_from, const std::string& source_uri) {
  Expected<ScaleObject> object = ParseScaleObject(scale_from);
  if (!object.ok()) return object.status();
  if (object->camera_height_metres) return Status::Ok();  // from the map alone: any source
  Expected<capture::SourceUri> uri = capture::SourceUri::Parse(source_uri);
  if (!uri.ok()) return uri.status();
  if (uri->scheme() != "replay" && uri->scheme() != "synthetic") {
    return InvalidArgument("--scale-from reads the source a second time, which a live camera cannot do: record it first "
                           "(parasight record " + source_uri + " --out cam.psrec) and reconstruct replay:cam.psrec");
  }
  return Status::Ok();
}

Expected<ScaleFromResult> ScaleMapFrom(const std::string& scale_from, const std::string& source_uri, v1::MapSnapshot* map,
                                       int max_frames) {
  Expected<ScaleObject> object = ParseScaleObject(scale_from);
  if (!object.ok()) return object.status();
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
  if (object->camera_height_metres) {
    std::vector<Eigen::Vector3d> points, centres;
    for (const v1::MapPoint& p : map->points()) {
      if (p.segment() == segment) points.emplace_back(p.position().x(), p.position().y(), p.position().z());
    }
    for (const auto& [frame, pose] : posed) centres.push_back(pose.Center());
    Expected<reconstruction::MetricScale> scale = reconstruction::ScaleFromCameraHeight(points, centres, *object->camera_height_metres);
    if (!scale.ok()) return scale.status();
    return ApplyScale(*scale, object->ToString() + " over a plane of " + std::to_string(scale->corners_used) + " points",
                      segment, cameras_per_segment.size() > 1, map);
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
    Expected<std::optional<std::vector<Eigen::Vector2d>>> points = FindObject(frame->grey, *object);
    if (!points.ok()) return points.status();
    if (!*points) continue;
    reconstruction::BoardSighting s;
    s.cam_from_world = posed.at(id);
    s.corners = std::move(**points);
    sightings.push_back(std::move(s));
  }
  if (Status stopped = (*source)->Stop(); !stopped.ok()) return stopped;
  const Expected<reconstruction::MetricScale> scale = [&] {
    if (!object->board) return reconstruction::ScaleFromMarker(sightings, intrinsics, object->marker->side_metres);
    const reconstruction::BoardGeometry geometry{object->board->corners_across, object->board->corners_down,
                                                 object->board->square_metres};
    return reconstruction::ScaleFromBoard(sightings, intrinsics, geometry);
  }();
  if (!scale.ok()) return scale.status();

  return ApplyScale(*scale, object->ToString() + " in " + std::to_string(scale->sightings) + " frames", segment,
                    cameras_per_segment.size() > 1, map);
}

}  // namespace parasight::cli
