#include "biped/simulation.hpp"

#include "biped/articulated.hpp"
#include "biped/run.hpp"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <utility>

namespace biped {

const char* to_string(FallReason r) {
  switch (r) {
    case FallReason::kNone: return "none";
    case FallReason::kTorsoPitch: return "torso_pitch";
    case FallReason::kHipTooLow: return "hip_too_low";
    case FallReason::kSwingFootGround: return "swing_foot_ground";
    case FallReason::kLegLengthLimit: return "leg_length_limit";
    case FallReason::kNumerical: return "numerical";
    case FallReason::kEventChatter: return "event_chatter";
    case FallReason::kFootSlid: return "foot_slid";
    case FallReason::kTripped: return "tripped";
  }
  return "unknown";
}

const char* to_string(Phase p) { return p == Phase::kStance ? "stance" : "flight"; }

const char* to_string(EventType t) {
  switch (t) {
    case EventType::kTouchdown: return "touchdown";
    case EventType::kLiftoff: return "liftoff";
    case EventType::kStepComplete: return "step";
    case EventType::kApex: return "apex";
    case EventType::kScuff: return "scuff";
    case EventType::kFall: return "fall";
    case EventType::kParamChange: return "param_change";
    case EventType::kFinished: return "finished";
    case EventType::kSlipStart: return "slip_start";
    case EventType::kSlipEnd: return "slip_end";
    case EventType::kPushRecovered: return "push_recovered";
  }
  return "unknown";
}

namespace {

// the torso's CM, where a push acts, m
Vec2 torso_cm(const Model& model, const VecQ& q) {
  const double d = model.params().torso_cm_distance;
  return Vec2(q[kX] - d * std::sin(q[kPitch]), q[kZ] + d * std::cos(q[kPitch]));
}

constexpr int kWork = 2 * kDof;
constexpr int kFriction = 2 * kDof + 1;  // energy friction took out, J
// Event slots: one event function each, firing when its value goes from > 0 to <= 0. Slots 0-2
// mean one thing in flight and another in stance; the others mean the same in both.
namespace slot {
// flight
constexpr int kFoot0Ground = 0;  // foot 0's height: touchdown of leg 0
constexpr int kFoot1Ground = 1;  // foot 1's height: touchdown of leg 1
constexpr int kApex = 2;         // the CM's vertical speed: the flight's apex
constexpr int kSwingEnd = 7;     // the landing leg's planned swing ends
// stance
constexpr int kSwingFootGround = 0;  // the swing foot's height: it strikes the ground (a fall)
constexpr int kRelease = 1;          // compression ends, then rule 3's release length
constexpr int kUnloaded = 2;         // the normal ground force: the ground stops pushing
// both
constexpr int kHipLow = 3;        // hip height above min_hip_height
constexpr int kPitchLimit = 4;    // torso pitch inside max_pitch
constexpr int kLegLimit0 = 5;     // leg 0 inside the prismatic joint's range
constexpr int kLegLimit1 = 6;     // leg 1 inside it
// stance with finite friction
constexpr int kFriction = 8;      // sticking: mu F_n - |F_t|; sliding: the slide's speed
constexpr int kSlideLimit = 9;    // sliding: max_slip less the distance slid
constexpr int kSegmentEnd = 10;   // sliding on a profile: distance to the segment's end
// articulated model
constexpr int kKneeLimit0 = 11;   // knee 0: free, its distance to the limit; held, the limit's torque
constexpr int kKneeLimit1 = 12;   // knee 1 likewise
constexpr int kTrailingUnloaded = 13;  // flight: the trailing foot's normal force
constexpr int kCount = 14;
static_assert(kCount == Simulation::kEventSlots);
}  // namespace slot
constexpr int kSlots = slot::kCount;
constexpr double kInactive = 1.0;
constexpr int kMaxEventsWithoutProgress = 32;

double grf_leg_angle(const Vec2& grf, double a) {
  // angle between the ground force and the leg axis pointing from foot to hip (at angle a)
  const Vec2 axis(-std::sin(a), std::cos(a));
  const double cross = axis.x() * grf.y() - axis.y() * grf.x();
  return std::abs(std::atan2(cross, axis.dot(grf)));
}

/// Illinois root finding (regula falsi with the stale end's value halved) for the first time in
/// (a, b] where g falls to zero: g(a) = fa > 0, g(b) = fb <= 0, at most 80 trials, until the
/// bracket is narrower than `width` (and, with `stop_at_small_end`, until |g(b)| < 1e-13).
/// Returns the bracket's right end, or a trial within 1e-13 of zero (close enough: taken on
/// whichever side it fell). `kept()` is called right after each trial that becomes the right end,
/// and after the trial within 1e-13 of zero.
template <class G, class Kept>
double illinois_root(double a, double fa, double b, double fb, double width, bool stop_at_small_end, G&& g,
                     Kept&& kept) {
  int side = 0;
  for (int iter = 0; iter < 80 && b - a > width && !(stop_at_small_end && std::abs(fb) < 1e-13); ++iter) {
    const double c = b - fb * (b - a) / (fb - fa);
    const double fc = g(c);
    if (fc <= 0.0) {
      b = c;
      fb = fc;
      kept();
      if (side == -1) fa *= 0.5;
      side = -1;
    } else {
      a = c;
      fa = fc;
      if (side == 1) fb *= 0.5;
      side = 1;
    }
    if (std::abs(fc) < 1e-13) {
      kept();
      return c;
    }
  }
  return b;
}

}  // namespace

Simulation::Simulation(std::shared_ptr<const Model> model, RunConfig config,
                       std::vector<ScheduledChange> schedule)
    : model_(std::move(model)), config_(std::move(config)), schedule_(std::move(schedule)) {
  validate(config_, *model_);
  terrain_ = Terrain::from_config(config_);
  std::stable_sort(schedule_.begin(), schedule_.end(),
                   [](const ScheduledChange& a, const ScheduledChange& b) { return a.t < b.t; });
  for (const ScheduledChange& c : schedule_) {
    const ParamSpec* spec = find_param(c.key);
    if (spec == nullptr || !spec->live) {
      throw InvalidParameter(c.key, "a schedule may only change live parameters");
    }
    if (!std::isfinite(c.t) || c.t < 0.0) {
      throw InvalidParameter(c.key, "scheduled time must be a finite number >= 0 s");
    }
    RunConfig trial = config_;
    biped::set_param(trial, *model_, c.key, c.value);
  }
  const ControlParams& p = config_.control;
  State& s = state_;
  if (config_.model == ModelKind::kArticulated) {
    art_ = std::make_shared<const ArticulatedModel>(*model_);
    const double angle[2] = {p.touchdown_angle, -p.touchdown_angle};
    const double length[2] = {p.touchdown_length, p.retract_length};
    s.q = articulated_state(*art_, 0.0, config_.initial_height, 0.0, angle, length);
    s.qd.setZero();
    s.qd[kX] = config_.initial_speed;
    const ArticulatedPose pose = articulated_pose(*art_, s.q, s.qd);
    s.memory = initial_memory(*model_, p, pose.q_virtual, pose.qd_virtual,
                              {cm_of(s.q), cm_velocity_of(s.q, s.qd)});
  } else {
    s.q << 0.0, config_.initial_height, 0.0, p.touchdown_angle, -p.touchdown_angle,
        p.touchdown_length, p.retract_length;
    s.qd.setZero();
    s.qd[kX] = config_.initial_speed;
    s.memory = initial_memory(*model_, p, s.q, s.qd);
  }
  current_step_.index = -1;
  h_adaptive_ = std::min(config_.dt, 1e-3);
  start_cm_x_ = cm_of(s.q).x();
  s.push_origin = torso_cm(*model_, s.q);
  sample_speed();
}

void Simulation::derivative(const Y& y, double t, Y& dy, Vec2* grf) const {
  // the last evaluation is kept: a step's first stage is the state the previous step's event
  // check evaluated, and the stance forces are read at that state too
  if (cache_valid_ && t == cache_t_ && y.v == cache_y_) {
    std::memcpy(dy.v.data(), cache_dy_.data(), sizeof(dy.v));
    if (grf != nullptr) *grf = cache_grf_;
    return;
  }
  ++evaluations_;
  if (art_) {
    derivative_articulated(y, t, dy);
    if (grf != nullptr) *grf = cache_grf_;
    return;
  }
  const VecQ q = y.q();
  const VecQ qd = y.qd();
  const bool memo = shape_memo_ && std::memcmp(shape_memo_->shape.data(), q.data() + kPitch,
                                               sizeof(shape_memo_->shape)) == 0;
  const Trig trig = memo ? shape_memo_->trig : trig_of(q);
  const MassMatrix m = memo ? shape_memo_->m : mass_matrix(*model_, q, trig);
  const VecQ tau =
      control(*model_, config_.control, state_.memory, t, q, qd, trig).generalized();
  const int leg = state_.phase == Phase::kStance ? state_.memory.stance_leg : -1;
  VecQ rhs = tau - bias_forces(*model_, q, qd, trig);
  if (config_.push_force_x != 0.0 || config_.push_force_z != 0.0) {
    // a force F on the torso CM, p = hip + d (-sin pitch, cos pitch): Q = (dp/dq)^T F
    const double d = model_->params().torso_cm_distance;
    rhs[kX] += config_.push_force_x;
    rhs[kZ] += config_.push_force_z;
    rhs[kPitch] += -d * (trig.c_pitch * config_.push_force_x + trig.s_pitch * config_.push_force_z);
  }
  const int slide = leg >= 0 ? state_.slide : 0;
  const Accel a = slide == 0 ? solve_dynamics(m, q, qd, rhs, trig, leg)
                             : solve_sliding_dynamics(m, q, qd, rhs, trig, leg, state_.ground_normal,
                                                      state_.ground_tangent,
                                                      config_.control.friction_coefficient * slide);
  dy.set_q(qd);
  dy.set_qd(a.qdd);
  dy.v[kWork] = tau.dot(qd);
  // friction's power is -mu F_n |v_t|: what it takes out, >= 0
  dy.v[kFriction] =
      slide == 0 ? 0.0
                 : -a.grf.dot(state_.ground_tangent) *
                       state_.ground_tangent.dot(foot_jacobian(q, leg, trig) * qd);
  if (grf != nullptr) *grf = a.grf;
  cache_valid_ = true;
  cache_t_ = t;
  std::memcpy(cache_y_.data(), y.v.data(), sizeof(cache_y_));
  std::memcpy(cache_dy_.data(), dy.v.data(), sizeof(cache_dy_));
  cache_grf_ = a.grf;
}

void Simulation::integrate(const Y& y0, double t0, double h, Y& y1, double* err) const {
  Y k1, k2, k3, k4, tmp;
  if (config_.integrator == IntegratorKind::kRk4) {
    derivative(y0, t0, k1, nullptr);
    tmp.v = y0.v + 0.5 * h * k1.v;
    derivative(tmp, t0 + 0.5 * h, k2, nullptr);
    tmp.v = y0.v + 0.5 * h * k2.v;
    derivative(tmp, t0 + 0.5 * h, k3, nullptr);
    tmp.v = y0.v + h * k3.v;
    derivative(tmp, t0 + h, k4, nullptr);
    y1.v = y0.v + (h / 6.0) * (k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v);
    if (err != nullptr) *err = 0.0;
    return;
  }
  // Dormand-Prince 5(4)
  Y k5, k6, k7;
  derivative(y0, t0, k1, nullptr);
  tmp.v = y0.v + h * (1.0 / 5.0) * k1.v;
  derivative(tmp, t0 + h / 5.0, k2, nullptr);
  tmp.v = y0.v + h * ((3.0 / 40.0) * k1.v + (9.0 / 40.0) * k2.v);
  derivative(tmp, t0 + 0.3 * h, k3, nullptr);
  tmp.v = y0.v + h * ((44.0 / 45.0) * k1.v - (56.0 / 15.0) * k2.v + (32.0 / 9.0) * k3.v);
  derivative(tmp, t0 + 0.8 * h, k4, nullptr);
  tmp.v = y0.v + h * ((19372.0 / 6561.0) * k1.v - (25360.0 / 2187.0) * k2.v +
                      (64448.0 / 6561.0) * k3.v - (212.0 / 729.0) * k4.v);
  derivative(tmp, t0 + h * (8.0 / 9.0), k5, nullptr);
  tmp.v = y0.v + h * ((9017.0 / 3168.0) * k1.v - (355.0 / 33.0) * k2.v +
                      (46732.0 / 5247.0) * k3.v + (49.0 / 176.0) * k4.v -
                      (5103.0 / 18656.0) * k5.v);
  derivative(tmp, t0 + h, k6, nullptr);
  y1.v = y0.v + h * ((35.0 / 384.0) * k1.v + (500.0 / 1113.0) * k3.v + (125.0 / 192.0) * k4.v -
                     (2187.0 / 6784.0) * k5.v + (11.0 / 84.0) * k6.v);
  if (err == nullptr) return;
  derivative(y1, t0 + h, k7, nullptr);
  const auto e = h * ((71.0 / 57600.0) * k1.v - (71.0 / 16695.0) * k3.v + (71.0 / 1920.0) * k4.v -
                      (17253.0 / 339200.0) * k5.v + (22.0 / 525.0) * k6.v - (1.0 / 40.0) * k7.v);
  double worst = 0.0;
  for (int i = 0; i < y0.v.size(); ++i) {
    const double scale =
        config_.atol + config_.rtol * std::max(std::abs(y0.v[i]), std::abs(y1.v[i]));
    worst = std::max(worst, std::abs(e[i]) / scale);
  }
  *err = worst;
}

const Trig& Simulation::trig_of(const VecQ& q) const {
  // keyed by the bits (not ==: sin(-0) and sin(+0) differ)
  TrigMemo& memo = trig_memo_;
  if (memo.valid && std::memcmp(memo.angles.data(), q.data() + kPitch, sizeof(memo.angles)) == 0) return memo.trig;
  memo.trig = Trig(q);
  std::memcpy(memo.angles.data(), q.data() + kPitch, sizeof(memo.angles));
  memo.valid = true;
  return memo.trig;
}

Simulation::Y Simulation::state_y() const {
  Y y;
  y.set_q(state_.q);
  y.set_qd(state_.qd);
  y.v[kWork] = state_.actuator_work;
  y.v[kFriction] = state_.friction_loss;
  return y;
}

void Simulation::event_values(const Y& y, double t, std::array<double, kEventSlots>& g, int only) const {
  // every event fires when its value goes from > 0 to <= 0
  if (art_) {
    event_values_articulated(y, t, g);
    return;
  }
  g.fill(kInactive);
  const VecQ q = y.q();
  const VecQ qd = y.qd();
  const ModelParams& mp = model_->params();
  const ControllerMemory& m = state_.memory;
  // the hip's height over the ground under it
  g[slot::kHipLow] = terrain_ ? q[kZ] - terrain_->height(q[kX]) - config_.min_hip_height
                              : q[kZ] - config_.min_hip_height;
  g[slot::kPitchLimit] = config_.max_pitch - std::abs(q[kPitch]);
  for (int i = 0; i < 2; ++i) {
    const double l = q[length_index(i)];
    g[slot::kLegLimit0 + i] = std::min(l - mp.min_leg_length, mp.max_leg_length - l);
  }
  const Trig trig = trig_of(q);
  if (state_.phase == Phase::kFlight) {
    for (int i = 0; i < 2; ++i) {
      const Vec2 f = foot_position(q, i, trig);
      g[slot::kFoot0Ground + i] = terrain_ ? f.y() - terrain_->height(f.x()) : f.y();
    }
    if (!m.lead_extending) g[slot::kApex] = cm_velocity(*model_, q, qd, trig).y();
    // the landing leg's planned swing ends: its feed-forward changes, so a step must end here
    if (!m.swing_done) g[slot::kSwingEnd] = m.swing_start + m.swing_duration - t;
    return;
  }
  const int s = m.stance_leg;
  const Vec2 swing_foot = foot_position(q, 1 - s, trig);
  g[slot::kSwingFootGround] =
      terrain_ ? swing_foot.y() - terrain_->height(swing_foot.x()) : swing_foot.y();
  g[slot::kRelease] = m.compression_done ? m.release_length - q[length_index(s)] : -qd[length_index(s)];
  const bool friction = !std::isinf(config_.control.friction_coefficient);
  const bool sliding = state_.slide != 0;
  // the ground force needs an evaluation: only for the slots that read it
  if (only < 0 || only == slot::kUnloaded || (friction && !sliding && only == slot::kFriction)) {
    Y dy;
    Vec2 grf;
    derivative(y, t, dy, &grf);
    g[slot::kUnloaded] = normal_component(grf);
    if (!friction) return;
    if (!sliding) {
      g[slot::kFriction] = config_.control.friction_coefficient * normal_component(grf) - std::abs(tangential(grf));
      return;
    }
  } else if (!(friction && sliding)) {
    return;
  }
  const Vec2 foot = foot_position(q, s, trig);
  const Vec2& tangent = state_.ground_tangent;
  const double slide_speed = state_.slide * tangent.dot(foot_jacobian(q, s, trig) * qd);
  g[slot::kFriction] = slide_speed;
  const double slid = current_step_.slip_distance + state_.slide * (tangent.dot(foot) - state_.slide_origin);
  g[slot::kSlideLimit] = config_.max_slip - slid;
  if (terrain_) {
    const int seg = state_.ground_segment;
    g[slot::kSegmentEnd] =
        state_.slide > 0 ? terrain_->end_x(seg) - foot.x() : foot.x() - terrain_->begin_x(seg);
  }
}

double Simulation::tangential(const Vec2& f) const {
  return terrain_ ? state_.ground_tangent.dot(f) : f.x();
}

double Simulation::normal_component(const Vec2& f) const {
  return terrain_ ? state_.ground_normal.dot(f) : f.y();
}

void Simulation::take_step(double t_goal) {
  const bool fixed = config_.integrator == IntegratorKind::kRk4;
  double remaining = t_goal - state_.t;
  while (remaining > 1e-13 && !done() && !stopped_) {
    Y y0;
    // stance forces at the start of the step (the state the last step ended in); a sticking
    // foot whose needed friction left the cone (after a change of mu, or at touchdown) slides
    track_stance_forces();
    if (done()) return;
    if (art_) release_unpushed_constraints();
    y0 = state_y();
    Y y1;
    double step = remaining;
    if (fixed) {
      integrate(y0, state_.t, step, y1, nullptr);
    } else {
      for (;;) {
        double err = 0.0;
        integrate(y0, state_.t, step, y1, &err);
        const double factor = err > 0.0 ? 0.9 * std::pow(err, -0.2) : 5.0;
        if (err <= 1.0 || step <= 1e-12) {
          h_adaptive_ = std::min(config_.dt, step * std::clamp(factor, 0.2, 5.0));
          break;
        }
        step *= std::clamp(factor, 0.1, 0.9);
      }
    }
    const bool stance = state_.phase == Phase::kStance;
    const bool held = stance || (art_ && constrained());
    if (held) project_onto_stance(y1);
    // the event values at the start are those the previous step ended with, unless an event or
    // a parameter change happened since
    std::array<double, kEventSlots> g1;
    if (!g_start_valid_) event_values(y0, state_.t, g_start_);
    const std::array<double, kEventSlots> g0 = g_start_;
    // a slide that begins from rest starts its speed's event at zero: a return to rest within
    // this first step is a crossing, located from a bisection (the value at the start is no
    // guide to where)
    const bool from_rest = slide_from_rest_ && stance && state_.slide != 0;
    slide_from_rest_ = false;
    // the time at the end of this step, computed once so that the state and the cached
    // evaluation carry the same bits
    const double t1 = step == remaining ? t_goal : state_.t + step;
    event_values(y1, t1, g1);
    int which = -1;
    double tau_event = step;
    for (int k = 0; k < kSlots; ++k) {
      const bool rest_start = from_rest && k == slot::kFriction && !(g0[k] > 0.0);
      if (!((g0[k] > 0.0 || rest_start) && g1[k] <= 0.0)) continue;
      // g_k(step(y0, tau)), each trial a real step from y0
      const double b = illinois_root(0.0, rest_start ? std::max(-g1[k], 1e-300) : g0[k], step, g1[k],
                                     1e-14 * std::max(1.0, state_.t), false, [&](double c) {
                                       Y yc;
                                       integrate(y0, state_.t, c, yc, nullptr);
                                       std::array<double, kEventSlots> gc;
                                       event_values(yc, state_.t + c, gc, k);
                                       return gc[k];
                                     }, [] {});
      if (b < tau_event || which < 0) {
        tau_event = b;
        which = k;
      }
    }
    if (which >= 0 && tau_event < step) {
      integrate(y0, state_.t, tau_event, y1, nullptr);
      if (held) project_onto_stance(y1);
    }
    state_.q = y1.q();
    state_.qd = y1.qd();
    state_.actuator_work = y1.v[kWork];
    state_.friction_loss = y1.v[kFriction];
    state_.t = which >= 0 ? state_.t + tau_event : t1;
    g_start_ = g1;
    g_start_valid_ = which < 0;
    if (!y1.v.allFinite()) {
      fall(FallReason::kNumerical);
      return;
    }
    if (which >= 0) {
      // events that keep firing with no time in between cannot be integrated past
      events_without_progress_ = tau_event < 1e-12 ? events_without_progress_ + 1 : 0;
      if (events_without_progress_ > kMaxEventsWithoutProgress) {
        fall(FallReason::kEventChatter);
        return;
      }
      apply_event(which);
    }
    sample_speed();
    if (!fixed) return;
    remaining = t_goal - state_.t;
  }
  if (fixed && !done() && !stopped_) state_.t = t_goal;
}

bool Simulation::dense() const { return config_.integrator == IntegratorKind::kRk4 && !art_; }

double Simulation::fixed_step() const {
  return art_ ? std::min(config_.dt, kArticulatedMaxStep) : config_.dt;
}

void Simulation::dense_state(const Piece& p, double theta, Y& y) const {
  // the continuous extension of classic RK4 (third order, exact at theta 0 and, before the
  // stance projection, at theta 1)
  const double th2 = theta * theta, th3 = th2 * theta;
  const double b1 = theta - 1.5 * th2 + (2.0 / 3.0) * th3;
  const double b23 = th2 - (2.0 / 3.0) * th3;
  const double b4 = -0.5 * th2 + (2.0 / 3.0) * th3;
  y.v = p.y0.v + p.h * (b1 * p.k1.v + b23 * (p.k2.v + p.k3.v) + b4 * p.k4.v);
}

void Simulation::rk4_stages(Piece& p, bool have_k1) const {
  const double h = p.h, t0 = p.t0;
  Y tmp;
  if (!have_k1) derivative(p.y0, t0, p.k1, nullptr);
  tmp.v = p.y0.v + 0.5 * h * p.k1.v;
  derivative(tmp, t0 + 0.5 * h, p.k2, nullptr);
  tmp.v = p.y0.v + 0.5 * h * p.k2.v;
  derivative(tmp, t0 + 0.5 * h, p.k3, nullptr);
  tmp.v = p.y0.v + h * p.k3.v;
  derivative(tmp, t0 + h, p.k4, nullptr);
  p.y1.v = p.y0.v + (h / 6.0) * (p.k1.v + 2.0 * p.k2.v + 2.0 * p.k3.v + p.k4.v);
}

void Simulation::compute_piece(double t_goal, bool on_grid) {
  // stance forces at the node (the state the last piece ended in); a sticking foot whose needed
  // friction left the cone slides
  track_stance_forces();
  if (done()) return;
  if (art_) release_unpushed_constraints();
  Piece& p = piece_;
  p.t0 = state_.t;
  p.h = t_goal - state_.t;
  p.y0 = state_y();
  rk4_stages(p);
  const bool stance = state_.phase == Phase::kStance;
  const bool held = stance || (art_ && constrained());
  if (held) project_onto_stance(p.y1);
  if (!g_start_valid_) event_values(p.y0, p.t0, g_start_);
  const std::array<double, kEventSlots>& g0 = g_start_;
  // a slide that begins from rest starts its speed's event at zero (see take_step)
  const bool from_rest = slide_from_rest_ && stance && state_.slide != 0;
  p.from_rest = slide_from_rest_;
  slide_from_rest_ = false;
  event_values(p.y1, t_goal, p.g1);
  int which = -1;
  double tau_event = p.h;
  Piece trial, at_b;
  bool trial_at_b = false;
  const auto keep_trial = [&] {
    at_b = trial;
    trial_at_b = true;
  };
  for (int k = 0; k < kSlots; ++k) {
    const bool rest_start = from_rest && k == slot::kFriction && !(g0[k] > 0.0);
    if (!((g0[k] > 0.0 || rest_start) && p.g1[k] <= 0.0)) continue;
    // g_k along the step's dense output
    const double b = illinois_root(0.0, rest_start ? std::max(-p.g1[k], 1e-300) : g0[k], p.h, p.g1[k],
                                   1e-14 * std::max(1.0, state_.t), false, [&](double c) {
                                     Y yc;
                                     dense_state(p, c / p.h, yc);
                                     std::array<double, kEventSlots> gc;
                                     event_values(yc, p.t0 + c, gc, k);
                                     return gc[k];
                                   }, [] {});
    if (b < tau_event || which < 0) {
      tau_event = b;
      which = k;
    }
  }
  if (which >= 0) {
    // the dense output's root is within its own error of the step's: Illinois goes on from it
    // on the integrator's own trajectory (each trial a real step from y0), so that the event
    // lands where that trajectory crosses (the value there on the far side, or within 1e-13 of
    // zero) in a few trials
    const int k = which;
    const bool rest_start = from_rest && k == slot::kFriction && !(g0[k] > 0.0);
    const double f_start = rest_start ? std::max(-p.g1[k], 1e-300) : g0[k];
    // each trial a step from y0 with the piece's own first stage; the trial at the bracket's
    // right end is kept, whose stages then serve the piece to the event
    const auto real_g = [&](double c) {
      trial.h = c;
      rk4_stages(trial, true);
      std::array<double, kEventSlots> gc;
      event_values(trial.y1, p.t0 + c, gc, k);
      return gc[k];
    };
    trial.t0 = p.t0;
    trial.y0 = p.y0;
    trial.k1 = p.k1;
    trial_at_b = false;
    double a = 0.0, fa = f_start, b = p.h, fb = p.g1[k];
    const double fc = tau_event < p.h ? real_g(tau_event) : fb;
    if (fc <= 0.0) {
      b = tau_event;
      fb = fc;
      if (tau_event < p.h) keep_trial();
    } else {
      a = tau_event;
      fa = fc;
    }
    tau_event = illinois_root(a, fa, b, fb, 1e-14 * std::max(1.0, state_.t), true, real_g, keep_trial);
  }
  p.which = which;
  p.t1 = t_goal;
  p.on_grid = on_grid;
  if (which >= 0 && tau_event < p.h) {
    // the piece ends at the event: a real step to it, whose stages serve its dense output (the
    // trial's at that very step when there was one, the same bits)
    p.h = tau_event;
    if (trial_at_b && at_b.h == tau_event) {
      p.k2 = at_b.k2;
      p.k3 = at_b.k3;
      p.k4 = at_b.k4;
      p.y1 = at_b.y1;
    } else {
      rk4_stages(p, true);
    }
    if (held) project_onto_stance(p.y1);
    p.t1 = p.t0 + tau_event;
    p.on_grid = false;
  }
  piece_valid_ = true;
}

void Simulation::sample_piece(double t_upto) {
  // speed samples at their own times, from the piece's dense output
  const Piece& p = piece_;
  while (static_cast<double>(speed_sample_count_) * kSpeedSampleDt <= t_upto + 1e-9) {
    const double ts = static_cast<double>(speed_sample_count_) * kSpeedSampleDt;
    Y y;
    if (ts >= p.t1 - 1e-9) {
      y = p.y1;
    } else {
      dense_state(p, std::max(0.0, ts - p.t0) / p.h, y);
    }
    cm_x_ring_[static_cast<size_t>(speed_sample_count_ % kSpeedSamples)] = cm_of(y.q()).x();
    ++speed_sample_count_;
  }
}

void Simulation::present(double t) {
  assert(piece_valid_ && t >= piece_.t0 && t < piece_.t1);
  Y y;
  dense_state(piece_, (t - piece_.t0) / piece_.h, y);
  // the dense output leaves the constraints by its own error: the state shown holds them
  if (state_.phase == Phase::kStance || (art_ && constrained())) {
    if (art_) {
      project_onto_stance(y);
    } else {
      project_shown(y);
    }
  }
  sample_piece(t);
  state_.q = y.q();
  state_.qd = y.qd();
  state_.actuator_work = y.v[kWork];
  state_.friction_loss = y.v[kFriction];
  state_.t = t;
}

void Simulation::project_shown(Y& y) const {
  // the stance foot back onto its anchor (or its ground line, sliding) by moving the hip, and
  // the velocity onto the constraint by the least-squares correction (not the kinetic-energy
  // metric's: the correction is of the dense output's error and needs no mass matrix)
  const int s = state_.memory.stance_leg;
  VecQ q = y.q();
  VecQ qd = y.qd();
  // (the shift moves the hip only: the angles' sines and cosines hold throughout)
  const Trig trig = trig_of(q);
  if (state_.slide != 0) {
    const Vec2& n = state_.ground_normal;
    const double e = n.dot(foot_position(q, s, trig) - state_.anchor);
    q[kX] -= e * n.x();
    q[kZ] -= e * n.y();
    const Eigen::Matrix<double, 1, kDof> jn = n.transpose() * foot_jacobian(q, s, trig);
    qd -= jn.transpose() * ((jn * qd) / jn.squaredNorm());
  } else {
    const Vec2 e = foot_position(q, s, trig) - state_.anchor;
    q[kX] -= e.x();
    q[kZ] -= e.y();
    const FootJacobian j = foot_jacobian(q, s, trig);
    const Mat2 jjt = j * j.transpose();
    qd -= j.transpose() * (jjt.inverse() * (j * qd));
  }
  y.set_q(q);
  y.set_qd(qd);
}

void Simulation::commit_piece() {
  piece_valid_ = false;
  const Piece& p = piece_;
  sample_piece(p.t1);
  state_.q = p.y1.q();
  state_.qd = p.y1.qd();
  state_.actuator_work = p.y1.v[kWork];
  state_.friction_loss = p.y1.v[kFriction];
  state_.t = p.t1;
  g_start_ = p.g1;
  g_start_valid_ = p.which < 0;
  if (!p.y1.v.allFinite()) {
    fall(FallReason::kNumerical);
    return;
  }
  if (p.on_grid) ++grid_index_;
  if (p.which < 0) return;
  // events that keep firing with no time in between cannot be integrated past
  events_without_progress_ = p.h < 1e-12 ? events_without_progress_ + 1 : 0;
  if (events_without_progress_ > kMaxEventsWithoutProgress) {
    fall(FallReason::kEventChatter);
    return;
  }
  apply_event(p.which);
}

void Simulation::drop_piece() {
  if (!piece_valid_) return;
  piece_valid_ = false;
  // the next piece starts from the state shown now
  if (state_.t == piece_.t0) slide_from_rest_ = piece_.from_rest;
  invalidate_evaluations();
}

void Simulation::track_stance_forces(bool may_slide) {
  if (state_.phase != Phase::kStance) {
    state_.grf.setZero();
    return;
  }
  Y y, dy;
  y = state_y();
  Vec2 grf;
  derivative(y, state_.t, dy, &grf);
  state_.grf = grf;
  const int s = state_.memory.stance_leg;
  // (the evaluation just made, or reused, at this state sensed the articulated model's legs)
  const double leg_angle = art_ ? cache_sense_.leg_angle[s] : state_.q[angle_index(s)];
  const double angle = grf_leg_angle(grf, leg_angle);
  current_step_.max_grf_leg_angle = std::max(current_step_.max_grf_leg_angle, angle);
  // the force at each step's start stands for the time since the last one
  const double dt = state_.t - stance_grf_time_;
  stance_grf_time_ = state_.t;
  const double magnitude = grf.norm();
  stance_grf_impulse_ += dt * magnitude;
  stance_grf_across_ += dt * magnitude * std::sin(angle);
  current_step_.grf_off_axis_share =
      stance_grf_impulse_ > 0.0 ? stance_grf_across_ / stance_grf_impulse_ : std::nan("");
  const double f_n = normal_component(grf), f_t = tangential(grf);
  if (!(f_n > 0.0)) return;
  if (may_slide && state_.slide == 0 && std::abs(f_t) > config_.control.friction_coefficient * f_n) {
    // the foot slides away from the force it would need: friction then pushes as it did
    start_slide(f_t > 0.0 ? -1 : 1);
    if (state_.slide != 0) {
      // the force is the sliding one from here
      current_step_.max_friction_ratio =
          std::max(current_step_.max_friction_ratio, config_.control.friction_coefficient);
      return;
    }
  }
  // a sticking force outside the cone lasts no time (the foot slides at once): the cone's edge
  const double ratio = std::min(std::abs(f_t / f_n), config_.control.friction_coefficient);
  current_step_.max_friction_ratio = std::max(current_step_.max_friction_ratio, ratio);
}

int Simulation::slide_direction(int preferred) {
  // a slide from rest along s t is consistent when friction, opposing it, still lets the foot
  // accelerate along s t; Coulomb's law picks the direction away from the force sticking needs,
  // which is consistent unless the contact is in a Painleve-type configuration
  const int leg = state_.memory.stance_leg;
  for (int s : {preferred, -preferred}) {
    state_.slide = s;
    invalidate_evaluations();
    Y y, dy;
    y = state_y();
    derivative(y, state_.t, dy, nullptr);
    const Vec2 foot_acc = foot_jacobian(state_.q, leg) * VecQ(dy.v.segment<kDof>(kDof)) +
                          foot_bias_acceleration(state_.q, state_.qd, leg);
    state_.slide = 0;
    invalidate_evaluations();
    if (s * state_.ground_tangent.dot(foot_acc) > 0.0) return s;
  }
  return 0;
}

void Simulation::start_slide(int s) {
  invalidate_evaluations();
  s = slide_direction(s);
  if (s == 0) return;  // no consistent slide: the foot stays stuck
  state_.slide = s;
  slide_from_rest_ = true;
  const Vec2 foot = foot_position(state_.q, state_.memory.stance_leg);
  state_.slide_origin = state_.ground_tangent.dot(foot);
  state_.slide_start = state_.t;
  ++current_step_.slips;
  Event e;
  e.type = EventType::kSlipStart;
  e.t = state_.t;
  e.leg = state_.memory.stance_leg;
  e.value = s;
  emit(e);
  // the foot's normal constraint only from here: nothing to project
  Y y, dy;
  y = state_y();
  derivative(y, state_.t, dy, &state_.grf);
}

double Simulation::slide_distance_now() const {
  if (state_.slide == 0) return 0.0;
  const Vec2 foot = foot_position(state_.q, state_.memory.stance_leg);
  return state_.slide * (state_.ground_tangent.dot(foot) - state_.slide_origin);
}

void Simulation::settle_slide() {
  if (state_.slide == 0) return;
  current_step_.slip_distance += slide_distance_now();
  current_step_.slip_time += state_.t - state_.slide_start;
  const Vec2 foot = foot_position(state_.q, state_.memory.stance_leg);
  state_.slide_origin = state_.ground_tangent.dot(foot);
  state_.slide_start = state_.t;
}

Vec2 Simulation::pinned_grf() {
  const int slide = state_.slide;
  state_.slide = 0;
  invalidate_evaluations();
  Y y, dy;
  y = state_y();
  Vec2 grf;
  derivative(y, state_.t, dy, &grf);
  state_.slide = slide;
  invalidate_evaluations();
  return grf;
}

void Simulation::project_stance() {
  Y y;
  y = state_y();
  project_onto_stance(y);
  state_.q = y.q();
  state_.qd = y.qd();
}

void Simulation::project_onto_stance(Y& y) const {
  if (art_) {
    VecQ q = y.q(), qd = y.qd();
    ArticulatedContacts c;
    c.stance_leg = state_.phase == Phase::kStance ? state_.memory.stance_leg : -1;
    c.trailing_leg = state_.phase == Phase::kFlight ? state_.trailing_leg : -1;
    c.knee_held[0] = state_.knee_held[0];
    c.knee_held[1] = state_.knee_held[1];
    articulated_project(*art_, c, state_.anchor, q, qd);
    y.set_q(q);
    y.set_qd(qd);
    return;
  }
  // position: the foot is affine in the hip position, so shifting the hip removes drift exactly
  const int s = state_.memory.stance_leg;
  VecQ q = y.q();
  // the shift below moves the hip only: the angles are those of y
  const Trig trig = trig_of(q);
  if (state_.slide != 0) {
    // sliding: only the foot's height over the ground line is held
    const Vec2& n = state_.ground_normal;
    const double e = n.dot(foot_position(q, s, trig) - state_.anchor);
    q[kX] -= e * n.x();
    q[kZ] -= e * n.y();
    const MassMatrix m = mass_matrix(*model_, q, trig);
    shape_memo_.emplace(ShapeMemo{{}, trig, m});
    std::memcpy(shape_memo_->shape.data(), q.data() + kPitch, sizeof(shape_memo_->shape));
    const Eigen::Matrix<double, 1, kDof> jn = n.transpose() * foot_jacobian(q, s, trig);
    const VecQ w_inv_jt = m.solve(VecQ(jn.transpose()));
    const VecQ qd = y.qd();
    y.set_q(q);
    y.set_qd(VecQ(qd - w_inv_jt * ((jn * qd) / (jn * w_inv_jt))));
    return;
  }
  const Vec2 e = foot_position(q, s, trig) - state_.anchor;
  q[kX] -= e.x();
  q[kZ] -= e.y();
  // velocity: the kinetic-energy-metric projection onto J qd = 0
  const MassMatrix m = mass_matrix(*model_, q, trig);
  shape_memo_.emplace(ShapeMemo{{}, trig, m});
  std::memcpy(shape_memo_->shape.data(), q.data() + kPitch, sizeof(shape_memo_->shape));
  const FootJacobian j = foot_jacobian(q, s, trig);
  const Eigen::Matrix<double, kDof, 2> w_inv_jt = m.solve(Eigen::Matrix<double, kDof, 2>(j.transpose()));
  const Mat2 w = j * w_inv_jt;
  const VecQ qd = y.qd();
  y.set_q(q);
  y.set_qd(VecQ(qd - w_inv_jt * (w.inverse() * (j * qd))));
}

void Simulation::apply_event(int which) {
  if (art_) {
    apply_event_articulated(which);
    return;
  }
  invalidate_evaluations();
  State& s = state_;
  ControllerMemory& m = s.memory;
  const ControlParams& p = config_.control;
  Event e;
  e.t = s.t;
  assert(which >= 0 && which < kSlots);
  switch (which) {
    case slot::kHipLow: fall(FallReason::kHipTooLow); return;
    case slot::kPitchLimit: fall(FallReason::kTorsoPitch); return;
    case slot::kLegLimit0:
    case slot::kLegLimit1: fall(FallReason::kLegLengthLimit); return;
    default: break;
  }
  if (s.phase == Phase::kFlight) {
    if (which == slot::kApex) {
      on_apex(m);
      e.type = EventType::kApex;
      emit(e);
      return;
    }
    if (which == slot::kSwingEnd) {
      m.swing_done = true;  // end of the planned swing: nothing to record
      return;
    }
    static_assert(slot::kFoot0Ground == 0 && slot::kFoot1Ground == 1);
    const int leg = which;  // the touchdown slots are the legs' numbers
    assert(leg == 0 || leg == 1);
    const Vec2 v_cm = cm_velocity(*model_, s.q, s.qd);
    const Vec2 foot = foot_position(s.q, leg);
    int segment = -1;
    if (terrain_) {
      if (terrain_->on_riser(foot.x(), foot.y(), 1e-6)) {
        fall(FallReason::kTripped);
        return;
      }
      segment = terrain_->segment(foot.x());
    }
    const Vec2 normal = terrain_ ? terrain_->normal(segment) : Vec2(0.0, 1.0);
    const Impact impact =
        touchdown_impact(*model_, s.q, s.qd, leg, normal, config_.control.friction_coefficient);
    s.qd = impact.qd_plus;
    s.impact_loss += impact.energy_loss;
    e.leg = leg;
    if (!impact.sticks) {
      e.type = EventType::kScuff;
      emit(e);
      return;
    }
    // the step that ended with this touchdown now knows its flight time
    if (current_step_.index >= 0) {
      current_step_.t_flight =
          s.t - (current_step_.t_touchdown + current_step_.t_contact);
      Event done_event;
      done_event.type = EventType::kStepComplete;
      done_event.t = s.t;
      done_event.leg = current_step_.leg;
      done_event.step = current_step_;
      emit(done_event);
    }
    s.phase = Phase::kStance;
    s.anchor = Vec2(foot.x(), terrain_ ? terrain_->height_on(segment, foot.x()) : 0.0);
    s.ground_segment = segment;
    s.ground_normal = normal;
    s.ground_tangent = Vec2(normal.y(), -normal.x());
    s.slide = impact.slide;
    on_touchdown(*model_, p, m, s.q, s.qd, leg);
    m.ground_height = s.anchor.y();
    project_stance();
    if (s.qd[length_index(leg)] >= 0.0) m.compression_done = true;
    StepMetrics st;
    st.index = step_count_++;
    st.leg = leg;
    st.t_touchdown = s.t;
    st.vx_i = v_cm.x();
    st.vz_i = -v_cm.y();
    st.theta_o = s.q[angle_index(leg)];
    st.l_o = s.q[length_index(leg)];
    st.R = p.stance_force;
    st.leg_extension = m.leg_extension;
    st.eta = p.eta;
    st.eri = p.eta * model_->total_mass() * st.vx_i * st.vz_i /
             (st.l_o * st.theta_o * (st.R - model_->weight()));
    st.eta_measured = std::nan("");
    st.t_contact = std::nan("");
    st.t_flight = std::nan("");
    st.impulse_x = impact.impulse.x();
    st.impulse_z = impact.impulse.y();
    st.impact_loss = impact.energy_loss;
    current_step_ = st;
    stance_cm_x_ = cm_position(*model_, s.q).x();
    stance_friction_start_ = s.friction_loss;
    stance_grf_time_ = s.t;
    stance_grf_impulse_ = stance_grf_across_ = 0.0;
    if (s.slide != 0) {
      // the impact ended on the cone's edge: the stance begins sliding
      s.slide_origin = s.ground_tangent.dot(foot_position(s.q, leg));
      s.slide_start = s.t;
      current_step_.slips = 1;
    }
    track_stance_forces(false);
    e.type = EventType::kTouchdown;
    e.step = current_step_;
    emit(e);
    if (s.slide != 0) {
      Event slip;
      slip.type = EventType::kSlipStart;
      slip.t = s.t;
      slip.leg = leg;
      slip.value = s.slide;
      emit(slip);
    } else if (std::isfinite(p.friction_coefficient)) {
      track_stance_forces();  // a sticking impact whose stance needs more than the cone slides
    }
    return;
  }
  // stance
  const int leg = m.stance_leg;
  if (which == slot::kSwingFootGround) {
    fall(FallReason::kSwingFootGround);
    return;
  }
  if (which == slot::kSlideLimit) {
    settle_slide();
    fall(FallReason::kFootSlid);
    return;
  }
  if (which == slot::kFriction) {
    if (s.slide == 0) {
      // sticking ends: the needed friction reached the cone's edge
      start_slide(tangential(pinned_grf()) > 0.0 ? -1 : 1);
      return;
    }
    // the slide stopped: the foot sticks where it is if the cone holds the force it needs
    settle_slide();
    const double slid = current_step_.slip_distance;
    const int old = s.slide;
    s.anchor = foot_position(s.q, leg);
    const Vec2 grf = pinned_grf();
    const double f_n = normal_component(grf), f_t = tangential(grf);
    if (f_n > 0.0 && std::abs(f_t) <= config_.control.friction_coefficient * f_n) {
      s.slide = 0;
      project_stance();
      Event end;
      end.type = EventType::kSlipEnd;
      end.t = s.t;
      end.leg = leg;
      end.value = slid;
      emit(end);
    } else {
      // it slides on, away from the force sticking would need (usually back)
      s.slide = 0;
      const int next = slide_direction(f_t > 0.0 ? -1 : 1);
      s.slide = next != 0 ? next : -old;
      slide_from_rest_ = true;
    }
    return;
  }
  if (which == slot::kSegmentEnd) {
    // the sliding foot reached the end of its ground segment
    settle_slide();
    const Vec2 foot = foot_position(s.q, leg);
    const int next = s.ground_segment + s.slide;
    const int count = static_cast<int>(terrain_->vertices().size());
    const bool riser = next >= 0 && next + 1 < count &&
                       terrain_->begin_x(next) == terrain_->end_x(next);
    if (riser) {
      fall(FallReason::kFootSlid);  // off the edge of a step, or into its face
      return;
    }
    s.ground_segment = next;
    s.ground_normal = terrain_->normal(next);
    s.ground_tangent = terrain_->tangent(next);
    s.anchor = foot;
    s.slide_origin = s.ground_tangent.dot(foot);
    // the foot follows the new segment: a plastic impact onto its line removes the normal speed
    const double before = kinetic_energy(*model_, s.q, s.qd);
    project_stance();
    s.impact_loss += before - kinetic_energy(*model_, s.q, s.qd);
    return;
  }
  if (which == slot::kRelease && !m.compression_done) {
    m.compression_done = true;
    if (s.q[length_index(leg)] < m.release_length) return;
  }
  // liftoff: rule 3's release, or the ground force vanished
  assert(which == slot::kRelease || which == slot::kUnloaded);
  settle_slide();
  s.slide = 0;
  current_step_.friction_loss = s.friction_loss - stance_friction_start_;
  current_step_.unloaded = which == slot::kUnloaded;
  current_step_.t_contact = s.t - current_step_.t_touchdown;
  current_step_.liftoff_angle = s.q[angle_index(leg)];
  current_step_.liftoff_length = s.q[length_index(leg)];
  // the stance's mean forward CM speed as a fraction of the touchdown speed: the paper's eta
  const double mean_vx = (cm_position(*model_, s.q).x() - stance_cm_x_) / current_step_.t_contact;
  current_step_.eta_measured = mean_vx / current_step_.vx_i;
  s.phase = Phase::kFlight;
  s.grf.setZero();
  on_liftoff(*model_, p, m, s.q, s.qd, s.t);
  e.type = EventType::kLiftoff;
  e.leg = leg;
  e.step = current_step_;
  emit(e);
}

void Simulation::emit(const Event& e) {
  if (stop_after_ && e.type == *stop_after_) stopped_ = true;
  if (event_count_ < kMaxEventsPerAdvance) {
    events_[static_cast<size_t>(event_count_++)] = e;
  } else if (e.type == EventType::kFall || e.type == EventType::kFinished) {
    // the run's end is never the event dropped (a chattering foot fills the buffer with scuffs
    // before the fall it leads to): it takes the last slot, whose event is counted as dropped
    events_[static_cast<size_t>(kMaxEventsPerAdvance - 1)] = e;
    ++events_dropped_;
  } else {
    ++events_dropped_;
  }
}

void Simulation::fall(FallReason reason) {
  state_.fallen = true;
  state_.fall_reason = reason;
  state_.fall_time = state_.t;
  Event e;
  e.type = EventType::kFall;
  e.t = state_.t;
  e.reason = reason;
  emit(e);
}

void Simulation::sample_speed() {
  while (static_cast<double>(speed_sample_count_) * kSpeedSampleDt <= state_.t + 1e-9) {
    cm_x_ring_[static_cast<size_t>(speed_sample_count_ % kSpeedSamples)] = cm_of(state_.q).x();
    ++speed_sample_count_;
  }
}

double Simulation::mean_speed(double window) const {
  if (!(window > 0.0 && window <= kMaxSpeedWindow)) {
    throw std::invalid_argument("mean_speed window must be in (0, 10] s");
  }
  const double x_now = cm_of(state_.q).x();
  if (state_.t <= 0.0) return cm_velocity_of(state_.q, state_.qd).x();
  const long back = static_cast<long>(std::floor(window / kSpeedSampleDt + 0.5));
  const long newest = speed_sample_count_ - 1;
  long index = newest - back;
  if (index < 0) return (x_now - start_cm_x_) / state_.t;
  const double t_old = static_cast<double>(index) * kSpeedSampleDt;
  const double x_old = cm_x_ring_[static_cast<size_t>(index % kSpeedSamples)];
  if (state_.t - t_old <= 0.0) return cm_velocity_of(state_.q, state_.qd).x();
  return (x_now - x_old) / (state_.t - t_old);
}

void Simulation::apply_schedule() {
  while (next_scheduled_ < schedule_.size() && schedule_[next_scheduled_].t <= state_.t + 1e-12) {
    const ScheduledChange& c = schedule_[next_scheduled_++];
    drop_piece();
    settle_push_work();
    biped::set_param(config_, *model_, c.key, c.value);
    invalidate_evaluations();
    emit(param_change_event(state_.t, *find_param(c.key), c.value));
  }
}

void Simulation::advance_to(double t_target) {
  event_count_ = 0;
  events_dropped_ = 0;
  if (config_.duration > 0.0) t_target = std::min(t_target, config_.duration);
  while (!done() && !stopped_ && state_.t < t_target - 1e-12) {
    apply_schedule();
    double t_end = t_target;
    if (next_scheduled_ < schedule_.size()) {
      t_end = std::min(t_end, std::max(schedule_[next_scheduled_].t, state_.t));
    }
    if (dense()) {
      // the fixed step keeps its grid t_n = n dt whatever the targets: a target inside a step
      // is served by the step's dense output, and how the caller chunks time never changes the
      // steps taken
      if (!piece_valid_) {
        double goal = static_cast<double>(grid_index_ + 1) * config_.dt;
        bool on_grid = true;
        // a scheduled change ends the piece at its time
        if (next_scheduled_ < schedule_.size()) {
          const double t_change = std::max(schedule_[next_scheduled_].t, state_.t);
          if (t_change < goal - 1e-9 * config_.dt) {
            goal = t_change;
            on_grid = false;
          }
        }
        if (goal - state_.t <= 1e-13) {
          state_.t = std::max(state_.t, goal);
          if (on_grid) ++grid_index_;
          continue;
        }
        compute_piece(goal, on_grid);
        if (!piece_valid_) continue;
      }
      if (piece_.t1 <= t_end + 1e-9 * config_.dt) {
        commit_piece();
      } else {
        present(t_end);
      }
      continue;
    }
    if (config_.integrator == IntegratorKind::kRk4) {
      // the fixed step keeps a grid t_n = n dt computed from n, so how the caller chunks time
      // (and rounding in its targets) never changes the steps taken
      const double grid_next = static_cast<double>(grid_index_ + 1) * fixed_step();
      const bool on_grid = grid_next <= t_end + 1e-9 * fixed_step();
      take_step(on_grid ? grid_next : t_end);
      if (on_grid && !done() && !stopped_) ++grid_index_;
      continue;
    }
    double h = std::min(h_adaptive_, t_end - state_.t);
    if (h <= 1e-13) continue;
    // do not leave a sliver before the target
    if (t_end - (state_.t + h) < 1e-9) h = t_end - state_.t;
    take_step(state_.t + h);
  }
  if (stopped_) return;
  apply_schedule();
  if (!done() && config_.duration > 0.0 && state_.t >= config_.duration - 1e-12) {
    state_.finished = true;
    Event e;
    e.type = EventType::kFinished;
    e.t = state_.t;
    emit(e);
  }
}

bool Simulation::advance_to_event(EventType type, double t_target) {
  stop_after_ = type;
  stopped_ = false;
  advance_to(t_target);
  const bool met = stopped_;
  stop_after_.reset();
  stopped_ = false;
  return met;
}

void Simulation::place(const State& state) {
  assert(state.q.allFinite() && state.qd.allFinite());
  state_ = state;
  grid_index_ = static_cast<long>(std::floor(state.t / fixed_step() + 1e-9));
  h_adaptive_ = std::min(config_.dt, 1e-3);
  shape_memo_.reset();
  invalidate_evaluations();
  piece_valid_ = false;
  events_without_progress_ = 0;
}

void Simulation::require_live(std::string_view key) const {
  const ParamSpec* spec = find_param(key);
  if (spec != nullptr && !spec->live) {
    throw NotLive(spec->key);
  }
}

double Simulation::set_param(std::string_view key, double value) {
  require_live(key);
  RunConfig trial = config_;
  biped::set_param(trial, *model_, key, value);
  drop_piece();
  settle_push_work();
  config_ = std::move(trial);
  invalidate_evaluations();
  return state_.t;
}

double Simulation::set_param(std::string_view key, std::string_view text) {
  require_live(key);
  RunConfig trial = config_;
  biped::set_param(trial, *model_, key, text);
  drop_piece();
  settle_push_work();
  config_ = std::move(trial);
  invalidate_evaluations();
  return state_.t;
}

void Simulation::invalidate_evaluations() {
  cache_valid_ = false;
  g_start_valid_ = false;
}

void Simulation::settle_push_work() {
  state_.push_work = external_work();
  state_.push_origin = torso_cm(*model_, state_.q);
}

double Simulation::external_work() const {
  const Vec2 force(config_.push_force_x, config_.push_force_z);
  if (force.isZero()) return state_.push_work;
  return state_.push_work + force.dot(torso_cm(*model_, state_.q) - state_.push_origin);
}

double Simulation::energy() const {
  if (art_) return articulated_energy(*art_, state_.q, state_.qd);
  return kinetic_energy(*model_, state_.q, state_.qd) + potential_energy(*model_, state_.q);
}

Vec2 Simulation::cm_of(const VecQ& q) const {
  return art_ ? articulated_cm(*art_, q) : cm_position(*model_, q);
}

Vec2 Simulation::cm_velocity_of(const VecQ& q, const VecQ& qd) const {
  return art_ ? articulated_cm_velocity(*art_, q, qd) : cm_velocity(*model_, q, qd);
}

Vec2 Simulation::foot_of(const VecQ& q, int leg) const {
  if (!art_) return foot_position(q, leg);
  return point_position(art_->tree, forward_kinematics(art_->tree, TreeVec(q), TreeVec(VecQ::Zero())),
                        art_->foot[leg]);
}

Frame Simulation::frame() const {
  Frame f;
  const State& s = state_;
  f.t = s.t;
  f.cm = cm_of(s.q);
  f.cm_velocity = cm_velocity_of(s.q, s.qd);
  f.hip = Vec2(s.q[kX], s.q[kZ]);
  f.pitch = s.q[kPitch];
  if (art_) {
    const ArticulatedPose pose = articulated_pose(*art_, s.q, s.qd);
    f.has_knees = true;
    for (int i = 0; i < 2; ++i) {
      f.leg_angle[i] = pose.q_virtual[angle_index(i)];
      f.leg_length[i] = pose.q_virtual[length_index(i)];
      f.foot[i] = point_position(art_->tree, pose.k, art_->foot[i]);
      f.knee[i] = point_position(art_->tree, pose.k, art_->knee[i]);
    }
  } else {
    for (int i = 0; i < 2; ++i) {
      f.leg_angle[i] = s.q[angle_index(i)];
      f.leg_length[i] = s.q[length_index(i)];
      f.foot[i] = foot_position(s.q, i);
    }
  }
  f.phase = s.phase;
  f.stance_leg = s.phase == Phase::kStance ? s.memory.stance_leg : -1;
  f.slide = s.phase == Phase::kStance ? s.slide : 0;
  if (s.phase == Phase::kStance) {
    // the cached evaluation is the next step's first stage: keep it
    const bool valid = cache_valid_;
    const double t = cache_t_;
    const Eigen::Matrix<double, 2 * kDof + 2, 1> cy = cache_y_, cdy = cache_dy_;
    const Vec2 cgrf = cache_grf_;
    const double knee_torque[2] = {cache_knee_torque_[0], cache_knee_torque_[1]};
    const ArticulatedSense sense = cache_sense_;
    Y y, dy;
    y.v << s.q, s.qd, s.actuator_work, s.friction_loss;
    derivative(y, s.t, dy, &f.grf);
    cache_knee_torque_[0] = knee_torque[0];
    cache_knee_torque_[1] = knee_torque[1];
    cache_sense_ = sense;
    cache_valid_ = valid;
    cache_t_ = t;
    cache_y_ = cy;
    cache_dy_ = cdy;
    cache_grf_ = cgrf;
  }
  f.eri = current_step_.index >= 0 ? current_step_.eri : 0.0;
  f.steps = step_count_;
  return f;
}


// ---------------------------------------------------------------------------------------------
// The articulated model (biped/articulated.hpp). The state is the tree's; the controller sees
// the virtual legs. Rigid no-slip flat ground only (the configuration refuses finite friction
// and terrain for it), so the sliding paths above never run for it.

namespace {
// the landing leg's planned swing is over by time t
bool past_swing_end(const ControllerMemory& m, double t) { return t >= m.swing_start + m.swing_duration; }
}  // namespace

ArticulatedContacts Simulation::contacts_now() const {
  ArticulatedContacts c;
  c.stance_leg = state_.phase == Phase::kStance ? state_.memory.stance_leg : -1;
  c.trailing_leg = state_.phase == Phase::kFlight ? state_.trailing_leg : -1;
  c.knee_held[0] = state_.knee_held[0];
  c.knee_held[1] = state_.knee_held[1];
  return c;
}

bool Simulation::constrained() const {
  return state_.phase == Phase::kStance || state_.trailing_leg >= 0 || state_.knee_held[0] ||
         state_.knee_held[1];
}

void Simulation::derivative_articulated(const Y& y, double t, Y& dy) const {
  const VecQ q = y.q();
  const VecQ qd = y.qd();
  const ArticulatedPose pose = articulated_pose(*art_, q, qd);
  const Actuation u = control(*model_, config_.control, state_.memory, t, pose.q_virtual, pose.qd_virtual);
  const ArticulatedContacts c = contacts_now();
  const VecQ tau =
      articulated_joint_forces(*art_, config_, pose, u, q, qd, state_.memory.stance_leg, state_.knee_motor);
  VecQ f = tau;
  if (config_.push_force_x != 0.0 || config_.push_force_z != 0.0) {
    // the torso's pitch is an absolute angle in the tree too: the same generalised force
    const double d = model_->params().torso_cm_distance;
    f[kX] += config_.push_force_x;
    f[kZ] += config_.push_force_z;
    f[kPitch] += -d * (std::cos(q[kPitch]) * config_.push_force_x + std::sin(q[kPitch]) * config_.push_force_z);
  }
  const ArticulatedAccel a = articulated_dynamics(*art_, pose.k, f, c);
  dy.set_q(qd);
  dy.set_qd(a.qdd);
  // every joint torque's work, the knee springs' and dampers' included
  dy.v[kWork] = tau.dot(qd);
  dy.v[kFriction] = 0.0;
  cache_valid_ = true;
  cache_t_ = t;
  cache_y_ = y.v;
  cache_dy_ = dy.v;
  cache_grf_ = a.grf;
  cache_knee_torque_[0] = a.knee_limit_torque[0];
  cache_knee_torque_[1] = a.knee_limit_torque[1];
  for (int i = 0; i < 2; ++i) {
    cache_sense_.foot_height[i] = point_position(art_->tree, pose.k, art_->foot[i]).y();
    cache_sense_.leg_angle[i] = pose.q_virtual[angle_index(i)];
    cache_sense_.leg_length[i] = pose.q_virtual[length_index(i)];
    cache_sense_.leg_length_rate[i] = pose.qd_virtual[length_index(i)];
  }
  cache_sense_.cm_vz = state_.phase == Phase::kFlight ? cm_velocity(art_->tree, pose.k).y() : 0.0;
}

void Simulation::event_values_articulated(const Y& y, double t, std::array<double, kEventSlots>& g) const {
  g.fill(kInactive);
  const VecQ q = y.q();
  const ModelParams& mp = model_->params();
  const ControllerMemory& m = state_.memory;
  // the evaluation at this state (the next step's first, when no event fires) senses it
  Y dy;
  derivative(y, t, dy, nullptr);
  const ArticulatedSense& sense = cache_sense_;
  g[slot::kHipLow] = q[kZ] - config_.min_hip_height;
  g[slot::kPitchLimit] = config_.max_pitch - std::abs(q[kPitch]);
  for (int i = 0; i < 2; ++i) {
    // the virtual leg's length range, and the knee's range at the folded end
    const double l = sense.leg_length[i];
    g[slot::kLegLimit0 + i] = std::min({l - mp.min_leg_length, mp.max_leg_length - l,
                                        art_->leg.max_knee_flexion - q[tree_leg_index(i)]});
  }
  const bool stance = state_.phase == Phase::kStance;
  if (stance) g[slot::kUnloaded] = cache_grf_.y();
  if (!stance && state_.trailing_leg >= 0) g[slot::kTrailingUnloaded] = cache_grf_.y();
  for (int i = 0; i < 2; ++i) {
    // a free knee reaches its limit; a held one is released when the limit would have to pull
    g[slot::kKneeLimit0 + i] = state_.knee_held[i] ? cache_knee_torque_[i]
                                                   : q[tree_leg_index(i)] - art_->leg.min_knee_flexion;
  }
  if (!stance) {
    for (int i = 0; i < 2; ++i) {
      if (i != state_.trailing_leg) g[slot::kFoot0Ground + i] = sense.foot_height[i];
    }
    if (!m.lead_extending) g[slot::kApex] = sense.cm_vz;
    if (!m.swing_done) g[slot::kSwingEnd] = m.swing_start + m.swing_duration - t;
    return;
  }
  const int s = m.stance_leg;
  g[slot::kSwingFootGround] = sense.foot_height[1 - s];
  g[slot::kRelease] = m.compression_done ? m.release_length - sense.leg_length[s] : -sense.leg_length_rate[s];
}

double Simulation::constraint_force_now(int which_knee) {
  invalidate_evaluations();
  Y y, dy;
  y = state_y();
  derivative(y, state_.t, dy, nullptr);
  const double f = which_knee >= 0 ? cache_knee_torque_[which_knee] : cache_grf_.y();
  invalidate_evaluations();
  return f;
}

void Simulation::release_unpushed_constraints() {
  // a change of the controller's memory or of a parameter (an apex, a swing's end, a live
  // change) can turn a held knee's or a trailing foot's force at once: such a constraint would
  // pull from the start of the step, where its event cannot see a crossing
  if (!(state_.knee_held[0] || state_.knee_held[1] || (state_.phase == Phase::kFlight && state_.trailing_leg >= 0))) {
    return;
  }
  Y y, dy;
  y = state_y();
  derivative(y, state_.t, dy, nullptr);
  bool changed = false;
  for (int i = 0; i < 2; ++i) {
    if (state_.knee_held[i] && !(cache_knee_torque_[i] > 0.0)) {
      state_.knee_held[i] = false;
      changed = true;
    }
  }
  if (state_.phase == Phase::kFlight && state_.trailing_leg >= 0 && !(cache_grf_.y() > 0.0)) {
    state_.trailing_leg = -1;
    changed = true;
  }
  if (changed) invalidate_evaluations();
}

void Simulation::release_pulling_knees() {
  for (int i = 0; i < 2; ++i) {
    if (state_.knee_held[i] && !(constraint_force_now(i) > 0.0)) state_.knee_held[i] = false;
  }
}

void Simulation::apply_event_articulated(int which) {
  invalidate_evaluations();
  State& s = state_;
  ControllerMemory& m = s.memory;
  const ControlParams& p = config_.control;
  Event e;
  e.t = s.t;
  assert(which >= 0 && which < kSlots);
  switch (which) {
    case slot::kHipLow: fall(FallReason::kHipTooLow); return;
    case slot::kPitchLimit: fall(FallReason::kTorsoPitch); return;
    case slot::kLegLimit0:
    case slot::kLegLimit1: fall(FallReason::kLegLengthLimit); return;
    default: break;
  }
  if (which == slot::kTrailingUnloaded) {
    s.trailing_leg = -1;  // the ground stopped pushing the trailing foot: it leaves
    release_pulling_knees();
    return;
  }
  if (which == slot::kKneeLimit0 || which == slot::kKneeLimit1) {
    const int knee = which - slot::kKneeLimit0;
    if (s.knee_held[knee]) {
      s.knee_held[knee] = false;  // the limit would pull: the knee leaves it
      return;
    }
    // the knee reaches its limit: a plastic impulse stops it there, and the limit holds it
    const ArticulatedImpact impact = articulated_impact(*art_, s.q, s.qd, contacts_now(), -1, knee);
    s.qd = impact.qd_plus;
    s.impact_loss += impact.energy_loss;
    s.knee_held[0] = impact.knee_held[0];
    s.knee_held[1] = impact.knee_held[1];
    project_stance();
    release_pulling_knees();
    return;
  }
  const ArticulatedPose pose = articulated_pose(*art_, s.q, s.qd);
  if (s.phase == Phase::kFlight) {
    if (which == slot::kApex) {
      on_apex(m);
      e.type = EventType::kApex;
      emit(e);
      return;
    }
    if (which == slot::kSwingEnd) {
      m.swing_done = true;
      return;
    }
    const int leg = which;
    assert(leg == 0 || leg == 1);
    if (leg != m.lead_leg) {
      // the leg released last meets the ground again: the ground holds its foot's height (a
      // passive contact the controller, in flight, is not told of) while it pushes
      const ArticulatedImpact impact = articulated_impact(*art_, s.q, s.qd, contacts_now(), leg, -1, true);
      s.qd = impact.qd_plus;
      s.impact_loss += impact.energy_loss;
      s.knee_held[0] = impact.knee_held[0];
      s.knee_held[1] = impact.knee_held[1];
      s.trailing_leg = leg;
      project_stance();
      if (!(constraint_force_now(-1) > 0.0)) s.trailing_leg = -1;
      release_pulling_knees();
      return;
    }
    // the landing leg touches down; a trailing foot leaves the ground as the stance begins
    s.trailing_leg = -1;
    const Vec2 v_cm = cm_velocity(art_->tree, pose.k);
    const Vec2 foot = point_position(art_->tree, pose.k, art_->foot[leg]);
    const ArticulatedImpact impact = articulated_impact(*art_, s.q, s.qd, contacts_now(), leg, -1);
    s.qd = impact.qd_plus;
    s.impact_loss += impact.energy_loss;
    s.knee_held[0] = impact.knee_held[0];
    s.knee_held[1] = impact.knee_held[1];
    e.leg = leg;
    if (!impact.sticks) {
      e.type = EventType::kScuff;
      emit(e);
      return;
    }
    if (current_step_.index >= 0) {
      current_step_.t_flight = s.t - (current_step_.t_touchdown + current_step_.t_contact);
      Event done_event;
      done_event.type = EventType::kStepComplete;
      done_event.t = s.t;
      done_event.leg = current_step_.leg;
      done_event.step = current_step_;
      emit(done_event);
    }
    s.phase = Phase::kStance;
    s.anchor = Vec2(foot.x(), 0.0);
    s.ground_segment = -1;
    s.ground_normal = Vec2(0.0, 1.0);
    s.ground_tangent = Vec2(1.0, 0.0);
    s.slide = 0;
    m.stance_leg = leg;  // the projection holds this foot
    project_stance();
    const ArticulatedPose after = articulated_pose(*art_, s.q, s.qd);
    on_touchdown(*model_, p, m, after.q_virtual, after.qd_virtual, leg, {cm_of(s.q), cm_velocity_of(s.q, s.qd)});
    m.ground_height = 0.0;
    if (config_.knee_actuation == KneeActuation::kSeriesElastic) {
      s.knee_motor = series_elastic_stance_motor(*art_, config_, after, s.q, leg);
    }
    release_pulling_knees();
    if (after.qd_virtual[length_index(leg)] >= 0.0) m.compression_done = true;
    StepMetrics st;
    st.index = step_count_++;
    st.leg = leg;
    st.t_touchdown = s.t;
    st.vx_i = v_cm.x();
    st.vz_i = -v_cm.y();
    st.theta_o = after.q_virtual[angle_index(leg)];
    st.l_o = after.q_virtual[length_index(leg)];
    st.R = p.stance_force;
    st.leg_extension = m.leg_extension;
    st.eta = p.eta;
    st.eri = p.eta * model_->total_mass() * st.vx_i * st.vz_i / (st.l_o * st.theta_o * (st.R - model_->weight()));
    st.eta_measured = std::nan("");
    st.t_contact = std::nan("");
    st.t_flight = std::nan("");
    st.impulse_x = impact.impulse.x();
    st.impulse_z = impact.impulse.y();
    st.impact_loss = impact.energy_loss;
    current_step_ = st;
    stance_cm_x_ = cm_of(s.q).x();
    stance_friction_start_ = s.friction_loss;
    stance_grf_time_ = s.t;
    stance_grf_impulse_ = stance_grf_across_ = 0.0;
    track_stance_forces(false);
    e.type = EventType::kTouchdown;
    e.step = current_step_;
    emit(e);
    return;
  }
  const int leg = m.stance_leg;
  if (which == slot::kSwingFootGround) {
    fall(FallReason::kSwingFootGround);
    return;
  }
  if (which == slot::kRelease && !m.compression_done) {
    m.compression_done = true;
    if (pose.q_virtual[length_index(leg)] < m.release_length) return;
  }
  assert(which == slot::kRelease || which == slot::kUnloaded);
  current_step_.friction_loss = 0.0;
  current_step_.unloaded = which == slot::kUnloaded;
  current_step_.t_contact = s.t - current_step_.t_touchdown;
  current_step_.liftoff_angle = pose.q_virtual[angle_index(leg)];
  current_step_.liftoff_length = pose.q_virtual[length_index(leg)];
  const double mean_vx = (cm_of(s.q).x() - stance_cm_x_) / current_step_.t_contact;
  current_step_.eta_measured = mean_vx / current_step_.vx_i;
  s.phase = Phase::kFlight;
  s.grf.setZero();
  on_liftoff(*model_, p, m, pose.q_virtual, pose.qd_virtual, s.t, {cm_of(s.q), cm_velocity_of(s.q, s.qd)});
  if (past_swing_end(m, s.t)) m.swing_done = true;
  if (which == slot::kRelease) {
    // the controller's release: the foot stays on the ground while the ground pushes it
    s.trailing_leg = leg;
    if (!(constraint_force_now(-1) > 0.0)) s.trailing_leg = -1;
  }
  release_pulling_knees();
  e.type = EventType::kLiftoff;
  e.leg = leg;
  e.step = current_step_;
  emit(e);
}

}  // namespace biped
