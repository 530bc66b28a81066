// Whole-run properties of the Simulation: the pinned foot, energy bookkeeping, event location,
// determinism, falls, and the integrators agreeing with each other.

#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/simulation.hpp"
#include "run_ms.hpp"

namespace biped {
namespace {

std::shared_ptr<const Model> table_one() { return std::make_shared<const Model>(); }

RunConfig regulated(double duration) {
  RunConfig c = find_scenario("steady").config;
  c.control.mode = ControllerMode::kRegulated;
  c.duration = duration;
  return c;
}

using test::run_ms;

TEST(Simulation, StanceFootStaysWhereItLanded) {
  Simulation sim(table_one(), regulated(6.0));
  int stance_samples = 0;
  double worst = 0.0;
  run_ms(sim, 6.0, [&](const Simulation& s) {
    if (s.state().phase != Phase::kStance) return;
    const Vec2 foot = foot_position(s.state().q, s.state().memory.stance_leg);
    worst = std::max(worst, (foot - s.state().anchor).norm());
    ++stance_samples;
  });
  EXPECT_FALSE(sim.state().fallen);
  EXPECT_GT(stance_samples, 1000);
  EXPECT_LT(worst, 1e-9);
}

class EnergyBalance : public ::testing::TestWithParam<IntegratorKind> {};

TEST_P(EnergyBalance, EnergyChangeIsActuatorWorkMinusImpactLosses) {
  RunConfig c = regulated(8.0);
  c.integrator = GetParam();
  // RK4's own truncation error in the work integral is ~1e-5 of the energy at 1 ms; at 0.25 ms
  // it is below 1e-6
  c.dt = 0.00025;
  if (c.integrator == IntegratorKind::kDopri5) {
    c.dt = 0.01;
    c.rtol = 1e-11;
    c.atol = 1e-13;
  }
  Simulation sim(table_one(), c);
  const double e0 = sim.energy();
  double worst = 0.0;
  run_ms(sim, 8.0, [&](const Simulation& s) {
    const double balance = s.energy() - e0 - (s.state().actuator_work - s.state().impact_loss);
    worst = std::max(worst, std::abs(balance));
  });
  EXPECT_FALSE(sim.state().fallen);
  EXPECT_GT(sim.state().impact_loss, 10.0);   // impacts really happened
  EXPECT_GT(std::abs(sim.state().actuator_work), 10.0);
  // relative to the run's mechanical energy (about 1 kJ)
  EXPECT_LT(worst / e0, 1e-6) << "worst imbalance " << worst << " J";
}

INSTANTIATE_TEST_SUITE_P(BothIntegrators, EnergyBalance,
                         ::testing::Values(IntegratorKind::kRk4, IntegratorKind::kDopri5));

TEST(Simulation, FlightWithoutContactFollowsTheParabola) {
  // started high enough that no foot reaches the ground for 0.3 s, with the controller active
  RunConfig c = regulated(0.3);
  c.initial_height = 1.5;
  Simulation sim(table_one(), c);
  const Vec2 c0 = cm_position(sim.model(), sim.state().q);
  const Vec2 v0 = cm_velocity(sim.model(), sim.state().q, sim.state().qd);
  run_ms(sim, 0.3, [](const Simulation&) {});
  ASSERT_EQ(sim.step_count(), 0);
  const double t = sim.state().t;
  const Vec2 expected = c0 + v0 * t + Vec2(0.0, -0.5 * 9.81 * t * t);
  EXPECT_LT((cm_position(sim.model(), sim.state().q) - expected).norm(), 1e-9);
}

TEST(Simulation, TouchdownIsLocatedInTimeNotOnTheGrid) {
  Simulation sim(table_one(), regulated(1.0));
  std::vector<double> touchdowns;
  run_ms(sim, 1.0, [&](const Simulation& s) {
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      if (e->type == EventType::kTouchdown) touchdowns.push_back(e->t);
    }
  });
  ASSERT_GE(touchdowns.size(), 2u);
  for (double t : touchdowns) {
    const double off_grid = std::abs(t * 1000.0 - std::round(t * 1000.0));
    EXPECT_GT(off_grid, 1e-6) << t;
  }
  // and agrees with the adaptive integrator at tight tolerance
  RunConfig c = regulated(1.0);
  c.integrator = IntegratorKind::kDopri5;
  c.dt = 0.01;
  c.rtol = 1e-12;
  c.atol = 1e-14;
  Simulation ref(table_one(), c);
  std::vector<double> ref_touchdowns;
  run_ms(ref, 1.0, [&](const Simulation& s) {
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      if (e->type == EventType::kTouchdown) ref_touchdowns.push_back(e->t);
    }
  });
  ASSERT_EQ(touchdowns.size(), ref_touchdowns.size());
  for (size_t i = 0; i < touchdowns.size(); ++i) {
    EXPECT_NEAR(touchdowns[i], ref_touchdowns[i], 1e-6) << i;
  }
}

