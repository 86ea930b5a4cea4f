// parasight calibrate SOURCE --board chessboard:COLSxROWS:SQUARE_MM --out calib.yaml: a camera
// calibration from a chessboard (or a ChArUco board) waved in front of the camera.

#include <csignal>
#include <cstdio>
#include <optional>
#include <string>

#include "commands.h"
#include "parasight/capture/open_source.h"
#include "parasight/io/atomic_file.h"
#include "parasight/io/formats.h"
#include "parasight/tracking/board_calibration.h"
#include "progress.h"

namespace parasight::cli {
namespace {

volatile std::sig_atomic_t g_calibrate_stop = 0;
void OnCalibrateSignal(int) { g_calibrate_stop = 1; }

// The calibration YAML with what OpenCV's calibration sample also writes (the RMS, the views) and
// one standard deviation per parameter, which ParseOpenCvCalibration and cv::FileStorage ignore.
std::string CalibrationYaml(const tracking::CalibrationResult& result, const tracking::BoardCalibratorOptions& options) {
  std::string yaml = io::FormatOpenCvCalibration(result.intrinsics);
  while (!yaml.empty() && yaml.back() == '\n') yaml.pop_back();
  char line[200];
  std::snprintf(line, sizeof line, "\navg_reprojection_error: %.6f\nnr_of_frames: %d\nboard: \"%s\"\n", result.rms_px,
                result.views_used, options.board.ToString().c_str());
  yaml += line;
  if (!result.standard_deviations.empty()) {
    yaml += "# one standard deviation of each parameter above, in the order of parameter_names\nparameter_names: [";
    for (std::size_t i = 0; i < result.parameter_names.size(); ++i) {
      yaml += (i ? ", " : " ") + result.parameter_names[i];
    }
    yaml += " ]\nstandard_deviations: [";
    for (std::size_t i = 0; i < result.standard_deviations.size(); ++i) {
      std::snprintf(line, sizeof line, "%s%.6g", i ? ", " : " ", result.standard_deviations[i]);
      yaml += line;
    }
    yaml += " ]\n";
  }
  return yaml;
}

}  // namespace

Runner RegisterCalibrate(CLI::App& app) {
  struct Args {
    std::string uri;
    std::string board = "chessboard:9x6:25";
    std::string model = "brown";
    std::string out;
    std::int64_t count = 0;
    tracking::BoardCalibratorOptions options;
  };
  auto args = std::make_shared<Args>();
  CLI::App* sub = app.add_subcommand(
      "calibrate",
      "Calibrate a camera from a printed chessboard or ChArUco board shown to it: the board's inner corners\n"
      "are found in every frame (a ChArUco board's visible ones, when it is partly out of view), a frame is kept as a view when its board is somewhere (position, size, tilt)\n"
      "no kept view covers, and OpenCV's calibration solves the camera over the kept views, dropping\n"
      "views that disagree with the rest. Move the board over the whole image, near and far, tilted\n"
      "up to ~45 degrees each way; the progress line shows views kept and the image coverage.\n"
      "Writes the OpenCV calibration YAML that --calib and parasightd (--calib, or calibration: in its configuration) read,\n"
      "with the RMS reprojection error and each parameter's standard deviation, and prints them.\n"
      "Stops at the end of a finite source, at --count frames, when --max-views are kept, or on\n"
      "Ctrl-C / SIGTERM (then it calibrates from the views kept so far).\n"
      "synthetic:board and synthetic:charuco render a board with a known camera (parasight synth board writes its truth).");
  sub->add_option("source", args->uri, "source URI, e.g. v4l2:/dev/video0, replay:DIR or synthetic:board")->required();
  sub->add_option("--board", args->board,
                  "the board: chessboard:COLSxROWS:SQUARE_MM, counting inner corners (OpenCV's pattern size; "
                  "synthetic:board shows chessboard:9x6:25), or charuco:COLSxROWS:SQUARE_MM:MARKER_MM[:DICT], counting "
                  "squares (synthetic:charuco shows charuco:10x7:25:18:4x4_50; needs OpenCV's aruco module)")
      ->capture_default_str();
  sub->add_option("--model", args->model,
                  "lens model: brown (k1 k2 p1 p2 k3, most webcams), rational (+ k4 k5 k6, wide lenses) or fisheye "
                  "(equidistant k1..k4, beyond ~120 degrees)")
      ->check(CLI::IsMember({"brown", "rational", "fisheye"}))
      ->capture_default_str();
  sub->add_option("--out,-o", args->out, "calibration YAML to write")->required();
  sub->add_option("--count,-n", args->count, "look at most N frames (0 = until the source ends or enough views)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--max-views", args->options.max_views, "stop once this many views are kept")
      ->check(CLI::Range(3, 1000))
      ->capture_default_str();
  sub->add_option("--min-views", args->options.min_views, "refuse to calibrate from fewer views")
      ->check(CLI::Range(3, 1000))
      ->capture_default_str();
  sub->add_option("--min-novelty", args->options.min_novelty,
                  "keep a view only this far from every kept one (sum of the differences of the board's centre x and y "
                  "and size, as shares of the image, and its skew)")
      ->check(CLI::Range(0.0, 4.0))
      ->capture_default_str();
  return [args] {
    Expected<tracking::ChessboardSpec> board = tracking::ChessboardSpec::Parse(args->board);
    if (!board.ok()) {
      std::fprintf(stderr, "parasight calibrate: %s\n", board.status().message().c_str());
      return kExitUsage;
    }
    args->options.board = *board;
    args->options.model = args->model == "fisheye"    ? tracking::CalibrationModel::kFisheye
                          : args->model == "rational" ? tracking::CalibrationModel::kRational8
                                                      : tracking::CalibrationModel::kBrown5;
    if (std::string why; !args->options.IsValid(&why)) {
      std::fprintf(stderr, "parasight calibrate: %s\n", why.c_str());
      return kExitUsage;
    }
    Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(args->uri);
    if (!source.ok()) {
      std::fprintf(stderr, "parasight calibrate: %s\n", source.status().ToString().c_str());
      return source.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
    }
    if (Status s = (*source)->Start(); !s.ok()) {
      std::fprintf(stderr, "parasight calibrate: cannot start %s: %s\n", args->uri.c_str(), s.ToString().c_str());
      return kExitFailure;
    }
    const capture::SourceInfo info = (*source)->Info();
    std::optional<std::int64_t> total;
    if (args->count > 0) total = args->count;
    else if (info.frame_count) total = *info.frame_count;
    tracking::BoardCalibrator calibrator(args->options);
    std::signal(SIGINT, OnCalibrateSignal);
    std::signal(SIGTERM, OnCalibrateSignal);
    Progress progress("calibrate", total);
    std::int64_t seen = 0;
    while (g_calibrate_stop == 0 && (args->count == 0 || seen < args->count) &&
           calibrator.summary().views_kept < args->options.max_views) {
      Expected<capture::Frame> frame = (*source)->Next(std::chrono::milliseconds(5000));
      if (!frame.ok()) {
        const StatusCode code = frame.status().code();
        if (code == StatusCode::kEndOfStream) break;
        std::fprintf(stderr, "\nparasight calibrate: %s\n", frame.status().ToString().c_str());
        if (code == StatusCode::kTimeout || code == StatusCode::kDeviceLost) continue;
        break;  // calibrate from what was kept
      }
      const tracking::BoardViewDecision decision = calibrator.Consider(frame->grey);
      if (decision.other_size) {
        std::fprintf(stderr, "\nparasight calibrate: frame %llu is %dx%d, the first was another size; passed over\n",
                     static_cast<unsigned long long>(frame->id.value()), frame->grey.cols, frame->grey.rows);
      }
      ++seen;
      const tracking::BoardCalibratorSummary& s = calibrator.summary();
      char extra[120];
      std::snprintf(extra, sizeof extra, "board in %d, views %d/%d, coverage %.0f %%", s.boards_found, s.views_kept,
                    args->options.max_views, 100 * s.coverage);
      progress.Update(seen, extra);
    }
    progress.Finish(seen);
    std::signal(SIGINT, SIG_DFL);
    std::signal(SIGTERM, SIG_DFL);
    std::fprintf(stderr, "parasight calibrate: %s\n", calibrator.summary().Describe().c_str());
    Expected<tracking::CalibrationResult> result = calibrator.Calibrate();
    if (!result.ok()) {
      std::fprintf(stderr, "parasight calibrate: %s\n", result.status().message().c_str());
      return kExitFailure;
    }
    if (Status s = io::WriteFileAtomically(args->out, CalibrationYaml(*result, args->options)); !s.ok()) {
      std::fprintf(stderr, "parasight calibrate: %s\n", s.ToString().c_str());
      return kExitFailure;
    }
    std::printf("%s model, %dx%d: %s-> %s\n", tracking::CalibrationModelName(args->options.model),
                result->intrinsics.width, result->intrinsics.height, result->Describe().c_str(), args->out.c_str());
    return kExitOk;
  };
}

}  // namespace parasight::cli
