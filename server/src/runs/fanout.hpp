#pragma once
// Fan-out: the subscribers of one run and what each is sent. Frames are decimated to each
// subscriber's rate and encoded once per encoding per tick; a fast subscriber's step events
// ride with its next frame (one write instead of several). The sink (a session's mailbox)
// decides what a slow reader gets. Not thread-safe: the run's mutex guards it.

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "biped/run.hpp"
#include "biped/server/codec.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/metrics.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::server {

/// Subscribers at this rate or more get their step events with their next frame, Hz.
inline constexpr double kHeldEventsMinRateHz = 20.0;

struct Subscriber {
  std::uint64_t id = 0;
  std::weak_ptr<StreamSink> sink;
  Encoding encoding = Encoding::kJson;
  /// A frame every `every` ticks.
  long every = 1;
  // A subscriber at kHeldEventsMinRateHz or more gets the step events (touchdown, liftoff, step
  // complete, apex, scuff) with its next frame, in the same write, instead of one write each:
  // they wait at most one frame interval. Every other event sends them at once, ahead of it.
  bool holds_events = false;
  std::vector<v1::Event> held;
  /// The tick of the last frame it was sent (-1: none yet).
  long last_frame_tick = -1;
};

class Fanout {
 public:
  explicit Fanout(Metrics& metrics) : metrics_(&metrics) {}
  Fanout(const Fanout&) = delete;
  Fanout& operator=(const Fanout&) = delete;

  std::size_t size() const { return subs_.size(); }
  bool empty() const { return subs_.empty(); }
  /// Adds a subscriber and sends it `current` (the run's state now) as its first frame.
  void add(Subscriber s, const std::string& run_id, long tick, const Frame& current);
  /// Removes subscriber `id`; false when it is not one.
  bool remove(std::uint64_t id);
  /// Forgets every subscriber.
  void clear();
  /// `e` to every subscriber (its run id set here); drops subscribers whose sink is gone.
  void broadcast(const std::string& run_id, v1::Event& e);
  /// The frames due at `tick` for `run`, encoded at most once per encoding; `current` is the
  /// tick's frame when the caller has it already.
  void publish(const std::string& run_id, long tick, const biped::Run& run, const Frame* current);
  /// The run ended at `tick` (fell, finished or stopped) in state `last`: every subscriber
  /// whose last frame is of an earlier tick gets `last` as one more frame, numbered with the
  /// next multiple of its interval (seq = ceil(tick / every)). Call it before the event that
  /// says the run ended.
  void publish_final(const std::string& run_id, long tick, const Frame& last);
  /// Sends every held event now (the run stops being stepped without an event that would).
  void release_held();
  /// Sends every subscriber `current` as a frame of `tick` (after a reset).
  void snapshot(const std::string& run_id, long tick, const Frame& current);

 private:
  void send_held(Subscriber& s, StreamSink& sink);
  void drop(std::size_t i);

  Metrics* metrics_;
  std::vector<Subscriber> subs_;
};

}  // namespace biped::server
