#include "parasight/capture/replay_source.h"

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <thread>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include "parasight/capture/mcap_recording.h"

namespace parasight::capture {
namespace {

bool IsImageFile(const std::filesystem::path& path) {
  std::string extension = path.extension().string();
  std::transform(extension.begin(), extension.end(), extension.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  static const char* kExtensions[] = {".png", ".jpg", ".jpeg", ".pgm", ".ppm",
                                      ".pnm", ".bmp", ".tif",  ".tiff"};
  return std::any_of(std::begin(kExtensions), std::end(kExtensions),
                     [&](const char* e) { return extension == e; });
}

}  // namespace

bool NaturalLess(const std::string& a, const std::string& b) {
  std::size_t i = 0;
  std::size_t j = 0;
  while (i < a.size() && j < b.size()) {
    const bool da = std::isdigit(static_cast<unsigned char>(a[i])) != 0;
    const bool db = std::isdigit(static_cast<unsigned char>(b[j])) != 0;
    if (da && db) {
      std::size_t ei = i;
      std::size_t ej = j;
      while (ei < a.size() && std::isdigit(static_cast<unsigned char>(a[ei]))) ++ei;
      while (ej < b.size() && std::isdigit(static_cast<unsigned char>(b[ej]))) ++ej;
      // Compare the digit runs as numbers without overflow: strip zeros, then length, then text.
      std::size_t zi = i;
      std::size_t zj = j;
      while (zi + 1 < ei && a[zi] == '0') ++zi;
      while (zj + 1 < ej && b[zj] == '0') ++zj;
      const std::string_view na(a.data() + zi, ei - zi);
      const std::string_view nb(b.data() + zj, ej - zj);
      if (na.size() != nb.size()) return na.size() < nb.size();
      if (na != nb) return na < nb;
      if (ei - i != ej - j) return ei - i < ej - j;  // "007" after "7"
      i = ei;
      j = ej;
    } else {
      if (a[i] != b[j]) return a[i] < b[j];
      ++i;
      ++j;
    }
  }
  return a.size() - i < b.size() - j;
}

Expected<std::vector<std::string>> ListImageFiles(const std::string& folder) {
  std::error_code error;
  std::vector<std::string> names;
  for (const auto& entry : std::filesystem::directory_iterator(folder, error)) {
    if (entry.is_regular_file() && IsImageFile(entry.path())) names.push_back(entry.path().filename().string());
  }
  if (error) return NotFound("cannot read folder " + folder + ": " + error.message());
  if (names.empty()) return NotFound(folder + " holds no image files (png, jpg, pgm, ppm, bmp, tif)");
  std::sort(names.begin(), names.end(), NaturalLess);
  for (std::string& name : names) name = (std::filesystem::path(folder) / name).string();
  return names;
}

Expected<ReplaySourceOptions> ReplaySourceOptions::FromUri(const SourceUri& uri) {
  if (Status s = uri.CheckKnownKeys({"rate", "loop", "start", "count", "fps", "colour", "strict"}); !s.ok()) return s;
  ReplaySourceOptions options;
  options.path = uri.path();
  if (options.path.empty()) return InvalidArgument("replay URI needs a path: replay:video.mp4, replay:frames/ or replay:capture.psrec");
  const std::string rate = uri.GetString("rate", "fast");
  if (rate != "fast" && rate != "realtime") return InvalidArgument("replay URI: rate must be fast or realtime, not '" + rate + "'");
  options.realtime = rate == "realtime";
  auto loop = uri.GetBool("loop", false);
  auto start = uri.GetInt("start", 0);
  auto count = uri.GetInt("count", -1);
  auto fps = uri.GetDouble("fps", 30.0);
  auto colour = uri.GetBool("colour", false);
  auto strict = uri.GetBool("strict", false);
  for (const Status* s : {&loop.status(), &start.status(), &count.status(), &fps.status(), &colour.status(), &strict.status()}) {
    if (!s->ok()) return *s;
  }
  if (*start < 0) return InvalidArgument("replay URI: start must be >= 0");
  if (*count < -1 || *count == 0) return InvalidArgument("replay URI: count must be positive");
  if (*fps <= 0) return InvalidArgument("replay URI: fps must be positive");
  options.loop = *loop;
  options.start = *start;
  options.count = *count;
  options.folder_fps = *fps;
  options.colour = *colour;
  options.strict = *strict;
  return options;
}

ReplaySource::ReplaySource(ReplaySourceOptions options, std::string uri)
    : options_(std::move(options)), uri_(std::move(uri)) {}
ReplaySource::~ReplaySource() = default;

bool ReplaySourceOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& why) {
    if (error) *error = "replay: " + why;
    return false;
  };
  if (path.empty()) return fail("no file or folder given");
  if (start < 0) return fail("start must be >= 0, not " + std::to_string(start));
  if (count < -1) return fail("count must be -1 (all) or >= 0, not " + std::to_string(count));
  if (!(folder_fps > 0)) return fail("folder_fps must be positive");
  return true;
}

