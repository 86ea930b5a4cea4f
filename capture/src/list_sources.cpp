#include "parasight/capture/list_sources.h"

#include <cstdio>

#include "parasight/capture/frame.h"
#include "parasight/capture/libcamera_source.h"
#include "parasight/capture/synthetic/scene.h"
#include "parasight/capture/v4l2/v4l2_source.h"

namespace parasight::capture {

std::string FormatSummary(const std::vector<FormatDescription>& formats) {
  std::string out;
  for (const FormatDescription& f : formats) {
    char b[96];
    std::snprintf(b, sizeof(b), "%s%s %dx%d", out.empty() ? "" : ", ", PixelFormatName(f.format), f.width, f.height);
    out += b;
    for (std::size_t i = 0; i < f.frame_rates.size(); ++i) {
      std::snprintf(b, sizeof(b), "%s%g", i == 0 ? "@" : "/", f.frame_rates[i]);
      out += b;
    }
  }
  return out;
}

std::vector<SourceListing> ListSources(v4l2::DeviceIo& io, const ListSourcesOptions& options) {
  std::vector<SourceListing> sources;
  for (const std::string& node : io.ListDeviceNodes()) {
    Expected<v4l2::DeviceDescription> d = v4l2::DescribeDevice(io, node);
    if (!d.ok()) continue;  // metadata nodes, nodes we may not open
    sources.push_back({"v4l2:" + node, "v4l2", d->card, FormatSummary(d->formats)});
  }
  if (options.libcamera) {
    Expected<std::vector<LibcameraCameraInfo>> cameras = ListLibcameraCameras();
    if (cameras.ok()) {
      for (const LibcameraCameraInfo& c : *cameras) {
        sources.push_back({"libcamera:" + c.id, "libcamera", c.model.empty() ? c.id : c.model, FormatSummary(c.formats)});
      }
    }
  }
  if (options.synthetic) {
    for (synthetic::SceneKind kind :
         {synthetic::SceneKind::kObject, synthetic::SceneKind::kRoom, synthetic::SceneKind::kTerrain,
          synthetic::SceneKind::kBoard, synthetic::SceneKind::kMarker, synthetic::SceneKind::kCharuco}) {
      if ((kind == synthetic::SceneKind::kMarker || kind == synthetic::SceneKind::kCharuco) && !synthetic::MarkerSceneAvailable()) continue;
      const std::string scene = synthetic::SceneKindName(kind);
      sources.push_back({"synthetic:" + scene, "synthetic", scene + " (rendered, with ground truth)", "GREY 640x480@30"});
    }
  }
  return sources;
}

bool ListSourcesOptions::IsValid(std::string*) const { return true; }

}  // namespace parasight::capture
