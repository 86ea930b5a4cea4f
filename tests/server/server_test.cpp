// The server over socketpair() and real sockets: greeting, streams, back-pressure, bad clients,
// access control.

#include <algorithm>
#include <mutex>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <netdb.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

#include "parasight/proto/framing.h"
#include "parasight/server/server.h"

#include "support/sanitizers.h"

namespace parasight::server {
namespace {

using namespace std::chrono_literals;

ServerOptions Quiet() {
  ServerOptions options;
  options.socket_activation = false;
  options.log = [](const std::string&) {};
  return options;
}

// One end of a socketpair adopted by the server; the test talks on the other.
class Peer {
 public:
  explicit Peer(Server& server) {
    int fds[2];
    EXPECT_EQ(::socketpair(AF_UNIX, SOCK_STREAM, 0, fds), 0);
    fd_ = fds[0];
    EXPECT_TRUE(server.AdoptClient(fds[1]).ok());
  }
  explicit Peer(int connected_fd) : fd_(connected_fd) {}
  ~Peer() {
    if (fd_ >= 0) ::close(fd_);
  }
  void Send(const v1::Envelope& e) { EXPECT_TRUE(proto::WriteEnvelope(fd_, e).ok()); }
  void SendRaw(const std::string& bytes) { EXPECT_EQ(::write(fd_, bytes.data(), bytes.size()), static_cast<ssize_t>(bytes.size())); }
  Status Receive(v1::Envelope* e, int timeout_ms = 3000) { return proto::ReadEnvelope(fd_, &decoder_, e, timeout_ms); }
  v1::Envelope Hello(const std::string& token = "") {
    v1::Envelope hello;
    hello.mutable_hello()->mutable_version()->set_major(proto::kProtocolMajor);
    hello.mutable_hello()->set_client_name("test");
    hello.mutable_hello()->set_token(token);
    Send(hello);
    v1::Envelope answer;
    EXPECT_TRUE(Receive(&answer).ok());
    return answer;
  }
  void Subscribe(std::initializer_list<v1::Stream> streams) {
    v1::Envelope s;
    for (v1::Stream stream : streams) s.mutable_subscribe()->add_streams(stream);
    Send(s);
  }
  int fd() const { return fd_; }

 private:
  int fd_ = -1;
  proto::MessageDecoder decoder_;
};

v1::FramePose Pose(std::uint64_t frame) {
  v1::FramePose pose;
  pose.set_frame_id(frame);
  pose.set_status(v1::POSE_TRACKING);
  return pose;
}

template <typename Predicate>
bool Eventually(Predicate p, std::chrono::milliseconds limit = 3000ms) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < end) {
    if (p()) return true;
    std::this_thread::sleep_for(5ms);
  }
  return p();
}

TEST(Server, GreetsAClientAndStreamsWhatItSubscribedTo) {
  auto options = Quiet();
  options.session_id = "session-1";
  options.map_unit = v1::MAP_UNIT_METRES;
  options.scale_source = "marker:4x4_50:7:100mm in 9 frames";
  Expected<std::unique_ptr<Server>> server = Server::Start(options);
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  Peer peer(**server);
  const v1::Envelope welcome = peer.Hello();
  ASSERT_TRUE(welcome.has_welcome()) << welcome.DebugString();
  EXPECT_EQ(welcome.welcome().session_id(), "session-1");
  EXPECT_EQ(welcome.welcome().map_unit(), v1::MAP_UNIT_METRES);
  EXPECT_EQ(welcome.welcome().scale_source(), "marker:4x4_50:7:100mm in 9 frames");
  peer.Subscribe({v1::STREAM_POSES});
  ASSERT_TRUE(Eventually([&] { return (*server)->Stats().clients == 1; }));
  std::this_thread::sleep_for(50ms);  // the subscription is processed
  std::atomic<std::uint64_t> last{0};
  std::atomic<int> received{0};
  std::atomic<bool> in_order{true};
  std::thread reader([&] {
    v1::Envelope e;
    while (peer.Receive(&e, 1000).ok()) {
      if (!e.has_frame_pose()) continue;
      if (e.frame_pose().frame_id() != static_cast<std::uint64_t>(received.load())) in_order = false;
      last = e.frame_pose().frame_id();
      ++received;
      if (last == 99) break;
    }
  });
  // Published in one burst, faster than the server thread wakes (but within the 120 messages the
  // inbox holds): a client that keeps up still gets every pose, in order.
  for (std::uint64_t i = 0; i <= 99; ++i) (*server)->PublishPose(Pose(i));
  reader.join();
  EXPECT_EQ(last.load(), 99u);
  EXPECT_EQ(received.load(), 100);
  EXPECT_TRUE(in_order.load());
  EXPECT_EQ((*server)->Stats().superseded, 0u);
  // Tracks were not subscribed: none arrive.
  (*server)->PublishTracks(v1::TrackBatch());
  v1::Envelope e;
  EXPECT_EQ(peer.Receive(&e, 200).code(), StatusCode::kTimeout);
}

