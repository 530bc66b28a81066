#pragma once
// Reading a subscription's stream in tests, and the core run it must match.

#include <gtest/gtest.h>

#include <functional>
#include <map>
#include <memory>

#include "biped/scenario.hpp"
#include "biped/simulation.hpp"
#include "ws_client.hpp"

namespace biped::test {

/// Frames by seq and events in order, read until `stop` says so or the timeout.
struct StreamLog {
  std::map<std::uint32_t, v1::Frame> frames;
  std::vector<v1::Event> events;
  bool ended = false;  // a FINISHED / FALL / STOPPED / DELETED event arrived
};

inline void read_stream(WsClient& c, StreamLog& log, std::chrono::milliseconds timeout,
                        const std::function<bool(const StreamLog&)>& stop = nullptr) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < deadline) {
    auto m = c.next_stream(100ms);
    if (m && m->has_frame()) log.frames[m->frame().seq()] = m->frame();
    if (m && m->has_event()) {
      log.events.push_back(m->event());
      const auto t = m->event().type();
      if (t == v1::EVENT_TYPE_FINISHED || t == v1::EVENT_TYPE_FALL || t == v1::EVENT_TYPE_STOPPED ||
          t == v1::EVENT_TYPE_DELETED) {
        log.ended = true;
      }
    }
    if (stop ? stop(log) : log.ended) return;
    if (c.closed()) return;
  }
}

/// A frame without the fields that name who received it.
inline v1::Frame content(v1::Frame f) {
  f.clear_subscription_id();
  f.clear_run_id();
  f.clear_seq();
  f.clear_missed();
  return f;
}

/// The core run of `scenario` with overrides, on the 1 ms grid; frames every `every` ticks.
struct CoreRun {
  std::map<std::uint32_t, v1::Frame> frames;  // by seq
  std::vector<StepMetrics> touchdowns;
};

inline CoreRun run_core(const std::string& scenario, const std::vector<std::pair<std::string, double>>& overrides,
                        double duration, long every, long change_tick = -1,
                        const std::pair<std::string, double>& change = {}) {
  auto model = std::make_shared<const Model>();
  const Scenario& sc = find_scenario(scenario);
  RunConfig config = sc.config;
  for (const auto& [k, v] : overrides) set_param(config, *model, k, v);
  config.duration = duration;
  Simulation sim(model, config, scenario_schedule(sc, config));
  CoreRun out;
  for (long k = 0;; ++k) {
    if (k % every == 0) server::to_proto(sim.frame(), "", out.frames[static_cast<std::uint32_t>(k / every)]);
    if (sim.done()) break;
    if (k == change_tick) sim.set_param(change.first, change.second);
    sim.advance_to(static_cast<double>(k + 1) * 1e-3);
    for (const Event* e = sim.events_begin(); e != sim.events_end(); ++e) {
      if (e->type == EventType::kTouchdown) out.touchdowns.push_back(e->step);
    }
  }
  return out;
}

}  // namespace biped::test
