// parasight: the command-line front end (offline pipeline, tools, and clients of parasightd).

#include <cstdio>
#include <exception>
#include <map>
#include <string>

#include <CLI/CLI.hpp>

#include "commands.h"
#include "parasight/common/allocation.h"
#include "parasight_version.h"

int main(int argc, char** argv) {
  parasight::RecycleLargeAllocations();
  CLI::App app{
      "parasight: live 3D reconstruction from a camera, by windowed confidence-weighted\n"
      "paraperspective factorization. Run 'parasight SUBCOMMAND --help' for each subcommand.\n"
      "Sources are URIs: synthetic:<room|object|terrain|board|marker|charuco>?frames=N&seed=S&noise=SIGMA,\n"
      "v4l2:/dev/videoN (or /dev/v4l/by-id/...), libcamera:<id>, replay:<video|folder|recording>."};
  app.footer("Exit codes: 0 done; 1 a runtime failure (a camera, a file, a solver, a source that stopped early);\n"
             "2 a usage or configuration error (an unknown flag or key, a value of the wrong type or out of range).");
  app.set_version_flag("--version", std::string("parasight ") + PARASIGHT_VERSION);
  app.require_subcommand(1);

  std::map<std::string, parasight::cli::Runner> runners;
  runners["synth"] = parasight::cli::RegisterSynth(app);
  runners["demo"] = parasight::cli::RegisterDemo(app);
  runners["info"] = parasight::cli::RegisterInfo(app);
  runners["sources"] = parasight::cli::RegisterSources(app);
  runners["record"] = parasight::cli::RegisterRecord(app);
  runners["track"] = parasight::cli::RegisterTrack(app);
  runners["factorize"] = parasight::cli::RegisterFactorize(app);
  runners["reconstruct"] = parasight::cli::RegisterReconstruct(app);
  runners["subscribe"] = parasight::cli::RegisterSubscribe(app);
  runners["export"] = parasight::cli::RegisterExport(app);
  runners["session"] = parasight::cli::RegisterSession(app);
  runners["render-path"] = parasight::cli::RegisterRenderPath(app);
  runners["calibrate"] = parasight::cli::RegisterCalibrate(app);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // --help and --version exit 0; every usage error (an unknown flag, a missing file, a value out
    // of range) exits 2, as configuration errors do, instead of CLI11's own numbers (105, 106, ...).
    const int code = app.exit(e);
    return code == 0 ? 0 : 2;
  }
  try {
    for (CLI::App* sub : app.get_subcommands()) {
      return runners.at(sub->get_name())();
    }
  } catch (const std::exception& e) {
    // Our code reports errors by Status; whatever still throws (allocation failure, a library)
    // ends the command with a message instead of std::terminate.
    std::fprintf(stderr, "parasight: %s\n", e.what());
    return parasight::cli::kExitFailure;
  }
  return parasight::cli::kExitUsage;
}
