// The planar-tree dynamics checked against independent references and against laws.
//
// The telescoping model built as a tree is compared with the closed form (biped/dynamics.hpp,
// itself checked against Lagrange's equations in test_dynamics.cpp) through the constant map
// between relative and absolute leg angles. The articulated model's mass matrix is checked
// against the kinetic energy of the bodies' velocities, its bias forces against Lagrange's
// equations by finite differences, and its motion in flight against the laws: the CM on
// gravity's parabola and the angular momentum about the CM constant whatever the joint torques,
// the energy constant without them. MuJoCo is a third reference (test_mujoco.cpp).

#include <gtest/gtest.h>

#include <Eigen/Cholesky>

#include <cmath>
#include <random>

#include "biped/dynamics.hpp"
#include "biped/tree.hpp"
#include "biped/tree_models.hpp"
#include "random_state.hpp"

namespace biped {
namespace {

using Eigen::Vector2d;
using test::random_state;
using test::rel;

// largest entry of a - b relative to the largest entry of b
template <class A, class B>
double rel_max(const A& a, const B& b) {
  return (a - b).cwiseAbs().maxCoeff() / std::max(b.cwiseAbs().maxCoeff(), 1e-300);
}

// a random articulated state: the hip near 1 m, the knees inside their range
void random_articulated(std::mt19937_64& rng, TreeVec& q, TreeVec& qd) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  q.resize(7);
  qd.resize(7);
  q << u(rng), 1.0 + 0.2 * u(rng), 0.5 * u(rng), 0.8 * u(rng), 0.8 * u(rng), 0.8 + 0.7 * u(rng),
      0.8 + 0.7 * u(rng);
  for (int i = 0; i < 7; ++i) qd[i] = 2.0 * u(rng);
}

TreeVec vec(const VecQ& v) { return TreeVec(v); }

constexpr const char* kFoot[2] = {"foot_0", "foot_1"};

// the one-call evaluation against the separate functions, for both models, free and pinned
TEST(Tree, EvaluateDynamicsEqualsTheSeparateFunctions) {
  const Model model;
  const Tree trees[2] = {telescoping_tree(model), articulated_tree(model)};
  std::mt19937_64 rng(23);
  std::uniform_real_distribution<double> u(-100.0, 100.0);
  for (int which = 0; which < 2; ++which) {
    const Tree& tree = trees[which];
    for (int trial = 0; trial < 100; ++trial) {
      TreeVec q, qd;
      if (which == 0) {
        VecQ qc, qdc;
        random_state(rng, qc, qdc);
        q = tree_from_telescoping(qc);
        qd = tree_from_telescoping(qdc);
      } else {
        random_articulated(rng, q, qd);
      }
      TreeVec tau(tree.dof());
      for (int i = 0; i < tree.dof(); ++i) tau[i] = u(rng);
      const TreeKinematics k = forward_kinematics(tree, q, qd);
      const TreeMat m = mass_matrix(tree, k);
      const TreeVec rhs = tau - bias_forces(tree, k);
      const PinnedAccel free = evaluate_dynamics(tree, q, qd, tau);
      EXPECT_LT(rel_max(free.qdd, solve_free(tree, m, rhs)), 1e-12);
      EXPECT_EQ(free.force, Vector2d::Zero());
      for (int leg = 0; leg < 2; ++leg) {
        const int foot = tree.point_index(kFoot[leg]);
        const PinnedAccel fused = evaluate_dynamics(tree, q, qd, tau, foot);
        const PinnedAccel separate =
            solve_pinned(tree, m, rhs, point_jacobian(tree, k, foot), point_bias_acceleration(tree, k, foot));
        EXPECT_LT(rel_max(fused.qdd, separate.qdd), 1e-12);
        EXPECT_LT((fused.force - separate.force).norm(), 1e-12 * separate.force.norm());
      }
    }
  }
}

// any few rows (a point's x and z, a point's z alone, coordinates held), against the KKT
// conditions themselves: M qdd = tau - h + J^T f, J qdd + Jdot qd = 0; and the impulse that
// brings the rows to rest, M dv = J^T p with J (v + dv) = 0, never adding kinetic energy
TEST(Tree, ConstrainedDynamicsAndImpulsesMeetTheKktConditions) {
  const Model model;
  const Tree tree = articulated_tree(model);
  ASSERT_TRUE(tree.biped_shape());
  const int foot0 = tree.point_index(kFoot[0]), foot1 = tree.point_index(kFoot[1]);
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-100.0, 100.0);
  for (int trial = 0; trial < 100; ++trial) {
    TreeVec q, qd;
    random_articulated(rng, q, qd);
    TreeVec tau(tree.dof());
    for (int i = 0; i < tree.dof(); ++i) tau[i] = u(rng);
    const TreeKinematics k = forward_kinematics(tree, q, qd);
    const TreeMat m = mass_matrix(tree, k);
    const TreeVec rhs = tau - bias_forces(tree, k);
    for (int set = 0; set < 4; ++set) {
      TreeConstraints rows;
      if (set == 1 || set == 3) rows.add_point(foot0);
      if (set == 2) rows.add_point(foot1, 1, 1);
      if (set >= 2) rows.add_coordinate(5);
      if (set == 3) rows.add_coordinate(6);
      // the rows as a matrix, and their Jdot qd
      Eigen::MatrixXd j = Eigen::MatrixXd::Zero(rows.count, tree.dof());
      Eigen::VectorXd jdot = Eigen::VectorXd::Zero(rows.count);
      for (int r = 0; r < rows.count; ++r) {
        const TreeConstraintRow& row = rows.rows[static_cast<std::size_t>(r)];
        if (row.point < 0) {
          j(r, row.coordinate) = 1.0;
        } else {
          j.row(r) = point_jacobian(tree, k, row.point).row(row.axis);
          jdot[r] = point_bias_acceleration(tree, k, row.point)[row.axis];
        }
      }
      const ConstrainedAccel a = constrained_dynamics(tree, k, tau, rows);
      Eigen::VectorXd f(rows.count);
      for (int r = 0; r < rows.count; ++r) f[r] = a.force[static_cast<std::size_t>(r)];
      const Eigen::VectorXd residual = m * a.qdd - rhs - j.transpose() * f;
      EXPECT_LT(residual.cwiseAbs().maxCoeff(), 1e-10 * std::max(1.0, rhs.cwiseAbs().maxCoeff())) << set;
      if (rows.count > 0) {
        EXPECT_LT((j * a.qdd + jdot).cwiseAbs().maxCoeff(), 1e-10) << set;
      }
      if (set == 0) {
        EXPECT_LT(rel_max(a.qdd, solve_free(tree, m, rhs)), 1e-12);
      }
      if (set == 1) {
        const PinnedAccel pinned =
            solve_pinned(tree, m, rhs, point_jacobian(tree, k, foot0), point_bias_acceleration(tree, k, foot0));
        EXPECT_LT(rel_max(a.qdd, pinned.qdd), 1e-12);
      }
      const ConstrainedAccel impulse = constrained_impulse(tree, k, qd, rows);
      Eigen::VectorXd p(rows.count);
      for (int r = 0; r < rows.count; ++r) p[r] = impulse.force[static_cast<std::size_t>(r)];
      const Eigen::VectorXd v_plus = qd + impulse.qdd;
      EXPECT_LT((m * impulse.qdd - j.transpose() * p).cwiseAbs().maxCoeff(), 1e-10) << set;
      if (rows.count > 0) {
        EXPECT_LT((j * v_plus).cwiseAbs().maxCoeff(), 1e-12) << set;
      }
      EXPECT_LE(v_plus.dot(m * v_plus), qd.dot(m * qd) * (1.0 + 1e-14)) << set;
    }
  }
}

