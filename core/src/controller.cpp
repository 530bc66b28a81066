#include "biped/controller.hpp"

#include <algorithm>
#include <cmath>

namespace biped {
namespace {

// shortest swing the planner schedules, s
constexpr double kMinSwingDuration = 0.04;
// regulator limits on the touchdown angle, rad, and on the leg extension, m
constexpr double kMinRegulatedAngle = 0.05;
constexpr double kMaxRegulatedAngle = 0.7;
constexpr double kMinRegulatedExtension = -0.03;
constexpr double kMaxRegulatedExtension = 0.06;

double leg_length_force(const ControlParams& p, double target, const VecQ& q, const VecQ& qd,
                        int leg) {
  return p.length_kp * (target - q[length_index(leg)]) - p.length_kd * qd[length_index(leg)];
}

double hip_pd(double kp, double kd, double angle_target, double rate_target, const VecQ& q,
              const VecQ& qd, int leg) {
  return kp * (angle_target - q[angle_index(leg)]) + kd * (rate_target - qd[angle_index(leg)]);
}

double commanded_touchdown_angle(const ControlParams& p, const ControllerMemory& m) {
  if (p.mode == ControllerMode::kPaper && p.touchdown_policy == TouchdownPolicy::kFixed) {
    return p.touchdown_angle;
  }
  return m.touchdown_angle;
}

}  // namespace

BodyCm closed_form_cm(const Model& model, const VecQ& q, const VecQ& qd) {
  return {cm_position(model, q), cm_velocity(model, q, qd)};
}

namespace {

// sin and cos of leg i's angle: from the evaluation's Trig when it has one (the same bits)
void leg_sin_cos(const Trig* trig, const VecQ& q, int leg, double& s, double& c) {
  if (trig != nullptr) {
    s = trig->s[leg];
    c = trig->c[leg];
    return;
  }
  sin_cos(q[angle_index(leg)], s, c);
}

Actuation control_with(const Model& model, const ControlParams& p, const ControllerMemory& m,
                       double t, const VecQ& q, const VecQ& qd, const Trig* trig) {
  Actuation u;
  // rule 1: the torque the torso must feel to stay upright
  const double torso_torque = -p.torso_kp * q[kPitch] - p.torso_kd * qd[kPitch];
  if (m.stance_leg >= 0) {
    const int s = m.stance_leg;
    const int w = 1 - s;
    // rule 2: swing leg in opposition, q_w = -q_s
    const double tau_w = hip_pd(p.swing_kp, p.swing_kd, -q[angle_index(s)], -qd[angle_index(s)], q, qd, w);
    u.hip_torque[w] = tau_w;
    u.hip_torque[s] = -torso_torque - tau_w;
    // constant force R along the stance leg
    u.leg_force[s] = p.stance_force;
    u.length_target[s] = std::nan("");
    double swing_length = p.retract_length;
    if (p.mode == ControllerMode::kRegulated) {
      // ground clearance: shorten the swing leg when the hip sinks
      double sw = 0.0, cw = 0.0;
      leg_sin_cos(trig, q, w, sw, cw);
      const double c = std::max(cw, 0.2);
      const double clear_length = (q[kZ] - m.ground_height - p.ground_clearance) / c;
      swing_length = std::clamp(clear_length, model.params().min_leg_length + 0.02,
                                p.retract_length);
      if (std::isfinite(p.friction_coefficient) && p.friction_share > 0.0) {
        // friction-aware: the stance hip torque's share of the ground force (about tau / l
        // across the leg, with R along it) is held inside the planned cone
        double ss = 0.0, cs = 0.0;
        leg_sin_cos(trig, q, s, ss, cs);
        const double mu = p.friction_share * p.friction_coefficient;
        const double l = q[length_index(s)];
        const double lo = -p.stance_force * (mu * cs + ss) / std::max(cs - mu * ss, 1e-3);
        const double hi = p.stance_force * (mu * cs - ss) / (cs + mu * ss);
        if (lo <= hi) u.hip_torque[s] = std::clamp(u.hip_torque[s], l * lo, l * hi);
      }
    }
    u.leg_force[w] = leg_length_force(p, swing_length, q, qd, w);
    u.length_target[w] = swing_length;
    return u;
  }
  // flight: the landing leg follows the swing planned at liftoff (or at the start)
  const int lead = m.lead_leg;
  const int trail = 1 - lead;
  double angle_target, rate_target, accel_target;
  const double tau_s = std::min(t - m.swing_start, m.swing_duration);
  if (!m.swing_done) {
    // cubic Hermite from (angle0, rate0) to (angle1, rate1)
    const double T = m.swing_duration;
    const double a0 = m.swing_angle0, v0 = m.swing_rate0, a1 = m.swing_angle1, v1 = m.swing_rate1;
    const double c2 = (3.0 * (a1 - a0) - (2.0 * v0 + v1) * T) / (T * T);
    const double c3 = (2.0 * (a0 - a1) + (v0 + v1) * T) / (T * T * T);
    angle_target = a0 + v0 * tau_s + c2 * tau_s * tau_s + c3 * tau_s * tau_s * tau_s;
    rate_target = v0 + 2.0 * c2 * tau_s + 3.0 * c3 * tau_s * tau_s;
    accel_target = 2.0 * c2 + 6.0 * c3 * tau_s;
  } else {
    // late touchdown: keep swinging back at the planned rate
    angle_target = m.swing_angle1 + m.swing_rate1 * (t - m.swing_start - m.swing_duration);
    rate_target = m.swing_rate1;
    accel_target = 0.0;
  }
  const ModelParams& mp = model.params();
  const double leg_inertia_at_hip = mp.leg_inertia + mp.leg_mass * mp.leg_cm_distance * mp.leg_cm_distance +
                                    mp.foot_mass * q[length_index(lead)] * q[length_index(lead)];
  const double tau_lead =
      leg_inertia_at_hip * accel_target + hip_pd(p.landing_kp, p.landing_kd, angle_target, rate_target, q, qd, lead);
  u.hip_torque[lead] = tau_lead;
  u.hip_torque[trail] = -torso_torque - tau_lead;
  const double lead_length = m.lead_extending ? p.touchdown_length : p.retract_length;
  u.leg_force[lead] = leg_length_force(p, lead_length, q, qd, lead);
  u.leg_force[trail] = leg_length_force(p, p.retract_length, q, qd, trail);
  u.length_target[lead] = lead_length;
  u.length_target[trail] = p.retract_length;
  return u;
}

}  // namespace

Actuation control(const Model& model, const ControlParams& p, const ControllerMemory& m,
                  double t, const VecQ& q, const VecQ& qd) {
  return control_with(model, p, m, t, q, qd, nullptr);
}

Actuation control(const Model& model, const ControlParams& p, const ControllerMemory& m,
                  double t, const VecQ& q, const VecQ& qd, const Trig& trig) {
  return control_with(model, p, m, t, q, qd, &trig);
}

double plan_touchdown_angle(const Model& model, const ControlParams& p, ControllerMemory& m,
                            const VecQ& q, const VecQ& qd, double t) {
  return plan_touchdown_angle(model, p, m, q, qd, t, closed_form_cm(model, q, qd));
}

double plan_touchdown_angle(const Model& model, const ControlParams& p, ControllerMemory& m,
                            const VecQ&, const VecQ&, double t, const BodyCm& cm) {
  if (p.mode == ControllerMode::kPaper) {
    m.touchdown_angle = p.touchdown_policy == TouchdownPolicy::kMirror
                            ? std::clamp(m.last_liftoff_angle, 0.0, 1.2)
                            : p.touchdown_angle;
    return m.touchdown_angle;
  }
  // regulated: Raibert-style placement, the nominal touchdown angle plus PI feedback on the
  // forward speed (faster -> land further ahead -> brake)
  // the speed regulated is the stride average (liftoff to liftoff), which is what a run's mean
  // speed is made of; the first flight uses the CM's flight speed
  const double cm_x = cm.position.x();
  const double vx = m.last_liftoff_time >= 0.0 && t > m.last_liftoff_time + 1e-6
                        ? (cm_x - m.last_liftoff_cm_x) / (t - m.last_liftoff_time)
                        : cm.velocity.x();
  m.last_liftoff_cm_x = cm_x;
  m.last_liftoff_time = t;
  const double dt = std::max(0.0, t - m.last_regulator_time);
  m.last_regulator_time = t;
  // a new target speed is approached at no more than speed_ramp
  const double max_change = p.speed_ramp * dt;
  m.reference_speed += std::clamp(p.target_speed - m.reference_speed, -max_change, max_change);
  const double error = vx - m.reference_speed;
  if (p.speed_ki > 0.0) {
    const double limit = 0.3 / p.speed_ki;
    m.speed_error_integral = std::clamp(m.speed_error_integral + error * dt, -limit, limit);
  }
  // the feed-forward angle is the one eq. (10) gives for the regulated vertical speed
  const double vz_nominal = equilibrium_vertical_speed(model, p, m.reference_speed);
  const double vz_target = regulated_vertical_speed(model, p, m.reference_speed);
  const double angle_ff = p.touchdown_angle * vz_target / vz_nominal;
  // friction-aware: a landing angle whose leg-axis force would leave the planned cone is not
  // commanded
  const double max_angle =
      std::isfinite(p.friction_coefficient) && p.friction_share > 0.0
          ? std::clamp(std::atan(p.friction_share * p.friction_coefficient), kMinRegulatedAngle,
                       kMaxRegulatedAngle)
          : kMaxRegulatedAngle;
  m.touchdown_angle =
      std::clamp(angle_ff + p.speed_kp * error + p.speed_ki * m.speed_error_integral,
                 kMinRegulatedAngle, max_angle);
  return m.touchdown_angle;
}

double equilibrium_vertical_speed(const Model& model, const ControlParams& p, double speed) {
  // eq. (10) solved for v_zi at the given speed and the nominal touchdown angle
  return p.touchdown_length * p.touchdown_angle * (p.stance_force - model.weight()) /
         (p.eta * model.total_mass() * std::max(speed, 0.1));
}

double regulated_vertical_speed(const Model& model, const ControlParams& p, double speed) {
  return std::clamp(equilibrium_vertical_speed(model, p, speed), p.min_vertical_speed,
                    std::max(p.min_vertical_speed, p.max_vertical_speed));
}

void on_touchdown(const Model& model, const ControlParams& p, ControllerMemory& m, const VecQ& q,
                  const VecQ& qd, int leg) {
  on_touchdown(model, p, m, q, qd, leg, closed_form_cm(model, q, qd));
}

void on_touchdown(const Model& model, const ControlParams& p, ControllerMemory& m, const VecQ& q,
                  const VecQ&, int leg, const BodyCm& cm) {
  m.stance_leg = leg;
  m.touchdown_length = q[length_index(leg)];
  m.compression_done = false;
  double extension = p.leg_extension;
  if (p.mode == ControllerMode::kRegulated) {
    // section VII's leg extension as the energy actuator: R * delta-l is the net work of the
    // stance, so correct a fraction of the gap to the energy of the equilibrium gait (target
    // speed, and the vertical speed the ERI asks for at the nominal touchdown angle)
    const Vec2 v = cm.velocity;
    const double speed = m.reference_speed;
    const double vz_target = regulated_vertical_speed(model, p, speed);
    const double energy_gap =
        0.5 * model.total_mass() * (speed * speed + vz_target * vz_target - v.squaredNorm());
    extension = std::clamp(p.leg_extension + p.extension_kp * energy_gap / p.stance_force,
                           kMinRegulatedExtension, kMaxRegulatedExtension);
  }
  m.leg_extension = extension;
  m.release_length = m.touchdown_length + extension;
}

void on_liftoff(const Model& model, const ControlParams& p, ControllerMemory& m, const VecQ& q,
                const VecQ& qd, double t) {
  on_liftoff(model, p, m, q, qd, t, closed_form_cm(model, q, qd));
}

void on_liftoff(const Model& model, const ControlParams& p, ControllerMemory& m, const VecQ& q,
                const VecQ& qd, double t, const BodyCm& cm) {
  const int s = m.stance_leg;
  m.last_liftoff_angle = -q[angle_index(s)];
  m.lead_leg = 1 - s;
  m.stance_leg = -1;
  m.lead_extending = cm.velocity.y() <= 0.0;
  plan_touchdown_angle(model, p, m, q, qd, t, cm);
  plan_swing(model, p, m, t, q, qd, cm);
}

void on_apex(ControllerMemory& m) { m.lead_extending = true; }

void plan_swing(const Model& model, const ControlParams& p, ControllerMemory& m, double t,
                const VecQ& q, const VecQ& qd) {
  plan_swing(model, p, m, t, q, qd, closed_form_cm(model, q, qd));
}

void plan_swing(const Model& model, const ControlParams& p, ControllerMemory& m, double t,
                const VecQ& q, const VecQ& qd, const BodyCm& cm) {
  const int lead = m.lead_leg;
  const double g = model.params().gravity;
  const double angle_td = commanded_touchdown_angle(p, m);
  const Vec2 v_cm = cm.velocity;
  // ballistic time until the hip is at touchdown height
  const double hip_at_touchdown = p.touchdown_length * std::cos(angle_td);
  const double disc = v_cm.y() * v_cm.y() + 2.0 * g * (q[kZ] - m.ground_height - hip_at_touchdown);
  const double ballistic = disc > 0.0 ? (v_cm.y() + std::sqrt(disc)) / g : 0.0;
  // the leg only extends after the apex, so touchdown is no sooner than the apex plus the
  // extension's rise time (about 2.5 / natural frequency of the length PD)
  const double extension_time =
      p.length_kp > 0.0 ? 2.5 * std::sqrt(model.params().foot_mass / p.length_kp) : 0.0;
  const double time_left = std::max(ballistic, std::max(0.0, v_cm.y()) / g + extension_time);
  m.swing_start = t;
  m.swing_done = false;
  m.swing_duration = std::max(time_left, kMinSwingDuration);
  m.swing_angle0 = q[angle_index(lead)];
  m.swing_rate0 = qd[angle_index(lead)];
  m.swing_angle1 = angle_td;
  // swing-back: the foot's backward speed relative to the hip is swing_back times the forward speed
  m.swing_rate1 = -p.swing_back * v_cm.x() / (p.touchdown_length * std::cos(angle_td));
}

ControllerMemory initial_memory(const Model& model, const ControlParams& p, const VecQ& q,
                                const VecQ& qd) {
  return initial_memory(model, p, q, qd, closed_form_cm(model, q, qd));
}

ControllerMemory initial_memory(const Model& model, const ControlParams& p, const VecQ& q,
                                const VecQ& qd, const BodyCm& cm) {
  ControllerMemory m;
  m.lead_leg = 0;
  m.stance_leg = -1;
  m.lead_extending = cm.velocity.y() <= 0.0;
  m.touchdown_length = p.touchdown_length;
  m.leg_extension = p.leg_extension;
  m.release_length = p.touchdown_length + p.leg_extension;
  m.last_liftoff_angle = p.touchdown_angle;
  m.reference_speed = cm.velocity.x();
  plan_touchdown_angle(model, p, m, q, qd, 0.0, cm);
  plan_swing(model, p, m, 0.0, q, qd, cm);
  return m;
}

}  // namespace biped
