#pragma once
// Planar kinematic trees from data, and their rigid-body dynamics.
//
// A `Tree` is a list of rigid bodies moving in the x-z plane (world frame W: x forward, z up,
// angles counter-clockwise positive), each attached to its parent (or to the world) by one
// joint with one coordinate: revolute about the plane's normal, or prismatic along a fixed unit
// direction in the parent's frame. A floating base is three bodies: an x-slide, a z-slide (both
// massless) and a pitch hinge. Bodies are listed parents first, so one pass in list order is a
// pass from the root outwards; coordinate k is body k's joint.
//
// The algorithms work on world-aligned vectors referred to each body's own origin (the joint's
// point), so nothing is ever referred to the world origin: a run 200 m down the track loses no
// digits. Everything a dynamics evaluation needs lives in fixed-size storage (at most
// `kMaxTreeDof` coordinates): an evaluation allocates nothing.
//
//   forward_kinematics   body angles, origins, velocities and velocity-product accelerations
//   mass_matrix          composite-rigid-body algorithm (CRBA)
//   bias_forces          recursive Newton-Euler (RNEA) with qdd = 0: gravity, Coriolis and
//                        centrifugal terms h(q, qd) of M qdd + h = tau + J^T lambda
//   solve_free/_pinned   M qdd = rhs, free or with one point pinned, by a factorisation of M
//                        that follows the tree (LTDL: no fill-in)
//   constrained_dynamics M and h in one pass in, the factorisation and the KKT solve with any
//                        few constraint rows (points held along x and z, coordinates held)
//   evaluate_dynamics    all of the above in one call: forward_kinematics, constrained_dynamics
//
// The model is immutable once built; `TreeKinematics` is the per-evaluation scratch state.

#include <Eigen/Core>
#include <array>
#include <string>
#include <string_view>
#include <vector>

#include "biped/model.hpp"

namespace biped {

/// Largest number of coordinates (and bodies) a tree may have.
inline constexpr int kMaxTreeDof = 16;

using TreeVec = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxTreeDof, 1>;
using TreeMat =
    Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxTreeDof, kMaxTreeDof>;
using TreeRow = Eigen::Matrix<double, 1, Eigen::Dynamic, Eigen::RowMajor, 1, kMaxTreeDof>;
/// d p_W / dq of a point: 2 rows (x, z), one column per coordinate.
using PointJacobian = Eigen::Matrix<double, 2, Eigen::Dynamic, Eigen::ColMajor, 2, kMaxTreeDof>;

enum class JointType { kRevolute, kPrismatic };

/// One joint: how a body moves relative to its parent.
struct TreeJoint {
  JointType type = JointType::kRevolute;
  /// Revolute: +1 turns the body counter-clockwise for a growing coordinate, -1 clockwise.
  double sign = 1.0;
  /// Prismatic: unit direction of travel in the parent's frame (the body does not turn).
  Eigen::Vector2d axis = Eigen::Vector2d(1.0, 0.0);

  static TreeJoint revolute(double sign = 1.0) { return {JointType::kRevolute, sign, {1.0, 0.0}}; }
  static TreeJoint prismatic(const Eigen::Vector2d& axis) { return {JointType::kPrismatic, 1.0, axis}; }
};

/// One rigid body and the joint that carries it. At zero coordinate the body's frame is its
/// parent's frame moved to `joint_position`; the joint then turns it about that point
/// (revolute) or slides it along `axis` (prismatic).
struct TreeBody {
  /// Name of the body (its joint, in MJCF, carries the same name).
  std::string name;
  /// Index of the parent body, -1 for the world; always less than the body's own index.
  int parent = -1;
  TreeJoint joint;
  /// Where the joint sits in the parent's frame (in W for a root body), m.
  Eigen::Vector2d joint_position = Eigen::Vector2d::Zero();
  /// Mass, kg (zero for the massless slides of a floating base).
  double mass = 0.0;
  /// Centre of mass in the body's frame, m.
  Eigen::Vector2d com = Eigen::Vector2d::Zero();
  /// Rotational inertia about the centre of mass, about the plane's normal, kg m^2.
  double inertia = 0.0;
};

/// A named point fixed on a body (a foot, a knee, the hip).
struct TreePoint {
  std::string name;
  int body = 0;
  /// Position in the body's frame, m.
  Eigen::Vector2d position = Eigen::Vector2d::Zero();
};

/// What the algorithms read of one body, derived once when the tree is built, so that an
/// evaluation neither branches on the joint type nor recomputes the body's constants.
struct TreeBodyConstants {
  /// The joint's sign for a revolute joint, 0 for a prismatic one.
  double revolute_sign = 0.0;
  /// The prismatic joint's unit axis in the parent's frame, zero for a revolute one.
  double axis_x = 0.0, axis_z = 0.0;
  /// `joint_position`, m.
  double joint_x = 0.0, joint_z = 0.0;
  /// Mass, kg; centre of mass in the body's frame, m; mass times it, kg m.
  double mass = 0.0;
  double com_x = 0.0, com_z = 0.0;
  double mass_com_x = 0.0, mass_com_z = 0.0;
  /// Rotational inertia about the body's origin (the joint's point), kg m^2.
  double inertia_about_origin = 0.0;
};

/// A validated planar tree; immutable, shared by any number of evaluations.
class Tree {
 public:
  /// Validates the bodies (parents listed first, finite non-negative masses and inertias, unit
  /// prismatic axes, revolute signs of +-1, at most kMaxTreeDof bodies, a positive total mass)
  /// and the points (on existing bodies, names unique); throws `InvalidParameter` naming the body
  /// or point. `gravity`, m/s^2, acts along -z.
  Tree(std::vector<TreeBody> bodies, std::vector<TreePoint> points, double gravity);

