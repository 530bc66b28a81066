#pragma once
// History on join: a subscription that asks for the run's past (SubscribeRequest.from_sim_time)
// gets it replayed from the run's spec and change log on a download thread, on the
// subscription's own grid (seq = tick / every, as its live frames), with the step and change
// events of that past, and paced by the subscription's credit: the replay yields its thread
// whenever the reader has no room and is posted again when it has. The run's lock is taken only
// to hand each batch over (so a batch never interleaves with live frames), to learn the run's
// later changes, and to join: once the replay has reached the tick the run is at, the subscriber
// stops catching up (fanout.hpp) and the live stream continues from the next tick, with no gap
// and no duplicate, after an EVENT_TYPE_HISTORY_END. A run that can wait (as fast as possible,
// a multiple of real time) waits for the join; a real-time run is caught up with.

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "biped/run.hpp"
#include "biped/server/codec.hpp"
#include "biped/server/manager.hpp"
#include "downloads.hpp"
#include "live_run.hpp"

namespace biped::server {

struct HistoryPlan {
  std::weak_ptr<LiveRun> run;
  std::uint64_t subscription = 0;
  std::weak_ptr<StreamSink> sink;
  Encoding encoding = Encoding::kJson;
  long every = 1;      // the subscription's grid, ticks
  long from_tick = 0;  // the first tick of the past it asked for
  /// Where the replay starts: a checkpoint of the run at or before from_tick (null: tick 0).
  std::shared_ptr<const biped::Run> start;
  std::shared_ptr<StreamCredit> credit;
  std::shared_ptr<const Model> model;
  /// Called with the run's lock held once the subscriber has joined (a run that waited for it
  /// goes on).
  std::function<void(LiveRun&)> joined;
};

/// Starts replaying `plan`'s past on `downloads`' threads. The subscriber is in the run's
/// fanout, catching up.
void start_history(HistoryPlan plan, Downloads& downloads);

}  // namespace biped::server