TEST(Simulation, FixedStepAgreesWithTightAdaptiveAfterTwentySeconds) {
  Simulation fast(table_one(), regulated(20.0));
  run_ms(fast, 20.0, [](const Simulation&) {});
  RunConfig c = regulated(20.0);
  c.integrator = IntegratorKind::kDopri5;
  c.dt = 0.01;
  c.rtol = 1e-12;
  c.atol = 1e-14;
  Simulation ref(table_one(), c);
  run_ms(ref, 20.0, [](const Simulation&) {});
  ASSERT_FALSE(fast.state().fallen);
  ASSERT_FALSE(ref.state().fallen);
  const Vec2 d = cm_position(fast.model(), fast.state().q) - cm_position(ref.model(), ref.state().q);
  EXPECT_LT(d.norm(), 1e-3) << d.transpose();
}

std::vector<double> trajectory(double chunk_ms, int runs_interleaved) {
  // runs several identical simulations interleaved, as a server would, and returns the first
  std::vector<std::unique_ptr<Simulation>> sims;
  for (int i = 0; i < runs_interleaved; ++i) {
    sims.push_back(std::make_unique<Simulation>(table_one(), regulated(5.0)));
  }
  std::vector<double> out;
  for (long k = 1; static_cast<double>(k) * chunk_ms * 1e-3 <= 5.0 + 1e-12; ++k) {
    for (auto& s : sims) s->advance_to(static_cast<double>(k) * chunk_ms * 1e-3);
    const State& st = sims.front()->state();
    for (int i = 0; i < kDof; ++i) {
      out.push_back(st.q[i]);
      out.push_back(st.qd[i]);
    }
  }
  return out;
}

TEST(Simulation, SameRequestGivesTheSameTrajectoryBitForBit) {
  const std::vector<double> a = trajectory(1.0, 1);
  const std::vector<double> b = trajectory(1.0, 5);
  ASSERT_EQ(a.size(), b.size());
  EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(double)));
}

TEST(Simulation, FixedStepResultDoesNotDependOnHowTheCallerChunksTime) {
  // RK4 keeps its grid, so advancing 10 ms at a time lands on the same states
  const std::vector<double> per_ms = trajectory(1.0, 1);
  const std::vector<double> per_10ms = trajectory(10.0, 1);
  ASSERT_EQ(per_ms.size(), 10 * per_10ms.size());
  for (size_t k = 0; k < per_10ms.size() / (2 * kDof); ++k) {
    EXPECT_EQ(0, std::memcmp(&per_10ms[k * 2 * kDof], &per_ms[(10 * k + 9) * 2 * kDof],
                             2 * kDof * sizeof(double)))
        << "at chunk " << k;
  }
}

TEST(Simulation, DenseOutputDoesNotDependOnHowTheCallerChunksTime) {
  // a 4 ms step serves 1 ms targets from its dense output: chunks of 1, 3 and 7 ms (targets on
  // and off the step grid) meet the same states bit for bit, states inside steps included
  for (const ControllerMode mode : {ControllerMode::kRegulated, ControllerMode::kPaper}) {
    RunConfig c = regulated(2.0);
    c.control.mode = mode;
    c.dt = 0.004;
    Simulation one(table_one(), c), three(table_one(), c), seven(table_one(), c);
    for (int k = 1; k <= 2000 && !one.done(); ++k) {
      one.advance_to(k * 1e-3);
      if (k % 3 == 0) {
        three.advance_to(k * 1e-3);
        EXPECT_EQ(one.state().q, three.state().q) << k;
        EXPECT_EQ(one.state().qd, three.state().qd) << k;
      }
      if (k % 7 == 0) {
        seven.advance_to(k * 1e-3);
        EXPECT_EQ(one.state().q, seven.state().q) << k;
        EXPECT_EQ(one.state().qd, seven.state().qd) << k;
        EXPECT_EQ(one.step_count(), seven.step_count()) << k;
        EXPECT_EQ(one.mean_speed(1.0), seven.mean_speed(1.0)) << k;
      }
    }
    EXPECT_FALSE(one.state().fallen);
  }
}