TEST(Tree, TelescopingTreeEqualsTheClosedForm) {
  const Model model;
  const Tree tree = telescoping_tree(model);
  ASSERT_EQ(tree.dof(), kDof);
  EXPECT_DOUBLE_EQ(tree.total_mass(), model.total_mass());
  const MatQ t = telescoping_map();
  const int hip = tree.point_index("hip");
  std::mt19937_64 rng(21);
  double worst_m = 0.0, worst_h = 0.0;
  for (int trial = 0; trial < 200; ++trial) {
    VecQ q, qd;
    random_state(rng, q, qd);
    const TreeVec qt = tree_from_telescoping(q), qdt = tree_from_telescoping(qd);
    ASSERT_LT((telescoping_from_tree(qt) - q).norm(), 1e-15);
    ASSERT_LT((t * VecQ(qdt) - qd).norm(), 1e-15);
    const TreeKinematics k = forward_kinematics(tree, qt, qdt);
    const MatQ m_closed = t.transpose() * mass_matrix(model, q).dense() * t;
    const VecQ h_closed = t.transpose() * bias_forces(model, q, qd);
    worst_m = std::max(worst_m, rel_max(mass_matrix(tree, k), m_closed));
    worst_h = std::max(worst_h, rel_max(bias_forces(tree, k), h_closed));
    for (int leg = 0; leg < 2; ++leg) {
      const int foot = tree.point_index(kFoot[leg]);
      EXPECT_LT((point_position(tree, k, foot) - foot_position(q, leg)).norm(), 1e-14);
      EXPECT_LT((point_velocity(tree, k, foot) - foot_velocity(q, qd, leg)).norm(), 1e-13);
      const Eigen::Matrix<double, 2, kDof> j_closed = foot_jacobian(q, leg) * t;
      EXPECT_LT(rel_max(point_jacobian(tree, k, foot), j_closed), 1e-14);
      EXPECT_LT((point_bias_acceleration(tree, k, foot) - foot_bias_acceleration(q, qd, leg)).norm(), 1e-12);
      // the virtual leg of telescoping legs is the leg itself
      const VirtualLeg v = virtual_leg(tree, k, hip, foot);
      EXPECT_NEAR(v.angle, q[angle_index(leg)], 1e-14);
      EXPECT_NEAR(v.length, q[length_index(leg)], 1e-14);
      EXPECT_LT((v.jacobian.row(0) - t.row(angle_index(leg))).norm(), 1e-13);
      EXPECT_LT((v.jacobian.row(1) - t.row(length_index(leg))).norm(), 1e-13);
    }
    EXPECT_LT((cm_position(tree, k) - cm_position(model, q)).norm(), 1e-14);
    EXPECT_LT((cm_velocity(tree, k) - cm_velocity(model, q, qd)).norm(), 1e-13);
    EXPECT_LT(rel(kinetic_energy(tree, k), kinetic_energy(model, q, qd)), 1e-13);
    EXPECT_LT(rel(potential_energy(tree, k), potential_energy(model, q)), 1e-13);
    EXPECT_LT(rel(angular_momentum_about_cm(tree, k), angular_momentum_about_cm(model, q, qd)), 1e-12);
  }
  EXPECT_LT(worst_m, 1e-12);
  EXPECT_LT(worst_h, 1e-12);
}

