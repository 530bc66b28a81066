#pragma once
// One simulated run: Model (shared, immutable) + State (mutable) + controller + metrics.
//
// A call to `advance_to(t)` integrates in stages — sense, control, integrate, locate events,
// apply events — and collects the events that happened into a fixed-capacity buffer the caller
// pulls with `events()`. Nothing in the loop allocates, logs or waits. Touchdown, liftoff, the
// flight apex and falls are located in time by root finding on event functions (first along the
// step's dense output, then on real integrator steps from the start of the step), never snapped
// to the step grid. A fixed-step run keeps its grid: after an event the rest of the step is
// taken, and a target inside a step is served from the step's dense output (the step is never
// shortened to meet it).
//
// Determinism: the result depends only on the Model, the RunConfig, the schedule and the times
// and values of parameter changes; there is no global or random state.

#include <array>
#include <cstdint>
#include <cstring>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "biped/controller.hpp"
#include "biped/dynamics.hpp"
#include "biped/params.hpp"
#include "biped/step_metrics.hpp"
#include "biped/terrain.hpp"

namespace biped {

struct ArticulatedModel;
struct ArticulatedContacts;

enum class Phase { kFlight = 0, kStance = 1 };
enum class FallReason {
  kNone = 0,
  kTorsoPitch,        // |pitch| beyond max_pitch
  kHipTooLow,         // hip below min_hip_height
  kSwingFootGround,   // the swing foot struck the ground during stance
  kLegLengthLimit,    // a leg left the prismatic joint's range
  kNumerical,         // a NaN or infinity in the state
  kEventChatter,      // events kept firing without time advancing (e.g. a foot chattering)
  kFootSlid,          // the stance foot slid max_slip, or off the edge of a step
  kTripped,           // a landing foot struck a step's riser instead of its tread
};
const char* to_string(FallReason reason);
const char* to_string(Phase phase);

enum class EventType {
  kTouchdown = 0,  // stance began; `step` holds the touchdown metrics
  kLiftoff,        // stance ended; `step` holds the completed contact metrics
  kStepComplete,   // a stance and the flight after it are known; `step` is final
  kApex,           // top of a flight
  kScuff,          // a foot met the ground, the ground stopped its slide, and it left again
  kFall,           // the run ended; `reason`
  kParamChange,    // a scheduled or live parameter change took effect; `key`, `value`
  kFinished,       // the requested duration was reached
  kSlipStart,      // the stance foot began to slide (friction reached mu F_n); `leg`, `value` the
                   // slide's direction along the ground's tangent (+1 forward, -1 backward)
  kSlipEnd,        // the stance foot stopped sliding and sticks again; `leg`, `value` the
                   // distance it slid, m
  kPushRecovered,  // after a push, the speed is back (Run::pushes); `value` the apexes it took
};
const char* to_string(EventType type);

struct Event {
  EventType type = EventType::kApex;
  double t = 0.0;
  int leg = -1;
  FallReason reason = FallReason::kNone;
  StepMetrics step;
  /// For kParamChange: the key (points into the static parameter registry) and new value.
  const char* key = nullptr;
  double value = 0.0;
};

/// A parameter change at a given simulated time.
struct ScheduledChange {
  double t = 0.0;
  std::string key;
  double value = 0.0;
};

/// The mutable part of a run.
struct State {
  double t = 0.0;
  VecQ q = VecQ::Zero();
  VecQ qd = VecQ::Zero();
  Phase phase = Phase::kFlight;
  /// Pinned stance foot position in W (valid in stance).
  Vec2 anchor = Vec2::Zero();
  ControllerMemory memory;
  /// Work done by the actuators since the start, J.
  double actuator_work = 0.0;
  /// Kinetic energy lost in impacts since the start, J.
  double impact_loss = 0.0;
  /// Work done by pushes (push_force_x, push_force_z) up to their last change, J; the push in
  /// effect now adds its force times the torso CM's displacement since then
  /// (Simulation::external_work).
  double push_work = 0.0;
  /// Torso CM position at the last change of the push force, m.
  Vec2 push_origin = Vec2::Zero();
  /// Ground force on the stance foot at the current time, N.
  Vec2 grf = Vec2::Zero();
  /// Stance with finite friction: 0 while the foot sticks, +1 or -1 while it slides forward or
  /// backward along the ground's tangent.
  int slide = 0;
  /// The ground segment under the stance foot (biped/terrain.hpp; -1 on flat ground), and its
  /// unit normal and tangent.
  int ground_segment = -1;
  Vec2 ground_normal = Vec2(0.0, 1.0);
  Vec2 ground_tangent = Vec2(1.0, 0.0);
  /// Energy friction took out in slides since the start, J (never negative).
  double friction_loss = 0.0;
  /// The current slide: the foot's position along the tangent and the time when it began.
  double slide_origin = 0.0;
  double slide_start = 0.0;
  /// Articulated model: each knee held at its limit near full extension (a unilateral
  /// constraint that pushes), and the series-elastic stance knee's motor position, rad.
  bool knee_held[2] = {false, false};
  double knee_motor = 0.0;
  /// Articulated model, in flight: a released foot still on the ground (-1: none). After the
  /// controller's release (or when the trailing foot meets the ground again) the ground holds
  /// the foot's height while it pushes (its toe slides freely): a shank swinging on cannot
  /// drive its foot through the ground. The controller is in flight meanwhile.
  int trailing_leg = -1;
  bool fallen = false;
  bool finished = false;
  FallReason fall_reason = FallReason::kNone;
  double fall_time = 0.0;
};

/// A snapshot for streaming and trajectories. Vectors in the world frame (x forward, z up).
struct Frame {
  /// Simulated time, s.
  double t = 0.0;
  /// Whole-body CM position, m.
  Vec2 cm = Vec2::Zero();
  /// Whole-body CM velocity, m/s.
  Vec2 cm_velocity = Vec2::Zero();
  /// Hip position, m.
  Vec2 hip = Vec2::Zero();
  /// Torso pitch from the upward vertical, rad; positive leans back.
  double pitch = 0.0;
  /// Per leg: angle from vertical, rad, positive ahead of the hip (the articulated model's
  /// virtual leg, hip to foot).
  double leg_angle[2] = {0.0, 0.0};
  /// Per leg: length from hip to foot, m.
  double leg_length[2] = {0.0, 0.0};
  /// Per leg: foot position, m.
  Vec2 foot[2] = {Vec2::Zero(), Vec2::Zero()};
  /// The model has knees (the articulated model), and their positions, m.
  bool has_knees = false;
  Vec2 knee[2] = {Vec2::Zero(), Vec2::Zero()};
  /// Flight or stance.
  Phase phase = Phase::kFlight;
  /// The stance leg (0 or 1), -1 in flight.
  int stance_leg = -1;
  /// Ground force on the stance foot, N (zero in flight).
  Vec2 grf = Vec2::Zero();
  /// ERI of the latest touchdown, dimensionless (0 before the first).
  double eri = 0.0;
  /// Touchdowns so far.
  int steps = 0;
  /// The stance foot slides: +1 forward, -1 backward, 0 when it sticks or in flight.
  int slide = 0;
};

class Simulation {
 public:
  static constexpr int kMaxEventsPerAdvance = 64;
  /// RK4's largest step for the articulated model, s (its knee springs and limits are stiffer
  /// than the telescoping legs: a longer dt is taken as this).
  static constexpr double kArticulatedMaxStep = 1e-3;
  /// Event functions located in time (touchdowns, apex, release, unloading, the fall limits).
  static constexpr int kEventSlots = 14;

