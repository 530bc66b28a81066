#pragma once
// Exact rigid-body dynamics of the planar Biped Running Model.
//
// Generalised coordinates (world frame W: x forward, z up; angles counter-clockwise positive):
//   q = [x, z, pitch, angle_b, angle_c, length_b, length_c]
//   x, z      hip position in W, m
//   pitch     torso angle from the upward vertical, rad (positive leans back)
//   angle_i   absolute angle of leg i from the downward vertical, rad (positive: foot ahead)
//   length_i  hip-to-foot length of leg i, m
//
// Because every body angle is absolute, each body's kinetic energy couples only to the hip
// translation: the mass matrix is an "arrow" — a 2x2 translational block m*I, a diagonal 5x5 block,
// and a 5x2 coupling. It is solved in closed form by a 2x2 Schur complement, so one forward
// dynamics evaluation costs about a hundred flops and allocates nothing.
//
// Stance pins one foot: the 2-row holonomic constraint p_WFoot = anchor is solved together with
// the dynamics (KKT by Schur complement); the multiplier is the ground reaction force on the foot.

#include <Eigen/Core>
#include <Eigen/LU>

#include "biped/model.hpp"

namespace biped {

inline constexpr int kDof = 7;
using VecQ = Eigen::Matrix<double, kDof, 1>;
using MatQ = Eigen::Matrix<double, kDof, kDof>;
using Vec2 = Eigen::Vector2d;
using Mat2 = Eigen::Matrix2d;
using FootJacobian = Eigen::Matrix<double, 2, kDof>;

/// Indices into q. Legs are numbered 0 (leg "b") and 1 (leg "c").
enum Coord : int { kX = 0, kZ = 1, kPitch = 2, kAngle0 = 3, kAngle1 = 4, kLength0 = 5, kLength1 = 6 };
constexpr int angle_index(int leg) { return kAngle0 + leg; }
constexpr int length_index(int leg) { return kLength0 + leg; }

/// Actuator efforts, the controller's output.
struct Actuation {
  /// Hip torque on leg i from the torso, N m, counter-clockwise positive (the torso feels -tau).
  double hip_torque[2] = {0.0, 0.0};
  /// Prismatic force of leg i, N; positive pushes the foot away from the hip.
  double leg_force[2] = {0.0, 0.0};
  /// Length leg i's force servoes it to, m (NaN for the stance leg, which pushes with R).
  double length_target[2] = {0.0, 0.0};

  /// Generalised forces these efforts produce.
  VecQ generalized() const;
};

/// The arrow-shaped mass matrix, factored for repeated solves.
struct MassMatrix {
  double total_mass = 0.0;
  /// Diagonal of the 5x5 block (pitch, angle_0, angle_1, length_0, length_1).
  Eigen::Matrix<double, 5, 1> diag;
  /// Its reciprocals: a solve multiplies instead of dividing.
  Eigen::Matrix<double, 5, 1> diag_inv;
  /// Coupling of those 5 coordinates with the hip translation (x, z).
  Eigen::Matrix<double, 5, 2> coupling;
  /// Inverse of the Schur complement m I - B^T D^-1 B.
  Mat2 schur_inverse;

