#pragma once
// parasightd's sessions: one pipeline at a time on one source, started, stopped and reset by
// control requests (and by the daemon itself at start-up and on SIGTERM), each written to its own
// session directory. Owns the server, so that the pipeline is always stopped before the server it
// publishes to goes away.
//
// Threads: control requests arrive on the server thread and must not block it for long. Starting
// a session from idle is quick (open the source, start the threads) and is done there, so a bad URI
// or an unplugged camera is answered with an error. Stopping solves the final map (seconds), so
// stop_session and reset are answered at once and carried out on a worker thread; their end is told
// by a session_stopped event (and a session_started event for the reset's new session).

#include <condition_variable>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "parasight/capture/list_sources.h"
#include "parasight/common/status.h"
#include "parasight/pipeline/pipeline.h"
#include "parasight/pipeline/server_publisher.h"
#include "parasight/server/server.h"

namespace parasight::daemon {

struct SessionsOptions {
  std::string configured_source;     // start_session with no URI, and the source the calibration is for
  pipeline::PipelineOptions pipeline;  // its `intrinsics` are used only on configured_source
  std::string session_root;          // each session writes DIR/<session id>/; empty: nothing persisted
  std::function<void(const std::string&)> log;  // default: stderr, prefixed "parasightd: "
  // The sources list_sources reports; default: the machine's V4L2 nodes, libcamera cameras and the
  // synthetic scenes (tests substitute a fixed list).
  std::function<std::vector<capture::SourceListing>()> list_sources;

  // False, with the reason in *error, for settings that cannot run.
  bool IsValid(std::string* error = nullptr) const;
};

struct SessionInfo {
  std::string id;         // "20261213-193021-15645" (UTC start time, pid, and a count after the first)
  std::string source;
  std::string directory;  // empty when not persisted
  bool running = false;   // false once a stop was asked for, even while the final map is solved
};

class Sessions {
 public:
  // Binds the server's listeners (control requests are answered from then on); no session runs yet.
  static Expected<std::unique_ptr<Sessions>> Create(server::ServerOptions server_options, SessionsOptions options);
  ~Sessions();  // Shutdown(), then the server stops
  Sessions(const Sessions&) = delete;
  Sessions& operator=(const Sessions&) = delete;

  // Opens `uri` (empty: the configured source) and starts a pipeline on it. kFailedPrecondition
  // while a session runs or the previous one is still being stopped; the source's own error when it
  // cannot be opened or started (nothing is left behind then, not even an empty directory).
  Expected<SessionInfo> StartSession(const std::string& uri);
  // Asks the running session to stop; its final map is solved and written on the worker thread.
  // Without a running session: the last session's state, nothing done.
  SessionInfo StopSession();
  // Drops the running session's map (no final solve) and starts a new session on the same source
  // (the last session's source when none runs), both on the worker thread. Returns the new
  // session's id; a source that cannot be reopened is reported as a warning event.
  Expected<SessionInfo> Reset();
  // New settings (configured source, session root, pipeline options; not log or list_sources) for
  // the sessions started from now on (SIGHUP); the running session keeps its own.
  void Reconfigure(const SessionsOptions& options);
  // Stops the running session with its final map and waits for every pending stop (SIGTERM).
  void Shutdown();

  // The answer to one control request (the server's ControlHandler).
  v1::ControlReply Answer(const v1::ControlRequest& request, v1::Error* error);

  SessionInfo Current() const;               // the running session, or the last one (running false)
  pipeline::PipelineStats Stats() const;     // of the running session, or of the last one
  bool CurrentSourceFinished() const;        // a finite source was fully processed, its map final
  server::Server& server() { return *server_; }

 private:
  struct Running;
  explicit Sessions(SessionsOptions options);
  // With mutex_ held; `id` empty: a new one.
  Expected<SessionInfo> StartLocked(const std::string& uri, const std::string& id = "");
  void Enqueue(std::function<void()> job);
  void WorkerLoop();
  void StopRunning(const std::shared_ptr<Running>& running, bool solve_final_map);  // on the worker
  void Log(const std::string& line) const;
  void PublishSessionEvent(const std::string& started, const std::string& stopped);
  std::string NewSessionId();

  SessionsOptions options_;
  pipeline::MapBoard board_;
  std::unique_ptr<server::Server> server_;

  mutable std::mutex mutex_;
  std::shared_ptr<Running> running_;  // shared with the worker job that stops it
  SessionInfo last_;
  pipeline::PipelineStats last_stats_;
  int stops_pending_ = 0;
  std::condition_variable stops_cv_;
  int ids_issued_ = 0;
  bool shut_down_ = false;

  std::mutex jobs_mutex_;
  std::condition_variable jobs_cv_;
  std::deque<std::function<void()>> jobs_;
  bool worker_stop_ = false;
  std::thread worker_;
};

}  // namespace parasight::daemon