TEST(Tree, TelescopingTreeFlightAndStanceAccelerationsEqualTheClosedForm) {
  const Model model;
  const Tree tree = telescoping_tree(model);
  const MatQ t = telescoping_map();
  std::mt19937_64 rng(22);
  std::uniform_real_distribution<double> u(-100.0, 100.0);
  for (int trial = 0; trial < 100; ++trial) {
    VecQ q, qd, tau;
    random_state(rng, q, qd);
    for (int i = 0; i < kDof; ++i) tau[i] = u(rng);
    const TreeKinematics k = forward_kinematics(tree, tree_from_telescoping(q), tree_from_telescoping(qd));
    const TreeMat m = mass_matrix(tree, k);
    // generalised forces map as h does: tau_tree = T^T tau
    const TreeVec rhs = vec(t.transpose() * tau) - bias_forces(tree, k);
    const Accel free = flight_dynamics(model, q, qd, tau);
    EXPECT_LT(rel_max(VecQ(t * VecQ(solve_free(tree, m, rhs))), free.qdd), 1e-11);
    for (int leg = 0; leg < 2; ++leg) {
      const int foot = tree.point_index(kFoot[leg]);
      const PinnedAccel pinned =
          solve_pinned(tree, m, rhs, point_jacobian(tree, k, foot), point_bias_acceleration(tree, k, foot));
      const Accel closed = stance_dynamics(model, q, qd, tau, leg);
      EXPECT_LT(rel_max(VecQ(t * VecQ(pinned.qdd)), closed.qdd), 1e-10);
      EXPECT_LT((pinned.force - closed.grf).norm(), 1e-10 * closed.grf.norm());
    }
  }
}

