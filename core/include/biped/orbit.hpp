#pragma once
// Gait analysis: the stride map, its fixed points (periodic gaits) and their Floquet
// multipliers.
//
// The section is the flight apex (the CM's vertical speed is zero). It is met once per step,
// in the only phase whose dynamics are ballistic and whose controller memory is settled (the
// swing plan made at liftoff, the regulator's update made at liftoff); at the apex the landing
// leg's extension begins (rule 3's other half), so the apex is also where the controller itself
// draws a line. A touchdown or liftoff section would cut through an impact or a release.
//
// The map's state (ApexState, kApexStateSize numbers, apex_state_variables() names them) is
// the mechanical state without the forward position (the gait does not depend on where it is)
// and without the hip's vertical speed (fixed by the section: the CM's vertical speed is zero),
// in lead/trail labels (the leg that lands next first), and the controller memory the future
// depends on, its times made relative to the apex. One step of the map therefore relabels the
// legs: period 1 is one step. Memory a touchdown overwrites before reading (the touchdown
// length, the release length) is not state. In the paper's mode the regulator's memory (the last
// liftoff's place and time, its clock, reference and integral) is inert and held at zero.
//
// Neutral directions: translation in x is removed by dropping x; translation in time by the
// section. No other symmetry exists, so every multiplier counts. Memory entries the next step
// overwrites give multipliers 0 (they are listed, not hidden).

#include <atomic>
#include <complex>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "biped/model.hpp"
#include "biped/params.hpp"
#include "biped/simulation.hpp"

namespace biped {

inline constexpr int kApexStateSize = 25;
using ApexState = Eigen::Matrix<double, kApexStateSize, 1>;

struct StateVariable {
  const char* name;
  const char* unit;
  const char* description;
};
/// Names, units and meanings of the ApexState's entries, in order.
const std::vector<StateVariable>& apex_state_variables();

/// The reduced state of a simulation that is at a flight apex.
ApexState reduce_at_apex(const Simulation& sim);

/// One application of the stride map (or of its `period`-th power).
struct StrideResult {
  bool ok = false;
  std::string why;           // when not ok: the fall, or no apex in time
  ApexState next = ApexState::Zero();
  std::vector<StepMetrics> steps;  // the stances it went through, in order
  double duration = 0.0;     // simulated time from apex to apex, s
  double distance = 0.0;     // CM forward travel, m
};

/// The stride map of one configuration (its schedule and duration are not used: the map is of
/// the gait under fixed parameters).
class StrideMap {
 public:
  StrideMap(std::shared_ptr<const Model> model, RunConfig config, int period = 1);

  /// From the apex `s` through `period` steps to the next such apex.
  StrideResult apply(const ApexState& s) const;
  /// The map's Jacobian at `s` by central differences, each entry's step `relative_step` times
  /// max(1, |s_j|). Throws std::runtime_error when a perturbed stride fails.
  Eigen::Matrix<double, kApexStateSize, kApexStateSize> jacobian(const ApexState& s,
                                                                 double relative_step) const;
  /// The simulation placed at apex `s`, ready to run (a plain run from a map state).
  Simulation simulation_at(const ApexState& s) const;

  int period() const { return period_; }
  const RunConfig& config() const { return config_; }

