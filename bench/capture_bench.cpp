// Capture-side costs: MJPEG decode plus grey extraction per frame (ours: libjpeg-turbo decoding
// straight to luma; peer: cv::imdecode to grey in the same run), YUYV grey extraction, and replay
// speed in fast mode for a 640x480 MJPEG recording and for the hotel image folder.

#include <benchmark/benchmark.h>
#include <unistd.h>

#include <filesystem>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "parasight/capture/decode.h"
#include "parasight/capture/open_source.h"
#include "parasight/capture/recording.h"
#include "parasight/capture/synthetic/synthetic_camera.h"

namespace {

using namespace parasight;
using namespace parasight::capture;

// A realistic frame to compress: the synthetic camera's textured room, with sensor noise.
cv::Mat SceneFrame(int width, int height) {
  synthetic::SyntheticCameraOptions o;
  o.scene = synthetic::SceneKind::kRoom;
  o.width = width;
  o.height = height;
  o.noise_sigma = 1.0;
  synthetic::SyntheticCamera camera(o);
  return camera.Render(10).grey;
}

std::vector<std::uint8_t> SceneJpeg(int width, int height) {
  cv::Mat colour;
  cv::cvtColor(SceneFrame(width, height), colour, cv::COLOR_GRAY2BGR);
  return EncodeJpeg(colour, 85);  // webcams send YCbCr 4:2:0 JPEG around this quality
}

void BM_MjpegToGrey(benchmark::State& state) {
  const int width = static_cast<int>(state.range(0));
  const int height = static_cast<int>(state.range(1));
  const std::vector<std::uint8_t> jpeg = SceneJpeg(width, height);
  for (auto _ : state) {
    Expected<DecodedImage> image = DecodePayload(jpeg, PixelFormat::kMjpeg, width, height, {});
    if (!image.ok()) state.SkipWithError(image.status().ToString().c_str());
    benchmark::DoNotOptimize(image->grey.data);
  }
  state.counters["bytes"] = static_cast<double>(jpeg.size());
}

void BM_PeerImdecodeGrey(benchmark::State& state) {
  const int width = static_cast<int>(state.range(0));
  const int height = static_cast<int>(state.range(1));
  const std::vector<std::uint8_t> jpeg = SceneJpeg(width, height);
  for (auto _ : state) {
    cv::Mat grey = cv::imdecode(jpeg, cv::IMREAD_GRAYSCALE);
    benchmark::DoNotOptimize(grey.data);
  }
}

void BM_YuyvToGrey(benchmark::State& state) {
  const int width = static_cast<int>(state.range(0));
  const int height = static_cast<int>(state.range(1));
  std::vector<std::uint8_t> yuyv(static_cast<std::size_t>(width) * height * 2, 90);
  for (auto _ : state) {
    Expected<DecodedImage> image = DecodePayload(yuyv, PixelFormat::kYuyv, width, height, {});
    benchmark::DoNotOptimize(image->grey.data);
  }
}

void BM_PeerYuyvCvtColorGrey(benchmark::State& state) {
  const int width = static_cast<int>(state.range(0));
  const int height = static_cast<int>(state.range(1));
  cv::Mat yuyv(height, width, CV_8UC2, cv::Scalar(90, 128));
  cv::Mat grey;
  for (auto _ : state) {
    cv::cvtColor(yuyv, grey, cv::COLOR_YUV2GRAY_YUYV);
    benchmark::DoNotOptimize(grey.data);
  }
}

// Replays a whole source in fast mode per iteration; reports frames per second.
void ReplayAll(benchmark::State& state, const std::string& uri) {
  std::int64_t frames = 0;
  for (auto _ : state) {
    Expected<std::unique_ptr<FrameSource>> source = OpenSource(uri);
    if (!source.ok()) {
      state.SkipWithError(source.status().ToString().c_str());
      return;
    }
    (void)(*source)->Start();
    while (true) {
      Expected<Frame> frame = (*source)->Next(std::chrono::milliseconds(1000));
      if (!frame.ok()) break;
      benchmark::DoNotOptimize(frame->grey.data);
      ++frames;
    }
  }
  state.counters["fps"] = benchmark::Counter(static_cast<double>(frames), benchmark::Counter::kIsRate);
}

void BM_ReplayMjpegRecording(benchmark::State& state) {
  // Heap-allocated so that the atexit cleanup runs before nothing it needs is destroyed.
  static const std::string* path = new std::string([] {
    const std::string file = (std::filesystem::temp_directory_path() /
                              ("parasight-bench-" + std::to_string(::getpid()) + ".psrec")).string();
    synthetic::SyntheticCameraOptions o;
    o.scene = synthetic::SceneKind::kRoom;
    o.noise_sigma = 1.0;
    synthetic::SyntheticCamera camera(o);
    SourceInfo info;
    info.uri = "synthetic:room (as MJPEG)";
    info.format = PixelFormat::kMjpeg;
    info.width = 640;
    info.height = 480;
    auto writer = RecordingWriter::Create(file, info);
    for (int i = 0; i < 120; ++i) {
      Frame frame;
      frame.sequence = static_cast<std::uint64_t>(i);
      frame.device_time = DeviceTime::FromSeconds(i / 30.0);
      frame.format = PixelFormat::kMjpeg;
      frame.width = 640;
      frame.height = 480;
      cv::Mat colour;
      cv::cvtColor(camera.Render(i).grey, colour, cv::COLOR_GRAY2BGR);
      frame.payload = std::make_shared<std::vector<std::uint8_t>>(EncodeJpeg(colour, 85));
      (void)(*writer)->Append(frame);
    }
    (void)(*writer)->Close();
    return file;
  }());
  static const bool cleanup_registered = [] {
    std::atexit([] { std::filesystem::remove(*path); });
    return true;
  }();
  (void)cleanup_registered;
  ReplayAll(state, "replay:" + *path);
}

void BM_ReplayHotelFolder(benchmark::State& state) {
  const char* root = std::getenv("PARASIGHT_SOURCE_DIR");
  const std::filesystem::path hotel = std::filesystem::path(root ? root : ".") / ".." / "shared" / "data" / "hotel";
  if (!std::filesystem::exists(hotel)) {
    state.SkipWithError("../shared/data/hotel is absent");
    return;
  }
  ReplayAll(state, "replay:" + hotel.string());
}

BENCHMARK(BM_MjpegToGrey)->Args({640, 480})->Args({1280, 720})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PeerImdecodeGrey)->Args({640, 480})->Args({1280, 720})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_YuyvToGrey)->Args({640, 480})->Args({1280, 720})->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_PeerYuyvCvtColorGrey)->Args({640, 480})->Args({1280, 720})->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_ReplayMjpegRecording)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_ReplayHotelFolder)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
