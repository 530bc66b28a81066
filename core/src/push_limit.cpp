#include "biped/push_limit.hpp"

#include <chrono>
#include <cmath>
#include <string>

namespace biped {
namespace {

EventType event_of(PushPhase phase) {
  return phase == PushPhase::kApex ? EventType::kApex : EventType::kTouchdown;
}

double cm_vx(const Run& run) {
  return run.sim().cm_velocity_now().x();
}

bool cancelled(const PushLimitOptions& o) {
  return o.cancel != nullptr && o.cancel->load(std::memory_order_relaxed);
}

}  // namespace

const char* to_string(PushPhase phase) { return phase == PushPhase::kApex ? "apex" : "touchdown"; }

void check_push_limit_options(const PushLimitOptions& o) {
  const double ticks = std::round(o.duration / kTickSeconds);
  if (!(o.duration > 0.0) || o.duration > Run::kMaxPushSeconds || ticks < 1.0 ||
      std::abs(ticks * kTickSeconds - o.duration) > 1e-9) {
    throw InvalidParameter("duration", "a push lasts more than 0 s and at most 10 s, on the 1 ms grid");
  }
  if (o.at_step < 1 || o.at_step > 100000) throw InvalidParameter("at_step", "must be a step from 1 to 100000");
  if (!(o.settle_s > 0.0) || o.settle_s > 600.0) throw InvalidParameter("settle", "must be more than 0 s and at most 600 s");
  if (!(o.recover_tolerance > 0.0) || o.recover_tolerance >= 1.0) {
    throw InvalidParameter("recover_tolerance", "must lie in (0, 1)");
  }
  if (o.recover_hold < 1 || o.recover_hold > 100) throw InvalidParameter("recover_hold", "must be 1 to 100");
  if (!(o.max_impulse > 0.0) || o.max_impulse * 1.0 > 5000.0 * o.duration) {
    throw InvalidParameter("max_impulse", "must be more than 0 N s and at most 5000 N times the duration");
  }
  if (o.bisections < 1 || o.bisections > 60) throw InvalidParameter("bisections", "must be 1 to 60");
}

Run run_to_push(const std::shared_ptr<const Model>& model, const RunSpec& spec, const PushLimitOptions& o) {
  check_push_limit_options(o);
  RunSpec open = spec;
  open.config.duration = 0.0;  // the settle time decides how long a trial runs, not the scenario
  Run run(model, open);
  const EventType wanted = event_of(o.phase);
  int seen = 0;
  while (seen < o.at_step) {
    if (!run.tick()) {
      throw InvalidParameter("at_step", "the run fell before step " + std::to_string(o.at_step) + " (" +
                                            to_string(run.sim().state().fall_reason) + " at " +
                                            std::to_string(run.sim().state().fall_time) + " s)");
    }
    for (const Event& e : run.events()) {
      if (e.type == wanted) ++seen;
    }
  }
  return run;
}

PushTrial push_trial(const Run& at, double fx, double fz, const PushLimitOptions& o) {
  Run run(at);
  PushTrial out;
  out.impulse = (fx >= 0.0 ? 1.0 : -1.0) * std::hypot(fx, fz) * o.duration;
  const double v_ref = cm_vx(run);
  const Run::PushTimes times = run.push(fx, fz, o.duration);
  const double t_stop = times.end + o.settle_s;
  int apexes = 0, within = 0;
  while (run.sim().state().t < t_stop - 1e-9) {
    if (!run.tick()) break;
    if (run.sim().state().t <= times.end + 1e-9) continue;
    for (const Event& e : run.events()) {
      if (e.type != EventType::kApex) continue;
      ++apexes;
      if (out.recovery_steps >= 0) continue;
      within = std::abs(cm_vx(run) - v_ref) <= o.recover_tolerance * std::abs(v_ref) ? within + 1 : 0;
      if (within >= o.recover_hold) out.recovery_steps = apexes - o.recover_hold + 1;
    }
  }
  const State& s = run.sim().state();
  out.fell = s.fallen;
  if (s.fallen) {
    out.fall_reason = to_string(s.fall_reason);
    out.fall_time = s.fall_time;
  }
  return out;
}

PushLimit find_push_limit(const std::shared_ptr<const Model>& model, const RunSpec& spec, int direction,
                          const PushLimitOptions& o) {
  if (direction != 1 && direction != -1) throw InvalidParameter("direction", "must be forward (+1) or backward (-1)");
  const auto start = std::chrono::steady_clock::now();
  PushLimit out;
  out.direction = direction;
  const Run at = run_to_push(model, spec, o);
  out.push_time = at.sim().state().t;
  out.speed_before = cm_vx(at);
  const auto trial = [&](double impulse) {
    ++out.trials;
    return push_trial(at, direction * impulse / o.duration, 0.0, o);
  };
  const auto finish = [&] {
    out.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    return out;
  };
  out.at_survives = trial(0.0);
  if (out.at_survives.fell) {
    out.why = "the run falls without a push (" + out.at_survives.fall_reason + ")";
    return finish();
  }
  out.at_falls = trial(o.max_impulse);
  if (!out.at_falls.fell) {
    out.survives = o.max_impulse;
    out.at_survives = out.at_falls;
    out.why = "survives the largest push tried (" + std::to_string(o.max_impulse) + " N s)";
    return finish();
  }
  double lo = 0.0, hi = o.max_impulse;
  for (int k = 0; k < o.bisections; ++k) {
    if (cancelled(o)) {
      out.survives = lo;
      out.falls = hi;
      out.why = "cancelled";
      return finish();
    }
    const double mid = 0.5 * (lo + hi);
    const PushTrial t = trial(mid);
    if (t.fell) {
      hi = mid;
      out.at_falls = t;
    } else {
      lo = mid;
      out.at_survives = t;
    }
  }
  out.found = true;
  out.survives = lo;
  out.falls = hi;
  return finish();
}

namespace {

struct Outcome {
  bool fell = false;
  std::string reason;
  double time = 0.0;
};

Outcome run_with(const std::shared_ptr<const Model>& model, const RunSpec& spec, const std::string& key,
                 double value) {
  RunSpec trial = spec;
  set_param(trial.config, *model, key, value);
  Run run(model, trial);
  while (run.tick()) {
  }
  const State& s = run.sim().state();
  return {s.fallen, s.fallen ? to_string(s.fall_reason) : "", s.fall_time};
}

}  // namespace

ParameterLimit find_parameter_limit(const std::shared_ptr<const Model>& model, const RunSpec& spec,
                                    const std::string& key, double survives_at, double falls_at,
                                    int bisections, const std::atomic<bool>* cancel) {
  if (!(spec.config.duration > 0.0)) {
    throw InvalidParameter("duration", "a limit needs runs of a set duration, not open-ended ones");
  }
  if (bisections < 1 || bisections > 60) throw InvalidParameter("bisections", "must be 1 to 60");
  if (!(survives_at != falls_at)) throw InvalidParameter(key, "the two ends of the bracket must differ");
  const auto start = std::chrono::steady_clock::now();
  ParameterLimit out;
  out.key = key;
  auto finish = [&]() {
    out.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    return out;
  };
  const Outcome at_survive = run_with(model, spec, key, survives_at);
  const Outcome at_fall = run_with(model, spec, key, falls_at);
  out.trials = 2;
  if (at_survive.fell) {
    out.why = "the run falls at " + key + " = " + std::to_string(survives_at) + " (" + at_survive.reason + ")";
    return finish();
  }
  if (!at_fall.fell) {
    out.why = "the run survives at " + key + " = " + std::to_string(falls_at);
    return finish();
  }
  double a = survives_at, b = falls_at;
  Outcome fall = at_fall;
  for (int i = 0; i < bisections; ++i) {
    if (cancel != nullptr && cancel->load(std::memory_order_relaxed)) {
      out.why = "cancelled";
      return finish();
    }
    const double mid = 0.5 * (a + b);
    const Outcome o = run_with(model, spec, key, mid);
    ++out.trials;
    if (o.fell) {
      b = mid;
      fall = o;
    } else {
      a = mid;
    }
  }
  out.found = true;
  out.survives = a;
  out.falls = b;
  out.fall_reason = fall.reason;
  out.fall_time = fall.time;
  return finish();
}

}  // namespace biped
