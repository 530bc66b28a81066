#pragma once
// The paper's three-rule controller (Sections V and VII), with the flight-phase choices the paper
// leaves open made explicit (docs/controller.md), and an optional speed regulator.
//
// In every phase one leg is *driven* by a hip PD and the other leg carries the hip torque that
// keeps the torso upright (rule 1): in stance the swing leg is driven into opposition of the
// stance leg (rule 2) and the stance leg reacts; in flight the landing leg is driven to its
// touchdown angle and the trailing leg reacts. The stance leg pushes with the constant force R
// and is released at its touchdown length plus the extension delta-l (rule 3).
//
// The controller reads only what a robot could sense: joint angles and rates, the CM velocity
// (from an IMU and kinematics), contact, and lengths it recorded itself at touchdown.

#include "biped/dynamics.hpp"
#include "biped/params.hpp"

namespace biped {

/// What the controller remembers between events. Changes only at events (touchdown, liftoff,
/// apex), never inside an integration step, so the closed-loop vector field is smooth per step.
struct ControllerMemory {
  /// Leg in stance, or -1 in flight.
  int stance_leg = -1;
  /// In flight: the leg that will land next.
  int lead_leg = 0;
  /// In flight: past the apex, the landing leg is extended to its touchdown length.
  bool lead_extending = false;
  /// Touchdown angle commanded for the coming touchdown, rad.
  double touchdown_angle = 0.3;
  /// Leg length measured at the last touchdown (l_bi), m.
  double touchdown_length = 0.8;
  /// Stance release length l_bi + delta-l in effect, m.
  double release_length = 0.81;
  /// Leg extension delta-l in effect for this stance, m.
  double leg_extension = 0.01;
  /// The stance leg has passed its shortest length; release is armed.
  bool compression_done = false;
  /// Leg angle at the last liftoff, rad.
  double last_liftoff_angle = 0.3;
  /// Landing-leg swing plan, made at liftoff: a cubic from (angle0, rate0) at swing_start to
  /// (angle1, rate1) at swing_start + swing_duration, then a constant-rate swing-back.
  double swing_start = 0.0;
  double swing_duration = 0.1;
  double swing_angle0 = 0.3;
  double swing_rate0 = 0.0;
  double swing_angle1 = 0.3;
  double swing_rate1 = 0.0;
  /// The planned swing has ended (an event); the leg now swings back at swing_rate1.
  bool swing_done = false;
  /// CM forward position and time at the last liftoff, for the stride-average speed.
  double last_liftoff_cm_x = 0.0;
  double last_liftoff_time = -1.0;
  /// Regulator: the speed it currently aims for, ramping towards target_speed, m/s.
  double reference_speed = 3.0;
  /// Regulator: integrated speed error, m.
  double speed_error_integral = 0.0;
  /// Time of the last regulator update, s.
  double last_regulator_time = 0.0;
  /// Height of the last foothold, m (0 before the first): the ground the controller plans its
  /// flight and the swing foot's clearance against. A robot knows it from its leg's kinematics
  /// at touchdown; it does not see the ground ahead.
  double ground_height = 0.0;
};

/// The whole-body CM the event hooks read (a robot's IMU and kinematics), in W: position, m,
/// and velocity, m/s. The hooks without it compute it from the telescoping model's closed form;
/// another model (the articulated one, whose `q` the controller sees as its virtual legs) passes
/// its own.
struct BodyCm {
  Vec2 position = Vec2::Zero();
  Vec2 velocity = Vec2::Zero();
};
BodyCm closed_form_cm(const Model& model, const VecQ& q, const VecQ& qd);

/// Joint efforts for the current state.
Actuation control(const Model& model, const ControlParams& params, const ControllerMemory& memory,
                  double t, const VecQ& q, const VecQ& qd);
/// The same with the body angles' sines and cosines of `q` already computed (bit for bit).
Actuation control(const Model& model, const ControlParams& params, const ControllerMemory& memory,
                  double t, const VecQ& q, const VecQ& qd, const Trig& trig);

/// Downward CM speed at touchdown of the equilibrium gait at the target speed and the nominal
/// touchdown angle: eq. (10) solved for v_zi, m/s.
double equilibrium_vertical_speed(const Model& model, const ControlParams& params, double speed);

/// The vertical touchdown speed the regulator aims for: equilibrium_vertical_speed kept within
/// [min_vertical_speed, max_vertical_speed], m/s.
double regulated_vertical_speed(const Model& model, const ControlParams& params, double speed);

/// Event hooks: each updates the memory at an event, given the state at that instant.
void on_touchdown(const Model& model, const ControlParams& params, ControllerMemory& memory,
                  const VecQ& q, const VecQ& qd, int leg);
void on_touchdown(const Model& model, const ControlParams& params, ControllerMemory& memory,
                  const VecQ& q, const VecQ& qd, int leg, const BodyCm& cm);
void on_liftoff(const Model& model, const ControlParams& params, ControllerMemory& memory,
                const VecQ& q, const VecQ& qd, double t);
void on_liftoff(const Model& model, const ControlParams& params, ControllerMemory& memory,
                const VecQ& q, const VecQ& qd, double t, const BodyCm& cm);
void on_apex(ControllerMemory& memory);
/// Memory for a run that starts in flight with leg 0 landing first.
ControllerMemory initial_memory(const Model& model, const ControlParams& params, const VecQ& q,
                                const VecQ& qd);
ControllerMemory initial_memory(const Model& model, const ControlParams& params, const VecQ& q,
                                const VecQ& qd, const BodyCm& cm);
/// Plans the landing leg's swing from its current angle and rate to the touchdown angle, timed
/// to arrive when the ballistic flight brings the hip to touchdown height.
void plan_swing(const Model& model, const ControlParams& params, ControllerMemory& memory,
                double t, const VecQ& q, const VecQ& qd);
void plan_swing(const Model& model, const ControlParams& params, ControllerMemory& memory,
                double t, const VecQ& q, const VecQ& qd, const BodyCm& cm);
/// The touchdown angle the controller commands for the next landing, given flight state.
double plan_touchdown_angle(const Model& model, const ControlParams& params,
                            ControllerMemory& memory, const VecQ& q, const VecQ& qd, double t);
double plan_touchdown_angle(const Model& model, const ControlParams& params,
                            ControllerMemory& memory, const VecQ& q, const VecQ& qd, double t,
                            const BodyCm& cm);

}  // namespace biped
