// Load on the daemon's server: the pipeline's frame rate with 64 subscribers (one of which never
// reads) against 1 subscriber, alternated in the same run, and the process's memory meanwhile.
// Frames come from a recording of the synthetic camera (decoding is a copy), so the rate measures
// tracking plus publishing, not rendering.
// Usage: bench_daemon_load [--frames N] [--rounds R] [--subscribers S]

#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "parasight/common/allocation.h"
#include "parasight/capture/open_source.h"
#include "parasight/capture/recording.h"
#include "parasight/pipeline/pipeline.h"
#include "parasight/pipeline/server_publisher.h"
#include "parasight/proto/framing.h"
#include "parasight/server/server.h"

namespace {

using namespace parasight;

double ResidentMegabytes() {
  std::ifstream statm("/proc/self/statm");
  long pages = 0, resident = 0;
  statm >> pages >> resident;
  return static_cast<double>(resident) * static_cast<double>(sysconf(_SC_PAGESIZE)) / 1e6;
}


int Connect(const std::string& path) {
  const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
  sockaddr_un address{};
  address.sun_family = AF_UNIX;
  std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0) return -1;
  v1::Envelope hello;
  hello.mutable_hello()->mutable_version()->set_major(proto::kProtocolMajor);
  (void)proto::WriteEnvelope(fd, hello);
  proto::MessageDecoder decoder;
  v1::Envelope welcome;
  (void)proto::ReadEnvelope(fd, &decoder, &welcome, 5000);
  v1::Envelope subscribe;
  for (v1::Stream s : {v1::STREAM_POSES, v1::STREAM_TRACKS, v1::STREAM_MAP, v1::STREAM_STATS, v1::STREAM_EVENTS}) {
    subscribe.mutable_subscribe()->add_streams(s);
  }
  (void)proto::WriteEnvelope(fd, subscribe);
  return fd;
}

struct Result {
  double fps = 0;
  double peak_rss_mb = 0;
  std::uint64_t delivered_bytes = 0;
  std::uint64_t superseded = 0;
  std::uint64_t buffered_bytes = 0;
};

Result Run(const std::string& recording, int subscribers) {
  const std::string path = (std::filesystem::temp_directory_path() / ("parasight-load-" + std::to_string(::getpid()) + ".sock")).string();
  server::ServerOptions options;
  options.listen = {"unix:" + path};
  options.socket_activation = false;
  options.log = [](const std::string&) {};
  pipeline::MapBoard board;
  Expected<std::unique_ptr<server::Server>> server = server::Server::Start(options, nullptr, [&board] { return *board.Get(); });
  if (!server.ok()) {
    std::fprintf(stderr, "%s\n", server.status().ToString().c_str());
    std::exit(1);
  }
  std::vector<int> readers;
  int stuck = -1;
  for (int i = 0; i < subscribers; ++i) {
    const int fd = Connect(path);
    if (i == subscribers - 1 && subscribers > 1) {
      stuck = fd;  // subscribed, never reads
    } else {
      readers.push_back(fd);
    }
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  std::atomic<bool> done{false};
  std::atomic<std::uint64_t> bytes{0};
  std::thread reader([&] {
    std::vector<pollfd> fds;
    for (int fd : readers) fds.push_back({fd, POLLIN, 0});
    char buffer[65536];
    while (!done) {
      if (::poll(fds.data(), fds.size(), 50) <= 0) continue;
      for (pollfd& p : fds) {
        if ((p.revents & POLLIN) == 0) continue;
        const ssize_t n = ::read(p.fd, buffer, sizeof(buffer));
        if (n > 0) bytes += static_cast<std::uint64_t>(n);
      }
    }
  });
  Expected<std::unique_ptr<capture::FrameSource>> source = capture::OpenSource("replay:" + recording);
  pipeline::ServerPublisher publisher(server->get(), &board);
  pipeline::Pipeline pipeline(std::move(*source), {}, &publisher);
  Result result;
  const auto start = std::chrono::steady_clock::now();
  (void)pipeline.Start();
  while (!pipeline.WaitUntilFinished(std::chrono::milliseconds(50))) {
    result.peak_rss_mb = std::max(result.peak_rss_mb, ResidentMegabytes());
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  result.fps = static_cast<double>(pipeline.Stats().frames_tracked) / seconds;
  pipeline.Stop();
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  const server::ServerStats stats = (*server)->Stats();
  result.superseded = stats.superseded;
  result.buffered_bytes = stats.buffered_bytes;
  done = true;
  reader.join();
  result.delivered_bytes = bytes;
  for (int fd : readers) ::close(fd);
  if (stuck >= 0) ::close(stuck);
  return result;
}

}  // namespace

int main(int argc, char** argv) {
  parasight::RecycleLargeAllocations();  // as parasight and parasightd do: the timings are theirs
  int frames = 300, rounds = 3, subscribers = 64;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (std::strcmp(argv[i], "--frames") == 0) frames = std::atoi(argv[i + 1]);
    else if (std::strcmp(argv[i], "--rounds") == 0) rounds = std::atoi(argv[i + 1]);
    else if (std::strcmp(argv[i], "--subscribers") == 0) subscribers = std::atoi(argv[i + 1]);
  }
  const std::string recording = (std::filesystem::temp_directory_path() / ("parasight-load-" + std::to_string(::getpid()) + ".psrec")).string();
  {
    Expected<std::unique_ptr<capture::FrameSource>> camera =
        capture::OpenSource("synthetic:object?noise=0.5&shake=2&frames=" + std::to_string(frames));
    (void)(*camera)->Start();
    auto writer = capture::RecordingWriter::Create(recording, (*camera)->Info());
    while (true) {
      Expected<capture::Frame> f = (*camera)->Next(std::chrono::milliseconds(5000));
      if (!f.ok()) break;
      (void)(*writer)->Append(*f);
    }
    (void)(*writer)->Close();
  }
  std::printf("pipeline on %d recorded 640x480 frames; subscribers take poses, tracks, the map, stats and events (the mapper in lockstep)\n", frames);
  std::vector<double> ratios;
  for (int r = 0; r < rounds; ++r) {
    const Result one = Run(recording, 1);
    const Result many = Run(recording, subscribers);
    ratios.push_back(many.fps / one.fps);
    std::printf("  round %d: 1 subscriber %.1f fps (peak RSS %.0f MB); %d subscribers (one never reads) %.1f fps "
                "(peak RSS %.0f MB, %.1f MB delivered, %llu superseded, %llu bytes still buffered); ratio %.3f\n",
                r + 1, one.fps, one.peak_rss_mb, subscribers, many.fps, many.peak_rss_mb, many.delivered_bytes / 1e6,
                static_cast<unsigned long long>(many.superseded), static_cast<unsigned long long>(many.buffered_bytes),
                ratios.back());
  }
  std::sort(ratios.begin(), ratios.end());
  std::printf("median ratio (%d subscribers / 1): %.3f\n", subscribers, ratios[ratios.size() / 2]);
  std::filesystem::remove(recording);
  return 0;
}
