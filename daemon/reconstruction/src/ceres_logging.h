#pragma once
// Ceres reports through glog. Its warnings are about steps it retries on its own (a rank-deficient
// linear system inside Levenberg-Marquardt, "Unable to perform dense Cholesky factorization"); the
// solver summaries already say how each solve ended, and the warnings would reach a user's terminal
// as lines of glog noise ("Logging before InitGoogleLogging() ..."). Errors still get through.

#include <glog/logging.h>

#include <mutex>

namespace parasight::reconstruction::detail {

inline void QuietCeresWarnings() {
  static std::once_flag once;
  std::call_once(once, [] {
    if (FLAGS_minloglevel < google::GLOG_ERROR) FLAGS_minloglevel = google::GLOG_ERROR;
  });
}

}  // namespace parasight::reconstruction::detail
