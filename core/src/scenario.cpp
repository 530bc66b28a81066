#include "biped/scenario.hpp"

#include <cmath>

namespace biped {

const std::vector<Scenario>& scenarios() {
  static const std::vector<Scenario> list = [] {
    std::vector<Scenario> out;
    Scenario steady;
    steady.name = "steady";
    steady.description =
        "Section VIII.B: released in flight at 3 m/s, R = 1400 N, delta l = 1 cm, 30 s";
    steady.config.duration = 30.0;
    out.push_back(steady);

    // Two other readings of the literal rules, both inside the paper's "20-30 degrees" of leg
    // angle (docs/reproduction.md): where they settle, and why `steady` keeps 0.30 rad.
    Scenario slow = steady;
    slow.name = "steady-slow";
    slow.description =
        "the steady run under the literal rules at a touchdown angle of 0.52 rad (30 deg): it "
        "settles within a few steps on a stable gait at 2.40 m/s, ERI 1.07";
    slow.config.control.touchdown_angle = 0.52;

    Scenario saddle = steady;
    saddle.name = "steady-saddle";
    saddle.description =
        "the steady run under the literal rules at a touchdown angle of 0.50 rad, where their "
        "3 m/s gait (ERI 0.99) is unstable: released at 3 m/s it leaves it for a gait at 2.32 m/s";
    saddle.config.control.touchdown_angle = 0.50;

    Scenario no_ext = steady;
    no_ext.name = "no-extension";
    no_ext.description = "Section VIII.B: the steady run with delta l = 0, which slows down";
    no_ext.config.control.leg_extension = 0.0;
    no_ext.config.duration = 20.0;
    out.push_back(no_ext);

    Scenario accel = steady;
    accel.name = "accelerate";
    accel.description =
        "Section VIII.C: delta l 1 -> 2 cm at 4 s and -> 1.5 cm at 18 s, R +5 % every 2 s in "
        "between; the regulator's target speed 3 -> 4 m/s at 4 s";
    accel.config.duration = 40.0;
    out.push_back(accel);

    Scenario robust = steady;
    robust.name = "robustness";
    robust.description = "Section VI.C: the steady run for R from 1050 to 1750 N (+-25 %)";
    robust.study_key = "stance_force";
    robust.study_values = {1050.0, 1225.0, 1400.0, 1575.0, 1750.0};
    out.push_back(robust);
    out.push_back(slow);
    out.push_back(saddle);

    // the ground (docs/reproduction.md, "Ground and disturbances"): the steady run's release
    // on a 5 % grade from x = 5 m, down a 5 cm step at x = 10 m, and over seeded rough ground
    Scenario uphill = steady;
    uphill.name = "uphill";
    uphill.description = "the steady run onto a 5 % uphill grade that begins at x = 5 m";
    uphill.config.terrain.kind = TerrainKind::kGrade;
    uphill.config.terrain.start = 5.0;
    uphill.config.terrain.grade = 0.05;
    out.push_back(uphill);

    Scenario step_down = steady;
    step_down.name = "step-down";
    step_down.description = "the steady run down a 5 cm step at x = 10 m";
    step_down.config.terrain.kind = TerrainKind::kStep;
    step_down.config.terrain.start = 10.0;
    step_down.config.terrain.step = -0.05;
    out.push_back(step_down);

    Scenario rough = steady;
    rough.name = "rough";
    rough.description =
        "the steady run over rough ground from x = 2 m: heights within +-2 cm every 25 cm, seed 1";
    rough.config.terrain.kind = TerrainKind::kRough;
    rough.config.terrain.start = 2.0;
    rough.config.terrain.roughness = 0.02;
    rough.config.terrain.spacing = 0.25;
    rough.config.terrain.seed = 1.0;
    out.push_back(rough);
    return out;
  }();
  return list;
}

const Scenario& find_scenario(const std::string& name) {
  std::string names;
  for (const Scenario& s : scenarios()) {
    if (s.name == name) return s;
    names += (names.empty() ? "" : ", ") + s.name;
  }
  throw InvalidParameter("scenario", "unknown scenario '" + name + "'; known: " + names);
}

std::vector<ScheduledChange> scenario_schedule(const Scenario& scenario, const RunConfig& config) {
  std::vector<ScheduledChange> out;
  if (scenario.name != "accelerate") return out;
  out.push_back({4.0, "leg_extension", 0.02});
  out.push_back({4.0, "target_speed", 4.0});
  // "every 2 s, the actuated force was increased by 5 %" between 4 s and 18 s
  for (int k = 1; k <= 7; ++k) {
    out.push_back({4.0 + 2.0 * (k - 1), "stance_force",
                   config.control.stance_force * std::pow(1.05, k)});
  }
  out.push_back({18.0, "leg_extension", 0.015});
  return out;
}

}  // namespace biped
