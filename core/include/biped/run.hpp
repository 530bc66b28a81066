#pragma once
// The run driver: the one place where a run advances.
//
// A `Run` owns a `Simulation` and advances it on the 1 ms output grid (tick k ends at simulated
// time k * kTickSeconds, whatever the integrator does inside a tick). Live parameter changes
// land between two ticks and are logged with the tick they followed, so a run's trajectory is a
// function of its spec (scenario, configuration, schedule) and its change log only: a `Run`
// built with that log replays it tick for tick, bit for bit. The server, biped-sim, sweeps,
// recordings, benchmarks and analyses all drive runs through this class.
//
// Events: after each `tick()` (and after each `change()`) `events()` holds what happened, in
// order. A live change's `kParamChange` event is built here; a scheduled change's by the
// simulation; both look the same. A replayed change emits its event at the start of the tick
// that follows it, so a replay's event stream equals the live run's.
//
// Statistics: `stats()` is the single definition of a run's summary numbers (mean speed, ERI
// mean and spread, step period, ...), used by biped-sim's summary, the server's summary
// download and the sweep table alike.

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "biped/params.hpp"
#include "biped/scenario.hpp"
#include "biped/simulation.hpp"

namespace biped {

/// Length of one output tick, s: the grid of every trajectory row, frame and live change.
inline constexpr double kTickSeconds = 1e-3;
/// Steps at the start of a run left out of its step statistics (the gait settling in).
inline constexpr int kDefaultSettleSteps = 10;
/// Window of the mean forward speed in a run's statistics, s.
inline constexpr double kDefaultSpeedWindow = 10.0;

/// What defines a run before it starts.
struct RunSpec {
  /// Scenario name (for summaries).
  std::string scenario;
  RunConfig config;
  /// Scheduled changes (the scenario's, scaled to this configuration).
  std::vector<ScheduledChange> schedule;
};

/// The spec of `scenario` run with `config` (the scenario's configuration after overrides).
RunSpec make_run_spec(const Scenario& scenario, const RunConfig& config);

/// A parameter value as a request gives it: a number, or the text of a choice or number.
struct ParamSetting {
  std::string key;
  bool is_text = false;
  std::string text;
  double number = 0.0;
};

/// A live change as logged: applied after the run reached tick `tick` (simulated time `t`, s).
struct LiveChange {
  long tick = 0;
  double t = 0.0;
  std::string key;
  bool is_text = false;
  std::string text;
  double number = 0.0;
};

/// Summary numbers of a run. Step statistics are over completed stances (a known contact
/// time) after the first `settle_steps`; NaN when there are none.
struct RunStats {
  /// Mean CM forward speed over the last `speed_window` seconds, m/s.
  double mean_speed = 0.0;
  /// Touchdowns so far.
  int steps = 0;
  /// Completed stances the step statistics use.
  int stances = 0;
  /// ERI (eq. 11): mean and standard deviation.
  double eri_mean = 0.0, eri_sd = 0.0;
  /// Mean time between touchdowns, s.
  double step_period = 0.0;
  /// Mean contact time and mean flight time after a stance, s.
  double contact_time = 0.0, flight_time = 0.0;
  /// Mean touchdown angle from the vertical, rad, and downward CM speed at touchdown, m/s.
  double touchdown_angle = 0.0, touchdown_vz = 0.0;
  /// Largest angle between the GRF and the leg axis, rad, and largest |F_x/F_z|.
  double max_grf_leg_angle = 0.0, max_friction_ratio = 0.0;
};

struct StatsOptions {
  int settle_steps = kDefaultSettleSteps;
  /// s, at most Simulation::kMaxSpeedWindow.
  double speed_window = kDefaultSpeedWindow;
};

/// How a run keeps its history.
struct RunOptions {
  /// Keep every stance's metrics (steps(), stats()). A long live run that only streams its
  /// steps (the server's: its summary is made by a replay) keeps none and its memory stays flat.
  bool keep_steps = true;
};

/// The kParamChange event of a change to `spec`'s key at `t` (value: the number, or a
/// choice's index).
Event param_change_event(double t, const ParamSpec& spec, double value);

class Run {
 public:
  /// Validates the spec (throws InvalidParameter) and places the biped at its start.
  /// `replay` is a change log to apply at its ticks (as `change()` would have), oldest first.
  Run(std::shared_ptr<const Model> model, RunSpec spec, std::vector<LiveChange> replay = {},
      RunOptions options = {});
  /// A fork: a copy of `other` as it is now (state, spec, change log, step log), which goes on
  /// exactly as `other` would, and whose past a replay of its spec and log reproduces.
  Run(const Run& other);
  Run& operator=(const Run&) = delete;

