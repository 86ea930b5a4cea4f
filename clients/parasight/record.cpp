// parasight record SOURCE --out FILE [--count N] [--format psrec|mcap]: any source to a replayable
// recording.

#include <csignal>
#include <filesystem>
#include <cstdio>
#include <string>

#include "commands.h"
#include "parasight/capture/open_source.h"
#include "parasight/capture/mcap_recording.h"
#include "parasight/capture/recording.h"
#include "progress.h"

namespace parasight::cli {
namespace {

volatile std::sig_atomic_t g_stop = 0;
void OnSignal(int) { g_stop = 1; }

}  // namespace

Runner RegisterRecord(CLI::App& app) {
  struct Args {
    std::string uri;
    std::string out;
    std::int64_t count = 0;
    int timeout_ms = 2000;
    std::string format;
  };
  auto args = std::make_shared<Args>();
  CLI::App* sub = app.add_subcommand(
      "record",
      "Record a source to a parasight recording (.psrec, docs/recording-format.md) or an MCAP file\n"
      "(--format mcap, or an --out ending in .mcap; docs/recording-format.md): frames as captured\n"
      "(MJPEG kept compressed) with their timestamps. Replay either with replay:FILE; Foxglove and\n"
      "the mcap tools open the MCAP file (its images are on /camera/image or /camera/image/compressed).\n"
      "Stops at --count frames, at the end of a finite source, or on Ctrl-C / SIGTERM; the file\n"
      "is readable up to its last whole frame even if the recorder is killed.");
  sub->add_option("source", args->uri, "source URI, e.g. v4l2:/dev/video0 or synthetic:room")->required();
  sub->add_option("--out,-o", args->out, "recording to write (overwritten)")->required();
  sub->add_option("--count,-n", args->count, "stop after N frames (0 = until the source ends)")
      ->check(CLI::NonNegativeNumber);
  sub->add_option("--format", args->format, "psrec or mcap (default: mcap when --out ends in .mcap, else psrec)")
      ->check(CLI::IsMember({"psrec", "mcap"}));
  sub->add_option("--timeout-ms", args->timeout_ms, "give up when no frame arrives for this long")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  return [args] {
    Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(args->uri);
    if (!source.ok()) {
      std::fprintf(stderr, "parasight record: %s\n", source.status().ToString().c_str());
      return kExitUsage;
    }
    if (Status s = (*source)->Start(); !s.ok()) {
      std::fprintf(stderr, "parasight record: cannot start %s: %s\n", args->uri.c_str(), s.ToString().c_str());
      return kExitFailure;
    }
    const capture::SourceInfo info = (*source)->Info();
    const bool mcap = args->format == "mcap" ||
                      (args->format.empty() && args->out.size() > 5 && args->out.compare(args->out.size() - 5, 5, ".mcap") == 0);
    // One of the two writers, behind the calls the loop makes.
    std::unique_ptr<capture::RecordingWriter> psrec;
    std::unique_ptr<capture::McapRecordingWriter> mcap_writer;
    if (mcap) {
      Expected<std::unique_ptr<capture::McapRecordingWriter>> made = capture::McapRecordingWriter::Create(args->out, info);
      if (!made.ok()) {
        std::fprintf(stderr, "parasight record: %s\n", made.status().ToString().c_str());
        return kExitFailure;
      }
      mcap_writer = std::move(*made);
    } else {
      Expected<std::unique_ptr<capture::RecordingWriter>> made = capture::RecordingWriter::Create(args->out, info);
      if (!made.ok()) {
        std::fprintf(stderr, "parasight record: %s\n", made.status().ToString().c_str());
        return kExitFailure;
      }
      psrec = std::move(*made);
    }
    auto append = [&](const capture::Frame& f) { return mcap ? mcap_writer->Append(f) : psrec->Append(f); };
    std::signal(SIGINT, OnSignal);
    std::signal(SIGTERM, OnSignal);
    std::optional<std::int64_t> total;
    if (args->count > 0) total = args->count;
    else if (info.frame_count) total = *info.frame_count;
    Progress progress("record", total);
    std::int64_t written = 0;
    int result = kExitOk;
    auto last_frame = std::chrono::steady_clock::now();
    while (g_stop == 0 && (args->count == 0 || written < args->count)) {
      Expected<capture::Frame> frame = (*source)->Next(std::chrono::milliseconds(200));
      if (!frame.ok()) {
        const StatusCode code = frame.status().code();
        if (code == StatusCode::kEndOfStream) break;
        if (code == StatusCode::kDeviceLost) {
          std::fprintf(stderr, "\nparasight record: %s; waiting for it to come back (Ctrl-C stops)\n",
                       frame.status().message().c_str());
          last_frame = std::chrono::steady_clock::now();
          continue;
        }
        if (code == StatusCode::kTimeout) {
          if (std::chrono::steady_clock::now() - last_frame > std::chrono::milliseconds(args->timeout_ms) &&
              (*source)->Stats().device_lost == 0) {
            std::fprintf(stderr, "\nparasight record: no frame for %d ms: %s\n", args->timeout_ms,
                         frame.status().message().c_str());
            result = kExitFailure;
            break;
          }
          continue;
        }
        std::fprintf(stderr, "\nparasight record: %s\n", frame.status().ToString().c_str());
        result = kExitFailure;
        break;
      }
      last_frame = std::chrono::steady_clock::now();
      if (Status s = append(*frame); !s.ok()) {
        std::fprintf(stderr, "\nparasight record: %s\n", s.ToString().c_str());
        result = kExitFailure;
        break;
      }
      ++written;
      progress.Update(written);
    }
    const Status closed = mcap ? mcap_writer->Close() : psrec->Close();
    std::error_code size_error;
    const auto bytes = std::filesystem::file_size(args->out, size_error);
    (void)(*source)->Stop();
    const capture::SourceStats stats = (*source)->Stats();
    progress.Finish(written);
    std::printf("recorded %lld frames (%.1f MB) to %s; dropped %llu, corrupt %llu, reconnections %llu\n",
                static_cast<long long>(written), size_error ? 0.0 : static_cast<double>(bytes) / 1e6,
                args->out.c_str(), static_cast<unsigned long long>(stats.dropped),
                static_cast<unsigned long long>(stats.corrupt),
                static_cast<unsigned long long>(stats.segments > 0 ? stats.segments - 1 : 0));
    if (!closed.ok()) {
      std::fprintf(stderr, "parasight record: %s\n", closed.ToString().c_str());
      return kExitFailure;
    }
    return result;
  };
}

}  // namespace parasight::cli
