// libcamera: what this machine allows (the manager starts; an unknown id is a clear error); tests
// that need a camera skip (exit 77 through tests/support/gtest_main.cpp) where there is none.

#include <gtest/gtest.h>

#include "parasight/capture/libcamera_source.h"
#include "parasight/capture/open_source.h"

namespace parasight::capture {
namespace {

TEST(Libcamera, TheCameraManagerStartsAndListsCameras) {
  Expected<std::vector<LibcameraCameraInfo>> cameras = ListLibcameraCameras();
  ASSERT_TRUE(cameras.ok()) << cameras.status().ToString();
  EXPECT_FALSE(LibcameraVersion().empty());
  for (const LibcameraCameraInfo& camera : *cameras) EXPECT_FALSE(camera.id.empty());
}

TEST(Libcamera, AnUnknownCameraIdIsNotFoundAndNamesThosePresent) {
  Expected<std::unique_ptr<FrameSource>> source = OpenSource("libcamera:/base/no/such/camera@99");
  ASSERT_FALSE(source.ok());
  EXPECT_EQ(source.status().code(), StatusCode::kNotFound);
  EXPECT_NE(source.status().message().find("cameras present"), std::string::npos) << source.status().message();
}

TEST(Libcamera, BadParametersAreRejected) {
  EXPECT_EQ(OpenSource("libcamera:").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(OpenSource("libcamera:cam?width=-1&height=2").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(OpenSource("libcamera:cam?fps=30").status().code(), StatusCode::kInvalidArgument);
  LibcameraSourceOptions options;
  options.camera_id = "cam";
  options.buffers = 0;
  std::string why;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("buffers"), std::string::npos) << why;
  EXPECT_EQ(LibcameraSource::Open(options).status().code(), StatusCode::kInvalidArgument);  // before the camera manager
}

TEST(LibcameraWithACamera, StreamsFramesWithIncreasingTimestamps) {
  Expected<std::vector<LibcameraCameraInfo>> cameras = ListLibcameraCameras();
  if (!cameras.ok() || cameras->empty()) GTEST_SKIP() << "no libcamera camera on this machine";
  Expected<std::unique_ptr<FrameSource>> source = OpenSource("libcamera:" + cameras->front().id);
  ASSERT_TRUE(source.ok()) << source.status().ToString();
  ASSERT_TRUE((*source)->Start().ok());
  std::int64_t previous = -1;
  for (int i = 0; i < 10; ++i) {
    Expected<Frame> frame = (*source)->Next(std::chrono::milliseconds(2000));
    ASSERT_TRUE(frame.ok()) << frame.status().ToString();
    EXPECT_GT(frame->device_time.nanoseconds(), previous);
    previous = frame->device_time.nanoseconds();
    EXPECT_EQ(frame->grey.type(), CV_8UC1);
  }
  EXPECT_TRUE((*source)->Stop().ok());
}

}  // namespace
}  // namespace parasight::capture