 private:
  std::shared_ptr<const Model> model_;
  RunConfig config_;
  int period_;
};

/// The apex after `steps` touchdowns of a plain run of `config` (its schedule left out): a
/// starting guess for a fixed point. Empty, with `why`, when the run falls first. When
/// `apex_speeds` is given it receives the hip's forward speed (m/s) at the flight apex after
/// each step, the last being the returned apex's (the run is the same: it only stops there).
std::optional<ApexState> apex_after_steps(const std::shared_ptr<const Model>& model,
                                          const RunConfig& config, int steps, std::string* why,
                                          std::vector<double>* apex_speeds = nullptr);

struct OrbitOptions {
  int period = 1;
  /// Converged when max |P(s) - s| over the state is at most this.
  double tolerance = 1e-9;
  int max_iterations = 40;
  /// Relative step of the finite-difference Jacobian.
  double jacobian_step = 1e-6;
  /// Steps of a plain run that make the starting guess (when none is given).
  int warmup_steps = 20;
  /// When set and true, Newton stops at its next iteration (converged false, why "cancelled").
  const std::atomic<bool>* cancel = nullptr;
};

/// Checks what find_orbit is given: period in [1, 16], tolerance in [1e-14, 1], max_iterations
/// in [1, 1000], jacobian_step in [1e-10, 1e-2], warmup_steps in [0, 10000]. Throws
/// InvalidParameter naming the option ("period", "tolerance", "max_iterations",
/// "jacobian_step", "warmup") and its range.
void check_orbit_options(const OrbitOptions& options);

struct Orbit {
  bool converged = false;
  std::string why;  // when not converged
  int period = 1;
  int iterations = 0;
  double residual = 0.0;  // max |P(s) - s|
  ApexState state = ApexState::Zero();
  double speed = 0.0;        // mean forward CM speed over the orbit, m/s
  double stride_time = 0.0;  // apex to apex over the whole orbit, s
  std::vector<double> eri;   // per step of the orbit
  std::vector<StepMetrics> steps;
  /// Eigenvalues of the map's Jacobian at the fixed point, largest modulus first.
  std::vector<std::complex<double>> multipliers;
  double max_abs_multiplier = 0.0;
  bool stable = false;  // every multiplier inside the unit circle
  double wall_seconds = 0.0;
  /// The warm-up that made the starting guess: the hip's forward speed (m/s) at the apex after
  /// each step of the plain run, the last being where Newton started (empty when the guess was
  /// given). With state's hip_vx, the transient that approaches the orbit on the return map.
  std::vector<double> warmup_apex_speeds;
};

/// Newton shooting for a fixed point of the stride map from `guess`, then the Floquet
/// multipliers there. A failure to converge is an Orbit with converged false and `why`.
Orbit find_orbit(const std::shared_ptr<const Model>& model, const RunConfig& config, const ApexState& guess,
                 const OrbitOptions& options = {});
/// The same from the apex after options.warmup_steps steps of a plain run.
Orbit find_orbit(const std::shared_ptr<const Model>& model, const RunConfig& config,
                 const OrbitOptions& options = {});

/// Where a branch changes stability: a multiplier leaves the unit circle through -1 (a period
/// doubling: the gait starts to limp), through +1 (a fold: the branch turns back or
/// meets another), or as a complex pair (a Neimark-Sacker bifurcation: a quasi-periodic gait).
struct Bifurcation {
  enum class Kind { kPeriodDoubling, kFold, kNeimarkSacker };
  Kind kind = Kind::kPeriodDoubling;
  /// Located by bisection: the parameter lies in [lo, hi]; `value` is their middle.
  double value = 0.0;
  double lo = 0.0;
  double hi = 0.0;
  /// The crossing multiplier at the bracket's ends, inside (lo side or hi side, whichever is
  /// stable) and outside the unit circle.
  std::complex<double> inside, outside;
};
const char* to_string(Bifurcation::Kind kind);

struct BranchPoint {
  double value = 0.0;  // the parameter
  Orbit orbit;
};

struct Branch {
  std::string key;
  std::vector<BranchPoint> points;  // converged orbits, in the order of the parameter's walk
  std::vector<Bifurcation> bifurcations;
  /// False when the walk stopped before `to` (a fold, a fall, no convergence): `why` says where.
  bool complete = false;
  std::string why;
  double wall_seconds = 0.0;
};

struct ContinuationOptions {
  OrbitOptions orbit;
  int steps = 20;  // parameter intervals from `from` to `to`
  /// Halvings of a parameter interval where Newton does not converge, before the branch stops.
  int max_halvings = 4;
  /// Bisections that locate a bifurcation between two nodes.
  int locate_bisections = 10;
  /// Called with each node as it is found (the first included); returning false stops the
  /// walk (complete false, why "cancelled").
  std::function<bool(const BranchPoint&)> on_point;
};

/// Natural-parameter continuation of the periodic gait of `config` in `key` from `from` to `to`:
/// the orbit at `from` from a plain run's apex, each next one by Newton from the secant
/// prediction of the last two; the multipliers' crossings of the unit circle between nodes are
/// located by bisection. Throws InvalidParameter for a key that is unknown, not a number,
/// outside its range at either end, or one the gait does not depend on (the run's start and
/// duration), and for an empty range or a step count outside [1, 1000].
Branch continue_orbit(const std::shared_ptr<const Model>& model, const RunConfig& config, const std::string& key,
                      double from, double to, const ContinuationOptions& options = {});
/// The checks continue_orbit makes before it computes anything (the same InvalidParameter).
void check_continuation(const Model& model, const RunConfig& config, const std::string& key, double from,
                        double to, int steps);

/// The index of the ApexState entry called `name` (apex_state_variables), or -1.
int apex_state_index(const std::string& name);

/// Where one start of a basin of attraction goes.
struct BasinOutcome {
  enum class Kind { kFixedPoint, kOtherAttractor, kFell, kUndecided };
  Kind kind = Kind::kUndecided;
  int steps = 0;       // steps until it was decided
  int period = 0;      // kFixedPoint: the orbit's; kOtherAttractor: the one it settled on
  double speed = 0.0;  // mean forward CM speed over the last period of steps, m/s (0 if fell)
  double distance = 0.0;  // max |s - s*| to the nearest apex of the orbit at the last apex
  std::string detail;     // kFell: the fall reason
};
const char* to_string(BasinOutcome::Kind kind);

struct BasinOptions {
  int max_steps = 300;
  /// Reached the orbit when max |s - s*| over the state is below this at an apex.
  double tolerance = 1e-6;
};

/// The orbit's apexes, one per step (orbit.period of them), the first being orbit.state.
std::vector<ApexState> orbit_apexes(const std::shared_ptr<const Model>& model, const RunConfig& config,
                                    const Orbit& orbit);

/// Runs one plain simulation from `start` (an apex) until it reaches one of `apexes` (a
/// periodic orbit's), settles on another periodic sequence (of period up to 8: its apexes
/// recur to within tolerance / 100 while the orbit is more than 1000 tolerances away), falls,
/// or options.max_steps pass.
BasinOutcome basin_outcome(const std::shared_ptr<const Model>& model, const RunConfig& config,
                           const std::vector<ApexState>& apexes, const ApexState& start,
                           const BasinOptions& options = {});

/// The eigenvalues of `jacobian`, largest modulus first.
std::vector<std::complex<double>> floquet_multipliers(
    const Eigen::Matrix<double, kApexStateSize, kApexStateSize>& jacobian);

}  // namespace biped
