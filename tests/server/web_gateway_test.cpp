// The http: listener over real TCP sockets, spoken to by a minimal WebSocket client written here
// (RFC 6455: the handshake, masked client frames, fragmentation, close): the same protocol as a
// socket client, the token off loopback, text frames refused, static files confined to the root.

#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <optional>
#include <random>
#include <thread>

#include "parasight/proto/framing.h"
#include "parasight/server/server.h"
#include "parasight/server/web_gateway.h"

namespace parasight::server {
namespace {

using namespace std::chrono_literals;

ServerOptions Quiet(const std::string& listen) {
  ServerOptions options;
  options.socket_activation = false;
  options.listen = {listen};
  options.log = [](const std::string&) {};
  return options;
}

int PortOf(const Server& server) {
  for (const std::string& a : server.listening()) {
    if (a.rfind("http:", 0) == 0) return std::stoi(a.substr(a.rfind(':') + 1));
  }
  return -1;
}

int ConnectTcp(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in to{};
  to.sin_family = AF_INET;
  to.sin_port = htons(static_cast<std::uint16_t>(port));
  to.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  EXPECT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&to), sizeof(to)), 0);
  return fd;
}

// Reads whatever arrives within `timeout_ms` (until `enough` says so or the peer closes).
template <typename Enough>
std::string ReadUntil(int fd, Enough enough, int timeout_ms = 3000) {
  std::string got;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (!enough(got) && std::chrono::steady_clock::now() < deadline) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 50) <= 0) continue;
    char buffer[4096];
    const ssize_t n = ::read(fd, buffer, sizeof(buffer));
    if (n <= 0) break;
    got.append(buffer, static_cast<std::size_t>(n));
  }
  return got;
}

std::string HttpGet(int port, const std::string& path) {
  const int fd = ConnectTcp(port);
  const std::string request = "GET " + path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
  EXPECT_EQ(::write(fd, request.data(), request.size()), static_cast<ssize_t>(request.size()));
  std::string response = ReadUntil(fd, [](const std::string&) { return false; }, 2000);
  ::close(fd);
  return response;
}

struct Frame {
  int opcode = -1;
  bool fin = false;
  std::string payload;
};

class WebSocketClient {
 public:
  WebSocketClient(int port, const std::string& protocol = "parasight.v1") : fd_(ConnectTcp(port)) {
    std::string request =
        "GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n";
    if (!protocol.empty()) request += "Sec-WebSocket-Protocol: " + protocol + "\r\n";
    request += "\r\n";
    EXPECT_EQ(::write(fd_, request.data(), request.size()), static_cast<ssize_t>(request.size()));
    buffer_ = ReadUntil(fd_, [](const std::string& s) { return s.find("\r\n\r\n") != std::string::npos; });
    const auto end = buffer_.find("\r\n\r\n");
    handshake_ = buffer_.substr(0, end);
    buffer_ = end == std::string::npos ? std::string() : buffer_.substr(end + 4);
  }
  ~WebSocketClient() { ::close(fd_); }
  const std::string& handshake() const { return handshake_; }

  // One client frame (always masked, as RFC 6455 requires of clients).
  void SendFrame(int opcode, const std::string& payload, bool fin = true) {
    std::string f;
    f.push_back(static_cast<char>((fin ? 0x80 : 0) | opcode));
    if (payload.size() < 126) {
      f.push_back(static_cast<char>(0x80 | payload.size()));
    } else if (payload.size() < 65536) {
      f.push_back(static_cast<char>(0x80 | 126));
      f.push_back(static_cast<char>(payload.size() >> 8));
      f.push_back(static_cast<char>(payload.size() & 0xff));
    } else {
      f.push_back(static_cast<char>(0x80 | 127));
      for (int i = 7; i >= 0; --i) f.push_back(static_cast<char>((payload.size() >> (8 * i)) & 0xff));
    }
    const unsigned char mask[4] = {0x12, 0x34, 0x56, 0x78};
    f.append(reinterpret_cast<const char*>(mask), 4);
    for (std::size_t i = 0; i < payload.size(); ++i) f.push_back(static_cast<char>(payload[i] ^ mask[i % 4]));
    EXPECT_EQ(::write(fd_, f.data(), f.size()), static_cast<ssize_t>(f.size()));
  }
  void Send(const v1::Envelope& e) { SendFrame(0x2, e.SerializeAsString()); }
  void Hello(const std::string& token = "") {
    v1::Envelope hello;
    hello.mutable_hello()->mutable_version()->set_major(proto::kProtocolMajor);
    hello.mutable_hello()->set_client_name("web gateway test");
    hello.mutable_hello()->set_token(token);
    Send(hello);
  }

