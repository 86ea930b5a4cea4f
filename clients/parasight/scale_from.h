#pragma once
// `parasight reconstruct --scale-from board:chessboard:COLSxROWS:SQUARE_MM | marker:DICT:ID:SIZE_MM`:
// the map in metres, from a chessboard or an ArUco marker seen in the sequence
// (reconstruction/metric_scale.h).

#include <string>

#include "parasight.pb.h"
#include "parasight/common/status.h"
#include "parasight/reconstruction/metric_scale.h"

namespace parasight::cli {

struct ScaleFromResult {
  reconstruction::MetricScale scale;
  std::string source;  // "chessboard:9x6:25 in 12 frames", "marker:4x4_50:7:100mm in 9 frames"
};

// Checks a --scale-from value and that the source can be read a second time (replays and the
// synthetic camera can; a live camera cannot: record it first).
Status CheckScaleFrom(const std::string& scale_from, const std::string& source_uri);

// Reads the source again, finds the board or marker in up to `max_frames` posed frames of the map's largest
// segment spread over the sequence, fixes the scale from them and applies it to `map` (positions
// and translations in metres, `unit` and `scale_source` set).
Expected<ScaleFromResult> ScaleMapFrom(const std::string& scale_from, const std::string& source_uri,
                                            v1::MapSnapshot* map, int max_frames = 60);

}  // namespace parasight::cli
