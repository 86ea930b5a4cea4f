// parasight track SOURCE --out TRACKS [--confidence FILE]: the feature tracker on any source.

#include <cmath>
#include <cstdio>
#include <map>
#include <optional>
#include <string>

#include "commands.h"
#include "parasight/capture/open_source.h"
#include "parasight/io/atomic_file.h"
#include "parasight/tracking/tracker.h"
#include "progress.h"

namespace parasight::cli {
namespace {

struct Seen {
  int frame;
  float x, y, confidence;
};

// One line per track, one "x y" pair per frame ("nan nan" where unseen), as
// ../shared/data/dinosaur/tracks.txt; or one confidence per frame ("nan" where unseen).
std::string FormatTracks(const std::map<std::uint64_t, std::vector<Seen>>& tracks, int frames, bool confidence,
                         int width, int height) {
  std::string out;
  char buffer[64];
  if (confidence) {
    std::snprintf(buffer, sizeof(buffer), "%d", frames);
    out += "# one line per track: " + std::string(buffer) +
           " confidences gamma = lambda_min / log E (Poelman eq. 86), \"nan\" where the point was not seen\n";
  } else {
    std::snprintf(buffer, sizeof(buffer), "%d (x y) pairs, x=column y=row in %dx%d", frames, width, height);
    out += "# one line per track: " + std::string(buffer) + " pixels, \"nan nan\" where the point was not seen\n";
  }
  for (const auto& [id, seen] : tracks) {
    std::size_t k = 0;
    for (int f = 0; f < frames; ++f) {
      if (f > 0) out += ' ';
      if (k < seen.size() && seen[k].frame == f) {
        if (confidence) {
          std::snprintf(buffer, sizeof(buffer), "%.6g", seen[k].confidence);
        } else {
          std::snprintf(buffer, sizeof(buffer), "%.2f %.2f", seen[k].x, seen[k].y);
        }
        out += buffer;
        ++k;
      } else {
        out += confidence ? "nan" : "nan nan";
      }
    }
    out += '\n';
  }
  return out;
}

}  // namespace

Runner RegisterTrack(CLI::App& app) {
  struct Args {
    std::string uri;
    std::string out;
    std::string confidence;
    std::int64_t count = 0;
    tracking::TrackerOptions tracker;
    std::string initialisation = "flow";
  };
  auto args = std::make_shared<Args>();
  CLI::App* sub = app.add_subcommand(
      "track",
      "Track features through a source (Poelman's confidence-weighted hierarchical tracker) and\n"
      "write them in the layout of ../shared/data/dinosaur/tracks.txt: one line per track, one\n"
      "'x y' pair per frame, 'nan nan' where the feature was not seen. New features are detected\n"
      "whenever fewer than --min-features are alive. Ends with a one-line summary: tracks, their\n"
      "length, and the tracker's time per frame with each stage's share.");
  sub->add_option("source", args->uri, "source URI, e.g. replay:../shared/data/hotel or synthetic:object")->required();
  sub->add_option("--out,-o", args->out, "tracks file to write")->required();
  sub->add_option("--confidence", args->confidence, "also write each measurement's confidence, same layout (one value per frame)");
  sub->add_option("--count,-n", args->count, "track at most N frames (0 = the whole source)")->check(CLI::NonNegativeNumber);
  sub->add_option("--window", args->tracker.window, "feature window side in pixels (odd, 5-31)")
      ->check(CLI::Range(5, 31))
      ->capture_default_str();
  sub->add_option("--levels", args->tracker.pyramid_levels, "pyramid levels including full resolution")
      ->check(CLI::Range(1, 8))
      ->capture_default_str();
  sub->add_option("--min-features", args->tracker.min_features, "detect new features below this many alive")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  sub->add_option("--max-features", args->tracker.max_features, "detect up to this many alive")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  sub->add_option("--init", args->initialisation,
                  "motion initialisation: flow (hierarchical confidence-weighted sparse flow) or pyramidal "
                  "(per-feature pyramidal Lucas-Kanade)")
      ->check(CLI::IsMember({"flow", "pyramidal"}))
      ->capture_default_str();
  sub->add_option("--k", args->tracker.flow.k, "inter-level confidence weight of the sparse flow (eq. 89)")
      ->check(CLI::Range(0.0, 1.0))
      ->capture_default_str();
  sub->add_option("--max-fb", args->tracker.max_forward_backward_error, "forward-backward check threshold, pixels")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_flag("--no-retry", [args](std::int64_t) { args->tracker.retry_with_pyramidal_lk = false; },
                "do not track a failed feature a second time from per-feature pyramidal Lucas-Kanade");
  sub->add_flag("--no-align", [args](std::int64_t) { args->tracker.align_to_reference = false; },
                "frame-to-frame steps only: do not correct each position by aligning the feature's reference "
                "window (from its birth) with an affine warp (the correction that stops drift)");
  return [args] {
    if (std::string why; !args->tracker.IsValid(&why)) {
      std::fprintf(stderr, "parasight track: %s\n", why.c_str());
      return kExitUsage;
    }
    args->tracker.initialisation = args->initialisation == "pyramidal" ? tracking::MotionInitialisation::kPyramidalLk
                                                                       : tracking::MotionInitialisation::kHierarchicalFlow;
    Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(args->uri);
    if (!source.ok()) {
      std::fprintf(stderr, "parasight track: %s\n", source.status().ToString().c_str());
      return source.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
    }
    if (Status s = (*source)->Start(); !s.ok()) {
      std::fprintf(stderr, "parasight track: cannot start %s: %s\n", args->uri.c_str(), s.ToString().c_str());
      return kExitFailure;
    }
    const capture::SourceInfo info = (*source)->Info();
    std::optional<std::int64_t> total;
    if (args->count > 0) total = args->count;
    else if (info.frame_count) total = *info.frame_count;
    if (!total && !info.frame_count) {
      std::fprintf(stderr, "parasight track: %s is unbounded; give --count\n", args->uri.c_str());
      return kExitUsage;
    }
    tracking::Tracker tracker(args->tracker);
    Progress progress("track", total);
    std::map<std::uint64_t, std::vector<Seen>> tracks;
    int frames = 0;     // columns: frame ids from the first delivered one
    int delivered = 0;  // frames tracked
    int undecodable = 0;
    std::optional<std::uint64_t> first_id;
    double alive_sum = 0;
    int alive_min = 1 << 30;
    int width = 0, height = 0;
    tracking::TrackerTimings stage_ms;  // summed over the frames
    while (args->count == 0 || delivered < args->count) {
      Expected<capture::Frame> frame = (*source)->Next(std::chrono::milliseconds(5000));
      if (!frame.ok()) {
        if (frame.status().code() == StatusCode::kEndOfStream) break;
        if (frame.status().code() == StatusCode::kTimeout || frame.status().code() == StatusCode::kDeviceLost) {
          std::fprintf(stderr, "\nparasight track: %s\n", frame.status().ToString().c_str());
          continue;
        }
        std::fprintf(stderr, "\nparasight track: %s\n", frame.status().ToString().c_str());
        return kExitFailure;
      }
      if (width == 0) {
        width = frame->grey.cols;
        height = frame->grey.rows;
      } else if (frame->grey.cols != width || frame->grey.rows != height) {
        std::fprintf(stderr, "\nparasight track: frame %d is %dx%d, the first was %dx%d\n", frames, frame->grey.cols,
                     frame->grey.rows, width, height);
        return kExitFailure;
      }
      for (const capture::SkippedFrame& skipped : frame->skipped_before) {
        std::fprintf(stderr, "\nparasight track: frame %llu skipped (a column of nan): %s\n",
                     static_cast<unsigned long long>(skipped.id), skipped.why.c_str());
        ++undecodable;
      }
      const tracking::TrackedFrame tracked = tracker.Track(frame->grey, frame->id, frame->device_time);
      stage_ms += tracked.timings;
      // One column per frame id: a frame the source skipped stays a column (of nan), so column i
      // is still image i.
      if (!first_id) first_id = frame->id.value();
      const int column = static_cast<int>(frame->id.value() - *first_id);
      for (const tracking::Observation& o : tracked.observations) {
        tracks[o.id.value()].push_back({column, static_cast<float>(o.x), static_cast<float>(o.y),
                                        static_cast<float>(o.confidence)});
      }
      alive_sum += tracked.alive();
      alive_min = std::min(alive_min, tracked.alive());
      ++delivered;
      frames = column + 1;
      progress.Update(frames, std::to_string(tracked.alive()) + " alive");
    }
    progress.Finish(frames);
    if (frames == 0) {
      std::fprintf(stderr, "parasight track: %s delivered no frames\n", args->uri.c_str());
      return kExitFailure;
    }
    if (Status s = io::WriteFileAtomically(args->out, FormatTracks(tracks, frames, false, width, height)); !s.ok()) {
      std::fprintf(stderr, "parasight track: %s\n", s.ToString().c_str());
      return kExitFailure;
    }
    if (!args->confidence.empty()) {
      if (Status s = io::WriteFileAtomically(args->confidence, FormatTracks(tracks, frames, true, width, height)); !s.ok()) {
        std::fprintf(stderr, "parasight track: %s\n", s.ToString().c_str());
        return kExitFailure;
      }
    }
    double length_sum = 0;
    for (const auto& [id, seen] : tracks) length_sum += static_cast<double>(seen.size());
    std::printf("frames %d, tracks %zu, alive per frame mean %.1f min %d, mean track length %.2f frames, "
                "tracker %.2f ms/frame (pyramid %.2f, initial motion %.2f, refinement %.2f, forward-backward %.2f, "
                "alignment %.2f, re-finding %.2f, detection %.2f)%s\n",
                frames, tracks.size(), alive_sum / delivered, alive_min,
                tracks.empty() ? 0.0 : length_sum / static_cast<double>(tracks.size()), stage_ms.total_ms / delivered,
                stage_ms.pyramid_ms / delivered, stage_ms.initialisation_ms / delivered, stage_ms.refinement_ms / delivered,
                stage_ms.forward_backward_ms / delivered, stage_ms.alignment_ms / delivered, stage_ms.refind_ms / delivered,
                stage_ms.detection_ms / delivered,
                undecodable > 0 ? (", " + std::to_string(undecodable) + " undecodable (skipped, nan columns)").c_str() : "");
    return kExitOk;
  };
}

}  // namespace parasight::cli
