#pragma once
// Every source this machine can open, each with the URI that opens it: for the daemon's
// list_sources request (the `parasight sources` command prints more detail per camera).

#include <string>
#include <vector>

#include "parasight/capture/frame_source.h"
#include "parasight/capture/v4l2/device_io.h"

namespace parasight::capture {

struct SourceListing {
  std::string uri;      // "v4l2:/dev/video0", "libcamera:/base/soc/...", "synthetic:room"
  std::string backend;  // v4l2, libcamera, synthetic
  std::string name;     // the card or model name; the scene for synthetic sources
  std::string formats;  // "MJPG 1280x720@30/15, YUYV 640x480@30"
};

struct ListSourcesOptions {
  bool libcamera = true;  // tests leave the process-wide libcamera manager alone
  bool synthetic = true;

  // Every combination of these switches is valid (true); here for the Options contract.
  bool IsValid(std::string* error = nullptr) const;
};

// V4L2 capture nodes through `io` (metadata nodes and nodes that cannot be described are left
// out), libcamera cameras, and the synthetic scenes. Never fails: a backend that cannot be asked
// contributes nothing.
std::vector<SourceListing> ListSources(v4l2::DeviceIo& io, const ListSourcesOptions& options = {});

// One line: "MJPG 1280x720@30/15, YUYV 640x480@30".
std::string FormatSummary(const std::vector<FormatDescription>& formats);

}  // namespace parasight::capture
