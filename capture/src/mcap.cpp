#include "parasight/capture/mcap.h"

#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <set>

#include <google/protobuf/descriptor.h>
#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/timestamp.pb.h>

namespace parasight::capture {
namespace {

// MCAP's record opcodes (spec, "Records").
enum Opcode : std::uint8_t {
  kHeader = 0x01,
  kFooter = 0x02,
  kSchema = 0x03,
  kChannel = 0x04,
  kMessage = 0x05,
  kChunk = 0x06,
  kMessageIndex = 0x07,
  kChunkIndex = 0x08,
  kAttachment = 0x09,
  kAttachmentIndex = 0x0A,
  kStatistics = 0x0B,
  kMetadata = 0x0C,
  kMetadataIndex = 0x0D,
  kSummaryOffset = 0x0E,
  kDataEnd = 0x0F,
};

// Little-endian serialization of MCAP's primitives.
void PutU8(std::string* out, std::uint8_t v) { out->push_back(static_cast<char>(v)); }
template <typename T>
void PutInt(std::string* out, T v) {
  for (std::size_t i = 0; i < sizeof(T); ++i) out->push_back(static_cast<char>((static_cast<std::uint64_t>(v) >> (8 * i)) & 0xFF));
}
void PutString(std::string* out, const std::string& s) {
  PutInt<std::uint32_t>(out, static_cast<std::uint32_t>(s.size()));
  out->append(s);
}
void PutMap(std::string* out, const std::map<std::string, std::string>& map) {
  std::string body;
  for (const auto& [k, v] : map) {
    PutString(&body, k);
    PutString(&body, v);
  }
  PutString(out, body);  // a map is prefixed by its byte length, like a string
}

// A bounds-checked cursor over a record's content.
class Cursor {
 public:
  Cursor(const char* data, std::size_t size) : data_(data), size_(size) {}
  bool ok() const { return ok_; }
  std::size_t left() const { return size_ - at_; }
  template <typename T>
  T Int() {
    if (left() < sizeof(T)) return Fail<T>();
    std::uint64_t v = 0;
    for (std::size_t i = 0; i < sizeof(T); ++i) v |= static_cast<std::uint64_t>(static_cast<unsigned char>(data_[at_ + i])) << (8 * i);
    at_ += sizeof(T);
    return static_cast<T>(v);
  }
  std::string String() {
    const std::uint32_t n = Int<std::uint32_t>();
    if (!ok_ || left() < n) return Fail<std::string>();
    std::string s(data_ + at_, n);
    at_ += n;
    return s;
  }
  std::map<std::string, std::string> Map() {
    std::map<std::string, std::string> out;
    const std::string body = String();
    Cursor inner(body.data(), body.size());
    while (ok_ && inner.ok() && inner.left() > 0) {
      std::string key = inner.String();
      std::string value = inner.String();
      if (inner.ok()) out[std::move(key)] = std::move(value);
    }
    if (!inner.ok()) ok_ = false;
    return out;
  }
  std::size_t position() const { return at_; }
  void Skip(std::size_t n) {
    if (left() < n) {
      ok_ = false;
      return;
    }
    at_ += n;
  }

 private:
  template <typename T>
  T Fail() {
    ok_ = false;
    return T{};
  }
  const char* data_;
  std::size_t size_;
  std::size_t at_ = 0;
  bool ok_ = true;
};

// Record contents larger than this are damage, not allocated.
constexpr std::uint64_t kMaxRecordBytes = 1ULL << 30;

}  // namespace

bool LooksLikeMcap(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) return false;
  char magic[8] = {};
  const bool ok = std::fread(magic, 1, 8, f) == 8 && std::memcmp(magic, kMcapMagic, 8) == 0;
  std::fclose(f);
  return ok;
}

void SetTimestamp(google::protobuf::Timestamp* stamp, std::int64_t nanoseconds) {
  const std::int64_t clamped = std::max<std::int64_t>(0, nanoseconds);
  stamp->set_seconds(clamped / 1000000000);
  stamp->set_nanos(static_cast<std::int32_t>(clamped % 1000000000));
}

