#include "biped/orbit.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <utility>

#include <Eigen/Dense>
#include <Eigen/Eigenvalues>

#include "biped/controller.hpp"
#include "biped/dynamics.hpp"

namespace biped {

void check_orbit_options(const OrbitOptions& o) {
  if (o.period < 1 || o.period > 16) throw InvalidParameter("period", "must be an integer in [1, 16]");
  if (!(o.tolerance >= 1e-14 && o.tolerance <= 1.0)) throw InvalidParameter("tolerance", "must be in [1e-14, 1]");
  if (o.max_iterations < 1 || o.max_iterations > 1000) {
    throw InvalidParameter("max_iterations", "must be an integer in [1, 1000]");
  }
  if (!(o.jacobian_step >= 1e-10 && o.jacobian_step <= 1e-2)) {
    throw InvalidParameter("jacobian_step", "must be in [1e-10, 1e-2]");
  }
  if (o.warmup_steps < 0 || o.warmup_steps > 10000) throw InvalidParameter("warmup", "must be an integer in [0, 10000]");
}

namespace {

// A stride map starts its simulations at this simulated time, so that the times the controller
// remembers (a liftoff, the regulator's last update) are positive, as in a run.
constexpr double kMapStartTime = 10.0;
// A step that takes longer than this from apex to apex has stalled (e.g. a stance that never
// ends).
constexpr double kMaxStepTime = 5.0;

// the entries of ApexState
enum Entry : int {
  kHipZ = 0,
  kPitchE,
  kLeadAngle,
  kTrailAngle,
  kLeadLength,
  kTrailLength,
  kHipVx,
  kPitchRate,
  kLeadAngleRate,
  kTrailAngleRate,
  kLeadLengthRate,
  kTrailLengthRate,
  kSwingElapsed,
  kSwingDuration,
  kSwingAngle0,
  kSwingRate0,
  kSwingAngle1,
  kSwingRate1,
  kTouchdownAngle,
  kLastLiftoffAngle,
  kSinceLiftoffX,
  kSinceLiftoffT,
  kSinceRegulatorT,
  kReferenceSpeed,
  kSpeedErrorIntegral,
  kEntries
};
static_assert(kEntries == kApexStateSize);

// The hip's vertical speed that puts the CM at its apex (zero vertical CM speed), the other
// rates given: the CM velocity is linear in qd.
double apex_hip_vz(const Model& model, const VecQ& q, VecQ qd) {
  qd[kZ] = 0.0;
  const double vz0 = cm_velocity(model, q, qd).y();
  qd[kZ] = 1.0;
  const double per_unit = cm_velocity(model, q, qd).y() - vz0;
  return -vz0 / per_unit;
}

std::string fall_text(const State& s) {
  char buf[128];
  std::snprintf(buf, sizeof buf, "the run fell (%s) %.3f s into the stride", to_string(s.fall_reason),
                s.fall_time - kMapStartTime);
  return buf;
}

}  // namespace

const std::vector<StateVariable>& apex_state_variables() {
  static const std::vector<StateVariable> v = {
      {"hip_z", "m", "hip height"},
      {"pitch", "rad", "torso pitch from the upward vertical"},
      {"lead_angle", "rad", "landing leg's angle from vertical"},
      {"trail_angle", "rad", "trailing leg's angle from vertical"},
      {"lead_length", "m", "landing leg's length"},
      {"trail_length", "m", "trailing leg's length"},
      {"hip_vx", "m/s", "hip forward speed"},
      {"pitch_rate", "rad/s", "torso pitch rate"},
      {"lead_angle_rate", "rad/s", "landing leg's angle rate"},
      {"trail_angle_rate", "rad/s", "trailing leg's angle rate"},
      {"lead_length_rate", "m/s", "landing leg's length rate"},
      {"trail_length_rate", "m/s", "trailing leg's length rate"},
      {"swing_elapsed", "s", "time since the landing leg's swing plan began (at liftoff)"},
      {"swing_duration", "s", "the swing plan's duration"},
      {"swing_angle0", "rad", "the swing plan's start angle"},
      {"swing_rate0", "rad/s", "the swing plan's start rate"},
      {"swing_angle1", "rad", "the swing plan's end angle"},
      {"swing_rate1", "rad/s", "the swing plan's end rate (the swing-back)"},
      {"touchdown_angle", "rad", "touchdown angle commanded for the coming touchdown"},
      {"last_liftoff_angle", "rad", "leg angle at the last liftoff"},
      {"since_liftoff_x", "m", "CM forward travel since the last liftoff"},
      {"since_liftoff_t", "s", "time since the last liftoff"},
      {"since_regulator_t", "s", "time since the regulator's last update"},
      {"reference_speed", "m/s", "the regulator's reference speed"},
      {"speed_error_integral", "m", "the regulator's integrated speed error"},
  };
  return v;
}

ApexState reduce_at_apex(const Simulation& sim) {
  const State& st = sim.state();
  const ControllerMemory& m = st.memory;
  const int lead = m.lead_leg;
  const int trail = 1 - lead;
  const double t = st.t;
  ApexState s;
  s[kHipZ] = st.q[kZ];
  s[kPitchE] = st.q[kPitch];
  s[kLeadAngle] = st.q[angle_index(lead)];
  s[kTrailAngle] = st.q[angle_index(trail)];
  s[kLeadLength] = st.q[length_index(lead)];
  s[kTrailLength] = st.q[length_index(trail)];
  s[kHipVx] = st.qd[kX];
  s[kPitchRate] = st.qd[kPitch];
  s[kLeadAngleRate] = st.qd[angle_index(lead)];
  s[kTrailAngleRate] = st.qd[angle_index(trail)];
  s[kLeadLengthRate] = st.qd[length_index(lead)];
  s[kTrailLengthRate] = st.qd[length_index(trail)];
  s[kSwingElapsed] = t - m.swing_start;
  s[kSwingDuration] = m.swing_duration;
  s[kSwingAngle0] = m.swing_angle0;
  s[kSwingRate0] = m.swing_rate0;
  s[kSwingAngle1] = m.swing_angle1;
  s[kSwingRate1] = m.swing_rate1;
  s[kTouchdownAngle] = m.touchdown_angle;
  s[kLastLiftoffAngle] = m.last_liftoff_angle;
  s[kSinceLiftoffX] = cm_position(sim.model(), st.q).x() - m.last_liftoff_cm_x;
  s[kSinceLiftoffT] = t - m.last_liftoff_time;
  s[kSinceRegulatorT] = t - m.last_regulator_time;
  s[kReferenceSpeed] = m.reference_speed;
  s[kSpeedErrorIntegral] = m.speed_error_integral;
  return s;
}

StrideMap::StrideMap(std::shared_ptr<const Model> model, RunConfig config, int period)
    : model_(std::move(model)), config_(std::move(config)), period_(period) {
  if (period_ < 1 || period_ > 16) throw InvalidParameter("period", "must be an integer in [1, 16]");
  config_.duration = 0.0;  // open-ended: the map runs as long as its steps take
  validate(config_, *model_);
  if (config_.model != ModelKind::kTelescoping) {
    throw InvalidParameter("model", "the stride map serves the telescoping model only");
  }
}

Simulation StrideMap::simulation_at(const ApexState& s) const {
  Simulation sim(model_, config_);
  State st = sim.state();  // a flight state of this configuration, leg 0 landing next
  const double t = kMapStartTime;
  st.t = t;
  st.phase = Phase::kFlight;
  st.q.setZero();
  st.qd.setZero();
  st.q[kZ] = s[kHipZ];
  st.q[kPitch] = s[kPitchE];
  st.q[kAngle0] = s[kLeadAngle];
  st.q[kAngle1] = s[kTrailAngle];
  st.q[kLength0] = s[kLeadLength];
  st.q[kLength1] = s[kTrailLength];
  st.qd[kX] = s[kHipVx];
  st.qd[kPitch] = s[kPitchRate];
  st.qd[kAngle0] = s[kLeadAngleRate];
  st.qd[kAngle1] = s[kTrailAngleRate];
  st.qd[kLength0] = s[kLeadLengthRate];
  st.qd[kLength1] = s[kTrailLengthRate];
  st.qd[kZ] = apex_hip_vz(*model_, st.q, st.qd);
  st.grf.setZero();
  ControllerMemory& m = st.memory;
  m.stance_leg = -1;
  m.lead_leg = 0;
  m.lead_extending = true;  // past the apex
  m.swing_start = t - s[kSwingElapsed];
  m.swing_duration = s[kSwingDuration];
  m.swing_done = s[kSwingElapsed] >= s[kSwingDuration];
  m.swing_angle0 = s[kSwingAngle0];
  m.swing_rate0 = s[kSwingRate0];
  m.swing_angle1 = s[kSwingAngle1];
  m.swing_rate1 = s[kSwingRate1];
  m.touchdown_angle = s[kTouchdownAngle];
  m.last_liftoff_angle = s[kLastLiftoffAngle];
  m.last_liftoff_cm_x = cm_position(*model_, st.q).x() - s[kSinceLiftoffX];
  m.last_liftoff_time = t - s[kSinceLiftoffT];
  m.last_regulator_time = t - s[kSinceRegulatorT];
  m.reference_speed = s[kReferenceSpeed];
  m.speed_error_integral = s[kSpeedErrorIntegral];
  sim.place(st);
  return sim;
}

StrideResult StrideMap::apply(const ApexState& s) const {
  StrideResult r;
  if (!s.allFinite()) {
    r.why = "the state is not finite";
    return r;
  }
  Simulation sim = simulation_at(s);
  const double t0 = sim.state().t;
  const double x0 = cm_position(*model_, sim.state().q).x();
  auto collect = [&](const Simulation& sm) {
    for (const Event* e = sm.events_begin(); e != sm.events_end(); ++e) {
      if (e->type == EventType::kStepComplete) r.steps.push_back(e->step);
    }
  };
  for (int k = 0; k < period_; ++k) {
    const double limit = sim.state().t + kMaxStepTime;
    const bool landed = sim.advance_to_event(EventType::kTouchdown, limit);
    collect(sim);
    if (sim.state().fallen) {
      r.why = fall_text(sim.state());
      return r;
    }
    if (!landed) {
      r.why = "no touchdown within 5 s of the apex";
      return r;
    }
    // the stance, its liftoff and the flight up to the apex; the stance's metrics are final
    // once the flight after it is known (a step-complete event, at the next touchdown or here)
    const bool apex = sim.advance_to_event(EventType::kApex, sim.state().t + kMaxStepTime);
    collect(sim);
    if (sim.state().fallen) {
      r.why = fall_text(sim.state());
      return r;
    }
    if (!apex) {
      r.why = "no flight apex within 5 s of the touchdown";
      return r;
    }
  }
  // the last stance's metrics as far as they are known at the apex
  if (static_cast<int>(r.steps.size()) < period_) r.steps.push_back(sim.last_step());
  r.ok = true;
  r.next = reduce_at_apex(sim);
  if (config_.control.mode == ControllerMode::kPaper) {
    // the regulator's memory is inert in the paper's mode (nothing reads or writes it): it is
    // held at zero, so that its clocks do not make every state drift
    for (int k = kSinceLiftoffX; k <= kSpeedErrorIntegral; ++k) r.next[k] = 0.0;
  }
  r.duration = sim.state().t - t0;
  r.distance = cm_position(*model_, sim.state().q).x() - x0;
  return r;
}

Eigen::Matrix<double, kApexStateSize, kApexStateSize> StrideMap::jacobian(const ApexState& s,
                                                                          double relative_step) const {
  Eigen::Matrix<double, kApexStateSize, kApexStateSize> j;
  for (int c = 0; c < kApexStateSize; ++c) {
    const double h = relative_step * std::max(1.0, std::abs(s[c]));
    ApexState plus = s, minus = s;
    plus[c] += h;
    minus[c] -= h;
    const StrideResult a = apply(plus);
    const StrideResult b = apply(minus);
    if (!a.ok || !b.ok) {
      throw std::runtime_error(std::string("a perturbed stride failed (") + apex_state_variables()[c].name +
                               " +- " + std::to_string(h) + "): " + (a.ok ? b.why : a.why));
    }
    j.col(c) = (a.next - b.next) / (2.0 * h);
  }
  return j;
}

std::optional<ApexState> apex_after_steps(const std::shared_ptr<const Model>& model, const RunConfig& config,
                                          int steps, std::string* why, std::vector<double>* apex_speeds) {
  RunConfig c = config;
  c.duration = 0.0;
  Simulation sim(model, c);
  if (apex_speeds != nullptr) apex_speeds->clear();
  for (int k = 0; k < steps; ++k) {
    if (!sim.advance_to_event(EventType::kTouchdown, sim.state().t + kMaxStepTime)) {
      if (why != nullptr) {
        *why = sim.state().fallen ? "the run fell (" + std::string(to_string(sim.state().fall_reason)) +
                                        ") before step " + std::to_string(k + 1)
                                  : "no touchdown within 5 s";
      }
      return std::nullopt;
    }
    // the apex of this step's flight (the last one is met below); a run that falls first is
    // caught at the next touchdown
    if (apex_speeds != nullptr && k + 1 < steps &&
        sim.advance_to_event(EventType::kApex, sim.state().t + kMaxStepTime)) {
      apex_speeds->push_back(sim.state().qd[kX]);
    }
  }
  if (!sim.advance_to_event(EventType::kApex, sim.state().t + kMaxStepTime)) {
    if (why != nullptr) {
      *why = sim.state().fallen ? "the run fell (" + std::string(to_string(sim.state().fall_reason)) +
                                      ") before the apex after step " + std::to_string(steps)
                                : "no flight apex within 5 s";
    }
    return std::nullopt;
  }
  if (apex_speeds != nullptr) apex_speeds->push_back(sim.state().qd[kX]);
  return reduce_at_apex(sim);
}

std::vector<std::complex<double>> floquet_multipliers(
    const Eigen::Matrix<double, kApexStateSize, kApexStateSize>& jacobian) {
  Eigen::EigenSolver<Eigen::Matrix<double, kApexStateSize, kApexStateSize>> es(jacobian, false);
  std::vector<std::complex<double>> out;
  for (int k = 0; k < kApexStateSize; ++k) out.push_back(es.eigenvalues()[k]);
  std::stable_sort(out.begin(), out.end(), [](const std::complex<double>& a, const std::complex<double>& b) {
    return std::abs(a) > std::abs(b);
  });
  return out;
}

Orbit find_orbit(const std::shared_ptr<const Model>& model, const RunConfig& config, const ApexState& guess,
                 const OrbitOptions& options) {
  const auto started = std::chrono::steady_clock::now();
  Orbit o;
  o.period = options.period;
  const StrideMap map(model, config, options.period);
  auto finish = [&]() -> Orbit& {
    o.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    return o;
  };
  ApexState s = guess;
  StrideResult image = map.apply(s);
  if (!image.ok) {
    o.state = s;
    o.why = "the stride from the starting guess failed: " + image.why;
    return finish();
  }
  ApexState f = image.next - s;
  double residual = f.cwiseAbs().maxCoeff();
  using Mat = Eigen::Matrix<double, kApexStateSize, kApexStateSize>;
  for (o.iterations = 0; residual > options.tolerance; ++o.iterations) {
    if (options.cancel != nullptr && options.cancel->load(std::memory_order_relaxed)) {
      o.state = s;
      o.residual = residual;
      o.why = "cancelled";
      return finish();
    }
    if (o.iterations >= options.max_iterations) {
      o.state = s;
      o.residual = residual;
      o.why = "no convergence in " + std::to_string(options.max_iterations) + " Newton iterations (residual " +
              std::to_string(residual) + ")";
      return finish();
    }
    Mat j;
    try {
      j = map.jacobian(s, options.jacobian_step);
    } catch (const std::runtime_error& e) {
      o.state = s;
      o.residual = residual;
      o.why = e.what();
      return finish();
    }
    const ApexState delta = (j - Mat::Identity()).fullPivLu().solve(-f);
    if (!delta.allFinite()) {
      o.state = s;
      o.residual = residual;
      o.why = "the Newton step is singular (a multiplier at 1: a fold?)";
      return finish();
    }
    // damped: halve the step until the residual falls
    double lambda = 1.0;
    bool improved = false;
    for (int k = 0; k < 12 && !improved; ++k, lambda *= 0.5) {
      const ApexState trial = s + lambda * delta;
      StrideResult ti = map.apply(trial);
      if (!ti.ok) continue;
      const ApexState ft = ti.next - trial;
      const double rt = ft.cwiseAbs().maxCoeff();
      if (rt < residual) {
        s = trial;
        f = ft;
        residual = rt;
        image = std::move(ti);
        improved = true;
      }
    }
    if (!improved) {
      o.state = s;
      o.residual = residual;
      o.why = "the Newton step does not reduce the residual (" + std::to_string(residual) + ")";
      return finish();
    }
  }
  o.converged = true;
  o.state = s;
  o.residual = residual;
  o.stride_time = image.duration;
  o.speed = image.distance / image.duration;
  o.steps = image.steps;
  for (const StepMetrics& m : image.steps) o.eri.push_back(m.eri);
  try {
    o.multipliers = floquet_multipliers(map.jacobian(s, options.jacobian_step));
  } catch (const std::runtime_error& e) {
    o.converged = false;
    o.why = std::string("the Jacobian at the fixed point: ") + e.what();
    return finish();
  }
  o.max_abs_multiplier = std::abs(o.multipliers.front());
  o.stable = o.max_abs_multiplier < 1.0;
  return finish();
}

Orbit find_orbit(const std::shared_ptr<const Model>& model, const RunConfig& config, const OrbitOptions& options) {
  std::string why;
  std::vector<double> speeds;
  const std::optional<ApexState> guess = apex_after_steps(model, config, options.warmup_steps, &why, &speeds);
  if (!guess) {
    Orbit o;
    o.period = options.period;
    o.why = "no starting guess: " + why;
    o.warmup_apex_speeds = std::move(speeds);
    return o;
  }
  Orbit o = find_orbit(model, config, *guess, options);
  o.warmup_apex_speeds = std::move(speeds);
  return o;
}

const char* to_string(Bifurcation::Kind kind) {
  switch (kind) {
    case Bifurcation::Kind::kPeriodDoubling: return "period_doubling";
    case Bifurcation::Kind::kFold: return "fold";
    case Bifurcation::Kind::kNeimarkSacker: return "neimark_sacker";
  }
  return "unknown";
}

namespace {

// How many multipliers are outside the unit circle, by the way they left it.
struct Outside {
  int below_minus_one = 0;  // real, < -1
  int above_one = 0;        // real, > +1
  int complex = 0;          // complex, |m| > 1
  bool operator==(const Outside&) const = default;
};

Outside count_outside(const std::vector<std::complex<double>>& multipliers) {
  Outside o;
  for (const auto& m : multipliers) {
    if (std::abs(m) <= 1.0) continue;
    if (std::abs(m.imag()) > 1e-9 * std::abs(m)) {
      ++o.complex;
    } else if (m.real() < 0.0) {
      ++o.below_minus_one;
    } else {
      ++o.above_one;
    }
  }
  return o;
}

// The multiplier of `multipliers` nearest the unit circle of the kind given.
std::complex<double> crossing(const std::vector<std::complex<double>>& multipliers, Bifurcation::Kind kind) {
  std::complex<double> best = 0.0;
  double distance = 1e300;
  for (const auto& m : multipliers) {
    const bool is_complex = std::abs(m.imag()) > 1e-9 * std::abs(m);
    const bool fits = kind == Bifurcation::Kind::kNeimarkSacker ? is_complex
                      : kind == Bifurcation::Kind::kPeriodDoubling ? !is_complex && m.real() < 0.0
                                                                    : !is_complex && m.real() > 0.0;
    if (fits && std::abs(std::abs(m) - 1.0) < distance) {
      distance = std::abs(std::abs(m) - 1.0);
      best = m;
    }
  }
  return best;
}

Orbit orbit_at(const std::shared_ptr<const Model>& model, const RunConfig& config, const std::string& key,
               double value, const ApexState& guess, const OrbitOptions& options) {
  RunConfig c = config;
  set_param(c, *model, key, value);
  return find_orbit(model, c, guess, options);
}

}  // namespace

void check_continuation(const Model& model, const RunConfig& config, const std::string& key, double from,
                        double to, int steps) {
  const ParamSpec* spec = find_param(key);
  if (spec == nullptr) {
    RunConfig probe = config;
    set_param(probe, model, key, 0.0);  // throws the unknown key's message, listing the keys
    throw InvalidParameter(key, "unknown parameter");
  }
  if (spec->kind != ParamKind::kNumber) {
    throw InvalidParameter(key, "continuation needs a number parameter, not a choice");
  }
  if (key == "duration" || key == "initial_speed" || key == "initial_height") {
    throw InvalidParameter(key, "the gait does not depend on it (it sets only the run's start or length)");
  }
  if (!std::isfinite(from) || !std::isfinite(to) || from == to) {
    throw InvalidParameter("from", "the range must be two different finite numbers");
  }
  if (steps < 1 || steps > 1000) throw InvalidParameter("steps", "must be an integer in [1, 1000]");
  {
    RunConfig probe = config;
    set_param(probe, model, key, from);  // range checks, naming the key
    validate(probe, model);
    set_param(probe, model, key, to);
    validate(probe, model);
  }
}

Branch continue_orbit(const std::shared_ptr<const Model>& model, const RunConfig& config, const std::string& key,
                      double from, double to, const ContinuationOptions& options) {
  const auto started = std::chrono::steady_clock::now();
  check_continuation(*model, config, key, from, to, options.steps);
  Branch b;
  b.key = key;
  auto finish = [&]() -> Branch& {
    b.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    return b;
  };
  RunConfig start = config;
  set_param(start, *model, key, from);
  Orbit first = find_orbit(model, start, options.orbit);
  if (!first.converged) {
    b.why = first.why == "cancelled" ? first.why : "no orbit at the start (" + key + " = " + std::to_string(from) + "): " + first.why;
    return finish();
  }
  b.points.push_back({from, std::move(first)});
  auto cancelled = [&] {
    if (options.on_point && !options.on_point(b.points.back())) {
      b.why = "cancelled";
      return true;
    }
    return false;
  };
  if (cancelled()) return finish();
  const double full_step = (to - from) / options.steps;
  double step = full_step;
  int halvings = 0;
  while (true) {
    const double last = b.points.back().value;
    if ((to - last) / full_step <= 1e-9) break;
    double next = last + step;
    if ((to - next) / full_step < 1e-9) next = to;
    // secant prediction from the last two nodes
    ApexState guess = b.points.back().orbit.state;
    if (b.points.size() >= 2) {
      const BranchPoint& p0 = b.points[b.points.size() - 2];
      const BranchPoint& p1 = b.points.back();
      guess = p1.orbit.state + (p1.orbit.state - p0.orbit.state) * ((next - p1.value) / (p1.value - p0.value));
    }
    Orbit o = orbit_at(model, config, key, next, guess, options.orbit);
    if (!o.converged && o.why == "cancelled") {
      b.why = "cancelled";
      return finish();
    }
    if (!o.converged) {
      if (halvings >= options.max_halvings) {
        b.why = "the branch stops between " + key + " = " + std::to_string(last) + " and " + std::to_string(next) +
                ": " + o.why;
        return finish();
      }
      ++halvings;
      step *= 0.5;
      continue;
    }
    // a crossing between the last node and this one, located by bisection
    const Orbit& prev = b.points.back().orbit;
    const Outside before = count_outside(prev.multipliers);
    const Outside after = count_outside(o.multipliers);
    const std::pair<int, Bifurcation::Kind> kinds[] = {
        {after.below_minus_one - before.below_minus_one, Bifurcation::Kind::kPeriodDoubling},
        {after.above_one - before.above_one, Bifurcation::Kind::kFold},
        {after.complex - before.complex, Bifurcation::Kind::kNeimarkSacker}};
    for (const auto& [change, kind] : kinds) {
      if (change == 0) continue;
      double lo = last, hi = next;
      Outside lo_count = before;
      ApexState lo_state = prev.state, hi_state = o.state;
      std::vector<std::complex<double>> lo_mult = prev.multipliers, hi_mult = o.multipliers;
      for (int k = 0; k < options.locate_bisections; ++k) {
        const double mid = 0.5 * (lo + hi);
        const Orbit om = orbit_at(model, config, key, mid, 0.5 * (lo_state + hi_state), options.orbit);
        if (!om.converged) break;
        if (count_outside(om.multipliers) == lo_count) {
          lo = mid;
          lo_state = om.state;
          lo_mult = om.multipliers;
        } else {
          hi = mid;
          hi_state = om.state;
          hi_mult = om.multipliers;
        }
      }
      Bifurcation f;
      f.kind = kind;
      f.lo = std::min(lo, hi);
      f.hi = std::max(lo, hi);
      f.value = 0.5 * (lo + hi);
      const bool lost = change > 0;  // a multiplier left the circle going from lo to hi
      f.inside = crossing(lost ? lo_mult : hi_mult, kind);
      f.outside = crossing(lost ? hi_mult : lo_mult, kind);
      b.bifurcations.push_back(f);
    }
    b.points.push_back({next, std::move(o)});
    if (cancelled()) return finish();
    halvings = 0;
    step = full_step;
  }
  b.complete = true;
  return finish();
}

int apex_state_index(const std::string& name) {
  const auto& vars = apex_state_variables();
  for (std::size_t k = 0; k < vars.size(); ++k) {
    if (name == vars[k].name) return static_cast<int>(k);
  }
  return -1;
}

const char* to_string(BasinOutcome::Kind kind) {
  switch (kind) {
    case BasinOutcome::Kind::kFixedPoint: return "orbit";
    case BasinOutcome::Kind::kOtherAttractor: return "other_attractor";
    case BasinOutcome::Kind::kFell: return "fell";
    case BasinOutcome::Kind::kUndecided: return "undecided";
  }
  return "unknown";
}

std::vector<ApexState> orbit_apexes(const std::shared_ptr<const Model>& model, const RunConfig& config,
                                    const Orbit& orbit) {
  const StrideMap one(model, config, 1);
  std::vector<ApexState> out{orbit.state};
  for (int k = 1; k < orbit.period; ++k) {
    const StrideResult r = one.apply(out.back());
    if (!r.ok) throw std::runtime_error("the orbit's step " + std::to_string(k) + " failed: " + r.why);
    out.push_back(r.next);
  }
  return out;
}

BasinOutcome basin_outcome(const std::shared_ptr<const Model>& model, const RunConfig& config,
                           const std::vector<ApexState>& apexes, const ApexState& start,
                           const BasinOptions& options) {
  constexpr int kMaxOtherPeriod = 8;
  BasinOutcome out;
  out.period = static_cast<int>(apexes.size());
  const StrideMap map(model, config, 1);
  Simulation sim = map.simulation_at(start);
  auto nearest = [&](const ApexState& s) {
    double best = 1e300;
    for (const ApexState& a : apexes) best = std::min(best, (s - a).cwiseAbs().maxCoeff());
    return best;
  };
  std::vector<ApexState> seen{start};
  std::vector<double> times{sim.state().t}, xs{cm_position(*model, sim.state().q).x()};
  out.distance = nearest(start);
  if (out.distance < options.tolerance) {
    out.kind = BasinOutcome::Kind::kFixedPoint;
    out.speed = 0.0;
  }
  for (int step = 1; step <= options.max_steps && out.kind == BasinOutcome::Kind::kUndecided; ++step) {
    const bool td = sim.advance_to_event(EventType::kTouchdown, sim.state().t + kMaxStepTime);
    const bool apex = td && sim.advance_to_event(EventType::kApex, sim.state().t + kMaxStepTime);
    out.steps = step;
    if (sim.state().fallen || !apex) {
      out.kind = BasinOutcome::Kind::kFell;
      out.detail = sim.state().fallen ? to_string(sim.state().fall_reason) : "no apex within 5 s";
      out.speed = 0.0;
      return out;
    }
    ApexState s = reduce_at_apex(sim);
    if (config.control.mode == ControllerMode::kPaper) {
      for (int k = kSinceLiftoffX; k <= kSpeedErrorIntegral; ++k) s[k] = 0.0;
    }
    seen.push_back(s);
    times.push_back(sim.state().t);
    xs.push_back(cm_position(*model, sim.state().q).x());
    out.distance = nearest(s);
    const int n = static_cast<int>(seen.size()) - 1;
    if (out.distance < options.tolerance) {
      out.kind = BasinOutcome::Kind::kFixedPoint;
      const int back = std::min(n, out.period);
      out.speed = (xs[n] - xs[n - back]) / (times[n] - times[n - back]);
      return out;
    }
    // another periodic gait: a recurrence far tighter than the distance to the orbit (a start
    // that converges to the orbit recurs only as well as it approaches it)
    for (int p = 1; p <= kMaxOtherPeriod && p <= n && out.distance > 1e3 * options.tolerance; ++p) {
      if ((s - seen[static_cast<std::size_t>(n - p)]).cwiseAbs().maxCoeff() < 1e-2 * options.tolerance) {
        out.kind = BasinOutcome::Kind::kOtherAttractor;
        out.period = p;
        out.speed = (xs[n] - xs[n - p]) / (times[n] - times[n - p]);
        return out;
      }
    }
  }
  if (out.kind == BasinOutcome::Kind::kUndecided && seen.size() > 1) {
    const std::size_t n = seen.size() - 1;
    out.speed = (xs[n] - xs[n - 1]) / (times[n] - times[n - 1]);
  }
  return out;
}

}  // namespace biped
