#include <gtest/gtest.h>

#include <random>

#include <opencv2/imgproc.hpp>

#include "parasight/capture/decode.h"

namespace parasight::capture {
namespace {

cv::Mat Gradient(int width, int height) {
  cv::Mat image(height, width, CV_8UC1);
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) image.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>((x + 2 * y) & 255);
  }
  return image;
}

TEST(DecodePayload, YuyvGreyIsTheLumaChannelExactly) {
  const cv::Mat grey = Gradient(64, 48);
  std::vector<std::uint8_t> yuyv(64 * 48 * 2);
  for (int i = 0; i < 64 * 48; ++i) {
    yuyv[2 * i] = grey.data[i];
    yuyv[2 * i + 1] = static_cast<std::uint8_t>(i * 7);  // chroma must not leak into grey
  }
  Expected<DecodedImage> image = DecodePayload(yuyv, PixelFormat::kYuyv, 64, 48, {});
  ASSERT_TRUE(image.ok());
  EXPECT_EQ(cv::norm(image->grey, grey, cv::NORM_INF), 0.0);
  EXPECT_TRUE(image->colour.empty());
}

TEST(DecodePayload, Nv12AndGreyHonourTheRowStride) {
  const cv::Mat grey = Gradient(60, 40);
  const std::size_t stride = 64;
  std::vector<std::uint8_t> nv12(stride * 60, 128);
  for (int y = 0; y < 40; ++y) std::memcpy(&nv12[y * stride], grey.ptr(y), 60);
  Expected<DecodedImage> image = DecodePayload(nv12, PixelFormat::kNv12, 60, 40, {.want_colour = true}, stride);
  ASSERT_TRUE(image.ok()) << image.status().ToString();
  EXPECT_EQ(cv::norm(image->grey, grey, cv::NORM_INF), 0.0);
  EXPECT_EQ(image->colour.type(), CV_8UC3);
  Expected<DecodedImage> padded = DecodePayload(nv12, PixelFormat::kGrey, 60, 40, {}, stride);
  ASSERT_TRUE(padded.ok());
  EXPECT_EQ(cv::norm(padded->grey, grey, cv::NORM_INF), 0.0);
}

TEST(DecodePayload, ShortRawBuffersAreCorruptNotOverread) {
  std::vector<std::uint8_t> short_buffer(100);
  EXPECT_EQ(DecodePayload(short_buffer, PixelFormat::kYuyv, 64, 48, {}).status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(DecodePayload(short_buffer, PixelFormat::kNv12, 64, 48, {}).status().code(), StatusCode::kCorrupt);
}

TEST(DecodePayload, JpegDecodesToGreyAndColourAndChecksItsSize) {
  cv::Mat colour;
  cv::cvtColor(Gradient(96, 64), colour, cv::COLOR_GRAY2BGR);
  const std::vector<std::uint8_t> jpeg = EncodeJpeg(colour, 95);
  Expected<JpegSize> size = ReadJpegSize(jpeg);
  ASSERT_TRUE(size.ok());
  EXPECT_EQ(size->width, 96);
  EXPECT_EQ(size->height, 64);
  Expected<DecodedImage> image = DecodePayload(jpeg, PixelFormat::kMjpeg, 96, 64, {.want_colour = true});
  ASSERT_TRUE(image.ok()) << image.status().ToString();
  EXPECT_LT(cv::norm(image->grey, Gradient(96, 64), cv::NORM_L1) / (96 * 64), 3.0);
  EXPECT_EQ(image->colour.type(), CV_8UC3);
  EXPECT_EQ(DecodePayload(jpeg, PixelFormat::kMjpeg, 640, 480, {}).status().code(), StatusCode::kCorrupt);
  // Zero padding after the end-of-image marker, as UVC drivers leave it, is fine.
  std::vector<std::uint8_t> padded = jpeg;
  padded.resize(jpeg.size() + 500, 0);
  EXPECT_TRUE(DecodePayload(padded, PixelFormat::kMjpeg, 96, 64, {}).ok());
}

TEST(DecodePayload, EveryTruncationOfAJpegIsCorruptAndNeverCrashes) {
  const std::vector<std::uint8_t> jpeg = EncodeJpeg(Gradient(64, 48));
  int corrupt = 0;
  for (std::size_t cut = 0; cut < jpeg.size(); cut += 7) {
    std::vector<std::uint8_t> part(jpeg.begin(), jpeg.begin() + static_cast<std::ptrdiff_t>(cut));
    Expected<DecodedImage> image = DecodePayload(part, PixelFormat::kMjpeg, 64, 48, {});
    EXPECT_FALSE(image.ok()) << "cut at " << cut;
    corrupt += image.status().code() == StatusCode::kCorrupt;
  }
  EXPECT_EQ(corrupt, static_cast<int>((jpeg.size() + 6) / 7));
}

TEST(DecodePayload, RandomlyDamagedJpegsDecodeOrFailCleanly) {
  const std::vector<std::uint8_t> jpeg = EncodeJpeg(Gradient(64, 48));
  std::mt19937 random(7);
  int failed = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    std::vector<std::uint8_t> damaged = jpeg;
    const int flips = 1 + static_cast<int>(random() % 8);
    for (int f = 0; f < flips; ++f) damaged[random() % damaged.size()] = static_cast<std::uint8_t>(random());
    Expected<DecodedImage> image = DecodePayload(damaged, PixelFormat::kMjpeg, 0, 0, {});
    if (!image.ok()) {
      ++failed;
      EXPECT_EQ(image.status().code(), StatusCode::kCorrupt);
    } else {
      EXPECT_EQ(image->grey.type(), CV_8UC1);
    }
  }
  EXPECT_GT(failed, 1000);  // most damage is detected, none of it crashes
}

}  // namespace
}  // namespace parasight::capture
