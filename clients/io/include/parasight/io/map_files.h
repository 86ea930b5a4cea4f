#pragma once
// A map as the protocol carries it (v1::MapSnapshot) turned into the files users open elsewhere:
// points.ply, poses.tum (camera-to-world, time in seconds of device time) and COLMAP's text model
// (cameras.txt, images.txt, points3D.txt; images named frame_NNNNNN, without 2D points, since the
// snapshot carries positions, not observations). Used by parasightd's session directory and export
// request, and by `parasight export`.

#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "parasight.pb.h"
#include "parasight/common/intrinsics.h"
#include "parasight/common/pose.h"
#include "parasight/common/status.h"

namespace parasight::io {

struct NamedFile {
  std::string name;  // relative path, e.g. "colmap/images.txt"
  std::string content;
};

// Writes each file under `dir` (creating sub-folders), atomically. A name that is absolute or
// contains ".." is refused: names may come from a daemon. `permissions` as WriteFileAtomically's.
Status WriteNamedFiles(const std::string& dir, const std::vector<NamedFile>& files, unsigned permissions = 0666);

// kUnavailable for an empty map; kInvalidArgument for EXPORT_UNSPECIFIED. A map whose segments
// never joined (FramePose.segment) is in several worlds: the largest segment's files come at the
// top, and every segment's under segment-N/.
Expected<std::vector<NamedFile>> MapFiles(const v1::MapSnapshot& map, v1::ExportFormat format);

// The map's cameras and points by segment.
std::map<std::uint32_t, v1::MapSnapshot> SplitBySegment(const v1::MapSnapshot& map);

// Every format, plus map.pb (the snapshot itself) and session.json (counts and intrinsics): what
// a session directory holds. Files under `dir`, each written atomically and 0640 (less the umask):
// a session is a map of someone's space, for the daemon's group, not for everyone.
Status WriteSessionDirectory(const std::string& dir, const v1::MapSnapshot& map, const std::string& session_json);

// Reads DIR/map.pb back.
Expected<v1::MapSnapshot> ReadSessionMap(const std::string& dir);

Intrinsics FromMessage(const v1::Intrinsics& m);
Pose FromMessage(const v1::Pose& m);  // the rotation normalized (identity if zero)

}  // namespace parasight::io
