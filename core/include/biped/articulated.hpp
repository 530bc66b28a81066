#pragma once
// The articulated model in a run: the tree of biped/tree_models.hpp (thigh, shank, knee, point
// foot per leg), the virtual legs the controller commands, the knee actuation schemes, and the
// constrained dynamics and impacts of its contacts.
//
// The run's state holds the tree's coordinates q = [x, z, pitch, hip_0, hip_1, knee_0, knee_1]
// (hip angles relative to the torso, knee flexions positive bending the shank back). The
// controller is the telescoping model's, unchanged: it reads the *virtual legs* (hip-to-foot
// vectors) in the telescoping model's layout [x, z, pitch, angle_0, angle_1, length_0, length_1]
// (absolute angles from the downward vertical, lengths; rates through the legs' Jacobians), and
// its output (a hip torque on the virtual leg's angle, a force along it) becomes joint torques
// through the transpose of the virtual leg's Jacobian with respect to (hip, knee): the same
// virtual work, so the hip and knee torques do exactly the work the commanded efforts would.
//
// Constraints are rows of one KKT solve: the stance foot pinned (two rows), and each knee held
// at its limit near full extension (one row on its coordinate) while the limit pushes. The
// limit is unilateral: a knee reaching it is stopped by a plastic impulse and held; it is
// released when the torque holding it would have to pull. Every solve and every impulse uses
// the tree's mass matrix (CRBA) and bias forces (RNEA); nothing allocates.

#include <Eigen/Core>

#include "biped/dynamics.hpp"
#include "biped/params.hpp"
#include "biped/tree.hpp"
#include "biped/tree_models.hpp"

namespace biped {

/// The articulated model as a run uses it (immutable, shared by the runs of one model).
struct ArticulatedModel {
  explicit ArticulatedModel(const Model& model, const ArticulatedLeg& leg = {});
  ArticulatedLeg leg;
  ArticulatedSegments segments;
  Tree tree;
  /// Point indices in the tree.
  int hip = 0;
  int foot[2] = {0, 0};
  int knee[2] = {0, 0};
};

/// The tree's kinematics at a state, and the virtual legs in the controller's layout.
struct ArticulatedPose {
  TreeKinematics k;
  /// Per leg: the virtual leg (angle, length and their Jacobian over the tree's coordinates).
  VirtualLeg leg[2];
  /// [x, z, pitch, angle_0, angle_1, length_0, length_1] of the virtual legs, and their rates.
  VecQ q_virtual = VecQ::Zero();
  VecQ qd_virtual = VecQ::Zero();
};
ArticulatedPose articulated_pose(const ArticulatedModel& a, const VecQ& q, const VecQ& qd);

/// Which constraints hold: the stance foot (leg, or -1) and the knees held at their limit.
struct ArticulatedContacts {
  int stance_leg = -1;
  /// A released foot still on the ground (-1: none): only its height is held (one row, the
  /// ground's normal force; the toe slides freely as the leg is drawn away).
  int trailing_leg = -1;
  bool knee_held[2] = {false, false};
};

/// Accelerations, the ground force on the stance foot, N (W), and the torque each held knee's
/// limit exerts, N m (positive pushes towards flexion; zero for a free knee).
struct ArticulatedAccel {
  VecQ qdd = VecQ::Zero();
  /// On the stance foot, or the trailing foot's normal force (its x zero).
  Vec2 grf = Vec2::Zero();
  double knee_limit_torque[2] = {0.0, 0.0};
};

/// M qdd + h = tau + J_c^T lambda with J_c qdd + Jdot_c qd = 0 for the active constraints.
ArticulatedAccel articulated_dynamics(const ArticulatedModel& a, const TreeKinematics& k,
                                      const VecQ& tau, const ArticulatedContacts& contacts);

/// Joint torques (tree coordinates) for the controller's efforts under `config`'s knee
/// actuation. `stance_motor` is the series-elastic stance knee's motor position, rad.
VecQ articulated_joint_forces(const ArticulatedModel& a, const RunConfig& config,
                              const ArticulatedPose& pose, const Actuation& u, const VecQ& q,
                              const VecQ& qd, int stance_leg, double stance_motor);

/// The series-elastic motor position that makes the spring push the stance foot with R along
/// the virtual leg at this pose (the knee torque R dl/dknee), rad.
double series_elastic_stance_motor(const ArticulatedModel& a, const RunConfig& config,
                                   const ArticulatedPose& pose, const VecQ& q, int leg);

/// A plastic impact on the articulated model: the constraints `contacts` plus, optionally, a
/// landing foot (`landing_leg`) or a knee reaching its limit (`stopping_knee`) all get zero
/// velocity, with impulses that only push. A landing foot whose sticking impulse would pull
/// gets the no-slip limit of Coulomb friction instead (a tangential impulse that stops its
/// slide: a scuff), and a held knee whose impulse would pull is released; the solve is then
/// repeated.
struct ArticulatedImpact {
  VecQ qd_plus = VecQ::Zero();
  /// Impulse of the ground on the landing foot, N s.
  Vec2 impulse = Vec2::Zero();
  /// The landing foot sticks (false: a scuff).
  bool sticks = true;
  /// Knees held after the impact.
  bool knee_held[2] = {false, false};
  /// Kinetic energy lost, J (never negative).
  double energy_loss = 0.0;
};
ArticulatedImpact articulated_impact(const ArticulatedModel& a, const VecQ& q, const VecQ& qd,
                                     const ArticulatedContacts& contacts, int landing_leg,
                                     int stopping_knee, bool landing_normal_only = false);

/// Projects a state onto the active constraints: the stance foot back to `anchor` (by moving
/// the hip, on which the foot depends affinely), a trailing foot back to the ground's height,
/// held knees onto their limit, and the velocity
/// onto the constraints' tangent space in the kinetic-energy metric.
void articulated_project(const ArticulatedModel& a, const ArticulatedContacts& contacts,
                         const Vec2& anchor, VecQ& q, VecQ& qd);

/// Whole-body CM position and velocity, kinetic and potential energy of a tree state.
Vec2 articulated_cm(const ArticulatedModel& a, const VecQ& q);
Vec2 articulated_cm_velocity(const ArticulatedModel& a, const VecQ& q, const VecQ& qd);
double articulated_energy(const ArticulatedModel& a, const VecQ& q, const VecQ& qd);

/// The tree state with the virtual legs at the given absolute angles and lengths, m and rad,
/// the torso at `pitch`, the hip at (x, z), at rest.
VecQ articulated_state(const ArticulatedModel& a, double x, double z, double pitch,
                       const double angle[2], const double length[2]);

}  // namespace biped