TEST(Simulation, AStepLongerThanTheTickIsNotShortenedByIt) {
  // RK4 at 4 ms on the 1 ms output grid: four evaluations per step and a few per event, not
  // the four per tick a step cut at every tick would cost
  RunConfig c = regulated(4.0);
  c.dt = 0.004;
  Simulation sim(table_one(), c);
  run_ms(sim, 4.0, [](const Simulation&) {});
  ASSERT_FALSE(sim.state().fallen);
  EXPECT_LT(static_cast<double>(sim.evaluations()) / 4.0, 1600.0);
}

TEST(Simulation, StatesShownInsideAStanceStepHoldTheConstraint) {
  // the dense output's states in stance are put back on the pinned foot, position and velocity
  RunConfig c = regulated(3.0);
  c.dt = 0.004;
  Simulation sim(table_one(), c);
  double drift = 0.0, foot_speed = 0.0;
  int shown = 0;
  run_ms(sim, 3.0, [&](const Simulation& s) {
    const State& st = s.state();
    if (s.done() || st.phase != Phase::kStance) return;
    const int leg = st.memory.stance_leg;
    drift = std::max(drift, (foot_position(st.q, leg) - st.anchor).norm());
    foot_speed = std::max(foot_speed, foot_velocity(st.q, st.qd, leg).norm());
    ++shown;
  });
  ASSERT_GT(shown, 100);
  EXPECT_LT(drift, 1e-12);
  EXPECT_LT(foot_speed, 1e-10);
}

// A fork (a copy of a run mid-way, how the server copies the demo for a visitor) goes on exactly
// as the run it copies, and a replay of its spec and change log reproduces its past and present.
TEST(Simulation, AForkGoesOnExactlyAsTheRunItCopies) {
  const Scenario& steady = find_scenario("steady");
  const RunSpec spec = make_run_spec(steady, regulated(0.0));
  biped::Run original(table_one(), spec);
  for (int k = 0; k < 1500; ++k) original.tick();
  original.change({{"stance_force", false, "", 1480.0}});
  for (int k = 0; k < 700; ++k) original.tick();
  biped::Run copy(original);
  ASSERT_EQ(copy.tick_index(), original.tick_index());
  ASSERT_EQ(copy.changes().size(), 1u);
  for (int k = 0; k < 2300; ++k) {
    if (k == 900) {
      original.change({{"leg_extension", false, "", 0.012}});
      copy.change({{"leg_extension", false, "", 0.012}});
    }
    original.tick();
    copy.tick();
    const State& a = original.sim().state();
    const State& b = copy.sim().state();
    ASSERT_EQ(0, std::memcmp(a.q.data(), b.q.data(), sizeof(double) * kDof)) << "tick " << copy.tick_index();
    ASSERT_EQ(0, std::memcmp(a.qd.data(), b.qd.data(), sizeof(double) * kDof)) << "tick " << copy.tick_index();
  }
  EXPECT_EQ(copy.sim().step_count(), original.sim().step_count());
  EXPECT_GT(copy.sim().step_count(), 10);
  biped::Run replayed(table_one(), spec, copy.changes());
  while (replayed.tick_index() < copy.tick_index()) replayed.tick();
  const State& a = replayed.sim().state();
  const State& b = copy.sim().state();
  EXPECT_EQ(0, std::memcmp(a.q.data(), b.q.data(), sizeof(double) * kDof));
  EXPECT_EQ(0, std::memcmp(a.qd.data(), b.qd.data(), sizeof(double) * kDof));
}

TEST(Simulation, LiveParameterChangeTakesEffectAtTheReportedTime) {
  Simulation sim(table_one(), regulated(6.0));
  run_ms(sim, 3.0, [](const Simulation&) {});
  const double t_effect = sim.set_param("stance_force", 1600.0);
  EXPECT_DOUBLE_EQ(t_effect, sim.state().t);
  double first_r = 0.0;
  run_ms(sim, 6.0, [&](const Simulation& s) {
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      if (e->type == EventType::kTouchdown && first_r == 0.0) {
        EXPECT_GT(e->t, t_effect);
        first_r = e->step.R;
      }
    }
  });
  EXPECT_EQ(first_r, 1600.0);
}

