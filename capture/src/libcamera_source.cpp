// The libcamera backend. Written against Debian 12's libcamera 0.0.3: CameraManager, one stream
// configured from the VideoRecording role, FrameBufferAllocator buffers mapped once, and the
// request/completion loop (completions arrive on libcamera's thread and are handed over through a
// mutex-protected queue).

#include "parasight/capture/libcamera_source.h"

#include <sys/mman.h>

#include <condition_variable>
#include <deque>
#include <map>
#include <mutex>

#include <libcamera/libcamera.h>

#include "parasight/capture/decode.h"

namespace parasight::capture {
namespace {

// libcamera allows one CameraManager per process; it is shared and lives while anyone uses it.
std::shared_ptr<libcamera::CameraManager> SharedManager(Status* status) {
  static std::mutex mutex;
  static std::weak_ptr<libcamera::CameraManager> shared;
  std::lock_guard lock(mutex);
  if (auto manager = shared.lock()) return manager;
  // libcamera logs every pipeline handler it probes at INFO; keep the console for real problems.
  // The variable is read when libcamera's logger first starts, so set it before the manager.
  setenv("LIBCAMERA_LOG_LEVELS", "*:ERROR", /*overwrite=*/0);
  auto manager = std::make_shared<libcamera::CameraManager>();
  const int result = manager->start();
  if (result != 0) {
    *status = Status(StatusCode::kUnavailable,
                     "the libcamera camera manager did not start (error " + std::to_string(result) + ")");
    return nullptr;
  }
  // Stop before destruction, as libcamera requires.
  std::shared_ptr<libcamera::CameraManager> owner(manager.get(), [manager](libcamera::CameraManager*) mutable {
    manager->stop();
    manager.reset();
  });
  shared = owner;
  return owner;
}

PixelFormat FromLibcamera(const libcamera::PixelFormat& format) {
  if (format == libcamera::formats::YUYV) return PixelFormat::kYuyv;
  if (format == libcamera::formats::NV12) return PixelFormat::kNv12;
  if (format == libcamera::formats::MJPEG) return PixelFormat::kMjpeg;
  if (format == libcamera::formats::R8) return PixelFormat::kGrey;
  // DRM naming: RGB888 is stored B, G, R in memory.
  if (format == libcamera::formats::RGB888) return PixelFormat::kBgr24;
  if (format == libcamera::formats::BGR888) return PixelFormat::kRgb24;
  return PixelFormat::kUnknown;
}

std::vector<FormatDescription> DescribeFormats(const libcamera::StreamFormats& formats) {
  std::vector<FormatDescription> out;
  for (const libcamera::PixelFormat& pixel_format : formats.pixelformats()) {
    const PixelFormat ours = FromLibcamera(pixel_format);
    if (ours == PixelFormat::kUnknown) continue;
    for (const libcamera::Size& size : formats.sizes(pixel_format)) {
      out.push_back({ours, static_cast<int>(size.width), static_cast<int>(size.height), {}});
    }
  }
  return out;
}

std::string CameraList(libcamera::CameraManager& manager) {
  std::string list;
  for (const auto& camera : manager.cameras()) list += (list.empty() ? "" : ", ") + camera->id();
  return list.empty() ? "none" : list;
}

}  // namespace

struct LibcameraSource::Impl {
  LibcameraSourceOptions options;
  std::string uri;
  std::shared_ptr<libcamera::CameraManager> manager;
  std::shared_ptr<libcamera::Camera> camera;
  std::unique_ptr<libcamera::CameraConfiguration> configuration;
  std::unique_ptr<libcamera::FrameBufferAllocator> allocator;
  libcamera::Stream* stream = nullptr;
  std::vector<std::unique_ptr<libcamera::Request>> requests;
  struct Mapping {
    void* address = nullptr;
    std::size_t length = 0;
  };
  std::map<const libcamera::FrameBuffer*, std::vector<Mapping>> mappings;
  PixelFormat format = PixelFormat::kUnknown;
  int width = 0;
  int height = 0;
  unsigned int stride = 0;
  bool acquired = false;
  bool running = false;

