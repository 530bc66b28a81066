#include "fanout.hpp"

#include <algorithm>
#include <cmath>

#include "biped/run.hpp"

namespace biped::server {
namespace {

bool rides_with_next_frame(v1::EventType t) {
  return t == v1::EVENT_TYPE_TOUCHDOWN || t == v1::EVENT_TYPE_LIFTOFF || t == v1::EVENT_TYPE_STEP_COMPLETE ||
         t == v1::EVENT_TYPE_APEX || t == v1::EVENT_TYPE_SCUFF;
}

// What a replay of the run's log makes again, so a subscriber catching up gets it from there.
bool replayed(v1::EventType t) { return rides_with_next_frame(t) || t == v1::EVENT_TYPE_PARAM_CHANGE; }

std::uint32_t seq(long tick, const Subscriber& s) { return static_cast<std::uint32_t>(tick / s.every); }

// Unsent frames of a lossless subscriber beyond which a real-time run (which cannot wait) gives
// up on it: a second of its frames, or its credit's window if that is more.
long lossless_limit(const Subscriber& s) {
  const long per_second = static_cast<long>(std::ceil(1.0 / (static_cast<double>(s.every) * kTickSeconds)));
  return std::max(s.credit->window(), per_second);
}

bool is_pacer(const Subscriber& s) { return s.lossless || s.catching_up; }

}  // namespace

void StreamCredit::give_back() {
  const long now = outstanding_.fetch_sub(1) - 1;
  if (now > window_ / 2) return;
  std::function<void()> wake;
  {
    std::lock_guard lock(mu_);
    wake.swap(wake_);
  }
  if (wake) wake();
}

void StreamCredit::wake_when_room(std::function<void()> wake) {
  {
    std::lock_guard lock(mu_);
    wake_ = std::move(wake);
  }
  if (outstanding() > window_ / 2) return;  // give_back will call it
  std::function<void()> now;
  {
    std::lock_guard lock(mu_);
    now.swap(wake_);
  }
  if (now) now();
}

std::shared_ptr<const std::string> Fanout::encode_body(const std::string& run_id, const Frame& f, Encoding enc) {
  return std::make_shared<const std::string>(encode_frame_body(f, run_id, enc));
}

void Fanout::add(Subscriber s, const std::string& run_id, long tick, const Frame& current) {
  if (!s.catching_up) {
    if (auto sink = s.sink.lock()) send_frame(s, *sink, encode_body(run_id, current, s.encoding), tick, seq(tick, s));
  }
  pacers_ += is_pacer(s) ? 1 : 0;
  subs_.push_back(std::move(s));
  metrics_->subscriptions.fetch_add(1, std::memory_order_relaxed);
}

bool Fanout::remove(std::uint64_t id) {
  for (std::size_t i = 0; i < subs_.size(); ++i) {
    if (subs_[i].id == id) {
      drop(i);
      return true;
    }
  }
  return false;
}

void Fanout::clear() {
  metrics_->subscriptions.fetch_sub(static_cast<std::int64_t>(subs_.size()), std::memory_order_relaxed);
  subs_.clear();
  pacers_ = 0;
}

void Fanout::drop(std::size_t i) {
  pacers_ -= is_pacer(subs_[i]) ? 1 : 0;
  subs_.erase(subs_.begin() + static_cast<long>(i));
  metrics_->subscriptions.fetch_sub(1, std::memory_order_relaxed);
}

Subscriber* Fanout::find(std::uint64_t id) {
  for (Subscriber& s : subs_) {
    if (s.id == id) return &s;
  }
  return nullptr;
}

const Subscriber* Fanout::waiting_for() const {
  if (pacers_ == 0 || !can_wait_) return nullptr;
  for (const Subscriber& s : subs_) {
    if (s.catching_up || (s.lossless && !s.credit->has_room())) return &s;
  }
  return nullptr;
}

void Fanout::join(std::uint64_t id) {
  Subscriber* s = find(id);
  if (s == nullptr || !s->catching_up) return;
  s->catching_up = false;
  pacers_ -= s->lossless ? 0 : 1;
  auto sink = s->sink.lock();
  if (!sink) return;
  for (const v1::Event& e : s->deferred) send_event(*s, *sink, e);
  s->deferred.clear();
}

void Fanout::send_event(Subscriber& s, StreamSink& sink, const v1::Event& e) {
  if (s.lossless) {
    s.credit->take();
    sink.push_event(s.id, e, true);
  } else {
    sink.push_event(s.id, e);
  }
}

void Fanout::send_frame(Subscriber& s, StreamSink& sink, const std::shared_ptr<const std::string>& body, long tick,
                        std::uint32_t seq) {
  s.last_frame_tick = tick;
  if (s.lossless && !can_wait_ && s.credit->outstanding() > lossless_limit(s)) {
    // a real-time run cannot wait: a lossless reader a second behind it gets newest-wins
    s.lossless = false;
    pacers_ -= s.catching_up ? 0 : 1;
    v1::Event e;
    e.set_type(v1::EVENT_TYPE_LOSSLESS_ENDED);
    e.set_sim_time(static_cast<double>(tick) * kTickSeconds);
    e.set_reason("the reader fell more than a second behind a real-time run, which cannot wait: newest-wins from here");
    sink.push_event(s.id, e);
  }
  if (s.lossless) {
    s.credit->take();
    sink.push_frame(s.id, body, seq, true);
  } else {
    sink.push_frame(s.id, body, seq);
  }
}

void Fanout::send_held(Subscriber& s, StreamSink& sink) {
  for (const v1::Event& e : s.held) send_event(s, sink, e);
  s.held.clear();
}

void Fanout::broadcast(const std::string& run_id, v1::Event& e) {
  e.set_run_id(run_id);
  const bool holdable = rides_with_next_frame(e.type());
  for (std::size_t i = 0; i < subs_.size();) {
    Subscriber& s = subs_[i];
    if (auto sink = s.sink.lock()) {
      if (s.catching_up) {
        // the replay sends the steps and changes; the state events wait for the join
        if (e.type() == v1::EVENT_TYPE_DELETED) {
          sink->push_event(s.id, e);
        } else if (!replayed(e.type())) {
          s.deferred.push_back(e);
        }
      } else if (holdable && s.holds_events) {
        s.held.push_back(e);
      } else {
        send_held(s, *sink);
        send_event(s, *sink, e);
      }
      ++i;
    } else {
      drop(i);
    }
  }
}

void Fanout::publish(const std::string& run_id, long tick, const biped::Run& run, const Frame* current) {
  std::shared_ptr<const std::string> bodies[2];
  Frame frame;
  bool have_frame = current != nullptr;
  if (current != nullptr) frame = *current;
  for (std::size_t i = 0; i < subs_.size();) {
    Subscriber& s = subs_[i];
    if (tick % s.every != 0 || s.catching_up) {
      ++i;
      continue;
    }
    auto sink = s.sink.lock();
    if (!sink) {
      drop(i);
      continue;
    }
    if (!have_frame) {
      frame = run.frame();
      have_frame = true;
    }
    auto& b = bodies[s.encoding == Encoding::kBinary ? 1 : 0];
    if (!b) b = encode_body(run_id, frame, s.encoding);
    send_held(s, *sink);
    send_frame(s, *sink, b, tick, seq(tick, s));
    ++i;
  }
}

void Fanout::publish_final(const std::string& run_id, long tick, const Frame& last) {
  std::shared_ptr<const std::string> bodies[2];
  for (std::size_t i = 0; i < subs_.size();) {
    Subscriber& s = subs_[i];
    if (s.last_frame_tick == tick || s.catching_up) {
      ++i;
      continue;
    }
    auto sink = s.sink.lock();
    if (!sink) {
      drop(i);
      continue;
    }
    auto& b = bodies[s.encoding == Encoding::kBinary ? 1 : 0];
    if (!b) b = encode_body(run_id, last, s.encoding);
    send_held(s, *sink);
    send_frame(s, *sink, b, tick, static_cast<std::uint32_t>((tick + s.every - 1) / s.every));
    ++i;
  }
}

void Fanout::release_held() {
  for (Subscriber& s : subs_) {
    if (s.held.empty()) continue;
    if (auto sink = s.sink.lock()) send_held(s, *sink);
    s.held.clear();
  }
}

void Fanout::snapshot(const std::string& run_id, long tick, const Frame& current) {
  for (Subscriber& s : subs_) {
    if (s.catching_up) continue;
    if (auto sink = s.sink.lock()) send_frame(s, *sink, encode_body(run_id, current, s.encoding), tick, seq(tick, s));
  }
}

}  // namespace biped::server