std::string ProtobufSchemaData(const google::protobuf::Descriptor* message) {
  google::protobuf::FileDescriptorSet set;
  std::set<std::string> added;
  // Imports first, so that each file's dependencies precede it.
  auto add = [&](auto&& self, const google::protobuf::FileDescriptor* file) -> void {
    if (!added.insert(file->name()).second) return;
    for (int i = 0; i < file->dependency_count(); ++i) self(self, file->dependency(i));
    file->CopyTo(set.add_file());
  };
  add(add, message->file());
  return set.SerializeAsString();
}

// ---- writer ------------------------------------------------------------------------------------

std::string McapWriter::SchemaBody(const Schema& schema) {
  std::string body;
  PutInt<std::uint16_t>(&body, schema.id);
  PutString(&body, schema.name);
  PutString(&body, schema.encoding);
  PutString(&body, schema.data);
  return body;
}

std::string McapWriter::ChannelBody(const Channel& channel) {
  std::string body;
  PutInt<std::uint16_t>(&body, channel.id);
  PutInt<std::uint16_t>(&body, channel.schema_id);
  PutString(&body, channel.topic);
  PutString(&body, channel.message_encoding);
  PutMap(&body, channel.metadata);
  return body;
}

McapWriter::~McapWriter() {
  if (file_ != nullptr) (void)Close();
}

Expected<std::unique_ptr<McapWriter>> McapWriter::Create(const std::string& path, const std::string& profile,
                                                         const std::string& library) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) return Status(StatusCode::kUnavailable, "cannot create " + path + ": " + std::strerror(errno));
  std::unique_ptr<McapWriter> writer(new McapWriter(f, path));
  if (Status s = writer->WriteHeader(profile, library); !s.ok()) return s;
  return writer;
}

Expected<std::unique_ptr<McapWriter>> McapWriter::CreateInMemory(const std::string& profile, const std::string& library) {
  std::unique_ptr<McapWriter> writer(new McapWriter(nullptr, "(memory)"));
  writer->in_memory_ = true;
  writer->file_ = open_memstream(&writer->memory_, &writer->memory_size_);
  if (writer->file_ == nullptr) return Status(StatusCode::kUnavailable, std::string("open_memstream: ") + std::strerror(errno));
  if (Status s = writer->WriteHeader(profile, library); !s.ok()) return s;
  return writer;
}

Status McapWriter::WriteHeader(const std::string& profile, const std::string& library) {
  if (std::fwrite(kMcapMagic, 1, 8, file_) != 8) return Status(StatusCode::kUnavailable, "cannot write " + path_);
  std::string header;
  PutString(&header, profile);
  PutString(&header, library);
  return Put(kHeader, header);
}

Status McapWriter::Put(std::uint8_t opcode, const std::string& body) {
  if (!error_.ok()) return error_;
  std::string record;
  record.reserve(body.size() + 9);
  PutU8(&record, opcode);
  PutInt<std::uint64_t>(&record, body.size());
  record.append(body);
  if (std::fwrite(record.data(), 1, record.size(), file_) != record.size()) {
    error_ = Status(StatusCode::kUnavailable, "cannot write " + path_ + ": " + std::strerror(errno));
  }
  return error_;
}

std::uint16_t McapWriter::AddProtobufChannel(const std::string& topic, const google::protobuf::Descriptor* message,
                                             const std::map<std::string, std::string>& metadata) {
  const std::string name = message->full_name();
  auto it = schema_ids_.find(name);
  std::uint16_t schema_id = 0;
  if (it != schema_ids_.end()) {
    schema_id = it->second;
  } else {
    schema_id = static_cast<std::uint16_t>(schemas_.size() + 1);  // 0 means "no schema"
    Schema schema{schema_id, name, "protobuf", ProtobufSchemaData(message)};
    (void)Put(kSchema, SchemaBody(schema));
    schemas_.push_back(std::move(schema));
    schema_ids_[name] = schema_id;
  }
  Channel channel{static_cast<std::uint16_t>(channels_.size()), schema_id, topic, "protobuf", metadata};
  (void)Put(kChannel, ChannelBody(channel));
  channels_.push_back(std::move(channel));
  return channels_.back().id;
}

