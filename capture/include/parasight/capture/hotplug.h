#pragma once
// Hotplug: something that tells a lost camera source "the set of devices changed, try again".
//
// The libusb monitor listens for USB arrivals and departures where the platform supports it
// (libusb_has_capability(LIBUSB_CAP_HAS_HOTPLUG)); sources also re-scan on a timer, so a missing
// monitor (no USB, a container without netlink) only makes reconnection slower, never impossible.

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "parasight/common/status.h"

namespace parasight::capture {

class HotplugMonitor {
 public:
  virtual ~HotplugMonitor() = default;
  // Increases by at least one on every device arrival or departure.
  std::uint64_t generation() const;
  // Waits until generation() != `seen` or `timeout` passes; returns the current generation.
  std::uint64_t WaitForChange(std::uint64_t seen, std::chrono::milliseconds timeout) const;

 protected:
  // Called by implementations (from any thread) when devices changed.
  void NotifyChange();

 private:
  mutable std::mutex mutex_;
  mutable std::condition_variable changed_;
  std::uint64_t generation_ = 0;
};

// A monitor whose events come from the caller: tests, and udev-driven setups that learn of a
// replug some other way.
class ManualHotplugMonitor final : public HotplugMonitor {
 public:
  void Notify() { NotifyChange(); }
};

// A USB camera as libusb sees it, for `parasight sources`.
struct UsbCameraInfo {
  int bus = 0;
  std::string port_path;  // "1-2.4": matches the sysfs path of the V4L2 node
  std::uint16_t vendor_id = 0;
  std::uint16_t product_id = 0;
  std::string manufacturer;  // empty when the descriptor could not be read (permissions)
  std::string product;
  std::string serial;
};

// Every USB device with a video-class interface (class 0x0e). kUnavailable when libusb cannot be
// initialised (no USB subsystem).
Expected<std::vector<UsbCameraInfo>> ListUsbCameras();

// The process-wide libusb hotplug monitor, started on first use; null when the platform has no
// hotplug support (the reason is in `why_not` when given).
std::shared_ptr<HotplugMonitor> UsbHotplugMonitor(std::string* why_not = nullptr);

}  // namespace parasight::capture
