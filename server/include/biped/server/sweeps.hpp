#pragma once
// Parameter sweeps on the server: a SweepRequest carries a sweep file (docs/sweeps.md); every
// point runs with io::run_point, the function `biped-sim sweep` uses, so the table is the same
// bytes. Points run as fast as possible on `sweep-threads` threads (default: one fewer than the
// workers, at least one) in the
// SCHED_IDLE class (or, where that is refused, at nice +kSweepNice): any simulation worker,
// pacer or network thread that wakes preempts a sweep point at once, and one core's worth of
// threads is always left to live runs, so a big sweep does not make real-time runs stutter.
// Several sweeps take turns point by point.
// A sweep belongs to its connection: it is cancelled when the connection closes. Cancelling
// stops handing out points; the points already running finish and their rows are kept.
//
// The same threads compute gait analyses (AnalyzeRequest, docs/stability.md): an analysis is one
// task, taking its turn beside the sweeps' points; it reports each orbit as it is found and
// stops at its next Newton iteration when cancelled. Analyses count against the same limits
// (max-sweeps-per-connection, max-sweeps).

#include <cstdint>
#include <memory>
#include <string>

#include "biped/server/codec.hpp"
#include "biped/server/config.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::server {

/// Where a sweep's progress and result go (a WebSocket session). Called from sweep threads;
/// an implementation hands the message to its own strand and never drops it.
class SweepSink {
 public:
  virtual ~SweepSink() = default;
  virtual void push_sweep(const v1::ServerMessage& message, Encoding encoding) = 0;
};

/// Shortest wall time between two progress messages of a sweep, s (the last always goes).
constexpr double kSweepProgressInterval = 0.1;

/// Niceness added to sweep threads where SCHED_IDLE is refused (Linux: per thread).
constexpr int kSweepNice = 10;

class Sweeps {
 public:
  /// Limits from config.limits (max-sweep-points, max-sweeps-per-connection, max-sweeps);
  /// config.sweep_threads threads.
  explicit Sweeps(const Config& config);
  ~Sweeps();
  Sweeps(const Sweeps&) = delete;
  Sweeps& operator=(const Sweeps&) = delete;

  /// Validates the sweep (every point, as biped-sim does) and queues it. Throws RequestError
  /// (invalid_parameter naming the field, out_of_range for a bad shard or too many points,
  /// too_many_sweeps).
  v1::SweepStarted start(const v1::SweepRequest& request, Encoding encoding, std::uint64_t owner,
                         const std::weak_ptr<SweepSink>& sink);
  /// Cancels a running sweep (any connection may). Throws RequestError(unknown_sweep).
  v1::CancelSweepReply cancel(const v1::CancelSweepRequest& request);
  /// Validates the analysis (its run request as createRun checks it, its kind and range) and
  /// queues it. Throws RequestError (invalid_parameter or invalid_value naming the field,
  /// unknown_scenario, too_many_sweeps).
  v1::AnalysisStarted analyze(const v1::AnalyzeRequest& request, Encoding encoding, std::uint64_t owner,
                              const std::weak_ptr<SweepSink>& sink);
  /// Cancels a running analysis (any connection may). Throws RequestError(unknown_analysis).
  v1::CancelAnalysisReply cancel_analysis(const v1::CancelAnalysisRequest& request);
  /// Cancels every sweep and analysis the closed connection owned.
  void connection_closed(std::uint64_t owner);
  /// Stops handing out points (shutdown); the threads end after their current point and are
  /// joined by the destructor. Returns at once.
  void stop();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace biped::server