TEST(Simulation, RefusedLiveChangeLeavesTheRunUntouched) {
  Simulation sim(table_one(), regulated(2.0));
  run_ms(sim, 0.5, [](const Simulation&) {});
  const RunConfig before = sim.config();
  EXPECT_THROW(sim.set_param("stance_force", 500.0), InvalidParameter);  // below m g
  EXPECT_THROW(sim.set_param("stance_force", std::nan("")), InvalidParameter);
  EXPECT_THROW(sim.set_param("integrator", "dopri5"), InvalidParameter);  // fixed at start
  EXPECT_THROW(sim.set_param("no_such_key", 1.0), InvalidParameter);
  EXPECT_EQ(sim.config().control.stance_force, before.control.stance_force);
  EXPECT_EQ(sim.config().integrator, before.integrator);
}

TEST(Simulation, AFallEndsTheRunWithItsReason) {
  RunConfig c = regulated(5.0);
  c.control.torso_kp = 0.0;  // nothing holds the torso up
  c.control.torso_kd = 0.0;
  c.max_pitch = 0.1;
  Simulation sim(table_one(), c);
  bool saw_fall = false;
  run_ms(sim, 5.0, [&](const Simulation& s) {
    for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
      if (e->type == EventType::kFall) saw_fall = true;
    }
  });
  EXPECT_TRUE(sim.state().fallen);
  EXPECT_TRUE(saw_fall);
  EXPECT_NE(sim.state().fall_reason, FallReason::kNone);
  EXPECT_LT(sim.state().fall_time, 5.0);
  // located: the fall happens at the event, not at the end of a millisecond
  const double t = sim.state().fall_time;
  EXPECT_GT(std::abs(t * 1000.0 - std::round(t * 1000.0)), 1e-9);
}

TEST(Simulation, ALandingThatCanOnlyScuffEndsInsteadOfHanging) {
  // without swing-back the foot meets the ground moving forward: every contact scuffs. Whether
  // the cascade ends by the foot chattering on the ground or by the hip sinking depends on the
  // last bits of the state, so a spread of start speeds is run: each must end by a fall (none
  // hangs), and the chatter guard must be what ends some of them.
  int chattered = 0;
  for (const double v : {2.8, 2.9, 3.0, 3.1, 3.2}) {
    RunConfig c = regulated(2.0);
    c.control.swing_back = 0.0;
    c.initial_speed = v;
    Simulation sim(table_one(), c);
    int scuffs = 0, falls = 0;
    run_ms(sim, 2.0, [&](const Simulation& s) {
      for (const Event* e = s.events_begin(); e != s.events_end(); ++e) {
        if (e->type == EventType::kScuff) ++scuffs;
        if (e->type == EventType::kFall) ++falls;
      }
    });
    EXPECT_GT(scuffs, 0) << v;
    EXPECT_TRUE(sim.state().fallen) << v;
    // the fall is an event even when the chatter filled the advance's event buffer
    EXPECT_EQ(falls, 1) << v << ": " << to_string(sim.state().fall_reason);
    EXPECT_TRUE(sim.state().fall_reason == FallReason::kEventChatter ||
                sim.state().fall_reason == FallReason::kHipTooLow)
        << v << ": " << to_string(sim.state().fall_reason);
    if (sim.state().fall_reason == FallReason::kEventChatter) ++chattered;
  }
  EXPECT_GT(chattered, 0);
}

TEST(Simulation, BadConfigurationIsRefusedNamingTheField) {
  RunConfig c = regulated(1.0);
  c.control.stance_force = 700.0;
  try {
    Simulation sim(table_one(), c);
    FAIL() << "accepted R below m g";
  } catch (const InvalidParameter& e) {
    EXPECT_EQ(e.field(), "stance_force");
    EXPECT_NE(std::string(e.what()).find("719"), std::string::npos) << e.what();
  }
  RunConfig d = regulated(1.0);
  d.dt = -1.0;
  EXPECT_THROW(Simulation(table_one(), d), InvalidParameter);
  EXPECT_THROW(Simulation(table_one(), regulated(1.0), {{-1.0, "stance_force", 1500.0}}),
               InvalidParameter);
  EXPECT_THROW(Simulation(table_one(), regulated(1.0), {{1.0, "integrator", 1.0}}),
               InvalidParameter);
}

}  // namespace
}  // namespace biped
