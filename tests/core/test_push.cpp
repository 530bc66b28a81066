// Pushes: a force on the torso's CM for a number of ticks, checked against the laws it must obey
// (in flight the CM's momentum changes by exactly the push's impulse plus gravity's; the energy
// balance holds with the push's work counted), against the run driver's promises (a replay of the
// change log repeats a pushed run bit for bit, a push of zero force changes nothing, a push
// replaces the one before it), and against bad input.

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include "biped/push_limit.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/simulation.hpp"

namespace biped {
namespace {

std::shared_ptr<const Model> table_one() { return std::make_shared<const Model>(); }

RunSpec spec(double duration, IntegratorKind integrator = IntegratorKind::kRk4) {
  const Scenario& sc = find_scenario("steady");
  RunConfig c = sc.config;
  c.control.mode = ControllerMode::kRegulated;
  c.duration = duration;
  c.integrator = integrator;
  // the tolerances below are RK4's at a 1 ms step
  c.dt = 0.001;
  if (integrator == IntegratorKind::kDopri5) {
    c.dt = 0.01;
    c.rtol = 1e-11;
    c.atol = 1e-13;
  }
  return make_run_spec(sc, c);
}

bool has_event(const biped::Run& run, EventType type) {
  for (const Event& e : run.events()) {
    if (e.type == type) return true;
  }
  return false;
}

// ticks until the first tick whose events hold `type`; false if the run ends first
bool tick_until(biped::Run& run, EventType type) {
  while (run.tick()) {
    if (has_event(run, type)) return true;
  }
  return false;
}

Vec2 momentum(const biped::Run& run) {
  const Simulation& s = run.sim();
  return s.model().total_mass() * cm_velocity(s.model(), s.state().q, s.state().qd);
}

TEST(Push, InFlightTheMomentumChangesByTheImpulse) {
  biped::Run run(table_one(), spec(10.0));
  // the third flight apex: about 40 ms of flight left before the landing leg meets the ground
  for (int k = 0; k < 3; ++k) ASSERT_TRUE(tick_until(run, EventType::kApex));
  const double m = run.sim().model().total_mass();
  const double g = run.sim().model().params().gravity;
  const Vec2 p0 = momentum(run);
  const biped::Run::PushTimes times = run.push(400.0, 150.0, 0.02);
  EXPECT_NEAR(times.end - times.start, 0.02, 1e-12);
  for (int k = 0; k < 20; ++k) {
    ASSERT_TRUE(run.tick());
    ASSERT_FALSE(has_event(run, EventType::kTouchdown)) << "the push must end in flight";
  }
  ASSERT_EQ(run.sim().state().phase, Phase::kFlight);
  const Vec2 dp = momentum(run) - p0;
  EXPECT_NEAR(dp.x(), 400.0 * 0.02, 1e-6) << "impulse 8 N s forward";
  EXPECT_NEAR(dp.y(), (150.0 - m * g) * 0.02, 1e-6) << "the push's impulse plus gravity's";
  // the push is over: the next tick's momentum changes by gravity alone
  ASSERT_TRUE(run.tick());
  EXPECT_DOUBLE_EQ(run.config().push_force_x, 0.0);
  EXPECT_DOUBLE_EQ(run.config().push_force_z, 0.0);
  const Vec2 dp_after = momentum(run) - p0 - dp;
  EXPECT_NEAR(dp_after.x(), 0.0, 1e-7);
  EXPECT_NEAR(dp_after.y(), -m * g * 1e-3, 1e-7);
}

class PushEnergy : public ::testing::TestWithParam<IntegratorKind> {};

TEST_P(PushEnergy, EnergyChangeIsActuatorAndPushWorkMinusImpactLosses) {
  biped::Run run(table_one(), spec(8.0, GetParam()));
  const double e0 = run.sim().energy();
  double worst = 0.0;
  const auto check = [&] {
    const State& s = run.sim().state();
    const double balance =
        run.sim().energy() - e0 - (s.actuator_work + run.sim().external_work() - s.impact_loss);
    worst = std::max(worst, std::abs(balance));
  };
  while (run.tick()) {
    // a forward push through a stance and a flight, a backward and downward one later
    if (run.tick_index() == 2000) run.push(150.0, 0.0, 0.2);
    if (run.tick_index() == 5000) run.push(-100.0, -50.0, 0.1);
    check();
  }
  EXPECT_FALSE(run.sim().state().fallen);
  EXPECT_GT(std::abs(run.sim().external_work()), 10.0) << "the pushes really did work";
  // RK4's truncation in the work integrals is about 1e-5 of the energy at 1 ms (see the plain
  // energy balance in test_simulation.cpp); Dormand-Prince at 1e-11 far below
  const double tolerance = GetParam() == IntegratorKind::kRk4 ? 5e-5 : 1e-8;
  std::printf("push work %.3f J; worst energy imbalance %.3g J of %.0f J\n", run.sim().external_work(), worst, e0);
  EXPECT_LT(worst / e0, tolerance) << "worst imbalance " << worst << " J";
}

INSTANTIATE_TEST_SUITE_P(BothIntegrators, PushEnergy,
                         ::testing::Values(IntegratorKind::kRk4, IntegratorKind::kDopri5));

bool same_frames(const Frame& a, const Frame& b) {
  return a.t == b.t && a.cm == b.cm && a.cm_velocity == b.cm_velocity && a.pitch == b.pitch &&
         a.leg_angle[0] == b.leg_angle[0] && a.leg_angle[1] == b.leg_angle[1] &&
         a.leg_length[0] == b.leg_length[0] && a.leg_length[1] == b.leg_length[1] && a.grf == b.grf;
}

TEST(Push, AReplayOfTheChangeLogRepeatsAPushedRunBitForBit) {
  biped::Run live(table_one(), spec(6.0));
  std::vector<Frame> frames;
  while (live.tick()) {
    frames.push_back(live.frame());  // a change lands between ticks: the frame is the tick's
    if (live.tick_index() == 1500) live.push(300.0, 50.0, 0.1);
    if (live.tick_index() == 3000) live.push(-150.0, 0.0, 0.05);
  }
  ASSERT_EQ(live.changes().size(), 8u) << "each push is two changes on and two off";
  EXPECT_EQ(live.changes()[2].tick, 1600);
  EXPECT_EQ(live.changes()[2].key, "push_force_x");
  EXPECT_EQ(live.changes()[2].number, 0.0);
  biped::Run replay(table_one(), spec(6.0), live.changes());
  std::size_t k = 0;
  while (replay.tick()) {
    ASSERT_LT(k, frames.size());
    ASSERT_TRUE(same_frames(replay.frame(), frames[k])) << "tick " << replay.tick_index();
    ++k;
  }
  EXPECT_EQ(k, frames.size());
}

TEST(Push, APushOfNoForceChangesNothing) {
  biped::Run plain(table_one(), spec(3.0));
  biped::Run pushed(table_one(), spec(3.0));
  while (plain.tick()) {
    ASSERT_TRUE(pushed.tick());
    if (pushed.tick_index() == 1000) pushed.push(0.0, 0.0, 0.5);
    ASSERT_TRUE(same_frames(plain.frame(), pushed.frame())) << "tick " << plain.tick_index();
  }
  EXPECT_EQ(pushed.sim().external_work(), 0.0);
}

TEST(Push, APushReplacesTheOneBeforeIt) {
  biped::Run run(table_one(), spec(3.0));
  for (int k = 0; k < 100; ++k) run.tick();
  run.push(100.0, 0.0, 0.5);  // would end at tick 600
  for (int k = 0; k < 100; ++k) run.tick();
  const biped::Run::PushTimes second = run.push(-80.0, 20.0, 0.05);  // ends at tick 250
  EXPECT_NEAR(second.start, 0.2, 1e-12);
  EXPECT_NEAR(second.end, 0.25, 1e-12);
  EXPECT_EQ(run.config().push_force_x, -80.0);
  // its end lands between ticks 250 and 251, as a live change made after tick 250 would
  while (run.tick_index() < 251) run.tick();
  EXPECT_EQ(run.config().push_force_x, 0.0) << "the second push ended";
  EXPECT_EQ(run.config().push_force_z, 0.0);
  const std::size_t logged = run.changes().size();
  while (run.tick_index() < 700) run.tick();
  EXPECT_EQ(run.changes().size(), logged) << "the first push's end was dropped";
}

TEST(Push, BadPushesAreRefusedAndChangeNothing) {
  biped::Run run(table_one(), spec(3.0));
  for (int k = 0; k < 10; ++k) run.tick();
  const auto refused = [&run](double fx, double fz, double duration, const std::string& field) {
    try {
      run.push(fx, fz, duration);
      ADD_FAILURE() << "push(" << fx << ", " << fz << ", " << duration << ") was accepted";
    } catch (const InvalidParameter& e) {
      EXPECT_EQ(e.field(), field) << e.what();
    }
    EXPECT_TRUE(run.changes().empty());
    EXPECT_EQ(run.config().push_force_x, 0.0);
  };
  refused(100.0, 0.0, 0.0, "duration");
  refused(100.0, 0.0, -1.0, "duration");
  refused(100.0, 0.0, 10.5, "duration");
  refused(100.0, 0.0, std::numeric_limits<double>::quiet_NaN(), "duration");
  refused(6000.0, 0.0, 0.1, "push_force_x");
  refused(0.0, -5001.0, 0.1, "push_force_z");
  refused(std::numeric_limits<double>::infinity(), 0.0, 0.1, "push_force_x");
  for (int k = 0; k < 200; ++k) run.tick();
  EXPECT_TRUE(run.changes().empty()) << "no end of a refused push came later";

  for (const char* text : {"", "5", ":1,2,0.1", "5:1,2", "5:1,2,0.1,4", "5:a,0,0.1", "5:1,0,0",
                           "5:1,0,0.0005", "5:1,0,11", "-1:1,0,0.1", "5.0005:1,0,0.1", "5:1,,0.1"}) {
    try {
      parse_push(text);
      ADD_FAILURE() << "'" << text << "' was accepted";
    } catch (const InvalidParameter& e) {
      EXPECT_EQ(e.field(), "push") << text << ": " << e.what();
    }
  }
  try {
    parse_push("5:9000,0,0.1");
    ADD_FAILURE() << "a force out of range was accepted";
  } catch (const InvalidParameter& e) {
    EXPECT_EQ(e.field(), "push_force_x");
  }
  const std::vector<LiveChange> ok = parse_push("2.5:300,-20,0.12");
  ASSERT_EQ(ok.size(), 4u);
  EXPECT_EQ(ok[0].tick, 2500);
  EXPECT_EQ(ok[0].number, 300.0);
  EXPECT_EQ(ok[1].number, -20.0);
  EXPECT_EQ(ok[2].tick, 2620);
  EXPECT_EQ(ok[3].number, 0.0);
}

TEST(PushLimit, TheLimitIsBracketedAndEachSideIsWhatItSays) {
  const auto model = table_one();
  const RunSpec base = spec(0.0);
  PushLimitOptions opt;
  opt.bisections = 6;
  opt.settle_s = 5.0;
  const PushLimit l = find_push_limit(model, base, 1, opt);
  ASSERT_TRUE(l.found) << l.why;
  EXPECT_LT(l.survives, l.falls);
  EXPECT_LE(l.falls - l.survives, opt.max_impulse / 64.0 + 1e-9);
  EXPECT_EQ(l.trials, 2 + opt.bisections);
  EXPECT_FALSE(l.at_survives.fell);
  EXPECT_TRUE(l.at_falls.fell);
  EXPECT_NEAR(l.at_falls.impulse, l.falls, 1e-9);
  // the same push made by hand in a run of its own: a live push at the push time
  for (const double impulse : {l.survives, l.falls}) {
    biped::Run run(model, base);
    while (run.sim().state().t < l.push_time - 1e-9) ASSERT_TRUE(run.tick());
    const biped::Run::PushTimes times = run.push(impulse / opt.duration, 0.0, opt.duration);
    while (run.sim().state().t < times.end + opt.settle_s - 1e-9 && run.tick()) {
    }
    EXPECT_EQ(run.sim().state().fallen, impulse == l.falls) << impulse << " N s";
  }
}

TEST(PushLimit, ASmallPushIsRecoveredFromAndNoPushAtOnce) {
  const auto model = table_one();
  PushLimitOptions opt;
  opt.settle_s = 8.0;
  const biped::Run at = run_to_push(model, spec(0.0), opt);
  const PushTrial none = push_trial(at, 0.0, 0.0, opt);
  EXPECT_FALSE(none.fell);
  EXPECT_EQ(none.recovery_steps, 1) << "unpushed, the first apexes are at speed";
  const PushTrial small = push_trial(at, 50.0, 0.0, opt);  // 5 N s forward
  EXPECT_FALSE(small.fell);
  EXPECT_GE(small.recovery_steps, 1);
  EXPECT_LT(small.recovery_steps, 15);
  EXPECT_NEAR(small.impulse, 5.0, 1e-12);
  const PushTrial back = push_trial(at, -50.0, 0.0, opt);
  EXPECT_NEAR(back.impulse, -5.0, 1e-12);
  EXPECT_FALSE(back.fell);
}

TEST(PushLimit, BadOptionsAreRefusedNamingTheField) {
  const auto model = table_one();
  const auto refused = [&](PushLimitOptions o, int direction, const RunSpec& s, const std::string& field) {
    try {
      find_push_limit(model, s, direction, o);
      ADD_FAILURE() << field << " was accepted";
    } catch (const InvalidParameter& e) {
      EXPECT_EQ(e.field(), field) << e.what();
    }
  };
  PushLimitOptions o;
  o.duration = 0.0;
  refused(o, 1, spec(0.0), "duration");
  o = {};
  o.duration = 0.0105;
  refused(o, 1, spec(0.0), "duration");
  o = {};
  o.at_step = 0;
  refused(o, 1, spec(0.0), "at_step");
  o = {};
  o.settle_s = -1.0;
  refused(o, 1, spec(0.0), "settle");
  o = {};
  o.max_impulse = 1e4;  // more than 5000 N for 0.1 s
  refused(o, 1, spec(0.0), "max_impulse");
  refused({}, 2, spec(0.0), "direction");
  // the literal run without extension falls at 23.9 s, long before step 500
  const Scenario& sc = find_scenario("no-extension");
  o = {};
  o.at_step = 500;
  refused(o, 1, make_run_spec(sc, sc.config), "at_step");
}

}  // namespace
}  // namespace biped

