#pragma once
// How hard a push the gait survives: pushes of a given duration on the torso at a stated phase
// of a stated step, their outcome (a fall, or the steps until the speed is back), and by
// bisection on the impulse the largest push, forward or backward, that does not end in a fall.

#include <atomic>
#include <memory>
#include <string>

#include "biped/run.hpp"

namespace biped {

enum class PushPhase { kApex = 0, kTouchdown };
const char* to_string(PushPhase phase);

struct PushLimitOptions {
  /// The push's duration, s (whole ticks, at most Run::kMaxPushSeconds).
  double duration = 0.1;
  /// The push starts at the first tick after this event of step `at_step` (counted from 1).
  PushPhase phase = PushPhase::kApex;
  int at_step = 20;
  /// Simulated seconds after the push's end that it must run without a fall to survive.
  double settle_s = 10.0;
  /// Recovered: the CM's forward speed at a flight apex within this fraction of its speed at
  /// the apex before the push, at `recover_hold` apexes in a row.
  double recover_tolerance = 0.05;
  int recover_hold = 3;
  /// The largest impulse tried, N s, and the halvings of the bracket.
  double max_impulse = 300.0;
  int bisections = 12;
  /// Set to stop at the next trial (the answer then says why).
  const std::atomic<bool>* cancel = nullptr;
};

/// What one push did.
struct PushTrial {
  /// Impulse, N s (the force times the duration; its sign the direction).
  double impulse = 0.0;
  bool fell = false;
  std::string fall_reason;  // when it fell
  double fall_time = 0.0;   // s, when it fell
  /// Apexes after the push's end until the speed was back (-1: not within the settle time).
  int recovery_steps = -1;
};

struct PushLimit {
  /// +1 forward, -1 backward.
  int direction = 1;
  /// False when there is no bracket (`why`: the run falls unpushed, or survives `max_impulse`).
  bool found = false;
  std::string why;
  /// The push starts at this simulated time, s, when the CM moves at `speed_before`, m/s.
  double push_time = 0.0;
  double speed_before = 0.0;
  /// The largest impulse found to survive and the smallest found to fall, N s (magnitudes).
  double survives = 0.0;
  double falls = 0.0;
  PushTrial at_survives, at_falls;
  int trials = 0;
  double wall_seconds = 0.0;
};

/// The run `spec` advanced to the start of the push the options state: the first tick after
/// the event. Throws InvalidParameter("at_step", ...) when the run ends or falls first.
Run run_to_push(const std::shared_ptr<const Model>& model, const RunSpec& spec, const PushLimitOptions& options);

/// A push of force (fx, fz) N for options.duration from `at` (which is not changed).
PushTrial push_trial(const Run& at, double fx, double fz, const PushLimitOptions& options);

/// The largest forward (`direction` +1) or backward (-1) horizontal push the run survives, by
/// bisection on the impulse (assumed monotonic: a push that is survived, all smaller are).
/// Bad options throw InvalidParameter naming the field.
PushLimit find_push_limit(const std::shared_ptr<const Model>& model, const RunSpec& spec, int direction,
                          const PushLimitOptions& options = {});

void check_push_limit_options(const PushLimitOptions& options);

/// Where the gait stops surviving as one parameter goes from a value it survives to one it falls
/// at: the smallest friction coefficient, the steepest grade, the highest step.
struct ParameterLimit {
  std::string key;
  /// False when there is no bracket (`why`: the run falls at `survives_at`, or survives
  /// `falls_at`).
  bool found = false;
  std::string why;
  /// The value nearest the boundary found to survive the whole run, and the nearest found to fall.
  double survives = 0.0;
  double falls = 0.0;
  /// The fall at `falls`: its reason and simulated time, s.
  std::string fall_reason;
  double fall_time = 0.0;
  int trials = 0;
  double wall_seconds = 0.0;
};

/// The boundary in `key` between a run of `spec` that lasts its whole duration and one that
/// falls, by bisection between `survives_at` and `falls_at` (assumed monotonic between them:
/// the bracket found is one boundary). Each trial sets `key` before the run starts (live or
/// not). A bad key or value throws InvalidParameter naming it; the spec must have a duration.
ParameterLimit find_parameter_limit(const std::shared_ptr<const Model>& model, const RunSpec& spec,
                                    const std::string& key, double survives_at, double falls_at,
                                    int bisections = 12, const std::atomic<bool>* cancel = nullptr);

}  // namespace biped
