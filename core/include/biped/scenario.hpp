#pragma once
// The paper's experiments (Section VIII) as data: a base configuration, a schedule of parameter
// changes, and for a study over a parameter the values it takes.

#include <string>
#include <vector>

#include "biped/params.hpp"
#include "biped/simulation.hpp"

namespace biped {

struct Scenario {
  std::string name;
  std::string description;
  RunConfig config;
  /// Parameter whose values the scenario studies (empty for a single run), and those values.
  std::string study_key;
  std::vector<double> study_values;
};

const std::vector<Scenario>& scenarios();
/// The scenario called `name`; throws `InvalidParameter` (field "scenario") listing the names.
const Scenario& find_scenario(const std::string& name);
/// The scenario's schedule for a run configured as `config` (after overrides): e.g. the
/// acceleration's R steps are multiples of the run's own R.
std::vector<ScheduledChange> scenario_schedule(const Scenario& scenario, const RunConfig& config);

}  // namespace biped
