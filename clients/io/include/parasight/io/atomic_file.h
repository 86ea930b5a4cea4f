#pragma once
// Whole-file reads, and durable whole-file writes: the content goes to a temporary file beside the target, is fsync'ed,
// and is renamed over the target (then the directory is fsync'ed), so a reader or a crash sees
// either the old file or the new one, never half of one.

#include <string>
#include <string_view>

#include "parasight/common/status.h"

namespace parasight::io {

// The file gets `permissions` less the process's umask, as open(2) would give it: 0666 for outputs
// meant for the user's other tools, 0640 for a daemon's session files (a map of someone's space).
Status WriteFileAtomically(const std::string& path, std::string_view content, unsigned permissions = 0666);

// The process's file-creation mask (from /proc/self/status, without changing it; 022 when unknown).
unsigned CurrentUmask();

// The whole file; kNotFound when it cannot be opened.
Expected<std::string> ReadWholeFile(const std::string& path);

// Creates `path` and its parents when missing; an error when it exists and is not a directory.
Status EnsureDirectory(const std::string& path);

}  // namespace parasight::io
