// The ground and friction, against Coulomb's law and the laws of mechanics: the impact on the
// friction cone, friction's work, the energy balance with slip, a sliding block, an incline,
// terrain profiles and their contact normal.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <memory>
#include <random>
#include <vector>

#include "biped/scenario.hpp"
#include "biped/simulation.hpp"
#include "run_ms.hpp"
#include "biped/terrain.hpp"
#include "random_state.hpp"

namespace biped {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

std::shared_ptr<const Model> table_one() { return std::make_shared<const Model>(); }

RunConfig scenario(const char* name, ControllerMode mode, double mu, double duration) {
  RunConfig c = find_scenario(name).config;
  c.control.mode = mode;
  c.control.friction_coefficient = mu;
  c.duration = duration;
  return c;
}

using test::run_ms;

// A state with foot `leg` on the ground (z = 0) and moving into it.
void landing_state(std::mt19937_64& rng, VecQ& q, VecQ& qd, int leg) {
  test::random_state(rng, q, qd);
  q[kZ] -= foot_position(q, leg).y();
  const Vec2 v = foot_jacobian(q, leg) * qd;
  if (v.y() > -0.2) qd[kZ] -= v.y() + 0.5;  // approach at 0.5 m/s at least
}

TEST(FrictionImpact, InsideTheConeItIsTheNoSlipImpactBitForBit) {
  std::mt19937_64 rng(11);
  const Model model;
  int inside = 0;
  for (int i = 0; i < 400; ++i) {
    VecQ q, qd;
    landing_state(rng, q, qd, i % 2);
    const Impact no_slip = touchdown_impact(model, q, qd, i % 2);
    if (!no_slip.sticks) continue;
    const double needed = std::abs(no_slip.impulse.x()) / std::max(no_slip.impulse.y(), 1e-300);
    const double mu = needed * 1.01 + 1e-9;  // just wide enough to hold it
    const Impact finite = touchdown_impact(model, q, qd, i % 2, Vec2(0.0, 1.0), mu);
    ASSERT_EQ(finite.slide, 0);
    for (int k = 0; k < kDof; ++k) ASSERT_EQ(finite.qd_plus[k], no_slip.qd_plus[k]) << i;
    ASSERT_EQ(finite.impulse, no_slip.impulse);
    ASSERT_EQ(finite.energy_loss, no_slip.energy_loss);
    ++inside;
  }
  EXPECT_GT(inside, 100);
}

TEST(FrictionImpact, OnTheConesEdgeItNeverAddsEnergyAndHoldsTheImpulseAtMuTimesTheNormal) {
  std::mt19937_64 rng(12);
  const Model model;
  int sliding = 0, on_edge = 0;
  for (int i = 0; i < 600; ++i) {
    VecQ q, qd;
    const int leg = i % 2;
    landing_state(rng, q, qd, leg);
    const double mu = 0.05 + 0.75 * (i % 7) / 6.0;
    // a flat ground and a 20 % grade
    const double slope = (i % 3 == 0) ? 0.2 : 0.0;
    const Vec2 n = Vec2(-slope, 1.0).normalized();
    const Vec2 t(n.y(), -n.x());
    const Vec2 v = foot_jacobian(q, leg) * qd;
    if (n.dot(v) >= -0.1) continue;
    const Impact im = touchdown_impact(model, q, qd, leg, n, mu);
    EXPECT_GE(im.energy_loss, -1e-12) << i;
    // the kinetic energy after is the energy before less the loss
    const double before = kinetic_energy(model, q, qd), after = kinetic_energy(model, q, im.qd_plus);
    EXPECT_NEAR(before - after, im.energy_loss, 1e-9 * std::max(1.0, before));
    const Vec2 v_plus = foot_jacobian(q, leg) * im.qd_plus;
    EXPECT_NEAR(n.dot(v_plus), 0.0, 1e-9) << i;  // plastic: the approach ends
    const double p_n = n.dot(im.impulse), p_t = t.dot(im.impulse);
    EXPECT_GE(p_n, -1e-12);
    EXPECT_LE(std::abs(p_t), mu * p_n * (1.0 + 1e-9) + 1e-12) << i;  // inside or on the cone
    if (im.slide == 0) continue;
    ++sliding;
    // it slides on in the direction it reports
    EXPECT_GT(im.slide * t.dot(v_plus), 0.0) << i;
    // a slide that never reversed ends with the impulse on the cone's edge, opposing it
    if (t.dot(v) * im.slide > 0.0) {
      ++on_edge;
      EXPECT_NEAR(std::abs(p_t), mu * p_n, 1e-9 * p_n) << i;
      EXPECT_LE(p_t * im.slide, 0.0);
    }
  }
  EXPECT_GT(sliding, 100);
  EXPECT_GT(on_edge, 50);
}

// friction's work over whole runs, in both controller modes, on flat and rough ground
struct SlipRun {
  const char* scenario;
  ControllerMode mode;
  double mu;
};

class FrictionWork : public ::testing::TestWithParam<SlipRun> {};

TEST_P(FrictionWork, FrictionNeverDoesPositiveWorkAndSlipsAreReported) {
  const SlipRun p = GetParam();
  Simulation sim(table_one(), scenario(p.scenario, p.mode, p.mu, 12.0));
  double last_loss = 0.0;
  int starts = 0, ends = 0, stances = 0;
  double slid = 0.0;
  bool sliding_now = false;
  run_ms(sim, 12.0, [&](const Simulation& s) {
    EXPECT_GE(s.friction_loss(), last_loss - 1e-12) << "at t = " << s.state().t;
    last_loss = s.friction_loss();
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      if (e->type == EventType::kSlipStart) {
        ++starts;
        EXPECT_FALSE(sliding_now);
        EXPECT_TRUE(e->value == 1.0 || e->value == -1.0);
        sliding_now = true;
      }
      if (e->type == EventType::kSlipEnd) {
        ++ends;
        EXPECT_TRUE(sliding_now);
        EXPECT_GE(e->value, 0.0);
        sliding_now = false;
      }
      if (e->type == EventType::kLiftoff) {
        ++stances;
        sliding_now = false;
        EXPECT_GE(e->step.slip_distance, 0.0);
        EXPECT_GE(e->step.slip_time, 0.0);
        EXPECT_LE(e->step.slip_time, e->step.t_contact + 1e-12);
        EXPECT_GE(e->step.friction_loss, -1e-12);
        EXPECT_LE(e->step.max_friction_ratio, p.mu * (1.0 + 1e-9));
        slid += e->step.slip_distance;
      }
    }
  });
  EXPECT_FALSE(sim.state().fallen) << to_string(sim.state().fall_reason);
  EXPECT_GT(starts, 5) << "the run should slip";
  EXPECT_GT(ends, 0);
  EXPECT_GT(sim.friction_loss(), 0.1);
  EXPECT_GT(slid, 1e-4);
  EXPECT_GT(stances, 20);
}

