#include "biped/controller.hpp"

#include <algorithm>
#include <cmath>

namespace biped {
namespace {

// the landing leg's angle target never leads its touchdown angle by more than this, rad
constexpr double kMaxSwingBackLead = 0.6;
// regulator limits on the touchdown angle, rad, and on the leg extension, m
constexpr double kMinRegulatedAngle = 0.05;
constexpr double kMaxRegulatedAngle = 0.7;
constexpr double kMinRegulatedExtension = -0.03;
constexpr double kMaxRegulatedExtension = 0.06;

double leg_length_force(const ControlParams& p, double target, const VecQ& q, const VecQ& qd,
                        int leg) {
  return p.length_kp * (target - q[length_index(leg)]) - p.length_kd * qd[length_index(leg)];
}

double hip_pd(const ControlParams& p, double angle_target, double rate_target, const VecQ& q,
              const VecQ& qd, int leg) {
  return p.swing_kp * (angle_target - q[angle_index(leg)]) +
         p.swing_kd * (rate_target - qd[angle_index(leg)]);
}

double commanded_touchdown_angle(const ControlParams& p, const ControllerMemory& m) {
  if (p.mode == ControllerMode::kPaper && p.touchdown_policy == TouchdownPolicy::kFixed) {
    return p.touchdown_angle;
  }
  return m.touchdown_angle;
}

}  // namespace

Actuation control(const Model& model, const ControlParams& p, const ControllerMemory& m,
                  const VecQ& q, const VecQ& qd) {
  Actuation u;
  // rule 1: the torque the torso must feel to stay upright
  const double torso_torque = -p.torso_kp * q[kPitch] - p.torso_kd * qd[kPitch];
  if (m.stance_leg >= 0) {
    const int s = m.stance_leg;
    const int w = 1 - s;
    // rule 2: swing leg in opposition, q_w = -q_s
    const double tau_w = hip_pd(p, -q[angle_index(s)], -qd[angle_index(s)], q, qd, w);
    u.hip_torque[w] = tau_w;
    u.hip_torque[s] = -torso_torque - tau_w;
    // constant force R along the stance leg
    u.leg_force[s] = p.stance_force;
    double swing_length = p.retract_length;
    if (p.mode == ControllerMode::kRegulated) {
      // ground clearance: shorten the swing leg when the hip sinks
      const double c = std::max(std::cos(q[angle_index(w)]), 0.2);
      const double clear_length = (q[kZ] - p.ground_clearance) / c;
      swing_length = std::clamp(clear_length, model.params().min_leg_length + 0.02,
                                p.retract_length);
    }
    u.leg_force[w] = leg_length_force(p, swing_length, q, qd, w);
    return u;
  }
  // flight: the landing leg swings back so that it reaches its touchdown angle when the hip
  // reaches touchdown height, its foot then moving backwards at `swing_back` of the forward speed
  const int lead = m.lead_leg;
  const int trail = 1 - lead;
  const double g = model.params().gravity;
  const Vec2 v_cm = cm_velocity(model, q, qd);
  const double angle_td = commanded_touchdown_angle(p, m);
  const double hip_at_touchdown = p.touchdown_length * std::cos(angle_td);
  const double disc = v_cm.y() * v_cm.y() + 2.0 * g * (q[kZ] - hip_at_touchdown);
  const double time_left = disc > 0.0 ? std::max(0.0, (v_cm.y() + std::sqrt(disc)) / g) : 0.0;
  const double rate = p.swing_back * v_cm.x() / (p.touchdown_length * std::cos(angle_td));
  double angle_target = angle_td + rate * time_left;
  double rate_target = -rate;
  if (angle_target > angle_td + kMaxSwingBackLead) {
    angle_target = angle_td + kMaxSwingBackLead;
    rate_target = 0.0;
  }
  const double tau_lead = hip_pd(p, angle_target, rate_target, q, qd, lead);
  u.hip_torque[lead] = tau_lead;
  u.hip_torque[trail] = -torso_torque - tau_lead;
  u.leg_force[lead] = leg_length_force(
      p, m.lead_extending ? p.touchdown_length : p.retract_length, q, qd, lead);
  u.leg_force[trail] = leg_length_force(p, p.retract_length, q, qd, trail);
  return u;
}

double plan_touchdown_angle(const Model& model, const ControlParams& p, ControllerMemory& m,
                            const VecQ& q, const VecQ& qd, double t) {
  if (p.mode == ControllerMode::kPaper) {
    m.touchdown_angle = p.touchdown_policy == TouchdownPolicy::kMirror
                            ? std::clamp(m.last_liftoff_angle, 0.0, 1.2)
                            : p.touchdown_angle;
    return m.touchdown_angle;
  }
  // regulated: eq. (10) solved for theta_o at the target speed (ERI = 1), with the last
  // touchdown's vertical speed, plus PI feedback on the speed error (Raibert-style placement)
  const double vx = cm_velocity(model, q, qd).x();
  const double error = vx - p.target_speed;
  const double dt = std::max(0.0, t - m.last_regulator_time);
  m.last_regulator_time = t;
  if (p.speed_ki > 0.0) {
    const double limit = 0.3 / p.speed_ki;
    m.speed_error_integral = std::clamp(m.speed_error_integral + error * dt, -limit, limit);
  }
  const double vz = m.last_touchdown_vz > 0.0 ? m.last_touchdown_vz : 0.8;
  const double excess = p.stance_force - model.weight();
  const double angle_eri =
      p.eta * model.total_mass() * p.target_speed * vz / (p.touchdown_length * excess);
  m.touchdown_angle = std::clamp(angle_eri + p.speed_kp * error + p.speed_ki * m.speed_error_integral,
                                 kMinRegulatedAngle, kMaxRegulatedAngle);
  return m.touchdown_angle;
}

void on_touchdown(const Model& model, const ControlParams& p, ControllerMemory& m, const VecQ& q,
                  const VecQ& qd, int leg, double vz_down) {
  m.stance_leg = leg;
  m.touchdown_length = q[length_index(leg)];
  m.compression_done = false;
  m.last_touchdown_vz = vz_down;
  double extension = p.leg_extension;
  if (p.mode == ControllerMode::kRegulated) {
    // section VII's leg extension as the speed actuator
    const double vx = cm_velocity(model, q, qd).x();
    extension = std::clamp(p.leg_extension + p.extension_kp * (p.target_speed - vx),
                           kMinRegulatedExtension, kMaxRegulatedExtension);
  }
  m.leg_extension = extension;
  m.release_length = m.touchdown_length + extension;
}

void on_liftoff(const Model& model, const ControlParams& p, ControllerMemory& m, const VecQ& q,
                const VecQ& qd, double t) {
  const int s = m.stance_leg;
  m.last_liftoff_angle = -q[angle_index(s)];
  m.lead_leg = 1 - s;
  m.stance_leg = -1;
  m.lead_extending = cm_velocity(model, q, qd).y() <= 0.0;
  plan_touchdown_angle(model, p, m, q, qd, t);
}

void on_apex(ControllerMemory& m) { m.lead_extending = true; }

ControllerMemory initial_memory(const Model& model, const ControlParams& p, const VecQ& q,
                                const VecQ& qd) {
  ControllerMemory m;
  m.lead_leg = 0;
  m.stance_leg = -1;
  m.lead_extending = cm_velocity(model, q, qd).y() <= 0.0;
  m.touchdown_length = p.touchdown_length;
  m.leg_extension = p.leg_extension;
  m.release_length = p.touchdown_length + p.leg_extension;
  m.last_liftoff_angle = p.touchdown_angle;
  plan_touchdown_angle(model, p, m, q, qd, 0.0);
  return m;
}

}  // namespace biped
