#pragma once
// The per-stance metrics (Section VI), listed once.
//
// BIPED_STEP_METRICS is the only list of the fields: the StepMetrics struct, the summary and
// recording JSON (io::step_to_json / io::step_from_json), the wire conversion
// (server::step_to_proto), the HelloReply's column list and step_metric_fields() are all
// expanded from it. The proto message biped.v1.StepMetrics is the wire schema and stays
// hand-written; a test compares it with this list. docs/architecture.md says why.
//
// X(type, name, proto_name, initial, unit, description)
//   type         int, double or bool
//   name         the C++ member and the key of the summary and recording JSON
//   proto_name   the field of biped.v1.StepMetrics (its JSON name is the lowerCamelCase form)
//   initial      the value of a default-constructed StepMetrics
//   unit         SI unit text; "" for a count, an index, a flag or a dimensionless ratio
//   description  one line: what it is, when it is known
//
// A value not known yet (the contact time during the stance) is NaN; JSON writes it as null.
// vz_i is the downward CM speed at touchdown (positive).
#include <span>

#define BIPED_STEP_METRICS(X)                                                                      \
  X(int, index, index, 0, "", "step number, from 0 (-1 before the first touchdown)")               \
  X(int, leg, leg, 0, "", "stance leg, 0 or 1")                                                    \
  X(double, t_touchdown, t_touchdown, 0.0, "s", "touchdown time")                                  \
  X(double, vx_i, vx_i, 0.0, "m/s", "forward CM velocity just before the touchdown impact")        \
  X(double, vz_i, vz_i, 0.0, "m/s",                                                                \
    "downward CM speed just before the touchdown impact (positive when falling)")                  \
  X(double, theta_o, theta_o, 0.0, "rad",                                                          \
    "stance-leg angle from vertical at touchdown, positive ahead of the hip")                      \
  X(double, l_o, l_o, 0.0, "m", "stance-leg length at touchdown")                                  \
  X(double, R, stance_force, 0.0, "N", "stance force R in effect at touchdown")                    \
  X(double, leg_extension, leg_extension, 0.0, "m",                                                \
    "leg extension delta l in effect at touchdown")                                                \
  X(double, eta, eta, 0.93, "", "the eta the ERI assumes (the paper's 0.93), set at touchdown")    \
  X(double, eri, eri, 0.0, "", "equilibrium running index e, eq. (11)")                            \
  X(double, eta_measured, eta_measured, 0.0, "",                                                   \
    "stance-mean forward CM speed over vx_i, the eta the stance had (NaN until liftoff)")          \
  X(double, t_contact, t_contact, 0.0, "s", "contact time (NaN until liftoff)")                    \
  X(double, t_flight, t_flight, 0.0, "s",                                                          \
    "flight time after the stance (NaN until the next touchdown)")                                 \
  X(double, liftoff_angle, liftoff_angle, 0.0, "rad", "stance-leg angle from vertical at liftoff") \
  X(double, liftoff_length, liftoff_length, 0.0, "m", "stance-leg length at liftoff")              \
  X(double, max_grf_leg_angle, max_grf_leg_angle, 0.0, "rad",                                      \
    "largest angle between the GRF and the leg axis during the stance")                            \
  X(double, grf_off_axis_share, grf_off_axis_share, 0.0, "",                                       \
    "share of the stance's GRF across the leg axis, int |F| sin(angle) dt / int |F| dt")          \
  X(double, max_friction_ratio, max_friction_ratio, 0.0, "",                                       \
    "largest |F_x / F_z| the stance needed (the friction it assumes)")                             \
  X(double, impulse_x, impulse_x, 0.0, "N s", "forward touchdown impulse on the foot")             \
  X(double, impulse_z, impulse_z, 0.0, "N s", "upward touchdown impulse on the foot")              \
  X(double, impact_loss, impact_loss, 0.0, "J", "kinetic energy the touchdown impact lost")        \
  X(bool, unloaded, unloaded, false, "",                                                           \
    "the stance ended because the ground force vanished, not on the controller's release")       \
  X(int, slips, slips, 0, "", "times the stance foot began to slide (finite friction)")            \
  X(double, slip_distance, slip_distance, 0.0, "m", "distance the stance foot slid")               \
  X(double, slip_time, slip_time, 0.0, "s", "time the stance foot spent sliding")                  \
  X(double, friction_loss, friction_loss, 0.0, "J", "energy friction took out in the stance")

namespace biped {

/// Per-stance metrics, one member per entry of BIPED_STEP_METRICS (its unit and meaning are
/// in the list above, and at run time in step_metric_fields()).
struct StepMetrics {
#define BIPED_STEP_METRIC_MEMBER(type, name, proto_name, initial, unit, description) \
  type name = initial;
  BIPED_STEP_METRICS(BIPED_STEP_METRIC_MEMBER)
#undef BIPED_STEP_METRIC_MEMBER
};

enum class StepMetricType { kInt, kDouble, kBool };

/// One entry of BIPED_STEP_METRICS, for code that lists the fields at run time.
struct StepMetricField {
  const char* name;        ///< member and JSON key ("R")
  const char* proto_name;  ///< field of biped.v1.StepMetrics ("stance_force")
  const char* unit;        ///< SI unit text, "" when dimensionless
  const char* description;
  StepMetricType type;
};

namespace step_metrics_detail {
template <typename T>
constexpr StepMetricType type_of();
template <>
constexpr StepMetricType type_of<int>() { return StepMetricType::kInt; }
template <>
constexpr StepMetricType type_of<double>() { return StepMetricType::kDouble; }
template <>
constexpr StepMetricType type_of<bool>() { return StepMetricType::kBool; }

#define BIPED_STEP_METRIC_FIELD(type, name, proto_name, initial, unit, description) \
  StepMetricField{#name, #proto_name, unit, description, type_of<type>()},
inline constexpr StepMetricField kFields[] = {BIPED_STEP_METRICS(BIPED_STEP_METRIC_FIELD)};
#undef BIPED_STEP_METRIC_FIELD
}  // namespace step_metrics_detail

/// Every step metric in the order of BIPED_STEP_METRICS.
constexpr std::span<const StepMetricField> step_metric_fields() {
  return step_metrics_detail::kFields;
}

}  // namespace biped
