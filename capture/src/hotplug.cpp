#include "parasight/capture/hotplug.h"

#include <libusb.h>

#include <atomic>
#include <cstdio>
#include <thread>

namespace parasight::capture {

std::uint64_t HotplugMonitor::generation() const {
  std::lock_guard lock(mutex_);
  return generation_;
}

std::uint64_t HotplugMonitor::WaitForChange(std::uint64_t seen,
                                            std::chrono::milliseconds timeout) const {
  std::unique_lock lock(mutex_);
  changed_.wait_for(lock, timeout, [&] { return generation_ != seen; });
  return generation_;
}

void HotplugMonitor::NotifyChange() {
  {
    std::lock_guard lock(mutex_);
    ++generation_;
  }
  changed_.notify_all();
}

namespace {

constexpr std::uint8_t kVideoInterfaceClass = 0x0e;

bool HasVideoInterface(libusb_device* device) {
  libusb_device_descriptor descriptor{};
  if (libusb_get_device_descriptor(device, &descriptor) != 0) return false;
  for (std::uint8_t c = 0; c < descriptor.bNumConfigurations; ++c) {
    libusb_config_descriptor* config = nullptr;
    if (libusb_get_config_descriptor(device, c, &config) != 0) continue;
    bool video = false;
    for (int i = 0; i < config->bNumInterfaces && !video; ++i) {
      const libusb_interface& interface = config->interface[i];
      for (int a = 0; a < interface.num_altsetting; ++a) {
        if (interface.altsetting[a].bInterfaceClass == kVideoInterfaceClass) video = true;
      }
    }
    libusb_free_config_descriptor(config);
    if (video) return true;
  }
  return false;
}

std::string ReadString(libusb_device_handle* handle, std::uint8_t index) {
  if (handle == nullptr || index == 0) return {};
  unsigned char text[256];
  const int length = libusb_get_string_descriptor_ascii(handle, index, text, sizeof(text));
  if (length <= 0) return {};
  return std::string(reinterpret_cast<const char*>(text), static_cast<std::size_t>(length));
}

// Owns a libusb context and the thread that delivers its hotplug callbacks.
class LibusbHotplugMonitor final : public HotplugMonitor {
 public:
  static std::shared_ptr<LibusbHotplugMonitor> Create(std::string* why_not) {
    auto monitor = std::shared_ptr<LibusbHotplugMonitor>(new LibusbHotplugMonitor());
    if (libusb_init(&monitor->context_) != 0) {
      monitor->context_ = nullptr;
      if (why_not) *why_not = "libusb could not be initialised (no USB subsystem)";
      return nullptr;
    }
    if (libusb_has_capability(LIBUSB_CAP_HAS_HOTPLUG) == 0) {
      if (why_not) *why_not = "this libusb has no hotplug support";
      return nullptr;
    }
    const int events = LIBUSB_HOTPLUG_EVENT_DEVICE_ARRIVED | LIBUSB_HOTPLUG_EVENT_DEVICE_LEFT;
    if (libusb_hotplug_register_callback(monitor->context_, events, LIBUSB_HOTPLUG_NO_FLAGS,
                                         LIBUSB_HOTPLUG_MATCH_ANY, LIBUSB_HOTPLUG_MATCH_ANY,
                                         LIBUSB_HOTPLUG_MATCH_ANY, &OnEvent, monitor.get(),
                                         &monitor->handle_) != LIBUSB_SUCCESS) {
      if (why_not) *why_not = "libusb refused the hotplug callback";
      return nullptr;
    }
    monitor->registered_ = true;
    monitor->thread_ = std::thread([m = monitor.get()] { m->Run(); });
    return monitor;
  }

  ~LibusbHotplugMonitor() override {
    stop_ = true;
    if (registered_) libusb_hotplug_deregister_callback(context_, handle_);  // wakes the loop
    if (thread_.joinable()) thread_.join();
    if (context_ != nullptr) libusb_exit(context_);
  }

 private:
  LibusbHotplugMonitor() = default;

  static int LIBUSB_CALL OnEvent(libusb_context*, libusb_device*, libusb_hotplug_event,
                                 void* user) {
    static_cast<LibusbHotplugMonitor*>(user)->NotifyChange();
    return 0;  // stay registered
  }

  void Run() {
    while (!stop_) {
      timeval tick{0, 200000};  // bounded so the destructor never waits long
      libusb_handle_events_timeout_completed(context_, &tick, nullptr);
    }
  }

  libusb_context* context_ = nullptr;
  libusb_hotplug_callback_handle handle_ = 0;
  bool registered_ = false;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

}  // namespace

Expected<std::vector<UsbCameraInfo>> ListUsbCameras() {
  libusb_context* context = nullptr;
  if (libusb_init(&context) != 0) {
    return Status(StatusCode::kUnavailable, "libusb could not be initialised (no USB subsystem)");
  }
  std::vector<UsbCameraInfo> cameras;
  libusb_device** list = nullptr;
  const ssize_t count = libusb_get_device_list(context, &list);
  for (ssize_t i = 0; i < count; ++i) {
    libusb_device* device = list[i];
    if (!HasVideoInterface(device)) continue;
    libusb_device_descriptor descriptor{};
    libusb_get_device_descriptor(device, &descriptor);
    UsbCameraInfo camera;
    camera.bus = libusb_get_bus_number(device);
    camera.vendor_id = descriptor.idVendor;
    camera.product_id = descriptor.idProduct;
    std::uint8_t ports[8];
    const int depth = libusb_get_port_numbers(device, ports, 8);
    camera.port_path = std::to_string(camera.bus) + "-";
    for (int p = 0; p < depth; ++p) {
      if (p > 0) camera.port_path += ".";
      camera.port_path += std::to_string(ports[p]);
    }
    libusb_device_handle* handle = nullptr;
    if (libusb_open(device, &handle) == 0) {  // needs read access to /dev/bus/usb
      camera.manufacturer = ReadString(handle, descriptor.iManufacturer);
      camera.product = ReadString(handle, descriptor.iProduct);
      camera.serial = ReadString(handle, descriptor.iSerialNumber);
      libusb_close(handle);
    }
    cameras.push_back(std::move(camera));
  }
  if (count >= 0) libusb_free_device_list(list, 1);
  libusb_exit(context);
  return cameras;
}

std::shared_ptr<HotplugMonitor> UsbHotplugMonitor(std::string* why_not) {
  static std::mutex mutex;
  static std::weak_ptr<LibusbHotplugMonitor> shared;
  static std::string reason;
  std::lock_guard lock(mutex);
  if (auto existing = shared.lock()) return existing;
  std::shared_ptr<LibusbHotplugMonitor> monitor = LibusbHotplugMonitor::Create(&reason);
  if (!monitor && why_not) *why_not = reason;
  shared = monitor;
  return monitor;
}

}  // namespace parasight::capture
