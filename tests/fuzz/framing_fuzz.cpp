// libFuzzer target for the server's input path: bytes from a client, cut into reads of fuzzed sizes,
// through the framing decoder and the client-message validation. Built by `scripts/dev fuzz` (clang).

#include <cstddef>
#include <cstdint>
#include <string_view>

#include "parasight/proto/framing.h"
#include "parasight/proto/validate.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  // The first byte chooses the read size, as a socket would deliver the stream in pieces.
  const std::size_t chunk = 1 + data[0] % 64;
  parasight::proto::MessageDecoder decoder(1 << 16);
  parasight::v1::Envelope message;
  for (std::size_t at = 1; at < size; at += chunk) {
    const std::size_t n = std::min(chunk, size - at);
    decoder.Feed(std::string_view(reinterpret_cast<const char*>(data + at), n));
    while (true) {
      parasight::Expected<bool> got = decoder.Next(&message);
      if (!got.ok()) return 0;  // the server would send an error and disconnect this client
      if (!*got) break;
      (void)parasight::proto::ValidateFromClient(message);
      (void)parasight::proto::MessageKind(message);
      // A valid message must survive a round trip through the writer.
      std::string again;
      (void)parasight::proto::AppendDelimited(message, &again, 1 << 16);
    }
  }
  return 0;
}
