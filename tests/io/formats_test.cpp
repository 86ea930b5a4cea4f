// The OpenCV calibration YAML every lens model is read from and written to, and the map split by segment.

#include "parasight/io/formats.h"

#include <sys/stat.h>

#include <filesystem>

#include "parasight/io/atomic_file.h"
#include "parasight/io/map_files.h"

#include <string>

#include <gtest/gtest.h>

namespace parasight::io {
namespace {

std::string Calibration(const std::string& coefficients, int count, const std::string& model_line = "") {
  return "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n"
         "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 517.3, 0., 318.6, 0., 516.5, 255.3, 0., 0., 1. ]\n"
         "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: " +
         std::to_string(count) + "\n   dt: d\n   data: [ " + coefficients + " ]\n" + model_line;
}

TEST(OpenCvCalibration, FiveCoefficientsAreReadAsBrownWithK3AndTangentialTerms) {
  Expected<Intrinsics> k = ParseOpenCvCalibration(Calibration("0.2624, -0.9531, -0.0054, 0.0026, 1.1633", 5));
  ASSERT_TRUE(k.ok()) << k.status().ToString();
  EXPECT_EQ(k->model, DistortionModel::kBrown);
  EXPECT_DOUBLE_EQ(k->k1, 0.2624);
  EXPECT_DOUBLE_EQ(k->k2, -0.9531);
  EXPECT_DOUBLE_EQ(k->p1, -0.0054);
  EXPECT_DOUBLE_EQ(k->p2, 0.0026);
  EXPECT_DOUBLE_EQ(k->k3, 1.1633);
  EXPECT_DOUBLE_EQ(k->fx, 517.3);
  EXPECT_DOUBLE_EQ(k->cy, 255.3);
}

TEST(OpenCvCalibration, FourAndEightCoefficientsAreRead) {
  Expected<Intrinsics> four = ParseOpenCvCalibration(Calibration("-0.1, 0.01, 0.001, -0.002", 4));
  ASSERT_TRUE(four.ok()) << four.status().ToString();
  EXPECT_EQ(four->model, DistortionModel::kBrown);
  EXPECT_DOUBLE_EQ(four->p2, -0.002);
  EXPECT_DOUBLE_EQ(four->k3, 0.0);
  Expected<Intrinsics> eight = ParseOpenCvCalibration(Calibration("-0.1, 0.01, 0.001, -0.002, 0.003, 0.2, 0.03, 0.004", 8,
                                                                  "distortion_model: rational_polynomial\n"));
  ASSERT_TRUE(eight.ok()) << eight.status().ToString();
  EXPECT_DOUBLE_EQ(eight->k4, 0.2);
  EXPECT_DOUBLE_EQ(eight->k5, 0.03);
  EXPECT_DOUBLE_EQ(eight->k6, 0.004);
}

TEST(OpenCvCalibration, FisheyeModelIsReadWithItsFourCoefficients) {
  Expected<Intrinsics> k = ParseOpenCvCalibration(Calibration("0.05, -0.01, 0.003, -0.0005", 4, "distortion_model: fisheye\n"));
  ASSERT_TRUE(k.ok()) << k.status().ToString();
  EXPECT_EQ(k->model, DistortionModel::kFisheye);
  EXPECT_DOUBLE_EQ(k->k1, 0.05);
  EXPECT_DOUBLE_EQ(k->k4, -0.0005);
  // The wrong number of coefficients for a fisheye is refused by name.
  Expected<Intrinsics> bad = ParseOpenCvCalibration(Calibration("0.05, -0.01, 0.003, -0.0005, 0.1", 5, "distortion_model: fisheye\n"));
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("fisheye"), std::string::npos);
}

TEST(OpenCvCalibration, UnsupportedLayoutsAreRefusedByName) {
  Expected<Intrinsics> three = ParseOpenCvCalibration(Calibration("0.1, 0.2, 0.3", 3));
  ASSERT_FALSE(three.ok());
  EXPECT_NE(three.status().message().find("4, 5 or 8"), std::string::npos);
  Expected<Intrinsics> unknown = ParseOpenCvCalibration(Calibration("0.1, 0.2, 0.0, 0.0", 4, "distortion_model: mystery\n"));
  ASSERT_FALSE(unknown.ok());
  EXPECT_NE(unknown.status().message().find("mystery"), std::string::npos);
}

TEST(OpenCvCalibration, EveryModelSurvivesAWriteAndReadBack) {
  Intrinsics base = Intrinsics::FromFieldOfView(640, 480, 60);
  std::vector<Intrinsics> lenses;
  Intrinsics k = base;
  lenses.push_back(k);
  k.model = DistortionModel::kBrown;
  k.k1 = 0.26, k.k2 = -0.95, k.p1 = -0.005, k.p2 = 0.0026, k.k3 = 1.16;
  lenses.push_back(k);
  k.k4 = 0.1, k.k5 = 0.02, k.k6 = 0.003;
  lenses.push_back(k);
  k = base;
  k.model = DistortionModel::kFisheye;
  k.k1 = 0.05, k.k2 = -0.01, k.k3 = 0.003, k.k4 = -0.0005;
  lenses.push_back(k);
  k = base;
  k.model = DistortionModel::kPoelman3D;
  k.kappa = 0.4;
  lenses.push_back(k);
  for (const Intrinsics& lens : lenses) {
    Expected<Intrinsics> back = ParseOpenCvCalibration(FormatOpenCvCalibration(lens));
    ASSERT_TRUE(back.ok()) << DistortionModelName(lens.model) << ": " << back.status().ToString();
    EXPECT_EQ(back->model, lens.model);
    const DistortionCoefficients a = lens.Coefficients(), b = back->Coefficients();
    for (std::size_t i = 0; i < a.size(); ++i) EXPECT_DOUBLE_EQ(a[i], b[i]) << DistortionModelName(lens.model) << " " << i;
    EXPECT_DOUBLE_EQ(back->fx, lens.fx);
  }
}

}  // namespace
}  // namespace parasight::io

