#pragma once
// ArUco markers (OpenCV's aruco module): a printed square of known size and id that fixes a map's
// metric scale when it is seen in posed frames (`parasight reconstruct --scale-from marker:...`).
// Built only where OpenCV has the aruco module (ArucoAvailable()); elsewhere finding one fails with
// that reason.

#include <array>
#include <optional>
#include <string>

#include <opencv2/core.hpp>

#include "parasight/common/status.h"

namespace parasight::tracking {

// Whether this build can find ArUco markers.
bool ArucoAvailable();
// kUnsupported saying that `what` needs OpenCV's aruco module, which this build lacks.
Status ArucoMissing(const std::string& what);

// OpenCV's id (cv::aruco::PREDEFINED_DICTIONARY_NAME) of a dictionary named as MarkerSpec names
// them ("4x4_50", "DICT_4X4_50", "original"), and how many codes it has; -1 and 0 when unknown.
int ArucoDictionaryId(const std::string& name);
int ArucoDictionaryCodes(const std::string& name);
// The name in MarkerSpec's form ("DICT_4X4_50" -> "4x4_50"); unchanged when unknown.
std::string ArucoDictionaryName(const std::string& name);

// A printed or measured length: millimetres when bare ("100"), or with a unit ("100mm", "10cm",
// "0.1m"), in metres; kInvalidArgument otherwise.
Expected<double> ParseLengthMetres(const std::string& text);

struct MarkerSpec {
  std::string dictionary = "4x4_50";  // OpenCV's predefined dictionaries: 4x4_50 ... 7x7_1000, original
  int id = 0;
  double side_metres = 0.1;  // the black square's side, border included (as printed)

  // "DICT:ID:SIZE", SIZE in millimetres ("100", "100mm") or with a unit ("10cm", "0.1m"),
  // e.g. "4x4_50:7:100" for marker 7 of DICT_4X4_50 printed 100 mm wide.
  static Expected<MarkerSpec> Parse(const std::string& text);
  std::string ToString() const;  // "4x4_50:7:100mm"
};

// The marker's four corners in an 8-bit grey image (clockwise from its top-left, as printed),
// refined to subpixel, or nothing when it is not in view whole. kUnsupported without aruco.
Expected<std::optional<std::array<cv::Point2f, 4>>> FindMarker(const cv::Mat& grey, const MarkerSpec& marker);

}  // namespace parasight::tracking