Expected<std::unique_ptr<ReplaySource>> ReplaySource::Open(const ReplaySourceOptions& options,
                                                           std::string uri) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  auto source = std::unique_ptr<ReplaySource>(new ReplaySource(options, std::move(uri)));
  std::error_code error;
  const std::filesystem::path path(options.path);
  if (!std::filesystem::exists(path, error)) return NotFound(options.path + " does not exist");
  SourceInfo& info = source->info_;
  info.uri = source->uri_.empty() ? "replay:" + options.path : source->uri_;
  info.backend = "replay";
  info.live = options.realtime;
  if (std::filesystem::is_directory(path, error)) {
    Expected<std::vector<std::string>> files = ListImageFiles(options.path);
    if (!files.ok()) return files.status();
    source->kind_ = Kind::kFolder;
    source->files_ = std::move(*files);
    const cv::Mat first = cv::imread(source->files_.front(), cv::IMREAD_UNCHANGED);
    if (first.empty()) return Corrupt("cannot decode " + source->files_.front());
    info.name = "image folder " + options.path + " (" + std::to_string(source->files_.size()) + " images)";
    info.format = first.channels() == 1 ? PixelFormat::kGrey : PixelFormat::kBgr24;
    info.width = first.cols;
    info.height = first.rows;
    info.frame_rate = options.folder_fps;
  } else if (const bool mcap = LooksLikeMcap(options.path); mcap || LooksLikeRecording(options.path)) {
    if (mcap) {
      Expected<std::unique_ptr<McapRecordingReader>> reader = McapRecordingReader::Open(options.path);
      if (!reader.ok()) return reader.status();
      source->reader_ = std::move(*reader);
    } else {
      Expected<std::unique_ptr<RecordingReader>> reader = RecordingReader::Open(options.path);
      if (!reader.ok()) return reader.status();
      source->reader_ = std::move(*reader);
    }
    source->kind_ = Kind::kRecording;
    const auto& meta = source->reader_->metadata();
    auto get = [&](const char* key) {
      auto it = meta.find(key);
      return it == meta.end() ? std::string() : it->second;
    };
    info.name = "recording " + options.path + " of " + get("uri");
    const std::string format = get("format");
    for (PixelFormat f : {PixelFormat::kGrey, PixelFormat::kYuyv, PixelFormat::kNv12,
                          PixelFormat::kMjpeg, PixelFormat::kBgr24, PixelFormat::kRgb24}) {
      if (format == PixelFormatName(f)) info.format = f;
    }
    info.width = std::atoi(get("width").c_str());
    info.height = std::atoi(get("height").c_str());
    info.frame_rate = std::atof(get("frame_rate").c_str());
    if (source->reader_->frame_count() > 0) {
      // The header describes the source; the frames say what was actually stored.
      Expected<RecordedFrame> first = source->reader_->Read(0);
      if (first.ok()) {
        info.format = first->format;
        info.width = first->width;
        info.height = first->height;
      }
    }
  } else {
    source->kind_ = Kind::kVideo;
    source->video_ = std::make_unique<cv::VideoCapture>();
    if (!source->video_->open(options.path, cv::CAP_FFMPEG)) {
      return Unsupported(options.path + " is neither a folder, a parasight recording nor a video OpenCV can read");
    }
    info.name = "video " + options.path;
    info.width = static_cast<int>(source->video_->get(cv::CAP_PROP_FRAME_WIDTH));
    info.height = static_cast<int>(source->video_->get(cv::CAP_PROP_FRAME_HEIGHT));
    info.frame_rate = source->video_->get(cv::CAP_PROP_FPS);
    const double count = source->video_->get(cv::CAP_PROP_FRAME_COUNT);
    source->video_frames_ = count > 0 ? static_cast<std::int64_t>(count) : -1;
    info.format = PixelFormat::kBgr24;
    const int fourcc = static_cast<int>(source->video_->get(cv::CAP_PROP_FOURCC));
    if (fourcc == cv::VideoWriter::fourcc('M', 'J', 'P', 'G')) info.format = PixelFormat::kMjpeg;
  }
  const std::int64_t total = source->total_frames();
  if (total >= 0) {
    std::int64_t available = std::max<std::int64_t>(0, total - options.start);
    if (options.count > 0) available = std::min(available, options.count);
    if (!options.loop) info.frame_count = available;
    if (available == 0) {
      return InvalidArgument(options.path + " has " + std::to_string(total) +
                             " frames; start=" + std::to_string(options.start) + " leaves none");
    }
  }
  info.formats.push_back({info.format, info.width, info.height, {info.frame_rate}});
  return source;
}