Status McapWriter::WriteMetadata(const std::string& name, const std::map<std::string, std::string>& values) {
  std::string body;
  PutString(&body, name);
  PutMap(&body, values);
  ++metadata_count_;
  // Indexed in the summary (readers find metadata by its index, not by scanning).
  metadata_index_.push_back({static_cast<std::uint64_t>(std::ftell(file_)), 9 + body.size(), name});
  return Put(kMetadata, body);
}

Status McapWriter::WriteMessage(std::uint16_t channel, std::uint64_t log_time_ns, const std::string& data,
                                std::uint64_t publish_time_ns) {
  if (channel >= channels_.size()) return InvalidArgument("MCAP: no channel " + std::to_string(channel));
  Channel& c = channels_[channel];
  std::string body;
  body.reserve(22 + data.size());
  PutInt<std::uint16_t>(&body, channel);
  PutInt<std::uint32_t>(&body, static_cast<std::uint32_t>(c.messages));
  PutInt<std::uint64_t>(&body, log_time_ns);
  PutInt<std::uint64_t>(&body, publish_time_ns != 0 ? publish_time_ns : log_time_ns);
  body.append(data);
  ++c.messages;
  ++message_count_;
  first_time_ = std::min(first_time_, log_time_ns);
  last_time_ = std::max(last_time_, log_time_ns);
  return Put(kMessage, body);
}

Status McapWriter::Close() {
  if (file_ == nullptr) return error_;
  std::string data_end;
  PutInt<std::uint32_t>(&data_end, 0);  // no data-section CRC (allowed: 0 means "not computed")
  (void)Put(kDataEnd, data_end);
  // Summary: the schemas, the channels and the statistics, each group indexed by a summary offset.
  struct Group {
    std::uint8_t opcode;
    long start, length;
  };
  std::vector<Group> groups;
  const long summary_start = std::ftell(file_);
  auto group = [&](std::uint8_t opcode, const std::vector<std::string>& bodies) {
    if (bodies.empty()) return;
    const long start = std::ftell(file_);
    for (const std::string& b : bodies) (void)Put(opcode, b);
    groups.push_back({opcode, start, std::ftell(file_) - start});
  };
  std::vector<std::string> bodies;
  // The summary repeats every schema and channel record of the data section.
  for (const Schema& s : schemas_) bodies.push_back(SchemaBody(s));
  group(kSchema, bodies);
  bodies.clear();
  for (const Channel& c : channels_) bodies.push_back(ChannelBody(c));
  group(kChannel, bodies);
  std::string stats;
  PutInt<std::uint64_t>(&stats, message_count_);
  PutInt<std::uint16_t>(&stats, static_cast<std::uint16_t>(schemas_.size()));
  PutInt<std::uint32_t>(&stats, static_cast<std::uint32_t>(channels_.size()));
  PutInt<std::uint32_t>(&stats, 0);  // attachments
  PutInt<std::uint32_t>(&stats, metadata_count_);
  PutInt<std::uint32_t>(&stats, 0);  // chunks
  PutInt<std::uint64_t>(&stats, message_count_ > 0 ? first_time_ : 0);
  PutInt<std::uint64_t>(&stats, message_count_ > 0 ? last_time_ : 0);
  std::string counts;
  for (const Channel& c : channels_) {
    PutInt<std::uint16_t>(&counts, c.id);
    PutInt<std::uint64_t>(&counts, c.messages);
  }
  PutString(&stats, counts);
  group(kStatistics, {stats});
  bodies.clear();
  for (const MetadataIndex& m : metadata_index_) {
    std::string body;
    PutInt<std::uint64_t>(&body, m.offset);
    PutInt<std::uint64_t>(&body, m.length);
    PutString(&body, m.name);
    bodies.push_back(std::move(body));
  }
  group(kMetadataIndex, bodies);
  const long offsets_start = std::ftell(file_);
  for (const Group& g : groups) {
    std::string body;
    PutU8(&body, g.opcode);
    PutInt<std::uint64_t>(&body, static_cast<std::uint64_t>(g.start));
    PutInt<std::uint64_t>(&body, static_cast<std::uint64_t>(g.length));
    (void)Put(kSummaryOffset, body);
  }
  std::string footer;
  PutInt<std::uint64_t>(&footer, static_cast<std::uint64_t>(summary_start));
  PutInt<std::uint64_t>(&footer, static_cast<std::uint64_t>(offsets_start));
  PutInt<std::uint32_t>(&footer, 0);  // no summary CRC
  (void)Put(kFooter, footer);
  if (error_.ok() && std::fwrite(kMcapMagic, 1, 8, file_) != 8) error_ = Status(StatusCode::kUnavailable, "cannot write " + path_);
  if (error_.ok() && !in_memory_ && (std::fflush(file_) != 0 || ::fsync(::fileno(file_)) != 0)) {
    error_ = Status(StatusCode::kUnavailable, "cannot flush " + path_ + ": " + std::strerror(errno));
  }
  std::fclose(file_);
  file_ = nullptr;
  if (in_memory_ && memory_ != nullptr) {
    bytes_.assign(memory_, memory_size_);
    std::free(memory_);
    memory_ = nullptr;
  }
  return error_;
}

