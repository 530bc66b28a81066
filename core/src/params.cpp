#include "biped/params.hpp"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <sstream>

namespace biped {
namespace {

using Getter = double (*)(const RunConfig&);
using Setter = void (*)(RunConfig&, double);

struct Entry {
  ParamSpec spec;
  Getter get;
  Setter set;
};

std::string number_text(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.10g", v);
  return buf;
}

Entry number(const char* key, const char* unit, const char* description, double lo, double hi,
             bool lo_exclusive, bool live, Getter get, Setter set) {
  ParamSpec s;
  s.key = key;
  s.unit = unit;
  s.description = description;
  s.kind = ParamKind::kNumber;
  s.min = lo;
  s.max = hi;
  s.min_exclusive = lo_exclusive;
  s.live = live;
  s.default_text = number_text(get(RunConfig{}));
  return {std::move(s), get, set};
}

Entry choice(const char* key, const char* description, std::vector<std::string> choices,
             bool live, Getter get, Setter set) {
  ParamSpec s;
  s.key = key;
  s.description = description;
  s.kind = ParamKind::kChoice;
  s.min = 0;
  s.max = static_cast<double>(choices.size() - 1);
  s.live = live;
  s.choices = std::move(choices);
  s.default_text = s.choices[static_cast<size_t>(get(RunConfig{}))];
  return {std::move(s), get, set};
}

#define BIPED_CONTROL_NUMBER(key, unit, desc, lo, hi, lo_ex)                              \
  number(#key, unit, desc, lo, hi, lo_ex, true,                                           \
         [](const RunConfig& c) { return c.control.key; },                                \
         [](RunConfig& c, double v) { c.control.key = v; })
#define BIPED_RUN_NUMBER(key, unit, desc, lo, hi, lo_ex)                                  \
  number(#key, unit, desc, lo, hi, lo_ex, false, [](const RunConfig& c) { return c.key; }, \
         [](RunConfig& c, double v) { c.key = v; })
#define BIPED_TERRAIN_NUMBER(key, unit, desc, lo, hi)                                     \
  number("terrain_" #key, unit, desc, lo, hi, false, false,                               \
         [](const RunConfig& c) { return c.terrain.key; },                                \
         [](RunConfig& c, double v) { c.terrain.key = v; })

const std::vector<Entry>& entries() {
  static const std::vector<Entry> table = {
      choice("controller", "paper: the three rules read literally; regulated: plus a speed regulator",
             {"paper", "regulated"}, true,
             [](const RunConfig& c) { return static_cast<double>(c.control.mode); },
             [](RunConfig& c, double v) { c.control.mode = static_cast<ControllerMode>(v); }),
      BIPED_CONTROL_NUMBER(stance_force, "N", "R, constant stance-leg force (must exceed m g)",
                           0.0, 20000.0, true),
      BIPED_CONTROL_NUMBER(leg_extension, "m",
                           "delta l, release at touchdown length plus this", -0.2, 0.2, false),
      BIPED_CONTROL_NUMBER(eta, "1", "eta of the equilibrium running index", 0.0, 2.0, true),
      BIPED_CONTROL_NUMBER(target_speed, "m/s", "regulator's target forward speed", 0.0, 10.0,
                           false),
      choice("touchdown_policy",
             "paper mode: fixed touchdown angle, or mirror of the last liftoff angle",
             {"fixed", "mirror"}, true,
             [](const RunConfig& c) { return static_cast<double>(c.control.touchdown_policy); },
             [](RunConfig& c, double v) {
               c.control.touchdown_policy = static_cast<TouchdownPolicy>(v);
             }),
      BIPED_CONTROL_NUMBER(touchdown_angle, "rad", "landing-leg angle from vertical (paper mode)",
                           0.0, 1.2, false),
      BIPED_CONTROL_NUMBER(swing_back, "1",
                           "fraction of ground-speed matching in the landing leg's swing-back",
                           0.0, 1.5, false),
      BIPED_CONTROL_NUMBER(retract_length, "m", "swing-leg length while it swings", 0.3, 1.1,
                           false),
      BIPED_CONTROL_NUMBER(touchdown_length, "m", "landing-leg length after the apex", 0.3, 1.1,
                           false),
      BIPED_CONTROL_NUMBER(torso_kp, "N m/rad", "torso pitch stiffness", 0.0, 1e5, false),
      BIPED_CONTROL_NUMBER(torso_kd, "N m s/rad", "torso pitch damping", 0.0, 1e4, false),
      BIPED_CONTROL_NUMBER(swing_kp, "N m/rad", "stance: swing-leg opposition stiffness", 0.0,
                           1e5, false),
      BIPED_CONTROL_NUMBER(swing_kd, "N m s/rad", "stance: swing-leg opposition damping", 0.0,
                           1e4, false),
      BIPED_CONTROL_NUMBER(landing_kp, "N m/rad", "flight: landing-leg swing stiffness", 0.0,
                           1e5, false),
      BIPED_CONTROL_NUMBER(landing_kd, "N m s/rad", "flight: landing-leg swing damping", 0.0,
                           1e4, false),
      BIPED_CONTROL_NUMBER(length_kp, "N/m", "free-leg length stiffness", 0.0, 1e6, false),
      BIPED_CONTROL_NUMBER(length_kd, "N s/m", "free-leg length damping", 0.0, 1e5, false),
      BIPED_CONTROL_NUMBER(speed_kp, "rad s/m", "regulator: touchdown angle per speed error",
                           0.0, 2.0, false),
      BIPED_CONTROL_NUMBER(speed_ki, "rad/m",
                           "regulator: touchdown angle per integrated speed error", 0.0, 2.0,
                           false),
      BIPED_CONTROL_NUMBER(min_vertical_speed, "m/s",
                           "regulator: least vertical touchdown speed it aims for", 0.0, 5.0,
                           false),
      BIPED_CONTROL_NUMBER(max_vertical_speed, "m/s",
                           "regulator: largest vertical touchdown speed it aims for", 0.0, 5.0,
                           false),
      BIPED_CONTROL_NUMBER(speed_ramp, "m/s^2",
                           "regulator: largest rate of change of its reference speed", 0.0, 10.0,
                           true),
      BIPED_CONTROL_NUMBER(extension_kp, "1",
                           "regulator: fraction of the touchdown energy gap corrected per step",
                           0.0, 2.0, false),
      BIPED_CONTROL_NUMBER(ground_clearance, "m", "regulator: least swing-foot height in stance",
                           0.0, 0.5, false),
      choice("integrator", "rk4: fixed step; dopri5: adaptive Dormand-Prince 5(4)",
             {"rk4", "dopri5"}, false,
             [](const RunConfig& c) { return static_cast<double>(c.integrator); },
             [](RunConfig& c, double v) { c.integrator = static_cast<IntegratorKind>(v); }),
      BIPED_RUN_NUMBER(dt, "s", "RK4 step, or largest Dormand-Prince step", 1e-6, 0.02, false),
      BIPED_RUN_NUMBER(rtol, "1", "Dormand-Prince relative tolerance", 1e-14, 1e-2, false),
      BIPED_RUN_NUMBER(atol, "1", "Dormand-Prince absolute tolerance", 1e-16, 1e-2, false),
      BIPED_RUN_NUMBER(duration, "s", "simulated duration (0: open-ended)", 0.0, 1e6, false),
      BIPED_RUN_NUMBER(initial_speed, "m/s", "forward speed at the initial flight apex", 0.0,
                       10.0, false),
      BIPED_RUN_NUMBER(initial_height, "m", "hip height at the initial flight apex", 0.4, 2.0,
                       false),
      BIPED_RUN_NUMBER(max_pitch, "rad", "torso pitch beyond which the run has fallen", 0.05,
                       1.5, false),
      BIPED_RUN_NUMBER(min_hip_height, "m", "hip height over the ground below which the run has fallen", 0.0,
                       1.0, false),
      number("push_force_x", "N", "push: forward force on the torso at its CM (0: none)", -5000.0,
             5000.0, false, true, [](const RunConfig& c) { return c.push_force_x; },
             [](RunConfig& c, double v) { c.push_force_x = v; }),
      number("push_force_z", "N", "push: upward force on the torso at its CM (0: none)", -5000.0,
             5000.0, false, true, [](const RunConfig& c) { return c.push_force_z; },
             [](RunConfig& c, double v) { c.push_force_z = v; }),
      number("friction_coefficient", "1",
             "Coulomb friction coefficient of foot on ground (inf: no slip, the paper's)", 0.05,
             std::numeric_limits<double>::infinity(), false, true,
             [](const RunConfig& c) { return c.control.friction_coefficient; },
             [](RunConfig& c, double v) { c.control.friction_coefficient = v; }),
      BIPED_CONTROL_NUMBER(friction_share, "1",
                           "regulator: fraction of mu its planned ground force stays within (0: "
                           "it ignores mu)",
                           0.0, 1.0, false),
      BIPED_RUN_NUMBER(max_slip, "m", "a stance foot that slides this far has slid away (a fall)",
                       0.001, 10.0, false),
      choice("terrain",
             "ground: flat, a grade, a step up or down, seeded rough ground, or a profile of "
             "vertices given with the run",
             {"flat", "grade", "step", "rough", "profile"}, false,
             [](const RunConfig& c) { return static_cast<double>(c.terrain.kind); },
             [](RunConfig& c, double v) { c.terrain.kind = static_cast<TerrainKind>(v); }),
      BIPED_TERRAIN_NUMBER(start, "m", "where the grade, step or rough stretch begins", -1e4, 1e5),
      BIPED_TERRAIN_NUMBER(grade, "1", "grade: rise over run (negative: downhill)", -0.5, 0.5),
      BIPED_TERRAIN_NUMBER(step, "m", "step: height change (negative: a step down)", -0.5, 0.5),
      BIPED_TERRAIN_NUMBER(roughness, "m", "rough: largest height above or below flat", 0.0, 0.2),
      BIPED_TERRAIN_NUMBER(spacing, "m", "rough: distance between its vertices", 0.05, 10.0),
      BIPED_TERRAIN_NUMBER(length, "m", "grade and rough: length of the stretch", 0.1, 1e5),
      BIPED_TERRAIN_NUMBER(seed, "1", "rough: the generator's seed (an integer)", 0.0, 4294967295.0),
      choice("model",
             "telescoping: the paper's legs; articulated: thigh, shank and knee, the rules on the "
             "virtual leg (rigid no-slip flat ground only)",
             {"telescoping", "articulated"}, false,
             [](const RunConfig& c) { return static_cast<double>(c.model); },
             [](RunConfig& c, double v) { c.model = static_cast<ModelKind>(v); }),
      choice("knee_actuation",
             "articulated model: torque (hip and knee motors through the virtual leg's Jacobian), "
             "series_elastic (a spring between knee motor and knee), passive_spring (a knee "
             "spring, the motor only on the hip)",
             {"torque", "series_elastic", "passive_spring"}, false,
             [](const RunConfig& c) { return static_cast<double>(c.knee_actuation); },
             [](RunConfig& c, double v) { c.knee_actuation = static_cast<KneeActuation>(v); }),
      BIPED_RUN_NUMBER(series_stiffness, "N m/rad",
                       "series elastic: stiffness of the spring between knee motor and knee", 0.0,
                       1e5, true),
      BIPED_RUN_NUMBER(series_damping, "N m s/rad",
                       "series elastic: damping of the spring between knee motor and knee", 0.0,
                       1e3, false),
      BIPED_RUN_NUMBER(knee_spring_stiffness, "N m/rad", "passive spring: knee spring stiffness",
                       0.0, 1e5, false),
      BIPED_RUN_NUMBER(knee_spring_damping, "N m s/rad", "passive spring: knee damping", 0.0, 1e3,
                       false),
      BIPED_RUN_NUMBER(knee_spring_rest_angle, "rad",
                       "passive spring: knee flexion at which the spring is relaxed", 0.0, 2.4,
                       false),
  };
  return table;
}

#undef BIPED_CONTROL_NUMBER
#undef BIPED_RUN_NUMBER
#undef BIPED_TERRAIN_NUMBER

const Entry& entry(std::string_view key) {
  for (const Entry& e : entries()) {
    if (e.spec.key == key) return e;
  }
  std::string known;
  for (const Entry& e : entries()) known += (known.empty() ? "" : ", ") + e.spec.key;
  throw InvalidParameter(std::string(key), "unknown parameter; known keys: " + known);
}

std::string range_text(const ParamSpec& s) {
  if (s.kind == ParamKind::kChoice) {
    std::string out = "one of ";
    for (size_t i = 0; i < s.choices.size(); ++i) out += (i ? ", " : "") + s.choices[i];
    return out;
  }
  return std::string(s.min_exclusive ? "(" : "[") + number_text(s.min) + ", " +
         number_text(s.max) + "]" + (s.unit.empty() ? "" : " " + s.unit);
}

void check_value(const ParamSpec& s, double v) {
  const bool infinite_allowed = std::isinf(s.max) && s.max > 0.0 && v == s.max;
  if (!std::isfinite(v) && !infinite_allowed) {
    throw InvalidParameter(s.key, "must be a finite number in " + range_text(s));
  }
  const bool low_ok = s.min_exclusive ? v > s.min : v >= s.min;
  if (!low_ok || v > s.max) {
    throw InvalidParameter(s.key, "value " + number_text(v) + " is outside " + range_text(s));
  }
  if (s.kind == ParamKind::kChoice && v != std::floor(v)) {
    throw InvalidParameter(s.key, "must be " + range_text(s));
  }
  if (s.key == "terrain_seed" && v != std::floor(v)) {
    throw InvalidParameter(s.key, "must be an integer in " + range_text(s));
  }
}

void check_cross_fields(const RunConfig& c, const Model& model) {
  if (!(c.control.stance_force > model.weight())) {
    throw InvalidParameter("stance_force", "R must exceed the body weight m g = " +
                                               number_text(model.weight()) + " N, got " +
                                               number_text(c.control.stance_force));
  }
  const ModelParams& p = model.params();
  if (c.control.retract_length < p.min_leg_length || c.control.retract_length > p.max_leg_length) {
    throw InvalidParameter("retract_length", "must lie within the model's leg-length limits [" +
                                                 number_text(p.min_leg_length) + ", " +
                                                 number_text(p.max_leg_length) + "] m");
  }
  if (c.terrain.kind == TerrainKind::kProfile && (!c.terrain.points || c.terrain.points->size() < 2)) {
    throw InvalidParameter("terrain", "a profile needs its vertices (biped-sim --terrain FILE, "
                                      "createRun.terrain): at least two");
  }
  if (c.model == ModelKind::kArticulated) {
    if (std::isfinite(c.control.friction_coefficient)) {
      throw InvalidParameter("friction_coefficient",
                             "the articulated model runs on rigid no-slip ground only (inf)");
    }
    if (c.terrain.kind != TerrainKind::kFlat) {
      throw InvalidParameter("terrain", "the articulated model runs on flat ground only");
    }
  }
  if (c.control.touchdown_length <= c.control.retract_length ||
      c.control.touchdown_length > p.max_leg_length) {
    throw InvalidParameter("touchdown_length",
                           "must exceed retract_length and not exceed max_leg_length");
  }
}

}  // namespace

const std::vector<ParamSpec>& param_specs() {
  static const std::vector<ParamSpec> specs = [] {
    std::vector<ParamSpec> out;
    for (const Entry& e : entries()) out.push_back(e.spec);
    return out;
  }();
  return specs;
}

const ParamSpec* find_param(std::string_view key) {
  for (const ParamSpec& s : param_specs()) {
    if (s.key == key) return &s;
  }
  return nullptr;
}

void set_param(RunConfig& config, const Model& model, std::string_view key, double value) {
  const Entry& e = entry(key);
  check_value(e.spec, value);
  RunConfig trial = config;
  e.set(trial, value);
  check_cross_fields(trial, model);
  config = trial;
}

namespace {

// The number `text` stands for as a value of `e`: a choice's index, or the number itself.
double value_of_text(const Entry& e, std::string_view text) {
  if (e.spec.kind == ParamKind::kChoice) {
    for (size_t i = 0; i < e.spec.choices.size(); ++i) {
      if (e.spec.choices[i] == text) return static_cast<double>(i);
    }
    throw InvalidParameter(e.spec.key,
                           "'" + std::string(text) + "' is not " + range_text(e.spec));
  }
  double v = 0.0;
  const char* first = text.data();
  const char* last = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(first, last, v);
  if (text.empty() || ec != std::errc() || ptr != last) {
    throw InvalidParameter(e.spec.key, "'" + std::string(text) +
                                           "' is not a number; expected a value in " +
                                           range_text(e.spec));
  }
  return v;
}

}  // namespace

void set_param(RunConfig& config, const Model& model, std::string_view key,
               std::string_view text) {
  set_param(config, model, key, value_of_text(entry(key), text));
}

void check_param_text(std::string_view key, std::string_view text) {
  const Entry& e = entry(key);
  check_value(e.spec, value_of_text(e, text));
}

double get_param(const RunConfig& config, std::string_view key) { return entry(key).get(config); }

std::string get_param_text(const RunConfig& config, std::string_view key) {
  const Entry& e = entry(key);
  const double v = e.get(config);
  if (e.spec.kind == ParamKind::kChoice) return e.spec.choices[static_cast<size_t>(v)];
  return number_text(v);
}

void validate(const RunConfig& config, const Model& model) {
  for (const Entry& e : entries()) check_value(e.spec, e.get(config));
  check_cross_fields(config, model);
}

}  // namespace biped