std::int64_t ReplaySource::total_frames() const {
  switch (kind_) {
    case Kind::kRecording: return static_cast<std::int64_t>(reader_->frame_count());
    case Kind::kFolder: return static_cast<std::int64_t>(files_.size());
    case Kind::kVideo: return video_frames_;
  }
  return -1;
}

Status ReplaySource::Rewind() {
  index_ = options_.start;
  delivered_in_pass_ = 0;
  new_pass_ = true;
  if (kind_ == Kind::kVideo) {
    if (!video_->open(options_.path, cv::CAP_FFMPEG)) {
      return Status(StatusCode::kUnavailable, "cannot reopen " + options_.path);
    }
    cv::Mat skip;
    // Frame-exact: read and discard rather than trust a container's seek.
    for (std::int64_t i = 0; i < options_.start; ++i) {
      if (!video_->grab()) return InvalidArgument(options_.path + " ends before start=" + std::to_string(options_.start));
    }
  }
  return Status::Ok();
}

Status ReplaySource::Start() {
  if (started_) return Status::Ok();
  if (Status s = Rewind(); !s.ok()) return s;
  started_ = true;
  ++stats_.segments;
  return Status::Ok();
}

Status ReplaySource::Stop() {
  started_ = false;
  return Status::Ok();
}

Expected<Frame> ReplaySource::ReadAt(std::int64_t index) {
  Frame frame;
  frame.sequence = static_cast<std::uint64_t>(index);
  DecodeOptions decode;
  decode.want_colour = options_.colour;
  if (kind_ == Kind::kRecording) {
    Expected<RecordedFrame> recorded = reader_->Read(static_cast<std::size_t>(index));
    if (!recorded.ok()) return recorded.status();
    Expected<DecodedImage> image = DecodePayload(*recorded->payload, recorded->format, recorded->width,
                                                 recorded->height, decode, recorded->stride);
    if (!image.ok()) return image.status();
    frame.sequence = recorded->sequence;
    frame.device_time = recorded->device_time;
    frame.format = recorded->format;
    frame.width = recorded->width;
    frame.height = recorded->height;
    frame.grey = std::move(image->grey);
    frame.colour = std::move(image->colour);
    frame.flags.dropped_before = recorded->dropped_before;
    frame.flags.new_segment = recorded->new_segment;
    frame.payload = std::move(recorded->payload);
    frame.payload_stride = recorded->stride;
    return frame;
  }
  if (kind_ == Kind::kFolder) {
    if (index >= static_cast<std::int64_t>(files_.size())) return EndOfStream("end of folder");
    const std::string& file = files_[static_cast<std::size_t>(index)];
    cv::Mat image = cv::imread(file, cv::IMREAD_UNCHANGED);
    if (image.empty()) return Corrupt("cannot decode " + file);
    if (image.depth() == CV_16U) image.convertTo(image, CV_8U, 1.0 / 257.0);
    if (image.channels() == 4) cv::cvtColor(image, image, cv::COLOR_BGRA2BGR);
    if (image.depth() != CV_8U || (image.channels() != 1 && image.channels() != 3)) {
      return Corrupt(file + " is not an 8-bit grey or colour image");
    }
    if (image.cols != info_.width || image.rows != info_.height) {
      return Corrupt(file + " is " + std::to_string(image.cols) + "x" + std::to_string(image.rows) +
                     ", the folder's first image is " + std::to_string(info_.width) + "x" +
                     std::to_string(info_.height));
    }
    if (image.channels() == 1) {
      frame.grey = image;
      frame.format = PixelFormat::kGrey;
      if (options_.colour) cv::cvtColor(image, frame.colour, cv::COLOR_GRAY2BGR);
    } else {
      cv::cvtColor(image, frame.grey, cv::COLOR_BGR2GRAY);
      frame.format = PixelFormat::kBgr24;
      if (options_.colour) frame.colour = image;
    }
    frame.width = image.cols;
    frame.height = image.rows;
    // An image folder has no capture times: the frames are taken to come at ?fps= (default 30).
    frame.device_time = DeviceTime::FromSeconds(static_cast<double>(index) / options_.folder_fps);
    return frame;
  }
  // Video: sequential reads only.
  cv::Mat image;
  if (!video_->read(image) || image.empty()) {
    // A damaged frame inside the video (the container says more follow) is skipped and named, so
    // the frames after it keep their numbers; a run of them is a truncated file whose header
    // overstates its length, and ends it.
    constexpr int kMaxFailuresInARow = 8;
    if (video_frames_ > 0 && index + 1 < video_frames_ && ++video_failures_in_a_row_ <= kMaxFailuresInARow) {
      return Corrupt("frame " + std::to_string(index) + " of " + options_.path + " cannot be decoded");
    }
    return EndOfStream("end of video");
  }
  video_failures_in_a_row_ = 0;
  frame.device_time = DeviceTime::FromSeconds(video_->get(cv::CAP_PROP_POS_MSEC) * 1e-3);
  frame.format = info_.format;
  frame.width = image.cols;
  frame.height = image.rows;
  if (image.channels() == 1) {
    frame.grey = image;
    if (options_.colour) cv::cvtColor(image, frame.colour, cv::COLOR_GRAY2BGR);
  } else {
    cv::cvtColor(image, frame.grey, cv::COLOR_BGR2GRAY);
    if (options_.colour) frame.colour = image;
  }
  return frame;
}

