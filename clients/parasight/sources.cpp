// parasight sources: the cameras on this machine (V4L2 nodes, libcamera cameras, USB ids).

#include <cstdio>
#include <filesystem>
#include <map>
#include <string>

#include "commands.h"
#include "parasight/capture/hotplug.h"
#include "parasight/capture/libcamera_source.h"
#include "parasight/capture/v4l2/v4l2_source.h"

namespace parasight::cli {
namespace {

namespace fs = std::filesystem;

// Stable names (/dev/v4l/by-id/...) for each node, so users can pick one that survives replugs.
std::map<std::string, std::string> StableLinks() {
  std::map<std::string, std::string> links;
  std::error_code error;
  for (const char* folder : {"/dev/v4l/by-path", "/dev/v4l/by-id"}) {  // by-id wins when both exist
    for (const auto& entry : fs::directory_iterator(folder, error)) {
      const fs::path target = fs::canonical(entry.path(), error);
      if (!error) links[target.string()] = entry.path().string();
    }
  }
  return links;
}

// The USB port path ("1-2.4") of a V4L2 node, from sysfs, to match libusb's view.
std::string UsbPortOf(const std::string& node) {
  std::error_code error;
  const fs::path device = fs::canonical(fs::path("/sys/class/video4linux") / fs::path(node).filename() / "device", error);
  if (error) return {};
  // .../usb1/1-2/1-2:1.0 -> the interface's parent is the device "1-2".
  const std::string interface = device.filename().string();
  const auto colon = interface.find(':');
  return colon == std::string::npos ? std::string() : interface.substr(0, colon);
}

std::string FormatList(const std::vector<capture::FormatDescription>& formats) {
  std::string out;
  for (const capture::FormatDescription& f : formats) {
    char line[160];
    std::snprintf(line, sizeof(line), "      %s %dx%d", capture::PixelFormatName(f.format), f.width, f.height);
    out += line;
    for (std::size_t i = 0; i < f.frame_rates.size(); ++i) {
      std::snprintf(line, sizeof(line), "%s%g", i == 0 ? " @ " : "/", f.frame_rates[i]);
      out += line;
    }
    out += f.frame_rates.empty() ? "\n" : " fps\n";
  }
  return out;
}

}  // namespace

Runner RegisterSources(CLI::App& app) {
  app.add_subcommand(
      "sources",
      "List the cameras on this machine: V4L2 capture nodes with their formats, sizes, frame\n"
      "rates and controls (and, for USB cameras, vendor:product ids and serial number read\n"
      "through libusb), and libcamera cameras. Each is printed with the URI that opens it.");
  return [] {
    int found = 0;
    std::shared_ptr<capture::v4l2::DeviceIo> io = capture::v4l2::SystemDeviceIo();
    const std::map<std::string, std::string> links = StableLinks();
    std::map<std::string, capture::UsbCameraInfo> usb;
    Expected<std::vector<capture::UsbCameraInfo>> usb_cameras = capture::ListUsbCameras();
    if (usb_cameras.ok()) {
      for (const capture::UsbCameraInfo& c : *usb_cameras) usb[c.port_path] = c;
    }

    const std::vector<std::string> nodes = io->ListDeviceNodes();
    std::printf("V4L2 (%zu node%s under /dev):\n", nodes.size(), nodes.size() == 1 ? "" : "s");
    for (const std::string& node : nodes) {
      Expected<capture::v4l2::DeviceDescription> d = capture::v4l2::DescribeDevice(*io, node);
      if (!d.ok()) {
        std::printf("  %s: %s\n", node.c_str(), d.status().message().c_str());
        continue;
      }
      ++found;
      const auto link = links.find(node);
      const std::string& stable = link == links.end() ? node : link->second;
      std::printf("  %s  %s (%s, %s)\n    uri: v4l2:%s\n", node.c_str(), d->card.c_str(), d->driver.c_str(),
                  d->bus.c_str(), stable.c_str());
      if (auto it = usb.find(UsbPortOf(node)); it != usb.end()) {
        const capture::UsbCameraInfo& c = it->second;
        std::printf("    usb: %04x:%04x %s %s serial %s\n", c.vendor_id, c.product_id,
                    c.manufacturer.empty() ? "?" : c.manufacturer.c_str(), c.product.c_str(),
                    c.serial.empty() ? "(unreadable: no access to /dev/bus/usb)" : c.serial.c_str());
      }
      std::printf("    formats:\n%s", FormatList(d->formats).c_str());
      if (!d->other_formats.empty()) {
        std::printf("    also offered (not decodable):");
        for (const std::string& f : d->other_formats) std::printf(" %s", f.c_str());
        std::printf("\n");
      }
      for (const capture::ControlDescription& c : d->controls) {
        std::printf("    control %s = %lld (%lld..%lld, default %lld)\n", c.name.c_str(),
                    static_cast<long long>(c.current_value), static_cast<long long>(c.minimum),
                    static_cast<long long>(c.maximum), static_cast<long long>(c.default_value));
      }
    }
    if (nodes.empty()) std::printf("  none\n");

    Expected<std::vector<capture::LibcameraCameraInfo>> cameras = capture::ListLibcameraCameras();
    if (!cameras.ok()) {
      std::printf("libcamera %s: %s\n", capture::LibcameraVersion().c_str(), cameras.status().message().c_str());
    } else {
      std::printf("libcamera %s (%zu camera%s):\n", capture::LibcameraVersion().c_str(), cameras->size(),
                  cameras->size() == 1 ? "" : "s");
      for (const capture::LibcameraCameraInfo& c : *cameras) {
        ++found;
        std::printf("  %s%s%s\n    uri: libcamera:%s\n    formats:\n%s", c.id.c_str(), c.model.empty() ? "" : "  ",
                    c.model.c_str(), c.id.c_str(), FormatList(c.formats).c_str());
      }
      if (cameras->empty()) std::printf("  none\n");
    }
    if (usb_cameras.ok()) {
      std::printf("USB video-class devices (libusb): %zu\n", usb_cameras->size());
    } else {
      std::printf("USB: %s\n", usb_cameras.status().message().c_str());
    }
    std::string why;
    std::printf("hotplug: %s\n", capture::UsbHotplugMonitor(&why) ? "libusb hotplug events" :
                                 ("re-scan only (" + why + ")").c_str());
    if (found == 0) {
      std::printf("No cameras found on this machine. Use synthetic:object (the built-in camera) or\n"
                  "replay:<video|folder|recording> instead.\n");
    }
    return kExitOk;
  };
}

}  // namespace parasight::cli
