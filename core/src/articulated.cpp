#include "biped/articulated.hpp"

#include <Eigen/Cholesky>
#include <cassert>
#include <cmath>

namespace biped {
namespace {

// at most the stance foot's two rows and one row per held knee
constexpr int kMaxRows = 4;
using Rows = Eigen::Matrix<double, Eigen::Dynamic, kDof, Eigen::RowMajor, kMaxRows, kDof>;
using RowVec = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxRows, 1>;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxRows, kMaxRows>;
using Cols = Eigen::Matrix<double, kDof, Eigen::Dynamic, Eigen::ColMajor, kDof, kMaxRows>;

// the constraint rows of a set of contacts, and where each contact's rows are
struct Constraints {
  Rows j;
  RowVec jdot_qd;
  int foot_row = -1;   // first of the foot's rows (two, or one: x only)
  int foot_rows = 0;
  int knee_row[2] = {-1, -1};
};

// the foot's rows from `first` (0: x, 1: z): both (pinned), x only (a tangential impulse) or
// z only (a trailing foot)
void add_foot(const ArticulatedModel& a, const TreeKinematics& k, int leg, int first, int rows, Constraints& c) {
  const PointJacobian j = point_jacobian(a.tree, k, a.foot[leg]);
  const Eigen::Vector2d b = point_bias_acceleration(a.tree, k, a.foot[leg]);
  const int r0 = static_cast<int>(c.j.rows());
  c.j.conservativeResize(r0 + rows, Eigen::NoChange);
  c.jdot_qd.conservativeResize(r0 + rows);
  for (int r = 0; r < rows; ++r) {
    for (int i = 0; i < kDof; ++i) c.j(r0 + r, i) = j(first + r, i);
    c.jdot_qd[r0 + r] = b[first + r];
  }
  c.foot_row = r0;
  c.foot_rows = rows;
}

void add_knee(int leg, Constraints& c) {
  const int r0 = static_cast<int>(c.j.rows());
  c.j.conservativeResize(r0 + 1, Eigen::NoChange);
  c.jdot_qd.conservativeResize(r0 + 1);
  c.j.row(r0).setZero();
  c.j(r0, tree_leg_index(leg)) = 1.0;
  c.jdot_qd[r0] = 0.0;
  c.knee_row[leg] = r0;
}

Constraints constraints(const ArticulatedModel& a, const TreeKinematics& k, const ArticulatedContacts& contacts) {
  Constraints c;
  c.j.resize(0, kDof);
  c.jdot_qd.resize(0);
  if (contacts.stance_leg >= 0) add_foot(a, k, contacts.stance_leg, 0, 2, c);
  if (contacts.trailing_leg >= 0) add_foot(a, k, contacts.trailing_leg, 1, 1, c);
  for (int i = 0; i < 2; ++i) {
    if (contacts.knee_held[i]) add_knee(i, c);
  }
  return c;
}

MatQ mass(const ArticulatedModel& a, const TreeKinematics& k) { return MatQ(mass_matrix(a.tree, k)); }

// a . b over the active rows (a loop: GCC 12 misreads Eigen's vectorised dot on these)
double rows_dot(const RowVec& a, const RowVec& b) {
  double s = 0.0;
  for (Eigen::Index i = 0; i < a.size(); ++i) s += a[i] * b[i];
  return s;
}

double row_dot(const PointJacobian& j, int row, const VecQ& v) {
  double s = 0.0;
  for (int i = 0; i < kDof; ++i) s += j(row, i) * v[i];
  return s;
}

// the contacts' rows for the tree's solves, in the order of `constraints`: the stance foot (x,
// z), a trailing foot (z), the held knees
TreeConstraints tree_rows(const ArticulatedModel& a, const ArticulatedContacts& contacts) {
  TreeConstraints rows;
  if (contacts.stance_leg >= 0) rows.add_point(a.foot[contacts.stance_leg], 0, 2);
  if (contacts.trailing_leg >= 0) rows.add_point(a.foot[contacts.trailing_leg], 1, 1);
  for (int i = 0; i < 2; ++i) {
    if (contacts.knee_held[i]) rows.add_coordinate(tree_leg_index(i));
  }
  return rows;
}

TreeKinematics kinematics(const ArticulatedModel& a, const VecQ& q, const VecQ& qd) {
  return forward_kinematics(a.tree, TreeVec(q), TreeVec(qd));
}

}  // namespace

ArticulatedModel::ArticulatedModel(const Model& model, const ArticulatedLeg& leg_params)
    : leg(leg_params), segments(articulated_segments(model, leg_params)), tree(articulated_tree(model, leg_params)) {
  hip = tree.point_index("hip");
  for (int i = 0; i < 2; ++i) {
    foot[i] = tree.point_index(i == 0 ? "foot_0" : "foot_1");
    knee[i] = tree.point_index(i == 0 ? "knee_0" : "knee_1");
  }
}

ArticulatedPose articulated_pose(const ArticulatedModel& a, const VecQ& q, const VecQ& qd) {
  ArticulatedPose p;
  p.k = kinematics(a, q, qd);
  for (int i = 0; i < 2; ++i) p.leg[i] = virtual_leg(a.tree, p.k, a.hip, a.foot[i]);
  p.q_virtual << q[kTreeX], q[kTreeZ], q[kTreePitch], p.leg[0].angle, p.leg[1].angle, p.leg[0].length,
      p.leg[1].length;
  p.qd_virtual << qd[kTreeX], qd[kTreeZ], qd[kTreePitch], row_dot(p.leg[0].jacobian, 0, qd),
      row_dot(p.leg[1].jacobian, 0, qd), row_dot(p.leg[0].jacobian, 1, qd), row_dot(p.leg[1].jacobian, 1, qd);
  return p;
}

ArticulatedAccel articulated_dynamics(const ArticulatedModel& a, const TreeKinematics& k, const VecQ& tau,
                                      const ArticulatedContacts& contacts) {
  const ConstrainedAccel r = constrained_dynamics(a.tree, k, TreeVec(tau), tree_rows(a, contacts));
  ArticulatedAccel out;
  out.qdd = r.qdd;
  std::size_t row = 0;
  if (contacts.stance_leg >= 0) {
    out.grf = Vec2(r.force[0], r.force[1]);
    row = 2;
  }
  if (contacts.trailing_leg >= 0) out.grf = Vec2(0.0, r.force[row++]);
  for (int i = 0; i < 2; ++i) {
    if (contacts.knee_held[i]) out.knee_limit_torque[i] = r.force[row++];
  }
  return out;
}

VecQ articulated_joint_forces(const ArticulatedModel& a, const RunConfig& config, const ArticulatedPose& pose,
                              const Actuation& u, const VecQ& q, const VecQ& qd, int stance_leg,
                              double stance_motor) {
  VecQ tau = VecQ::Zero();
  for (int i = 0; i < 2; ++i) {
    const int hip = tree_hip_index(i), knee = tree_leg_index(i);
    const PointJacobian& j = pose.leg[i].jacobian;
    // the virtual leg turns with the hip joint rigidly (d angle / d hip = 1, d length / d hip = 0):
    // the hip torque is the controller's torque on the virtual leg's angle
    tau[hip] = u.hip_torque[i];
    switch (config.knee_actuation) {
      case KneeActuation::kTorque:
        tau[knee] = u.hip_torque[i] * j(0, knee) + u.leg_force[i] * j(1, knee);
        break;
      case KneeActuation::kSeriesElastic: {
        const double motor =
            i == stance_leg ? stance_motor : knee_flexion_for_length(a.segments, u.length_target[i]);
        tau[knee] = config.series_stiffness * (motor - q[knee]) - config.series_damping * qd[knee];
        break;
      }
      case KneeActuation::kPassiveSpring:
        tau[knee] = -config.knee_spring_stiffness * (q[knee] - config.knee_spring_rest_angle) -
                    config.knee_spring_damping * qd[knee];
        break;
    }
  }
  return tau;
}

double series_elastic_stance_motor(const ArticulatedModel&, const RunConfig& config, const ArticulatedPose& pose,
                                   const VecQ& q, int leg) {
  const int knee = tree_leg_index(leg);
  return q[knee] + config.control.stance_force * pose.leg[leg].jacobian(1, knee) / config.series_stiffness;
}

ArticulatedImpact articulated_impact(const ArticulatedModel& a, const VecQ& q, const VecQ& qd,
                                     const ArticulatedContacts& contacts, int landing_leg, int stopping_knee,
                                     bool landing_normal_only) {
  assert(landing_leg < 0 || contacts.stance_leg < 0);
  assert(landing_leg < 0 || contacts.trailing_leg != landing_leg);
  const TreeKinematics k = kinematics(a, q, qd);
  const Eigen::LLT<MatQ> llt(mass(a, k));
  ArticulatedContacts held = contacts;
  if (stopping_knee >= 0) held.knee_held[stopping_knee] = true;
  // an impulse that pulls by less than rounding (a grazing contact) is a push
  constexpr double kPullTolerance = 1e-9;
  int foot_rows = landing_leg >= 0 ? (landing_normal_only ? 1 : 2) : 0;
  // the landing foot's rows start at x, or at z for a normal-only contact
  const int foot_first = landing_normal_only ? 1 : 0;
  ArticulatedImpact out;
  for (int attempt = 0; attempt < 4; ++attempt) {
    Constraints c = constraints(a, k, held);
    const int first = foot_rows == 2 ? 0 : foot_first;
    if (foot_rows > 0) add_foot(a, k, landing_leg, first, foot_rows, c);
    out.knee_held[0] = held.knee_held[0];
    out.knee_held[1] = held.knee_held[1];
    if (c.j.rows() == 0) {
      out.qd_plus = qd;
      out.sticks = false;
      return out;
    }
    const Cols y = llt.solve(Cols(c.j.transpose()));
    const RowMat w = c.j * y;
    const RowVec v = c.j * qd;
    const RowVec impulse = -w.llt().solve(v);
    if (foot_rows == 2 && !landing_normal_only && impulse[c.foot_row + 1] < -kPullTolerance) {
      foot_rows = 1;  // sticking would pull: only the slide is stopped, and the foot leaves
      continue;
    }
    bool released = false;
    for (int i = 0; i < 2; ++i) {
      if (i != stopping_knee && c.knee_row[i] >= 0 && impulse[c.knee_row[i]] < -kPullTolerance) {
        held.knee_held[i] = false;  // the limit would pull this knee: it leaves the limit
        released = true;
      }
    }
    if (released) continue;
    out.qd_plus = qd + y * impulse;
    out.sticks = foot_rows == 2 || landing_normal_only;
    if (foot_rows == 2) {
      out.impulse = Vec2(impulse[c.foot_row], std::max(impulse[c.foot_row + 1], 0.0));
    } else if (foot_rows == 1) {
      out.impulse = landing_normal_only ? Vec2(0.0, impulse[c.foot_row]) : Vec2(impulse[c.foot_row], 0.0);
    }
    // energy lost = -(Lambda . v- + 1/2 Lambda^T W Lambda) = 1/2 v^T W^-1 v >= 0
    out.energy_loss = -(rows_dot(impulse, v) + 0.5 * rows_dot(impulse, RowVec(w * impulse)));
    return out;
  }
  // no consistent set within the attempts: the last one's (bilateral) impulse
  Constraints c = constraints(a, k, held);
  if (foot_rows > 0) add_foot(a, k, landing_leg, foot_rows == 2 ? 0 : foot_first, foot_rows, c);
  const Cols y = llt.solve(Cols(c.j.transpose()));
  const RowMat w = c.j * y;
  const RowVec v = c.j * qd;
  const RowVec impulse = -w.llt().solve(v);
  out.qd_plus = qd + y * impulse;
  out.sticks = foot_rows == 2;
  out.energy_loss = -(rows_dot(impulse, v) + 0.5 * rows_dot(impulse, RowVec(w * impulse)));
  return out;
}

void articulated_project(const ArticulatedModel& a, const ArticulatedContacts& contacts, const Vec2& anchor,
                         VecQ& q, VecQ& qd) {
  const TreeConstraints rows = tree_rows(a, contacts);
  if (rows.count == 0) return;
  for (int i = 0; i < 2; ++i) {
    if (contacts.knee_held[i]) q[tree_leg_index(i)] = a.leg.min_knee_flexion;
  }
  TreeKinematics k = kinematics(a, q, qd);
  // the feet are affine in the hip's position: moving the hip removes their drift exactly, and
  // moves every body with it (the kinematics' positions shift, nothing else changes)
  Vec2 e = Vec2::Zero();
  if (contacts.stance_leg >= 0) e = point_position(a.tree, k, a.foot[contacts.stance_leg]) - anchor;
  if (contacts.trailing_leg >= 0) e.y() = point_position(a.tree, k, a.foot[contacts.trailing_leg]).y();
  if (!e.isZero()) {
    q[kTreeX] -= e.x();
    q[kTreeZ] -= e.y();
    for (int i = 0; i < k.n; ++i) {
      k.origin[static_cast<std::size_t>(i)] -= e;
      k.com[static_cast<std::size_t>(i)] -= e;
    }
  }
  // velocity: the kinetic-energy-metric projection onto J qd = 0
  qd += constrained_impulse(a.tree, k, TreeVec(qd), rows).qdd;
}

Vec2 articulated_cm(const ArticulatedModel& a, const VecQ& q) {
  return cm_position(a.tree, kinematics(a, q, VecQ::Zero()));
}

Vec2 articulated_cm_velocity(const ArticulatedModel& a, const VecQ& q, const VecQ& qd) {
  return cm_velocity(a.tree, kinematics(a, q, qd));
}

double articulated_energy(const ArticulatedModel& a, const VecQ& q, const VecQ& qd) {
  const TreeKinematics k = kinematics(a, q, qd);
  return kinetic_energy(a.tree, k) + potential_energy(a.tree, k);
}

VecQ articulated_state(const ArticulatedModel& a, double x, double z, double pitch, const double angle[2],
                       const double length[2]) {
  VecQ q = VecQ::Zero();
  q[kTreeX] = x;
  q[kTreeZ] = z;
  q[kTreePitch] = pitch;
  const double ta = a.segments.thigh_length, sb = a.segments.shank_length;
  for (int i = 0; i < 2; ++i) {
    const double flexion = std::max(knee_flexion_for_length(a.segments, length[i]), a.leg.min_knee_flexion);
    // the virtual leg lies behind the thigh by the angle the knee's flexion opens
    const double behind = std::atan2(sb * std::sin(flexion), ta + sb * std::cos(flexion));
    q[tree_hip_index(i)] = angle[i] - pitch + behind;
    q[tree_leg_index(i)] = flexion;
  }
  return q;
}

}  // namespace biped