INSTANTIATE_TEST_SUITE_P(
    SlipRuns, FrictionWork,
    ::testing::Values(SlipRun{"steady", ControllerMode::kPaper, 0.3},
                      SlipRun{"steady", ControllerMode::kRegulated, 0.2},
                      SlipRun{"rough", ControllerMode::kPaper, 0.4},
                      SlipRun{"accelerate", ControllerMode::kPaper, 0.3}));

// The worst |E(t) - E(0) - (actuator work - impact and friction losses + push work)| over a
// Dormand-Prince run at tight tolerance of `name` under the literal rules with friction `mu`.
struct Balance {
  double worst = 0.0, e0 = 0.0, friction = 0.0;
  bool fell = false;
};

Balance energy_balance(const char* name, double mu, double duration) {
  RunConfig c = scenario(name, ControllerMode::kPaper, mu, duration);
  c.integrator = IntegratorKind::kDopri5;
  c.dt = 0.01;
  c.rtol = 1e-11;
  c.atol = 1e-13;
  Simulation sim(table_one(), c);
  Balance b;
  b.e0 = sim.energy();
  run_ms(sim, duration, [&](const Simulation& s) {
    const double balance = s.energy() - b.e0 -
                           (s.state().actuator_work - s.state().impact_loss - s.friction_loss() +
                            s.external_work());
    b.worst = std::max(b.worst, std::abs(balance));
  });
  b.fell = sim.state().fallen;
  b.friction = sim.friction_loss();
  return b;
}