TEST(Tree, ArticulatedSegmentsSplitTableIsLegByWintersTable) {
  const Model model;
  const ArticulatedLeg leg;
  const ArticulatedSegments s = articulated_segments(model, leg);
  EXPECT_NEAR(s.thigh_mass + s.shank_mass, model.params().leg_mass, 1e-12);
  EXPECT_NEAR(s.thigh_mass / s.shank_mass, 0.100 / 0.0465, 1e-12);
  EXPECT_NEAR(s.thigh_length / s.shank_length, 0.245 / 0.246, 1e-12);
  EXPECT_NEAR(s.thigh_cm, 0.433 * s.thigh_length, 1e-15);
  EXPECT_NEAR(s.shank_cm, 0.433 * s.shank_length, 1e-15);
  EXPECT_NEAR(s.thigh_inertia, s.thigh_mass * std::pow(0.323 * s.thigh_length, 2), 1e-15);
  EXPECT_NEAR(s.shank_inertia, s.shank_mass * std::pow(0.302 * s.shank_length, 2), 1e-15);
  EXPECT_NEAR(knee_flexion_for_length(s, model.params().nominal_leg_length), leg.nominal_knee_flexion, 1e-7);
  const Tree tree = articulated_tree(model, leg);
  EXPECT_NEAR(tree.total_mass(), model.total_mass(), 1e-12);
  // at the nominal flexion, whatever the other angles, the virtual leg is Table I's nominal length
  std::mt19937_64 rng(23);
  for (int trial = 0; trial < 20; ++trial) {
    TreeVec q, qd;
    random_articulated(rng, q, qd);
    q[tree_leg_index(0)] = leg.nominal_knee_flexion;
    const TreeKinematics k = forward_kinematics(tree, q, qd);
    const VirtualLeg v = virtual_leg(tree, k, tree.point_index("hip"), tree.point_index("foot_0"));
    EXPECT_NEAR(v.length, model.params().nominal_leg_length, 1e-14);
    // knee flexion moves the foot behind the thigh's line: the knee points forward
    const Vector2d knee = point_position(tree, k, tree.point_index("knee_0")) - Vector2d(q[0], q[1]);
    const double thigh_angle = std::atan2(knee.x(), -knee.y());
    EXPECT_LT(v.angle, thigh_angle);
  }
}

TEST(Tree, ArticulatedParametersAreValidatedByName) {
  const Model model;
  ArticulatedLeg leg;
  leg.min_knee_flexion = 0.5;
  try {
    (void)articulated_tree(model, leg);
    FAIL() << "accepted a knee limit above the nominal flexion";
  } catch (const InvalidParameter& e) {
    EXPECT_EQ(e.field(), "nominal_knee_flexion");
  }
  leg = {};
  leg.shank_gyration_fraction = -0.1;
  EXPECT_THROW((void)articulated_tree(model, leg), InvalidParameter);
  leg = {};
  leg.max_knee_flexion = 4.0;
  EXPECT_THROW((void)articulated_tree(model, leg), InvalidParameter);
}

