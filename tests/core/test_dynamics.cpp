// Dynamics checked against laws and against a second derivation.
//
// The mass matrix is compared with the kinetic energy of the bodies computed independently from
// numerically differentiated body positions; the bias forces with Lagrange's equations; flight
// with the CM parabola and conservation of angular momentum about the CM and of energy; stance
// with the pinned foot; impacts with the energy and momentum they must respect.

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <random>
#include <vector>

#include "biped/dynamics.hpp"
#include "random_state.hpp"

namespace biped {
namespace {

using test::random_state;
using test::rel;

// sin_cos against the C library over the angles a run meets and far beyond: within 1 ulp of
// each (the C library is correctly rounded to within an ulp itself), exact at the quadrant points.
TEST(Dynamics, SinCosAgreesWithTheCLibrary) {
  std::mt19937_64 rng(7);
  auto check = [](double x) {
    double s = 0.0, c = 0.0;
    sin_cos(x, s, c);
    const double es = std::sin(x), ec = std::cos(x);
    EXPECT_LE(std::fabs(s - es), 1.5 * (std::nextafter(std::fabs(es), 2.0) - std::fabs(es)) + 1e-300)
        << "sin at " << x;
    EXPECT_LE(std::fabs(c - ec), 1.5 * (std::nextafter(std::fabs(ec), 2.0) - std::fabs(ec)) + 1e-300)
        << "cos at " << x;
  };
  for (const double range : {0.01, 1.0, 3.2, 100.0, 1e5}) {
    std::uniform_real_distribution<double> d(-range, range);
    for (int i = 0; i < 20000; ++i) check(d(rng));
  }
  for (int k = -8; k <= 8; ++k) {
    check(k * M_PI / 4.0);
    check(std::nextafter(k * M_PI / 4.0, 10.0));
  }
  // the reduction's rounding of x * 2/pi at its halfway points (the octant boundaries, where
  // the quadrant flips) and at the end of its range
  for (const double k : {0.5, 1.5, 2.5, -0.5, -1.5, 1000.5, 654321.5}) {
    const double x = k * M_PI / 2.0;
    check(x);
    check(std::nextafter(x, 1e9));
    check(std::nextafter(x, -1e9));
  }
  check(1048575.9);
  check(-1048575.9);
  check(0.0);
  check(-0.0);
  check(1e-300);
  check(3e6);  // beyond the reduction's range: the C library's values
  double s = 0.0, c = 0.0;
  sin_cos(std::nan(""), s, c);
  EXPECT_TRUE(std::isnan(s) && std::isnan(c));
}

// The overloads that take the angles' sines and cosines give the same bits as those that
// compute them (the event check relies on it: its values must not depend on which is called).
TEST(Dynamics, TrigOverloadsAreBitIdentical) {
  const Model model;
  std::mt19937_64 rng(11);
  for (int i = 0; i < 2000; ++i) {
    VecQ q, qd;
    random_state(rng, q, qd);
    const Trig trig(q);
    for (int leg = 0; leg < 2; ++leg) {
      const Vec2 a = foot_position(q, leg), b = foot_position(q, leg, trig);
      EXPECT_EQ(std::memcmp(a.data(), b.data(), sizeof(double) * 2), 0);
    }
    const Vec2 a = cm_velocity(model, q, qd), b = cm_velocity(model, q, qd, trig);
    EXPECT_EQ(std::memcmp(a.data(), b.data(), sizeof(double) * 2), 0);
  }
}

struct Body {
  double mass, inertia;
  Vec2 p;
  double angle;
};

// Body positions written from the model's definition (Fig. 2, Table I), independent of the code
// under test.
std::vector<Body> bodies(const Model& model, const VecQ& q) {
  const ModelParams& p = model.params();
  const Vec2 hip(q[0], q[1]);
  std::vector<Body> out;
  out.push_back({p.torso_mass, p.torso_inertia,
                 hip + p.torso_cm_distance * Vec2(std::cos(q[2] + M_PI / 2), std::sin(q[2] + M_PI / 2)),
                 q[2]});
  for (int i = 0; i < 2; ++i) {
    const double a = q[3 + i] - M_PI / 2;  // direction of the leg from the hip
    const Vec2 dir(std::cos(a), std::sin(a));
    out.push_back({p.leg_mass, p.leg_inertia, hip + p.leg_cm_distance * dir, q[3 + i]});
    out.push_back({p.foot_mass, 0.0, hip + q[5 + i] * dir, 0.0});
  }
  return out;
}

double independent_kinetic_energy(const Model& model, const VecQ& q, const VecQ& qd) {
  const double eps = 1e-6;
  const auto plus = bodies(model, q + eps * qd);
  const auto minus = bodies(model, q - eps * qd);
  double t = 0.0;
  for (size_t k = 0; k < plus.size(); ++k) {
    const Vec2 v = (plus[k].p - minus[k].p) / (2 * eps);
    const double w = (plus[k].angle - minus[k].angle) / (2 * eps);
    t += 0.5 * plus[k].mass * v.squaredNorm() + 0.5 * plus[k].inertia * w * w;
  }
  return t;
}

double independent_potential(const Model& model, const VecQ& q) {
  double v = 0.0;
  for (const Body& b : bodies(model, q)) v += b.mass * model.params().gravity * b.p.y();
  return v;
}

TEST(Dynamics, TotalMassIsTableI) {
  const Model m;
  EXPECT_NEAR(m.total_mass(), 73.3, 1e-12);
  EXPECT_NEAR(m.weight(), 719.073, 1e-9);
}

TEST(Dynamics, MassMatrixMatchesIndependentKineticEnergy) {
  const Model model;
  std::mt19937_64 rng(1);
  for (int trial = 0; trial < 50; ++trial) {
    VecQ q, qd;
    random_state(rng, q, qd);
    const MatQ m = mass_matrix(model, q).dense();
    for (int i = 0; i < kDof; ++i) {
      for (int j = 0; j < kDof; ++j) {
        VecQ ei = VecQ::Unit(i), ej = VecQ::Unit(j);
        // polarisation: T(ei + ej) - T(ei) - T(ej) = M_ij
        const double mij = independent_kinetic_energy(model, q, ei + ej) -
                           independent_kinetic_energy(model, q, ei) -
                           independent_kinetic_energy(model, q, ej);
        EXPECT_NEAR(m(i, j), mij, 1e-6 * std::max(1.0, std::abs(mij))) << i << "," << j;
      }
    }
    EXPECT_LT(rel(kinetic_energy(model, q, qd), independent_kinetic_energy(model, q, qd)), 1e-8);
    EXPECT_LT(rel(potential_energy(model, q), independent_potential(model, q)), 1e-12);
  }
}

TEST(Dynamics, MassMatrixSolveInvertsDenseMatrix) {
  const Model model;
  std::mt19937_64 rng(2);
  for (int trial = 0; trial < 50; ++trial) {
    VecQ q, qd;
    random_state(rng, q, qd);
    const MassMatrix m = mass_matrix(model, q);
    const VecQ a = m.solve(qd);
    EXPECT_LT((m.dense() * a - qd).norm(), 1e-12 * std::max(1.0, qd.norm()));
  }
}

TEST(Dynamics, BiasForcesSatisfyLagrangesEquations) {
  // h = Mdot qd - dT/dq + dV/dq
  const Model model;
  std::mt19937_64 rng(3);
  const double eps = 1e-6;
  for (int trial = 0; trial < 50; ++trial) {
    VecQ q, qd;
    random_state(rng, q, qd);
    const MatQ m_dot = (mass_matrix(model, q + eps * qd).dense() -
                        mass_matrix(model, q - eps * qd).dense()) / (2 * eps);
    VecQ expected = m_dot * qd;
    for (int i = 0; i < kDof; ++i) {
      const VecQ dq = eps * VecQ::Unit(i);
      const double dt_dq =
          (kinetic_energy(model, q + dq, qd) - kinetic_energy(model, q - dq, qd)) / (2 * eps);
      const double dv_dq =
          (independent_potential(model, q + dq) - independent_potential(model, q - dq)) / (2 * eps);
      expected[i] += -dt_dq + dv_dq;
    }
    const VecQ h = bias_forces(model, q, qd);
    for (int i = 0; i < kDof; ++i) {
      EXPECT_NEAR(h[i], expected[i], 1e-6 * std::max(1.0, std::abs(expected[i]))) << i;
    }
  }
}

TEST(Dynamics, FootJacobianAndBiasMatchFiniteDifferences) {
  std::mt19937_64 rng(4);
  const double eps = 1e-6;
  for (int trial = 0; trial < 50; ++trial) {
    VecQ q, qd;
    random_state(rng, q, qd);
    for (int leg = 0; leg < 2; ++leg) {
      const Vec2 v_fd =
          (foot_position(q + eps * qd, leg) - foot_position(q - eps * qd, leg)) / (2 * eps);
      EXPECT_LT((foot_velocity(q, qd, leg) - v_fd).norm(), 1e-8);
      // Jdot qd = d/dt (J qd) at constant qd
      const Vec2 a_fd = (foot_jacobian(q + eps * qd, leg) * qd -
                         foot_jacobian(q - eps * qd, leg) * qd) / (2 * eps);
      EXPECT_LT((foot_bias_acceleration(q, qd, leg) - a_fd).norm(), 1e-7);
    }
  }
}

struct FlightRun {
  VecQ q, qd;
};

// Classic RK4 on the flight dynamics with constant generalised forces.
void rk4_flight(const Model& model, VecQ& q, VecQ& qd, const VecQ& tau, double h, int n) {
  auto f = [&](const VecQ& a, const VecQ& b) { return flight_dynamics(model, a, b, tau).qdd; };
  for (int s = 0; s < n; ++s) {
    const VecQ k1q = qd, k1v = f(q, qd);
    const VecQ k2q = qd + 0.5 * h * k1v, k2v = f(q + 0.5 * h * k1q, qd + 0.5 * h * k1v);
    const VecQ k3q = qd + 0.5 * h * k2v, k3v = f(q + 0.5 * h * k2q, qd + 0.5 * h * k2v);
    const VecQ k4q = qd + h * k3v, k4v = f(q + h * k3q, qd + h * k3v);
    q += h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q);
    qd += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v);
  }
}

