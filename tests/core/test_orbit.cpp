// The stride map and its fixed points, checked against what a fixed point and its multipliers
// are: the map's image of the fixed point is itself, Newton finds the same one from different
// starts, the multipliers do not depend on the difference step, and a small perturbation in a
// plain run decays at the rate of the largest multiplier. The limping gait (period 2) is found
// as such, and the period-1 orbit beside it is reported unstable through a multiplier below -1.

#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <string>

#include <Eigen/Eigenvalues>

#include "biped/orbit.hpp"
#include "biped/scenario.hpp"

namespace {

using biped::ApexState;

std::shared_ptr<const biped::Model> table_one() { return std::make_shared<const biped::Model>(); }

biped::RunConfig regulated(double stance_force = 1400.0) {
  biped::RunConfig c = biped::find_scenario("steady").config;
  biped::set_param(c, biped::Model(), "controller", std::string_view("regulated"));
  biped::set_param(c, biped::Model(), "stance_force", stance_force);
  return c;
}

TEST(Orbit, OptionsOutsideTheirRangesAreRefusedByName) {
  const auto field = [](biped::OrbitOptions o) {
    try {
      biped::check_orbit_options(o);
    } catch (const biped::InvalidParameter& e) {
      return e.field();
    }
    return std::string();
  };
  EXPECT_EQ(field({}), "");
  biped::OrbitOptions o;
  o.period = 0;
  EXPECT_EQ(field(o), "period");
  o = {};
  o.tolerance = 0.0;
  EXPECT_EQ(field(o), "tolerance");
  o = {};
  o.max_iterations = 0;
  EXPECT_EQ(field(o), "max_iterations");
  o = {};
  o.jacobian_step = std::nan("");
  EXPECT_EQ(field(o), "jacobian_step");
  o = {};
  o.warmup_steps = -1;
  EXPECT_EQ(field(o), "warmup");
}

TEST(Orbit, TheRegulatedGaitHasOneStableFixedPointFoundFromEveryStart) {
  const auto model = table_one();
  std::vector<biped::Orbit> found;
  for (double v0 : {2.8, 3.0, 3.3}) {
    biped::RunConfig c = regulated();
    biped::set_param(c, *model, "initial_speed", v0);
    biped::OrbitOptions opt;
    opt.warmup_steps = v0 == 3.0 ? 5 : 20;
    found.push_back(biped::find_orbit(model, c, opt));
    ASSERT_TRUE(found.back().converged) << found.back().why;
    EXPECT_LE(found.back().residual, 1e-9);
  }
  for (std::size_t k = 1; k < found.size(); ++k) {
    EXPECT_LE((found[k].state - found[0].state).cwiseAbs().maxCoeff(), 1e-8) << "start " << k;
  }
  const biped::Orbit& o = found[0];
  EXPECT_TRUE(o.stable);
  EXPECT_LT(o.max_abs_multiplier, 1.0);
  EXPECT_NEAR(o.speed, 3.0, 0.01) << "the regulator's target";
  ASSERT_EQ(o.eri.size(), 1u);
  EXPECT_NEAR(o.eri[0], 1.0, 0.05) << "a steady gait is near equilibrium (eq. 11)";
}

TEST(Orbit, AFixedPointIsItsOwnImageAndItsMultipliersDoNotDependOnTheStep) {
  const auto model = table_one();
  const biped::RunConfig c = regulated();
  const biped::Orbit o = biped::find_orbit(model, c);
  ASSERT_TRUE(o.converged) << o.why;
  const biped::StrideMap map(model, c);
  const biped::StrideResult image = map.apply(o.state);
  ASSERT_TRUE(image.ok) << image.why;
  EXPECT_LE((image.next - o.state).cwiseAbs().maxCoeff(), std::max(o.residual, 1e-12) * 1.0001);
  EXPECT_NEAR(image.distance / image.duration, o.speed, 1e-9);

  const auto coarse = biped::floquet_multipliers(map.jacobian(o.state, 1e-5));
  const auto fine = biped::floquet_multipliers(map.jacobian(o.state, 1e-6));
  ASSERT_EQ(coarse.size(), fine.size());
  for (std::size_t k = 0; k < coarse.size(); ++k) {
    EXPECT_NEAR(std::abs(coarse[k]), std::abs(fine[k]), 1e-4) << "multiplier " << k;
  }
  // the leading ones one by one (a complex pair in either order)
  for (std::size_t k = 0; k < 4; ++k) {
    double nearest = 1e9;
    for (const auto& m : fine) nearest = std::min(nearest, std::abs(m - coarse[k]));
    EXPECT_LT(nearest, 1e-4) << "multiplier " << k << " = " << coarse[k];
  }
}

TEST(Orbit, APerturbationInAPlainRunDecaysAtTheLargestMultiplier) {
  const auto model = table_one();
  // RK4 at 1 ms: the perturbation's direction is held to 5 % of a 1e-4 perturbation, which a
  // 2 ms step's truncation (16 times 1 ms's) exceeds after a few strides
  biped::RunConfig c = regulated();
  c.dt = 0.001;
  const biped::Orbit o = biped::find_orbit(model, c);
  ASSERT_TRUE(o.converged) << o.why;
  const biped::StrideMap map(model, c);
  // the dominant multiplier's direction
  Eigen::EigenSolver<Eigen::Matrix<double, biped::kApexStateSize, biped::kApexStateSize>> es(
      map.jacobian(o.state, 1e-6));
  int dominant = 0;
  for (int k = 1; k < biped::kApexStateSize; ++k) {
    if (std::abs(es.eigenvalues()[k]) > std::abs(es.eigenvalues()[dominant])) dominant = k;
  }
  const std::complex<double> lambda = es.eigenvalues()[dominant];
  ASSERT_NEAR(lambda.imag(), 0.0, 1e-9) << "a real dominant multiplier";
  EXPECT_NEAR(std::abs(lambda), o.max_abs_multiplier, 1e-9);
  const ApexState v = es.eigenvectors().col(dominant).real().normalized();
  // one simulation from the perturbed apex, never placed again: a plain run
  biped::Simulation sim = map.simulation_at(o.state + 1e-4 * v);
  double previous = 1e-4;
  for (int step = 0; step < 20; ++step) {
    ASSERT_TRUE(sim.advance_to_event(biped::EventType::kTouchdown, sim.state().t + 5.0));
    ASSERT_TRUE(sim.advance_to_event(biped::EventType::kApex, sim.state().t + 5.0));
    const ApexState e = biped::reduce_at_apex(sim) - o.state;
    const double along = e.dot(v);
    EXPECT_NEAR(along / previous, lambda.real(), 0.01) << "step " << step;
    EXPECT_LT((e - along * v).norm(), 0.05 * std::abs(along)) << "the perturbation stays on its direction";
    previous = along;
  }
}

TEST(Orbit, TheLimpAtHighForceIsAStablePeriodTwoBesideAnUnstablePeriodOne) {
  const auto model = table_one();
  const biped::RunConfig c = regulated(1750.0);
  const biped::Orbit one = biped::find_orbit(model, c);
  ASSERT_TRUE(one.converged) << one.why;
  EXPECT_FALSE(one.stable);
  EXPECT_LT(one.multipliers[0].real(), -1.0) << "a period doubling: " << one.multipliers[0];
  EXPECT_NEAR(one.multipliers[0].imag(), 0.0, 1e-9);

  biped::OrbitOptions opt;
  opt.period = 2;
  opt.warmup_steps = 200;  // on the limp, which attracts
  const biped::Orbit two = biped::find_orbit(model, c, opt);
  ASSERT_TRUE(two.converged) << two.why;
  EXPECT_TRUE(two.stable) << two.max_abs_multiplier;
  ASSERT_EQ(two.eri.size(), 2u);
  EXPECT_GT(std::abs(two.eri[0] - two.eri[1]), 0.2) << "alternate steps differ: a limp";
  EXPECT_GT((two.state - one.state).cwiseAbs().maxCoeff(), 1e-3) << "not the period-1 orbit twice";
}

TEST(Orbit, WhatDoesNotConvergeSaysWhyAndBadInputIsRefused) {
  const auto model = table_one();
  // the literal rules without the extension slow down and fall: no gait to find
  const biped::Orbit o = biped::find_orbit(model, biped::find_scenario("no-extension").config);
  EXPECT_FALSE(o.converged);
  EXPECT_FALSE(o.why.empty());
  EXPECT_THROW(biped::StrideMap(model, regulated(), 0), biped::InvalidParameter);
  EXPECT_THROW(biped::StrideMap(model, regulated(), 17), biped::InvalidParameter);
  ApexState bad = ApexState::Zero();
  bad[0] = std::nan("");
  const biped::StrideResult r = biped::StrideMap(model, regulated()).apply(bad);
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.why.find("not finite"), std::string::npos);
}

