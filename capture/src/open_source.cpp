#include "parasight/capture/open_source.h"

#include "parasight/capture/hotplug.h"
#include "parasight/capture/libcamera_source.h"
#include "parasight/capture/replay_source.h"
#include "parasight/capture/source_uri.h"
#include "parasight/capture/synthetic_source.h"
#include "parasight/capture/v4l2/v4l2_source.h"

namespace parasight::capture {

Expected<std::unique_ptr<FrameSource>> OpenSource(std::string_view text) {
  Expected<SourceUri> uri = SourceUri::Parse(text);
  if (!uri.ok()) return uri.status();
  if (uri->scheme() == "synthetic") {
    Expected<SyntheticSourceOptions> options = SyntheticSourceOptions::FromUri(*uri);
    if (!options.ok()) return options.status();
    return std::unique_ptr<FrameSource>(std::make_unique<SyntheticSource>(*options, std::string(text)));
  }
  if (uri->scheme() == "replay") {
    Expected<ReplaySourceOptions> options = ReplaySourceOptions::FromUri(*uri);
    if (!options.ok()) return options.status();
    Expected<std::unique_ptr<ReplaySource>> source = ReplaySource::Open(*options, std::string(text));
    if (!source.ok()) return source.status();
    return std::unique_ptr<FrameSource>(std::move(*source));
  }
  if (uri->scheme() == "v4l2") {
    Expected<v4l2::V4l2SourceOptions> options = v4l2::V4l2SourceOptions::FromUri(*uri);
    if (!options.ok()) return options.status();
    // Without hotplug support the source still finds a replugged camera by re-scanning.
    auto source = std::make_unique<v4l2::V4l2Source>(*options, v4l2::SystemDeviceIo(),
                                                     UsbHotplugMonitor(), std::string(text));
    if (Status s = source->Open(); !s.ok()) return s;
    return std::unique_ptr<FrameSource>(std::move(source));
  }
  if (uri->scheme() == "libcamera") {
    Expected<LibcameraSourceOptions> options = LibcameraSourceOptions::FromUri(*uri);
    if (!options.ok()) return options.status();
    Expected<std::unique_ptr<LibcameraSource>> source = LibcameraSource::Open(*options, std::string(text));
    if (!source.ok()) return source.status();
    return std::unique_ptr<FrameSource>(std::move(*source));
  }
  return InvalidArgument("unknown source scheme '" + uri->scheme() +
                         "' (use synthetic:, v4l2:, libcamera: or replay:)");
}

}  // namespace parasight::capture