  /// Validates `config` (throws `InvalidParameter`) and places the biped at a flight apex.
  Simulation(std::shared_ptr<const Model> model, RunConfig config,
             std::vector<ScheduledChange> schedule = {});

  /// Integrates up to simulated time `t_target` (or until the run ends). Clears and refills the
  /// event buffer. Allocates nothing.
  void advance_to(double t_target);
  /// Like advance_to, but stops right after the first event of type `type`, the state then
  /// being the state at that event. Returns true when it stopped there, false when it reached
  /// t_target or the run ended first. A later advance goes on from there as if uninterrupted.
  bool advance_to_event(EventType type, double t_target);
  /// Places the biped in `state` (a state of this model under this configuration, e.g. one a
  /// stride map computed, biped/orbit.hpp): the next advance starts from it, the fixed-step
  /// grid taken up at state.t and the adaptive step started afresh. The step count, speed
  /// window and energy bookkeeping go on.
  void place(const State& state);
  /// Events of the last `advance_to` call, oldest first. If more than kMaxEventsPerAdvance
  /// happened, the oldest are kept and `events_dropped()` counts the rest.
  const Event* events_begin() const { return events_.data(); }
  const Event* events_end() const { return events_.data() + event_count_; }
  int event_count() const { return event_count_; }
  int events_dropped() const { return events_dropped_; }

