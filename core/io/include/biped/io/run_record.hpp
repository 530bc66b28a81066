#pragma once
// What a run leaves behind: its step metrics, its trajectory as CSV rows, and its summary JSON.
// The command-line runner and the server write the same formats through this one recorder.

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "biped/simulation.hpp"

namespace biped::io {

/// The CSV header row (no newline): t,x,z,vx,vz,pitch,phase,stance_leg,leg_angle,leg_length,
/// grf_x,grf_z,eri, then hip_x,hip_z,angle_0,angle_1,length_0,length_1.
const std::string& csv_header();
/// One CSV row (no newline) for a frame. leg_angle/leg_length are the stance leg's in stance and
/// the landing leg's in flight; stance_leg is -1 in flight.
std::string csv_row(const Frame& f, int landing_leg);

/// Collects step metrics from a simulation's events.
class StepLog {
 public:
  /// Call after every advance_to with the simulation's events.
  void collect(const Simulation& sim);
  const std::vector<StepMetrics>& steps() const { return steps_; }

 private:
  std::vector<StepMetrics> steps_;
};

/// A step's metrics as JSON, one key per entry of BIPED_STEP_METRICS; a number that is not
/// finite is null.
nlohmann::json step_to_json(const StepMetrics& s);
/// The reverse of step_to_json, for recordings of any age: a missing or null number is NaN, a
/// missing integer 0, a missing flag false. Anything but an object gives a default StepMetrics.
StepMetrics step_from_json(const nlohmann::json& j);
/// The run summary: outcome, fall reason and time, mean speed over the last 10 s, the
/// configuration and every step.
nlohmann::json summary_json(const Simulation& sim, const std::vector<StepMetrics>& steps,
                            const std::string& scenario);
/// All parameters of a configuration as {key: value} (choices as text).
nlohmann::json config_json(const RunConfig& config);

}  // namespace biped::io