  // The next server frame (unmasked), or nullopt on timeout or close of the connection.
  std::optional<Frame> ReadFrame(int timeout_ms = 3000) {
    auto whole = [](const std::string& b) -> std::size_t {  // bytes of the first frame, 0 if incomplete
      if (b.size() < 2) return 0;
      std::size_t length = static_cast<unsigned char>(b[1]) & 0x7f, at = 2;
      if (length == 126) {
        if (b.size() < 4) return 0;
        length = (static_cast<std::size_t>(static_cast<unsigned char>(b[2])) << 8) | static_cast<unsigned char>(b[3]);
        at = 4;
      } else if (length == 127) {
        if (b.size() < 10) return 0;
        length = 0;
        for (int i = 0; i < 8; ++i) length = (length << 8) | static_cast<unsigned char>(b[2 + i]);
        at = 10;
      }
      return b.size() >= at + length ? at + length : 0;
    };
    if (whole(buffer_) == 0) buffer_ += ReadUntil(fd_, [&](const std::string& s) { return whole(buffer_ + s) != 0; }, timeout_ms);
    const std::size_t size = whole(buffer_);
    if (size == 0) return std::nullopt;
    Frame f;
    f.fin = (buffer_[0] & 0x80) != 0;
    f.opcode = buffer_[0] & 0x0f;
    const std::size_t length7 = static_cast<unsigned char>(buffer_[1]) & 0x7f;
    const std::size_t header = length7 == 126 ? 4 : length7 == 127 ? 10 : 2;
    f.payload = buffer_.substr(header, size - header);
    buffer_.erase(0, size);
    return f;
  }
  // The next protocol message (binary frames), skipping nothing else.
  std::optional<v1::Envelope> Receive(int timeout_ms = 3000) {
    std::optional<Frame> f = ReadFrame(timeout_ms);
    if (!f || f->opcode != 0x2) return std::nullopt;
    v1::Envelope e;
    if (!e.ParseFromString(f->payload)) return std::nullopt;
    return e;
  }

 private:
  int fd_;
  std::string handshake_;
  std::string buffer_;
};

TEST(WebGateway, AnswersTheWebSocketHandshakeWithTheParasightSubprotocol) {
  auto server = Server::Start(Quiet("http:127.0.0.1:0"));
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  WebSocketClient client(PortOf(**server));
  EXPECT_NE(client.handshake().find("HTTP/1.1 101"), std::string::npos) << client.handshake();
  // base64(SHA-1(key + the RFC's GUID)) for the RFC's sample key.
  EXPECT_NE(client.handshake().find("s3pPLMBiTxaQ9kYGzzhZRbK+xOo="), std::string::npos) << client.handshake();
  EXPECT_NE(client.handshake().find("parasight.v1"), std::string::npos) << client.handshake();
}