  /// Changes a parameter now (between steps). Throws `InvalidParameter` and changes nothing on a
  /// bad key or value, or for a key that cannot change during a run. Returns the time it took
  /// effect.
  double set_param(std::string_view key, double value);
  double set_param(std::string_view key, std::string_view text);

  bool done() const { return state_.fallen || state_.finished; }
  const State& state() const { return state_; }
  const RunConfig& config() const { return config_; }
  const Model& model() const { return *model_; }
  Frame frame() const;
  /// Metrics of the most recent stance (index -1 before the first touchdown).
  const StepMetrics& last_step() const { return current_step_; }
  int step_count() const { return step_count_; }
  /// Mean CM forward speed over the last `window` seconds (or the whole run if shorter), m/s.
  /// Windows up to kMaxSpeedWindow are kept; longer ones are an error (std::invalid_argument).
  double mean_speed(double window = 10.0) const;
  static constexpr double kMaxSpeedWindow = 10.0;
  /// Total mechanical energy (kinetic + potential), J.
  double energy() const;
  /// Whole-body CM position, m, and velocity, m/s, now (of either model).
  Vec2 cm_now() const { return cm_of(state_.q); }
  Vec2 cm_velocity_now() const { return cm_velocity_of(state_.q, state_.qd); }
  /// The articulated model this run simulates, or nullptr for the telescoping model.
  const ArticulatedModel* articulated() const { return art_.get(); }
  /// Work done on the biped by pushes since the start, J. A push's force is constant between
  /// two ticks, so its work is exactly the force times its point's displacement.
  double external_work() const;
  /// Kinetic energy friction dissipated so far, J.
  double friction_loss() const { return state_.friction_loss; }
  /// The run's ground profile, or nullptr for flat ground.
  const Terrain* terrain() const { return terrain_.get(); }
  /// Ground height under x, m.
  double ground_height(double x) const { return terrain_ ? terrain_->height(x) : 0.0; }
  /// Number of dynamics evaluations so far.
  std::uint64_t evaluations() const { return evaluations_; }