  int dof() const noexcept { return static_cast<int>(bodies_.size()); }
  const std::vector<TreeBody>& bodies() const noexcept { return bodies_; }
  const std::vector<TreePoint>& points() const noexcept { return points_; }
  const TreeBody& body(int i) const { return bodies_[static_cast<std::size_t>(i)]; }
  const TreePoint& point(int i) const { return points_[static_cast<std::size_t>(i)]; }
  /// Body i's parent, -1 for the world (the same as body(i).parent, kept compact for the
  /// algorithms' walks towards the root).
  int parent(int i) const noexcept { return parents_[static_cast<std::size_t>(i)]; }
  double gravity() const noexcept { return gravity_; }
  /// Sum of the body masses, kg.
  double total_mass() const noexcept { return total_mass_; }
  /// Index of the body (and coordinate) of that name, -1 when there is none.
  int body_index(std::string_view name) const noexcept;
  /// Index of the point of that name; throws `InvalidParameter` when there is none.
  int point_index(std::string_view name) const;
  /// True when body `ancestor` is `body` or lies on its path to the root.
  bool supports(int ancestor, int body) const noexcept;
  /// Body i's derived constants.
  const TreeBodyConstants& constants(int i) const noexcept { return constants_[static_cast<std::size_t>(i)]; }
  /// True for the shape of both biped models: seven bodies, a chain of three (the floating
  /// base: x, z, pitch) carrying two chains of two (the legs) on its last. The algorithms walk
  /// this shape by code unrolled for it, any other from the parents' list.
  bool biped_shape() const noexcept { return biped_shape_; }