// ---- reader ------------------------------------------------------------------------------------

McapReader::~McapReader() {
  if (file_ != nullptr) std::fclose(file_);
}

Expected<std::unique_ptr<McapReader>> McapReader::Open(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) return Status(StatusCode::kUnavailable, "cannot open " + path + ": " + std::strerror(errno));
  std::unique_ptr<McapReader> reader(new McapReader(f));
  char magic[8] = {};
  if (std::fread(magic, 1, 8, f) != 8 || std::memcmp(magic, kMcapMagic, 8) != 0) {
    return Status(StatusCode::kCorrupt, path + " is not an MCAP file (no magic)");
  }
  std::fseek(f, 0, SEEK_END);
  const std::uint64_t size = static_cast<std::uint64_t>(std::ftell(f));
  std::fseek(f, 8, SEEK_SET);
  std::uint64_t at = 8;
  bool ended = false;
  // Records of the data section, and of uncompressed chunks inside it, parsed in one pass.
  auto parse = [&](std::uint8_t opcode, const std::string& body, std::uint64_t body_offset) -> Status {
    Cursor c(body.data(), body.size());
    switch (opcode) {
      case kHeader:
        reader->profile_ = c.String();
        break;
      case kSchema: {
        McapSchema s;
        s.id = c.Int<std::uint16_t>();
        s.name = c.String();
        s.encoding = c.String();
        s.data = c.String();
        if (c.ok()) reader->schemas_[s.id] = std::move(s);
        break;
      }
      case kChannel: {
        McapChannel ch;
        ch.id = c.Int<std::uint16_t>();
        ch.schema_id = c.Int<std::uint16_t>();
        ch.topic = c.String();
        ch.message_encoding = c.String();
        ch.metadata = c.Map();
        if (c.ok()) reader->channels_[ch.id] = std::move(ch);
        break;
      }
      case kMessage: {
        const std::uint16_t channel = c.Int<std::uint16_t>();
        if (c.ok()) reader->messages_[channel].push_back({body_offset, body.size()});
        break;
      }
      case kMetadata: {
        std::string name = c.String();
        std::map<std::string, std::string> values = c.Map();
        if (c.ok()) reader->metadata_[std::move(name)] = std::move(values);
        break;
      }
      default:
        break;  // indexes, attachments, statistics: not needed to read the messages
    }
    if (!c.ok()) return Status(StatusCode::kCorrupt, path + ": a malformed record (opcode " + std::to_string(opcode) + ")");
    return Status::Ok();
  };
  while (!ended) {
    std::uint8_t head[9];
    if (size - at < 9 || std::fread(head, 1, 9, f) != 9) break;
    std::uint64_t length = 0;
    for (int i = 0; i < 8; ++i) length |= static_cast<std::uint64_t>(head[1 + i]) << (8 * i);
    if (length > kMaxRecordBytes || length > size - at - 9) break;  // cut short (or damaged): stop here
    const std::uint64_t body_offset = at + 9;
    const std::uint8_t opcode = head[0];
    if (opcode == kMessage) {
      // Only its channel is needed to index it; ReadMessage reads the rest when asked.
      std::uint8_t channel[2];
      if (length < 2 || std::fread(channel, 1, 2, f) != 2) return Status(StatusCode::kCorrupt, path + ": a malformed message record");
      reader->messages_[static_cast<std::uint16_t>(channel[0] | (channel[1] << 8))].push_back({body_offset, length});
      at += 9 + length;
      if (std::fseek(f, static_cast<long>(at), SEEK_SET) != 0) break;
      continue;
    }
    std::string body(length, '\0');
    if (length > 0 && std::fread(body.data(), 1, length, f) != length) break;
    at += 9 + length;
    if (opcode == kDataEnd || opcode == kFooter) {
      ended = true;
      break;
    }
    if (opcode == kChunk) {
      Cursor c(body.data(), body.size());
      c.Int<std::uint64_t>();  // message start time
      c.Int<std::uint64_t>();  // message end time
      c.Int<std::uint64_t>();  // uncompressed size
      c.Int<std::uint32_t>();  // uncompressed CRC
      const std::string compression = c.String();
      const std::uint64_t records_length = c.Int<std::uint64_t>();
      if (!c.ok() || records_length > c.left()) return Status(StatusCode::kCorrupt, path + ": a malformed chunk");
      if (!compression.empty()) {
        return Status(StatusCode::kUnsupported, path + ": chunks compressed with " + compression +
                                                   " are not read here; `mcap convert --compression none` writes the file uncompressed");
      }
      std::uint64_t inner = c.position();
      const std::uint64_t end = inner + records_length;
      while (end - inner >= 9) {
        const std::uint8_t inner_opcode = static_cast<std::uint8_t>(body[inner]);
        std::uint64_t inner_length = 0;
        for (int i = 0; i < 8; ++i) inner_length |= static_cast<std::uint64_t>(static_cast<unsigned char>(body[inner + 1 + i])) << (8 * i);
        if (inner_length > end - inner - 9) return Status(StatusCode::kCorrupt, path + ": a malformed record inside a chunk");
        if (Status s = parse(inner_opcode, body.substr(inner + 9, inner_length), body_offset + inner + 9); !s.ok()) return s;
        inner += 9 + inner_length;
      }
      continue;
    }
    if (Status s = parse(opcode, body, body_offset); !s.ok()) return s;
  }
  if (!ended) reader->truncated_bytes_ = size - at;
  return reader;
}