  /// Advances one tick of kTickSeconds (applying the replayed changes due first). Returns
  /// false, doing nothing, once the run has ended (fallen or finished).
  bool tick();
  /// Applies live changes now, between two ticks: all of them or, when one is refused
  /// (unknown key, out of range, fixed at start, or a configuration the model rejects),
  /// none, with InvalidParameter naming the key. Logs them and puts their events in
  /// `events()`. Returns the logged changes.
  std::vector<LiveChange> change(const std::vector<ParamSetting>& settings);
  /// A push: a force (N, world frame: x forward, z up) on the torso at its CM for `duration` s
  /// (whole ticks, at least one, at most kMaxPushSeconds), starting now. It is two live changes
  /// of push_force_x and push_force_z, the second made by the run itself when the push ends;
  /// both are logged, so a replay repeats it. A push while another is on replaces it (the
  /// earlier one's end is dropped). Refused as change() refuses (the force's keys and range),
  /// or with InvalidParameter("duration", ...). Returns the simulated times it starts and ends.
  struct PushTimes {
    double start = 0.0;
    double end = 0.0;
  };
  PushTimes push(double force_x, double force_z, double duration);
  static constexpr double kMaxPushSeconds = 10.0;
  /// A push and what followed it: pushes are told from the push force turning on and off
  /// (Run::push, a client's changes of push_force_x/z, a replay's), and the run recovers when
  /// the CM's forward speed at kRecoverHold flight apexes in a row after the push's end is
  /// within kRecoverTolerance of its speed at the last apex before the push.
  struct PushRecord {
    double start = 0.0;
    double end = std::nan("");  // s; NaN while the push is on
    double force_x = 0.0, force_z = 0.0;
    /// CM forward speed at the last apex before the push (or at its start), m/s.
    double speed_before = 0.0;
    /// Apexes after the end until the speed was back (the first of the kRecoverHold); -1
    /// while it is not (yet).
    int recovery_steps = -1;
    /// The run fell before it recovered.
    bool fell = false;
    int apexes_after = 0;
    int within = 0;
  };
  static constexpr double kRecoverTolerance = 0.05;
  static constexpr int kRecoverHold = 3;
  /// Every push so far, in order (a push that replaced another ends that one).
  const std::vector<PushRecord>& pushes() const { return pushes_; }
  /// Starts the run again from its spec: tick 0, empty change log and step log.
  void reset();

  /// Events of the last tick() or change(), oldest first.
  const std::vector<Event>& events() const { return events_; }
  /// Events the simulation could not buffer in the last tick (beyond its capacity).
  int events_dropped() const { return sim_->events_dropped(); }

  long tick_index() const { return tick_; }
  bool done() const { return sim_->done(); }
  const Simulation& sim() const { return *sim_; }
  const RunSpec& spec() const { return spec_; }
  /// The configuration in effect now (after scheduled and live changes).
  const RunConfig& config() const { return sim_->config(); }
  Frame frame() const { return sim_->frame(); }
  /// The landing leg (the leg a trajectory row reports in flight).
  int landing_leg() const { return sim_->state().memory.lead_leg; }
  /// Every live change so far, in order.
  const std::vector<LiveChange>& changes() const { return changes_; }
  /// Every stance so far (its metrics as final as they are known), in order; empty when the
  /// run keeps no steps (RunOptions::keep_steps).
  const std::vector<StepMetrics>& steps() const { return steps_; }
  RunStats stats(const StatsOptions& options = {}) const;

 private:
  void apply(const LiveChange& c);
  void collect(const Event& e);
  // pushes begin and end with the push force; at an apex, recovery is checked
  void track_push();
  void on_apex();

  std::shared_ptr<const Model> model_;
  RunSpec spec_;
  RunOptions options_;
  std::unique_ptr<Simulation> sim_;
  long tick_ = 0;
  std::vector<LiveChange> changes_;
  std::vector<LiveChange> replay_;
  std::size_t next_replay_ = 0;
  // changes the run makes itself at a later tick (a push's end), in tick order
  std::vector<LiveChange> pending_;
  std::vector<StepMetrics> steps_;
  std::vector<Event> events_;
  std::vector<PushRecord> pushes_;
  // CM forward speed at the latest apex (NaN before the first), m/s
  double last_apex_vx_ = std::nan("");
};

/// Parses "T:KEY=VALUE" (a live change at simulated time T s, on the 1 ms grid). Throws
/// InvalidParameter("change", ...) naming what is wrong.
LiveChange parse_change(const std::string& text);

/// Checks that every change of a run of `config` falls before its end (config.duration s; an
/// open-ended run takes any). Throws InvalidParameter("change", ...) naming the first that does
/// not.
void check_change_times(const RunConfig& config, const std::vector<LiveChange>& changes);

/// Parses "T:FX,FZ,DURATION" (a push of force (FX, FZ) N on the torso from simulated time T s
/// for DURATION s, both on the 1 ms grid) into the four changes Run::push makes: push_force_x
/// and push_force_z at T, and both back to 0 at T + DURATION. Throws InvalidParameter("push",
/// ...) naming what is wrong.
std::vector<LiveChange> parse_push(const std::string& text);

}  // namespace biped