TEST(WebGateway, ABrowserSpeaksTheSameProtocolAsASocketClient) {
  auto server = Server::Start(Quiet("http:127.0.0.1:0"));
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  WebSocketClient client(PortOf(**server));
  client.Hello();  // loopback: no token needed
  std::optional<v1::Envelope> welcome = client.Receive();
  ASSERT_TRUE(welcome && welcome->has_welcome());
  v1::Envelope subscribe;
  subscribe.mutable_subscribe()->add_streams(v1::STREAM_POSES);
  client.Send(subscribe);
  // Subscribing is asynchronous: publish until a pose arrives.
  std::optional<v1::Envelope> got;
  for (int i = 0; i < 50 && !got; ++i) {
    v1::FramePose pose;
    pose.set_frame_id(static_cast<std::uint64_t>(100 + i));
    pose.set_status(v1::POSE_TRACKING);
    (*server)->PublishPose(pose);
    got = client.Receive(100);
  }
  ASSERT_TRUE(got && got->has_frame_pose());
  EXPECT_GE(got->frame_pose().frame_id(), 100u);
}

TEST(WebGateway, AMessageFragmentedAcrossFramesArrivesWhole) {
  auto server = Server::Start(Quiet("http:127.0.0.1:0"));
  ASSERT_TRUE(server.ok());
  WebSocketClient client(PortOf(**server));
  v1::Envelope hello;
  hello.mutable_hello()->mutable_version()->set_major(proto::kProtocolMajor);
  hello.mutable_hello()->set_client_name(std::string(250, 'x'));
  const std::string bytes = hello.SerializeAsString();
  client.SendFrame(0x2, bytes.substr(0, 100), false);
  client.SendFrame(0x0, bytes.substr(100, 100), false);
  client.SendFrame(0x0, bytes.substr(200), true);
  std::optional<Frame> f = client.ReadFrame();
  ASSERT_TRUE(f.has_value());
  ASSERT_EQ(f->opcode, 0x2) << f->payload.size();
  v1::Envelope welcome;
  ASSERT_TRUE(welcome.ParseFromString(f->payload));
  EXPECT_TRUE(welcome.has_welcome()) << welcome.DebugString();
}

TEST(WebGateway, ATextFrameClosesTheWebSocketWithUnacceptableData) {
  auto server = Server::Start(Quiet("http:127.0.0.1:0"));
  ASSERT_TRUE(server.ok());
  WebSocketClient client(PortOf(**server));
  client.SendFrame(0x1, "{\"hello\": {}}");
  std::optional<Frame> f = client.ReadFrame();
  ASSERT_TRUE(f.has_value());
  EXPECT_EQ(f->opcode, 0x8);  // close
  ASSERT_GE(f->payload.size(), 2u);
  EXPECT_EQ((static_cast<unsigned char>(f->payload[0]) << 8) | static_cast<unsigned char>(f->payload[1]), 1003);
  EXPECT_GE((*server)->Stats().accepted, 0u);
}

TEST(WebGateway, GarbageInABinaryFrameGetsTheServersErrorAndAClose) {
  auto server = Server::Start(Quiet("http:127.0.0.1:0"));
  ASSERT_TRUE(server.ok());
  WebSocketClient client(PortOf(**server));
  client.SendFrame(0x2, std::string("\xff\xff\xff\xff\xff\xff", 6));
  std::optional<v1::Envelope> error = client.Receive();
  ASSERT_TRUE(error && error->has_error());
  EXPECT_EQ(error->error().code(), v1::ERROR_MALFORMED);
  std::optional<Frame> close = client.ReadFrame();
  ASSERT_TRUE(close.has_value());
  EXPECT_EQ(close->opcode, 0x8);
}

TEST(WebGateway, OffLoopbackHelloMustCarryTheToken) {
  ServerOptions options = Quiet("http:0.0.0.0:0");
  options.token = "a-long-enough-token";
  auto server = Server::Start(options);
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  {
    WebSocketClient wrong(PortOf(**server));
    wrong.Hello("not-the-token");
    std::optional<v1::Envelope> answer = wrong.Receive();
    ASSERT_TRUE(answer && answer->has_error());
    EXPECT_EQ(answer->error().code(), v1::ERROR_UNAUTHENTICATED);
  }
  WebSocketClient right(PortOf(**server));
  right.Hello("a-long-enough-token");
  std::optional<v1::Envelope> welcome = right.Receive();
  ASSERT_TRUE(welcome && welcome->has_welcome());
}