TEST(FrictionEnergy, ChangeIsActuatorWorkLessImpactAndFrictionLossesOverARunWithSlip) {
  const Balance b = energy_balance("steady", 0.3, 6.0);
  EXPECT_FALSE(b.fell);
  EXPECT_GT(b.friction, 2.0);  // friction really took energy out
  EXPECT_LT(b.worst / b.e0, 1e-6) << "worst imbalance " << b.worst << " J";
}

TEST(FrictionEnergy, BalanceHoldsOnRoughGroundWithSlipsAcrossSegments) {
  const Balance b = energy_balance("rough", 0.4, 6.0);
  EXPECT_FALSE(b.fell);
  EXPECT_LT(b.worst / b.e0, 1e-6) << "worst imbalance " << b.worst << " J";
}

// A "block": every coordinate but the hip's translation held still by stiff, damped generalised
// forces (applied from outside, so the body moves as one rigid piece), the foot sliding on a
// line. Coulomb: on flat ground it decelerates at mu g and stops after v0^2 / (2 mu g); on an
// incline of angle a with mu < tan a it accelerates down the slope at g (sin a - mu cos a).
struct Block {
  Model model;
  VecQ q0, q, qd;
  int leg = 0;
  Vec2 n, t;
  double mu = 0.5;
  int slide = 1;

  Block(double slope, double v0) {
    q0 << 0.0, 0.0, 0.0, 0.1, -0.1, 0.8, 0.8;
    // the foot on the line z = slope x through the origin
    n = Vec2(-slope, 1.0).normalized();
    t = Vec2(n.y(), -n.x());
    q0[kZ] -= foot_position(q0, leg).y();
    q = q0;
    qd = VecQ::Zero();
    qd[kX] = v0 * t.x();
    qd[kZ] = v0 * t.y();
  }

  VecQ accel(const VecQ& qq, const VecQ& vv) const {
    VecQ tau = VecQ::Zero();
    for (int k = kPitch; k < kDof; ++k) tau[k] = -1e6 * (qq[k] - q0[k]) - 2e4 * vv[k];
    const Trig trig(qq);
    const MassMatrix m = mass_matrix(model, qq, trig);
    const VecQ rhs = tau - bias_forces(model, qq, vv, trig);
    return solve_sliding_dynamics(m, qq, vv, rhs, trig, leg, n, t, mu * slide).qdd;
  }

