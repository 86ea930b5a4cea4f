// parasight info URI: what a source offers.

#include <cstdio>
#include <string>

#include "commands.h"
#include "parasight/capture/open_source.h"

namespace parasight::cli {

Runner RegisterInfo(CLI::App& app) {
  auto uri = std::make_shared<std::string>();
  CLI::App* sub = app.add_subcommand("info", "Print a source's format, size, frame rate and frame count.");
  sub->add_option("uri", *uri, "source URI, e.g. synthetic:room?frames=300")->required();
  return [uri] {
    Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource(*uri);
    if (!source.ok()) {
      std::fprintf(stderr, "parasight info: %s\n", source.status().ToString().c_str());
      return source.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
    }
    const capture::SourceInfo info = (*source)->Info();
    std::printf("source:      %s\n", info.uri.c_str());
    std::printf("backend:     %s\n", info.backend.c_str());
    std::printf("name:        %s\n", info.name.c_str());
    std::printf("format:      %s %dx%d\n", capture::PixelFormatName(info.format), info.width, info.height);
    std::printf("frame rate:  %.3f fps\n", info.frame_rate);
    if (info.frame_count) {
      std::printf("frames:      %lld\n", static_cast<long long>(*info.frame_count));
    } else {
      std::printf("frames:      unbounded\n");
    }
    std::printf("live:        %s\n", info.live ? "yes (frames may be dropped)" : "no (lossless)");
    for (const capture::FormatDescription& f : info.formats) {
      std::printf("offers:      %s %dx%d", capture::PixelFormatName(f.format), f.width, f.height);
      for (double r : f.frame_rates) std::printf(" %.3f", r);
      std::printf(" fps\n");
    }
    for (const capture::ControlDescription& c : info.controls) {
      std::printf("control:     %s = %lld (%lld..%lld, default %lld)\n", c.name.c_str(),
                  static_cast<long long>(c.current_value), static_cast<long long>(c.minimum),
                  static_cast<long long>(c.maximum), static_cast<long long>(c.default_value));
    }
    return kExitOk;
  };
}

}  // namespace parasight::cli
