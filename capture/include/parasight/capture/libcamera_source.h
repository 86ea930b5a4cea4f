#pragma once
// `libcamera:<camera id>?width=W&height=H&colour=0|1&buffers=N`: a camera through libcamera (Raspberry
// Pi CSI sensors and others). libcamera's own headers stay inside libcamera_source.cpp, so that
// nothing else depends on Debian's 0.0.3 API.

#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "parasight/capture/frame_source.h"
#include "parasight/capture/source_uri.h"

namespace parasight::capture {

struct LibcameraSourceOptions {
  std::string camera_id;  // as `parasight sources` lists it
  int width = 640;
  int height = 480;
  int buffers = 4;
  bool colour = false;

  static Expected<LibcameraSourceOptions> FromUri(const SourceUri& uri);

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct LibcameraCameraInfo {
  std::string id;
  std::string model;  // from the camera's properties, when it has one
  std::vector<FormatDescription> formats;
};

// The cameras the libcamera manager finds; kUnavailable when the manager cannot start.
Expected<std::vector<LibcameraCameraInfo>> ListLibcameraCameras();
// libcamera's version string, e.g. "v0.0.3".
std::string LibcameraVersion();

class LibcameraSource final : public FrameSource {
 public:
  // Starts the (process-wide) camera manager and acquires the camera; kNotFound for an unknown id
  // (the message lists the cameras present).
  static Expected<std::unique_ptr<LibcameraSource>> Open(const LibcameraSourceOptions& options,
                                                         std::string uri = "");
  ~LibcameraSource() override;

  Status Start() override;
  Expected<Frame> Next(std::chrono::milliseconds timeout) override;
  Status Stop() override;
  SourceInfo Info() const override;
  SourceStats Stats() const override;

  struct Impl;

 private:
  explicit LibcameraSource(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace parasight::capture
