#include "parasight/io/map_files.h"

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <map>

#include <cstring>
#include <memory>

#include "foxglove/FrameTransform.pb.h"
#include "foxglove/PointCloud.pb.h"
#include "foxglove/PosesInFrame.pb.h"
#include "parasight/capture/mcap.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"

namespace parasight::io {
namespace {

Eigen::Vector3d PointFrom(const v1::Vector3& m) { return {m.x(), m.y(), m.z()}; }

// The camera's place in the map: world_from_cam, in Foxglove's Pose.
void SetWorldFromCamera(const Pose& cam_from_world, foxglove::Vector3* position, foxglove::Quaternion* orientation) {
  const Eigen::Vector3d centre = cam_from_world.Center();
  const Eigen::Quaterniond q = cam_from_world.rotation().conjugate();
  position->set_x(centre.x());
  position->set_y(centre.y());
  position->set_z(centre.z());
  orientation->set_x(q.x());
  orientation->set_y(q.y());
  orientation->set_z(q.z());
  orientation->set_w(q.w());
}

// map.mcap: "/parasight/map" (the snapshot as the protocol has it), "/map/points"
// (foxglove.PointCloud of x y z float32 and the grey level), "/camera/poses" (foxglove.PosesInFrame,
// every camera) and "/tf" (foxglove.FrameTransform map -> camera at each camera's time), so
// Foxglove's 3D panel shows the map and plays the camera along its path.
Expected<std::string> MapMcap(const v1::MapSnapshot& map) {
  Expected<std::unique_ptr<capture::McapWriter>> writer = capture::McapWriter::CreateInMemory();
  if (!writer.ok()) return writer.status();
  capture::McapWriter& w = **writer;
  const std::map<std::string, std::string> unit = {
      {"unit", map.unit() == v1::MAP_UNIT_METRES ? "metres" : "map units"}, {"scale_source", map.scale_source()}};
  const std::uint16_t snapshot = w.AddProtobufChannel("/parasight/map", v1::MapSnapshot::descriptor(), unit);
  const std::uint16_t cloud = w.AddProtobufChannel("/map/points", foxglove::PointCloud::descriptor(), unit);
  const std::uint16_t poses = w.AddProtobufChannel("/camera/poses", foxglove::PosesInFrame::descriptor(), unit);
  const std::uint16_t tf = w.AddProtobufChannel("/tf", foxglove::FrameTransform::descriptor(), unit);
  std::int64_t last_ns = 0;
  for (const v1::MapCamera& c : map.cameras()) last_ns = std::max(last_ns, c.device_time_ns());
  const std::uint64_t last = static_cast<std::uint64_t>(std::max<std::int64_t>(0, last_ns));
  if (Status s = w.WriteMessage(snapshot, last, map.SerializeAsString()); !s.ok()) return s;

  foxglove::PointCloud points;
  capture::SetTimestamp(points.mutable_timestamp(), last_ns);
  points.set_frame_id("map");
  points.mutable_pose()->mutable_orientation()->set_w(1.0);
  points.mutable_pose()->mutable_position();
  points.set_point_stride(16);
  const char* names[4] = {"x", "y", "z", "grey"};
  for (int i = 0; i < 4; ++i) {
    foxglove::PackedElementField* f = points.add_fields();
    f->set_name(names[i]);
    f->set_offset(static_cast<std::uint32_t>(4 * i));
    f->set_type(foxglove::PackedElementField::FLOAT32);
  }
  std::string data(16 * static_cast<std::size_t>(map.points_size()), '\0');
  for (int i = 0; i < map.points_size(); ++i) {
    const v1::MapPoint& p = map.points(i);
    const std::uint32_t rgb = p.colour_rgb();
    const float values[4] = {static_cast<float>(p.position().x()), static_cast<float>(p.position().y()),
                             static_cast<float>(p.position().z()),
                             rgb != 0 ? static_cast<float>((rgb >> 8) & 0xFF) : 200.0F};
    std::memcpy(data.data() + 16 * static_cast<std::size_t>(i), values, sizeof values);  // little-endian machine
  }
  points.set_data(std::move(data));
  if (Status s = w.WriteMessage(cloud, last, points.SerializeAsString()); !s.ok()) return s;

  foxglove::PosesInFrame path;
  capture::SetTimestamp(path.mutable_timestamp(), last_ns);
  path.set_frame_id("map");
  for (const v1::MapCamera& c : map.cameras()) {
    foxglove::Pose* pose = path.add_poses();
    SetWorldFromCamera(FromMessage(c.cam_from_world()), pose->mutable_position(), pose->mutable_orientation());
  }
  if (Status s = w.WriteMessage(poses, last, path.SerializeAsString()); !s.ok()) return s;

  for (const v1::MapCamera& c : map.cameras()) {
    foxglove::FrameTransform t;
    capture::SetTimestamp(t.mutable_timestamp(), c.device_time_ns());
    t.set_parent_frame_id("map");
    t.set_child_frame_id("camera");
    SetWorldFromCamera(FromMessage(c.cam_from_world()), t.mutable_translation(), t.mutable_rotation());
    if (Status s = w.WriteMessage(tf, static_cast<std::uint64_t>(std::max<std::int64_t>(0, c.device_time_ns())), t.SerializeAsString());
        !s.ok()) {
      return s;
    }
  }
  if (Status s = w.Close(); !s.ok()) return s;
  return w.bytes();
}

}  // namespace

Pose FromMessage(const v1::Pose& m) {
  const Eigen::Quaterniond q(m.rotation().w(), m.rotation().x(), m.rotation().y(), m.rotation().z());
  return Pose(q.norm() > 0 ? q.normalized() : Eigen::Quaterniond::Identity(),
              Eigen::Vector3d(m.translation().x(), m.translation().y(), m.translation().z()));
}

Intrinsics FromMessage(const v1::Intrinsics& m) {
  Intrinsics k;
  k.width = static_cast<int>(m.width());
  k.height = static_cast<int>(m.height());
  k.fx = m.fx();
  k.fy = m.fy();
  k.cx = m.cx();
  k.cy = m.cy();
  switch (m.distortion()) {
    case v1::DISTORTION_BROWN: k.model = DistortionModel::kBrown; break;
    case v1::DISTORTION_POELMAN_3D: k.model = DistortionModel::kPoelman3D; break;
    case v1::DISTORTION_FISHEYE: k.model = DistortionModel::kFisheye; break;
    default: k.model = DistortionModel::kNone; break;
  }
  k.k1 = m.k1();
  k.k2 = m.k2();
  k.p1 = m.p1();
  k.p2 = m.p2();
  k.k3 = m.k3();
  k.k4 = m.k4();
  k.k5 = m.k5();
  k.k6 = m.k6();
  k.kappa = m.kappa();
  return k;
}

namespace {

Expected<std::vector<NamedFile>> OneWorldFiles(const v1::MapSnapshot& map, v1::ExportFormat format) {
  std::vector<NamedFile> files;
  switch (format) {
    case v1::EXPORT_PLY: {
      std::vector<ColouredPoint> cloud;
      cloud.reserve(static_cast<std::size_t>(map.points_size()));
      for (const v1::MapPoint& p : map.points()) {
        const std::uint32_t rgb = p.colour_rgb();
        ColouredPoint c{PointFrom(p.position()), 200, 200, 200};
        if (rgb != 0) {
          c.r = static_cast<std::uint8_t>(rgb >> 16);
          c.g = static_cast<std::uint8_t>(rgb >> 8);
          c.b = static_cast<std::uint8_t>(rgb);
        }
        cloud.push_back(c);
      }
      files.push_back({"points.ply", FormatPly(cloud)});
      break;
    }
    case v1::EXPORT_TUM: {
      std::vector<StampedPose> poses;
      for (const v1::MapCamera& c : map.cameras()) poses.push_back({static_cast<double>(c.device_time_ns()) * 1e-9, FromMessage(c.cam_from_world())});
      files.push_back({"poses.tum", FormatTum(poses)});
      break;
    }
    case v1::EXPORT_COLMAP_TEXT: {
      std::vector<ColmapImage> images;
      for (const v1::MapCamera& c : map.cameras()) {
        char name[40];
        std::snprintf(name, sizeof(name), "frame_%06llu", static_cast<unsigned long long>(c.frame_id()));
        images.push_back({name, FromMessage(c.cam_from_world()), {}, {}});
      }
      std::vector<ColmapPoint> points;
      for (const v1::MapPoint& p : map.points()) {
        ColmapPoint point;
        point.id = static_cast<std::int64_t>(p.point_id()) + 1;  // COLMAP ids start at 1
        point.position = PointFrom(p.position());
        point.error = p.rms_error_px();
        points.push_back(point);
      }
      const ColmapModel model = FormatColmapText(FromMessage(map.cameras(map.cameras_size() - 1).intrinsics()), images, points);
      files.push_back({"colmap/cameras.txt", model.cameras});
      files.push_back({"colmap/images.txt", model.images});
      files.push_back({"colmap/points3D.txt", model.points});
      break;
    }
    case v1::EXPORT_MCAP: {
      Expected<std::string> mcap = MapMcap(map);
      if (!mcap.ok()) return mcap.status();
      files.push_back({"map.mcap", std::move(*mcap)});
      break;
    }
    default:
      return InvalidArgument("unknown export format " + std::to_string(static_cast<int>(format)));
  }
  return files;
}

}  // namespace

std::map<std::uint32_t, v1::MapSnapshot> SplitBySegment(const v1::MapSnapshot& map) {
  std::map<std::uint32_t, v1::MapSnapshot> segments;
  for (const v1::MapCamera& c : map.cameras()) *segments[c.segment()].add_cameras() = c;
  for (const v1::MapPoint& p : map.points()) {
    if (auto it = segments.find(p.segment()); it != segments.end()) *it->second.add_points() = p;
  }
  for (auto& [segment, part] : segments) {
    part.set_version(map.version());
    // The metric scale holds in the segment it was fixed in; the others are in map units.
    if (map.unit() == v1::MAP_UNIT_METRES && segment == map.scaled_segment()) {
      part.set_unit(v1::MAP_UNIT_METRES);
      part.set_scale_source(map.scale_source());
      part.set_scaled_segment(segment);
    }
  }
  return segments;
}

Expected<std::vector<NamedFile>> MapFiles(const v1::MapSnapshot& map, v1::ExportFormat format) {
  if (map.cameras_size() == 0) return Status(StatusCode::kUnavailable, "the map is empty: no block has been solved yet");
  const std::map<std::uint32_t, v1::MapSnapshot> segments = SplitBySegment(map);
  if (segments.size() == 1) return OneWorldFiles(map, format);
  // Segments that never joined are in worlds of their own: one set of files each, and the largest
  // also at the top.
  const auto largest = std::max_element(segments.begin(), segments.end(), [](const auto& a, const auto& b) {
    return a.second.cameras_size() < b.second.cameras_size();
  });
  Expected<std::vector<NamedFile>> files = OneWorldFiles(largest->second, format);
  if (!files.ok()) return files.status();
  for (const auto& [segment, part] : segments) {
    Expected<std::vector<NamedFile>> own = OneWorldFiles(part, format);
    if (!own.ok()) return own.status();
    for (NamedFile& f : *own) files->push_back({"segment-" + std::to_string(segment) + "/" + f.name, std::move(f.content)});
  }
  return files;
}

Status WriteNamedFiles(const std::string& dir, const std::vector<NamedFile>& files, unsigned permissions) {
  for (const NamedFile& f : files) {
    if (f.name.empty() || f.name.front() == '/' || f.name.find("..") != std::string::npos) {
      return InvalidArgument("refusing file name '" + f.name + "'");
    }
    const std::string path = dir + "/" + f.name;
    if (Status s = EnsureDirectory(path.substr(0, path.rfind('/'))); !s.ok()) return s;
    if (Status s = WriteFileAtomically(path, f.content, permissions); !s.ok()) return s;
  }
  return Status::Ok();
}

Status WriteSessionDirectory(const std::string& dir, const v1::MapSnapshot& map, const std::string& session_json) {
  std::vector<NamedFile> all;
  if (map.cameras_size() > 0) {
    for (v1::ExportFormat format : {v1::EXPORT_PLY, v1::EXPORT_TUM, v1::EXPORT_COLMAP_TEXT}) {
      Expected<std::vector<NamedFile>> files = MapFiles(map, format);
      if (!files.ok()) return files.status();
      for (NamedFile& f : *files) all.push_back(std::move(f));
    }
  }
  // A session is a map of someone's space: readable by the daemon's group, not by everyone.
  constexpr unsigned kSessionPermissions = 0640;
  if (Status s = WriteNamedFiles(dir, all, kSessionPermissions); !s.ok()) return s;
  // map.pb last, so a map.pb on disk always has its text files of the same version (or newer) beside it.
  std::string bytes;
  if (!map.SerializeToString(&bytes)) return Internal("cannot serialize the map");
  if (Status s = WriteFileAtomically(dir + "/session.json", session_json, kSessionPermissions); !s.ok()) return s;
  return WriteFileAtomically(dir + "/map.pb", bytes, kSessionPermissions);
}

Expected<v1::MapSnapshot> ReadSessionMap(const std::string& dir) {
  const std::string path = dir + "/map.pb";
  Expected<std::string> bytes = ReadWholeFile(path);
  if (!bytes.ok()) return NotFound(path + ": no map (not a session directory, or no block solved yet)");
  v1::MapSnapshot map;
  if (!map.ParseFromString(*bytes)) return Corrupt(path + ": truncated or damaged (it does not parse as a parasight.v1.MapSnapshot)");
  // A protobuf cut at a field boundary still parses, as a smaller map. session.json beside it
  // counts what the map of its version held: the same version with fewer cameras or points is a
  // damaged file, not an early map.
  if (Expected<std::string> json = ReadWholeFile(dir + "/session.json"); json.ok()) {
    auto number = [&](const char* key) -> long long {
      const std::string needle = std::string("\"") + key + "\": ";
      const auto at = json->find(needle);
      return at == std::string::npos ? -1 : std::atoll(json->c_str() + at + needle.size());
    };
    const long long version = number("map_version"), cameras = number("cameras"), points = number("points");
    if (version >= 0 && static_cast<long long>(map.version()) == version &&
        ((cameras >= 0 && map.cameras_size() < cameras) || (points >= 0 && map.points_size() < points))) {
      return Corrupt(path + ": truncated or damaged (" + std::to_string(map.cameras_size()) + " cameras and " +
                     std::to_string(map.points_size()) + " points, where session.json counts " + std::to_string(cameras) +
                     " and " + std::to_string(points) + " for map version " + std::to_string(version) + ")");
    }
  }
  return map;
}

}  // namespace parasight::io
