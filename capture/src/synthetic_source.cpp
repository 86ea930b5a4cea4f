#include "parasight/capture/synthetic_source.h"

#include <cstdio>
#include <thread>

#include <opencv2/imgproc.hpp>

namespace parasight::capture {

Expected<SyntheticSourceOptions> SyntheticSourceOptions::FromUri(const SourceUri& uri) {
  if (uri.scheme() != "synthetic") return InvalidArgument("not a synthetic: URI: " + uri.text());
  if (Status s = uri.CheckKnownKeys({"frames", "seed", "noise", "width", "height", "fps", "fov", "lens", "k1",
                                     "k2", "p1", "p2", "k3", "k4", "kappa", "flicker", "blur", "shake", "roll", "supersample", "rate",
                                     "colour", "color", "blackout", "whip", "hold", "exposure"});
      !s.ok()) {
    return s;
  }
  SyntheticSourceOptions o;
  const std::string scene = uri.path().empty() ? "object" : uri.path();
  const std::optional<synthetic::SceneKind> kind = synthetic::ParseSceneKind(scene);
  if (!kind) return InvalidArgument("unknown synthetic scene '" + scene + "' (use room, object, terrain, board, marker or charuco)");
  if ((*kind == synthetic::SceneKind::kMarker || *kind == synthetic::SceneKind::kCharuco) && !synthetic::MarkerSceneAvailable()) {
    return Status(StatusCode::kUnsupported, "synthetic:" + scene + " needs OpenCV's aruco module, which this build was made without "
                                            "(Debian: libopencv-contrib-dev)");
  }
  o.camera.scene = *kind;

  // Each lookup either yields a value or an error naming the parameter.
  Status error;
  auto get_int = [&](const char* key, long long fallback) -> long long {
    Expected<long long> v = uri.GetInt(key, fallback);
    if (!v.ok() && error.ok()) error = v.status();
    return v.ok() ? *v : fallback;
  };
  auto get_double = [&](const char* key, double fallback) -> double {
    Expected<double> v = uri.GetDouble(key, fallback);
    if (!v.ok() && error.ok()) error = v.status();
    return v.ok() ? *v : fallback;
  };
  const long long frames = get_int("frames", 300);
  const long long seed = get_int("seed", 0);
  o.camera.width = static_cast<int>(get_int("width", 640));
  o.camera.height = static_cast<int>(get_int("height", 480));
  o.camera.supersample = static_cast<int>(get_int("supersample", 2));
  o.camera.frame_rate = get_double("fps", 30.0);
  o.camera.horizontal_fov_degrees = get_double("fov", 62.0);
  o.camera.noise_sigma = get_double("noise", 0.0);
  o.camera.flicker = get_double("flicker", 0.0);
  o.camera.motion_blur = get_double("blur", 0.0);
  o.camera.shake = get_double("shake", 1.0);
  o.camera.roll = get_double("roll", 1.0);
  // The lens: lens=brown|fisheye|poelman3d, or inferred from the coefficients given (k1 k2 p1 p2 k3:
  // brown; kappa: poelman3d).
  const bool polynomial_keys = uri.Has("k1") || uri.Has("k2") || uri.Has("p1") || uri.Has("p2") || uri.Has("k3") || uri.Has("k4");
  std::string lens = uri.GetString("lens", polynomial_keys ? "brown" : uri.Has("kappa") ? "poelman3d" : "none");
  if (lens == "brown") {
    o.camera.distortion = DistortionModel::kBrown;
  } else if (lens == "fisheye") {
    o.camera.distortion = DistortionModel::kFisheye;
  } else if (lens == "poelman3d") {
    o.camera.distortion = DistortionModel::kPoelman3D;
  } else if (lens != "none") {
    return InvalidArgument("lens must be none, brown, fisheye or poelman3d, not '" + lens + "'");
  }
  if (uri.Has("kappa") && polynomial_keys) {
    return InvalidArgument("give either k1/k2/p1/p2/k3/k4 (Brown or fisheye) or kappa (Poelman 3D), not both");
  }
  o.camera.k1 = get_double("k1", 0.0);
  o.camera.k2 = get_double("k2", 0.0);
  o.camera.p1 = get_double("p1", 0.0);
  o.camera.p2 = get_double("p2", 0.0);
  o.camera.k3 = get_double("k3", 0.0);
  o.camera.k4 = get_double("k4", 0.0);
  o.camera.kappa = get_double("kappa", 0.0);
  // START:FRAMES[:VALUE] stretches (synthetic_camera.h): blackout, whip (VALUE: degrees), hold,
  // exposure (VALUE: the gain reached).
  auto get_stretch = [&](const char* key, synthetic::SyntheticCameraOptions::Stretch* stretch, double* value) -> Status {
    if (!uri.Has(key)) return Status::Ok();
    const std::string text = uri.GetString(key, "");
    long long start = -1, length = -1;
    double v = value ? *value : 0.0;
    char extra = 0;
    const int got = value ? std::sscanf(text.c_str(), "%lld:%lld:%lf%c", &start, &length, &v, &extra)
                          : std::sscanf(text.c_str(), "%lld:%lld%c", &start, &length, &extra);
    const int wanted_min = 2, wanted_max = value ? 3 : 2;
    if (got < wanted_min || got > wanted_max || start < 0 || length < 1) {
      return InvalidArgument(std::string(key) + "=" + text + ": use " + key + "=START:FRAMES" + (value ? "[:VALUE]" : "") +
                             " with START >= 0 and FRAMES >= 1");
    }
    stretch->start = start;
    stretch->frames = length;
    if (value) *value = v;
    return Status::Ok();
  };
  if (Status s = get_stretch("blackout", &o.camera.blackout, nullptr); !s.ok()) return s;
  if (Status s = get_stretch("whip", &o.camera.whip, &o.camera.whip_degrees); !s.ok()) return s;
  if (Status s = get_stretch("hold", &o.camera.hold, nullptr); !s.ok()) return s;
  if (Status s = get_stretch("exposure", &o.camera.exposure_ramp, &o.camera.exposure_gain); !s.ok()) return s;
  const std::string rate = uri.GetString("rate", "fast");
  if (rate != "fast" && rate != "realtime") {
    return InvalidArgument("rate must be fast or realtime, not '" + rate + "'");
  }
  o.realtime = rate == "realtime";
  Expected<bool> colour = uri.GetBool(uri.Has("color") ? "color" : "colour", false);
  if (!colour.ok()) return colour.status();
  o.colour = *colour;
  if (!error.ok()) return error;
  if (frames < 0) return InvalidArgument("frames must be >= 0 (0 = endless)");
  if (seed < 0) return InvalidArgument("seed must be >= 0");
  o.frames = frames;
  o.camera.seed = static_cast<std::uint64_t>(seed);
  std::string why;
  if (!o.camera.IsValid(&why)) return InvalidArgument("synthetic camera: " + why);
  return o;
}

SyntheticSource::SyntheticSource(const SyntheticSourceOptions& options, std::string uri)
    : options_(options), uri_(std::move(uri)), camera_(options.camera) {}

bool SyntheticSourceOptions::IsValid(std::string* error) const {
  if (frames < 0) {
    if (error) *error = "synthetic: frames must be >= 0 (0: endless), not " + std::to_string(frames);
    return false;
  }
  std::string why;
  if (!camera.IsValid(&why)) {
    if (error) *error = "synthetic: " + why;
    return false;
  }
  return true;
}

Status SyntheticSource::Start() {
  if (std::string why; !options_.IsValid(&why)) return InvalidArgument(why);
  started_ = true;
  next_index_ = 0;
  start_time_ = SteadyClock::now();
  return Status::Ok();
}

Status SyntheticSource::Stop() {
  started_ = false;
  return Status::Ok();
}

Expected<Frame> SyntheticSource::Next(std::chrono::milliseconds timeout) {
  if (!started_) return FailedPrecondition("Next() called before Start()");
  if (options_.frames > 0 && next_index_ >= options_.frames) {
    return EndOfStream("synthetic sequence ended after " + std::to_string(options_.frames) + " frames");
  }
  if (options_.realtime) {
    const auto due = start_time_ + std::chrono::duration_cast<SteadyClock::duration>(
                                       std::chrono::duration<double>(camera_.TimeOf(next_index_)));
    const auto now = SteadyClock::now();
    if (due > now + timeout) {
      std::this_thread::sleep_for(timeout);
      return Status(StatusCode::kTimeout, "no synthetic frame due yet");
    }
    std::this_thread::sleep_until(due);
  }
  const std::int64_t index = next_index_++;
  synthetic::SyntheticCamera::Rendered rendered = camera_.Render(index);
  Frame frame;
  frame.id = FrameId(static_cast<FrameId::Value>(index));
  frame.sequence = static_cast<std::uint64_t>(index);
  frame.device_time = DeviceTime::FromSeconds(camera_.TimeOf(index));
  frame.received = SteadyClock::now();
  frame.format = PixelFormat::kGrey;
  frame.width = rendered.grey.cols;
  frame.height = rendered.grey.rows;
  frame.grey = std::move(rendered.grey);
  if (options_.colour) cv::cvtColor(frame.grey, frame.colour, cv::COLOR_GRAY2BGR);
  frame.flags.new_segment = index == 0;
  frame.ground_truth = std::move(rendered.ground_truth);
  return frame;
}

SourceInfo SyntheticSource::Info() const {
  SourceInfo info;
  info.uri = uri_;
  info.backend = "synthetic";
  info.name = std::string("synthetic ") + synthetic::SceneKindName(options_.camera.scene) + " (seed " +
              std::to_string(options_.camera.seed) + ")";
  info.format = PixelFormat::kGrey;
  info.width = options_.camera.width;
  info.height = options_.camera.height;
  info.frame_rate = options_.camera.frame_rate;
  if (options_.frames > 0) info.frame_count = options_.frames;
  info.live = options_.realtime;
  info.formats.push_back({PixelFormat::kGrey, info.width, info.height, {info.frame_rate}});
  return info;
}

}  // namespace parasight::capture