namespace parasight::io {
namespace {

unsigned ModeOf(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0 ? static_cast<unsigned>(st.st_mode & 0777) : 0u;
}

TEST(MapFiles, ASegmentScaledToMetresKeepsItsUnitWhenTheMapIsSplitAndTheOthersKeepMapUnits) {
  v1::MapSnapshot map;
  map.set_version(3);
  for (std::uint32_t segment : {0u, 1u, 1u}) map.add_cameras()->set_segment(segment);
  map.add_points()->set_segment(1);
  map.set_unit(v1::MAP_UNIT_METRES);
  map.set_scale_source("marker:4x4_50:7:100mm in 9 frames (segment 1; the others keep map units)");
  map.set_scaled_segment(1);
  const std::map<std::uint32_t, v1::MapSnapshot> parts = SplitBySegment(map);
  ASSERT_EQ(parts.size(), 2U);
  EXPECT_EQ(parts.at(1).unit(), v1::MAP_UNIT_METRES);
  EXPECT_EQ(parts.at(1).scale_source(), map.scale_source());
  EXPECT_EQ(parts.at(1).points_size(), 1);
  EXPECT_EQ(parts.at(0).unit(), v1::MAP_UNIT_ARBITRARY);
  EXPECT_TRUE(parts.at(0).scale_source().empty());
  EXPECT_EQ(parts.at(0).version(), 3U);
}

TEST(AtomicFile, OutputsFollowTheUmaskAndSessionFilesAreNotWorldReadable) {
  char dir_template[] = "/tmp/parasight-atomic-XXXXXX";
  ASSERT_NE(::mkdtemp(dir_template), nullptr);
  const std::string dir = dir_template;
  const mode_t old_mask = ::umask(022);
  EXPECT_EQ(CurrentUmask(), 022u);
  ASSERT_TRUE(WriteFileAtomically(dir + "/out.txt", "x").ok());
  EXPECT_EQ(ModeOf(dir + "/out.txt"), 0644u);
  v1::MapSnapshot empty;
  ASSERT_TRUE(EnsureDirectory(dir + "/session").ok());
  ASSERT_TRUE(WriteSessionDirectory(dir + "/session", empty, "{}").ok());
  EXPECT_EQ(ModeOf(dir + "/session/map.pb"), 0640u);
  EXPECT_EQ(ModeOf(dir + "/session/session.json"), 0640u);
  // A stricter umask (a systemd unit's UMask=0077) takes more away, never less.
  ::umask(077);
  EXPECT_EQ(CurrentUmask(), 077u);
  ASSERT_TRUE(WriteFileAtomically(dir + "/private.txt", "x").ok());
  EXPECT_EQ(ModeOf(dir + "/private.txt"), 0600u);
  ::umask(old_mask);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace parasight::io
