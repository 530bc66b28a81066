#pragma once
// The simulation manager owns every run. Runs step on a worker pool (never on a network
// thread), each through the core's run driver (biped::Run: the 1 ms tick biped-sim and sweeps
// use), with live parameter changes applied only between two ticks and logged with their tick. A run's
// trajectory therefore depends only on its request and its change log, never on load, pacing
// or who watches; downloads replay the run from those two instead of keeping every row.
//
// Pacing: a pacer thread wakes every `tick_ms` and hands each real-time (or xN) run that is
// behind its wall-clock target to the pool; an as-fast-as-possible run re-queues itself in
// chunks so that runs share the workers fairly. After each tick, the frames due for each
// subscriber (every k-th tick, k from the subscriber's rate) are encoded once per encoding and
// pushed to the subscriber's sink, which decides what a slow reader gets (newest wins).
//
// With a data folder (Config::data_dir) each client's run is also recorded as it steps
// (recording.hpp: request, changes, steps, rows), and the recordings found there at start are
// listed as ended runs that live only in their files, as do recorded runs past their retention.

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>

#include "biped/server/codec.hpp"
#include "biped/server/config.hpp"
#include "biped/server/request_error.hpp"
#include "biped/server/metrics.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::server {

/// Flow control of a stream that loses nothing (a lossless subscription, or a subscription's
/// replayed history): the producer has at most `window()` counted messages on their way that
/// the session has not yet taken for writing. The producer take()s one per counted message; the
/// session gives it back as it takes the message (or drops it with its subscription); a producer
/// without room asks to be woken once half the window is free. Thread-safe.
class StreamCredit {
 public:
  explicit StreamCredit(long window) : window_(window) {}
  long window() const { return window_; }
  long outstanding() const { return outstanding_.load(std::memory_order_acquire); }
  bool has_room() const { return outstanding() < window_; }
  /// Producer: a counted message is on its way.
  void take() { outstanding_.fetch_add(1, std::memory_order_acq_rel); }
  /// Session: a counted message has been taken for writing, or dropped.
  void give_back();
  /// Producer: `wake` is called once (from whichever thread frees the room, or now) when at
  /// most half the window is outstanding. A later call replaces an earlier one not yet made.
  void wake_when_room(std::function<void()> wake);

 private:
  const long window_;
  std::atomic<long> outstanding_{0};
  std::mutex mu_;
  std::function<void()> wake_;  // guarded by mu_
};

/// Where a subscription's stream goes (a WebSocket session). Called from worker threads; an
/// implementation only hands the message over to its network thread (the session's mailbox).
/// A `counted` message belongs to a lossless stream: it is never dropped for a slow reader
/// (the producer has taken credit for it) and gives its credit back when taken for writing.
class StreamSink {
 public:
  virtual ~StreamSink() = default;
  /// A frame of `subscription`; `body` is shared by every reader of the same tick and encoding.
  virtual void push_frame(std::uint64_t subscription, std::shared_ptr<const std::string> body,
                          std::uint32_t seq, bool counted = false) = 0;
  /// An event of `subscription` (its subscription_id and missed fields are the sink's to fill).
  virtual void push_event(std::uint64_t subscription, const v1::Event& event, bool counted = false) = 0;
};

/// Hand-overs held back while a worker steps a group of runs. A sink pushed to while a batch
/// is open on its thread may register a flush (once per key) instead of waking its network
/// thread at once; the flushes run when the batch closes. The manager opens one around each
/// group of paced runs a worker steps and around each chunk of an as-fast-as-possible run, so
/// a network thread is woken once for what many runs produced.
class HandOverBatch {
 public:
  HandOverBatch();
  ~HandOverBatch();
  HandOverBatch(const HandOverBatch&) = delete;
  HandOverBatch& operator=(const HandOverBatch&) = delete;
  /// True while a batch is open on this thread.
  static bool open();
  /// Runs `flush(key)` when this thread's batch closes, once however often it is deferred.
  static void defer(void* key, void (*flush)(void*));
};

