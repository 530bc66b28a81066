#pragma once
// Parameter sweeps: a base scenario, fixed overrides, and a grid (Cartesian product, in the order
// given) or an explicit list of points. Each point is an independent, deterministic run; its row
// in the results table summarises the outcome. A shard i/N computes every N-th point, so pieces
// computed on different machines concatenate (sorted by `index`) into the single-machine table.
//
// Sweep file (JSON):
//   {
//     "scenario": "steady",                       // required
//     "set": {"controller": "regulated"},         // optional fixed overrides
//     "grid": [{"key": "stance_force", "values": [1050, 1400, 1750]},
//              {"key": "initial_speed", "values": [2.5, 3.0]}],
//     // or "grid": {"stance_force": [...], ...}  (file order), or
//     // "points": [{"stance_force": 1050}, {"stance_force": 1750, "leg_extension": 0.02}]
//     "duration": 30,                             // optional, s (default: the scenario's)
//     "speed_window": 10,                         // optional, s: mean speed over the last ...
//     "settle_steps": 10,                         // optional: steps skipped in step statistics
//     "changes": [{"t": 5, "key": "stance_force", "value": 1500}]
//                                                 // optional: live changes at simulated times
//                                                 // (on the 1 ms grid), as a client makes them
//     "analysis": "orbit",                        // optional: "run" (default) runs each point;
//                                                 // "orbit" finds each point's periodic gait and
//                                                 // its multipliers; "basin" runs each point from
//                                                 // the base run's orbit with the grid's apex
//                                                 // variables replaced (docs/stability.md)
//     "period": 1, "warmup": 20,                  // optional, orbit and basin: steps per period,
//                                                 // and steps of the plain run that start Newton
//     "max_steps": 300                            // optional, basin: steps before "undecided"
//   }

#include <cstddef>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "biped/params.hpp"
#include "biped/run.hpp"

namespace biped::io {

struct SweepPoint {
  int index = 0;
  /// The point's own values (grid or list), in the sweep's key order.
  std::vector<std::pair<std::string, std::string>> values;
};

enum class SweepAnalysis { kRun, kOrbit, kBasin };

/// A basin sweep's target: the base run's orbit, found once per sweep (sweep.cpp).
struct BasinTarget;

struct SweepSpec {
  std::string scenario;
  SweepAnalysis analysis = SweepAnalysis::kRun;
  int period = 1;         // orbit sweeps
  int warmup_steps = 20;  // orbit sweeps
  int max_steps = 300;    // basin sweeps
  /// Basin sweeps: the orbit every point starts from, shared by the points (and threads).
  std::shared_ptr<BasinTarget> basin;
  std::vector<std::pair<std::string, std::string>> fixed;
  /// Keys that vary, in column order.
  std::vector<std::string> keys;
  /// The points of the shard that was parsed (all of them for shard 0/1), in index order.
  std::vector<SweepPoint> points;
  /// Points in the whole sweep, every shard's.
  long total_points = 0;
  double duration = 0.0;  // 0: the scenario's
  double speed_window = kDefaultSpeedWindow;
  int settle_steps = kDefaultSettleSteps;
  /// Live changes every point makes, at their ticks.
  std::vector<LiveChange> changes;
};

/// Most points one sweep (or one shard of a sweep) may have.
constexpr std::size_t kMaxSweepPoints = 10'000'000;
/// Most points a whole sweep may have, all its shards together (a point's index is an int).
constexpr long kMaxSweepTotalPoints = 2'147'483'647;

/// A sweep (or shard) of more points than its parser allows, refused before any point is made.
class SweepTooLarge : public InvalidParameter {
 public:
  SweepTooLarge(const std::string& field, double points, std::size_t max_points, int shards);
  /// The point count refused: the shard's (a grid's product, so possibly beyond any integer type).
  double points() const noexcept { return points_; }
  std::size_t max_points() const noexcept { return max_points_; }

 private:
  double points_;
  std::size_t max_points_;
};

/// Which points to make: shard `index` of `count` has the points whose index is `index` mod
/// `count`.
struct Shard {
  int index = 0;
  int count = 1;
};

/// Parses and validates a sweep. Only the points of `shard` are made, so a shard costs time and
/// memory in its own points, not the whole sweep's. Every field and value of the file is checked
/// (each grid value against its parameter's range); each point of the shard has its whole
/// configuration checked. Throws InvalidParameter naming the field (e.g. "grid[1].values[2]",
/// "point 7: stance_force"), or SweepTooLarge for a shard of more than `max_points` (at most
/// kMaxSweepPoints) points or a sweep of more than kMaxSweepTotalPoints, so a refused sweep
/// costs no more than reading its text.
SweepSpec parse_sweep(const std::string& json_text, const Model& model,
                      std::size_t max_points = kMaxSweepPoints, Shard shard = {});
SweepSpec load_sweep_file(const std::string& path, const Model& model, Shard shard = {});

/// The configuration and schedule of one point.
RunConfig point_config(const SweepSpec& spec, const SweepPoint& point, const Model& model);

struct SweepRow {
  int index = 0;
  std::vector<std::pair<std::string, std::string>> values;
  bool fell = false;
  std::string fall_reason;
  double fall_time = 0.0;
  double sim_time = 0.0;
  /// The run's statistics (Run::stats with the sweep's settle_steps and speed_window).
  RunStats stats;
};

/// Runs one point to its end (deterministic: the same point gives the same row).
SweepRow run_point(const SweepSpec& spec, const SweepPoint& point,
                   const std::shared_ptr<const Model>& model);

/// Computes one point (a run, or an orbit for an orbit sweep) and gives its row of the table:
/// what `biped-sim sweep` and the server's sweeps write.
std::string point_csv_row(const SweepSpec& spec, const SweepPoint& point,
                          const std::shared_ptr<const Model>& model);

/// Called after each point a sweep_table computes: points done so far, points in all.
using SweepProgress = std::function<void(std::size_t done, std::size_t total)>;

/// Computes the points of `spec` (the shard's that were parsed) on `jobs` threads (at least 1;
/// the calling thread is one of them) and gives the table, header first, one line a row in
/// index order: what `biped-sim sweep` writes. `on_point` is called from the computing threads,
/// one call at a time. When a point fails the others stop and its error is thrown.
std::string sweep_table(const SweepSpec& spec, const std::shared_ptr<const Model>& model, int jobs,
                        const SweepProgress& on_point = {});

/// The results table's header and rows, CSV without a trailing newline.
std::string sweep_csv_header(const SweepSpec& spec);
std::string sweep_csv_row(const SweepRow& row);
nlohmann::json sweep_row_json(const SweepRow& row);

/// What a sweep computes, without running it: scenario, duration, statistics settings, the point
/// count and the table's header, every parameter of the base run (the scenario with the sweep's
/// fixed overrides; swept keys show their base value) and the model. A results table kept with
/// this says exactly what produced it.
nlohmann::ordered_json sweep_description(const SweepSpec& spec, const Model& model);

/// Parses "i/N" (0 <= i < N); throws InvalidParameter("shard") otherwise.
std::pair<int, int> parse_shard(const std::string& text);

}  // namespace biped::io