Expected<Frame> ReplaySource::Next(std::chrono::milliseconds timeout) {
  if (!started_) return FailedPrecondition("Next() before Start()");
  Frame frame;
  if (pending_) {
    frame = std::move(*pending_);
    pending_.reset();
  } else {
    while (true) {
      const std::int64_t total = total_frames();
      const bool pass_done = (options_.count > 0 && delivered_in_pass_ >= options_.count) ||
                             (total >= 0 && index_ >= total);
      Expected<Frame> read = pass_done ? Expected<Frame>(EndOfStream("end of replay")) : ReadAt(index_);
      if (!read.ok() && read.status().code() == StatusCode::kEndOfStream) {
        if (!options_.loop || delivered_in_pass_ == 0) return EndOfStream(options_.path + ": end of replay");
        if (Status s = Rewind(); !s.ok()) return s;
        ++stats_.segments;
        continue;
      }
      ++index_;
      if (!read.ok()) {
        if (read.status().code() == StatusCode::kCorrupt) {
          if (options_.strict) return read.status();
          ++stats_.corrupt;
          ++stats_.dropped;
          // Skipped and counted, like a damaged camera frame; it keeps its id, so the frames
          // after it keep their numbers (frame i stays file i).
          skipped_.push_back({static_cast<std::uint64_t>(next_frame_id_++), read.status().message()});
          continue;
        }
        return read.status();
      }
      frame = std::move(*read);
      break;
    }
    if (new_pass_) {
      frame.flags.new_segment = true;
      pace_origin_ = std::chrono::steady_clock::now();
      pace_first_time_ = frame.device_time;
      new_pass_ = false;
    }
    ++delivered_in_pass_;
  }
  if (options_.realtime) {
    const double offset = kind_ == Kind::kFolder
                              ? static_cast<double>(delivered_in_pass_ - 1) / options_.folder_fps
                              : SecondsBetween(pace_first_time_, frame.device_time);
    const auto due = pace_origin_ + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                        std::chrono::duration<double>(std::max(0.0, offset)));
    if (due > std::chrono::steady_clock::now() + timeout) {
      // Not due within the caller's timeout: keep it for the next call, lose nothing.
      pending_ = std::move(frame);
      std::this_thread::sleep_for(timeout);
      return Status(StatusCode::kTimeout, "next frame not due yet");
    }
    std::this_thread::sleep_until(due);
  }
  frame.id = FrameId(static_cast<std::uint64_t>(next_frame_id_++));
  frame.flags.dropped_before += static_cast<std::uint32_t>(skipped_.size());
  frame.skipped_before = std::move(skipped_);
  skipped_.clear();
  frame.received = std::chrono::steady_clock::now();
  ++stats_.delivered;
  return frame;
}

SourceInfo ReplaySource::Info() const { return info_; }

}  // namespace parasight::capture