  /// Solves M a = f.
  VecQ solve(const VecQ& f) const;
  /// Solves M A = F for two right-hand sides at once.
  Eigen::Matrix<double, kDof, 2> solve(const Eigen::Matrix<double, kDof, 2>& f) const;
  /// The full 7x7 matrix (for tests and diagnostics).
  MatQ dense() const;
};

/// sin(x) and cos(x) together, within 1 ulp of the correctly rounded values for |x| < 2^20,
/// branch-light and inlinable so that the three body angles of an evaluation are computed
/// side by side (the C library's sincos was a quarter of a step's time). Larger |x| fall back
/// to std::sin and std::cos.
void sin_cos(double x, double& s, double& c) noexcept;

/// Sines and cosines of the three body angles, computed once per evaluation.
struct Trig {
  Trig() = default;
  explicit Trig(const VecQ& q);
  double s_pitch, c_pitch;
  double s[2], c[2];
};

MassMatrix mass_matrix(const Model& model, const VecQ& q);
MassMatrix mass_matrix(const Model& model, const VecQ& q, const Trig& trig);
FootJacobian foot_jacobian(const VecQ& q, int leg, const Trig& trig);
Vec2 foot_bias_acceleration(const VecQ& q, const VecQ& qd, int leg, const Trig& trig);
/// Coriolis, centrifugal and gravity terms h(q, qd) of M qdd + h = tau + J^T lambda.
VecQ bias_forces(const Model& model, const VecQ& q, const VecQ& qd);
VecQ bias_forces(const Model& model, const VecQ& q, const VecQ& qd, const Trig& trig);

/// Position of foot i in W.
Vec2 foot_position(const VecQ& q, int leg);
Vec2 foot_position(const VecQ& q, int leg, const Trig& trig);
/// Velocity of foot i in W.
Vec2 foot_velocity(const VecQ& q, const VecQ& qd, int leg);
/// d p_WFoot / dq.
FootJacobian foot_jacobian(const VecQ& q, int leg);
/// Jdot * qd for foot i.
Vec2 foot_bias_acceleration(const VecQ& q, const VecQ& qd, int leg);

/// Whole-body centre of mass in W, m.
Vec2 cm_position(const Model& model, const VecQ& q);
/// Whole-body centre-of-mass velocity in W, m/s.
Vec2 cm_velocity(const Model& model, const VecQ& q, const VecQ& qd);
/// The same from the body angles' sines and cosines (no mass matrix), bit for bit.
Vec2 cm_velocity(const Model& model, const VecQ& q, const VecQ& qd, const Trig& trig);
/// Angular momentum about the whole-body CM, kg m^2/s, counter-clockwise positive.
double angular_momentum_about_cm(const Model& model, const VecQ& q, const VecQ& qd);
double kinetic_energy(const Model& model, const VecQ& q, const VecQ& qd);
/// Gravitational potential energy relative to z = 0, J.
double potential_energy(const Model& model, const VecQ& q);

/// Accelerations and, in stance, the ground force on the pinned foot.
struct Accel {
  VecQ qdd;
  /// Ground reaction force on the stance foot in W, N (zero in flight).
  Vec2 grf = Vec2::Zero();
};

/// Whole-body CM velocity from an already computed mass matrix (its first two rows are the
/// linear momentum), m/s.
Vec2 cm_velocity(const MassMatrix& m, const VecQ& qd);

/// Accelerations given M, h and tau, in flight (`leg` < 0) or with foot `leg` pinned.
Accel solve_dynamics(const MassMatrix& m, const VecQ& q, const VecQ& qd, const VecQ& rhs,
                     const Trig& trig, int leg);

/// Accelerations with foot `leg` sliding on a ground line of unit normal `n` and tangent `t`:
/// only its normal acceleration is held at zero, and the ground's force is lambda_n (n - mu_s t),
/// Coulomb's friction opposing a slide along s t (`mu_s` = mu s, s = +-1).
Accel solve_sliding_dynamics(const MassMatrix& m, const VecQ& q, const VecQ& qd, const VecQ& rhs,
                             const Trig& trig, int leg, const Vec2& n, const Vec2& t, double mu_s);

/// Flight: all 7 DOF free.
Accel flight_dynamics(const Model& model, const VecQ& q, const VecQ& qd, const VecQ& tau);
/// Stance on foot `leg`: the foot's acceleration is held at zero.
Accel stance_dynamics(const Model& model, const VecQ& q, const VecQ& qd, const VecQ& tau, int leg);

/// Result of a plastic touchdown impact.
struct Impact {
  /// Velocities just after the impact.
  VecQ qd_plus;
  /// Impulse the ground gives the foot, N s.
  Vec2 impulse = Vec2::Zero();
  /// True when the foot sticks (stance begins); false when a sticking impact would need the
  /// ground to pull, in which case only the foot's slide is stopped and it leaves the ground.
  bool sticks = true;
  /// Kinetic energy lost, J (never negative).
  double energy_loss = 0.0;
  /// With finite friction: 0 when the foot sticks; +1 or -1 when the impact ends with the foot
  /// sliding forward or backward along the ground's tangent (stance begins sliding).
  int slide = 0;
  /// The impact "jammed": sliding could not stop the foot's approach (a Painleve-type case),
  /// so it ended with the sticking impulse.
  bool jammed = false;
};

/// Unilateral plastic impact of foot `leg` with rigid, no-slip ground.
Impact touchdown_impact(const Model& model, const VecQ& q, const VecQ& qd, int leg);

/// The same impact on a ground line of unit normal `n` with Coulomb friction `mu` (may be
/// +infinity: then exactly the no-slip impact above when n = (0, 1)). Routh's incremental
/// method for one point contact: the foot's velocity moves linearly with the impulse, sliding
/// impulse on the friction cone's edge until the normal approach ends (plastic: no restitution)
/// or the slide stops; a stopped slide sticks if the sticking impulse lies inside the cone and
/// reverses otherwise (docs/model.md). Every increment does non-positive work.
Impact touchdown_impact(const Model& model, const VecQ& q, const VecQ& qd, int leg, const Vec2& n,
                        double mu);

}  // namespace biped
