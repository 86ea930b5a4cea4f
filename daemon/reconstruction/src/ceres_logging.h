#pragma once
// Ceres reports through glog: warnings about steps it retries on its own (a rank-deficient linear
// system inside Levenberg-Marquardt, "Unable to perform dense Cholesky factorization") and errors
// about solves it ends (a cost function refusing a step across a focal plane at the start). Each
// solve's summary says how it ended, and our statuses carry that to the user; the glog lines would
// reach a user's terminal as noise ("Logging before InitGoogleLogging() ..."). Only fatal ones stay.

#include <glog/logging.h>

#include <mutex>

namespace parasight::reconstruction::detail {

inline void QuietCeresWarnings() {
  static std::once_flag once;
  std::call_once(once, [] {
    if (FLAGS_minloglevel < google::GLOG_FATAL) FLAGS_minloglevel = google::GLOG_FATAL;
  });
}

}  // namespace parasight::reconstruction::detail
