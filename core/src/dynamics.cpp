#include "biped/dynamics.hpp"

#include <cmath>

namespace biped {
namespace {

// Order of the 5 "rest" coordinates in MassMatrix::diag/coupling: q[2..6].
constexpr int kRest = 2;

Vec2 leg_axis(const VecQ& q, int leg) {
  // unit vector from hip to foot
  const double a = q[angle_index(leg)];
  return {std::sin(a), -std::cos(a)};
}

}  // namespace

VecQ Actuation::generalized() const {
  VecQ f = VecQ::Zero();
  for (int i = 0; i < 2; ++i) {
    f[kPitch] -= hip_torque[i];
    f[angle_index(i)] += hip_torque[i];
    f[length_index(i)] += leg_force[i];
  }
  return f;
}

Trig::Trig(const VecQ& q)
    : s_pitch(std::sin(q[kPitch])),
      c_pitch(std::cos(q[kPitch])),
      s{std::sin(q[kAngle0]), std::sin(q[kAngle1])},
      c{std::cos(q[kAngle0]), std::cos(q[kAngle1])} {}

MassMatrix mass_matrix(const Model& model, const VecQ& q) { return mass_matrix(model, q, Trig(q)); }

MassMatrix mass_matrix(const Model& model, const VecQ& q, const Trig& trig) {
  const ModelParams& p = model.params();
  MassMatrix m;
  m.total_mass = model.total_mass();
  const double sa = trig.s_pitch, ca = trig.c_pitch;
  m.diag[0] = p.torso_inertia + p.torso_mass * p.torso_cm_distance * p.torso_cm_distance;
  m.coupling.row(0) << -p.torso_mass * p.torso_cm_distance * ca,
      -p.torso_mass * p.torso_cm_distance * sa;
  for (int i = 0; i < 2; ++i) {
    const double s = trig.s[i], c = trig.c[i];
    const double l = q[length_index(i)];
    const double first_moment = p.leg_mass * p.leg_cm_distance + p.foot_mass * l;
    m.diag[1 + i] = p.leg_inertia + p.leg_mass * p.leg_cm_distance * p.leg_cm_distance +
                    p.foot_mass * l * l;
    m.coupling.row(1 + i) << first_moment * c, first_moment * s;
    m.diag[3 + i] = p.foot_mass;
    m.coupling.row(3 + i) << p.foot_mass * s, -p.foot_mass * c;
  }
  // Schur complement of the diagonal block: S = m I - B^T D^-1 B
  Mat2 s = m.total_mass * Mat2::Identity();
  for (int k = 0; k < 5; ++k) {
    s -= m.coupling.row(k).transpose() * m.coupling.row(k) / m.diag[k];
  }
  m.schur_inverse = s.inverse();
  return m;
}

VecQ MassMatrix::solve(const VecQ& f) const {
  const Vec2 f_base = f.head<2>();
  const Eigen::Matrix<double, 5, 1> f_rest = f.tail<5>();
  const Eigen::Matrix<double, 5, 1> d_inv_f = f_rest.cwiseQuotient(diag);
  const Vec2 a_base = schur_inverse * (f_base - coupling.transpose() * d_inv_f);
  VecQ a;
  a.head<2>() = a_base;
  a.tail<5>() = (f_rest - coupling * a_base).cwiseQuotient(diag);
  return a;
}

MatQ MassMatrix::dense() const {
  MatQ m = MatQ::Zero();
  m(kX, kX) = m(kZ, kZ) = total_mass;
  for (int k = 0; k < 5; ++k) {
    m(kRest + k, kRest + k) = diag[k];
    m.block<1, 2>(kRest + k, 0) = coupling.row(k);
    m.block<2, 1>(0, kRest + k) = coupling.row(k).transpose();
  }
  return m;
}

VecQ bias_forces(const Model& model, const VecQ& q, const VecQ& qd) {
  return bias_forces(model, q, qd, Trig(q));
}

VecQ bias_forces(const Model& model, const VecQ& q, const VecQ& qd, const Trig& trig) {
  const ModelParams& p = model.params();
  const double g = p.gravity;
  const double sa = trig.s_pitch, ca = trig.c_pitch;
  const double wa = qd[kPitch];
  VecQ h = VecQ::Zero();
  // torso: centripetal term of its CM about the hip, and gravity on its lever arm
  const double torso_moment = p.torso_mass * p.torso_cm_distance;
  h[kX] += torso_moment * wa * wa * sa;
  h[kZ] += -torso_moment * wa * wa * ca + model.total_mass() * g;
  h[kPitch] = -torso_moment * g * sa;
  for (int i = 0; i < 2; ++i) {
    const double s = trig.s[i], c = trig.c[i];
    const double l = q[length_index(i)];
    const double w = qd[angle_index(i)];
    const double ld = qd[length_index(i)];
    const double first_moment = p.leg_mass * p.leg_cm_distance + p.foot_mass * l;
    h[kX] += -first_moment * w * w * s + 2.0 * p.foot_mass * ld * w * c;
    h[kZ] += first_moment * w * w * c + 2.0 * p.foot_mass * ld * w * s;
    h[angle_index(i)] = 2.0 * p.foot_mass * l * ld * w + first_moment * g * s;
    h[length_index(i)] = -p.foot_mass * l * w * w - p.foot_mass * g * c;
  }
  return h;
}

Vec2 foot_position(const VecQ& q, int leg) {
  return Vec2(q[kX], q[kZ]) + q[length_index(leg)] * leg_axis(q, leg);
}

FootJacobian foot_jacobian(const VecQ& q, int leg, const Trig& trig) {
  const double s = trig.s[leg], c = trig.c[leg];
  const double l = q[length_index(leg)];
  FootJacobian j = FootJacobian::Zero();
  j(0, kX) = 1.0;
  j(1, kZ) = 1.0;
  j(0, angle_index(leg)) = l * c;
  j(1, angle_index(leg)) = l * s;
  j(0, length_index(leg)) = s;
  j(1, length_index(leg)) = -c;
  return j;
}

FootJacobian foot_jacobian(const VecQ& q, int leg) { return foot_jacobian(q, leg, Trig(q)); }

Vec2 foot_velocity(const VecQ& q, const VecQ& qd, int leg) { return foot_jacobian(q, leg) * qd; }

Vec2 foot_bias_acceleration(const VecQ& q, const VecQ& qd, int leg, const Trig& trig) {
  const double s = trig.s[leg], c = trig.c[leg];
  const double l = q[length_index(leg)];
  const double w = qd[angle_index(leg)];
  const double ld = qd[length_index(leg)];
  return 2.0 * ld * w * Vec2(c, s) + l * w * w * Vec2(-s, c);
}

Vec2 foot_bias_acceleration(const VecQ& q, const VecQ& qd, int leg) {
  return foot_bias_acceleration(q, qd, leg, Trig(q));
}

Vec2 cm_position(const Model& model, const VecQ& q) {
  const ModelParams& p = model.params();
  Vec2 sum = model.total_mass() * Vec2(q[kX], q[kZ]);
  sum += p.torso_mass * p.torso_cm_distance * Vec2(-std::sin(q[kPitch]), std::cos(q[kPitch]));
  for (int i = 0; i < 2; ++i) {
    sum += (p.leg_mass * p.leg_cm_distance + p.foot_mass * q[length_index(i)]) * leg_axis(q, i);
  }
  return sum / model.total_mass();
}

Vec2 cm_velocity(const MassMatrix& m, const VecQ& qd) {
  // m v_cm is the generalised momentum's translational part: the first two rows of M qd
  const Vec2 momentum = m.total_mass * qd.head<2>() + m.coupling.transpose() * qd.tail<5>();
  return momentum / m.total_mass;
}

Vec2 cm_velocity(const Model& model, const VecQ& q, const VecQ& qd) {
  return cm_velocity(mass_matrix(model, q), qd);
}

double angular_momentum_about_cm(const Model& model, const VecQ& q, const VecQ& qd) {
  const ModelParams& p = model.params();
  const Vec2 c = cm_position(model, q);
  const Vec2 vc = cm_velocity(model, q, qd);
  const Vec2 hip(q[kX], q[kZ]);
  const Vec2 hip_v(qd[kX], qd[kZ]);
  auto cross = [](const Vec2& a, const Vec2& b) { return a.x() * b.y() - a.y() * b.x(); };
  auto point = [&](double mass, const Vec2& r, const Vec2& v) {
    return mass * cross(r - c, v - vc);
  };
  const double sa = std::sin(q[kPitch]), ca = std::cos(q[kPitch]);
  const double wa = qd[kPitch];
  double l_total = p.torso_inertia * wa;
  l_total += point(p.torso_mass, hip + p.torso_cm_distance * Vec2(-sa, ca),
                   hip_v + p.torso_cm_distance * wa * Vec2(-ca, -sa));
  for (int i = 0; i < 2; ++i) {
    const double s = std::sin(q[angle_index(i)]), co = std::cos(q[angle_index(i)]);
    const double w = qd[angle_index(i)];
    const double l = q[length_index(i)];
    const double ld = qd[length_index(i)];
    l_total += p.leg_inertia * w;
    l_total += point(p.leg_mass, hip + p.leg_cm_distance * Vec2(s, -co),
                     hip_v + p.leg_cm_distance * w * Vec2(co, s));
    l_total += point(p.foot_mass, hip + l * Vec2(s, -co),
                     hip_v + ld * Vec2(s, -co) + l * w * Vec2(co, s));
  }
  return l_total;
}

double kinetic_energy(const Model& model, const VecQ& q, const VecQ& qd) {
  return 0.5 * qd.dot(mass_matrix(model, q).dense() * qd);
}

double potential_energy(const Model& model, const VecQ& q) {
  return model.weight() * cm_position(model, q).y();
}

Accel solve_dynamics(const MassMatrix& m, const VecQ& q, const VecQ& qd, const VecQ& rhs,
                     const Trig& trig, int leg) {
  const VecQ a0 = m.solve(rhs);
  if (leg < 0) return {a0, Vec2::Zero()};
  // KKT by Schur complement: qdd = a0 + Y lambda, with J qdd + Jdot qd = 0
  const FootJacobian j = foot_jacobian(q, leg, trig);
  const Vec2 jdot_qd = foot_bias_acceleration(q, qd, leg, trig);
  Eigen::Matrix<double, kDof, 2> y;
  y.col(0) = m.solve(j.row(0).transpose());
  y.col(1) = m.solve(j.row(1).transpose());
  const Mat2 wmat = j * y;
  const Vec2 lambda = wmat.inverse() * (-jdot_qd - j * a0);
  return {a0 + y * lambda, lambda};
}

Accel flight_dynamics(const Model& model, const VecQ& q, const VecQ& qd, const VecQ& tau) {
  const Trig trig(q);
  return solve_dynamics(mass_matrix(model, q, trig), q, qd, tau - bias_forces(model, q, qd, trig),
                        trig, -1);
}

Accel stance_dynamics(const Model& model, const VecQ& q, const VecQ& qd, const VecQ& tau,
                      int leg) {
  const Trig trig(q);
  return solve_dynamics(mass_matrix(model, q, trig), q, qd, tau - bias_forces(model, q, qd, trig),
                        trig, leg);
}

Impact touchdown_impact(const Model& model, const VecQ& q, const VecQ& qd, int leg) {
  // Plastic impact: M (qd+ - qd-) = J^T Lambda. Sticking needs J qd+ = 0; the ground may only
  // push (Lambda_z >= 0). When sticking would pull, the no-slip limit of Coulomb friction leaves
  // a purely tangential impulse that stops the slide, after which the foot separates.
  const MassMatrix m = mass_matrix(model, q);
  const FootJacobian j = foot_jacobian(q, leg);
  Eigen::Matrix<double, kDof, 2> y;
  y.col(0) = m.solve(j.row(0).transpose());
  y.col(1) = m.solve(j.row(1).transpose());
  const Mat2 w = j * y;  // inverse of the foot's apparent mass
  const Vec2 v = j * qd;
  Impact out;
  out.impulse = -w.inverse() * v;
  // a sticking impulse that "pulls" by less than rounding (a grazing foot) is a stick
  constexpr double kPullTolerance = 1e-9;  // N s
  if (out.impulse.y() < -kPullTolerance) {
    out.sticks = false;
    out.impulse = Vec2(-v.x() / w(0, 0), 0.0);
  } else {
    out.impulse.y() = std::max(out.impulse.y(), 0.0);
  }
  out.qd_plus = qd + y * out.impulse;
  // energy lost = -(Lambda . v- + 1/2 Lambda^T W Lambda)
  out.energy_loss = -(out.impulse.dot(v) + 0.5 * out.impulse.dot(w * out.impulse));
  return out;
}

}  // namespace biped
