#include "biped/io/run_record.hpp"

#include <cmath>
#include <cstdio>

namespace biped::io {

const std::string& csv_header(bool knees) {
  static const std::string header =
      "t,x,z,vx,vz,pitch,phase,stance_leg,leg_angle,leg_length,grf_x,grf_z,eri,"
      "hip_x,hip_z,angle_0,angle_1,length_0,length_1,slide";
  static const std::string with_knees = header + ",knee_x_0,knee_z_0,knee_x_1,knee_z_1";
  return knees ? with_knees : header;
}

CsvValues csv_values(const Frame& f, int landing_leg) {
  const int leg = f.stance_leg >= 0 ? f.stance_leg : landing_leg;
  return {f.t,
          f.cm.x(),
          f.cm.y(),
          f.cm_velocity.x(),
          f.cm_velocity.y(),
          f.pitch,
          static_cast<double>(f.phase),
          static_cast<double>(f.stance_leg),
          f.leg_angle[leg],
          f.leg_length[leg],
          f.grf.x(),
          f.grf.y(),
          f.eri,
          f.hip.x(),
          f.hip.y(),
          f.leg_angle[0],
          f.leg_angle[1],
          f.leg_length[0],
          f.leg_length[1],
          static_cast<double>(f.slide),
          f.knee[0].x(),
          f.knee[0].y(),
          f.knee[1].x(),
          f.knee[1].y()};
}

std::string csv_row(const CsvValues& v, bool knees) {
  const Phase phase = v[kCsvPhaseColumn] == 0.0 ? Phase::kFlight : Phase::kStance;
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "%.6f,%.9g,%.9g,%.9g,%.9g,%.9g,%s,%d,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,"
                "%.9g,%.9g,%.9g,%d",
                v[0], v[1], v[2], v[3], v[4], v[5], to_string(phase),
                static_cast<int>(v[kCsvStanceLegColumn]), v[8], v[9], v[10], v[11], v[12], v[13],
                v[14], v[15], v[16], v[17], v[18], static_cast<int>(v[kCsvSlideColumn]));
  std::string row = buf;
  if (knees) {
    std::snprintf(buf, sizeof buf, ",%.9g,%.9g,%.9g,%.9g", v[20], v[21], v[22], v[23]);
    row += buf;
  }
  return row;
}

std::string csv_row(const Frame& f, int landing_leg) {
  return csv_row(csv_values(f, landing_leg), f.has_knees);
}

namespace {
nlohmann::json number(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); }

// one overload per type of BIPED_STEP_METRICS
nlohmann::json step_value(int v) { return v; }
nlohmann::json step_value(double v) { return number(v); }
nlohmann::json step_value(bool v) { return v; }

void read_step_value(const nlohmann::json& j, const char* key, int& out) {
  const auto it = j.find(key);
  out = it != j.end() && it->is_number_integer() ? it->get<int>() : 0;
}
void read_step_value(const nlohmann::json& j, const char* key, double& out) {
  const auto it = j.find(key);
  out = it != j.end() && it->is_number() ? it->get<double>() : std::nan("");
}
void read_step_value(const nlohmann::json& j, const char* key, bool& out) {
  const auto it = j.find(key);
  out = it != j.end() && it->is_boolean() && it->get<bool>();
}
}  // namespace

nlohmann::json step_to_json(const StepMetrics& s) {
  nlohmann::json j = nlohmann::json::object();
#define BIPED_STEP_METRIC_TO_JSON(type, name, proto_name, initial, unit, description) \
  j[#name] = step_value(s.name);
  BIPED_STEP_METRICS(BIPED_STEP_METRIC_TO_JSON)
#undef BIPED_STEP_METRIC_TO_JSON
  return j;
}

StepMetrics step_from_json(const nlohmann::json& j) {
  StepMetrics s;
  if (!j.is_object()) return s;
#define BIPED_STEP_METRIC_FROM_JSON(type, name, proto_name, initial, unit, description) \
  read_step_value(j, #name, s.name);
  BIPED_STEP_METRICS(BIPED_STEP_METRIC_FROM_JSON)
#undef BIPED_STEP_METRIC_FROM_JSON
  return s;
}

nlohmann::json config_json(const RunConfig& config) {
  nlohmann::json j = nlohmann::json::object();
  for (const ParamSpec& spec : param_specs()) {
    // a choice by name, and a number JSON cannot hold (friction's "inf") as its text
    if (spec.kind == ParamKind::kChoice || !std::isfinite(get_param(config, spec.key))) {
      j[spec.key] = get_param_text(config, spec.key);
    } else {
      j[spec.key] = get_param(config, spec.key);
    }
  }
  return j;
}

nlohmann::json stats_json(const RunStats& r, const StatsOptions& options) {
  return {{"settle_steps", options.settle_steps},
          {"speed_window", options.speed_window},
          {"mean_vx", number(r.mean_speed)},
          {"steps", r.steps},
          {"stances", r.stances},
          {"eri_mean", number(r.eri_mean)},
          {"eri_sd", number(r.eri_sd)},
          {"step_period", number(r.step_period)},
          {"t_contact", number(r.contact_time)},
          {"t_flight", number(r.flight_time)},
          {"theta_o", number(r.touchdown_angle)},
          {"vz_i", number(r.touchdown_vz)},
          {"max_grf_leg_angle", number(r.max_grf_leg_angle)},
          {"max_friction_ratio", number(r.max_friction_ratio)}};
}

nlohmann::json summary_json(const Run& run, const StatsOptions& options) {
  const Simulation& sim = run.sim();
  const State& s = sim.state();
  nlohmann::json j;
  j["scenario"] = run.spec().scenario;
  j["outcome"] = s.fallen ? "fell" : "running";
  j["fall_reason"] = s.fallen ? nlohmann::json(to_string(s.fall_reason)) : nlohmann::json();
  j["fall_time"] = s.fallen ? nlohmann::json(s.fall_time) : nlohmann::json();
  j["sim_time"] = s.t;
  j["mean_vx_last_10s"] = number(sim.mean_speed(10.0));
  j["step_count"] = run.steps().size();
  j["energy"] = {{"mechanical", sim.energy()},
                 {"actuator_work", s.actuator_work},
                 {"impact_loss", s.impact_loss},
                 {"friction_loss", s.friction_loss},
                 {"external_work", sim.external_work()}};
  j["config"] = config_json(sim.config());
  nlohmann::json changes = nlohmann::json::array();
  for (const LiveChange& c : run.changes()) {
    changes.push_back({{"tick", c.tick},
                       {"t", c.t},
                       {"key", c.key},
                       {"value", c.is_text ? nlohmann::json(c.text) : nlohmann::json(c.number)}});
  }
  j["changes"] = std::move(changes);
  nlohmann::json pushes = nlohmann::json::array();
  for (const Run::PushRecord& p : run.pushes()) {
    pushes.push_back({{"start", p.start},
                      {"end", number(p.end)},
                      {"force_x", p.force_x},
                      {"force_z", p.force_z},
                      {"speed_before", p.speed_before},
                      {"recovery_steps", p.recovery_steps < 0 ? nlohmann::json() : nlohmann::json(p.recovery_steps)},
                      {"fell", p.fell}});
  }
  j["pushes"] = std::move(pushes);
  j["stats"] = stats_json(run.stats(options), options);
  nlohmann::json arr = nlohmann::json::array();
  for (const StepMetrics& st : run.steps()) arr.push_back(step_to_json(st));
  j["steps"] = std::move(arr);
  return j;
}

}  // namespace biped::io