enum class DownloadKind { kTrajectoryCsv, kSummaryJson, kRecordingMcap };

struct Download {
  int status = 200;
  std::string content_type;
  std::string body;
};

/// Where a download goes as it is made (an HTTP session). Called from a download thread. An
/// answer is either `complete` (an error, or a small body, whole) or `begin`, `write`... `end`.
class DownloadSink {
 public:
  virtual ~DownloadSink() = default;
  /// The whole answer at once.
  virtual void complete(Download whole) = 0;
  /// The start of a streamed answer (status 200) of this content type.
  virtual void begin(std::string content_type) = 0;
  /// The next piece of the body. May wait while the connection holds too much unsent; returns
  /// false when the client has gone (the download stops).
  virtual bool write(std::string piece) = 0;
  /// The end of a streamed answer; `ok` false when it broke off (the connection is closed
  /// without the body's end, so the client sees it incomplete).
  virtual void end(bool ok) = 0;
};

class Manager {
 public:
  Manager(const Config& config, Metrics& metrics);
  ~Manager();
  Manager(const Manager&) = delete;
  Manager& operator=(const Manager&) = delete;

  /// Starts the workers, the pacer and (if configured) the demo run.
  void start();
  /// Stops stepping and joins every thread. Runs stay readable.
  void stop();

  // Requests, called from session strands; each throws RequestError. `connection` is the
  // asking connection (0: the server itself); its runs belong to the owner token it holds.

  /// Binds `connection` to `token` (a hello's ownerToken; empty: keeps the one it holds) and
  /// returns the token it holds now. Its runs, and every run of `token`, are the connection's
  /// to steer; the runs of a token it gave up wait for their owner (Limits::orphan_grace_s).
  std::string attach_owner(std::uint64_t connection, const std::string& token);
  v1::CreateRunReply create_run(const v1::CreateRunRequest& request, std::uint64_t connection);
  v1::ListRunsReply list_runs() const;
  v1::RunInfo get_run(const std::string& run_id) const;
  /// Carries out a control request. Every action but STEP is done when it returns, with the
  /// run's info; STEP's ticks run on a worker (never on the caller's thread) and `stepped` is
  /// called there with the run's info when they are done (nullopt is returned).
  std::optional<v1::RunInfo> control(const v1::ControlRunRequest& request, std::uint64_t connection,
                                     std::function<void(v1::RunInfo)> stepped);
  v1::SetParamsReply set_params(const v1::SetParamsRequest& request, std::uint64_t connection);
  /// A push on the run's torso from its next tick (two live changes, on now and off when it
  /// ends: both logged, recorded and broadcast as parameter changes).
  v1::PushReply push(const v1::PushRequest& request, std::uint64_t connection);
  /// Adds a subscriber and pushes it a frame of the run's current state; or, when it asks for
  /// the run's past (from_sim_time), replays that first on a download thread and joins the live
  /// stream after it. `credit` (the session's, registered with its queue) paces a lossless
  /// subscription and a replayed past; it is required for either.
  v1::SubscribeReply subscribe(const v1::SubscribeRequest& request, Encoding encoding,
                               std::uint64_t subscription, const std::weak_ptr<StreamSink>& sink,
                               const std::shared_ptr<StreamCredit>& credit = nullptr);
  void unsubscribe(const std::string& run_id, std::uint64_t subscription);
  /// A connection closed. When it was the last to hold its owner token, that owner's unfinished
  /// runs go on for Limits::orphan_grace_s, then pause (a later connection presenting the
  /// token takes them back at any time).
  void connection_closed(std::uint64_t connection);

  /// Replays the run on a download thread (a run kept only as a recording: reads its file)
  /// into `sink`, a trajectory piece by piece as it is replayed.
  void download(const std::string& run_id, DownloadKind kind, const std::shared_ptr<DownloadSink>& sink);

  std::string demo_run_id() const;
  std::uint64_t next_subscription_id();
  /// Server info for HelloReply (limits, scenarios, parameters).
  void describe(v1::HelloReply& out) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace biped::server