TEST(Orbit, TheWarmUpsApexSpeedsAreThePlainRunsAndApproachTheOrbit) {
  const auto model = table_one();
  biped::RunConfig c = regulated();
  biped::set_param(c, *model, "initial_speed", 2.6);  // a start off the orbit: a visible transient
  biped::OrbitOptions opt;
  opt.warmup_steps = 12;
  const biped::Orbit o = biped::find_orbit(model, c, opt);
  ASSERT_TRUE(o.converged) << o.why;
  ASSERT_EQ(o.warmup_apex_speeds.size(), 12u) << "one apex per warm-up step";
  // recording stops the run at every apex; it is the same run, so the same starting guess
  std::vector<double> speeds;
  const auto recorded = biped::apex_after_steps(model, c, 12, nullptr, &speeds);
  const auto plain = biped::apex_after_steps(model, c, 12, nullptr);
  ASSERT_TRUE(recorded && plain);
  EXPECT_EQ(*recorded, *plain);
  EXPECT_EQ(speeds, o.warmup_apex_speeds);
  const int vx = biped::apex_state_index("hip_vx");
  EXPECT_EQ(speeds.back(), (*plain)[vx]) << "the last is where Newton started";
  // each apex speed is the one a plain run has at that apex, after that many steps
  for (int steps : {1, 5}) {
    const auto apex = biped::apex_after_steps(model, c, steps, nullptr);
    ASSERT_TRUE(apex);
    EXPECT_EQ(speeds[static_cast<std::size_t>(steps - 1)], (*apex)[vx]) << "after step " << steps;
  }
  // the transient approaches the fixed point's hip speed
  const double v_star = o.state[vx];
  EXPECT_LT(std::abs(speeds.back() - v_star), 0.5 * std::abs(speeds.front() - v_star));
  // an orbit from a given guess has no warm-up
  EXPECT_TRUE(biped::find_orbit(model, c, o.state, opt).warmup_apex_speeds.empty());
}

