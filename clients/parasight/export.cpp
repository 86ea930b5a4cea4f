// parasight export: the map of a running parasightd (an Export control request over its socket),
// or of a session directory it wrote (map.pb), as points.ply, poses.tum and COLMAP text files.

#include <unistd.h>

#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include "client_connection.h"
#include "commands.h"
#include "parasight/io/map_files.h"

namespace parasight::cli {
namespace {

struct ExportArgs {
  std::string socket, tcp, token, session, out, format = "all";
};

const std::map<std::string, std::vector<v1::ExportFormat>>& Formats() {
  static const std::map<std::string, std::vector<v1::ExportFormat>> kFormats = {
      {"ply", {v1::EXPORT_PLY}},
      {"tum", {v1::EXPORT_TUM}},
      {"colmap", {v1::EXPORT_COLMAP_TEXT}},
      {"mcap", {v1::EXPORT_MCAP}},
      {"all", {v1::EXPORT_PLY, v1::EXPORT_TUM, v1::EXPORT_COLMAP_TEXT, v1::EXPORT_MCAP}}};
  return kFormats;
}

// Asks the daemon for one format; the files it sends.
Expected<std::vector<io::NamedFile>> Request(int fd, proto::MessageDecoder* decoder, v1::ExportFormat format, std::uint64_t id) {
  v1::ControlRequest request;
  request.mutable_export_()->set_format(format);
  Expected<v1::ControlReply> reply = Ask(fd, decoder, std::move(request), id, 30000);
  if (!reply.ok()) return reply.status();
  std::vector<io::NamedFile> files;
  for (const v1::ExportedFile& f : reply->exported().files()) files.push_back({f.name(), f.content()});
  return files;
}

int RunExport(const ExportArgs& args) {
  const auto& formats = Formats().at(args.format);
  std::vector<io::NamedFile> files;
  if (!args.session.empty()) {
    Expected<v1::MapSnapshot> map = io::ReadSessionMap(args.session);
    if (!map.ok()) {
      std::fprintf(stderr, "parasight export: %s\n", map.status().message().c_str());
      return kExitFailure;
    }
    for (v1::ExportFormat format : formats) {
      Expected<std::vector<io::NamedFile>> made = io::MapFiles(*map, format);
      if (!made.ok()) {
        std::fprintf(stderr, "parasight export: %s\n", made.status().message().c_str());
        return kExitFailure;
      }
      files.insert(files.end(), made->begin(), made->end());
    }
  } else {
    Expected<int> fd = Connect(args.socket, args.tcp);
    if (!fd.ok()) {
      std::fprintf(stderr, "parasight export: %s\n", fd.status().message().c_str());
      return fd.status().code() == StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
    }
    proto::MessageDecoder decoder;
    if (Status s = Greet(*fd, &decoder, "parasight export", args.token); !s.ok()) {
      std::fprintf(stderr, "parasight export: %s\n", s.message().c_str());
      ::close(*fd);
      return kExitFailure;
    }
    std::uint64_t id = 1;
    for (v1::ExportFormat format : formats) {
      Expected<std::vector<io::NamedFile>> got = Request(*fd, &decoder, format, id++);
      if (!got.ok()) {
        std::fprintf(stderr, "parasight export: %s\n", got.status().message().c_str());
        ::close(*fd);
        return kExitFailure;
      }
      files.insert(files.end(), got->begin(), got->end());
    }
    ::close(*fd);
  }
  if (Status s = io::WriteNamedFiles(args.out, files); !s.ok()) {
    std::fprintf(stderr, "parasight export: %s\n", s.ToString().c_str());
    return kExitFailure;
  }
  for (const io::NamedFile& f : files) std::printf("%s/%s (%zu bytes)\n", args.out.c_str(), f.name.c_str(), f.content.size());
  return kExitOk;
}

}  // namespace

Runner RegisterExport(CLI::App& app) {
  auto args = std::make_shared<ExportArgs>();
  CLI::App* sub = app.add_subcommand(
      "export",
      "Write the map of a running parasightd (asked over its socket) or of a session directory it\n"
      "wrote (--session DIR, e.g. after a crash) as points.ply, poses.tum (camera-to-world) and\n"
      "colmap/{cameras,images,points3D}.txt under --out.");
  auto* socket = sub->add_option("--socket", args->socket, "the daemon's Unix socket");
  auto* tcp = sub->add_option("--tcp", args->tcp, "HOST:PORT of a TCP listener (needs --token)");
  auto* session = sub->add_option("--session", args->session, "a session directory (holds map.pb)")->check(CLI::ExistingDirectory);
  socket->excludes(tcp)->excludes(session);
  tcp->excludes(session);
  sub->add_option("--token", args->token, "token for TCP listeners");
  sub->add_option("--format", args->format, "ply, tum, colmap, mcap (map.mcap: the snapshot, and the points and cameras in Foxglove's schemas) or all")
      ->check(CLI::IsMember({"ply", "tum", "colmap", "all"}))
      ->capture_default_str();
  sub->add_option("--out,-o", args->out, "output folder (created)")->required();
  return [args] {
    if (args->socket.empty() && args->tcp.empty() && args->session.empty()) {
      std::fprintf(stderr, "parasight export: give --socket PATH, --tcp HOST:PORT or --session DIR\n");
      return kExitUsage;
    }
    return RunExport(*args);
  };
}

}  // namespace parasight::cli
