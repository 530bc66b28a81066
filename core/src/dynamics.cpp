#include "biped/dynamics.hpp"

#include <cmath>
#include <limits>

namespace biped {
namespace {

// Order of the 5 "rest" coordinates in MassMatrix::diag/coupling: q[2..6].
constexpr int kRest = 2;

Vec2 leg_axis(const VecQ& q, int leg) {
  // unit vector from hip to foot
  double s = 0.0, c = 0.0;
  sin_cos(q[angle_index(leg)], s, c);
  return {s, -c};
}

// fdlibm's kernels for |r| <= pi/4 (k_sin.c, k_cos.c), without the tail of the reduced argument
inline double kernel_sin(double x) {
  constexpr double S1 = -1.66666666666666324348e-01, S2 = 8.33333333332248946124e-03,
                   S3 = -1.98412698298579493134e-04, S4 = 2.75573137070700676789e-06,
                   S5 = -2.50507602534068634195e-08, S6 = 1.58969099521155010221e-10;
  const double z = x * x;
  const double v = z * x;
  const double r = S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)));
  return x + v * (S1 + z * r);
}

inline double kernel_cos(double x) {
  constexpr double C1 = 4.16666666666666019037e-02, C2 = -1.38888888888741095749e-03,
                   C3 = 2.48015872894767294178e-05, C4 = -2.75573143513906633035e-07,
                   C5 = 2.08757232129817482790e-09, C6 = -1.13596475577881948265e-11;
  const double z = x * x;
  const double w = z * z;
  const double r = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
  const double hz = 0.5 * z;
  const double one_minus = 1.0 - hz;
  return one_minus + (((1.0 - one_minus) - hz) + z * r);
}

// Inlined into Trig, whose three angles are then reduced and evaluated side by side.
[[gnu::always_inline]] inline void sin_cos_inline(double x, double& s, double& c) noexcept {
  if (!(std::fabs(x) < 1048576.0)) {  // also NaN
    s = std::sin(x);
    c = std::cos(x);
    return;
  }
  if (std::fabs(x) < 0.785) {
    // inside pi/4 the reduction below gives n = 0 and r = x exactly (signed zeros included):
    // the kernels at once, the same bits
    s = kernel_sin(x);
    c = kernel_cos(x);
    return;
  }
  // x = n pi/2 + r, |r| <= pi/4: Cody-Waite reduction (fdlibm's e_rem_pio2.c, medium case)
  // with pi/2 split in 33-bit pieces, so that n times a piece is exact for |n| < 2^20 and r
  // keeps its relative accuracy next to the zeros
  constexpr double kTwoOverPi = 6.36619772367581382433e-01;
  constexpr double kPio2_1 = 1.57079632673412561417e+00;   // first 33 bits of pi/2
  constexpr double kPio2_2 = 6.07710050630396597660e-11;   // next 33 bits
  constexpr double kPio2_2t = 2.02226624879595063154e-21;  // pi/2 - (kPio2_1 + kPio2_2)
  // round to nearest, ties to even, as nearbyint does in the default rounding mode, but
  // without its call (baseline x86-64 has no rounding instruction): adding 1.5 * 2^52 leaves
  // no fraction bits for |x * 2/pi| < 2^51
  constexpr double kRoundShift = 6755399441055744.0;  // 1.5 * 2^52
  const double n = (x * kTwoOverPi + kRoundShift) - kRoundShift;
  const double t = x - n * kPio2_1;
  const double w = n * kPio2_2;
  const double hi = t - w;
  const double r = hi - (n * kPio2_2t - ((t - hi) - w));
  const double sr = kernel_sin(r), cr = kernel_cos(r);
  switch (static_cast<long>(n) & 3) {
    case 0: s = sr; c = cr; break;
    case 1: s = cr; c = -sr; break;
    case 2: s = -sr; c = -cr; break;
    default: s = -cr; c = sr; break;
  }
}

}  // namespace

void sin_cos(double x, double& s, double& c) noexcept { sin_cos_inline(x, s, c); }

VecQ Actuation::generalized() const {
  VecQ f = VecQ::Zero();
  for (int i = 0; i < 2; ++i) {
    f[kPitch] -= hip_torque[i];
    f[angle_index(i)] += hip_torque[i];
    f[length_index(i)] += leg_force[i];
  }
  return f;
}

Trig::Trig(const VecQ& q) {
  sin_cos_inline(q[kPitch], s_pitch, c_pitch);
  sin_cos_inline(q[kAngle0], s[0], c[0]);
  sin_cos_inline(q[kAngle1], s[1], c[1]);
}

MassMatrix mass_matrix(const Model& model, const VecQ& q) { return mass_matrix(model, q, Trig(q)); }