TEST(Continuation, ReproducesTheFixedPointsFoundDirectlyAndLocatesThePeriodDoubling) {
  const auto model = table_one();
  biped::ContinuationOptions opt;
  opt.steps = 4;
  const biped::Branch b = biped::continue_orbit(model, regulated(), "stance_force", 1400.0, 1600.0, opt);
  ASSERT_TRUE(b.complete) << b.why;
  ASSERT_EQ(b.points.size(), 5u);
  for (const biped::BranchPoint& p : b.points) {
    const biped::Orbit direct = biped::find_orbit(model, regulated(p.value));
    ASSERT_TRUE(direct.converged) << p.value << ": " << direct.why;
    EXPECT_LE((direct.state - p.orbit.state).cwiseAbs().maxCoeff(), 1e-8) << "R = " << p.value;
    EXPECT_NEAR(direct.max_abs_multiplier, p.orbit.max_abs_multiplier, 1e-5) << "R = " << p.value;
  }
  EXPECT_TRUE(b.points.front().orbit.stable);
  EXPECT_FALSE(b.points.back().orbit.stable);
  ASSERT_EQ(b.bifurcations.size(), 1u);
  const biped::Bifurcation& f = b.bifurcations[0];
  EXPECT_EQ(f.kind, biped::Bifurcation::Kind::kPeriodDoubling);
  EXPECT_GT(f.value, 1400.0);
  EXPECT_LT(f.value, 1600.0);
  EXPECT_LT(f.hi - f.lo, 200.0 / 4 / 500) << "bisected";
  // at the located force the flip multiplier is -1
  const biped::Orbit at = biped::find_orbit(model, regulated(f.value));
  ASSERT_TRUE(at.converged) << at.why;
  EXPECT_NEAR(at.multipliers[0].real(), -1.0, 0.005);
  EXPECT_LE(f.inside.real(), -0.99);
  EXPECT_GE(f.inside.real(), -1.0);
  EXPECT_LT(f.outside.real(), -1.0);
}

