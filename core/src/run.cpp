#include "biped/run.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstdio>
#include <cstdlib>

namespace biped {

RunSpec make_run_spec(const Scenario& scenario, const RunConfig& config) {
  return {scenario.name, config, scenario_schedule(scenario, config)};
}

Event param_change_event(double t, const ParamSpec& spec, double value) {
  Event e;
  e.type = EventType::kParamChange;
  e.t = t;
  e.key = spec.key.c_str();
  e.value = value;
  return e;
}

namespace {

// The spec of a key a live change may set; throws InvalidParameter otherwise.
const ParamSpec& live_spec(const std::string& key) {
  const ParamSpec* spec = find_param(key);
  if (spec == nullptr) {
    (void)get_param(RunConfig{}, key);  // the registry's own error, listing the known keys
    throw InvalidParameter(key, "unknown parameter");
  }
  if (!spec->live) throw NotLive(spec->key);
  return *spec;
}

void set_on(RunConfig& config, const Model& model, const std::string& key, bool is_text,
            const std::string& text, double number) {
  if (is_text) {
    biped::set_param(config, model, key, std::string_view(text));
  } else {
    biped::set_param(config, model, key, number);
  }
}

}  // namespace

Run::Run(std::shared_ptr<const Model> model, RunSpec spec, std::vector<LiveChange> replay, RunOptions options)
    : model_(std::move(model)), spec_(std::move(spec)), options_(options), replay_(std::move(replay)) {
  // a replayed change must be one a live client could have made: a live key, a value in range
  for (const LiveChange& c : replay_) {
    live_spec(c.key);
    if (c.tick < 0) throw InvalidParameter(c.key, "a change's tick must be >= 0");
    if (c.is_text) {
      check_param_text(c.key, c.text);
    } else {
      RunConfig trial = spec_.config;
      set_on(trial, *model_, c.key, false, c.text, c.number);
    }
  }
  std::stable_sort(replay_.begin(), replay_.end(),
                   [](const LiveChange& a, const LiveChange& b) { return a.tick < b.tick; });
  // a tick has a few events at most (a liftoff and an apex, a touchdown and a step): more
  // than this only grows the buffer once
  events_.reserve(8);
  reset();
}

Run::Run(const Run& other)
    : model_(other.model_),
      spec_(other.spec_),
      options_(other.options_),
      sim_(std::make_unique<Simulation>(*other.sim_)),
      tick_(other.tick_),
      changes_(other.changes_),
      replay_(other.replay_),
      next_replay_(other.next_replay_),
      pending_(other.pending_),
      steps_(other.steps_),
      events_(other.events_),
      pushes_(other.pushes_),
      last_apex_vx_(other.last_apex_vx_) {}

void Run::reset() {
  sim_ = std::make_unique<Simulation>(model_, spec_.config, spec_.schedule);
  tick_ = 0;
  changes_.clear();
  next_replay_ = 0;
  pending_.clear();
  steps_.clear();
  events_.clear();
  pushes_.clear();
  last_apex_vx_ = std::nan("");
}

void Run::apply(const LiveChange& c) {
  const ParamSpec& spec = live_spec(c.key);
  if (c.is_text) {
    sim_->set_param(c.key, std::string_view(c.text));
  } else {
    sim_->set_param(c.key, c.number);
  }
  changes_.push_back(c);
  events_.push_back(param_change_event(sim_->state().t, spec, get_param(sim_->config(), c.key)));
}

void Run::track_push() {
  const RunConfig& c = sim_->config();
  const bool on = c.push_force_x != 0.0 || c.push_force_z != 0.0;
  const double t = sim_->state().t;
  PushRecord* open = !pushes_.empty() && std::isnan(pushes_.back().end) ? &pushes_.back() : nullptr;
  if (open != nullptr && on && open->force_x == c.push_force_x && open->force_z == c.push_force_z) return;
  if (open != nullptr && open->start == t) {
    // changed again in the tick it began
    open->force_x = c.push_force_x;
    open->force_z = c.push_force_z;
    if (!on) pushes_.pop_back();  // on and off in one tick: no push
    return;
  }
  if (open != nullptr) open->end = t;  // it ends, or another replaces it
  if (!on) return;
  PushRecord p;
  p.start = t;
  p.force_x = c.push_force_x;
  p.force_z = c.push_force_z;
  p.speed_before = std::isnan(last_apex_vx_) ? sim_->cm_velocity_now().x() : last_apex_vx_;
  pushes_.push_back(p);
}

void Run::on_apex() {
  const State& s = sim_->state();
  last_apex_vx_ = sim_->cm_velocity_now().x();
  for (PushRecord& p : pushes_) {
    if (std::isnan(p.end) || p.recovery_steps >= 0 || p.fell) continue;
    ++p.apexes_after;
    p.within = std::abs(last_apex_vx_ - p.speed_before) <= kRecoverTolerance * std::abs(p.speed_before)
                   ? p.within + 1
                   : 0;
    if (p.within < kRecoverHold) continue;
    p.recovery_steps = p.apexes_after - kRecoverHold + 1;
    Event e;
    e.type = EventType::kPushRecovered;
    e.t = s.t;
    e.value = p.recovery_steps;
    events_.push_back(e);
  }
}

bool Run::tick() {
  events_.clear();
  if (sim_->done()) return false;
  while (next_replay_ < replay_.size() && replay_[next_replay_].tick <= tick_) {
    LiveChange c = replay_[next_replay_++];
    c.tick = tick_;
    c.t = sim_->state().t;
    apply(c);
  }
  while (!pending_.empty() && pending_.front().tick <= tick_) {
    LiveChange c = pending_.front();
    pending_.erase(pending_.begin());
    c.tick = tick_;
    c.t = sim_->state().t;
    apply(c);
  }
  track_push();
  ++tick_;
  sim_->advance_to(static_cast<double>(tick_) * kTickSeconds);
  for (const Event* e = sim_->events_begin(); e != sim_->events_end(); ++e) collect(*e);
  if (sim_->state().fallen) {
    for (PushRecord& p : pushes_) {
      if (p.recovery_steps < 0) p.fell = true;
    }
  }
  return true;
}

void Run::collect(const Event& e) {
  events_.push_back(e);
  if (e.type == EventType::kApex) on_apex();
  if (!options_.keep_steps) return;
  switch (e.type) {
    case EventType::kTouchdown: steps_.push_back(e.step); break;
    case EventType::kLiftoff:
    case EventType::kStepComplete:
      // a stance's later events complete the metrics its touchdown began
      assert(!steps_.empty() && steps_.back().index == e.step.index);
      if (!steps_.empty() && steps_.back().index == e.step.index) steps_.back() = e.step;
      break;
    default: break;
  }
}

std::vector<LiveChange> Run::change(const std::vector<ParamSetting>& settings) {
  events_.clear();
  // every change on a copy first: all apply, or none
  RunConfig trial = sim_->config();
  for (const ParamSetting& s : settings) {
    live_spec(s.key);
    set_on(trial, *model_, s.key, s.is_text, s.text, s.number);
  }
  validate(trial, *model_);
  std::vector<LiveChange> applied;
  applied.reserve(settings.size());
  for (const ParamSetting& s : settings) {
    LiveChange c{tick_, sim_->state().t, s.key, s.is_text, s.text, s.number};
    apply(c);
    applied.push_back(std::move(c));
  }
  track_push();
  return applied;
}

Run::PushTimes Run::push(double force_x, double force_z, double duration) {
  if (!std::isfinite(duration) || duration <= 0.0 || duration > kMaxPushSeconds) {
    throw InvalidParameter("duration", "a push lasts more than 0 s and at most " +
                                           std::to_string(static_cast<int>(kMaxPushSeconds)) + " s");
  }
  const long ticks = std::max(1L, std::lround(duration / kTickSeconds));
  std::vector<ParamSetting> on(2);
  on[0].key = "push_force_x";
  on[0].number = force_x;
  on[1].key = "push_force_z";
  on[1].number = force_z;
  change(on);  // refuses, changing nothing, a force out of range
  std::erase_if(pending_, [](const LiveChange& c) {
    return c.key == "push_force_x" || c.key == "push_force_z";
  });
  const long end_tick = tick_ + ticks;
  const auto at = std::find_if(pending_.begin(), pending_.end(),
                               [end_tick](const LiveChange& c) { return c.tick > end_tick; });
  pending_.insert(at, {LiveChange{end_tick, 0.0, "push_force_x", false, "", 0.0},
                       LiveChange{end_tick, 0.0, "push_force_z", false, "", 0.0}});
  return {sim_->state().t, static_cast<double>(end_tick) * kTickSeconds};
}

RunStats Run::stats(const StatsOptions& options) const {
  RunStats r;
  r.mean_speed = sim_->mean_speed(options.speed_window);
  r.steps = static_cast<int>(steps_.size());
  double eri = 0, eri2 = 0, contact = 0, flight = 0, angle = 0, vz = 0;
  int n = 0, n_flight = 0;
  const auto first = static_cast<std::size_t>(std::max(0, options.settle_steps));
  for (std::size_t i = first; i < steps_.size(); ++i) {
    const StepMetrics& s = steps_[i];
    if (!std::isfinite(s.t_contact)) continue;  // the stance has not ended
    eri += s.eri;
    eri2 += s.eri * s.eri;
    contact += s.t_contact;
    angle += s.theta_o;
    vz += s.vz_i;
    if (std::isfinite(s.t_flight)) {
      flight += s.t_flight;
      ++n_flight;
    }
    r.max_grf_leg_angle = std::max(r.max_grf_leg_angle, s.max_grf_leg_angle);
    r.max_friction_ratio = std::max(r.max_friction_ratio, s.max_friction_ratio);
    ++n;
  }
  const double nan = std::nan("");
  r.stances = n;
  r.eri_mean = n > 0 ? eri / n : nan;
  r.eri_sd = n > 0 ? std::sqrt(std::max(0.0, eri2 / n - r.eri_mean * r.eri_mean)) : nan;
  r.contact_time = n > 0 ? contact / n : nan;
  r.flight_time = n_flight > 0 ? flight / n_flight : nan;
  r.touchdown_angle = n > 0 ? angle / n : nan;
  r.touchdown_vz = n > 0 ? vz / n : nan;
  r.step_period = steps_.size() > first + 1
                      ? (steps_.back().t_touchdown - steps_[first].t_touchdown) /
                            static_cast<double>(steps_.size() - 1 - first)
                      : nan;
  if (n == 0) {
    r.max_grf_leg_angle = nan;
    r.max_friction_ratio = nan;
  }
  return r;
}

LiveChange parse_change(const std::string& text) {
  const auto fail = [&text](const std::string& why) {
    throw InvalidParameter("change", why + " (expected T:KEY=VALUE, e.g. 2.5:stance_force=1500), got '" +
                                         text + "'");
  };
  const auto colon = text.find(':');
  if (colon == std::string::npos || colon == 0) fail("no time before ':'");
  const std::string t_text = text.substr(0, colon);
  char* end = nullptr;
  const double t = std::strtod(t_text.c_str(), &end);
  if (*end != '\0' || !std::isfinite(t) || t < 0.0) fail("the time must be a finite number of seconds >= 0");
  const double ticks = std::round(t / kTickSeconds);
  if (std::abs(ticks * kTickSeconds - t) > 1e-9 || ticks > 1e12) {
    fail("the time must lie on the 1 ms output grid");
  }
  const std::string kv = text.substr(colon + 1);
  const auto eq = kv.find('=');
  if (eq == std::string::npos || eq == 0 || eq + 1 == kv.size()) fail("no KEY=VALUE after the time");
  LiveChange c;
  c.tick = static_cast<long>(ticks);
  c.t = static_cast<double>(c.tick) * kTickSeconds;
  c.key = kv.substr(0, eq);
  const std::string value = kv.substr(eq + 1);
  const ParamSpec& spec = live_spec(c.key);
  check_param_text(c.key, value);
  // a number as a number, as a client's request gives it: the change logs the same either way
  c.is_text = spec.kind == ParamKind::kChoice;
  if (c.is_text) {
    c.text = value;
  } else {
    c.number = std::strtod(value.c_str(), nullptr);
  }
  return c;
}

void check_change_times(const RunConfig& config, const std::vector<LiveChange>& changes) {
  if (config.duration == 0.0) return;
  for (const LiveChange& c : changes) {
    if (c.t >= config.duration) {
      char buf[160];
      std::snprintf(buf, sizeof buf, "%s at %g s: after the run's end (duration %g s)", c.key.c_str(), c.t,
                    config.duration);
      throw InvalidParameter("change", buf);
    }
  }
}

std::vector<LiveChange> parse_push(const std::string& text) {
  const auto fail = [&text](const std::string& why) {
    throw InvalidParameter("push", why + " (expected T:FX,FZ,DURATION, e.g. 5:300,0,0.1), got '" + text + "'");
  };
  const auto colon = text.find(':');
  if (colon == std::string::npos || colon == 0) fail("no time before ':'");
  std::vector<double> v;
  std::size_t from = colon + 1;
  for (;;) {
    const std::size_t comma = text.find(',', from);
    const std::string part = text.substr(from, comma == std::string::npos ? std::string::npos : comma - from);
    char* end = nullptr;
    const double x = std::strtod(part.c_str(), &end);
    if (part.empty() || *end != '\0' || !std::isfinite(x)) fail("'" + part + "' is not a finite number");
    v.push_back(x);
    if (comma == std::string::npos) break;
    from = comma + 1;
  }
  if (v.size() != 3) fail("three numbers after the time");
  const double duration = v[2];
  const double ticks = std::round(duration / kTickSeconds);
  if (!(duration > 0.0) || duration > Run::kMaxPushSeconds || ticks < 1.0 ||
      std::abs(ticks * kTickSeconds - duration) > 1e-9) {
    fail("the duration must be more than 0 s, at most 10 s, on the 1 ms grid");
  }
  char start[64];
  std::snprintf(start, sizeof start, "%s:", text.substr(0, colon).c_str());
  LiveChange on_x;
  try {
    on_x = parse_change(std::string(start) + "push_force_x=0");  // checks the time
  } catch (const InvalidParameter&) {
    fail("the time must be a finite number of seconds >= 0 on the 1 ms grid");
  }
  on_x.number = v[0];
  LiveChange on_z = on_x, off_x = on_x, off_z = on_x;
  on_z.key = "push_force_z";
  on_z.number = v[1];
  RunConfig trial;
  biped::set_param(trial, Model(), "push_force_x", v[0]);
  biped::set_param(trial, Model(), "push_force_z", v[1]);
  off_x.tick = on_x.tick + static_cast<long>(ticks);
  off_x.t = static_cast<double>(off_x.tick) * kTickSeconds;
  off_x.number = 0.0;
  off_z = off_x;
  off_z.key = "push_force_z";
  return {on_x, on_z, off_x, off_z};
}

}  // namespace biped