TEST(Tree, TreesAreValidated) {
  const auto body = [](const char* name, int parent) {
    return TreeBody{name, parent, TreeJoint::revolute(), Vector2d::Zero(), 1.0, Vector2d::Zero(), 1.0};
  };
  EXPECT_THROW(Tree({body("a", 0)}, {}, 9.81), InvalidParameter);                // its own parent
  EXPECT_THROW(Tree({body("a", -1), body("a", 0)}, {}, 9.81), InvalidParameter);  // a name twice
  TreeBody slide = body("s", -1);
  slide.joint = TreeJoint::prismatic({1.0, 1.0});
  EXPECT_THROW(Tree({slide}, {}, 9.81), InvalidParameter);  // not a unit axis
  EXPECT_THROW(Tree({body("a", -1)}, {{"p", 1, Vector2d::Zero()}}, 9.81), InvalidParameter);
  std::vector<TreeBody> many;
  for (int i = 0; i <= kMaxTreeDof; ++i) {
    std::string name(1, static_cast<char>('a' + i));
    many.push_back(body(name.c_str(), i - 1));
  }
  EXPECT_THROW(Tree(many, {}, 9.81), InvalidParameter);
  const Tree one({body("a", -1)}, {{"p", 0, Vector2d(1.0, 0.0)}}, 9.81);
  EXPECT_EQ(one.point_index("p"), 0);
  EXPECT_THROW((void)one.point_index("q"), InvalidParameter);
}

TEST(Tree, ArticulatedMassMatrixIsTheKineticEnergysHessian) {
  const Model model;
  const Tree tree = articulated_tree(model);
  std::mt19937_64 rng(24);
  for (int trial = 0; trial < 200; ++trial) {
    TreeVec q, qd;
    random_articulated(rng, q, qd);
    const TreeKinematics k = forward_kinematics(tree, q, qd);
    const TreeMat m = mass_matrix(tree, k);
    EXPECT_LT(rel(0.5 * qd.dot(m * qd), kinetic_energy(tree, k)), 1e-13);
    // polarisation: the kinetic energy from the bodies' velocities gives each entry
    for (int i = 0; i < 7; ++i) {
      for (int j = 0; j < 7; ++j) {
        const TreeVec ei = TreeVec::Unit(7, i), ej = TreeVec::Unit(7, j);
        const double mij = kinetic_energy(tree, forward_kinematics(tree, q, ei + ej)) -
                           kinetic_energy(tree, forward_kinematics(tree, q, ei)) -
                           kinetic_energy(tree, forward_kinematics(tree, q, ej));
        EXPECT_NEAR(m(i, j), mij, 1e-12 * std::max(1.0, m.cwiseAbs().maxCoeff()));
      }
    }
    EXPECT_EQ(Eigen::LLT<TreeMat>(m).info(), Eigen::Success);
  }
}

TEST(Tree, ArticulatedBiasForcesSatisfyLagrangesEquations) {
  // h = Mdot qd - dT/dq + dV/dq, by central differences
  const Model model;
  const Tree tree = articulated_tree(model);
  std::mt19937_64 rng(25);
  const double eps = 1e-6;
  for (int trial = 0; trial < 50; ++trial) {
    TreeVec q, qd;
    random_articulated(rng, q, qd);
    const TreeVec zero = TreeVec::Zero(7);
    const TreeMat m_dot = (mass_matrix(tree, forward_kinematics(tree, q + eps * qd, zero)) -
                           mass_matrix(tree, forward_kinematics(tree, q - eps * qd, zero))) /
                          (2 * eps);
    TreeVec expected = m_dot * qd;
    for (int i = 0; i < 7; ++i) {
      const TreeVec dq = eps * TreeVec::Unit(7, i);
      const TreeKinematics plus = forward_kinematics(tree, q + dq, qd), minus = forward_kinematics(tree, q - dq, qd);
      expected[i] += (-(kinetic_energy(tree, plus) - kinetic_energy(tree, minus)) +
                      (potential_energy(tree, plus) - potential_energy(tree, minus))) /
                     (2 * eps);
    }
    const TreeVec h = bias_forces(tree, forward_kinematics(tree, q, qd));
    for (int i = 0; i < 7; ++i) EXPECT_NEAR(h[i], expected[i], 1e-6 * std::max(1.0, std::abs(expected[i]))) << i;
  }
}

