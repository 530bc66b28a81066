#pragma once
// What one WebSocket connection has still to send, and in which order; no sockets here, so the
// dropping rules are tested on their own (tests/server/test_outbound_queue.cpp).
//
// Control replies come first and are never dropped (the session stops reading requests while
// too many wait). Then the subscriptions take turns, one message each: a subscription sends its
// queued events and frames in the order they arrived. It keeps at most `frame_queue_s` of
// unsent frames at its rate, and at least `frames_per_subscription` (frames_kept): enough to
// ride out a stall of the server or the network without a loss, little enough that a reader
// that stalls resumes with frames no older than that. Beyond it, or beyond the connection's
// `send_budget_bytes`, the oldest unsent frame gives way to the newest and is counted as
// missed, a count the next frame written carries. Events are kept up to
// `events_per_subscription`, then the oldest go, counted in the next event's `missed`.
// A counted message (of a lossless stream: a lossless subscription, or a replayed past) is
// never dropped: its producer holds credit for it (StreamCredit), given back here as the message
// is taken for writing, so what waits stays within the credit's window.
// Every queued byte is also counted in Metrics::queue_bytes. This is the connection's only
// queue of stream messages: the session hands the kernel no more than the reader's window
// takes (ws_session_impl.hpp).

#include <cstddef>
#include <cstdint>
#include <deque>
#include <limits>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "biped/server/codec.hpp"
#include "biped/server/config.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/metrics.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::server::net {

/// Unsent frames a subscription at `rate_hz` (frames per second of wall time) keeps: its
/// `frame_queue_s` of frames, at least `frames_per_subscription`.
std::size_t frames_kept(const Limits& limits, double rate_hz);

class OutboundQueue {
 public:
  enum class Kind { kControl, kEvent, kFrame };

  /// One message ready to be written as one WebSocket message.
  struct Message {
    std::string data;
    bool binary = false;
    Kind kind = Kind::kControl;
  };

  OutboundQueue(const Limits& limits, Metrics& metrics) : limits_(limits), metrics_(metrics) {}
  ~OutboundQueue();
  OutboundQueue(const OutboundQueue&) = delete;
  OutboundQueue& operator=(const OutboundQueue&) = delete;

  // ---- subscriptions ----

  /// Registers subscription `id` of run `run_id` at `rate_hz`; its messages are encoded in
  /// `encoding`; `credit` (null when it has no lossless part) gets back what its counted
  /// messages took. Returns its id as the client sees it ("s<id>").
  const std::string& add_subscription(std::uint64_t id, std::string run_id, Encoding encoding,
                                      double rate_hz = 0.0,
                                      std::shared_ptr<StreamCredit> credit = nullptr);
  /// Registers subscription `id` whose frames are written as they were pushed (binary, no
  /// per-subscription fields added: the Foxglove endpoint's messages, made whole by its session).
  void add_raw_subscription(std::uint64_t id, std::string run_id, double rate_hz);
  /// Forgets a subscription and drops whatever it still had queued. Unknown ids are ignored.
  void remove_subscription(std::uint64_t id);
  /// The run of a subscription, or null when there is no such subscription (never was, was
  /// removed, or its run ended and its last message has been taken).
  const std::string* run_of(std::uint64_t id) const;
  std::size_t subscription_count() const { return subs_.size(); }
  /// Every subscription as (id, run id), and forgets them all with their queued messages.
  std::vector<std::pair<std::uint64_t, std::string>> take_subscriptions();

  // ---- input ----

  /// A control reply (an answer, an error, sweep progress): never dropped.
  void push_control(std::string data, bool binary);
  /// A frame of `sub`; `body` is the shared part of the frame (codec's encode_frame_body).
  /// A counted one is never dropped.
  void push_frame(std::uint64_t sub, const std::shared_ptr<const std::string>& body, std::uint32_t seq,
                  bool counted = false);
  /// An event of `sub`; its subscription_id and missed fields are filled here. A run's
  /// `deleted` event ends the subscription once it has been taken. A counted one is never dropped.
  void push_event(std::uint64_t sub, v1::Event event, bool counted = false);
  /// From now on stream messages are neither queued nor taken: only control replies go out
  /// (before the close handshake).
  void stop_streams() { streams_stopped_ = true; }

  // ---- output ----

  /// Moves the next message to write into `out`: control replies first, then the ready
  /// subscriptions round-robin. A stream message is taken only if it has at most `stream_room`
  /// bytes (the session passes what the reader's receive window still takes); otherwise it
  /// stays queued, where a newer frame may replace it. False when nothing is taken.
  bool next(Message& out, std::size_t stream_room = std::numeric_limits<std::size_t>::max());
  /// The size of the stream message the last next() left queued for want of room; 0 if none.
  std::size_t refused_bytes() const { return refused_bytes_; }

  /// Bytes of control replies waiting.
  std::size_t control_bytes() const { return control_bytes_; }
  /// Whether stream messages wait to be taken (none do once streams are stopped). Exact after
  /// a next() that took nothing.
  bool stream_waiting() const { return !streams_stopped_ && !ready_.empty(); }
  /// Bytes of stream messages waiting (frame bodies as shared, events encoded).
  std::size_t stream_bytes() const { return stream_bytes_; }

 private:
  struct PendingFrame {
    std::shared_ptr<const std::string> body;
    std::uint32_t seq = 0;
    std::uint64_t order = 0;
    bool counted = false;
  };
  struct Subscription {
    std::string id_text;
    std::string run_id;
    Encoding encoding = Encoding::kJson;
    std::size_t max_frames = 1;       // unsent frames kept (frames_kept)
    std::deque<PendingFrame> frames;  // unsent, oldest first
    std::size_t counted_frames = 0;   // of `frames`
    std::uint32_t missed = 0;
    std::uint32_t events_missed = 0;
    std::deque<std::string> events;  // encoded
    // arrival order of each queued event (frames carry theirs): sent in that order
    std::deque<std::uint64_t> event_orders;
    std::deque<bool> event_counted;
    std::shared_ptr<StreamCredit> credit;
    std::uint64_t next_order = 0;
    bool ready = false;  // in ready_
    bool ended = false;  // the run is gone: remove once drained
    bool raw = false;    // frames are whole messages (add_raw_subscription)
  };
  struct Control {
    std::string data;
    bool binary = false;
  };
  using SubscriptionMap = std::map<std::uint64_t, Subscription>;

  void mark_ready(std::uint64_t sub, Subscription& s);
  void drop(SubscriptionMap::iterator it);
  void account_stream(std::int64_t delta);
  // gives back the credit of every counted message `s` still holds
  static void give_back_all(Subscription& s);

  const Limits& limits_;
  Metrics& metrics_;
  std::deque<Control> control_;
  std::size_t control_bytes_ = 0;
  std::size_t stream_bytes_ = 0;
  SubscriptionMap subs_;
  std::deque<std::uint64_t> ready_;  // may hold ids since removed: skipped
  bool streams_stopped_ = false;
  std::size_t refused_bytes_ = 0;
};

}  // namespace biped::server::net