  // RK4 on (q, qd)
  void step(double h) {
    const VecQ k1q = qd, k1v = accel(q, qd);
    const VecQ k2q = qd + 0.5 * h * k1v, k2v = accel(q + 0.5 * h * k1q, k2q);
    const VecQ k3q = qd + 0.5 * h * k2v, k3v = accel(q + 0.5 * h * k2q, k3q);
    const VecQ k4q = qd + h * k3v, k4v = accel(q + h * k3q, k4q);
    q += (h / 6.0) * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
    qd += (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
  }

  double foot_slide_speed() const { return t.dot(foot_jacobian(q, leg) * qd); }
  double foot_along() const { return t.dot(foot_position(q, leg)); }
};

TEST(CoulombBlock, AFootSlidAtAKnownSpeedStopsWhereCoulombSays) {
  for (double mu : {0.2, 0.5, 0.8}) {
    Block b(0.0, 1.5);
    b.mu = mu;
    const double x0 = b.foot_along();
    const double h = 1e-5;
    double t = 0.0;
    while (b.foot_slide_speed() > 0.0 && t < 5.0) {
      b.step(h);
      t += h;
    }
    const double g = b.model.params().gravity;
    const double expected = 1.5 * 1.5 / (2.0 * mu * g);
    EXPECT_NEAR(b.foot_along() - x0, expected, 2e-3 * expected) << "mu " << mu;
    EXPECT_NEAR(t, 1.5 / (mu * g), 2e-3 * t) << "mu " << mu;
  }
}

TEST(CoulombBlock, OnAnInclineTheContactNormalIsTheSlopesAndABlockSlidesDownAsCoulombSays) {
  const double slope = 0.5;  // 26.6 degrees: tan a = 0.5
  const double a = std::atan(slope);
  const double g = Model().params().gravity;
  for (double mu : {0.1, 0.3}) {
    Block b(slope, 0.0);
    b.mu = mu;
    b.slide = -1;  // down the slope: against the tangent
    const double h = 1e-5;
    for (int i = 0; i < 20000; ++i) b.step(h);  // 0.2 s
    const double v = b.foot_slide_speed();
    EXPECT_NEAR(v, -g * (std::sin(a) - mu * std::cos(a)) * 0.2, 2e-3 * std::abs(v)) << mu;
  }
  // standing still on the slope with the foot pinned, the ground holds the weight: resolved on
  // the slope's normal and tangent, the friction it needs is tan a
  Block b(slope, 0.0);
  const double h = 1e-4;
  Vec2 grf = Vec2::Zero();
  for (int i = 0; i < 5000; ++i) {  // 0.5 s: the hold's transient dies out
    auto pinned = [&](const VecQ& qq, const VecQ& vv, Vec2* f) {
      VecQ tau = VecQ::Zero();
      for (int k = kPitch; k < kDof; ++k) tau[k] = -1e6 * (qq[k] - b.q0[k]) - 2e4 * vv[k];
      const Trig trig(qq);
      const Accel acc = solve_dynamics(mass_matrix(b.model, qq, trig), qq, vv,
                                       tau - bias_forces(b.model, qq, vv, trig), trig, b.leg);
      if (f != nullptr) *f = acc.grf;
      return acc.qdd;
    };
    const VecQ k1v = pinned(b.q, b.qd, &grf), k1q = b.qd;
    const VecQ k2q = b.qd + 0.5 * h * k1v, k2v = pinned(b.q + 0.5 * h * k1q, k2q, nullptr);
    const VecQ k3q = b.qd + 0.5 * h * k2v, k3v = pinned(b.q + 0.5 * h * k2q, k3q, nullptr);
    const VecQ k4q = b.qd + h * k3v, k4v = pinned(b.q + h * k3q, k4q, nullptr);
    b.q += (h / 6.0) * (k1q + 2.0 * k2q + 2.0 * k3q + k4q);
    b.qd += (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
  }
  const double weight = b.model.weight();
  EXPECT_NEAR(grf.x(), 0.0, 1e-6 * weight);
  EXPECT_NEAR(grf.y(), weight, 1e-6 * weight);
  EXPECT_NEAR(b.t.dot(grf) / b.n.dot(grf), std::tan(a), 1e-6);  // up the slope
  EXPECT_NEAR(b.n.dot(grf), weight * std::cos(a), 1e-6 * weight);
}

TEST(Terrain, AProfileIsValidatedNamingTheVertex) {
  auto refused = [](std::vector<Eigen::Vector2d> v, const char* what) {
    try {
      Terrain t(std::move(v));
      ADD_FAILURE() << "accepted: " << what;
    } catch (const InvalidParameter& e) {
      EXPECT_EQ(e.field(), "terrain");
      EXPECT_NE(std::string(e.what()).find(what), std::string::npos) << e.what();
    }
  };
  refused({{0.0, 0.0}}, "at least two");
  refused({{0.0, 0.0}, {-1.0, 0.0}}, "must not decrease");
  refused({{0.0, 0.0}, {1.0, 2.0}}, "45 degrees");
  refused({{0.0, 0.0}, {1.0, std::nan("")}}, "finite");
  refused({{0.0, 0.0}, {0.0, 1.0}, {1.0, 1.0}}, "riser");
  refused({{0.0, 0.0}, {1.0, 0.0}, {1.0, 0.1}, {1.0, 0.2}, {2.0, 0.2}}, "one riser");
}

TEST(Terrain, HeightsNormalsAndRisersOfAProfile) {
  const Terrain t({{0.0, 0.0}, {10.0, 1.0}, {10.0, 0.5}, {12.0, 0.5}});
  EXPECT_EQ(t.height(-5.0), 0.0);
  EXPECT_DOUBLE_EQ(t.height(5.0), 0.5);
  EXPECT_DOUBLE_EQ(t.height(10.0), 0.5);  // the tread after the riser
  EXPECT_DOUBLE_EQ(t.height(9.999), 0.9999);
  EXPECT_EQ(t.height(100.0), 0.5);
  const Eigen::Vector2d n = t.normal(t.segment(5.0));
  EXPECT_NEAR(n.x(), -0.1 / std::sqrt(1.01), 1e-15);
  EXPECT_NEAR(n.y(), 1.0 / std::sqrt(1.01), 1e-15);
  EXPECT_NEAR(n.dot(t.tangent(t.segment(5.0))), 0.0, 1e-15);
  EXPECT_TRUE(t.on_riser(10.0, 0.7, 1e-6));
  EXPECT_FALSE(t.on_riser(10.0, 1.2, 1e-6));
  EXPECT_FALSE(t.on_riser(11.0, 0.2, 1e-6));
}

TEST(Terrain, RoughGroundIsTheSameForASeedAndStaysWithinItsAmplitude) {
  RunConfig c = find_scenario("rough").config;
  const auto a = Terrain::from_config(c);
  const auto b = Terrain::from_config(c);
  ASSERT_TRUE(a && b);
  EXPECT_EQ(a->vertices(), b->vertices());
  c.terrain.seed = 2.0;
  const auto other = Terrain::from_config(c);
  EXPECT_NE(a->vertices(), other->vertices());
  double lo = 0.0, hi = 0.0;
  for (const auto& v : a->vertices()) {
    lo = std::min(lo, v.y());
    hi = std::max(hi, v.y());
  }
  EXPECT_GE(lo, -0.02);
  EXPECT_LE(hi, 0.02);
  EXPECT_LT(lo, -0.015);  // it uses its range
  EXPECT_GT(hi, 0.015);
  EXPECT_EQ(a->vertices().front().y(), 0.0);
  EXPECT_EQ(a->vertices().back().y(), 0.0);
  EXPECT_EQ(Terrain::from_config(find_scenario("steady").config), nullptr);  // flat: no profile
}

TEST(Terrain, OnAGradeEveryFootholdIsOnTheProfileWithItsNormal) {
  Simulation sim(table_one(), scenario("uphill", ControllerMode::kRegulated, kInf, 12.0));
  const Terrain* ground = sim.terrain();
  ASSERT_NE(ground, nullptr);
  const Vec2 expected_normal = Vec2(-0.05, 1.0).normalized();
  int on_grade = 0;
  run_ms(sim, 12.0, [&](const Simulation& s) {
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      if (e->type != EventType::kTouchdown) continue;
      const Vec2 anchor = s.state().anchor;
      EXPECT_NEAR(anchor.y(), ground->height(anchor.x()), 1e-12);
      if (anchor.x() > 5.01) {
        ++on_grade;
        EXPECT_NEAR((s.state().ground_normal - expected_normal).norm(), 0.0, 1e-15);
      }
    }
  });
  EXPECT_FALSE(sim.state().fallen) << to_string(sim.state().fall_reason);
  EXPECT_GT(on_grade, 20);
  // the run climbed: the hip is over a meter... of ground rise at 5 %
  EXPECT_GT(sim.state().q[kZ], ground->height(sim.state().q[kX]) + 0.5);
}

TEST(Terrain, TheRegulatedRunSurvivesTheGroundScenarios) {
  for (const char* name : {"uphill", "step-down", "rough"}) {
    Simulation sim(table_one(), scenario(name, ControllerMode::kRegulated, 0.8, 30.0));
    run_ms(sim, 30.0, [](const Simulation&) {});
    EXPECT_FALSE(sim.state().fallen) << name << ": " << to_string(sim.state().fall_reason);
    EXPECT_NEAR(sim.mean_speed(), 3.0, 0.1) << name;
  }
}

TEST(Friction, InfiniteAndHugeFiniteFrictionGiveTheSameRunBitForBit) {
  Simulation a(table_one(), scenario("steady", ControllerMode::kRegulated, kInf, 5.0));
  Simulation b(table_one(), scenario("steady", ControllerMode::kRegulated, 1e12, 5.0));
  run_ms(a, 5.0, [](const Simulation&) {});
  run_ms(b, 5.0, [](const Simulation&) {});
  for (int k = 0; k < kDof; ++k) {
    EXPECT_EQ(a.state().q[k], b.state().q[k]);
    EXPECT_EQ(a.state().qd[k], b.state().qd[k]);
  }
  EXPECT_EQ(a.step_count(), b.step_count());
}

TEST(Friction, AFootOnIceSlidesAwayAndTheRunSaysSo) {
  Simulation sim(table_one(), scenario("steady", ControllerMode::kPaper, 0.1, 5.0));
  run_ms(sim, 5.0, [](const Simulation&) {});
  ASSERT_TRUE(sim.state().fallen);
  EXPECT_EQ(sim.state().fall_reason, FallReason::kFootSlid);
  EXPECT_STREQ(to_string(FallReason::kFootSlid), "foot_slid");
}

TEST(Friction, ALiveChangeOfMuTakesEffectAndTheGroundIsFixed) {
  Simulation sim(table_one(), scenario("steady", ControllerMode::kRegulated, kInf, 8.0));
  run_ms(sim, 2.0, [](const Simulation&) {});
  EXPECT_EQ(sim.friction_loss(), 0.0);
  sim.set_param("friction_coefficient", 0.2);
  int slips = 0;
  run_ms(sim, 8.0, [&](const Simulation& s) {
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      slips += e->type == EventType::kSlipStart;
    }
  });
  EXPECT_GT(slips, 3);
  EXPECT_THROW(sim.set_param("terrain", "rough"), NotLive);
  EXPECT_THROW(sim.set_param("terrain_grade", 0.1), NotLive);
}

