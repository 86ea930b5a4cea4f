#pragma once
// Subcommands of `parasight`. Each Register* adds its CLI11 subcommand and returns a callback
// that runs it and yields the process exit code.

#include <functional>

#include <CLI/CLI.hpp>

namespace parasight::cli {

using Runner = std::function<int()>;

// Exit codes shared by all subcommands.
inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;
inline constexpr int kExitUsage = 2;
inline constexpr int kExitUnavailable = 69;  // EX_UNAVAILABLE: not in this build yet

Runner RegisterSynth(CLI::App& app);
Runner RegisterDemo(CLI::App& app);
Runner RegisterInfo(CLI::App& app);
Runner RegisterFactorize(CLI::App& app);
Runner RegisterRecord(CLI::App& app);
Runner RegisterSources(CLI::App& app);
Runner RegisterTrack(CLI::App& app);
Runner RegisterSubscribe(CLI::App& app);
Runner RegisterReconstruct(CLI::App& app);
Runner RegisterExport(CLI::App& app);
Runner RegisterSession(CLI::App& app);
Runner RegisterRenderPath(CLI::App& app);
Runner RegisterCalibrate(CLI::App& app);

}  // namespace parasight::cli
