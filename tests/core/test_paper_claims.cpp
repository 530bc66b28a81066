// The paper's experiments (Section VIII) as tests on their outcome, in both controller modes.
//
// The literal mode follows the paper's three rules; where it does not reproduce a claim, the
// test pins what it really does (docs/reproduction.md tabulates both). The regulated mode adds
// the speed and energy regulator and shows the claims.

#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <string>
#include <vector>

#include "biped/orbit.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/simulation.hpp"

namespace biped {
namespace {

struct Outcome {
  bool fell = false;
  double fall_time = 0.0;
  double mean_speed_last_10s = 0.0;
  std::vector<StepMetrics> steps;
  double eri_mean = 0.0;
  double eri_sd = 0.0;
  double max_grf_angle = 0.0;  // after the first 10 steps
};

Outcome run(const std::string& scenario, ControllerMode mode,
            std::vector<std::pair<std::string, double>> sets = {}, double duration = 0.0) {
  auto model = std::make_shared<const Model>();
  const Scenario& sc = find_scenario(scenario);
  RunConfig c = sc.config;
  c.control.mode = mode;
  for (const auto& [k, v] : sets) set_param(c, *model, k, v);
  if (duration > 0.0) c.duration = duration;
  Run driver(model, make_run_spec(sc, c));
  while (driver.tick()) {
  }
  const Simulation& sim = driver.sim();
  Outcome o;
  o.fell = sim.state().fallen;
  o.fall_time = sim.state().fall_time;
  o.mean_speed_last_10s = sim.mean_speed(10.0);
  o.steps = driver.steps();
  double sum = 0.0, sum2 = 0.0;
  int n = 0;
  for (size_t i = 10; i < o.steps.size(); ++i) {
    sum += o.steps[i].eri;
    sum2 += o.steps[i].eri * o.steps[i].eri;
    ++n;
    o.max_grf_angle = std::max(o.max_grf_angle, o.steps[i].max_grf_leg_angle);
  }
  if (n > 0) {
    o.eri_mean = sum / n;
    o.eri_sd = std::sqrt(std::max(0.0, sum2 / n - o.eri_mean * o.eri_mean));
  }
  return o;
}

constexpr double kDeg = M_PI / 180.0;

// --- regulated mode: the paper's claims ---------------------------------------------------

TEST(PaperClaimsRegulated, SteadyRunsSixtySecondsAtThreeMetresPerSecond) {
  const Outcome o = run("steady", ControllerMode::kRegulated, {}, 60.0);
  EXPECT_FALSE(o.fell) << "fell at " << o.fall_time;
  EXPECT_NEAR(o.mean_speed_last_10s, 3.0, 0.3);   // within 10 %
  EXPECT_NEAR(o.mean_speed_last_10s, 3.0, 0.05);  // and in fact settled on it
  EXPECT_NEAR(o.eri_mean, 1.0, 0.1);
  EXPECT_LT(o.max_grf_angle, 5.0 * kDeg);  // axial thrust (Fig. 12)
}

TEST(PaperClaimsRegulated, AccelerateGoesFromThreeToFour) {
  const Outcome o = run("accelerate", ControllerMode::kRegulated);
  EXPECT_FALSE(o.fell) << "fell at " << o.fall_time;
  EXPECT_NEAR(o.mean_speed_last_10s, 4.0, 0.2);
  ASSERT_FALSE(o.steps.empty());
  EXPECT_NEAR(o.steps.front().vx_i, 3.0, 0.05);
}

class RobustnessRegulated : public ::testing::TestWithParam<double> {};

TEST_P(RobustnessRegulated, SettlesNearTargetForEveryForceInTheRange) {
  const Outcome o = run("steady", ControllerMode::kRegulated, {{"stance_force", GetParam()}}, 60.0);
  EXPECT_FALSE(o.fell) << "fell at " << o.fall_time;
  EXPECT_NEAR(o.mean_speed_last_10s, 3.0, 0.1);
  EXPECT_NEAR(o.eri_mean, 1.0, 0.15);
}

INSTANTIATE_TEST_SUITE_P(PlusMinus25Percent, RobustnessRegulated,
                         ::testing::Values(1050.0, 1225.0, 1400.0, 1575.0, 1750.0));

TEST(PaperClaimsRegulated, WithoutExtensionTheRegulatorStillHoldsSpeed) {
  const Outcome o = run("no-extension", ControllerMode::kRegulated);
  EXPECT_FALSE(o.fell);
  EXPECT_NEAR(o.mean_speed_last_10s, 3.0, 0.1);
}

// --- literal mode: what the three rules really do ------------------------------------------

TEST(PaperClaimsLiteral, SteadyRunsThirtySecondsButIsNotAFixedPointAtThree) {
  const Outcome o = run("steady", ControllerMode::kPaper);
  EXPECT_FALSE(o.fell) << "fell at " << o.fall_time;
  // the ERI settles close to 1 (the gait is an equilibrium of the index) ...
  EXPECT_NEAR(o.eri_mean, 1.13, 0.1);
  EXPECT_LT(o.eri_sd, 0.05);
  // ... but nothing in the three rules regulates speed: delta l adds R * dl = 14 J a step,
  // more than the swing-back landing loses, and the run speeds up
  EXPECT_GT(o.mean_speed_last_10s, 3.3);
}

TEST(PaperClaimsLiteral, WithoutExtensionItSlowsDown) {
  const Outcome o = run("no-extension", ControllerMode::kPaper);
  EXPECT_FALSE(o.fell);
  ASSERT_GT(o.steps.size(), 20u);
  EXPECT_LT(o.mean_speed_last_10s, 2.7);                     // slower than it started
  EXPECT_LT(o.steps.back().vx_i, o.steps[3].vx_i - 0.3);     // and still losing speed
}

TEST(PaperClaimsLiteral, AccelerateScheduleEndsFasterThanItStarted) {
  const Outcome o = run("accelerate", ControllerMode::kPaper);
  // the schedule's extra extension and force keep adding speed with nothing to stop it
  EXPECT_GT(o.mean_speed_last_10s, 4.0);
}

// The other readings (docs/reproduction.md): at 0.52 rad the literal rules settle within a few
// steps, on the stable periodic gait the stride map finds, at 2.4 m/s; at 0.50 rad their 3 m/s
// gait is a saddle, and a run released at 3 m/s leaves it for the slow gait.
TEST(PaperClaimsLiteral, AtThirtyDegreesTheRunSettlesOnTheStrideMapsSlowGait) {
  auto model = std::make_shared<const Model>();
  for (const char* name : {"steady-slow", "steady-saddle"}) {
    const Outcome o = run(name, ControllerMode::kPaper);
    EXPECT_FALSE(o.fell) << name << " fell at " << o.fall_time;
    RunConfig c = find_scenario(name).config;
    c.control.mode = ControllerMode::kPaper;
    OrbitOptions opt;
    opt.warmup_steps = 60;
    const Orbit orbit = find_orbit(model, c, opt);
    ASSERT_TRUE(orbit.converged) << name << ": " << orbit.why;
    EXPECT_TRUE(orbit.stable) << name;
    EXPECT_NEAR(o.mean_speed_last_10s, orbit.speed, 0.02) << name << ": the run ends on the orbit";
    EXPECT_LT(orbit.speed, 2.6) << name;
    EXPECT_GT(orbit.speed, 2.2) << name;
    ASSERT_EQ(orbit.eri.size(), 1u);
    EXPECT_NEAR(orbit.eri[0], 1.07, 0.02) << name;
  }
}

class RobustnessLiteral : public ::testing::TestWithParam<double> {};

TEST_P(RobustnessLiteral, RunsThirtySecondsAtEveryForceButDriftsFaster) {
  const Outcome o = run("steady", ControllerMode::kPaper, {{"stance_force", GetParam()}});
  EXPECT_FALSE(o.fell) << "fell at " << o.fall_time;
  EXPECT_GT(o.mean_speed_last_10s, 3.3);
}

INSTANTIATE_TEST_SUITE_P(PlusMinus25Percent, RobustnessLiteral,
                         ::testing::Values(1050.0, 1225.0, 1400.0, 1575.0, 1750.0));

}  // namespace
}  // namespace biped