namespace {

// The coupling block B of the mass matrix (its rows: pitch, angle_0, angle_1, length_0,
// length_1; its columns: hip x, z); shared by mass_matrix and cm_velocity so both carry the
// same bits.
void fill_coupling(const ModelParams& p, const VecQ& q, const Trig& trig, Eigen::Matrix<double, 5, 2>& b) {
  const double sa = trig.s_pitch, ca = trig.c_pitch;
  b.row(0) << -p.torso_mass * p.torso_cm_distance * ca, -p.torso_mass * p.torso_cm_distance * sa;
  for (int i = 0; i < 2; ++i) {
    const double s = trig.s[i], c = trig.c[i];
    const double first_moment = p.leg_mass * p.leg_cm_distance + p.foot_mass * q[length_index(i)];
    b.row(1 + i) << first_moment * c, first_moment * s;
    b.row(3 + i) << p.foot_mass * s, -p.foot_mass * c;
  }
}

Vec2 cm_velocity_from(double total_mass, const Eigen::Matrix<double, 5, 2>& coupling, const VecQ& qd) {
  // m v_cm is the generalised momentum's translational part: the first two rows of M qd
  const Vec2 momentum = total_mass * qd.head<2>() + coupling.transpose() * qd.tail<5>();
  return momentum / total_mass;
}

}  // namespace

MassMatrix mass_matrix(const Model& model, const VecQ& q, const Trig& trig) {
  const ModelParams& p = model.params();
  MassMatrix m;
  m.total_mass = model.total_mass();
  fill_coupling(p, q, trig, m.coupling);
  // Everything below is computed in locals and stored once at the end: storing one reciprocal
  // and reading it back as part of a pair (the vectorised Schur sums) stalls store forwarding.
  double diag[5], diag_inv[5];
  diag[0] = p.torso_inertia + p.torso_mass * p.torso_cm_distance * p.torso_cm_distance;
  for (int i = 0; i < 2; ++i) {
    const double l = q[length_index(i)];
    diag[1 + i] = p.leg_inertia + p.leg_mass * p.leg_cm_distance * p.leg_cm_distance + p.foot_mass * l * l;
    diag[3 + i] = p.foot_mass;
  }
  diag_inv[0] = model.pitch_inertia_inverse();
  diag_inv[1] = 1.0 / diag[1];
  diag_inv[2] = 1.0 / diag[2];
  diag_inv[3] = diag_inv[4] = model.foot_mass_inverse();
  // Schur complement of the diagonal block: S = m I - B^T D^-1 B, a symmetric 2x2
  double s00 = m.total_mass, s01 = 0.0, s11 = m.total_mass;
  for (int k = 0; k < 5; ++k) {
    const double d_inv = diag_inv[k];
    const double b0 = m.coupling(k, 0), b1 = m.coupling(k, 1);
    s00 -= b0 * b0 * d_inv;
    s01 -= b0 * b1 * d_inv;
    s11 -= b1 * b1 * d_inv;
  }
  const double det_inv = 1.0 / (s00 * s11 - s01 * s01);
  for (int k = 0; k < 5; ++k) {
    m.diag[k] = diag[k];
    m.diag_inv[k] = diag_inv[k];
  }
  m.schur_inverse << s11 * det_inv, -s01 * det_inv, -s01 * det_inv, s00 * det_inv;
  return m;
}

namespace {

// Block elimination of the arrow-shaped system for one right-hand side column.
template <class In, class Out>
void solve_column(const MassMatrix& m, const In& f, Out&& a) {
  double r0 = f[kX], r1 = f[kZ];
  for (int k = 0; k < 5; ++k) {
    const double d_inv_f = f[kRest + k] * m.diag_inv[k];
    r0 -= m.coupling(k, 0) * d_inv_f;
    r1 -= m.coupling(k, 1) * d_inv_f;
  }
  const double a0 = m.schur_inverse(0, 0) * r0 + m.schur_inverse(0, 1) * r1;
  const double a1 = m.schur_inverse(1, 0) * r0 + m.schur_inverse(1, 1) * r1;
  a[kX] = a0;
  a[kZ] = a1;
  for (int k = 0; k < 5; ++k) {
    a[kRest + k] = (f[kRest + k] - m.coupling(k, 0) * a0 - m.coupling(k, 1) * a1) * m.diag_inv[k];
  }
}

}  // namespace

VecQ MassMatrix::solve(const VecQ& f) const {
  VecQ a;
  solve_column(*this, f, a);
  return a;
}