TEST(WebGateway, AnHttpListenerOffLoopbackWithoutATokenIsAConfigurationError) {
  auto server = Server::Start(Quiet("http:0.0.0.0:0"));
  ASSERT_FALSE(server.ok());
  EXPECT_EQ(server.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(server.status().message().find("token"), std::string::npos);
}

TEST(WebGateway, ServesTheViewersFilesAndNothingOutsideItsRoot) {
  const std::filesystem::path root = std::filesystem::temp_directory_path() / ("parasight-web-" + std::to_string(::getpid()));
  std::filesystem::create_directories(root / "inner");
  std::ofstream(root / "index.html") << "<title>the viewer</title>";
  std::ofstream(root / "parasight.proto") << "syntax = \"proto3\";";
  std::ofstream(root.parent_path() / ("secret-" + std::to_string(::getpid()))) << "not for browsers";
  ServerOptions options = Quiet("http:127.0.0.1:0");
  options.web_root = root.string();
  auto server = Server::Start(options);
  ASSERT_TRUE(server.ok()) << server.status().ToString();
  const int port = PortOf(**server);
  const std::string index = HttpGet(port, "/");
  EXPECT_NE(index.find("200"), std::string::npos) << index;
  EXPECT_NE(index.find("the viewer"), std::string::npos);
  EXPECT_NE(HttpGet(port, "/parasight.proto").find("proto3"), std::string::npos);
  const std::string outside = HttpGet(port, "/../secret-" + std::to_string(::getpid()));
  EXPECT_EQ(outside.find("not for browsers"), std::string::npos) << outside;
  std::filesystem::remove_all(root);
  std::filesystem::remove(root.parent_path() / ("secret-" + std::to_string(::getpid())));
}

TEST(WebGateway, BufferLimitsTooSmallForAMessageAreRefusedWithTheirName) {
  WebGatewayOptions options;
  std::string why;
  EXPECT_TRUE(options.IsValid(&why)) << why;
  options.max_pending_bytes = 10;
  EXPECT_FALSE(options.IsValid(&why));
  EXPECT_NE(why.find("max_pending_bytes"), std::string::npos) << why;
  const auto gateway = WebGateway::Start({}, options, [](int, bool, const std::string&) { return Status::Ok(); });
  ASSERT_FALSE(gateway.ok());
  EXPECT_EQ(gateway.status().code(), StatusCode::kInvalidArgument);
}

TEST(WebGateway, AWebRootWithoutAnIndexIsRefusedAtStart) {
  ServerOptions options = Quiet("http:127.0.0.1:0");
  options.web_root = "/nonexistent/parasight/web";
  auto server = Server::Start(options);
  ASSERT_FALSE(server.ok());
  EXPECT_NE(server.status().message().find("index.html"), std::string::npos);
}

TEST(WebGateway, ClosingTheBrowserReleasesItsServerClient) {
  auto server = Server::Start(Quiet("http:127.0.0.1:0"));
  ASSERT_TRUE(server.ok());
  {
    WebSocketClient client(PortOf(**server));
    client.Hello();
    ASSERT_TRUE(client.Receive().has_value());
    EXPECT_EQ((*server)->Stats().clients, 1u);
  }
  const auto deadline = std::chrono::steady_clock::now() + 3s;
  while ((*server)->Stats().clients != 0 && std::chrono::steady_clock::now() < deadline) std::this_thread::sleep_for(20ms);
  EXPECT_EQ((*server)->Stats().clients, 0u);
}

}  // namespace
}  // namespace parasight::server