TEST(Tree, PointJacobiansMatchFiniteDifferences) {
  const Model model;
  for (const Tree& tree : {articulated_tree(model), telescoping_tree(model)}) {
    std::mt19937_64 rng(26);
    const double eps = 1e-6;
    const int hip = tree.point_index("hip");
    for (int trial = 0; trial < 50; ++trial) {
      TreeVec q, qd;
      random_articulated(rng, q, qd);
      const TreeVec zero = TreeVec::Zero(7);
      const TreeKinematics k = forward_kinematics(tree, q, qd);
      const TreeKinematics plus = forward_kinematics(tree, q + eps * qd, zero);
      const TreeKinematics minus = forward_kinematics(tree, q - eps * qd, zero);
      for (int p = 0; p < static_cast<int>(tree.points().size()); ++p) {
        const Vector2d v_fd = (point_position(tree, plus, p) - point_position(tree, minus, p)) / (2 * eps);
        EXPECT_LT((point_velocity(tree, k, p) - v_fd).norm(), 1e-8);
        EXPECT_LT((point_jacobian(tree, k, p) * qd - point_velocity(tree, k, p)).norm(), 1e-13);
        const Vector2d jdot_qd_fd =
            (point_jacobian(tree, plus, p) - point_jacobian(tree, minus, p)) * qd / (2 * eps);
        EXPECT_LT((point_bias_acceleration(tree, k, p) - jdot_qd_fd).norm(), 1e-7);
      }
      const int foot = tree.point_index("foot_1");
      const VirtualLeg v = virtual_leg(tree, k, hip, foot);
      const VirtualLeg vp = virtual_leg(tree, plus, hip, foot), vm = virtual_leg(tree, minus, hip, foot);
      EXPECT_NEAR(v.jacobian.row(0).dot(qd), (vp.angle - vm.angle) / (2 * eps), 1e-8);
      EXPECT_NEAR(v.jacobian.row(1).dot(qd), (vp.length - vm.length) / (2 * eps), 1e-8);
    }
  }
}

TEST(Tree, FarDownTheTrackNoDigitsAreLost) {
  // everything is referred to body origins, never to the world's: M and h at x = 200 m are
  // those at x = 0 to rounding
  const Model model;
  const Tree tree = articulated_tree(model);
  std::mt19937_64 rng(27);
  for (int trial = 0; trial < 50; ++trial) {
    TreeVec q, qd;
    random_articulated(rng, q, qd);
    TreeVec far = q;
    far[kTreeX] += 200.0;
    const TreeKinematics k = forward_kinematics(tree, q, qd), kf = forward_kinematics(tree, far, qd);
    EXPECT_LT(rel_max(mass_matrix(tree, kf), mass_matrix(tree, k)), 1e-13);
    EXPECT_LT(rel_max(bias_forces(tree, kf), bias_forces(tree, k)), 1e-13);
  }
}

TEST(Tree, KneeLimitIsAOneSidedRowOnTheFlexion) {
  const ArticulatedLeg leg;
  TreeVec q = TreeVec::Zero(7);
  q[tree_leg_index(1)] = 0.02;
  const UnilateralLimit limit = knee_limit(leg, q, 1);
  EXPECT_NEAR(limit.gap, 0.02 - leg.min_knee_flexion, 1e-16);
  EXPECT_LT(limit.gap, 0.0);  // past the limit
  ASSERT_EQ(limit.row.size(), 7);
  for (int i = 0; i < 7; ++i) EXPECT_EQ(limit.row[i], i == tree_leg_index(1) ? 1.0 : 0.0);
  q[tree_leg_index(0)] = leg.nominal_knee_flexion;
  EXPECT_GT(knee_limit(leg, q, 0).gap, 0.0);
}

// RK4 in flight with joint torques tau(t) on the internal joints (hips and knees)
struct Flight {
  const Tree& tree;
  Eigen::Matrix<double, 4, 1> amplitude, rate, phase;