Eigen::Matrix<double, kDof, 2> MassMatrix::solve(const Eigen::Matrix<double, kDof, 2>& f) const {
  Eigen::Matrix<double, kDof, 2> a;
  solve_column(*this, f.col(0), a.col(0));
  solve_column(*this, f.col(1), a.col(1));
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

Vec2 foot_position(const VecQ& q, int leg, const Trig& trig) {
  return Vec2(q[kX], q[kZ]) + q[length_index(leg)] * Vec2(trig.s[leg], -trig.c[leg]);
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
  double sa = 0.0, ca = 0.0;
  sin_cos(q[kPitch], sa, ca);
  sum += p.torso_mass * p.torso_cm_distance * Vec2(-sa, ca);
  for (int i = 0; i < 2; ++i) {
    sum += (p.leg_mass * p.leg_cm_distance + p.foot_mass * q[length_index(i)]) * leg_axis(q, i);
  }
  return sum / model.total_mass();
}

Vec2 cm_velocity(const MassMatrix& m, const VecQ& qd) {
  return cm_velocity_from(m.total_mass, m.coupling, qd);
}

Vec2 cm_velocity(const Model& model, const VecQ& q, const VecQ& qd, const Trig& trig) {
  Eigen::Matrix<double, 5, 2> coupling;
  fill_coupling(model.params(), q, trig, coupling);
  return cm_velocity_from(model.total_mass(), coupling, qd);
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
  const Eigen::Matrix<double, kDof, 2> y = m.solve(Eigen::Matrix<double, kDof, 2>(j.transpose()));
  const Mat2 wmat = j * y;
  const Vec2 lambda = wmat.inverse() * (-jdot_qd - j * a0);
  return {a0 + y * lambda, lambda};
}

Accel solve_sliding_dynamics(const MassMatrix& m, const VecQ& q, const VecQ& qd, const VecQ& rhs,
                             const Trig& trig, int leg, const Vec2& n, const Vec2& t, double mu_s) {
  const VecQ a0 = m.solve(rhs);
  const FootJacobian j = foot_jacobian(q, leg, trig);
  const Eigen::Matrix<double, 1, kDof> jn = n.transpose() * j;
  const Vec2 d = n - mu_s * t;  // direction of the ground's force per unit normal force
  const VecQ y = m.solve(VecQ(j.transpose() * d));
  const double lambda = -(n.dot(foot_bias_acceleration(q, qd, leg, trig)) + jn * a0) / (jn * y);
  return {a0 + y * lambda, d * lambda};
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
  const Eigen::Matrix<double, kDof, 2> y = m.solve(Eigen::Matrix<double, kDof, 2>(j.transpose()));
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

Impact touchdown_impact(const Model& model, const VecQ& q, const VecQ& qd, int leg, const Vec2& n,
                        double mu) {
  if (std::isinf(mu) && n.x() == 0.0 && n.y() == 1.0) return touchdown_impact(model, q, qd, leg);
  const MassMatrix m = mass_matrix(model, q);
  const FootJacobian j = foot_jacobian(q, leg);
  const Eigen::Matrix<double, kDof, 2> y = m.solve(Eigen::Matrix<double, kDof, 2>(j.transpose()));
  const Mat2 w = j * y;
  const Vec2 v = j * qd;
  const Vec2 t(n.y(), -n.x());
  Mat2 frame;  // columns: tangent, normal
  frame.col(0) = t;
  frame.col(1) = n;
  const Mat2 wc = frame.transpose() * w * frame;  // inverse apparent mass in (t, n)
  const Vec2 u0 = frame.transpose() * v;          // the foot's (slide, approach) velocity
  Impact out;
  auto finish = [&](const Vec2& p_contact) {
    out.impulse = frame * p_contact;
    out.qd_plus = qd + y * out.impulse;
    out.energy_loss = -(out.impulse.dot(v) + 0.5 * out.impulse.dot(w * out.impulse));
    return out;
  };
  // the sticking impulse, and whether the cone holds it
  constexpr double kPullTolerance = 1e-9;  // N s
  Vec2 stick = -wc.inverse() * u0;
  const bool stick_inside = stick.y() >= -kPullTolerance &&
                            std::abs(stick.x()) <= mu * std::max(stick.y(), 0.0) + kPullTolerance;
  if (stick_inside) {
    stick.y() = std::max(stick.y(), 0.0);
    return finish(stick);
  }
  // the direction a slide from rest takes: the one whose friction keeps it going
  const int rest_slide = wc(0, 1) >= 0.0 ? 1 : -1;
  int s = u0.x() > 0.0 ? 1 : (u0.x() < 0.0 ? -1 : rest_slide);
  Vec2 p = Vec2::Zero();
  Vec2 u = u0;
  for (int phase = 0; phase < 3; ++phase) {
    // while sliding along s t: dP = (-mu s, 1) dP_n
    const double a_n = wc(1, 1) - mu * s * wc(1, 0);
    const double a_t = wc(0, 1) - mu * s * wc(0, 0);
    if (!(a_n > 0.0)) {
      // sliding cannot end the approach: the contact jams and sticks
      out.jammed = true;
      out.slide = 0;
      return finish(p - wc.inverse() * u);
    }
    const double to_separation = -u.y() / a_n;
    const double to_rest = (s * a_t < 0.0) ? -u.x() / a_t : std::numeric_limits<double>::infinity();
    if (to_separation <= to_rest) {
      p += Vec2(-mu * s, 1.0) * to_separation;
      out.slide = s;
      return finish(p);
    }
    // the slide stops before the approach ends: stick if the cone holds the rest, else reverse
    p += Vec2(-mu * s, 1.0) * to_rest;
    u = u0 + wc * p;
    u.x() = 0.0;
    const Vec2 rest = -wc.inverse() * u;
    if (std::abs(rest.x()) <= mu * rest.y()) {
      out.slide = 0;
      return finish(p + rest);
    }
    s = rest_slide;
  }
  out.slide = s;
  return finish(p);
}

}  // namespace biped
