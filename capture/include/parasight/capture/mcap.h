#pragma once
// MCAP files (https://mcap.dev/spec, format version 0): the container robotics tools (Foxglove,
// the `mcap` CLI and libraries) read. This is the part parasight needs, written from the published
// specification: an unchunked data section (header, schemas, channels, metadata, messages, data end)
// and a summary section (schemas, channels, statistics, metadata indexes, summary offsets) that readers
// use to list a file without scanning it; and a reader for such files and for chunked files whose
// chunks are not compressed. Protobuf schemas are stored as the FileDescriptorSet of the message's
// file and its imports, as the MCAP protobuf profile asks.

#include <cstdint>
#include <cstdio>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "parasight/common/status.h"

namespace google::protobuf {
class Descriptor;
class Timestamp;
}

namespace parasight::capture {

inline constexpr char kMcapMagic[8] = {'\x89', 'M', 'C', 'A', 'P', '0', '\r', '\n'};

// True when the file starts with the MCAP magic.
bool LooksLikeMcap(const std::string& path);

// The serialized google.protobuf.FileDescriptorSet of `message`'s file and everything it imports
// (the schema data of MCAP's protobuf encoding).
std::string ProtobufSchemaData(const google::protobuf::Descriptor* message);

// Nanoseconds (negative clamped to 0) as the google.protobuf.Timestamp Foxglove's schemas carry.
void SetTimestamp(google::protobuf::Timestamp* stamp, std::int64_t nanoseconds);

class McapWriter {
 public:
  ~McapWriter();
  McapWriter(const McapWriter&) = delete;
  McapWriter& operator=(const McapWriter&) = delete;

  // Creates (truncates) `path` and writes the magic and the header record.
  static Expected<std::unique_ptr<McapWriter>> Create(const std::string& path, const std::string& profile = "",
                                                      const std::string& library = "parasight");

  // The same, into memory: the file's bytes are `bytes()` after Close().
  static Expected<std::unique_ptr<McapWriter>> CreateInMemory(const std::string& profile = "",
                                                              const std::string& library = "parasight");
  const std::string& bytes() const { return bytes_; }

  // A protobuf schema and a channel of its messages; returns the channel id.
  std::uint16_t AddProtobufChannel(const std::string& topic, const google::protobuf::Descriptor* message,
                                   const std::map<std::string, std::string>& metadata = {});
  // A metadata record (name and key-value pairs).
  Status WriteMetadata(const std::string& name, const std::map<std::string, std::string>& values);
  Status WriteMessage(std::uint16_t channel, std::uint64_t log_time_ns, const std::string& data,
                      std::uint64_t publish_time_ns = 0);

  // Writes the data end, the summary and the footer, fsyncs and closes; the destructor does it too
  // (without reporting errors). A file not closed lacks its summary and footer: readers that scan
  // (ours, `mcap recover`) still read every whole message.
  Status Close();
  std::uint64_t messages_written() const { return message_count_; }

 private:
  McapWriter(std::FILE* file, std::string path) : file_(file), path_(std::move(path)) {}
  Status Put(std::uint8_t opcode, const std::string& body);

  struct Schema {
    std::uint16_t id;
    std::string name, encoding, data;
  };
  struct Channel {
    std::uint16_t id, schema_id;
    std::string topic, message_encoding;
    std::map<std::string, std::string> metadata;
    std::uint64_t messages = 0;
  };
  Status WriteHeader(const std::string& profile, const std::string& library);

  std::FILE* file_ = nullptr;
  std::string path_;
  bool in_memory_ = false;
  char* memory_ = nullptr;  // open_memstream's buffer (set at its flushes and close)
  std::size_t memory_size_ = 0;
  std::string bytes_;
  struct MetadataIndex {
    std::uint64_t offset, length;  // of the whole record
    std::string name;
  };
  static std::string SchemaBody(const Schema& schema);
  static std::string ChannelBody(const Channel& channel);

  std::vector<Schema> schemas_;
  std::vector<MetadataIndex> metadata_index_;
  std::vector<Channel> channels_;
  std::map<std::string, std::uint16_t> schema_ids_;
  std::uint64_t message_count_ = 0;
  std::uint32_t metadata_count_ = 0;
  std::uint64_t first_time_ = UINT64_MAX, last_time_ = 0;
  Status error_;
};

struct McapSchema {
  std::uint16_t id = 0;
  std::string name, encoding, data;
};
struct McapChannel {
  std::uint16_t id = 0, schema_id = 0;
  std::string topic, message_encoding;
  std::map<std::string, std::string> metadata;
};
struct McapMessage {
  std::uint16_t channel = 0;
  std::uint32_t sequence = 0;
  std::uint64_t log_time_ns = 0, publish_time_ns = 0;
  std::string data;
};

class McapReader {
 public:
  // Reads the whole file into an index of its records (messages are read on demand). kCorrupt when
  // the magic or a record inside the data is damaged; a file cut short (no footer) is read up to
  // its last whole record (see truncated_bytes()). Compressed chunks are refused with the reason.
  static Expected<std::unique_ptr<McapReader>> Open(const std::string& path);
  ~McapReader();

  const std::string& profile() const { return profile_; }
  const std::map<std::uint16_t, McapSchema>& schemas() const { return schemas_; }
  const std::map<std::uint16_t, McapChannel>& channels() const { return channels_; }
  // Metadata records by name.
  const std::map<std::string, std::map<std::string, std::string>>& metadata() const { return metadata_; }
  // Messages of one topic, in file order.
  std::size_t MessageCount(const std::string& topic) const;
  Expected<McapMessage> ReadMessage(const std::string& topic, std::size_t index);
  std::uint64_t truncated_bytes() const { return truncated_bytes_; }

 private:
  explicit McapReader(std::FILE* file) : file_(file) {}
  struct Located {
    std::uint64_t offset;  // of the message record's content (in the file, or in a chunk's records)
    std::uint64_t length;
  };
  std::FILE* file_ = nullptr;
  std::string profile_;
  std::map<std::uint16_t, McapSchema> schemas_;
  std::map<std::uint16_t, McapChannel> channels_;
  std::map<std::string, std::map<std::string, std::string>> metadata_;
  std::map<std::uint16_t, std::vector<Located>> messages_;
  std::uint64_t truncated_bytes_ = 0;
};

}  // namespace parasight::capture
