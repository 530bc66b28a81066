#pragma once
// Run configuration: the controller's parameters (all changeable between steps of a running
// simulation) and the run's set-up (integrator, initial condition; fixed once a run starts).
// One registry names every key with its unit, range and default; the command-line runner, the
// server and the viewer's forms are all built from it.

#include <array>
#include <limits>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "biped/model.hpp"

namespace biped {

/// `paper`: the three rules read literally; `regulated`: the three rules plus a speed regulator.
enum class ControllerMode { kPaper = 0, kRegulated = 1 };
/// How the paper-mode controller picks the touchdown angle.
enum class TouchdownPolicy { kFixed = 0, kMirror = 1 };
enum class IntegratorKind { kRk4 = 0, kDopri5 = 1 };
/// The ground profile a run has (biped/terrain.hpp builds it from TerrainParams).
enum class TerrainKind { kFlat = 0, kGrade = 1, kStep = 2, kRough = 3, kProfile = 4 };
/// The biped a run simulates: the paper's telescoping legs, or legs with a knee
/// (biped/articulated.hpp). Fixed when the run starts.
enum class ModelKind { kTelescoping = 0, kArticulated = 1 };
/// How the articulated model's knee is driven (the hip always has its motor).
///   torque          hip and knee torques are the transpose of the virtual leg's Jacobian
///                   applied to the controller's efforts (a hip torque on the virtual leg's
///                   angle, a force along it)
///   series_elastic  a spring and damper between a motor, an ideal position source, and the
///                   knee: in stance the motor holds the position whose spring pushes with R at
///                   touchdown; otherwise it goes to the knee flexion of the commanded length
///   passive_spring  a knee spring and damper about a rest angle; no knee motor
enum class KneeActuation { kTorque = 0, kSeriesElastic = 1, kPassiveSpring = 2 };

/// The ground under a run. Fixed when the run starts.
struct TerrainParams {
  TerrainKind kind = TerrainKind::kFlat;
  /// x where the grade, the step or the rough stretch begins, m.
  double start = 5.0;
  /// Grade: rise over run (0.05 is a 5 % uphill; negative runs downhill).
  double grade = 0.05;
  /// Step: height change at `start`, m (negative: a step down).
  double step = -0.05;
  /// Rough: largest height above or below the flat ground, m.
  double roughness = 0.02;
  /// Rough: distance between its vertices, m.
  double spacing = 0.25;
  /// Grade and rough: length of the stretch, m (flat after it).
  double length = 200.0;
  /// Rough: the generator's seed (the same seed, the same ground).
  double seed = 1.0;
  /// Profile: its vertices (x, z), m, in order (biped-sim --terrain FILE, createRun.terrain).
  /// Shared, so a copy of a configuration does not copy them.
  std::shared_ptr<const std::vector<std::array<double, 2>>> points;
};

/// Controller parameters. Every field may change between steps.
struct ControlParams {
  ControllerMode mode = ControllerMode::kPaper;
  /// R: constant stance-leg force along the leg, N; must exceed m g.
  double stance_force = 1400.0;
  /// Delta l: release when the stance leg reaches touchdown length + this, m.
  double leg_extension = 0.01;
  /// eta of the ERI (eq. 11): mean horizontal speed in stance over touchdown speed.
  double eta = 0.93;
  /// Regulator's target forward speed, m/s (regulated mode).
  double target_speed = 3.0;
  TouchdownPolicy touchdown_policy = TouchdownPolicy::kFixed;
  /// Touchdown angle of the landing leg from the vertical, rad (paper mode, fixed policy).
  double touchdown_angle = 0.30;
  /// Fraction of ground-speed matching in the landing leg's swing-back before touchdown (0: the
  /// leg is held still, 1: the foot arrives with no horizontal speed).
  double swing_back = 1.0;
  /// Swing-leg length while it swings forward, m.
  double retract_length = 0.5;
  /// Landing-leg length after the flight apex, m.
  double touchdown_length = 0.8;
  /// Torso pitch PD, N m/rad and N m s/rad.
  double torso_kp = 1500.0;
  double torso_kd = 250.0;
  /// Hip PD holding the swing leg in opposition during stance, N m/rad and N m s/rad. Its
  /// reaction is carried by the stance leg, so soft gains keep the GRF along the leg.
  double swing_kp = 300.0;
  double swing_kd = 30.0;
  /// Hip PD of the landing leg along its planned swing in flight, N m/rad and N m s/rad.
  double landing_kp = 1000.0;
  double landing_kd = 116.0;
  /// Prismatic PD of legs not in stance, N/m and N s/m.
  double length_kp = 4000.0;
  double length_kd = 120.0;
  /// Regulator: touchdown-angle gain on speed error, rad per m/s.
  double speed_kp = 0.1;
  /// Regulator: touchdown-angle gain on integrated speed error, rad per m.
  double speed_ki = 0.3;
  /// Regulator: bounds on the vertical touchdown speed it aims for, m/s. Within them the ERI's
  /// equilibrium at the nominal touchdown angle sets the hop; outside, the angle adapts instead.
  double min_vertical_speed = 0.5;
  double max_vertical_speed = 1.0;
  /// Regulator: largest rate at which it moves its reference towards a new target speed, m/s^2.
  double speed_ramp = 0.15;
  /// Regulator: fraction of the touchdown energy gap the leg extension corrects per step.
  double extension_kp = 0.5;
  /// Regulator: the swing foot keeps at least this height above the ground in stance, m.
  double ground_clearance = 0.08;
  /// Coulomb friction coefficient mu between foot and ground; +infinity (the default) is the
  /// paper's "friction sufficient to avoid slip". The ground's property, kept here because the
  /// regulated controller is told it: it plans within friction_share of it.
  double friction_coefficient = std::numeric_limits<double>::infinity();
  /// Regulator: the fraction of mu its touchdown angle and stance hip torque keep the planned
  /// ground force within (finite mu only; 0: it ignores mu, as before it was told).
  double friction_share = 0.9;
};

/// Everything that defines a run.
struct RunConfig {
  ControlParams control;
  IntegratorKind integrator = IntegratorKind::kRk4;
  /// Fixed step of RK4, or largest step of Dormand-Prince, s. RK4 keeps its step whatever the
  /// 1 ms output grid: ticks inside a step are served from the step's dense output.
  double dt = 0.002;
  /// Relative and absolute tolerance of Dormand-Prince.
  double rtol = 1e-9;
  double atol = 1e-11;
  /// Simulated duration, s; 0 means open-ended.
  double duration = 30.0;
  /// Initial forward speed, m/s (start at a flight apex).
  double initial_speed = 3.0;
  /// Initial hip height, m.
  double initial_height = 0.84;
  /// The run ends as a fall beyond this torso pitch, rad.
  double max_pitch = 0.8;
  /// The run ends as a fall when the hip sinks below this height, m.
  double min_hip_height = 0.35;
  /// A push: a force on the torso at its CM, in the world frame (x forward, z up), N. Live; a
  /// push of a given duration is two changes, on and off (Run::push).
  double push_force_x = 0.0;
  double push_force_z = 0.0;
  /// The run ends as a fall (the foot slid away) when a stance foot has slid this far, m.
  double max_slip = 0.2;
  TerrainParams terrain;
  /// The biped simulated (fixed at start).
  ModelKind model = ModelKind::kTelescoping;
  /// Articulated model: how the knee is driven (fixed at start).
  KneeActuation knee_actuation = KneeActuation::kTorque;
  /// Series elastic: stiffness, N m/rad, and damping, N m s/rad, of the spring between the knee
  /// motor and the knee.
  double series_stiffness = 1000.0;
  double series_damping = 35.0;
  /// Passive spring: knee spring stiffness, N m/rad, damping, N m s/rad, and rest flexion, rad.
  double knee_spring_stiffness = 500.0;
  double knee_spring_damping = 5.0;
  double knee_spring_rest_angle = 0.35;
};

enum class ParamKind { kNumber, kChoice };

/// One configurable key.
struct ParamSpec {
  std::string key;
  std::string unit;
  std::string description;
  ParamKind kind = ParamKind::kNumber;
  double min = 0.0;
  double max = 0.0;
  /// True when `min` itself is not allowed. `max` may be +infinity (then allowed, as "inf").
  bool min_exclusive = false;
  /// True when the key can change while a run is going.
  bool live = true;
  /// Allowed values of a choice key (index = stored value).
  std::vector<std::string> choices;
  /// Default value as text.
  std::string default_text;
};

/// Every key, in a stable order.
const std::vector<ParamSpec>& param_specs();
/// The spec of `key`, or nullptr.
const ParamSpec* find_param(std::string_view key);

/// Sets `key` from its text form ("1400", "regulated"). Throws `InvalidParameter` naming the key
/// and its range for an unknown key, text that does not parse, NaN/inf, or out-of-range values;
/// the configuration is unchanged when it throws.
void set_param(RunConfig& config, const Model& model, std::string_view key, std::string_view text);
/// Sets a numeric (or choice index) value; same checks.
void set_param(RunConfig& config, const Model& model, std::string_view key, double value);
/// Checks `text` as a value of `key` on its own, as set_param does, but without the checks
/// that involve other parameters (R against the weight, the leg lengths against each other).
void check_param_text(std::string_view key, std::string_view text);
/// Current value of `key` as a number (choice keys give their index).
double get_param(const RunConfig& config, std::string_view key);
/// Current value of `key` as text.
std::string get_param_text(const RunConfig& config, std::string_view key);
/// Checks every key and the cross-field rules (R > m g, retract < touchdown length, ...).
void validate(const RunConfig& config, const Model& model);

}  // namespace biped
