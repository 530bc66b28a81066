#include "net/outbound_queue.hpp"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>

namespace biped::server::net {

std::size_t frames_kept(const Limits& limits, double rate_hz) {
  const std::size_t floor = std::max<std::size_t>(1, limits.frames_per_subscription);
  // (a rate the manager will refuse still gets a sane queue until it does)
  if (!(rate_hz > 0.0)) return floor;
  const double frames = std::ceil(std::min(rate_hz, limits.max_rate_hz) * limits.frame_queue_s);
  return std::max(floor, static_cast<std::size_t>(std::min(frames, 1e9)));
}

OutboundQueue::~OutboundQueue() {
  metrics_.queue_bytes.fetch_sub(static_cast<std::int64_t>(control_bytes_ + stream_bytes_),
                                 std::memory_order_relaxed);
}

const std::string& OutboundQueue::add_subscription(std::uint64_t id, std::string run_id, Encoding encoding,
                                                   double rate_hz, std::shared_ptr<StreamCredit> credit) {
  Subscription& s = subs_[id];
  s.id_text = fmt::format("s{}", id);
  s.run_id = std::move(run_id);
  s.encoding = encoding;
  s.credit = std::move(credit);
  s.max_frames = frames_kept(limits_, rate_hz);
  return s.id_text;
}

void OutboundQueue::add_raw_subscription(std::uint64_t id, std::string run_id, double rate_hz) {
  add_subscription(id, std::move(run_id), Encoding::kBinary, rate_hz);
  subs_[id].raw = true;
}

void OutboundQueue::give_back_all(Subscription& s) {
  if (!s.credit) return;
  for (const auto& f : s.frames) {
    if (f.counted) s.credit->give_back();
  }
  for (const bool counted : s.event_counted) {
    if (counted) s.credit->give_back();
  }
}

void OutboundQueue::remove_subscription(std::uint64_t id) {
  auto it = subs_.find(id);
  if (it != subs_.end()) drop(it);
}

const std::string* OutboundQueue::run_of(std::uint64_t id) const {
  auto it = subs_.find(id);
  return it == subs_.end() ? nullptr : &it->second.run_id;
}

std::vector<std::pair<std::uint64_t, std::string>> OutboundQueue::take_subscriptions() {
  std::vector<std::pair<std::uint64_t, std::string>> out;
  out.reserve(subs_.size());
  for (auto& [id, s] : subs_) {
    give_back_all(s);
    out.emplace_back(id, std::move(s.run_id));
  }
  subs_.clear();
  ready_.clear();
  account_stream(-static_cast<std::int64_t>(stream_bytes_));
  return out;
}

void OutboundQueue::drop(SubscriptionMap::iterator it) {
  std::size_t bytes = 0;
  for (const auto& f : it->second.frames) bytes += f.body->size();
  for (const auto& e : it->second.events) bytes += e.size();
  account_stream(-static_cast<std::int64_t>(bytes));
  give_back_all(it->second);
  subs_.erase(it);  // a stale id left in ready_ is skipped
}

void OutboundQueue::push_control(std::string data, bool binary) {
  control_bytes_ += data.size();
  metrics_.queue_bytes.fetch_add(static_cast<std::int64_t>(data.size()), std::memory_order_relaxed);
  control_.push_back({std::move(data), binary});
}

void OutboundQueue::push_frame(std::uint64_t sub, const std::shared_ptr<const std::string>& body,
                               std::uint32_t seq, bool counted) {
  auto it = subs_.find(sub);
  if (it == subs_.end() || streams_stopped_) {
    if (it != subs_.end() && counted && it->second.credit) it->second.credit->give_back();
    return;
  }
  Subscription& s = it->second;
  // (counted frames, a lossless stream's, are neither dropped nor count against the cap)
  if (!counted && (s.frames.size() - s.counted_frames >= s.max_frames ||
                   stream_bytes_ + body->size() > limits_.send_budget_bytes)) {
    ++s.missed;
    metrics_.frames_dropped_total.fetch_add(1, std::memory_order_relaxed);
    auto oldest = std::find_if(s.frames.begin(), s.frames.end(), [](const PendingFrame& f) { return !f.counted; });
    if (oldest == s.frames.end()) return;  // over the connection's budget: this frame goes
    // newest wins: the oldest unsent frame makes room
    account_stream(-static_cast<std::int64_t>(oldest->body->size()));
    s.frames.erase(oldest);
  }
  s.frames.push_back({body, seq, s.next_order++, counted});
  s.counted_frames += counted ? 1 : 0;
  account_stream(static_cast<std::int64_t>(body->size()));
  mark_ready(sub, s);
}

void OutboundQueue::push_event(std::uint64_t sub, v1::Event event, bool counted) {
  auto it = subs_.find(sub);
  if (it == subs_.end() || streams_stopped_) {
    if (it != subs_.end() && counted && it->second.credit) it->second.credit->give_back();
    return;
  }
  Subscription& s = it->second;
  if (!counted && s.events.size() >= limits_.events_per_subscription) {
    if (s.event_counted.front() && s.credit) s.credit->give_back();
    account_stream(-static_cast<std::int64_t>(s.events.front().size()));
    s.events.pop_front();
    s.event_orders.pop_front();
    s.event_counted.pop_front();
    ++s.events_missed;
    metrics_.events_dropped_total.fetch_add(1, std::memory_order_relaxed);
  }
  if (event.type() == v1::EVENT_TYPE_DELETED) s.ended = true;
  event.set_subscription_id(s.id_text);
  event.set_missed(s.events_missed);
  v1::ServerMessage m;
  *m.mutable_event() = std::move(event);
  s.events.push_back(encode(m, s.encoding));
  s.event_orders.push_back(s.next_order++);
  s.event_counted.push_back(counted);
  account_stream(static_cast<std::int64_t>(s.events.back().size()));
  mark_ready(sub, s);
}

bool OutboundQueue::next(Message& out, std::size_t stream_room) {
  refused_bytes_ = 0;
  if (!control_.empty()) {
    out.data = std::move(control_.front().data);
    out.binary = control_.front().binary;
    out.kind = Kind::kControl;
    control_.pop_front();
    control_bytes_ -= out.data.size();
    metrics_.queue_bytes.fetch_sub(static_cast<std::int64_t>(out.data.size()), std::memory_order_relaxed);
    return true;
  }
  if (streams_stopped_) return false;
  while (!ready_.empty()) {
    const std::uint64_t sub = ready_.front();
    auto it = subs_.find(sub);
    Subscription* s = it == subs_.end() ? nullptr : &it->second;
    const bool event_first = s != nullptr && !s->events.empty() &&
                             (s->frames.empty() || s->event_orders.front() < s->frames.front().order);
    if (s == nullptr || (!event_first && s->frames.empty())) {
      ready_.pop_front();
      if (s != nullptr) s->ready = false;
      continue;
    }
    if (event_first) {
      if (s->events.front().size() > stream_room) {
        refused_bytes_ = s->events.front().size();
        return false;
      }
      out.data = std::move(s->events.front());
      s->events.pop_front();
      s->event_orders.pop_front();
      if (s->event_counted.front() && s->credit) s->credit->give_back();
      s->event_counted.pop_front();
      account_stream(-static_cast<std::int64_t>(out.data.size()));
      out.kind = Kind::kEvent;
    } else {
      const auto& f = s->frames.front();
      std::string data = s->raw ? *f.body : encode_frame_message(*f.body, s->encoding, s->id_text, f.seq, s->missed);
      if (data.size() > stream_room) {
        refused_bytes_ = data.size();
        return false;
      }
      out.data = std::move(data);
      account_stream(-static_cast<std::int64_t>(f.body->size()));
      if (f.counted) {
        --s->counted_frames;
        if (s->credit) s->credit->give_back();
      }
      s->frames.pop_front();
      out.kind = Kind::kFrame;
    }
    out.binary = s->encoding == Encoding::kBinary;
    ready_.pop_front();
    s->ready = false;
    if (!s->events.empty() || !s->frames.empty()) {
      mark_ready(sub, *s);
    } else if (s->ended) {
      subs_.erase(it);
    }
    return true;
  }
  return false;
}

void OutboundQueue::mark_ready(std::uint64_t sub, Subscription& s) {
  if (!s.ready) {
    s.ready = true;
    ready_.push_back(sub);
  }
}

void OutboundQueue::account_stream(std::int64_t delta) {
  stream_bytes_ = static_cast<std::size_t>(static_cast<std::int64_t>(stream_bytes_) + delta);
  metrics_.queue_bytes.fetch_add(delta, std::memory_order_relaxed);
}

}  // namespace biped::server::net
