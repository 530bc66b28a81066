// The step metrics' one list (biped/step_metrics.hpp) and what is derived from it: the JSON of
// summaries and recordings both ways, and the measured eta, checked against the trajectory.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <set>
#include <string>
#include <type_traits>
#include <vector>

#include "biped/io/run_record.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/simulation.hpp"
#include "biped/step_metrics.hpp"

namespace biped {
namespace {

// A StepMetrics whose every field differs from its default and from every other field.
StepMetrics distinct_metrics() {
  StepMetrics s;
  int k = 0;
  const auto fill = [&k](auto& v) {
    ++k;
    using T = std::remove_reference_t<decltype(v)>;
    if constexpr (std::is_same_v<T, bool>) {
      v = !v;
    } else if constexpr (std::is_same_v<T, int>) {
      v = 100 + k;
    } else {
      v = 0.5 + 0.25 * k;
    }
  };
#define FILL(type, name, proto_name, initial, unit, description) fill(s.name);
  BIPED_STEP_METRICS(FILL)
#undef FILL
  return s;
}

TEST(StepMetrics, TheListNamesEveryFieldOnceWithAUnitAndADescription) {
  std::set<std::string> names, proto_names;
  for (const StepMetricField& f : step_metric_fields()) {
    EXPECT_TRUE(names.insert(f.name).second) << f.name;
    EXPECT_TRUE(proto_names.insert(f.proto_name).second) << f.proto_name;
    EXPECT_GT(std::string(f.description).size(), 5u) << f.name;
    const std::set<std::string> units = {"m/s", "rad", "N", "N s", "J", "s", "m", ""};
    EXPECT_TRUE(units.count(f.unit)) << f.name << ": " << f.unit;
  }
  EXPECT_EQ(std::string(step_metric_fields()[0].name), "index");
  // the core's R is the wire's stance_force
  const auto r = std::find_if(step_metric_fields().begin(), step_metric_fields().end(),
                              [](const StepMetricField& f) { return std::string(f.name) == "R"; });
  ASSERT_NE(r, step_metric_fields().end());
  EXPECT_EQ(std::string(r->proto_name), "stance_force");
  EXPECT_EQ(std::string(r->unit), "N");
}

TEST(StepMetrics, DefaultsAreThoseOfBefore) {
  const StepMetrics s;
  EXPECT_EQ(s.index, 0);
  EXPECT_EQ(s.eta, 0.93);
  EXPECT_EQ(s.t_contact, 0.0);
  EXPECT_FALSE(s.unloaded);
}

TEST(StepMetrics, JsonHasEveryFieldUnderItsNameAndReadsBackTheSame) {
  const StepMetrics s = distinct_metrics();
  const nlohmann::json j = io::step_to_json(s);
  ASSERT_EQ(j.size(), step_metric_fields().size());
  for (const StepMetricField& f : step_metric_fields()) EXPECT_TRUE(j.contains(f.name)) << f.name;
  // the keys summaries and recordings had before eta_measured, unchanged
  for (const char* key : {"index", "leg", "t_touchdown", "vx_i", "vz_i", "theta_o", "l_o", "R",
                          "leg_extension", "eta", "eri", "t_contact", "t_flight", "liftoff_angle",
                          "liftoff_length", "max_grf_leg_angle", "max_friction_ratio",
                          "impulse_x", "impulse_z", "impact_loss", "unloaded"}) {
    EXPECT_TRUE(j.contains(key)) << key;
  }
  EXPECT_TRUE(j.at("index").is_number_integer());
  EXPECT_TRUE(j.at("unloaded").is_boolean());
  EXPECT_EQ(io::step_to_json(io::step_from_json(j)), j);
  const StepMetrics back = io::step_from_json(j);
#define SAME(type, name, proto_name, initial, unit, description) \
  EXPECT_EQ(back.name, s.name) << #name;
  BIPED_STEP_METRICS(SAME)
#undef SAME
}

TEST(StepMetrics, JsonWritesUnknownNumbersAsNullAndReadsThemAsNaN) {
  StepMetrics s = distinct_metrics();
  s.t_flight = std::nan("");
  s.eta_measured = std::nan("");
  const nlohmann::json j = io::step_to_json(s);
  EXPECT_TRUE(j.at("t_flight").is_null());
  EXPECT_TRUE(j.at("eta_measured").is_null());
  EXPECT_TRUE(std::isnan(io::step_from_json(j).eta_measured));
}

// a step record written before eta_measured existed
TEST(StepMetrics, OldJsonWithoutEtaMeasuredReadsAsNaN) {
  const nlohmann::json old = nlohmann::json::parse(R"({"index":3,"leg":1,"t_touchdown":0.99,
      "vx_i":3.3,"vz_i":0.71,"theta_o":0.27,"l_o":0.79,"R":1450,"leg_extension":0.01,"eta":0.93,
      "eri":1.01,"t_contact":0.14,"t_flight":null,"liftoff_angle":-0.31,"liftoff_length":0.8,
      "max_grf_leg_angle":0.04,"max_friction_ratio":0.32,"impulse_x":1.1,"impulse_z":2.6,
      "impact_loss":2.8,"unloaded":false})");
  const StepMetrics s = io::step_from_json(old);
  EXPECT_TRUE(std::isnan(s.eta_measured));
  EXPECT_TRUE(std::isnan(s.t_flight));
  EXPECT_EQ(s.index, 3);
  EXPECT_EQ(s.leg, 1);
  EXPECT_EQ(s.R, 1450.0);
  EXPECT_EQ(s.t_contact, 0.14);
  EXPECT_FALSE(s.unloaded);
  // anything but an object is a default step
  EXPECT_EQ(io::step_from_json(nlohmann::json()).eta, 0.93);
}

struct Sample {
  double t, x, vx;
  // the ground force's magnitude, N, and its angle to the stance leg's axis, rad (0 in flight)
  double grf = 0.0, grf_angle = 0.0;
};

Sample sample_of(const Frame& f) {
  Sample s{f.t, f.cm.x(), f.cm_velocity.x()};
  if (f.stance_leg >= 0) {
    const double a = f.leg_angle[f.stance_leg];
    const Vec2 axis(-std::sin(a), std::cos(a));  // from the foot to the hip
    s.grf = f.grf.norm();
    s.grf_angle = std::abs(std::atan2(axis.x() * f.grf.y() - axis.y() * f.grf.x(), axis.dot(f.grf)));
  }
  return s;
}

// The steady run on the 1 kHz grid: every frame's CM x and vx, and every step.
struct SteadyRun {
  std::vector<Sample> frames;
  std::vector<StepMetrics> steps;
  std::vector<StepMetrics> touchdowns;  // as the touchdown event had them
};

SteadyRun run_steady() {
  auto model = std::make_shared<const Model>();
  const Scenario& sc = find_scenario("steady");
  Run run(model, make_run_spec(sc, sc.config));
  SteadyRun out;
  out.frames.push_back(sample_of(run.frame()));
  while (run.tick()) {
    for (const Event& e : run.events()) {
      if (e.type == EventType::kTouchdown) out.touchdowns.push_back(e.step);
    }
    out.frames.push_back(sample_of(run.frame()));
  }
  EXPECT_FALSE(run.sim().state().fallen);
  out.steps = run.steps();
  return out;
}

// The mean of vx over [t0, t1] by the trapezoid rule on the frames strictly inside; the bits
// between an end and the nearest frame take vx extrapolated linearly from the two nearest frames
// (the touchdown impact makes vx jump at t0, so the frame before it is of the flight).
double trapezoid_mean_vx(const std::vector<Sample>& frames, double t0, double t1) {
  std::vector<Sample> in;
  for (const Sample& s : frames) {
    if (s.t > t0 && s.t < t1) in.push_back(s);
  }
  EXPECT_GE(in.size(), 3u);
  const auto at = [](const Sample& a, const Sample& b, double t) {
    return a.vx + (b.vx - a.vx) * (t - a.t) / (b.t - a.t);
  };
  const double v0 = at(in[0], in[1], t0);
  const double v1 = at(in[in.size() - 2], in.back(), t1);
  double integral =
      0.5 * (v0 + in[0].vx) * (in[0].t - t0) + 0.5 * (in.back().vx + v1) * (t1 - in.back().t);
  for (size_t i = 1; i < in.size(); ++i) {
    integral += 0.5 * (in[i - 1].vx + in[i].vx) * (in[i].t - in[i - 1].t);
  }
  return integral / (t1 - t0);
}

TEST(StepMetrics, EtaMeasuredIsTheStanceMeanOfVxOverVxIAndUnknownUntilLiftoff) {
  const SteadyRun run = run_steady();
  ASSERT_GT(run.steps.size(), 50u);
  double lo = 1e9, hi = -1e9, worst = 0.0;
  int checked = 0;
  for (const StepMetrics& s : run.steps) {
    if (!std::isfinite(s.t_contact)) continue;  // the stance the run ended in
    const double mean_vx =
        trapezoid_mean_vx(run.frames, s.t_touchdown, s.t_touchdown + s.t_contact);
    ASSERT_NEAR(s.eta_measured * s.vx_i, mean_vx, 2e-3 * std::abs(mean_vx)) << "step " << s.index;
    EXPECT_GT(s.eta_measured, 0.7) << "step " << s.index;
    EXPECT_LT(s.eta_measured, 1.05) << "step " << s.index;
    worst = std::max(worst, std::abs(s.eta_measured * s.vx_i - mean_vx) / std::abs(mean_vx));
    lo = std::min(lo, s.eta_measured);
    hi = std::max(hi, s.eta_measured);
    ++checked;
  }
  EXPECT_GT(checked, 50);
  // unknown until the stance ends, like the contact time
  ASSERT_FALSE(run.touchdowns.empty());
  for (const StepMetrics& s : run.touchdowns) {
    EXPECT_TRUE(std::isnan(s.eta_measured)) << "step " << s.index;
    EXPECT_TRUE(std::isnan(s.t_contact)) << "step " << s.index;
  }
  std::printf("steady run: eta_measured in [%.4f, %.4f] over %d steps; trapezoid within %.1e\n",
              lo, hi, checked, worst);
}

// Section II: gravity and the legs' inertia make "merely 5-10 %" of the impact force, so the
// ground force points nearly along the leg. The share across the leg, from the step records,
// against the same integral by the trapezoid rule on the 1 kHz frames.
TEST(StepMetrics, GrfOffAxisShareIsTheForceAcrossTheLegOverTheForceAndSmallInTheSteadyRun) {
  const SteadyRun run = run_steady();
  double worst_gap = 0.0, largest = 0.0;
  int checked = 0;
  for (const StepMetrics& s : run.steps) {
    if (!std::isfinite(s.t_contact) || s.index < 10) continue;
    double across = 0.0, total = 0.0;
    for (std::size_t i = 1; i < run.frames.size(); ++i) {
      const Sample& a = run.frames[i - 1];
      const Sample& b = run.frames[i];
      if (a.t <= s.t_touchdown || b.t >= s.t_touchdown + s.t_contact) continue;
      const double dt = b.t - a.t;
      across += 0.5 * dt * (a.grf * std::sin(a.grf_angle) + b.grf * std::sin(b.grf_angle));
      total += 0.5 * dt * (a.grf + b.grf);
    }
    ASSERT_GT(total, 0.0) << "step " << s.index;
    const double share = across / total;
    EXPECT_NEAR(s.grf_off_axis_share, share, 0.01) << "step " << s.index;
    EXPECT_GT(s.grf_off_axis_share, 0.0) << "step " << s.index;
    EXPECT_LT(s.grf_off_axis_share, 0.10) << "step " << s.index;
    worst_gap = std::max(worst_gap, std::abs(s.grf_off_axis_share - share));
    largest = std::max(largest, s.grf_off_axis_share);
    ++checked;
  }
  EXPECT_GT(checked, 40);
  std::printf("steady run: grf_off_axis_share up to %.4f over %d steps; trapezoid within %.1e\n", largest,
              checked, worst_gap);
}

}  // namespace
}  // namespace biped
