// ArUco markers: their specifications, and the marker of the synthetic marker scene found where its
// known corners project.

#include <gtest/gtest.h>

#include <algorithm>

#include "parasight/capture/synthetic/synthetic_camera.h"
#include "parasight/tracking/marker.h"

namespace parasight::tracking {
namespace {

using capture::synthetic::kMarkerPattern;
using capture::synthetic::SceneKind;
using capture::synthetic::SyntheticCamera;
using capture::synthetic::SyntheticCameraOptions;

TEST(Marker, SpecificationsAreParsedInMillimetresOrAnyUnitOrRefusedWithTheReason) {
  Expected<MarkerSpec> plain = MarkerSpec::Parse("4x4_50:7:100");
  ASSERT_TRUE(plain.ok()) << plain.status().ToString();
  EXPECT_EQ(plain->dictionary, "4x4_50");
  EXPECT_EQ(plain->id, 7);
  EXPECT_DOUBLE_EQ(plain->side_metres, 0.1);
  EXPECT_EQ(plain->ToString(), "4x4_50:7:100mm");
  Expected<MarkerSpec> opencv_name = MarkerSpec::Parse("DICT_6X6_250:249:0.2m");
  ASSERT_TRUE(opencv_name.ok()) << opencv_name.status().ToString();
  EXPECT_EQ(opencv_name->dictionary, "6x6_250");
  EXPECT_DOUBLE_EQ(opencv_name->side_metres, 0.2);
  EXPECT_DOUBLE_EQ(MarkerSpec::Parse("5x5_100:0:15cm")->side_metres, 0.15);
  struct Bad {
    const char* text;
    const char* reason;
  };
  for (const Bad& bad : {Bad{"4x4_50:7", "three fields"}, Bad{"9x9_50:7:100", "unknown dictionary"},
                         Bad{"4x4_50:50:100", "from 0 to 49"}, Bad{"4x4_50:x:100", "whole number"},
                         Bad{"4x4_50:7:-3", "positive length"}, Bad{"4x4_50:7:10ft", "positive length"}}) {
    Expected<MarkerSpec> spec = MarkerSpec::Parse(bad.text);
    ASSERT_FALSE(spec.ok()) << bad.text;
    EXPECT_EQ(spec.status().code(), StatusCode::kInvalidArgument);
    EXPECT_NE(spec.status().message().find(bad.reason), std::string::npos) << spec.status().message();
  }
}

TEST(Marker, TheSyntheticMarkerIsFoundWhereItsCornersProjectAndOtherIdsAreNot) {
  if (!ArucoAvailable()) GTEST_SKIP() << "this build has no OpenCV aruco module";
  SyntheticCameraOptions o;
  o.scene = SceneKind::kMarker;
  o.noise_sigma = 0.5;
  SyntheticCamera camera(o);
  MarkerSpec spec;
  spec.dictionary = kMarkerPattern.dictionary;
  spec.id = kMarkerPattern.id;
  spec.side_metres = kMarkerPattern.side_metres;
  MarkerSpec other = spec;
  other.id = kMarkerPattern.id + 1;
  int found = 0, whole_in_view = 0;
  double worst_px = 0;
  for (int i = 0; i < 300; i += 10) {
    const SyntheticCamera::Rendered frame = camera.Render(i);
    std::array<Eigen::Vector2d, 4> truth;
    bool in_view = true;
    for (int k = 0; k < 4; ++k) {
      const Eigen::Vector3d c = frame.ground_truth->cam_from_world * kMarkerPattern.Corner(k);
      truth[static_cast<std::size_t>(k)] = frame.ground_truth->intrinsics.Project(c);
      in_view = in_view && c.z() > 0 && truth[static_cast<std::size_t>(k)].x() > 10 && truth[static_cast<std::size_t>(k)].y() > 10 &&
                truth[static_cast<std::size_t>(k)].x() < 630 && truth[static_cast<std::size_t>(k)].y() < 470;
    }
    whole_in_view += in_view;
    Expected<std::optional<std::array<cv::Point2f, 4>>> corners = FindMarker(frame.grey, spec);
    ASSERT_TRUE(corners.ok()) << corners.status().ToString();
    Expected<std::optional<std::array<cv::Point2f, 4>>> wrong = FindMarker(frame.grey, other);
    ASSERT_TRUE(wrong.ok());
    EXPECT_FALSE(wrong->has_value()) << "frame " << i << " has no marker " << other.id;
    if (!corners->has_value()) continue;
    ++found;
    for (std::size_t k = 0; k < 4; ++k) {
      const cv::Point2f p = (**corners)[k];
      // Pixel centres are at integer coordinates in both conventions.
      worst_px = std::max(worst_px, (Eigen::Vector2d(p.x, p.y) - truth[k]).norm());
    }
  }
  std::printf("marker found in %d of 30 frames (%d wholly in view), worst corner %.3f px from its projection\n", found,
              whole_in_view, worst_px);
  EXPECT_GE(found, whole_in_view * 8 / 10);
  EXPECT_GE(found, 15);
  EXPECT_LT(worst_px, 0.6);
}

}  // namespace
}  // namespace parasight::tracking