// The paper's claim (VIII.B): its rules settle at 3 m/s with ERI near 1. Under the literal rules
// that gait exists at a touchdown angle of 0.50 rad (inside the paper's 20-30 degrees) but it is
// a saddle (a real multiplier above +1) beside a slower stable gait at the same angle.
TEST(Continuation, TheLiteralThreeMetrePerSecondGaitIsASaddleBesideASlowStableGait) {
  const auto model = table_one();
  biped::RunConfig c = biped::find_scenario("steady").config;
  biped::set_param(c, *model, "controller", std::string_view("paper"));
  biped::ContinuationOptions opt;
  opt.orbit.warmup_steps = 60;
  opt.steps = 2;
  biped::set_param(c, *model, "touchdown_angle", 0.48);
  const biped::Branch b = biped::continue_orbit(model, c, "touchdown_angle", 0.48, 0.50, opt);
  ASSERT_TRUE(b.complete) << b.why;
  const biped::Orbit& saddle = b.points.back().orbit;
  EXPECT_NEAR(saddle.speed, 3.0, 0.05);
  ASSERT_EQ(saddle.eri.size(), 1u);
  EXPECT_NEAR(saddle.eri[0], 1.0, 0.02) << "the equilibrium of eq. (11)";
  EXPECT_FALSE(saddle.stable);
  EXPECT_GT(saddle.multipliers[0].real(), 1.0) << "a saddle, not a flip";
  EXPECT_NEAR(saddle.multipliers[0].imag(), 0.0, 1e-9);

  biped::set_param(c, *model, "touchdown_angle", 0.50);
  const biped::Orbit slow = biped::find_orbit(model, c, opt.orbit);
  ASSERT_TRUE(slow.converged) << slow.why;
  EXPECT_TRUE(slow.stable);
  EXPECT_LT(slow.speed, saddle.speed - 0.5);
  EXPECT_GT(slow.speed, 2.0);
}

TEST(Continuation, RefusesWhatItCannotFollow) {
  const auto model = table_one();
  const biped::RunConfig c = regulated();
  EXPECT_THROW(biped::continue_orbit(model, c, "nosuch", 1.0, 2.0), biped::InvalidParameter);
  EXPECT_THROW(biped::continue_orbit(model, c, "controller", 0.0, 1.0), biped::InvalidParameter);
  EXPECT_THROW(biped::continue_orbit(model, c, "initial_speed", 2.0, 3.0), biped::InvalidParameter);
  EXPECT_THROW(biped::continue_orbit(model, c, "stance_force", 1400.0, 1400.0), biped::InvalidParameter);
  EXPECT_THROW(biped::continue_orbit(model, c, "stance_force", 1400.0, -5.0), biped::InvalidParameter);
  biped::ContinuationOptions opt;
  opt.steps = 0;
  EXPECT_THROW(biped::continue_orbit(model, c, "stance_force", 1400.0, 1500.0, opt), biped::InvalidParameter);
  try {
    biped::continue_orbit(model, c, "nosuch", 1.0, 2.0);
  } catch (const biped::InvalidParameter& e) {
    EXPECT_NE(std::string(e.what()).find("nosuch"), std::string::npos) << e.what();
  }
  // no gait at the start is an answer, not an error
  const biped::Branch b =
      biped::continue_orbit(model, biped::find_scenario("no-extension").config, "stance_force", 1400.0, 1500.0);
  EXPECT_FALSE(b.complete);
  EXPECT_TRUE(b.points.empty());
  EXPECT_NE(b.why.find("no orbit at the start"), std::string::npos) << b.why;
}

