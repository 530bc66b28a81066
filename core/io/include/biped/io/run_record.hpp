#pragma once
// What a run leaves behind: its step metrics, its trajectory as CSV rows, and its summary JSON.
// biped-sim, the server and sweeps write the same formats through these functions.

#include <array>
#include <cstddef>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "biped/run.hpp"

namespace biped::io {

/// The CSV header row (no newline): t,x,z,vx,vz,pitch,phase,stance_leg,leg_angle,leg_length,
/// grf_x,grf_z,eri, then hip_x,hip_z,angle_0,angle_1,length_0,length_1, and slide (the stance
/// foot sliding: +1 forward, -1 backward, 0 sticking or in flight); for a model with knees
/// (`knees`) then knee_x_0,knee_z_0,knee_x_1,knee_z_1 (each knee's position, m).
const std::string& csv_header(bool knees = false);
/// Columns of the CSV of a model without knees (csv_header()).
inline constexpr std::size_t kCsvColumns = 20;
/// Columns of the CSV of a model with knees (csv_header(true)): the knees' four after the others.
inline constexpr std::size_t kCsvKneeColumns = kCsvColumns + 4;
/// Column of the phase in CsvValues: the Phase's index (0 flight, 1 stance), written as its name.
inline constexpr std::size_t kCsvPhaseColumn = 6;
/// Column of the stance leg in CsvValues (written as an integer).
inline constexpr std::size_t kCsvStanceLegColumn = 7;
/// Column of the slide in CsvValues (written as an integer).
inline constexpr std::size_t kCsvSlideColumn = 19;
/// One trajectory row as numbers, in csv_header(true) order (the knees' columns are zero for a
/// model without knees).
using CsvValues = std::array<double, kCsvKneeColumns>;
/// The values of a frame's row. leg_angle/leg_length are the stance leg's in stance and the
/// landing leg's in flight; stance_leg is -1 in flight.
CsvValues csv_values(const Frame& f, int landing_leg);
/// One CSV row (no newline) of those values: what every trajectory file holds; the knees'
/// columns only when `knees`.
std::string csv_row(const CsvValues& v, bool knees = false);
/// One CSV row (no newline) for a frame: csv_row(csv_values(f, landing_leg), f.has_knees).
std::string csv_row(const Frame& f, int landing_leg);

/// A step's metrics as JSON, one key per entry of BIPED_STEP_METRICS; a number that is not
/// finite is null.
nlohmann::json step_to_json(const StepMetrics& s);
/// The reverse of step_to_json, for recordings of any age: a missing or null number is NaN, a
/// missing integer 0, a missing flag false. Anything but an object gives a default StepMetrics.
StepMetrics step_from_json(const nlohmann::json& j);
/// The run summary: outcome, fall reason and time, mean speed over the last 10 s, energy, the
/// configuration in effect, the statistics (RunStats, with the options they used) and every step.
nlohmann::json summary_json(const Run& run, const StatsOptions& options = {});
/// A run's statistics as JSON (non-finite numbers as null).
nlohmann::json stats_json(const RunStats& stats, const StatsOptions& options);
/// All parameters of a configuration as {key: value} (choices as text).
nlohmann::json config_json(const RunConfig& config);

}  // namespace biped::io
