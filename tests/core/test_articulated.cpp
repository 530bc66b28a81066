// The articulated model in a run, checked against the laws: energy balance over whole runs,
// the stance foot fixed, impacts that never add energy, the knee limit that never pulls, the CM
// on gravity's parabola in flight; its parameters refused with the key named.

#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "biped/articulated.hpp"
#include "biped/controller.hpp"
#include "biped/scenario.hpp"
#include "biped/simulation.hpp"
#include "run_ms.hpp"

namespace biped {
namespace {

using test::run_ms;

std::shared_ptr<const Model> table_one() { return std::make_shared<const Model>(); }

RunConfig articulated(ControllerMode mode, KneeActuation knee, double duration) {
  RunConfig c = find_scenario("steady").config;
  c.model = ModelKind::kArticulated;
  c.knee_actuation = knee;
  c.control.mode = mode;
  c.duration = duration;
  return c;
}

// the torque the limit of a held knee exerts at the simulation's state, computed again from
// the public pieces (the controller, the joint forces, the constrained dynamics)
double knee_limit_torque(const Simulation& sim, int knee) {
  const ArticulatedModel& a = *sim.articulated();
  const State& s = sim.state();
  const ArticulatedPose pose = articulated_pose(a, s.q, s.qd);
  const Actuation u = control(sim.model(), sim.config().control, s.memory, s.t, pose.q_virtual, pose.qd_virtual);
  const VecQ tau = articulated_joint_forces(a, sim.config(), pose, u, s.q, s.qd, s.memory.stance_leg, s.knee_motor);
  ArticulatedContacts c;
  c.stance_leg = s.phase == Phase::kStance ? s.memory.stance_leg : -1;
  c.trailing_leg = s.phase == Phase::kFlight ? s.trailing_leg : -1;
  c.knee_held[0] = s.knee_held[0];
  c.knee_held[1] = s.knee_held[1];
  return articulated_dynamics(a, pose.k, tau, c).knee_limit_torque[knee];
}

TEST(ArticulatedParams, RefusesWhatItCannotRunNamingTheKey) {
  const Model model;
  RunConfig c = articulated(ControllerMode::kRegulated, KneeActuation::kTorque, 5.0);
  auto field_of = [&](const char* key, const char* value) {
    RunConfig trial = c;
    try {
      set_param(trial, model, key, value);
    } catch (const InvalidParameter& e) {
      return e.field();
    }
    return std::string("accepted");
  };
  EXPECT_EQ(field_of("friction_coefficient", "0.8"), "friction_coefficient");
  EXPECT_EQ(field_of("terrain", "step"), "terrain");
  EXPECT_EQ(field_of("knee_actuation", "hydraulic"), "knee_actuation");
  EXPECT_EQ(field_of("model", "spring_mass"), "model");
  EXPECT_EQ(field_of("series_stiffness", "0"), "series_stiffness");
  EXPECT_EQ(field_of("series_damping", "-1"), "series_damping");
  EXPECT_EQ(field_of("knee_spring_stiffness", "nan"), "knee_spring_stiffness");
  EXPECT_EQ(field_of("knee_spring_rest_angle", "3"), "knee_spring_rest_angle");
  EXPECT_EQ(field_of("knee_actuation", "passive_spring"), "accepted");
  // and a telescoping run with finite friction selecting the articulated model
  RunConfig slippery = find_scenario("steady").config;
  set_param(slippery, model, "friction_coefficient", "0.8");
  try {
    set_param(slippery, model, "model", "articulated");
    FAIL() << "accepted";
  } catch (const InvalidParameter& e) {
    EXPECT_EQ(e.field(), "friction_coefficient");
  }
  // fixed at start
  Simulation sim(table_one(), c);
  EXPECT_THROW(sim.set_param("model", "telescoping"), NotLive);
  EXPECT_THROW(sim.set_param("knee_actuation", "torque"), NotLive);
  EXPECT_THROW(sim.set_param("series_stiffness", 500.0), NotLive);
  // every key is in the registry with its unit
  for (const char* key : {"model", "knee_actuation", "series_stiffness", "series_damping", "knee_spring_stiffness",
                          "knee_spring_damping", "knee_spring_rest_angle"}) {
    const ParamSpec* spec = find_param(key);
    ASSERT_NE(spec, nullptr) << key;
    EXPECT_FALSE(spec->live) << key;
    EXPECT_FALSE(spec->description.empty()) << key;
    if (spec->kind == ParamKind::kNumber) {
      EXPECT_FALSE(spec->unit.empty()) << key;
    }
  }
}

TEST(ArticulatedRun, StartsWithTheVirtualLegsTheControllerCommands) {
  const RunConfig c = articulated(ControllerMode::kRegulated, KneeActuation::kTorque, 1.0);
  Simulation sim(table_one(), c);
  const Frame f = sim.frame();
  EXPECT_TRUE(f.has_knees);
  EXPECT_NEAR(f.leg_angle[0], c.control.touchdown_angle, 1e-12);
  EXPECT_NEAR(f.leg_angle[1], -c.control.touchdown_angle, 1e-12);
  EXPECT_NEAR(f.leg_length[0], c.control.touchdown_length, 1e-12);
  EXPECT_NEAR(f.leg_length[1], c.control.retract_length, 1e-12);
  EXPECT_NEAR((f.foot[0] - f.hip).norm(), c.control.touchdown_length, 1e-12);
  // the same mass as the telescoping model
  EXPECT_NEAR(sim.articulated()->tree.total_mass(), sim.model().total_mass(), 1e-12);
}

struct Case {
  ControllerMode mode;
  KneeActuation knee;
};

std::string case_name(const ::testing::TestParamInfo<Case>& info) {
  const char* knee[] = {"Torque", "SeriesElastic", "PassiveSpring"};
  return std::string(info.param.mode == ControllerMode::kPaper ? "Paper" : "Regulated") +
         knee[static_cast<int>(info.param.knee)];
}

class ArticulatedLaws : public ::testing::TestWithParam<Case> {};

// Over a whole run (to its fall, if it falls, or 4 s), E(t) - E(0) = actuator work - impact
// losses at every millisecond. Dormand-Prince at rtol 1e-11: the work integral and the state
// are integrated together to about 1e-9 relative; the projections onto the constraints after
// each step remove velocity components of order the integrator's error (rtol times the
// velocity), whose energy is second order in it. The bound 1e-6 of the run's energy (about
// 1 kJ: 1 mJ) leaves three orders of magnitude to what the telescoping core shows (6e-9 J).
TEST_P(ArticulatedLaws, EnergyChangeIsActuatorWorkMinusImpactLosses) {
  RunConfig c = articulated(GetParam().mode, GetParam().knee, 4.0);
  c.integrator = IntegratorKind::kDopri5;
  c.dt = 0.01;
  c.rtol = 1e-11;
  c.atol = 1e-13;
  Simulation sim(table_one(), c);
  const double e0 = sim.energy();
  double worst = 0.0;
  int touchdowns = 0;
  run_ms(sim, 4.0, [&](const Simulation& s) {
    const double balance = s.energy() - e0 - (s.state().actuator_work - s.state().impact_loss);
    worst = std::max(worst, std::abs(balance));
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      if (e->type != EventType::kTouchdown) continue;
      ++touchdowns;
      EXPECT_GE(e->step.impact_loss, 0.0);
    }
  });
  EXPECT_GT(touchdowns, 0);
  EXPECT_GE(sim.state().impact_loss, 0.0);
  EXPECT_LT(worst / e0, 1e-6) << "worst imbalance " << worst << " J over " << sim.state().t << " s";
}

// The stance foot stays where it landed, and a held knee stays on its limit and is never pulled.
TEST_P(ArticulatedLaws, FootFixedInStanceAndTheKneeLimitNeverPulls) {
  const RunConfig c = articulated(GetParam().mode, GetParam().knee, 4.0);
  Simulation sim(table_one(), c);
  const double limit = sim.articulated()->leg.min_knee_flexion;
  double drift = 0.0, least_flexion = 1.0, least_torque = 1e300;
  int stance_samples = 0, held_samples = 0;
  run_ms(sim, 4.0, [&](const Simulation& s) {
    const State& st = s.state();
    if (s.done()) return;
    for (int i = 0; i < 2; ++i) {
      least_flexion = std::min(least_flexion, st.q[tree_leg_index(i)] - limit);
      if (st.knee_held[i]) {
        least_torque = std::min(least_torque, knee_limit_torque(s, i));
        ++held_samples;
      }
    }
    if (st.phase != Phase::kStance) return;
    drift = std::max(drift, (s.frame().foot[st.memory.stance_leg] - st.anchor).norm());
    ++stance_samples;
  });
  EXPECT_LT(drift, 1e-9);
  EXPECT_GT(least_flexion, -1e-9) << "a knee passed its limit";
  if (held_samples > 0) {
    EXPECT_GT(least_torque, -1e-6) << "the limit pulled";
  }
  if (stance_samples == 0) GTEST_LOG_(INFO) << "no stance before the run ended";
}

INSTANTIATE_TEST_SUITE_P(SchemesAndModes, ArticulatedLaws,
                         ::testing::Values(Case{ControllerMode::kRegulated, KneeActuation::kTorque},
                                           Case{ControllerMode::kRegulated, KneeActuation::kSeriesElastic},
                                           Case{ControllerMode::kRegulated, KneeActuation::kPassiveSpring},
                                           Case{ControllerMode::kPaper, KneeActuation::kTorque},
                                           Case{ControllerMode::kPaper, KneeActuation::kSeriesElastic},
                                           Case{ControllerMode::kPaper, KneeActuation::kPassiveSpring}),
                         case_name);

TEST(ArticulatedLawsInFlight, CmParabolaAndAngularMomentum) {
  // high enough that no foot reaches the ground for 0.3 s, the controller swinging the legs and
  // the knees meeting their limits (internal impulses change neither)
  RunConfig c = articulated(ControllerMode::kRegulated, KneeActuation::kTorque, 0.3);
  c.initial_height = 1.6;
  c.integrator = IntegratorKind::kDopri5;
  c.dt = 0.01;
  c.rtol = 1e-12;
  c.atol = 1e-14;
  Simulation sim(table_one(), c);
  const ArticulatedModel& a = *sim.articulated();
  auto momentum = [&](const Simulation& s) {
    return angular_momentum_about_cm(a.tree, forward_kinematics(a.tree, TreeVec(s.state().q), TreeVec(s.state().qd)));
  };
  const Vec2 c0 = sim.cm_now(), v0 = sim.cm_velocity_now();
  const double l0 = momentum(sim);
  double worst_position = 0.0, worst_momentum = 0.0;
  run_ms(sim, 0.3, [&](const Simulation& s) {
    const double t = s.state().t;
    const Vec2 expected = c0 + v0 * t + Vec2(0.0, -0.5 * 9.81 * t * t);
    worst_position = std::max(worst_position, (s.cm_now() - expected).norm());
    worst_momentum = std::max(worst_momentum, std::abs(momentum(s) - l0));
  });
  ASSERT_EQ(sim.step_count(), 0);
  EXPECT_LT(worst_position, 1e-9);
  EXPECT_LT(worst_momentum, 1e-8);
}

TEST(ArticulatedImpacts, NeverAddEnergyAndOnlyPush) {
  const Model model;
  const ArticulatedModel a(model);
  std::mt19937_64 rng(19);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  int sticks = 0, scuffs = 0, knee_stops = 0;
  for (int trial = 0; trial < 2000; ++trial) {
    VecQ q, qd;
    q << u(rng), 1.0, 0.2 * u(rng), 0.6 * u(rng), 0.6 * u(rng), 0.06 + 1.2 * (0.5 + 0.5 * u(rng)),
        0.06 + 1.2 * (0.5 + 0.5 * u(rng));
    for (int i = 0; i < kDof; ++i) qd[i] = 3.0 * u(rng);
    ArticulatedContacts c;
    const int kind = trial % 3;
    int landing = -1, knee = -1;
    if (kind == 0) landing = trial % 2;
    if (kind == 1) knee = trial % 2;
    if (kind == 2) {
      c.stance_leg = trial % 2;
      knee = 1 - c.stance_leg;
    }
    if (knee >= 0) {
      q[tree_leg_index(knee)] = a.leg.min_knee_flexion;
      qd[tree_leg_index(knee)] = -std::abs(qd[tree_leg_index(knee)]);
    }
    const TreeKinematics before = forward_kinematics(a.tree, TreeVec(q), TreeVec(qd));
    const ArticulatedImpact impact = articulated_impact(a, q, qd, c, landing, knee);
    const TreeKinematics after = forward_kinematics(a.tree, TreeVec(q), TreeVec(impact.qd_plus));
    const double loss = kinetic_energy(a.tree, before) - kinetic_energy(a.tree, after);
    EXPECT_GE(impact.energy_loss, -1e-9);
    EXPECT_NEAR(loss, impact.energy_loss, 1e-9 * (1.0 + kinetic_energy(a.tree, before)));
    if (landing >= 0) {
      const Eigen::Vector2d v = point_velocity(a.tree, after, a.foot[landing]);
      if (impact.sticks) {
        ++sticks;
        EXPECT_GE(impact.impulse.y(), 0.0);
        EXPECT_LT(v.norm(), 1e-9);
      } else {
        ++scuffs;
        EXPECT_LT(std::abs(v.x()), 1e-9);  // its slide stopped
        EXPECT_GT(v.y(), -1e-9);           // and it leaves the ground
      }
    }
    if (knee >= 0) {
      ++knee_stops;
      EXPECT_LT(std::abs(impact.qd_plus[tree_leg_index(knee)]), 1e-9);
    }
  }
  EXPECT_GT(sticks, 0);
  EXPECT_GT(scuffs, 0);
  EXPECT_GT(knee_stops, 0);
}

TEST(ArticulatedKneeLimit, HoldsWhilePushedAndWouldPullWhenDrawnAway) {
  const Model model;
  const ArticulatedModel a(model);
  VecQ q, qd = VecQ::Zero();
  q << 0.0, 1.5, 0.0, 0.2, -0.2, a.leg.min_knee_flexion, 1.0;
  ArticulatedContacts c;
  c.knee_held[0] = true;
  const TreeKinematics k = forward_kinematics(a.tree, TreeVec(q), TreeVec(qd));
  VecQ tau = VecQ::Zero();
  tau[tree_leg_index(0)] = -50.0;  // extending: into the limit
  const ArticulatedAccel pushed = articulated_dynamics(a, k, tau, c);
  EXPECT_GT(pushed.knee_limit_torque[0], 0.0);
  EXPECT_NEAR(pushed.qdd[tree_leg_index(0)], 0.0, 1e-9);
  tau[tree_leg_index(0)] = 50.0;  // flexing: away from it
  const ArticulatedAccel drawn = articulated_dynamics(a, k, tau, c);
  EXPECT_LT(drawn.knee_limit_torque[0], 0.0);  // the run releases such a knee
  c.knee_held[0] = false;
  EXPECT_GT(articulated_dynamics(a, k, tau, c).qdd[tree_leg_index(0)], 0.0);
}

// The articulated settings (docs/model.md): the free legs' length servo stiffer, since along the
// virtual leg it acts through the knee (its stiffness about the knee is length_kp (dl/dknee)^2,
// 0.005 m^2/rad^2 of it at the nominal flexion), and the landing leg a little shorter than the
// straight leg's 0.812 m so that rule 3's release at l0 + delta l stays within reach.
RunConfig articulated_settings(RunConfig c) {
  c.control.length_kp = 20000.0;
  c.control.length_kd = 600.0;
  c.control.touchdown_length = 0.78;
  return c;
}

TEST(ArticulatedRunning, TorqueSchemeRegulatedHoldsThreeMetresASecondForAMinute) {
  const RunConfig c = articulated_settings(articulated(ControllerMode::kRegulated, KneeActuation::kTorque, 60.0));
  Simulation sim(table_one(), c);
  double worst_grf_angle = 0.0;
  run_ms(sim, 60.0, [&](const Simulation& s) {
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      if (e->type == EventType::kLiftoff && e->step.index >= 10) {
        worst_grf_angle = std::max(worst_grf_angle, e->step.max_grf_leg_angle);
      }
    }
  });
  ASSERT_FALSE(sim.state().fallen) << to_string(sim.state().fall_reason) << " at " << sim.state().fall_time;
  EXPECT_NEAR(sim.mean_speed(10.0), 3.0, 0.06);
  EXPECT_GT(sim.step_count(), 150);
  // Section II: the ground force stays near the virtual leg's axis (it is not exactly on it:
  // the legs' segments have mass and the hip carries the torso's torque)
  EXPECT_LT(worst_grf_angle, 0.35);
}

TEST(ArticulatedRun, TheSameRequestGivesTheSameTrajectory) {
  const RunConfig c = articulated(ControllerMode::kRegulated, KneeActuation::kTorque, 2.0);
  Simulation one(table_one(), c), two(table_one(), c);
  run_ms(one, 2.0, [](const Simulation&) {});
  for (int k = 1; k <= 400; ++k) two.advance_to(k * 0.005);
  EXPECT_EQ(one.state().q, two.state().q);
  EXPECT_EQ(one.state().qd, two.state().qd);
}

}  // namespace
}  // namespace biped