TEST(Friction, BadValuesAreRefusedNamingTheRange) {
  RunConfig c;
  const Model m;
  try {
    set_param(c, m, "friction_coefficient", 0.01);
    ADD_FAILURE();
  } catch (const InvalidParameter& e) {
    EXPECT_EQ(e.field(), "friction_coefficient");
    EXPECT_NE(std::string(e.what()).find("[0.05, inf]"), std::string::npos) << e.what();
  }
  EXPECT_THROW(set_param(c, m, "friction_coefficient", std::nan("")), InvalidParameter);
  EXPECT_THROW(set_param(c, m, "friction_coefficient", -kInf), InvalidParameter);
  EXPECT_THROW(set_param(c, m, "max_slip", kInf), InvalidParameter);
  set_param(c, m, "friction_coefficient", std::string_view("0.7"));
  EXPECT_EQ(c.control.friction_coefficient, 0.7);
  set_param(c, m, "friction_coefficient", std::string_view("inf"));
  EXPECT_TRUE(std::isinf(c.control.friction_coefficient));
  EXPECT_EQ(get_param_text(c, "friction_coefficient"), "inf");
  EXPECT_THROW(set_param(c, m, "terrain_seed", 1.5), InvalidParameter);
  EXPECT_THROW(set_param(c, m, "terrain_grade", 0.6), InvalidParameter);
  EXPECT_THROW(set_param(c, m, "terrain", std::string_view("lava")), InvalidParameter);
}

TEST(Terrain, AFootThatMeetsAStepsFaceTrips) {
  // a 30 cm step up at x = 3 m: too high for the swing, the landing foot strikes its face
  RunConfig c = scenario("steady", ControllerMode::kRegulated, kInf, 10.0);
  c.terrain.kind = TerrainKind::kStep;
  c.terrain.start = 3.0;
  c.terrain.step = 0.3;
  Simulation sim(table_one(), c);
  run_ms(sim, 10.0, [](const Simulation&) {});
  ASSERT_TRUE(sim.state().fallen);
  EXPECT_TRUE(sim.state().fall_reason == FallReason::kTripped ||
              sim.state().fall_reason == FallReason::kSwingFootGround)
      << to_string(sim.state().fall_reason);
  EXPECT_LT(sim.state().q[kX], 3.5);
}

}  // namespace
}  // namespace biped