TEST(Basin, AStartOnTheOrbitIsThereAtOnceOthersGoToItOrFall) {
  const auto model = table_one();
  const biped::RunConfig c = regulated();
  const biped::Orbit o = biped::find_orbit(model, c);
  ASSERT_TRUE(o.converged) << o.why;
  const std::vector<ApexState> apexes = biped::orbit_apexes(model, c, o);
  ASSERT_EQ(apexes.size(), 1u);
  const biped::BasinOutcome at = biped::basin_outcome(model, c, apexes, o.state);
  EXPECT_EQ(at.kind, biped::BasinOutcome::Kind::kFixedPoint);
  EXPECT_EQ(at.steps, 0);

  const int vx = biped::apex_state_index("hip_vx");
  const int z = biped::apex_state_index("hip_z");
  ASSERT_GE(vx, 0);
  ASSERT_GE(z, 0);
  EXPECT_EQ(biped::apex_state_index("nosuch"), -1);
  ApexState slow = o.state;
  slow[vx] = 2.0;
  const biped::BasinOutcome back = biped::basin_outcome(model, c, apexes, slow);
  EXPECT_EQ(back.kind, biped::BasinOutcome::Kind::kFixedPoint);
  EXPECT_GT(back.steps, 10);
  EXPECT_LT(back.distance, 1e-6);
  EXPECT_NEAR(back.speed, o.speed, 1e-4);
  ApexState low = o.state;
  low[z] = 0.45;  // the feet are below the ground: the first touchdown is a fall
  low[vx] = 0.5;
  const biped::BasinOutcome fell = biped::basin_outcome(model, c, apexes, low);
  EXPECT_EQ(fell.kind, biped::BasinOutcome::Kind::kFell);
  EXPECT_FALSE(fell.detail.empty());
}

TEST(Basin, TheLimpIsAnotherAttractorBesideTheUnstablePeriodOne) {
  const auto model = table_one();
  const biped::RunConfig c = regulated(1750.0);
  const biped::Orbit one = biped::find_orbit(model, c);
  ASSERT_TRUE(one.converged) << one.why;
  biped::OrbitOptions opt;
  opt.period = 2;
  opt.warmup_steps = 200;
  const biped::Orbit two = biped::find_orbit(model, c, opt);
  ASSERT_TRUE(two.converged) << two.why;
  // from the limp's own apex, judged against the period-1 orbit: another attractor of period 2
  biped::BasinOptions bo;
  bo.max_steps = 50;
  const biped::BasinOutcome o = biped::basin_outcome(model, c, biped::orbit_apexes(model, c, one), two.state, bo);
  EXPECT_EQ(o.kind, biped::BasinOutcome::Kind::kOtherAttractor) << biped::to_string(o.kind);
  EXPECT_EQ(o.period, 2);
  EXPECT_NEAR(o.speed, two.speed, 1e-6);
}

TEST(Orbit, TheStateIsNamedWithUnits) {
  const auto& vars = biped::apex_state_variables();
  ASSERT_EQ(vars.size(), static_cast<std::size_t>(biped::kApexStateSize));
  for (const auto& v : vars) {
    EXPECT_NE(std::string(v.name), "");
    EXPECT_NE(std::string(v.description), "");
  }
  EXPECT_STREQ(vars[6].name, "hip_vx");
  EXPECT_STREQ(vars[6].unit, "m/s");
}

}  // namespace