 private:
  // integration state: q, qd, actuator work, friction loss
  // (q and qd are copied in and out whole: Eigen's copy of a segment of a longer vector was a
  // call per copy, a tenth of a step's time)
  struct Y {
    Eigen::Matrix<double, 2 * kDof + 2, 1> v;
    VecQ q() const {
      VecQ r;
      std::memcpy(r.data(), v.data(), sizeof(double) * kDof);
      return r;
    }
    VecQ qd() const {
      VecQ r;
      std::memcpy(r.data(), v.data() + kDof, sizeof(double) * kDof);
      return r;
    }
    void set_q(const VecQ& q) { std::memcpy(v.data(), q.data(), sizeof(double) * kDof); }
    void set_qd(const VecQ& qd) { std::memcpy(v.data() + kDof, qd.data(), sizeof(double) * kDof); }
  };
  // the integration state of state_
  Y state_y() const;
  // RK4: one piece of a fixed step, from the last node to the step's end or to the first event
  // inside it, computed before the output time it serves; its continuous extension gives the
  // states inside it (output times, event location) without another step
  struct Piece {
    double t0 = 0.0, h = 0.0, t1 = 0.0;
    Y y0, k1, k2, k3, k4;
    // the state at t1 (projected in stance), before the event `which` (-1: none) is applied
    Y y1;
    std::array<double, kEventSlots> g1{};
    int which = -1;
    // the piece ends on the step grid
    bool on_grid = false;
    // the piece began a slide from rest
    bool from_rest = false;
  };
  void take_step(double t_goal);
  // RK4 with dense output: the piece from the current state towards t_goal, then taking it
  void compute_piece(double t_goal, bool on_grid);
  void commit_piece();
  // (its k1 already computed when `have_k1`: the same bits as computing it again)
  void rk4_stages(Piece& p, bool have_k1 = false) const;
  // speed samples up to t_upto from the piece in hand
  void sample_piece(double t_upto);
  // the state at t inside the piece in hand, shown as the current state (the piece is kept)
  void present(double t);
  // a shown state of the telescoping model onto the stance constraint
  void project_shown(Y& y) const;
  // the piece's continuous extension at t0 + theta h (third order, from its stages)
  void dense_state(const Piece& p, double theta, Y& y) const;
  // drops the piece in hand: the next step starts from the current (possibly presented) state
  void drop_piece();
  // the output grid is served by dense output (RK4, telescoping model)
  bool dense() const;
  // RK4's step: dt, at most kArticulatedMaxStep for the articulated model
  double fixed_step() const;
  void integrate(const Y& y0, double t0, double h, Y& y1, double* err) const;
  void derivative(const Y& y, double t, Y& dy, Vec2* grf) const;
  // the articulated model's: its own kinematics, actuation and constraints
  void derivative_articulated(const Y& y, double t, Y& dy) const;
  void event_values_articulated(const Y& y, double t, std::array<double, kEventSlots>& g) const;
  void apply_event_articulated(int which);
  // the constraints holding now (articulated model)
  bool constrained() const;
  // the model's CM, foot and controller view of a state
  Vec2 cm_of(const VecQ& q) const;
  Vec2 cm_velocity_of(const VecQ& q, const VecQ& qd) const;
  Vec2 foot_of(const VecQ& q, int leg) const;
  // a knee held at its limit whose hold would not push is released
  void release_pulling_knees();
  // the same at the start of a step, for the trailing foot too
  void release_unpushed_constraints();
  // the held knee's limit torque (which_knee >= 0) or the ground's normal force now
  double constraint_force_now(int which_knee);
  ArticulatedContacts contacts_now() const;
  // (`only` >= 0: only that slot's value is needed; the others may be left inactive)
  void event_values(const Y& y, double t, std::array<double, kEventSlots>& g, int only = -1) const;
  // the sines and cosines of q's body angles, kept for the next state with the same angles
  const Trig& trig_of(const VecQ& q) const;
  void apply_event(int which);
  void project_stance();
  void project_onto_stance(Y& y) const;
  // the foot slides from now on, along s times the ground's tangent
  void start_slide(int s);
  // the direction a slide from rest takes (preferred first), or 0 when neither is consistent
  int slide_direction(int preferred);
  // the current slide's distance so far, m
  double slide_distance_now() const;
  // closes the current slide's distance and time into the step's metrics
  void settle_slide();
  // the ground force of the stance with the foot pinned where it is now
  Vec2 pinned_grf();
  // friction and normal components of a ground force in the stance segment's frame
  double tangential(const Vec2& f) const;
  double normal_component(const Vec2& f) const;
  void emit(const Event& e);
  void fall(FallReason reason);
  void sample_speed();
  // the stance's forces now, into the step's metrics; a sticking foot whose force left the cone
  // starts to slide unless `may_slide` is false
  void track_stance_forces(bool may_slide = true);
  void apply_schedule();
  // closes the work of the push in effect before its force changes
  void settle_push_work();
  void require_live(std::string_view key) const;
  /// Forgets the cached evaluation and event values (memory or parameters changed).
  void invalidate_evaluations();