  std::mutex mutex;
  std::condition_variable completed_cv;
  std::deque<libcamera::Request*> completed;
  bool disconnected = false;

  bool have_sequence = false;
  unsigned int last_sequence = 0;
  std::uint32_t pending_dropped = 0;
  bool new_segment = true;
  std::uint64_t next_id = 0;
  SourceStats stats;

  void OnRequestCompleted(libcamera::Request* request) {
    {
      std::lock_guard lock(mutex);
      completed.push_back(request);
    }
    completed_cv.notify_one();
  }
  void OnDisconnected() {
    {
      std::lock_guard lock(mutex);
      disconnected = true;
    }
    completed_cv.notify_one();
  }

  void Unmap() {
    for (auto& [buffer, planes] : mappings) {
      for (const Mapping& m : planes) munmap(m.address, m.length);
    }
    mappings.clear();
  }

  ~Impl() {
    if (running) camera->stop();
    if (camera) {
      camera->requestCompleted.disconnect(this);
      camera->disconnected.disconnect(this);
    }
    requests.clear();
    Unmap();
    if (allocator && stream) allocator->free(stream);
    allocator.reset();
    if (acquired) camera->release();
    camera.reset();
  }
};

Expected<LibcameraSourceOptions> LibcameraSourceOptions::FromUri(const SourceUri& uri) {
  if (Status s = uri.CheckKnownKeys({"width", "height", "buffers", "colour"}); !s.ok()) return s;
  LibcameraSourceOptions options;
  options.camera_id = uri.path();
  if (options.camera_id.empty()) return InvalidArgument("libcamera URI needs a camera id (see `parasight sources`)");
  auto width = uri.GetInt("width", 640);
  auto height = uri.GetInt("height", 480);
  auto buffers = uri.GetInt("buffers", 4);
  auto colour = uri.GetBool("colour", false);
  for (const Status* s : {&width.status(), &height.status(), &buffers.status(), &colour.status()}) {
    if (!s->ok()) return *s;
  }
  if (*width <= 0 || *height <= 0) return InvalidArgument("libcamera URI: width and height must be positive");
  if (*buffers < 2 || *buffers > 16) return InvalidArgument("libcamera URI: buffers must be 2..16");
  options.width = static_cast<int>(*width);
  options.height = static_cast<int>(*height);
  options.buffers = static_cast<int>(*buffers);
  options.colour = *colour;
  return options;
}

std::string LibcameraVersion() { return libcamera::CameraManager::version(); }

Expected<std::vector<LibcameraCameraInfo>> ListLibcameraCameras() {
  Status status;
  std::shared_ptr<libcamera::CameraManager> manager = SharedManager(&status);
  if (!manager) return status;
  std::vector<LibcameraCameraInfo> cameras;
  for (const auto& camera : manager->cameras()) {
    LibcameraCameraInfo info;
    info.id = camera->id();
    if (auto model = camera->properties().get(libcamera::properties::Model)) info.model = *model;
    std::unique_ptr<libcamera::CameraConfiguration> config =
        camera->generateConfiguration({libcamera::StreamRole::VideoRecording});
    if (config && !config->empty()) info.formats = DescribeFormats(config->at(0).formats());
    cameras.push_back(std::move(info));
  }
  return cameras;
}

LibcameraSource::LibcameraSource(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
LibcameraSource::~LibcameraSource() = default;

Expected<std::unique_ptr<LibcameraSource>> LibcameraSource::Open(const LibcameraSourceOptions& options,
                                                                 std::string uri) {
  if (std::string why; !options.IsValid(&why)) return InvalidArgument(why);
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  impl->uri = uri.empty() ? "libcamera:" + options.camera_id : std::move(uri);
  Status status;
  impl->manager = SharedManager(&status);
  if (!impl->manager) return status;
  impl->camera = impl->manager->get(options.camera_id);
  if (!impl->camera) {
    return NotFound("libcamera has no camera '" + options.camera_id + "' (cameras present: " +
                    CameraList(*impl->manager) + ")");
  }
  if (impl->camera->acquire() != 0) {
    return Status(StatusCode::kUnavailable, "camera " + options.camera_id + " is in use by another program");
  }
  impl->acquired = true;
  impl->configuration = impl->camera->generateConfiguration({libcamera::StreamRole::VideoRecording});
  if (!impl->configuration || impl->configuration->empty()) {
    return Unsupported("camera " + options.camera_id + " offers no video stream");
  }
  libcamera::StreamConfiguration& stream_config = impl->configuration->at(0);
  stream_config.size = libcamera::Size(static_cast<unsigned>(options.width), static_cast<unsigned>(options.height));
  stream_config.bufferCount = static_cast<unsigned>(options.buffers);
  // Prefer formats whose luma we can take without conversion.
  for (const libcamera::PixelFormat& candidate :
       {libcamera::formats::YUYV, libcamera::formats::NV12, libcamera::formats::R8,
        libcamera::formats::MJPEG, libcamera::formats::RGB888}) {
    const auto offered = stream_config.formats().pixelformats();
    if (std::find(offered.begin(), offered.end(), candidate) != offered.end()) {
      stream_config.pixelFormat = candidate;
      break;
    }
  }
  if (impl->configuration->validate() == libcamera::CameraConfiguration::Invalid) {
    return Unsupported("camera " + options.camera_id + " rejected every configuration tried");
  }
  impl->format = FromLibcamera(stream_config.pixelFormat);
  if (impl->format == PixelFormat::kUnknown) {
    return Unsupported("camera " + options.camera_id + " only offers " + stream_config.pixelFormat.toString() +
                       ", which parasight cannot decode");
  }
  if (impl->camera->configure(impl->configuration.get()) != 0) {
    return Status(StatusCode::kUnavailable, "camera " + options.camera_id + " refused its configuration");
  }
  impl->width = static_cast<int>(stream_config.size.width);
  impl->height = static_cast<int>(stream_config.size.height);
  impl->stride = stream_config.stride;
  impl->stream = stream_config.stream();
  impl->allocator = std::make_unique<libcamera::FrameBufferAllocator>(impl->camera);
  if (impl->allocator->allocate(impl->stream) < 0) {
    return Status(StatusCode::kUnavailable, "cannot allocate buffers for camera " + options.camera_id);
  }
  for (const std::unique_ptr<libcamera::FrameBuffer>& buffer : impl->allocator->buffers(impl->stream)) {
    std::vector<Impl::Mapping> planes;
    for (const libcamera::FrameBuffer::Plane& plane : buffer->planes()) {
      void* address = mmap(nullptr, plane.length + plane.offset, PROT_READ, MAP_SHARED, plane.fd.get(), 0);
      if (address == MAP_FAILED) return Status(StatusCode::kUnavailable, "cannot map a camera buffer");
      planes.push_back({address, plane.length + plane.offset});
    }
    impl->mappings[buffer.get()] = std::move(planes);
    std::unique_ptr<libcamera::Request> request = impl->camera->createRequest();
    if (!request || request->addBuffer(impl->stream, buffer.get()) != 0) {
      return Status(StatusCode::kUnavailable, "cannot create a capture request");
    }
    impl->requests.push_back(std::move(request));
  }
  impl->camera->requestCompleted.connect(impl.get(), &Impl::OnRequestCompleted);
  impl->camera->disconnected.connect(impl.get(), &Impl::OnDisconnected);
  return std::unique_ptr<LibcameraSource>(new LibcameraSource(std::move(impl)));
}

Status LibcameraSource::Start() {
  Impl& s = *impl_;
  if (s.running) return Status::Ok();
  if (s.camera->start() != 0) return Status(StatusCode::kUnavailable, "camera " + s.options.camera_id + " did not start");
  s.running = true;
  s.new_segment = true;
  s.have_sequence = false;
  ++s.stats.segments;
  for (const auto& request : s.requests) {
    if (s.camera->queueRequest(request.get()) != 0) return Status(StatusCode::kUnavailable, "cannot queue a request");
  }
  return Status::Ok();
}

Status LibcameraSource::Stop() {
  Impl& s = *impl_;
  if (!s.running) return Status::Ok();
  s.camera->stop();  // completes outstanding requests as cancelled
  s.running = false;
  std::lock_guard lock(s.mutex);
  s.completed.clear();
  for (const auto& request : s.requests) request->reuse(libcamera::Request::ReuseBuffers);
  return Status::Ok();
}

Expected<Frame> LibcameraSource::Next(std::chrono::milliseconds timeout) {
  Impl& s = *impl_;
  if (!s.running) return FailedPrecondition("Next() before Start()");
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (true) {
    libcamera::Request* request = nullptr;
    {
      std::unique_lock lock(s.mutex);
      s.completed_cv.wait_until(lock, deadline, [&] { return !s.completed.empty() || s.disconnected; });
      if (s.disconnected) {
        ++s.stats.device_lost;
        return Status(StatusCode::kDeviceLost, "camera " + s.options.camera_id + " was disconnected");
      }
      if (s.completed.empty()) return Status(StatusCode::kTimeout, "no frame within " + std::to_string(timeout.count()) + " ms");
      request = s.completed.front();
      s.completed.pop_front();
    }
    if (request->status() == libcamera::Request::RequestCancelled) continue;
    libcamera::FrameBuffer* buffer = request->findBuffer(s.stream);
    const libcamera::FrameMetadata& metadata = buffer->metadata();
    Frame frame;
    frame.sequence = metadata.sequence;
    frame.device_time = DeviceTime::FromNanoseconds(static_cast<std::int64_t>(metadata.timestamp));
    frame.received = std::chrono::steady_clock::now();
    frame.format = s.format;
    frame.width = s.width;
    frame.height = s.height;
    if (s.have_sequence && metadata.sequence > s.last_sequence + 1) {
      s.pending_dropped += metadata.sequence - s.last_sequence - 1;
      s.stats.dropped += metadata.sequence - s.last_sequence - 1;
    }
    s.have_sequence = true;
    s.last_sequence = metadata.sequence;
    Expected<DecodedImage> image = Corrupt("frame reported an error");
    if (metadata.status == libcamera::FrameMetadata::FrameSuccess) {
      // Planes of one buffer are contiguous in the dmabuf for the formats we accept.
      const auto& planes = s.mappings.at(buffer);
      const auto& described = buffer->planes();
      std::size_t used = 0;
      for (const auto& p : metadata.planes()) used += p.bytesused;
      const auto* base = static_cast<const std::uint8_t*>(planes.front().address) + described[0].offset;
      auto payload = std::make_shared<std::vector<std::uint8_t>>(base, base + used);
      DecodeOptions decode;
      decode.want_colour = s.options.colour;
      image = DecodePayload(*payload, s.format, s.width, s.height, decode,
                            s.format == PixelFormat::kMjpeg ? 0 : s.stride);
      frame.payload = std::move(payload);
      frame.payload_stride = s.format == PixelFormat::kMjpeg ? 0 : s.stride;
    }
    request->reuse(libcamera::Request::ReuseBuffers);
    s.camera->queueRequest(request);
    if (!image.ok()) {
      ++s.stats.corrupt;
      ++s.stats.dropped;
      ++s.pending_dropped;
      continue;
    }
    frame.grey = std::move(image->grey);
    frame.colour = std::move(image->colour);
    frame.id = FrameId(s.next_id++);
    frame.flags.dropped_before = s.pending_dropped;
    frame.flags.new_segment = s.new_segment;
    s.pending_dropped = 0;
    s.new_segment = false;
    ++s.stats.delivered;
    return frame;
  }
}

SourceInfo LibcameraSource::Info() const {
  SourceInfo info;
  info.uri = impl_->uri;
  info.backend = "libcamera";
  info.name = impl_->options.camera_id;
  info.format = impl_->format;
  info.width = impl_->width;
  info.height = impl_->height;
  info.live = true;
  if (impl_->configuration && !impl_->configuration->empty()) {
    info.formats = DescribeFormats(impl_->configuration->at(0).formats());
  }
  return info;
}

SourceStats LibcameraSource::Stats() const { return impl_->stats; }

bool LibcameraSourceOptions::IsValid(std::string* error) const {
  if (width > 0 && height > 0 && buffers >= 1 && buffers <= 32) return true;
  if (error) *error = "libcamera: width and height must be positive and buffers 1-32";
  return false;
}

}  // namespace parasight::capture
