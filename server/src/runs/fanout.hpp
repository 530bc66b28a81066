#pragma once
// Fan-out: the subscribers of one run and what each is sent. Frames are decimated to each
// subscriber's rate and encoded once per encoding per tick; a fast subscriber's step events
// ride with its next frame (one write instead of several). The sink (a session's mailbox)
// decides what a slow reader gets (newest wins), except for a lossless subscriber: its frames
// and events are counted against its credit (StreamCredit), and a run that can wait (as fast as
// possible, or a multiple of real time) waits while one has no room; a real-time run cannot,
// and a lossless subscriber a second behind it is told so and gets newest-wins from then on. A
// subscriber catching up on the run's past (history.hpp) gets no live frames until it joins;
// its state events wait for the join. Not thread-safe: the run's mutex guards it.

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
  /// Paces a lossless subscriber, and a replayed past (null when it has neither).
  std::shared_ptr<StreamCredit> credit;
  bool lossless = false;
  /// Its past is being replayed: live frames and step events are the replay's to send.
  bool catching_up = false;
  std::vector<v1::Event> deferred;  // state events while catching up, sent when it joins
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
  /// Whether the run may wait for its readers (false for a real-time run).
  void set_can_wait(bool can_wait) { can_wait_ = can_wait; }
  /// A subscriber the run should wait for: one catching up, or a lossless one without room.
  /// Null when there is none.
  const Subscriber* waiting_for() const;
  /// The subscriber `id`, or null.
  Subscriber* find(std::uint64_t id);
  /// Ends subscriber `id`'s catching up: its deferred events go now, live frames follow.
  void join(std::uint64_t id);
  /// The shared body of a frame of `run_id` in `encoding`.
  static std::shared_ptr<const std::string> encode_body(const std::string& run_id, const Frame& f, Encoding encoding);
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
  /// says the run ended. (One catching up gets it from its replay.)
  void publish_final(const std::string& run_id, long tick, const Frame& last);
  /// Sends every held event now (the run stops being stepped without an event that would).
  void release_held();
  /// Sends every subscriber `current` as a frame of `tick` (after a reset).
  void snapshot(const std::string& run_id, long tick, const Frame& current);

 private:
  void send_held(Subscriber& s, StreamSink& sink);
  void send_event(Subscriber& s, StreamSink& sink, const v1::Event& e);
  void send_frame(Subscriber& s, StreamSink& sink, const std::shared_ptr<const std::string>& body, long tick,
                  std::uint32_t seq);
  void drop(std::size_t i);

  Metrics* metrics_;
  std::vector<Subscriber> subs_;
  bool can_wait_ = true;
  std::size_t pacers_ = 0;  // subscribers lossless or catching up
};

}  // namespace biped::server
