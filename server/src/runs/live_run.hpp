#pragma once
// A run as the server holds it: the core's run driver, who owns it, how it is paced, its
// status, its subscribers and its recording. The run's mutex guards everything it changes.

#include <atomic>
#include <chrono>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "biped/run.hpp"
#include "biped/server/recording.hpp"
#include "biped/v1/biped.pb.h"
#include "fanout.hpp"

namespace biped::server {

using Clock = std::chrono::steady_clock;

// A STEP request's ticks still to run on a worker, and who to tell when they have.
struct StepJob {
  long remaining = 0;
  std::function<void(v1::RunInfo)> done;
};

/// A live run keeps a copy of itself every this many ticks (10 s)...
inline constexpr long kCheckpointTicks = 10000;
/// ...and the latest this many: a past that starts within them is replayed from one of them.
inline constexpr std::size_t kCheckpoints = 6;

struct LiveRun {
  explicit LiveRun(Metrics& metrics) : fanout(metrics) {}

  // fixed at creation
  std::string id;
  std::string owner;  // the owner token (owners.hpp); the demo's is the operator's
  bool demo = false;
  v1::CreateRunRequest request;  // as created: a retry with its client key must match it
  std::string forked_from;       // the run this one was forked from, at simulated time forked_at
  double forked_at = 0.0;
  v1::Pacing pacing = v1::PACING_REALTIME;
  double speed = 1.0;
  bool afap = false;
  std::string client_key;

  std::mutex mu;  // guards everything below
  // the run itself: its spec, tick, change log and step log
  std::unique_ptr<biped::Run> driver;
  std::deque<StepJob> step_jobs;  // a paused run's STEP requests, oldest first
  v1::RunStatus status = v1::RUN_STATUS_RUNNING;
  std::string outcome;
  Clock::time_point origin;  // wall time of tick 0 at the run's pace
  Clock::time_point ended_at;
  Fanout fanout;  // its subscribers
  bool deleted = false;
  bool lag_logged = false;
  std::uint64_t generation = 0;  // counts resets: a replay of an earlier generation is void
  // copies of the run at the latest multiples of kCheckpointTicks, oldest first: where a
  // replay of a recent past starts (history.hpp)
  std::deque<std::shared_ptr<const biped::Run>> checkpoints;
  // set while the owner has no open connection: since when (the grace period counts from it)
  std::optional<Clock::time_point> away_since;
  // the run's recording in --data-dir (kept after the run ends: a reset appends to it)
  std::unique_ptr<recording::Writer> rec;
  std::filesystem::path file;  // empty: not recorded

  const Simulation& sim() const { return driver->sim(); }
  long tick() const { return driver->tick_index(); }
  const RunSpec& spec() const { return driver->spec(); }

  std::weak_ptr<LiveRun> self;
  std::atomic<bool> scheduled{false};  // a service job is queued or running
  std::atomic<bool> paced_running{false};
};

inline bool ended(v1::RunStatus s) {
  return s == v1::RUN_STATUS_FINISHED || s == v1::RUN_STATUS_FALLEN || s == v1::RUN_STATUS_STOPPED ||
         s == v1::RUN_STATUS_INTERRUPTED;
}

}  // namespace biped::server