std::size_t McapReader::MessageCount(const std::string& topic) const {
  std::size_t n = 0;
  for (const auto& [id, channel] : channels_) {
    if (channel.topic != topic) continue;
    auto it = messages_.find(id);
    if (it != messages_.end()) n += it->second.size();
  }
  return n;
}

Expected<McapMessage> McapReader::ReadMessage(const std::string& topic, std::size_t index) {
  for (const auto& [id, channel] : channels_) {
    if (channel.topic != topic) continue;
    auto it = messages_.find(id);
    if (it == messages_.end() || index >= it->second.size()) return Status(StatusCode::kEndOfStream, "no message " + std::to_string(index));
    const Located& where = it->second[index];
    std::string body(where.length, '\0');
    if (std::fseek(file_, static_cast<long>(where.offset), SEEK_SET) != 0 || std::fread(body.data(), 1, where.length, file_) != where.length) {
      return Status(StatusCode::kUnavailable, "cannot read a message of " + topic);
    }
    Cursor c(body.data(), body.size());
    McapMessage m;
    m.channel = c.Int<std::uint16_t>();
    m.sequence = c.Int<std::uint32_t>();
    m.log_time_ns = c.Int<std::uint64_t>();
    m.publish_time_ns = c.Int<std::uint64_t>();
    if (!c.ok()) return Status(StatusCode::kCorrupt, "a malformed message of " + topic);
    m.data = body.substr(c.position());
    return m;
  }
  return Status(StatusCode::kNotFound, "no channel " + topic);
}

}  // namespace parasight::capture
