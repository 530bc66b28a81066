#pragma once
// The simulation manager owns every run. Runs step on a worker pool (never on a network
// thread), always on the 1 ms grid `advance_to(k * 1e-3)` that biped-sim uses, with live
// parameter changes applied only between two ticks and logged with their tick. A run's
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

#include <cstdint>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>

#include "biped/server/codec.hpp"
#include "biped/server/config.hpp"
#include "biped/server/metrics.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::server {

/// A request the manager refuses; becomes an Error reply.
struct RequestError : std::runtime_error {
  RequestError(std::string code_, const std::string& message, std::string field_ = "")
      : std::runtime_error(message), code(std::move(code_)), field(std::move(field_)) {}
  std::string code;
  std::string field;
};

/// Where a subscription's stream goes (a WebSocket session). Called from worker threads; an
/// implementation only hands the message over to its network thread (the session's mailbox).
class StreamSink {
 public:
  virtual ~StreamSink() = default;
  /// A frame of `subscription`; `body` is shared by every reader of the same tick and encoding.
  virtual void push_frame(std::uint64_t subscription, std::shared_ptr<const std::string> body,
                          std::uint32_t seq) = 0;
  /// An event of `subscription` (its subscription_id and missed fields are the sink's to fill).
  virtual void push_event(std::uint64_t subscription, const v1::Event& event) = 0;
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

enum class DownloadKind { kTrajectoryCsv, kSummaryJson };

struct Download {
  int status = 200;
  std::string content_type;
  std::string body;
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

  // Requests, called from session strands; each throws RequestError.
  v1::CreateRunReply create_run(const v1::CreateRunRequest& request, std::uint64_t owner);
  v1::ListRunsReply list_runs() const;
  v1::RunInfo get_run(const std::string& run_id) const;
  v1::RunInfo control(const v1::ControlRunRequest& request);
  v1::SetParamsReply set_params(const v1::SetParamsRequest& request);
  /// Adds a subscriber and pushes it a frame of the run's current state.
  v1::SubscribeReply subscribe(const v1::SubscribeRequest& request, Encoding encoding,
                               std::uint64_t subscription, const std::weak_ptr<StreamSink>& sink);
  void unsubscribe(const std::string& run_id, std::uint64_t subscription);
  /// Stops the unfinished runs a closed connection owned (they stay downloadable).
  void connection_closed(std::uint64_t owner);

  /// Replays the run on the worker pool (a run kept only as a recording: reads its file);
  /// `done` is called there with the result.
  void download(const std::string& run_id, DownloadKind kind,
                std::function<void(Download)> done);

  std::string demo_run_id() const;
  std::uint64_t next_subscription_id();
  /// Server info for HelloReply (limits, scenarios, parameters).
  void describe(v1::HelloReply& out) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace biped::server
