#include "parasight/tracking/marker.h"

#include <cctype>
#include <cstdio>
#include <map>
#include <vector>

#ifdef PARASIGHT_HAVE_ARUCO
#include <opencv2/aruco.hpp>
#endif

namespace parasight::tracking {
namespace {

// OpenCV's predefined dictionary ids (cv::aruco::PREDEFINED_DICTIONARY_NAME), by the name users type.
const std::map<std::string, int>& Dictionaries() {
  static const std::map<std::string, int> names = {
      {"4x4_50", 0},  {"4x4_100", 1},  {"4x4_250", 2},  {"4x4_1000", 3},  {"5x5_50", 4},  {"5x5_100", 5},
      {"5x5_250", 6}, {"5x5_1000", 7}, {"6x6_50", 8},   {"6x6_100", 9},   {"6x6_250", 10}, {"6x6_1000", 11},
      {"7x7_50", 12}, {"7x7_100", 13}, {"7x7_250", 14}, {"7x7_1000", 15}, {"original", 16}};
  return names;
}

int CodesIn(const std::string& dictionary) {
  if (dictionary == "original") return 1024;
  return std::stoi(dictionary.substr(dictionary.find('_') + 1));
}

#ifdef PARASIGHT_HAVE_ARUCO
cv::Ptr<cv::aruco::Dictionary> DictionaryOf(const MarkerSpec& marker) {
  return cv::aruco::getPredefinedDictionary(Dictionaries().at(marker.dictionary));
}
#endif

}  // namespace

std::string ArucoDictionaryName(const std::string& name) {
  std::string lower = name;
  for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (lower.rfind("dict_", 0) == 0) lower = lower.substr(5);
  return Dictionaries().count(lower) != 0 ? lower : name;
}

int ArucoDictionaryId(const std::string& name) {
  auto it = Dictionaries().find(ArucoDictionaryName(name));
  return it == Dictionaries().end() ? -1 : it->second;
}

int ArucoDictionaryCodes(const std::string& name) {
  const std::string canonical = ArucoDictionaryName(name);
  return Dictionaries().count(canonical) != 0 ? CodesIn(canonical) : 0;
}

bool ArucoAvailable() {
#ifdef PARASIGHT_HAVE_ARUCO
  return true;
#else
  return false;
#endif
}

Status ArucoMissing(const std::string& what) {
  return Status(StatusCode::kUnsupported, what + " needs ArUco support: OpenCV's aruco module (Debian's libopencv-contrib-dev) "
                                                 "was not found when this build of parasight was made");
}

Expected<double> ParseLengthMetres(const std::string& text) {
  double value = 0;
  char unit[8] = {0};
  int used = 0;
  const int fields = std::sscanf(text.c_str(), "%lf%n%7s", &value, &used, unit);
  const std::string u = fields == 2 ? unit : "mm";
  const double metres_per = u == "mm" ? 1e-3 : u == "cm" ? 1e-2 : u == "m" ? 1.0 : 0.0;
  if (fields < 1 || metres_per == 0.0 || !(value > 0) || (fields == 1 && static_cast<std::size_t>(used) != text.size())) {
    return InvalidArgument("'" + text + "' is not a positive length (100, 100mm, 10cm or 0.1m)");
  }
  return value * metres_per;
}

Expected<MarkerSpec> MarkerSpec::Parse(const std::string& text) {
  const auto usage = [&](const std::string& why) {
    return InvalidArgument("marker '" + text + "': " + why + " (expected DICT:ID:SIZE_MM, e.g. 4x4_50:7:100)");
  };
  const std::size_t first = text.find(':');
  const std::size_t second = first == std::string::npos ? std::string::npos : text.find(':', first + 1);
  if (second == std::string::npos) return usage("three fields separated by ':'");
  MarkerSpec spec;
  spec.dictionary = ArucoDictionaryName(text.substr(0, first));
  if (Dictionaries().count(spec.dictionary) == 0) {
    std::string known;
    for (const auto& [name, id] : Dictionaries()) known += (known.empty() ? "" : ", ") + name;
    return usage("unknown dictionary '" + spec.dictionary + "'; known: " + known);
  }
  const std::string id = text.substr(first + 1, second - first - 1);
  int used = 0;
  if (std::sscanf(id.c_str(), "%d%n", &spec.id, &used) != 1 || static_cast<std::size_t>(used) != id.size() || spec.id < 0 ||
      spec.id >= CodesIn(spec.dictionary)) {
    return usage("the id must be a whole number from 0 to " + std::to_string(CodesIn(spec.dictionary) - 1));
  }
  Expected<double> side = ParseLengthMetres(text.substr(second + 1));
  if (!side.ok()) return usage("the size must be a positive length: 100, 100mm, 10cm or 0.1m");
  spec.side_metres = *side;
  if (spec.side_metres > 100.0) return usage("a marker over 100 m wide");
  return spec;
}

std::string MarkerSpec::ToString() const {
  char text[96];
  std::snprintf(text, sizeof text, "%s:%d:%gmm", dictionary.c_str(), id, side_metres * 1000.0);
  return text;
}

Expected<std::optional<std::array<cv::Point2f, 4>>> FindMarker(const cv::Mat& grey, const MarkerSpec& marker) {
#ifdef PARASIGHT_HAVE_ARUCO
  if (grey.empty() || grey.type() != CV_8UC1) return InvalidArgument("FindMarker: needs an 8-bit grey image");
  if (Dictionaries().count(marker.dictionary) == 0) return InvalidArgument("FindMarker: unknown dictionary " + marker.dictionary);
  cv::Ptr<cv::aruco::DetectorParameters> parameters = cv::aruco::DetectorParameters::create();
  parameters->cornerRefinementMethod = cv::aruco::CORNER_REFINE_SUBPIX;
  std::vector<std::vector<cv::Point2f>> corners;
  std::vector<int> ids;
  cv::aruco::detectMarkers(grey, DictionaryOf(marker), corners, ids, parameters);
  std::optional<std::array<cv::Point2f, 4>> found;
  for (std::size_t i = 0; i < ids.size(); ++i) {
    if (ids[i] != marker.id || corners[i].size() != 4) continue;
    // The same id twice in one image: which is the marker is unknown, so neither is used.
    if (found) return std::optional<std::array<cv::Point2f, 4>>{};
    found = std::array<cv::Point2f, 4>{corners[i][0], corners[i][1], corners[i][2], corners[i][3]};
  }
  return found;
#else
  (void)grey;
  (void)marker;
  return ArucoMissing("finding an ArUco marker");
#endif
}

}  // namespace parasight::tracking