  std::shared_ptr<const Model> model_;
  // the articulated model, when the run simulates it
  std::shared_ptr<const ArticulatedModel> art_;
  RunConfig config_;
  std::shared_ptr<const Terrain> terrain_;
  // the slide began from rest at the start of the coming step
  bool slide_from_rest_ = false;
  // friction loss at the current stance's touchdown, for the step's share
  double stance_friction_start_ = 0.0;
  // the stance's GRF so far, for grf_off_axis_share: the time of the last sample, s, and
  // int |F| dt and int |F| sin(angle to the leg) dt, N s
  double stance_grf_time_ = 0.0;
  double stance_grf_impulse_ = 0.0;
  double stance_grf_across_ = 0.0;
  std::vector<ScheduledChange> schedule_;
  size_t next_scheduled_ = 0;
  State state_;
  StepMetrics current_step_;
  // CM x at the start of the current stance (after the impact), for eta_measured
  double stance_cm_x_ = 0.0;
  int step_count_ = 0;
  double h_adaptive_;
  long grid_index_ = 0;
  Piece piece_;
  bool piece_valid_ = false;
  mutable std::uint64_t evaluations_ = 0;
  // the last dynamics evaluation; invalidated whenever the controller's memory or the
  // parameters change
  mutable bool cache_valid_ = false;
  mutable double cache_t_ = 0.0;
  mutable Eigen::Matrix<double, 2 * kDof + 2, 1> cache_y_, cache_dy_;
  mutable Vec2 cache_grf_ = Vec2::Zero();
  mutable double cache_knee_torque_[2] = {0.0, 0.0};
  // the articulated model: what its events and the stance's force tracking read of the last
  // evaluation's state (its virtual legs, feet and CM), so that they reuse its kinematics
  struct ArticulatedSense {
    double foot_height[2] = {0.0, 0.0};
    double leg_angle[2] = {0.0, 0.0};
    double leg_length[2] = {0.0, 0.0};
    double leg_length_rate[2] = {0.0, 0.0};
    double cm_vz = 0.0;
  };
  mutable ArticulatedSense cache_sense_;
  // the mass matrix of the last stance projection, keyed by the shape coordinates q[2..6] it
  // depends on (the projection moves only the hip): the event check that follows evaluates the
  // dynamics at that very shape
  struct ShapeMemo {
    std::array<double, 5> shape;
    Trig trig;
    MassMatrix m;
  };
  mutable std::optional<ShapeMemo> shape_memo_;
  // the last Trig computed, keyed by the angles' bits (q[2..4])
  struct TrigMemo {
    bool valid = false;
    std::array<double, 3> angles{};
    Trig trig;
  };
  mutable TrigMemo trig_memo_;
  // event values at the start of the next step (those the last step ended with)
  std::array<double, kEventSlots> g_start_{};
  bool g_start_valid_ = false;
  std::array<Event, kMaxEventsPerAdvance> events_{};
  int event_count_ = 0;
  int events_without_progress_ = 0;
  int events_dropped_ = 0;
  // advance_to_event: the event type it stops after, and whether it has met it
  std::optional<EventType> stop_after_;
  bool stopped_ = false;
  // CM x sampled every kSpeedSampleDt for mean_speed, as a ring
  static constexpr int kSpeedSamples = 1100;
  static constexpr double kSpeedSampleDt = 0.01;
  std::array<double, kSpeedSamples> cm_x_ring_{};
  long speed_sample_count_ = 0;
  double start_cm_x_ = 0.0;
};

}  // namespace biped
