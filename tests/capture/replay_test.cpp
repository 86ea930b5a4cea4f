// Replay of image folders, videos and parasight recordings; recording and its crash safety.

#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <iterator>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include "parasight/capture/mcap.h"
#include "parasight/capture/mcap_recording.h"
#include "parasight/capture/open_source.h"
#include "parasight/capture/preview.h"
#include "parasight/capture/recorded_frame.pb.h"
#include <google/protobuf/descriptor.pb.h>
#include "parasight/capture/recording.h"
#include "parasight/capture/replay_source.h"
#include "parasight/capture/v4l2/v4l2_source.h"
#include "support/fake_v4l2.h"
#include "support/test_data.h"

namespace parasight::capture {
namespace {

namespace fs = std::filesystem;
using std::chrono::milliseconds;

class TempDir {
 public:
  TempDir() {
    path_ = fs::temp_directory_path() / ("parasight-replay-" + std::to_string(::getpid()) + "-" +
                                         std::to_string(counter_++));
    fs::create_directories(path_);
  }
  ~TempDir() { fs::remove_all(path_); }
  std::string operator/(const std::string& name) const { return (path_ / name).string(); }

 private:
  static inline int counter_ = 0;
  fs::path path_;
};

std::vector<Frame> ReadAll(FrameSource& source) {
  std::vector<Frame> frames;
  EXPECT_TRUE(source.Start().ok());
  while (true) {
    Expected<Frame> frame = source.Next(milliseconds(1000));
    if (!frame.ok()) {
      EXPECT_EQ(frame.status().code(), StatusCode::kEndOfStream) << frame.status().ToString();
      break;
    }
    frames.push_back(std::move(*frame));
  }
  return frames;
}

std::unique_ptr<FrameSource> Open(const std::string& uri) {
  Expected<std::unique_ptr<FrameSource>> source = OpenSource(uri);
  EXPECT_TRUE(source.ok()) << uri << ": " << source.status().ToString();
  return source.ok() ? std::move(*source) : nullptr;
}

TEST(NaturalLess, OrdersNumbersByValue) {
  std::vector<std::string> names = {"hotel.seq10.png", "hotel.seq2.png", "hotel.seq1.png",
                                    "hotel.seq0.png", "a.png", "hotel.seq02.png"};
  std::sort(names.begin(), names.end(), NaturalLess);
  EXPECT_EQ(names, (std::vector<std::string>{"a.png", "hotel.seq0.png", "hotel.seq1.png", "hotel.seq2.png",
                                             "hotel.seq02.png", "hotel.seq10.png"}));
}

TEST(ReplaySource, TheHotelFolderYieldsItsFiftyOneFramesInOrder) {
  const std::string hotel = parasight::testing::SharedDataPath("hotel");
  if (hotel.empty()) GTEST_SKIP() << "../shared/data/hotel is absent";
  std::unique_ptr<FrameSource> source = Open("replay:" + hotel);
  ASSERT_TRUE(source);
  EXPECT_EQ(source->Info().frame_count, 51);
  std::vector<Frame> frames = ReadAll(*source);
  ASSERT_EQ(frames.size(), 51u);
  for (std::size_t i = 0; i < frames.size(); ++i) {
    EXPECT_EQ(frames[i].id.value(), i);
    EXPECT_NEAR(frames[i].device_time.nanoseconds(), static_cast<double>(i) * 1e9 / 30.0, 1.0);  // ?fps= default
    EXPECT_EQ(frames[i].grey.size(), cv::Size(512, 480));
    // Frame i is hotel.seq<i>.png, not the lexical order's seq10 after seq1.
    const cv::Mat expected = cv::imread(hotel + "/hotel.seq" + std::to_string(i) + ".png", cv::IMREAD_GRAYSCALE);
    EXPECT_EQ(cv::norm(frames[i].grey, expected, cv::NORM_INF), 0.0) << i;
  }
  EXPECT_TRUE(frames[0].flags.new_segment);
}

TEST(ReplaySource, StartCountAndLoopSelectFrames) {
  TempDir dir;
  for (int i = 0; i < 5; ++i) cv::imwrite(dir / ("f" + std::to_string(i) + ".png"), cv::Mat(8, 8, CV_8UC1, cv::Scalar(i * 10)));
  std::unique_ptr<FrameSource> source = Open("replay:" + dir / "" + "?start=1&count=3");
  ASSERT_TRUE(source);
  std::vector<Frame> frames = ReadAll(*source);
  ASSERT_EQ(frames.size(), 3u);
  EXPECT_EQ(frames[0].grey.at<std::uint8_t>(0, 0), 10);
  EXPECT_EQ(frames[2].grey.at<std::uint8_t>(0, 0), 30);

  std::unique_ptr<FrameSource> looped = Open("replay:" + dir / "" + "?loop=1&count=2");
  ASSERT_TRUE(looped);
  ASSERT_TRUE(looped->Start().ok());
  std::vector<int> values;
  std::vector<bool> segments;
  for (int i = 0; i < 5; ++i) {
    Expected<Frame> frame = looped->Next(milliseconds(100));
    ASSERT_TRUE(frame.ok());
    values.push_back(frame->grey.at<std::uint8_t>(0, 0));
    segments.push_back(frame->flags.new_segment);
  }
  EXPECT_EQ(values, (std::vector<int>{0, 10, 0, 10, 0}));
  EXPECT_EQ(segments, (std::vector<bool>{true, false, true, false, true}));
}

TEST(ReplaySource, AnUnreadableImageIsSkippedCountedAndNamedAndTheLaterFramesKeepTheirNumbers) {
  TempDir dir;
  for (int i = 0; i < 5; ++i) cv::imwrite(dir / (std::to_string(i) + ".png"), cv::Mat(8, 8, CV_8UC1, cv::Scalar(i * 10)));
  {
    // 2.png cut in half, as a copy interrupted mid-file leaves it.
    std::ifstream in(dir / "2.png", std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    std::ofstream(dir / "2.png", std::ios::binary | std::ios::trunc) << bytes.substr(0, bytes.size() / 2);
  }
  std::unique_ptr<FrameSource> source = Open("replay:" + dir / "");
  ASSERT_TRUE(source);
  std::vector<Frame> frames = ReadAll(*source);
  ASSERT_EQ(frames.size(), 4u);
  const std::vector<std::uint64_t> ids = {frames[0].id.value(), frames[1].id.value(), frames[2].id.value(), frames[3].id.value()};
  EXPECT_EQ(ids, (std::vector<std::uint64_t>{0, 1, 3, 4}));  // frame i is still i.png
  EXPECT_EQ(frames[2].grey.at<std::uint8_t>(0, 0), 30);
  ASSERT_EQ(frames[2].skipped_before.size(), 1u);
  EXPECT_EQ(frames[2].skipped_before[0].id, 2u);
  EXPECT_NE(frames[2].skipped_before[0].why.find("2.png"), std::string::npos) << frames[2].skipped_before[0].why;
  EXPECT_EQ(frames[2].flags.dropped_before, 1u);
  EXPECT_TRUE(frames[3].skipped_before.empty());
  EXPECT_EQ(source->Stats().corrupt, 1u);

  // ?strict=true: the replay stops there with the error instead.
  std::unique_ptr<FrameSource> strict = Open("replay:" + dir / "" + "?strict=true");
  ASSERT_TRUE(strict);
  ASSERT_TRUE(strict->Start().ok());
  ASSERT_TRUE(strict->Next(milliseconds(1000)).ok());
  ASSERT_TRUE(strict->Next(milliseconds(1000)).ok());
  Expected<Frame> third = strict->Next(milliseconds(1000));
  ASSERT_FALSE(third.ok());
  EXPECT_EQ(third.status().code(), StatusCode::kCorrupt);
  EXPECT_NE(third.status().message().find("2.png"), std::string::npos);
}

TEST(ReplaySource, RealtimePacesAFolderAtItsFrameRate) {
  TempDir dir;
  for (int i = 0; i < 6; ++i) cv::imwrite(dir / (std::to_string(i) + ".png"), cv::Mat(8, 8, CV_8UC1));
  std::unique_ptr<FrameSource> source = Open("replay:" + dir / "" + "?rate=realtime&fps=50");
  ASSERT_TRUE(source);
  const auto start = std::chrono::steady_clock::now();
  EXPECT_EQ(ReadAll(*source).size(), 6u);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_GE(seconds, 0.095);  // five intervals of 20 ms
  EXPECT_LT(seconds, 2.0);
}

// A 12-frame 64x48 grey Motion-JPEG clip at 25 fps whose frame i is uniformly i * 20.
bool WriteGreyRampClip(const std::string& path) {
  cv::VideoWriter writer(path, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 25, cv::Size(64, 48), false);
  if (!writer.isOpened()) return false;
  for (int i = 0; i < 12; ++i) writer.write(cv::Mat(48, 64, CV_8UC1, cv::Scalar(i * 20)));
  writer.release();
  return true;
}

TEST(ReplaySource, AVideoFileReplaysEveryFrame) {
  TempDir dir;
  const std::string path = dir / "clip.avi";
  ASSERT_TRUE(WriteGreyRampClip(path));
  std::unique_ptr<FrameSource> source = Open("replay:" + path);
  ASSERT_TRUE(source);
  std::vector<Frame> frames = ReadAll(*source);
  ASSERT_EQ(frames.size(), 12u);
  EXPECT_NEAR(frames[5].grey.at<std::uint8_t>(10, 10), 100, 3);
  EXPECT_NEAR(SecondsBetween(frames[0].device_time, frames[11].device_time), 11 / 25.0, 1e-3);
}

TEST(ReplaySource, ADamagedVideoFrameIsSkippedAndNamedAndTheLaterFramesKeepTheirNumbers) {
  TempDir dir;
  const std::string path = dir / "clip.avi";
  ASSERT_TRUE(WriteGreyRampClip(path));
  {
    // Frame 5's JPEG is zeroed (a damaged sector): its chunk is there, its image is not.
    std::fstream file(path, std::ios::in | std::ios::out | std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(file)), std::istreambuf_iterator<char>());
    std::size_t at = 0;
    for (int soi = 0; soi <= 5; ++soi) at = bytes.find("\xff\xd8\xff", soi == 0 ? 0 : at + 3);
    ASSERT_NE(at, std::string::npos);
    const std::size_t next = bytes.find("\xff\xd8\xff", at + 3);
    ASSERT_NE(next, std::string::npos);
    file.seekp(static_cast<std::streamoff>(at));
    file.write(std::string(next - at - 8, '\0').data(), static_cast<std::streamsize>(next - at - 8));
  }
  std::unique_ptr<FrameSource> source = Open("replay:" + path);
  ASSERT_TRUE(source);
  std::vector<Frame> frames = ReadAll(*source);
  ASSERT_EQ(frames.size(), 11u);
  EXPECT_EQ(frames[5].id.value(), 6u);  // the frame after the damaged one keeps its number
  EXPECT_NEAR(frames[5].grey.at<std::uint8_t>(10, 10), 120, 3);
  ASSERT_EQ(frames[5].skipped_before.size(), 1u);
  EXPECT_EQ(frames[5].skipped_before[0].id, 5u);
  EXPECT_NE(frames[5].skipped_before[0].why.find("frame 5"), std::string::npos) << frames[5].skipped_before[0].why;
  EXPECT_EQ(frames.back().id.value(), 11u);
  EXPECT_EQ(source->Stats().corrupt, 1u);
}

// The recording at `path` replays as `original`: every frame, its timestamp, sequence and pixels.
void ExpectReplaysAs(const std::string& path, const std::vector<Frame>& original, int width) {
  std::unique_ptr<FrameSource> replay = Open("replay:" + path);
  ASSERT_TRUE(replay);
  EXPECT_EQ(replay->Info().frame_count, static_cast<std::int64_t>(original.size()));
  EXPECT_EQ(replay->Info().width, width);
  std::vector<Frame> replayed = ReadAll(*replay);
  ASSERT_EQ(replayed.size(), original.size());
  for (std::size_t i = 0; i < original.size(); ++i) {
    EXPECT_EQ(replayed[i].device_time.nanoseconds(), original[i].device_time.nanoseconds());
    EXPECT_EQ(replayed[i].sequence, original[i].sequence);
    EXPECT_EQ(cv::norm(replayed[i].grey, original[i].grey, cv::NORM_INF), 0.0) << i;
  }
}

TEST(Recording, ASyntheticRecordingReplaysBitIdenticalWithItsTimestamps) {
  TempDir dir;
  const std::string path = dir / "synthetic.psrec";
  std::unique_ptr<FrameSource> camera = Open("synthetic:object?frames=8&width=160&height=120&noise=2");
  ASSERT_TRUE(camera);
  std::vector<Frame> original = ReadAll(*camera);
  {
    Expected<std::unique_ptr<RecordingWriter>> writer = RecordingWriter::Create(path, camera->Info());
    ASSERT_TRUE(writer.ok());
    for (const Frame& f : original) ASSERT_TRUE((*writer)->Append(f).ok());
    ASSERT_TRUE((*writer)->Close().ok());
  }
  ExpectReplaysAs(path, original, 160);
}

TEST(Recording, MjpegFromACameraIsKeptAsCapturedByteForByte) {
  TempDir dir;
  const std::string path = dir / "camera.psrec";
  auto fake = std::make_shared<parasight::testing::FakeV4l2>(parasight::testing::FakeCameraConfig::TypicalWebcam());
  v4l2::V4l2SourceOptions options;
  options.path = "/dev/video0";
  options.format = PixelFormat::kMjpeg;
  v4l2::V4l2Source camera(options, fake, nullptr);
  ASSERT_TRUE(camera.Start().ok());
  std::vector<Frame> original;
  Expected<std::unique_ptr<RecordingWriter>> writer = RecordingWriter::Create(path, camera.Info());
  ASSERT_TRUE(writer.ok());
  for (int i = 0; i < 5; ++i) {
    Expected<Frame> frame = camera.Next(milliseconds(100));
    ASSERT_TRUE(frame.ok());
    ASSERT_TRUE((*writer)->Append(*frame).ok());
    original.push_back(std::move(*frame));
  }
  ASSERT_TRUE((*writer)->Close().ok());
  std::unique_ptr<FrameSource> replay = Open("replay:" + path);
  ASSERT_TRUE(replay);
  EXPECT_EQ(replay->Info().format, PixelFormat::kMjpeg);
  std::vector<Frame> replayed = ReadAll(*replay);
  ASSERT_EQ(replayed.size(), 5u);
  for (std::size_t i = 0; i < 5; ++i) {
    ASSERT_TRUE(replayed[i].payload);
    EXPECT_EQ(*replayed[i].payload, *original[i].payload);
    EXPECT_EQ(replayed[i].format, PixelFormat::kMjpeg);
    EXPECT_EQ(cv::norm(replayed[i].grey, original[i].grey, cv::NORM_INF), 0.0);
    EXPECT_EQ(replayed[i].device_time.nanoseconds(), original[i].device_time.nanoseconds());
  }
  // Recording the replay again gives the same file, frame for frame.
  const std::string again = dir / "again.psrec";
  Expected<std::unique_ptr<RecordingWriter>> second = RecordingWriter::Create(again, replay->Info());
  ASSERT_TRUE(second.ok());
  for (const Frame& f : replayed) ASSERT_TRUE((*second)->Append(f).ok());
  ASSERT_TRUE((*second)->Close().ok());
  Expected<std::unique_ptr<RecordingReader>> a = RecordingReader::Open(path);
  Expected<std::unique_ptr<RecordingReader>> b = RecordingReader::Open(again);
  ASSERT_TRUE(a.ok() && b.ok());
  for (std::size_t i = 0; i < 5; ++i) EXPECT_EQ(*(*a)->Read(i)->payload, *(*b)->Read(i)->payload);
}

TEST(Recording, ACutShortRecordingReplaysUpToItsLastWholeFrame) {
  TempDir dir;
  const std::string path = dir / "full.psrec";
  std::unique_ptr<FrameSource> camera = Open("synthetic:room?frames=6&width=64&height=48");
  ASSERT_TRUE(camera);
  std::vector<Frame> original = ReadAll(*camera);
  std::vector<std::uintmax_t> ends;  // file size after each frame
  {
    Expected<std::unique_ptr<RecordingWriter>> writer = RecordingWriter::Create(path, camera->Info());
    ASSERT_TRUE(writer.ok());
    ends.push_back((*writer)->bytes_written());
    for (const Frame& f : original) {
      ASSERT_TRUE((*writer)->Append(f).ok());
      ends.push_back((*writer)->bytes_written());
    }
  }
  std::vector<char> bytes(fs::file_size(path));
  std::ifstream(path, std::ios::binary).read(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  // Cut at every interesting place: inside a record header, inside a payload, exactly at a boundary.
  for (std::size_t frame = 0; frame < 6; ++frame) {
    for (std::uintmax_t cut : {ends[frame], ends[frame] + 10, ends[frame] + 60, ends[frame + 1] - 1}) {
      const std::string cut_path = dir / "cut.psrec";
      std::ofstream(cut_path, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(cut));
      Expected<std::unique_ptr<ReplaySource>> replay = ReplaySource::Open({.path = cut_path});
      ASSERT_TRUE(replay.ok() || frame == 0) << replay.status().ToString();
      if (!replay.ok()) {
        EXPECT_EQ(replay.status().code(), StatusCode::kInvalidArgument);  // no frames at all
        continue;
      }
      std::vector<Frame> replayed = ReadAll(**replay);
      ASSERT_EQ(replayed.size(), frame) << "cut at " << cut;
      EXPECT_EQ((*replay)->truncated_bytes(), cut - ends[frame]);
      for (std::size_t i = 0; i < replayed.size(); ++i) {
        EXPECT_EQ(cv::norm(replayed[i].grey, original[i].grey, cv::NORM_INF), 0.0);
      }
    }
  }
}

TEST(Mcap, MessagesWrittenAreReadBackByTopicWithTheirTimesAndTheSchemasAsFileDescriptorSets) {
  TempDir dir;
  const std::string path = dir / "two.mcap";
  {
    Expected<std::unique_ptr<McapWriter>> writer = McapWriter::Create(path);
    ASSERT_TRUE(writer.ok());
    const std::uint16_t a = (*writer)->AddProtobufChannel("/a", v1::RecordedFrame::descriptor(), {{"k", "v"}});
    const std::uint16_t b = (*writer)->AddProtobufChannel("/b", v1::RecordedFrame::descriptor());
    ASSERT_TRUE((*writer)->WriteMetadata("about", {{"who", "test"}}).ok());
    for (int i = 0; i < 5; ++i) ASSERT_TRUE((*writer)->WriteMessage(i % 2 ? b : a, 1000 + i, "msg" + std::to_string(i)).ok());
    ASSERT_TRUE((*writer)->Close().ok());
  }
  ASSERT_TRUE(LooksLikeMcap(path));
  Expected<std::unique_ptr<McapReader>> reader = McapReader::Open(path);
  ASSERT_TRUE(reader.ok()) << reader.status().ToString();
  EXPECT_EQ((*reader)->truncated_bytes(), 0u);
  EXPECT_EQ((*reader)->MessageCount("/a"), 3u);
  EXPECT_EQ((*reader)->MessageCount("/b"), 2u);
  Expected<McapMessage> third = (*reader)->ReadMessage("/a", 2);
  ASSERT_TRUE(third.ok());
  EXPECT_EQ(third->data, "msg4");
  EXPECT_EQ(third->log_time_ns, 1004u);
  EXPECT_EQ(third->sequence, 2u);
  EXPECT_EQ((*reader)->metadata().at("about").at("who"), "test");
  ASSERT_EQ((*reader)->schemas().size(), 1u);  // one schema shared by both channels
  const McapSchema& schema = (*reader)->schemas().begin()->second;
  EXPECT_EQ(schema.name, "parasight.capture.v1.RecordedFrame");
  EXPECT_EQ(schema.encoding, "protobuf");
  google::protobuf::FileDescriptorSet set;
  ASSERT_TRUE(set.ParseFromString(schema.data));
  EXPECT_EQ(set.file(set.file_size() - 1).name(), "parasight/capture/recorded_frame.proto");
  EXPECT_EQ((*reader)->channels().at(0).metadata.at("k"), "v");
}

TEST(Mcap, ARecordingReplaysBitIdenticalAndACutShortOneUpToItsLastWholeFrame) {
  TempDir dir;
  const std::string path = dir / "room.mcap";
  // Frames large against the summary, so that a cut at 90 % falls inside the last frame.
  std::unique_ptr<FrameSource> camera = Open("synthetic:room?frames=6&width=320&height=240&noise=2");
  ASSERT_TRUE(camera);
  std::vector<Frame> original = ReadAll(*camera);
  {
    Expected<std::unique_ptr<McapRecordingWriter>> writer = McapRecordingWriter::Create(path, camera->Info());
    ASSERT_TRUE(writer.ok());
    for (const Frame& f : original) ASSERT_TRUE((*writer)->Append(f).ok());
    ASSERT_TRUE((*writer)->Close().ok());
  }
  ExpectReplaysAs(path, original, 320);
  // Cut anywhere inside the last frame's messages (the frame and its image, then the summary).
  const std::uintmax_t size = fs::file_size(path);
  std::vector<char> bytes(size);
  std::ifstream(path, std::ios::binary).read(bytes.data(), static_cast<std::streamsize>(size));
  const std::string cut_path = dir / "cut.mcap";
  std::ofstream(cut_path, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(size * 9 / 10));
  Expected<std::unique_ptr<ReplaySource>> cut = ReplaySource::Open({.path = cut_path});
  ASSERT_TRUE(cut.ok()) << cut.status().ToString();
  const std::vector<Frame> kept = ReadAll(**cut);
  EXPECT_GE(kept.size(), 4u);
  EXPECT_LT(kept.size(), 6u);
  EXPECT_GT((*cut)->truncated_bytes(), 0u);
  for (std::size_t i = 0; i < kept.size(); ++i) EXPECT_EQ(cv::norm(kept[i].grey, original[i].grey, cv::NORM_INF), 0.0);
}

TEST(Mcap, AnMcapFileWithoutParasightFramesOrWithCompressedChunksIsRefusedWithTheReason) {
  TempDir dir;
  const std::string foreign = dir / "foreign.mcap";
  {
    Expected<std::unique_ptr<McapWriter>> writer = McapWriter::Create(foreign);
    ASSERT_TRUE(writer.ok());
    const std::uint16_t c = (*writer)->AddProtobufChannel("/other", v1::RecordedFrame::descriptor());
    ASSERT_TRUE((*writer)->WriteMessage(c, 1, "x").ok());
    ASSERT_TRUE((*writer)->Close().ok());
  }
  Expected<std::unique_ptr<ReplaySource>> replay = ReplaySource::Open({.path = foreign});
  ASSERT_FALSE(replay.ok());
  EXPECT_NE(replay.status().message().find("without parasight frames"), std::string::npos) << replay.status().message();
  // A chunk compressed with zstd: opcode 0x06, then the chunk's fields.
  std::string chunk;
  auto put64 = [&](std::uint64_t v) { for (int i = 0; i < 8; ++i) chunk.push_back(static_cast<char>(v >> (8 * i))); };
  auto put32 = [&](std::uint32_t v) { for (int i = 0; i < 4; ++i) chunk.push_back(static_cast<char>(v >> (8 * i))); };
  put64(0), put64(0), put64(10), put32(0), put32(4);
  chunk += "zstd";
  put64(3);
  chunk += "abc";
  std::string file(kMcapMagic, 8);
  file.push_back('\x06');
  for (int i = 0; i < 8; ++i) file.push_back(static_cast<char>(chunk.size() >> (8 * i)));
  file += chunk;
  const std::string zstd = dir / "zstd.mcap";
  std::ofstream(zstd, std::ios::binary) << file;
  Expected<std::unique_ptr<McapReader>> reader = McapReader::Open(zstd);
  ASSERT_FALSE(reader.ok());
  EXPECT_EQ(reader.status().code(), StatusCode::kUnsupported);
  EXPECT_NE(reader.status().message().find("mcap convert"), std::string::npos) << reader.status().message();
}

TEST(Recording, AFlippedPayloadByteLosesOnlyTheDamagedFrame) {
  TempDir dir;
  const std::string path = dir / "damaged.psrec";
  std::unique_ptr<FrameSource> camera = Open("synthetic:room?frames=4&width=64&height=48");
  ASSERT_TRUE(camera);
  std::vector<Frame> original = ReadAll(*camera);
  std::uintmax_t third_frame_start = 0;
  {
    Expected<std::unique_ptr<RecordingWriter>> writer = RecordingWriter::Create(path, camera->Info());
    ASSERT_TRUE(writer.ok());
    for (std::size_t i = 0; i < original.size(); ++i) {
      if (i == 2) third_frame_start = (*writer)->bytes_written();
      ASSERT_TRUE((*writer)->Append(original[i]).ok());
    }
  }
  {
    std::fstream file(path, std::ios::in | std::ios::out | std::ios::binary);
    file.seekp(static_cast<std::streamoff>(third_frame_start + kFrameRecordHeaderBytes + 100));
    file.put('\x5a');
  }
  Expected<std::unique_ptr<RecordingReader>> reader = RecordingReader::Open(path);
  ASSERT_TRUE(reader.ok());
  EXPECT_EQ((*reader)->frame_count(), 3u);
  EXPECT_EQ((*reader)->damaged_frames(), 1u);
  EXPECT_EQ((*reader)->truncated_bytes(), 0u);
  Expected<RecordedFrame> after = (*reader)->Read(2);
  ASSERT_TRUE(after.ok());
  EXPECT_EQ(after->sequence, original[3].sequence);
}

TEST(ReplaySource, BadPathsAndParametersAreClearErrors) {
  EXPECT_EQ(OpenSource("replay:/nonexistent/clip.mp4").status().code(), StatusCode::kNotFound);
  TempDir dir;
  EXPECT_EQ(OpenSource("replay:" + dir / "").status().code(), StatusCode::kNotFound);  // empty folder
  std::ofstream(dir / "notes.txt") << "hello";
  EXPECT_FALSE(OpenSource("replay:" + dir / "notes.txt").ok());
  std::ofstream(dir / "bad.psrec", std::ios::binary).write(kRecordingMagic, 8);
  EXPECT_EQ(OpenSource("replay:" + dir / "bad.psrec").status().code(), StatusCode::kCorrupt);
  EXPECT_EQ(OpenSource("replay:x?rate=slow").status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(OpenSource("replay:x?speed=2").status().code(), StatusCode::kInvalidArgument);
}

TEST(Replay, SettingsOutOfRangeAreRefusedAtOpenWithTheirName) {
  ReplaySourceOptions options;
  options.path = "/nonexistent";
  options.folder_fps = 0;
  std::string why;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("folder_fps"), std::string::npos) << why;
  const auto opened = ReplaySource::Open(options);
  ASSERT_FALSE(opened.ok());
  EXPECT_EQ(opened.status().code(), StatusCode::kInvalidArgument);  // before the path is looked for
  options.folder_fps = 30;
  options.count = -2;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("count"), std::string::npos) << why;
  PreviewOptions preview;
  EXPECT_TRUE(preview.IsValid(&why)) << why;
  preview.quality = 0;
  const Expected<EncodedPreview> encoded = EncodePreview(cv::Mat(48, 64, CV_8U, cv::Scalar(9)), preview);
  ASSERT_FALSE(encoded.ok());
  EXPECT_NE(encoded.status().message().find("quality"), std::string::npos) << encoded.status().message();
}

}  // namespace
}  // namespace parasight::capture
