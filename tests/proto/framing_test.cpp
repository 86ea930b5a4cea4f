// Framing of parasight.v1 messages, over socketpair(): what one side writes the other reads, in
// any chunking; oversized, malformed and truncated input is an error, never a crash or a hang.

#include <gtest/gtest.h>
#include <sys/socket.h>
#include <unistd.h>

#include <random>
#include <thread>

#include <google/protobuf/util/delimited_message_util.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>

#include "parasight/proto/framing.h"

namespace parasight::proto {
namespace {

class SocketPair {
 public:
  SocketPair() { EXPECT_EQ(::socketpair(AF_UNIX, SOCK_STREAM, 0, fds_), 0); }
  ~SocketPair() {
    for (int fd : fds_) {
      if (fd >= 0) ::close(fd);
    }
  }
  int a() const { return fds_[0]; }
  int b() const { return fds_[1]; }
  void CloseA() {
    ::close(fds_[0]);
    fds_[0] = -1;
  }

 private:
  int fds_[2] = {-1, -1};
};

v1::Envelope Pose(std::uint64_t frame) {
  v1::Envelope e;
  v1::FramePose* pose = e.mutable_frame_pose();
  pose->set_frame_id(frame);
  pose->set_device_time_ns(static_cast<std::int64_t>(frame) * 33'333'333);
  pose->mutable_cam_from_world()->mutable_rotation()->set_w(1);
  pose->mutable_cam_from_world()->mutable_translation()->set_x(0.1 * static_cast<double>(frame));
  pose->set_status(v1::POSE_TRACKING);
  return e;
}

TEST(Framing, MessagesWrittenOnOneSideAreReadOnTheOtherInOrder) {
  SocketPair pair;
  std::thread writer([&] {
    v1::Envelope hello;
    hello.mutable_hello()->set_client_name("test");
    hello.mutable_hello()->mutable_version()->set_major(kProtocolMajor);
    EXPECT_TRUE(WriteEnvelope(pair.a(), hello).ok());
    for (std::uint64_t i = 0; i < 500; ++i) EXPECT_TRUE(WriteEnvelope(pair.a(), Pose(i)).ok());
    pair.CloseA();
  });
  MessageDecoder decoder;
  v1::Envelope message;
  ASSERT_TRUE(ReadEnvelope(pair.b(), &decoder, &message, 5000).ok());
  EXPECT_EQ(MessageKind(message), "hello");
  EXPECT_EQ(message.hello().client_name(), "test");
  for (std::uint64_t i = 0; i < 500; ++i) {
    ASSERT_TRUE(ReadEnvelope(pair.b(), &decoder, &message, 5000).ok());
    ASSERT_EQ(message.frame_pose().frame_id(), i);
  }
  EXPECT_EQ(ReadEnvelope(pair.b(), &decoder, &message, 5000).code(), StatusCode::kEndOfStream);
  writer.join();
}

TEST(Framing, TheWireFormatIsProtobufsOwnDelimitedFormat) {
  // Our writer, protobuf's reader...
  std::string ours;
  ASSERT_TRUE(AppendDelimited(Pose(7), &ours).ok());
  google::protobuf::io::ArrayInputStream input(ours.data(), static_cast<int>(ours.size()));
  v1::Envelope parsed;
  bool clean_eof = false;
  ASSERT_TRUE(google::protobuf::util::ParseDelimitedFromZeroCopyStream(&parsed, &input, &clean_eof));
  EXPECT_EQ(parsed.frame_pose().frame_id(), 7u);
  // ...and protobuf's writer, our reader.
  std::string theirs;
  {
    google::protobuf::io::StringOutputStream output(&theirs);
    ASSERT_TRUE(google::protobuf::util::SerializeDelimitedToZeroCopyStream(Pose(9), &output));
  }
  MessageDecoder decoder;
  decoder.Feed(theirs);
  Expected<bool> got = decoder.Next(&parsed);
  ASSERT_TRUE(got.ok() && *got);
  EXPECT_EQ(parsed.frame_pose().frame_id(), 9u);
}

TEST(Framing, AnyChunkingOfTheStreamDecodesTheSameMessages) {
  std::string stream;
  for (std::uint64_t i = 0; i < 50; ++i) ASSERT_TRUE(AppendDelimited(Pose(i), &stream).ok());
  std::mt19937 random(3);
  for (int trial = 0; trial < 20; ++trial) {
    MessageDecoder decoder;
    std::uint64_t next = 0;
    std::size_t at = 0;
    while (at < stream.size()) {
      const std::size_t n = std::min<std::size_t>(stream.size() - at, 1 + random() % (trial == 0 ? 1 : 97));
      decoder.Feed(std::string_view(stream).substr(at, n));
      at += n;
      v1::Envelope message;
      while (true) {
        Expected<bool> got = decoder.Next(&message);
        ASSERT_TRUE(got.ok());
        if (!*got) break;
        ASSERT_EQ(message.frame_pose().frame_id(), next++);
      }
    }
    EXPECT_EQ(next, 50u);
    EXPECT_EQ(decoder.buffered(), 0u);
  }
}

TEST(Framing, AnOversizedPrefixIsRefusedBeforeItsPayloadArrives) {
  MessageDecoder decoder(1024);
  std::string prefix;
  prefix.push_back(static_cast<char>(0x80 | (5000 & 0x7f)));
  prefix.push_back(static_cast<char>(5000 >> 7));
  decoder.Feed(prefix);
  v1::Envelope message;
  Expected<bool> got = decoder.Next(&message);
  EXPECT_EQ(got.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(got.status().message().find("exceeds"), std::string::npos);
  // And the writer refuses to produce one.
  v1::Envelope big;
  big.mutable_event()->set_warning(std::string(2000, 'x'));
  std::string out;
  EXPECT_EQ(AppendDelimited(big, &out, 1024).code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(out.empty());
}

TEST(Framing, MalformedPrefixesAndPayloadsAreCorrupt) {
  {
    MessageDecoder decoder;
    decoder.Feed(std::string(6, '\xff'));  // a varint that never ends
    v1::Envelope message;
    EXPECT_EQ(decoder.Next(&message).status().code(), StatusCode::kCorrupt);
    EXPECT_EQ(decoder.Next(&message).status().code(), StatusCode::kCorrupt);  // stays failed
  }
  {
    MessageDecoder decoder;
    decoder.Feed(std::string("\x03\xff\xff\xff", 4));  // 3 bytes that are not an Envelope
    v1::Envelope message;
    EXPECT_EQ(decoder.Next(&message).status().code(), StatusCode::kCorrupt);
  }
}

TEST(Framing, APeerThatClosesMidMessageIsReportedAsCorrupt) {
  SocketPair pair;
  std::string bytes;
  ASSERT_TRUE(AppendDelimited(Pose(1), &bytes).ok());
  ASSERT_EQ(::write(pair.a(), bytes.data(), bytes.size() - 3), static_cast<ssize_t>(bytes.size() - 3));
  pair.CloseA();
  MessageDecoder decoder;
  v1::Envelope message;
  EXPECT_EQ(ReadEnvelope(pair.b(), &decoder, &message, 2000).code(), StatusCode::kCorrupt);
}

TEST(Framing, ASilentPeerTimesOut) {
  SocketPair pair;
  MessageDecoder decoder;
  v1::Envelope message;
  const auto start = std::chrono::steady_clock::now();
  EXPECT_EQ(ReadEnvelope(pair.b(), &decoder, &message, 50).code(), StatusCode::kTimeout);
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(2));
}

TEST(Framing, RandomBytesNeverCrashTheDecoder) {
  std::mt19937 random(11);
  int messages = 0, errors = 0;
  for (int trial = 0; trial < 20000; ++trial) {
    std::string bytes(1 + random() % 64, '\0');
    for (char& c : bytes) c = static_cast<char>(random());
    MessageDecoder decoder(4096);
    decoder.Feed(bytes);
    v1::Envelope message;
    while (true) {
      Expected<bool> got = decoder.Next(&message);
      if (!got.ok()) {
        ++errors;
        break;
      }
      if (!*got) break;
      ++messages;
    }
  }
  EXPECT_GT(errors, 1000);
  EXPECT_GT(messages, 100);  // some random bytes are valid (often empty) envelopes: that is fine
}

}  // namespace
}  // namespace parasight::proto

#include "parasight/proto/validate.h"

namespace parasight::proto {
namespace {

TEST(ValidateFromClient, AcceptsWhatAClientMaySendAndRefusesTheRest) {
  v1::Envelope hello;
  hello.mutable_hello()->mutable_version()->set_major(1);
  EXPECT_TRUE(ValidateFromClient(hello).ok());
  v1::Envelope no_version;
  no_version.mutable_hello();
  EXPECT_FALSE(ValidateFromClient(no_version).ok());

  v1::Envelope subscribe;
  subscribe.mutable_subscribe()->add_streams(v1::STREAM_POSES);
  EXPECT_TRUE(ValidateFromClient(subscribe).ok());
  subscribe.mutable_subscribe()->add_streams(static_cast<v1::Stream>(99));  // proto3 keeps unknown values
  const Status unknown = ValidateFromClient(subscribe);
  EXPECT_FALSE(unknown.ok());
  EXPECT_NE(unknown.message().find("99"), std::string::npos);

  v1::Envelope export_request;
  export_request.mutable_control_request()->mutable_export_()->set_format(v1::EXPORT_PLY);
  EXPECT_TRUE(ValidateFromClient(export_request).ok());
  v1::Envelope empty_request;
  empty_request.mutable_control_request();
  EXPECT_FALSE(ValidateFromClient(empty_request).ok());

  EXPECT_FALSE(ValidateFromClient(Pose(1)).ok());  // a server message coming from a client
  EXPECT_FALSE(ValidateFromClient(v1::Envelope()).ok());
}

}  // namespace
}  // namespace parasight::proto