 private:
  std::vector<TreeBody> bodies_;
  std::vector<TreePoint> points_;
  std::array<int, kMaxTreeDof> parents_{};
  std::array<TreeBodyConstants, kMaxTreeDof> constants_{};
  double gravity_;
  double total_mass_ = 0.0;
  bool biped_shape_ = false;
};

/// Positions, velocities and velocity-product accelerations of every body, in W. Only the first
/// `n` entries of each array are set; the rest is left uninitialised, which spares every
/// evaluation the filling of all 16.
struct TreeKinematics {
  int n = 0;
  /// Absolute angle of each body's frame, rad, and its cosine and sine.
  std::array<double, kMaxTreeDof> angle, cos_angle, sin_angle;
  /// Angular velocity, rad/s, and angular acceleration at qdd = 0, rad/s^2.
  std::array<double, kMaxTreeDof> omega, alpha_bias;
  /// Body frame origin in W, m; its velocity, m/s; its acceleration at qdd = 0, m/s^2.
  std::array<Eigen::Vector2d, kMaxTreeDof> origin, velocity, accel_bias;
  /// Centre of mass in W, m.
  std::array<Eigen::Vector2d, kMaxTreeDof> com;
  /// Prismatic joints: the direction of travel in W (zero for revolute joints).
  std::array<Eigen::Vector2d, kMaxTreeDof> axis;
};

/// One pass from the root: `q` and `qd` have `tree.dof()` entries.
TreeKinematics forward_kinematics(const Tree& tree, const TreeVec& q, const TreeVec& qd);

/// Joint-space mass matrix M(q), kg and kg m^2 (CRBA); symmetric positive definite when every
/// coordinate moves some mass.
TreeMat mass_matrix(const Tree& tree, const TreeKinematics& k);
/// h(q, qd): gravity, Coriolis and centrifugal generalised forces (RNEA with qdd = 0).
TreeVec bias_forces(const Tree& tree, const TreeKinematics& k);

/// Position of point `point` in W, m.
Eigen::Vector2d point_position(const Tree& tree, const TreeKinematics& k, int point);
/// Its velocity in W, m/s.
Eigen::Vector2d point_velocity(const Tree& tree, const TreeKinematics& k, int point);
/// d p_W / dq.
PointJacobian point_jacobian(const Tree& tree, const TreeKinematics& k, int point);
/// Jdot qd: the point's acceleration when qdd = 0 (no gravity), m/s^2.
Eigen::Vector2d point_bias_acceleration(const Tree& tree, const TreeKinematics& k, int point);

/// Whole-tree centre of mass in W, m, and its velocity, m/s.
Eigen::Vector2d cm_position(const Tree& tree, const TreeKinematics& k);
Eigen::Vector2d cm_velocity(const Tree& tree, const TreeKinematics& k);
/// Kinetic energy from the bodies' velocities (not from M), J.
double kinetic_energy(const Tree& tree, const TreeKinematics& k);
/// Gravitational potential energy relative to z = 0, J.
double potential_energy(const Tree& tree, const TreeKinematics& k);
/// Angular momentum about the whole-tree CM, kg m^2/s, counter-clockwise positive.
double angular_momentum_about_cm(const Tree& tree, const TreeKinematics& k);

/// qdd of M qdd = rhs, for a matrix with the tree's sparsity (M_ij = 0 unless one of i, j
/// supports the other: any joint-space mass matrix of this tree). The factorisation follows the
/// tree (no fill-in); a matrix that is not positive definite gives NaN.
TreeVec solve_free(const Tree& tree, const TreeMat& m, const TreeVec& rhs);

/// Accelerations with one point pinned, and the force that pins it.
struct PinnedAccel {
  TreeVec qdd;
  /// Force on the point in W, N.
  Eigen::Vector2d force = Eigen::Vector2d::Zero();
};

/// KKT solve of M qdd = rhs + J^T f with J qdd + jdot_qd = 0 (by the Schur complement
/// J M^-1 J^T). Takes M, J and Jdot qd from any source, so that the same solve can be fed a
/// second engine's matrices (with the tree's sparsity, as for `solve_free`).
PinnedAccel solve_pinned(const Tree& tree, const TreeMat& m, const TreeVec& rhs, const PointJacobian& j,
                         const Eigen::Vector2d& jdot_qd);

/// Largest number of constraint rows a constrained evaluation takes.
inline constexpr int kMaxTreeConstraintRows = 4;

/// One row of a constraint on the accelerations, J_r qdd + Jdot_r qd = 0: the world x (`axis`
/// 0) or z (`axis` 1) acceleration of point `point`, or (`point` = -1) the acceleration of
/// coordinate `coordinate`.
struct TreeConstraintRow {
  int point = -1;
  int axis = 0;
  int coordinate = 0;
};

/// The rows held in one evaluation, in order (at most kMaxTreeConstraintRows).
struct TreeConstraints {
  int count = 0;
  std::array<TreeConstraintRow, kMaxTreeConstraintRows> rows{};
  /// Adds the rows of point `point` from axis `first` (0: x, 1: z), `axes` of them (1 or 2).
  void add_point(int point, int first = 0, int axes = 2) noexcept;
  /// Adds a row holding coordinate `coordinate`.
  void add_coordinate(int coordinate) noexcept;
};

/// Accelerations with constraint rows held, and the force of each row.
struct ConstrainedAccel {
  TreeVec qdd;
  /// Per row: the force on the point along its axis in W, N, or the generalised force on the
  /// coordinate (N for a slide, N m for a hinge); positive along the row's growing direction.
  std::array<double, kMaxTreeConstraintRows> force{};
};

/// The pass in and the solve of an evaluation whose kinematics `k` are known (the caller has
/// read points from them, e.g. to choose its torques): M and h from one pass in, M's
/// factorisation along the tree, and the KKT solve of M qdd = tau - h + J^T f with
/// J qdd + Jdot qd = 0 for `constraints`' rows (by the Schur complement J M^-1 J^T, all
/// right-hand sides in one sweep over the factors). Rows must be independent. Allocates nothing.
ConstrainedAccel constrained_dynamics(const Tree& tree, const TreeKinematics& k, const TreeVec& tau,
                                      const TreeConstraints& constraints);

/// The plastic impulse that brings `constraints`' rows to rest from `velocity` (the state of
/// `k`; its velocities are not read): M dv = J^T p with J (velocity + dv) = 0. `qdd` holds the
/// velocity change dv, `force` each row's impulse (N s, or N m s on a hinge's coordinate). With
/// no impulse needed it is the projection of `velocity` onto the rows' tangent space in the
/// kinetic-energy metric.
ConstrainedAccel constrained_impulse(const Tree& tree, const TreeKinematics& k, const TreeVec& velocity,
                                     const TreeConstraints& constraints);

/// One dynamics evaluation in a single call: kinematics, M, h and the solve of M qdd = tau - h,
/// free (`pinned_point` = -1, the force is zero) or with point `pinned_point` pinned
/// (J qdd + Jdot qd = 0). Equals, to rounding, `solve_free` / `solve_pinned` fed by
/// `forward_kinematics`, `mass_matrix`, `bias_forces`, `point_jacobian` and
/// `point_bias_acceleration`, at less cost (bench_core's `BM_Tree*EvaluateDynamics*` against
/// `BM_Tree*Dynamics*`): one pass out and one pass in share the
/// kinematics and carry the composite bodies and the transmitted forces together, and nothing
/// the solve does not need (velocities, the TreeKinematics record, M's upper triangle) is formed.
/// `tau`: generalised forces, one per coordinate (N for slides, N m for hinges).
PinnedAccel evaluate_dynamics(const Tree& tree, const TreeVec& q, const TreeVec& qd, const TreeVec& tau,
                              int pinned_point = -1);

}  // namespace biped