TEST(Server, ADecimatingSubscriberGetsEveryNthTrackBatchWithTheEventsOfTheSkippedOnes) {
  Expected<std::unique_ptr<Server>> server = Server::Start(Quiet());
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  Peer peer(**server);
  ASSERT_TRUE(peer.Hello().has_welcome());
  v1::Envelope subscribe;
  subscribe.mutable_subscribe()->add_streams(v1::STREAM_TRACKS);
  subscribe.mutable_subscribe()->set_decimation(3);
  peer.Send(subscribe);
  ASSERT_TRUE(Eventually([&] { return (*server)->Stats().clients == 1; }));
  std::this_thread::sleep_for(50ms);  // the subscription is processed
  // Batch f: feature 100 + f born, feature f lost, feature 50 + f resumed.
  for (std::uint64_t f = 0; f < 6; ++f) {
    v1::TrackBatch batch;
    batch.set_frame_id(f);
    batch.add_born(100 + f);
    batch.add_lost(f);
    batch.add_resumed(50 + f);
    (*server)->PublishTracks(batch);
    std::this_thread::sleep_for(20ms);  // one batch per pass of the loop, as frames come
  }
  std::vector<v1::TrackBatch> received;
  v1::Envelope e;
  while (received.size() < 2 && peer.Receive(&e, 1000).ok()) {
    if (e.has_track_batch()) received.push_back(e.track_batch());
  }
  ASSERT_EQ(received.size(), 2u);
  EXPECT_EQ(received[0].frame_id(), 0u);
  EXPECT_EQ(received[1].frame_id(), 3u);
  // Frames 1 and 2 were skipped: their events come with frame 3, oldest first.
  EXPECT_THAT(received[0].lost(), ::testing::ElementsAre(0u));
  EXPECT_THAT(received[1].lost(), ::testing::ElementsAre(1u, 2u, 3u));
  EXPECT_THAT(received[1].born(), ::testing::ElementsAre(101u, 102u, 103u));
  EXPECT_THAT(received[1].resumed(), ::testing::ElementsAre(51u, 52u, 53u));
  EXPECT_EQ(peer.Receive(&e, 200).code(), StatusCode::kTimeout);  // frames 4 and 5 are skipped
}

TEST(Server, AServerWithoutItsOwnThreadAnswersOnlyWhenTheCallerTurnsItsLoop) {
  auto options = Quiet();
  options.own_thread = false;
  Expected<std::unique_ptr<Server>> server = Server::Start(options);
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  Peer peer(**server);
  v1::Envelope hello;
  hello.mutable_hello()->mutable_version()->set_major(proto::kProtocolMajor);
  hello.mutable_hello()->set_client_name("test");
  peer.Send(hello);
  v1::Envelope answer;
  EXPECT_FALSE(peer.Receive(&answer, 100).ok()) << "nothing turned the loop, yet it answered";
  int events = 0;
  for (int turn = 0; turn < 8; ++turn) events += (*server)->RunOnce(10);
  EXPECT_GT(events, 0);
  ASSERT_TRUE(peer.Receive(&answer, 1000).ok());
  EXPECT_TRUE(answer.has_welcome());
  EXPECT_EQ((*server)->Stats().clients, 1u);
}