class FlightLaws : public ::testing::TestWithParam<bool> {};

TEST_P(FlightLaws, CmParabolaAndAngularMomentumHold) {
  const bool with_torques = GetParam();
  const Model model;
  std::mt19937_64 rng(with_torques ? 11 : 10);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int trial = 0; trial < 10; ++trial) {
    VecQ q, qd;
    random_state(rng, q, qd);
    Actuation act;
    if (with_torques) {
      act.hip_torque[0] = 80 * u(rng);
      act.hip_torque[1] = 80 * u(rng);
      act.leg_force[0] = 200 * u(rng);
      act.leg_force[1] = 200 * u(rng);
    }
    const VecQ tau = act.generalized();
    const Vec2 c0 = cm_position(model, q);
    const Vec2 v0 = cm_velocity(model, q, qd);
    const double l0 = angular_momentum_about_cm(model, q, qd);
    const double e0 = kinetic_energy(model, q, qd) + potential_energy(model, q);
    const double h = 1e-4;
    const int n = 2000;  // 0.2 s
    rk4_flight(model, q, qd, tau, h, n);
    const double t = h * n;
    const Vec2 c_expected = c0 + v0 * t + Vec2(0, -0.5 * model.params().gravity * t * t);
    EXPECT_LT((cm_position(model, q) - c_expected).norm(), 1e-9);
    EXPECT_LT((cm_velocity(model, q, qd) - (v0 + Vec2(0, -model.params().gravity * t))).norm(),
              1e-9);
    EXPECT_LT(rel(angular_momentum_about_cm(model, q, qd), l0), 1e-9);
    if (!with_torques) {
      EXPECT_LT(rel(kinetic_energy(model, q, qd) + potential_energy(model, q), e0), 1e-9);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(ZeroAndRandomInternalTorques, FlightLaws, ::testing::Values(false, true));

TEST(Dynamics, StanceHoldsTheFootAndItsForceBalancesMomentum) {
  const Model model;
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int trial = 0; trial < 50; ++trial) {
    VecQ q, qd;
    random_state(rng, q, qd);
    const int leg = trial % 2;
    // make the foot's velocity zero: project qd onto J qd = 0 by shifting the hip velocity
    qd.head<2>() -= foot_velocity(q, qd, leg);
    Actuation act;
    act.hip_torque[0] = 50 * u(rng);
    act.leg_force[leg] = 1400;
    const VecQ tau = act.generalized();
    const Accel a = stance_dynamics(model, q, qd, tau, leg);
    // foot acceleration zero
    const Vec2 foot_acc = foot_jacobian(q, leg) * a.qdd + foot_bias_acceleration(q, qd, leg);
    EXPECT_LT(foot_acc.norm(), 1e-9);
    // Newton: m a_cm = GRF + m g, with a_cm from finite differences of the CM velocity
    const double eps = 1e-6;
    const Vec2 a_cm = (cm_velocity(model, q + eps * qd, qd + eps * a.qdd) -
                       cm_velocity(model, q - eps * qd, qd - eps * a.qdd)) / (2 * eps);
    const Vec2 expected = a.grf / model.total_mass() + Vec2(0, -model.params().gravity);
    EXPECT_LT((a_cm - expected).norm(), 1e-6);
  }
}

TEST(Dynamics, TouchdownImpactIsUnilateralAndNeverAddsEnergy) {
  const Model model;
  std::mt19937_64 rng(6);
  int sticks = 0, scuffs = 0;
  for (int trial = 0; trial < 400; ++trial) {
    VecQ q, qd;
    random_state(rng, q, qd);
    const int leg = trial % 2;
    if (foot_velocity(q, qd, leg).y() >= 0.0) continue;  // an impact needs an approaching foot
    const double t0 = kinetic_energy(model, q, qd);
    const Vec2 p0 = model.total_mass() * cm_velocity(model, q, qd);
    const Impact imp = touchdown_impact(model, q, qd, leg);
    const double t1 = kinetic_energy(model, q, imp.qd_plus);
    EXPECT_LE(t1, t0 + 1e-9 * t0);
    EXPECT_NEAR(t0 - t1, imp.energy_loss, 1e-9 * std::max(1.0, t0));
    EXPECT_GE(imp.impulse.y(), 0.0);
    // linear momentum changes by exactly the impulse
    const Vec2 p1 = model.total_mass() * cm_velocity(model, q, imp.qd_plus);
    EXPECT_LT((p1 - p0 - imp.impulse).norm(), 1e-9 * std::max(1.0, p0.norm()));
    const Vec2 v_after = foot_velocity(q, imp.qd_plus, leg);
    if (imp.sticks) {
      ++sticks;
      EXPECT_LT(v_after.norm(), 1e-10);
    } else {
      ++scuffs;
      EXPECT_NEAR(v_after.x(), 0.0, 1e-10);
      EXPECT_GT(v_after.y(), 0.0);  // the foot separates
      EXPECT_EQ(imp.impulse.y(), 0.0);
    }
  }
  EXPECT_GT(sticks, 10);
  EXPECT_GT(scuffs, 10);
}

}  // namespace
}  // namespace biped
