#include "fanout.hpp"

namespace biped::server {
namespace {

bool rides_with_next_frame(v1::EventType t) {
  return t == v1::EVENT_TYPE_TOUCHDOWN || t == v1::EVENT_TYPE_LIFTOFF || t == v1::EVENT_TYPE_STEP_COMPLETE ||
         t == v1::EVENT_TYPE_APEX || t == v1::EVENT_TYPE_SCUFF;
}

std::shared_ptr<const std::string> body(const std::string& run_id, const Frame& f, Encoding enc) {
  return std::make_shared<const std::string>(encode_frame_body(f, run_id, enc));
}

std::uint32_t seq(long tick, const Subscriber& s) { return static_cast<std::uint32_t>(tick / s.every); }

}  // namespace

void Fanout::add(Subscriber s, const std::string& run_id, long tick, const Frame& current) {
  if (auto sink = s.sink.lock()) sink->push_frame(s.id, body(run_id, current, s.encoding), seq(tick, s));
  s.last_frame_tick = tick;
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
}

void Fanout::drop(std::size_t i) {
  subs_.erase(subs_.begin() + static_cast<long>(i));
  metrics_->subscriptions.fetch_sub(1, std::memory_order_relaxed);
}

void Fanout::send_held(Subscriber& s, StreamSink& sink) {
  for (const v1::Event& e : s.held) sink.push_event(s.id, e);
  s.held.clear();
}

void Fanout::broadcast(const std::string& run_id, v1::Event& e) {
  e.set_run_id(run_id);
  const bool holdable = rides_with_next_frame(e.type());
  for (std::size_t i = 0; i < subs_.size();) {
    Subscriber& s = subs_[i];
    if (auto sink = s.sink.lock()) {
      if (holdable && s.holds_events) {
        s.held.push_back(e);
      } else {
        send_held(s, *sink);
        sink->push_event(s.id, e);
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
    if (tick % s.every != 0) {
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
    if (!b) b = body(run_id, frame, s.encoding);
    send_held(s, *sink);
    sink->push_frame(s.id, b, seq(tick, s));
    s.last_frame_tick = tick;
    ++i;
  }
}

void Fanout::publish_final(const std::string& run_id, long tick, const Frame& last) {
  std::shared_ptr<const std::string> bodies[2];
  for (std::size_t i = 0; i < subs_.size();) {
    Subscriber& s = subs_[i];
    if (s.last_frame_tick == tick) {
      ++i;
      continue;
    }
    auto sink = s.sink.lock();
    if (!sink) {
      drop(i);
      continue;
    }
    auto& b = bodies[s.encoding == Encoding::kBinary ? 1 : 0];
    if (!b) b = body(run_id, last, s.encoding);
    send_held(s, *sink);
    sink->push_frame(s.id, b, static_cast<std::uint32_t>((tick + s.every - 1) / s.every));
    s.last_frame_tick = tick;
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
    if (auto sink = s.sink.lock()) sink->push_frame(s.id, body(run_id, current, s.encoding), seq(tick, s));
    s.last_frame_tick = tick;
  }
}

}  // namespace biped::server