TEST(Server, AClientThatSendsGarbageIsRefusedAloneAndOthersCarryOn) {
  Expected<std::unique_ptr<Server>> server = Server::Start(Quiet());
  ASSERT_TRUE(server.ok());
  Peer good(**server), bad(**server), huge(**server), early(**server);
  ASSERT_TRUE(good.Hello().has_welcome());
  good.Subscribe({v1::STREAM_POSES});
  ASSERT_TRUE(bad.Hello().has_welcome());
  bad.SendRaw(std::string("\x05\xff\xff\xff\xff\xff", 6));
  v1::Envelope e;
  ASSERT_TRUE(bad.Receive(&e).ok());
  ASSERT_TRUE(e.has_error());
  EXPECT_EQ(e.error().code(), v1::ERROR_MALFORMED);
  EXPECT_EQ(bad.Receive(&e).code(), StatusCode::kEndOfStream);  // and disconnected

  huge.SendRaw(std::string("\xff\xff\xff\x7f", 4));  // a 268 MB length prefix
  ASSERT_TRUE(huge.Receive(&e).ok());
  EXPECT_EQ(e.error().code(), v1::ERROR_MESSAGE_TOO_LARGE);
  EXPECT_EQ(huge.Receive(&e).code(), StatusCode::kEndOfStream);

  early.Subscribe({v1::STREAM_POSES});  // before hello
  ASSERT_TRUE(early.Receive(&e).ok());
  EXPECT_EQ(e.error().code(), v1::ERROR_PROTOCOL);

  std::this_thread::sleep_for(50ms);
  (*server)->PublishPose(Pose(42));
  ASSERT_TRUE(good.Receive(&e).ok());
  EXPECT_EQ(e.frame_pose().frame_id(), 42u);
  EXPECT_EQ((*server)->Stats().refused, 3u);
}