  TreeVec torque(double t) const {
    TreeVec tau = TreeVec::Zero(7);
    for (int i = 0; i < 4; ++i) tau[3 + i] = amplitude[i] * std::sin(rate[i] * t + phase[i]);
    return tau;
  }
  TreeVec accel(const TreeVec& q, const TreeVec& qd, double t) const {
    const TreeKinematics k = forward_kinematics(tree, q, qd);
    return solve_free(tree, mass_matrix(tree, k), torque(t) - bias_forces(tree, k));
  }
  void step(TreeVec& q, TreeVec& qd, double t, double dt) const {
    const TreeVec k1q = qd, k1v = accel(q, qd, t);
    const TreeVec k2q = qd + 0.5 * dt * k1v, k2v = accel(q + 0.5 * dt * k1q, k2q, t + 0.5 * dt);
    const TreeVec k3q = qd + 0.5 * dt * k2v, k3v = accel(q + 0.5 * dt * k2q, k3q, t + 0.5 * dt);
    const TreeVec k4q = qd + dt * k3v, k4v = accel(q + dt * k3q, k4q, t + dt);
    q += dt / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
    qd += dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
  }
};

TEST(Tree, ArticulatedFlightWithRandomTorquesKeepsTheLaws) {
  const Model model;
  const Tree tree = articulated_tree(model);
  std::mt19937_64 rng(28);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int trial = 0; trial < 3; ++trial) {
    TreeVec q, qd;
    random_articulated(rng, q, qd);
    Flight f{tree, {}, {}, {}};
    for (int i = 0; i < 4; ++i) {
      f.amplitude[i] = 20.0 + 60.0 * u(rng);  // N m
      f.rate[i] = 2.0 + 10.0 * u(rng);        // rad/s
      f.phase[i] = 6.0 * u(rng);
    }
    const TreeKinematics k0 = forward_kinematics(tree, q, qd);
    const Vector2d c0 = cm_position(tree, k0), v0 = cm_velocity(tree, k0);
    const double l0 = angular_momentum_about_cm(tree, k0);
    // what remains is RK4's own error: it falls 16-fold when the step halves (at 1e-4 s the
    // CM's is 2e-10 m, here 1.3e-11 m)
    const double dt = 0.5e-4;
    double worst_cm = 0.0, worst_v = 0.0, worst_l = 0.0, internal_motion = 0.0;
    const TreeVec q_start = q;
    for (int n = 1; n <= 20000; ++n) {
      f.step(q, qd, (n - 1) * dt, dt);
      const double t = n * dt;
      const TreeKinematics k = forward_kinematics(tree, q, qd);
      const Vector2d parabola = c0 + v0 * t - 0.5 * model.params().gravity * t * t * Vector2d::UnitY();
      const Vector2d v_parabola = v0 - model.params().gravity * t * Vector2d::UnitY();
      worst_cm = std::max(worst_cm, (cm_position(tree, k) - parabola).norm());
      worst_v = std::max(worst_v, (cm_velocity(tree, k) - v_parabola).norm());
      worst_l = std::max(worst_l, std::abs(angular_momentum_about_cm(tree, k) - l0));
      internal_motion = std::max(internal_motion, (q - q_start).tail<4>().cwiseAbs().maxCoeff());
    }
    EXPECT_GT(internal_motion, 0.3);  // the torques did move the legs
    EXPECT_LT(worst_cm, 1e-10) << "m";
    EXPECT_LT(worst_v, 1e-10) << "m/s";
    EXPECT_LT(worst_l, 1e-9 * std::max(1.0, std::abs(l0))) << "kg m^2/s";
  }
}

TEST(Tree, ArticulatedFlightWithoutTorquesConservesEnergy) {
  const Model model;
  const Tree tree = articulated_tree(model);
  std::mt19937_64 rng(29);
  for (int trial = 0; trial < 3; ++trial) {
    TreeVec q, qd;
    random_articulated(rng, q, qd);
    const Flight f{tree, Eigen::Vector4d::Zero(), Eigen::Vector4d::Zero(), Eigen::Vector4d::Zero()};
    const auto energy = [&] {
      const TreeKinematics k = forward_kinematics(tree, q, qd);
      return kinetic_energy(tree, k) + potential_energy(tree, k);
    };
    const double e0 = energy();
    double worst = 0.0;
    for (int n = 1; n <= 10000; ++n) {
      f.step(q, qd, (n - 1) * 1e-4, 1e-4);
      worst = std::max(worst, std::abs(energy() - e0));
    }
    EXPECT_LT(worst, 1e-9 * std::abs(e0)) << "J of " << e0;
  }
}

}  // namespace
}  // namespace biped
