#pragma once
// `replay:<path>?...`: recorded input as a FrameSource. The path may be
//   - a parasight recording (.psrec or MCAP, recognised by its magic; mcap_recording.h): frames
//     bit-identical to the capture, with their original timestamps and format;
//   - a folder of images (png, jpg, pgm, ppm, bmp, tif), in natural order (seq2 before seq10);
//     frames are numbered 0, 1, 2, ... and that index, in seconds, is their time;
//   - a video file OpenCV's videoio can read (FFmpeg: mp4, avi, mkv, ...), timed by its
//     presentation timestamps.
//
// URI parameters (defaults in brackets):
//   rate=fast|realtime [fast]  fast: as fast as the consumer reads, nothing lost (CI);
//                              realtime: paced by the recorded timestamps (folders: by fps)
//   loop=0|1 [0]     start again after the last frame (each pass is a new segment)
//   start=K [0]      skip the first K frames;  count=N [all]  deliver at most N frames per pass
//   fps=F [30]       nominal rate of image folders (pacing and Info() only)
//   colour=0|1 [0]   also fill Frame::colour

#include <chrono>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "parasight/capture/decode.h"
#include "parasight/capture/frame_source.h"
#include "parasight/capture/recording.h"
#include "parasight/capture/source_uri.h"

namespace cv {
class VideoCapture;
}

namespace parasight::capture {

struct ReplaySourceOptions {
  std::string path;
  bool realtime = false;
  bool loop = false;
  std::int64_t start = 0;
  std::int64_t count = -1;  // -1: all
  double folder_fps = 30.0;
  bool colour = false;
  bool strict = false;  // an undecodable frame ends the replay with an error instead of being skipped

  static Expected<ReplaySourceOptions> FromUri(const SourceUri& uri);

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

// Natural ordering of file names: digit runs compare as numbers.
bool NaturalLess(const std::string& a, const std::string& b);
// The image files of a folder in natural order; kNotFound when there are none.
Expected<std::vector<std::string>> ListImageFiles(const std::string& folder);

class ReplaySource final : public FrameSource {
 public:
  // Opens the file or folder (errors show here, before Start()).
  static Expected<std::unique_ptr<ReplaySource>> Open(const ReplaySourceOptions& options,
                                                      std::string uri = "");
  ~ReplaySource() override;

  Status Start() override;
  Expected<Frame> Next(std::chrono::milliseconds timeout) override;
  Status Stop() override;
  SourceInfo Info() const override;
  SourceStats Stats() const override { return stats_; }

  // Bytes after the last complete record of a recording that was cut short (0 otherwise).
  std::uint64_t truncated_bytes() const { return reader_ ? reader_->truncated_bytes() : 0; }

 private:
  enum class Kind { kRecording, kFolder, kVideo };
  ReplaySource(ReplaySourceOptions options, std::string uri);
  Expected<Frame> ReadAt(std::int64_t index);
  Status Rewind();
  std::int64_t total_frames() const;

  ReplaySourceOptions options_;
  std::string uri_;
  Kind kind_ = Kind::kFolder;
  std::unique_ptr<RecordedFrameReader> reader_;
  std::vector<std::string> files_;
  std::unique_ptr<cv::VideoCapture> video_;
  std::int64_t video_frames_ = -1;
  int video_failures_in_a_row_ = 0;  // undecodable video frames since the last good one
  SourceInfo info_;
  bool started_ = false;
  std::int64_t index_ = 0;       // next frame to read, absolute in the file
  std::int64_t delivered_in_pass_ = 0;
  bool new_pass_ = true;
  std::int64_t next_frame_id_ = 0;
  std::int64_t pass_ = 0;
  // Realtime pacing: the steady time at which the pass's first frame was delivered.
  std::chrono::steady_clock::time_point pace_origin_{};
  DeviceTime pace_first_time_;
  std::vector<SkippedFrame> skipped_;  // since the last delivered frame
  std::optional<Frame> pending_;  // read but not yet due (realtime pacing)
  SourceStats stats_;
};

}  // namespace parasight::capture