TEST(Server, AClientThatNeverReadsNeitherBlocksPublishingNorGrowsWithoutBound) {
  auto options = Quiet();
  options.max_buffered_bytes_per_client = 64 * 1024;
  Expected<std::unique_ptr<Server>> server = Server::Start(options, nullptr, [] {
    v1::MapSnapshot s;
    return s;
  });
  ASSERT_TRUE(server.ok());
  Peer stuck(**server);
  ASSERT_TRUE(stuck.Hello().has_welcome());
  stuck.Subscribe({v1::STREAM_POSES, v1::STREAM_TRACKS, v1::STREAM_MAP, v1::STREAM_EVENTS});
  std::this_thread::sleep_for(50ms);
  v1::TrackBatch tracks;
  for (int i = 0; i < 300; ++i) tracks.add_points()->set_feature_id(static_cast<std::uint64_t>(i));
  const auto start = std::chrono::steady_clock::now();
  for (std::uint64_t i = 0; i < 20000; ++i) {
    (*server)->PublishPose(Pose(i));
    tracks.set_frame_id(i);
    (*server)->PublishTracks(tracks);
    if (i % 10 == 0) {
      v1::MapDelta delta;
      delta.set_base_version(i / 10);
      delta.set_version(i / 10 + 1);
      for (int p = 0; p < 20; ++p) delta.add_points_added()->set_point_id(i * 100 + static_cast<std::uint64_t>(p));
      (*server)->PublishMapDelta(delta);
    }
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  // A publisher blocked by the stuck client would never finish; 5 s is ample for 20000 frames at
  // full speed, and AddressSanitizer makes every allocation several times dearer (5.2 s seen).
#if PARASIGHT_ASAN
  EXPECT_LT(seconds, 20.0);
#else
  EXPECT_LT(seconds, 5.0);
#endif
  std::this_thread::sleep_for(200ms);
  const ServerStats stats = (*server)->Stats();
  // Output buffer limit plus one pending pose, one pending batch and one map delta.
  EXPECT_LT(stats.buffered_bytes, 64u * 1024 + 64 * 1024);
  EXPECT_GT(stats.superseded, 1000u);
}

TEST(Server, ASubscriberThatFellBehindOnTheMapGetsASnapshotThenDeltasAgain) {
  auto options = Quiet();
  options.max_buffered_bytes_per_client = 16 * 1024;
  std::atomic<std::uint64_t> version{0};
  Expected<std::unique_ptr<Server>> server = Server::Start(options, nullptr, [&] {
    v1::MapSnapshot s;
    s.set_version(version.load());
    return s;
  });
  ASSERT_TRUE(server.ok());
  Peer slow(**server);
  ASSERT_TRUE(slow.Hello().has_welcome());
  slow.Subscribe({v1::STREAM_MAP});
  v1::Envelope e;
  ASSERT_TRUE(slow.Receive(&e).ok());
  ASSERT_TRUE(e.has_map_snapshot());  // a new map subscriber starts from a snapshot
  EXPECT_EQ(e.map_snapshot().version(), 0u);
  // Publish far more than the socket and the buffer hold while the client does not read.
  for (std::uint64_t v = 0; v < 3000; ++v) {
    v1::MapDelta delta;
    delta.set_base_version(v);
    delta.set_version(v + 1);
    for (int p = 0; p < 50; ++p) delta.add_points_added()->set_point_id(v * 100 + static_cast<std::uint64_t>(p));
    version = v + 1;
    (*server)->PublishMapDelta(delta);
  }
  // Reading now: every delta must apply to the version the client holds, and it ends current.
  std::uint64_t held = 0;
  int snapshots = 0;
  while (held < 3000 && slow.Receive(&e, 3000).ok()) {
    if (e.has_map_snapshot()) {
      held = e.map_snapshot().version();
      ++snapshots;
    } else if (e.has_map_delta()) {
      ASSERT_EQ(e.map_delta().base_version(), held);
      held = e.map_delta().version();
    }
  }
  EXPECT_EQ(held, 3000u);
  EXPECT_GE(snapshots, 1);
}

TEST(Server, ALargeMapDeltaWaitingInTheBufferCostsASubscriberNoPoses) {
  Expected<std::unique_ptr<Server>> server = Server::Start(Quiet(), nullptr, [] { return v1::MapSnapshot(); });
  ASSERT_TRUE(server.ok());
  Peer peer(**server);
  ASSERT_TRUE(peer.Hello().has_welcome());
  peer.Subscribe({v1::STREAM_POSES, v1::STREAM_MAP});
  ASSERT_TRUE(Eventually([&] { return (*server)->Stats().snapshots_sent == 1; }));
  // A delta four times the lossless budget, which the client has not read yet when the poses come.
  v1::MapDelta delta;
  delta.set_base_version(0);
  delta.set_version(1);
  for (int p = 0; p < 80000; ++p) {
    v1::MapPoint* point = delta.add_points_added();
    point->set_point_id(static_cast<std::uint64_t>(p));
    point->mutable_position()->set_x(p);
  }
  ASSERT_GT(delta.ByteSizeLong(), 4 * ServerOptions().lossless_buffer_bytes);
  (*server)->PublishMapDelta(delta);
  ASSERT_TRUE(Eventually([&] { return (*server)->Stats().bytes_sent > 64 * 1024; }));  // the delta is in its buffer
  for (std::uint64_t i = 0; i < 50; ++i) (*server)->PublishPose(Pose(i));
  std::this_thread::sleep_for(100ms);
  std::vector<std::uint64_t> poses;
  bool got_delta = false;
  v1::Envelope e;
  while (poses.size() < 50 && peer.Receive(&e, 2000).ok()) {
    if (e.has_map_delta()) got_delta = true;
    if (e.has_frame_pose()) poses.push_back(e.frame_pose().frame_id());
  }
  EXPECT_TRUE(got_delta);
  ASSERT_EQ(poses.size(), 50u);
  for (std::uint64_t i = 0; i < 50; ++i) EXPECT_EQ(poses[i], i);
  EXPECT_EQ((*server)->Stats().superseded, 0u);
}

v1::Preview PreviewOf(std::size_t bytes, std::uint64_t frame) {
  v1::Preview p;
  p.set_frame_id(frame);
  p.set_jpeg(std::string(bytes, 'j'));
  return p;
}

TEST(Server, PreviewsAreWantedOnlyWhileAClientSubscribesToThem) {
  Expected<std::unique_ptr<Server>> server = Server::Start(Quiet());
  ASSERT_TRUE(server.ok());
  EXPECT_FALSE((*server)->WantsPreviews());
  {
    Peer peer(**server);
    ASSERT_TRUE(peer.Hello().has_welcome());
    peer.Subscribe({v1::STREAM_PREVIEW});
    EXPECT_TRUE(Eventually([&] {
      (*server)->PublishStats(v1::Stats());  // the loop recounts when it drains its inbox
      return (*server)->WantsPreviews();
    }));
  }
  EXPECT_TRUE(Eventually([&] {
    (*server)->PublishStats(v1::Stats());
    return !(*server)->WantsPreviews();
  }));
}

TEST(Server, APreviewSubscriberGetsNoMoreBytesPerSecondThanItsLimit) {
  auto options = Quiet();
  options.max_preview_bytes_per_second = 20000;
  Expected<std::unique_ptr<Server>> server = Server::Start(options);
  ASSERT_TRUE(server.ok());
  Peer peer(**server);
  ASSERT_TRUE(peer.Hello().has_welcome());
  peer.Subscribe({v1::STREAM_PREVIEW});
  ASSERT_TRUE(Eventually([&] {
    (*server)->PublishStats(v1::Stats());
    return (*server)->WantsPreviews();
  }));
  // 4000-byte previews at 100 per second (400 KB/s offered) for one second.
  const auto start = std::chrono::steady_clock::now();
  for (std::uint64_t i = 0; i < 100; ++i) {
    (*server)->PublishPreview(PreviewOf(4000, i));
    std::this_thread::sleep_for(10ms);
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::size_t received = 0, bytes = 0;
  v1::Envelope e;
  while (peer.Receive(&e, 200).ok()) {
    if (!e.has_preview()) continue;
    ++received;
    bytes += e.preview().jpeg().size();
  }
  EXPECT_GT(received, 0u);
  // The bucket is one second deep and starts empty: at most rate x elapsed.
  EXPECT_LE(static_cast<double>(bytes), 20000.0 * seconds + 4000.0) << received << " previews in " << seconds << " s";
  EXPECT_GT((*server)->Stats().previews_dropped, 50u);
}

TEST(Server, APreviewIsTheFirstThingASlowClientLoses) {
  auto options = Quiet();
  options.max_preview_bytes_per_second = 1u << 30;  // only the busy buffer can hold it back
  Expected<std::unique_ptr<Server>> server = Server::Start(options);
  ASSERT_TRUE(server.ok());
  Peer peer(**server);
  ASSERT_TRUE(peer.Hello().has_welcome());
  peer.Subscribe({v1::STREAM_PREVIEW, v1::STREAM_TRACKS});
  ASSERT_TRUE(Eventually([&] {
    (*server)->PublishStats(v1::Stats());
    return (*server)->WantsPreviews();
  }));
  // The client does not read: large track batches fill the socket and then the server's buffer.
  for (std::uint64_t i = 0; i < 200; ++i) {
    v1::TrackBatch batch;
    batch.set_frame_id(i);
    for (int k = 0; k < 500; ++k) batch.add_points()->set_feature_id(static_cast<std::uint64_t>(k));
    (*server)->PublishTracks(batch);
  }
  ASSERT_TRUE(Eventually([&] { return (*server)->Stats().buffered_bytes > 0; }));
  const std::uint64_t dropped = (*server)->Stats().previews_dropped;
  (*server)->PublishPreview(PreviewOf(1000, 7));
  EXPECT_TRUE(Eventually([&] { return (*server)->Stats().previews_dropped > dropped; }));
}

TEST(Server, ControlRequestsAreAnsweredWithTheirRequestId) {
  Expected<std::unique_ptr<Server>> server = Server::Start(
      Quiet(),
      [](const v1::ControlRequest& request, v1::Error* error) {
        v1::ControlReply reply;
        if (request.has_export_()) {
          error->set_code(v1::ERROR_UNAVAILABLE);
          error->set_message("no map yet");
        } else {
          reply.mutable_session()->set_running(true);
        }
        return reply;
      });
  ASSERT_TRUE(server.ok());
  Peer peer(**server);
  ASSERT_TRUE(peer.Hello().has_welcome());
  v1::Envelope request;
  request.mutable_control_request()->set_request_id(7);
  request.mutable_control_request()->mutable_stop_session();
  peer.Send(request);
  v1::Envelope e;
  ASSERT_TRUE(peer.Receive(&e).ok());
  ASSERT_TRUE(e.has_control_reply());
  EXPECT_EQ(e.control_reply().request_id(), 7u);
  request.mutable_control_request()->set_request_id(8);
  request.mutable_control_request()->mutable_export_()->set_format(v1::EXPORT_PLY);
  peer.Send(request);
  ASSERT_TRUE(peer.Receive(&e).ok());
  ASSERT_TRUE(e.has_error());
  EXPECT_EQ(e.error().request_id(), 8u);
  EXPECT_EQ(e.error().code(), v1::ERROR_UNAVAILABLE);
}

int ConnectUnix(const std::string& path) {
  const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
  sockaddr_un address{};
  address.sun_family = AF_UNIX;
  std::strncpy(address.sun_path, path.c_str(), sizeof(address.sun_path) - 1);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

int ConnectTcp(const std::string& host, const std::string& port) {
  addrinfo hints{};
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  if (::getaddrinfo(host.c_str(), port.c_str(), &hints, &found) != 0) return -1;
  const int fd = ::socket(found->ai_family, SOCK_STREAM, 0);
  const int ok = ::connect(fd, found->ai_addr, found->ai_addrlen);
  ::freeaddrinfo(found);
  if (ok != 0) {
    ::close(fd);
    return -1;
  }
  return fd;
}

// A Unix socket path of this test process, under the temporary directory.
std::string TempSocketPath(const std::string& tag) {
  return (std::filesystem::temp_directory_path() / ("parasight-" + tag + "-" + std::to_string(::getpid()) + ".sock")).string();
}

TEST(Server, TheUnixSocketGetsItsModeAndServesClients) {
  const std::string path = TempSocketPath("test");
  auto options = Quiet();
  options.listen = {"unix:" + path};
  options.unix_mode = 0600;
  {
    Expected<std::unique_ptr<Server>> server = Server::Start(options);
    ASSERT_TRUE(server.ok()) << server.status().ToString();
    struct stat info{};
    ASSERT_EQ(::stat(path.c_str(), &info), 0);
    EXPECT_TRUE(S_ISSOCK(info.st_mode));
    EXPECT_EQ(info.st_mode & 0777, 0600u);
    Peer peer(ConnectUnix(path));
    ASSERT_GE(peer.fd(), 0);
    EXPECT_TRUE(peer.Hello().has_welcome());
  }
  EXPECT_FALSE(std::filesystem::exists(path));  // removed when the server stops
  // A path that is not a socket is never replaced.
  const std::string file = path + ".txt";
  { std::ofstream(file) << "data"; }
  options.listen = {"unix:" + file};
  EXPECT_FALSE(Server::Start(options).ok());
  std::filesystem::remove(file);
}

TEST(Server, ASecondServerRefusesALiveUnixSocketAndLeavesItToTheFirst) {
  const std::string path = TempSocketPath("live");
  auto options = Quiet();
  options.listen = {"unix:" + path};
  Expected<std::unique_ptr<Server>> first = Server::Start(options);
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  {
    Expected<std::unique_ptr<Server>> second = Server::Start(options);
    ASSERT_FALSE(second.ok());
    EXPECT_NE(second.status().message().find("another server is listening"), std::string::npos)
        << second.status().message();
  }
  // The refused second server removed nothing: the first still answers on its path.
  Peer peer(ConnectUnix(path));
  ASSERT_GE(peer.fd(), 0);
  EXPECT_TRUE(peer.Hello().has_welcome());
  first->reset();
  EXPECT_FALSE(std::filesystem::exists(path));
}

TEST(Server, AServerRemovesOnlyTheUnixSocketItCreated) {
  const std::string path = TempSocketPath("own");
  auto options = Quiet();
  options.listen = {"unix:" + path};
  Expected<std::unique_ptr<Server>> first = Server::Start(options);
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  // Someone removes the path and another server binds it anew (a new inode).
  std::filesystem::remove(path);
  Expected<std::unique_ptr<Server>> second = Server::Start(options);
  ASSERT_TRUE(second.ok()) << second.status().ToString();
  first->reset();  // must not delete the second server's socket
  Peer peer(ConnectUnix(path));
  ASSERT_GE(peer.fd(), 0);
  EXPECT_TRUE(peer.Hello().has_welcome());
}

TEST(Server, ListenAddressesAreCheckedByName) {
  auto options = Quiet();
  options.token = "s3cret-token";
  options.listen = {"tcp:127.0.0.1:99999"};
  Expected<std::unique_ptr<Server>> wrapped = Server::Start(options);
  ASSERT_FALSE(wrapped.ok());
  EXPECT_EQ(wrapped.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(wrapped.status().message().find("0 to 65535"), std::string::npos) << wrapped.status().message();
  options.listen = {"tcp:127.0.0.1:http"};
  EXPECT_EQ(Server::Start(options).status().code(), StatusCode::kInvalidArgument);
  options.listen = {"unix:"};
  Expected<std::unique_ptr<Server>> empty = Server::Start(options);
  ASSERT_FALSE(empty.ok());
  EXPECT_NE(empty.status().message().find("needs a path"), std::string::npos) << empty.status().message();
}

TEST(Server, TcpNeedsATokenAndRefusesAClientWithoutTheRightOne) {
  auto options = Quiet();
  options.listen = {"tcp:127.0.0.1:0"};
  EXPECT_EQ(Server::Start(options).status().code(), StatusCode::kInvalidArgument);  // no token configured
  options.token = "s3cret-token";
  Expected<std::unique_ptr<Server>> server = Server::Start(options);
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  const std::string address = (*server)->listening().front();
  const std::string port = address.substr(address.rfind(':') + 1);
  Peer wrong(ConnectTcp("127.0.0.1", port));
  ASSERT_GE(wrong.fd(), 0);
  const v1::Envelope refused = wrong.Hello("guess");
  ASSERT_TRUE(refused.has_error());
  EXPECT_EQ(refused.error().code(), v1::ERROR_UNAUTHENTICATED);
  Peer right(ConnectTcp("127.0.0.1", port));
  EXPECT_TRUE(right.Hello("s3cret-token").has_welcome());
}

std::string Varint(std::uint64_t v) {
  std::string out;
  while (v >= 0x80) {
    out.push_back(static_cast<char>((v & 0x7f) | 0x80));
    v >>= 7;
  }
  out.push_back(static_cast<char>(v));
  return out;
}

TEST(Server, BeforeHelloOnlySmallMessagesAreReadAndAfterItTheFullLimitHolds) {
  Expected<std::unique_ptr<Server>> server = Server::Start(Quiet());
  ASSERT_TRUE(server.ok());
  Peer stranger(**server), greeted(**server);
  // 100 KiB announced by a connection that has not said hello: refused at the prefix, unread.
  stranger.SendRaw(Varint(100u << 10) + std::string(1000, 'x'));
  v1::Envelope e;
  ASSERT_TRUE(stranger.Receive(&e).ok());
  EXPECT_EQ(e.error().code(), v1::ERROR_MESSAGE_TOO_LARGE) << e.error().message();
  EXPECT_EQ(stranger.Receive(&e).code(), StatusCode::kEndOfStream);
  // After hello the same size is within the limit: read whole, then refused only as malformed.
  ASSERT_TRUE(greeted.Hello().has_welcome());
  greeted.SendRaw(Varint(100u << 10) + std::string(100u << 10, '\xff'));
  ASSERT_TRUE(greeted.Receive(&e).ok());
  EXPECT_EQ(e.error().code(), v1::ERROR_MALFORMED) << e.error().message();
}

TEST(Server, AConnectionThatNeverSaysHelloIsRefusedAtTheHandshakeDeadline) {
  auto options = Quiet();
  options.handshake_timeout_s = 0.3;
  Expected<std::unique_ptr<Server>> server = Server::Start(options);
  ASSERT_TRUE(server.ok());
  Peer silent(**server), greeted(**server);
  ASSERT_TRUE(greeted.Hello().has_welcome());
  greeted.Subscribe({v1::STREAM_POSES});
  const auto start = std::chrono::steady_clock::now();
  v1::Envelope e;
  ASSERT_TRUE(silent.Receive(&e).ok());
  EXPECT_EQ(e.error().code(), v1::ERROR_PROTOCOL);
  EXPECT_NE(e.error().message().find("no hello within"), std::string::npos) << e.error().message();
  EXPECT_GE(std::chrono::steady_clock::now() - start, 250ms);
  EXPECT_EQ(silent.Receive(&e).code(), StatusCode::kEndOfStream);
  // The greeted client stays.
  (*server)->PublishPose(Pose(7));
  ASSERT_TRUE(greeted.Receive(&e).ok());
  EXPECT_EQ(e.frame_pose().frame_id(), 7u);
}

TEST(Server, ConnectionsBeyondMaxClientsAreClosedAtOnceAndCounted) {
  auto options = Quiet();
  options.max_clients = 2;
  std::vector<std::string> log;
  std::mutex log_mutex;
  options.log = [&](const std::string& line) {
    std::lock_guard lock(log_mutex);
    log.push_back(line);
  };
  Expected<std::unique_ptr<Server>> server = Server::Start(options);
  ASSERT_TRUE(server.ok());
  Peer first(**server), second(**server);
  ASSERT_TRUE(first.Hello().has_welcome());
  ASSERT_TRUE(second.Hello().has_welcome());
  Peer third(**server);
  v1::Envelope e;
  EXPECT_EQ(third.Receive(&e).code(), StatusCode::kEndOfStream);
  EXPECT_EQ((*server)->Stats().over_capacity, 1u);
  EXPECT_EQ((*server)->Stats().clients, 2u);
  std::lock_guard lock(log_mutex);
  EXPECT_TRUE(std::any_of(log.begin(), log.end(), [](const std::string& l) { return l.find("max_clients") != std::string::npos; }));
}

TEST(Server, ImpossibleConnectionLimitsAreRefusedAtStart) {
  auto options = Quiet();
  options.max_clients = 0;
  EXPECT_EQ(Server::Start(options).status().code(), StatusCode::kInvalidArgument);
  options = Quiet();
  options.handshake_timeout_s = 0;
  EXPECT_EQ(Server::Start(options).status().code(), StatusCode::kInvalidArgument);
  options = Quiet();
  options.max_hello_bytes = options.max_message_bytes + 1;
  EXPECT_EQ(Server::Start(options).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace parasight::server