namespace biped {
namespace {

TEST(PushRecovery, ARunCountsTheStepsToRecoverAsPushLimitDoesAndSaysSoWithAnEvent) {
  const auto model = std::make_shared<const Model>();
  RunConfig c = find_scenario("steady").config;
  c.control.mode = ControllerMode::kRegulated;
  c.duration = 0.0;
  const RunSpec spec = make_run_spec(find_scenario("steady"), c);
  PushLimitOptions opt;
  opt.settle_s = 8.0;
  const biped::Run at = run_to_push(model, spec, opt);
  for (double force : {300.0, -300.0}) {  // 30 N s each way
    const PushTrial trial = push_trial(at, force, 0.0, opt);
    ASSERT_FALSE(trial.fell);
    ASSERT_GE(trial.recovery_steps, 1);
    biped::Run run(at);
    const biped::Run::PushTimes times = run.push(force, 0.0, opt.duration);
    int event_steps = -1;
    double event_time = 0.0;
    while (run.sim().state().t < times.end + opt.settle_s - 1e-9 && run.tick()) {
      for (const Event& e : run.events()) {
        if (e.type != EventType::kPushRecovered) continue;
        EXPECT_EQ(event_steps, -1) << "said once";
        event_steps = static_cast<int>(e.value);
        event_time = e.t;
      }
    }
    ASSERT_EQ(run.pushes().size(), 1u);
    const biped::Run::PushRecord& p = run.pushes().front();
    EXPECT_EQ(p.start, times.start);
    EXPECT_NEAR(p.end, times.end, 1e-12);
    EXPECT_EQ(p.force_x, force);
    EXPECT_EQ(p.recovery_steps, trial.recovery_steps) << force;
    EXPECT_EQ(event_steps, trial.recovery_steps);
    EXPECT_GT(event_time, times.end);
    EXPECT_FALSE(p.fell);
    // a replay of the change log tells the same push and the same recovery
    biped::Run replay(model, spec, run.changes());
    while (replay.tick_index() < run.tick_index()) replay.tick();
    ASSERT_EQ(replay.pushes().size(), 1u);
    EXPECT_EQ(replay.pushes().front().recovery_steps, p.recovery_steps);
  }
}

TEST(PushRecovery, APushTooHardIsMarkedAsFallenAndAReplacedPushEnds) {
  const auto model = std::make_shared<const Model>();
  RunConfig c = find_scenario("steady").config;
  c.control.mode = ControllerMode::kRegulated;
  c.duration = 20.0;
  biped::Run run(model, make_run_spec(find_scenario("steady"), c));
  while (run.sim().state().t < 3.0) run.tick();
  run.push(200.0, 0.0, 0.5);
  for (int i = 0; i < 100; ++i) run.tick();
  run.push(3000.0, 0.0, 0.5);  // replaces the first: 150 N s more
  while (run.tick()) {
  }
  ASSERT_TRUE(run.sim().state().fallen);
  ASSERT_EQ(run.pushes().size(), 2u);
  EXPECT_NEAR(run.pushes()[0].end, run.pushes()[1].start, 1e-12);
  EXPECT_TRUE(run.pushes()[1].fell);
  EXPECT_EQ(run.pushes()[1].recovery_steps, -1);
}

}  // namespace
}  // namespace biped
