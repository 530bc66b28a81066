#include "biped/io/sweep.hpp"

#include <algorithm>
#include <atomic>
#include <charconv>
#include <cmath>
#include <complex>
#include <cstdio>
#include <fstream>
#include <mutex>
#include <sstream>
#include <thread>

#include "biped/io/model_json.hpp"
#include "biped/io/run_record.hpp"
#include "biped/orbit.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"

namespace biped::io {
namespace {

using ordered = nlohmann::ordered_json;

std::string fmt_points(double n) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.15g", n);
  return buf;
}

std::string value_text(const ordered& v, const std::string& field) {
  if (v.is_string()) return v.get<std::string>();
  if (v.is_number()) {
    char buf[40];
    std::snprintf(buf, sizeof buf, "%.17g", v.get<double>());
    return buf;
  }
  throw InvalidParameter(field, "must be a number or, for a choice, a string");
}

double number(const ordered& j, const char* key, double fallback, double lo, double hi) {
  if (!j.contains(key)) return fallback;
  const ordered& v = j.at(key);
  if (!v.is_number()) throw InvalidParameter(key, "must be a number");
  const double x = v.get<double>();
  if (!std::isfinite(x) || x < lo || x > hi) {
    std::ostringstream m;
    m << "must be a finite number in [" << lo << ", " << hi << "], got " << x;
    throw InvalidParameter(key, m.str());
  }
  return x;
}

void check_key(const std::string& key, const std::string& field) {
  const ParamSpec* spec = find_param(key);
  if (spec == nullptr) throw InvalidParameter(field, "unknown parameter '" + key + "'");
  if (key == "duration") {
    throw InvalidParameter(field, "set the sweep's duration with the top-level \"duration\"");
  }
}

}  // namespace

struct BasinTarget {
  std::once_flag once;
  Orbit orbit;
  std::vector<ApexState> apexes;
};

SweepTooLarge::SweepTooLarge(const std::string& field, double points, std::size_t max_points, int shards)
    : InvalidParameter(field, [&] {
        char buf[128];
        std::snprintf(buf, sizeof buf, "%.15g points%s, more than %zu", points,
                      shards > 1 ? " in this shard" : "", max_points);
        return std::string(buf);
      }()),
      points_(points),
      max_points_(max_points) {}

SweepSpec parse_sweep(const std::string& text, const Model& model, std::size_t max_points, Shard shard) {
  max_points = std::min(max_points, kMaxSweepPoints);
  if (shard.count < 1 || shard.index < 0 || shard.index >= shard.count) {
    throw InvalidParameter("shard", "expected i/N with 0 <= i < N, got " + std::to_string(shard.index) + "/" +
                                        std::to_string(shard.count));
  }
  // points of a sweep of `total` in this shard: the indices i, i + N, ... below total
  const auto in_shard = [&shard](double total) {
    return total > shard.index ? std::ceil((total - shard.index) / shard.count) : 0.0;
  };
  const auto check_size = [&](const char* field, double total) {
    if (total > static_cast<double>(kMaxSweepTotalPoints)) {
      throw InvalidParameter(field, fmt_points(total) + " points in the whole sweep, more than " +
                                        std::to_string(kMaxSweepTotalPoints));
    }
    if (const double mine = in_shard(total); mine > static_cast<double>(max_points)) {
      throw SweepTooLarge(field, mine, max_points, shard.count);
    }
  };
  ordered j;
  try {
    j = ordered::parse(text);
  } catch (const nlohmann::json::exception& e) {
    throw InvalidParameter("sweep", std::string("not valid JSON: ") + e.what());
  }
  if (!j.is_object()) throw InvalidParameter("sweep", "must be a JSON object");
  for (const auto& [key, value] : j.items()) {
    static const char* known[] = {"scenario", "set",     "grid",     "points", "duration", "speed_window",
                                  "settle_steps", "changes", "version", "analysis", "period", "warmup", "max_steps"};
    bool ok = false;
    for (const char* k : known) ok = ok || key == k;
    if (!ok) {
      throw InvalidParameter(key, "unknown sweep field; known: scenario, set, grid, points, "
                                  "duration, speed_window, settle_steps, changes, version, analysis, "
                                  "period, warmup, max_steps");
    }
    (void)value;
  }
  SweepSpec spec;
  if (!j.contains("scenario") || !j["scenario"].is_string()) {
    throw InvalidParameter("scenario", "required, the name of a scenario");
  }
  spec.scenario = j["scenario"].get<std::string>();
  const Scenario& sc = find_scenario(spec.scenario);
  spec.duration = number(j, "duration", sc.config.duration, 0.0, 1e5);
  if (spec.duration <= 0.0) throw InvalidParameter("duration", "a sweep needs a duration > 0 s");
  // the simulation keeps the last 10 s of CM positions for its mean speed
  spec.speed_window = number(j, "speed_window", 10.0, 0.01, 10.0);
  spec.settle_steps = static_cast<int>(number(j, "settle_steps", 10, 0, 1e6));
  if (j.contains("analysis")) {
    const ordered& a = j["analysis"];
    const std::string name = a.is_string() ? a.get<std::string>() : "";
    if (name != "run" && name != "orbit" && name != "basin") {
      throw InvalidParameter("analysis", "must be \"run\", \"orbit\" or \"basin\"");
    }
    spec.analysis = name == "orbit" ? SweepAnalysis::kOrbit : name == "basin" ? SweepAnalysis::kBasin : SweepAnalysis::kRun;
  }
  for (const char* k : {"period", "warmup", "max_steps"}) {
    const bool basin_only = std::string(k) == "max_steps";
    if (j.contains(k) && (basin_only ? spec.analysis != SweepAnalysis::kBasin : spec.analysis == SweepAnalysis::kRun)) {
      throw InvalidParameter(k, basin_only ? "only for a basin sweep (\"analysis\": \"basin\")"
                                           : "only for an orbit or basin sweep (\"analysis\": \"orbit\" or \"basin\")");
    }
    if (j.contains(k) && (!j[k].is_number() || j[k].get<double>() != std::floor(j[k].get<double>()))) {
      throw InvalidParameter(k, "must be an integer");
    }
  }
  spec.period = static_cast<int>(number(j, "period", 1, 1, 16));
  spec.warmup_steps = static_cast<int>(number(j, "warmup", 20, 0, 10000));
  spec.max_steps = static_cast<int>(number(j, "max_steps", 300, 1, 100000));
  if (spec.analysis != SweepAnalysis::kRun && j.contains("changes")) {
    throw InvalidParameter("changes", "an orbit or basin sweep has no live changes: the orbit is of fixed parameters");
  }
  if (spec.analysis == SweepAnalysis::kBasin) spec.basin = std::make_shared<BasinTarget>();
  // a basin's axes are the orbit's apex variables (apex_state_variables), any other sweep's
  // parameters
  const bool basin = spec.analysis == SweepAnalysis::kBasin;
  auto axis_key = [&](const std::string& key, const std::string& field) {
    if (!basin) return check_key(key, field);
    if (apex_state_index(key) < 0) {
      std::string known;
      for (const auto& v : apex_state_variables()) known += (known.empty() ? "" : ", ") + std::string(v.name);
      throw InvalidParameter(field, "a basin sweeps the orbit's apex variables; unknown '" + key + "'; known: " + known);
    }
  };
  auto axis_value = [&](const std::string& key, const std::string& value) {
    if (!basin) return check_param_text(key, value);
    char* end = nullptr;
    const double x = std::strtod(value.c_str(), &end);
    if (value.empty() || *end != '\0' || !std::isfinite(x)) throw InvalidParameter(key, "must be a finite number");
  };
  if (j.contains("set")) {
    if (!j["set"].is_object()) throw InvalidParameter("set", "must be an object {key: value}");
    for (const auto& [key, value] : j["set"].items()) {
      check_key(key, "set." + key);
      spec.fixed.emplace_back(key, value_text(value, "set." + key));
    }
  }
  if (j.contains("changes")) {
    const ordered& cs = j["changes"];
    if (!cs.is_array()) throw InvalidParameter("changes", "must be an array of {t, key, value}");
    for (size_t i = 0; i < cs.size(); ++i) {
      const std::string field = "changes[" + std::to_string(i) + "]";
      const ordered& c = cs[i];
      if (!c.is_object() || !c.contains("t") || !c["t"].is_number() || !c.contains("key") ||
          !c["key"].is_string() || !c.contains("value")) {
        throw InvalidParameter(field, "must be {\"t\": seconds, \"key\": name, \"value\": v}");
      }
      char t_text[40];
      std::snprintf(t_text, sizeof t_text, "%.17g", c["t"].get<double>());
      try {
        LiveChange live = parse_change(std::string(t_text) + ":" + c["key"].get<std::string>() + "=" +
                                       value_text(c["value"], field + ".value"));
        if (live.t >= spec.duration) throw InvalidParameter("t", "after the sweep's duration");
        spec.changes.push_back(std::move(live));
      } catch (const InvalidParameter& e) {
        throw InvalidParameter(field, e.what());
      }
    }
  }
  const bool has_grid = j.contains("grid"), has_points = j.contains("points");
  if (has_grid == has_points) throw InvalidParameter("grid", "give exactly one of grid or points");
  if (has_grid) {
    std::vector<std::pair<std::string, std::vector<std::string>>> axes;
    const ordered& g = j["grid"];
    if (g.is_object()) {
      for (const auto& [key, values] : g.items()) {
        const std::string field = "grid." + key;
        axis_key(key, field);
        if (!values.is_array() || values.empty()) {
          throw InvalidParameter(field, "must be a non-empty array of values");
        }
        std::vector<std::string> texts;
        for (size_t i = 0; i < values.size(); ++i) {
          texts.push_back(value_text(values[i], field + "[" + std::to_string(i) + "]"));
        }
        axes.emplace_back(key, std::move(texts));
      }
    } else if (g.is_array()) {
      for (size_t a = 0; a < g.size(); ++a) {
        const std::string field = "grid[" + std::to_string(a) + "]";
        if (!g[a].is_object() || !g[a].contains("key") || !g[a]["key"].is_string() ||
            !g[a].contains("values") || !g[a]["values"].is_array() || g[a]["values"].empty()) {
          throw InvalidParameter(field, "must be {\"key\": name, \"values\": [v, ...]}");
        }
        const std::string key = g[a]["key"].get<std::string>();
        axis_key(key, field + ".key");
        std::vector<std::string> texts;
        const ordered& values = g[a]["values"];
        for (size_t i = 0; i < values.size(); ++i) {
          texts.push_back(value_text(values[i], field + ".values[" + std::to_string(i) + "]"));
        }
        axes.emplace_back(key, std::move(texts));
      }
    } else {
      throw InvalidParameter("grid", "must be an object or an array of axes");
    }
    if (axes.empty()) throw InvalidParameter("grid", "needs at least one axis");
    double total = 1.0;
    for (const auto& [key, values] : axes) {
      for (const std::string& k : spec.keys) {
        if (k == key) throw InvalidParameter("grid." + key, "appears twice");
      }
      spec.keys.push_back(key);
      total *= static_cast<double>(values.size());
    }
    check_size("grid", total);
    spec.total_points = static_cast<long>(total);
    // each value within its parameter's range, whichever shard has its points (what involves
    // other parameters is checked point by point below)
    for (size_t a = 0; a < axes.size(); ++a) {
      for (size_t i = 0; i < axes[a].second.size(); ++i) {
        try {
          axis_value(axes[a].first, axes[a].second[i]);
        } catch (const InvalidParameter& e) {
          throw InvalidParameter("grid." + axes[a].first + "[" + std::to_string(i) + "]", e.what());
        }
      }
    }
    // Cartesian product, the last axis varying fastest: point `index` has, on each axis, the
    // digit of `index` in the mixed radix of the axis sizes
    for (long index = shard.index; index < spec.total_points; index += shard.count) {
      SweepPoint p;
      p.index = static_cast<int>(index);
      p.values.resize(axes.size());
      long rest = index;
      for (size_t a = axes.size(); a-- > 0;) {
        const auto n = static_cast<long>(axes[a].second.size());
        p.values[a] = {axes[a].first, axes[a].second[static_cast<size_t>(rest % n)]};
        rest /= n;
      }
      spec.points.push_back(std::move(p));
    }
  } else {
    const ordered& pts = j["points"];
    if (!pts.is_array() || pts.empty()) {
      throw InvalidParameter("points", "must be a non-empty array of {key: value} objects");
    }
    check_size("points", static_cast<double>(pts.size()));
    spec.total_points = static_cast<long>(pts.size());
    // every point is read (its keys make the table's columns, the same in every shard); the
    // shard's are kept
    for (size_t i = 0; i < pts.size(); ++i) {
      const std::string field = "points[" + std::to_string(i) + "]";
      if (!pts[i].is_object()) throw InvalidParameter(field, "must be an object {key: value}");
      SweepPoint p;
      p.index = static_cast<int>(i);
      for (const auto& [key, value] : pts[i].items()) {
        axis_key(key, field + "." + key);
        p.values.emplace_back(key, value_text(value, field + "." + key));
        if (basin) {  // (a run's values are checked as the point's whole run, below)
          try {
            axis_value(key, p.values.back().second);
          } catch (const InvalidParameter& e) {
            throw InvalidParameter(field + "." + key, e.what());
          }
        }
        bool known = false;
        for (const std::string& k : spec.keys) known = known || k == key;
        if (!known) spec.keys.push_back(key);
      }
      if (static_cast<int>(i % static_cast<size_t>(shard.count)) == shard.index) spec.points.push_back(std::move(p));
    }
  }
  // every point of the shard must make a valid run; name the point and the key when it does not
  for (const SweepPoint& p : spec.points) {
    try {
      (void)point_config(spec, p, model);
    } catch (const InvalidParameter& e) {
      throw InvalidParameter("point " + std::to_string(p.index) + ": " + e.field(), e.what());
    }
  }
  return spec;
}

SweepSpec load_sweep_file(const std::string& path, const Model& model, Shard shard) {
  std::ifstream in(path);
  if (!in) throw InvalidParameter("sweep_file", "cannot open '" + path + "'");
  std::stringstream s;
  s << in.rdbuf();
  return parse_sweep(s.str(), model, kMaxSweepPoints, shard);
}

RunConfig point_config(const SweepSpec& spec, const SweepPoint& point, const Model& model) {
  RunConfig c = find_scenario(spec.scenario).config;
  for (const auto& [k, v] : spec.fixed) set_param(c, model, k, std::string_view(v));
  if (spec.analysis != SweepAnalysis::kBasin) {  // a basin's values are apex variables
    for (const auto& [k, v] : point.values) set_param(c, model, k, std::string_view(v));
  }
  c.duration = spec.duration;
  validate(c, model);
  return c;
}

SweepRow run_point(const SweepSpec& spec, const SweepPoint& point,
                   const std::shared_ptr<const Model>& model) {
  const Scenario& sc = find_scenario(spec.scenario);
  Run run(model, make_run_spec(sc, point_config(spec, point, *model)), spec.changes);
  while (run.tick()) {
  }
  const State& state = run.sim().state();
  SweepRow r;
  r.index = point.index;
  r.values = point.values;
  r.fell = state.fallen;
  r.fall_reason = r.fell ? to_string(state.fall_reason) : "";
  r.fall_time = r.fell ? state.fall_time : std::nan("");
  r.sim_time = state.t;
  r.stats = run.stats({spec.settle_steps, spec.speed_window});
  return r;
}

std::string sweep_csv_header(const SweepSpec& spec) {
  std::string h = "index";
  for (const std::string& k : spec.keys) h += "," + k;
  if (spec.analysis == SweepAnalysis::kBasin) return h + ",outcome,steps,period,speed,distance,detail";
  if (spec.analysis == SweepAnalysis::kOrbit) {
    return h + ",converged,period,iterations,residual,speed,stride_time,eri_min,eri_max,max_abs_multiplier,"
               "stable,m1_re,m1_im,m2_re,m2_im,why";
  }
  h += ",outcome,fall_reason,fall_time,sim_time,mean_vx,steps,eri_mean,eri_sd,step_period,"
       "t_contact,t_flight,theta_o,vz_i,max_grf_leg_angle,max_friction_ratio";
  return h;
}

namespace {
std::string num(double v) {
  if (!std::isfinite(v)) return "";
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.9g", v);
  return buf;
}
}  // namespace

std::string sweep_csv_row(const SweepRow& r) {
  const RunStats& st = r.stats;
  std::string s = std::to_string(r.index);
  for (const auto& kv : r.values) s += "," + kv.second;
  s += std::string(",") + (r.fell ? "fell" : "running") + "," + r.fall_reason + "," +
       num(r.fall_time) + "," + num(r.sim_time) + "," + num(st.mean_speed) + "," +
       std::to_string(st.steps) + "," + num(st.eri_mean) + "," + num(st.eri_sd) + "," +
       num(st.step_period) + "," + num(st.contact_time) + "," + num(st.flight_time) + "," +
       num(st.touchdown_angle) + "," + num(st.touchdown_vz) + "," + num(st.max_grf_leg_angle) +
       "," + num(st.max_friction_ratio);
  return s;
}

namespace {

// A CSV field: text with a comma, a quote or a line break is quoted, its quotes doubled.
std::string csv_field(const std::string& text) {
  if (text.find_first_of(",\"\n\r") == std::string::npos) return text;
  std::string q = "\"";
  for (char c : text) q += c == '"' ? std::string("\"\"") : std::string(1, c);
  return q + "\"";
}

std::string orbit_csv_row(const SweepPoint& point, const Orbit& o) {
  std::string s = std::to_string(point.index);
  for (const auto& kv : point.values) s += "," + kv.second;
  double eri_min = std::nan(""), eri_max = std::nan("");
  for (double e : o.eri) {
    eri_min = std::isnan(eri_min) ? e : std::min(eri_min, e);
    eri_max = std::isnan(eri_max) ? e : std::max(eri_max, e);
  }
  const auto m = [&](std::size_t k) { return k < o.multipliers.size() ? o.multipliers[k] : std::complex<double>(std::nan(""), std::nan("")); };
  s += std::string(",") + (o.converged ? "true" : "false") + "," + std::to_string(o.period) + "," +
       std::to_string(o.iterations) + "," + num(o.residual) + "," + (o.converged ? num(o.speed) : "") + "," +
       (o.converged ? num(o.stride_time) : "") + "," + num(eri_min) + "," + num(eri_max) + "," +
       (o.converged ? num(o.max_abs_multiplier) : "") + "," + (o.converged ? (o.stable ? "true" : "false") : "") +
       "," + num(m(0).real()) + "," + num(m(0).imag()) + "," + num(m(1).real()) + "," + num(m(1).imag()) + "," +
       csv_field(o.why);
  return s;
}

}  // namespace

std::string point_csv_row(const SweepSpec& spec, const SweepPoint& point, const std::shared_ptr<const Model>& model) {
  if (spec.analysis == SweepAnalysis::kRun) return sweep_csv_row(run_point(spec, point, model));
  OrbitOptions opt;
  opt.period = spec.period;
  opt.warmup_steps = spec.warmup_steps;
  const RunConfig config = point_config(spec, point, *model);
  if (spec.analysis == SweepAnalysis::kOrbit) return orbit_csv_row(point, find_orbit(model, config, opt));
  BasinTarget& target = *spec.basin;
  std::call_once(target.once, [&] {
    target.orbit = find_orbit(model, config, opt);
    if (target.orbit.converged) target.apexes = orbit_apexes(model, config, target.orbit);
  });
  if (!target.orbit.converged) {
    throw InvalidParameter("analysis", "no periodic gait to find the basin of: " + target.orbit.why);
  }
  ApexState start = target.orbit.state;
  for (const auto& [k, v] : point.values) start[apex_state_index(k)] = std::strtod(v.c_str(), nullptr);
  BasinOptions bo;
  bo.max_steps = spec.max_steps;
  const BasinOutcome o = basin_outcome(model, config, target.apexes, start, bo);
  std::string s = std::to_string(point.index);
  for (const auto& kv : point.values) s += "," + kv.second;
  s += std::string(",") + to_string(o.kind) + "," + std::to_string(o.steps) + "," + std::to_string(o.period) + "," +
       num(o.speed) + "," + num(o.distance) + "," + csv_field(o.detail);
  return s;
}

nlohmann::json sweep_row_json(const SweepRow& r) {
  auto n = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(); };
  const RunStats& st = r.stats;
  nlohmann::json values = nlohmann::json::object();
  for (const auto& [k, v] : r.values) values[k] = v;
  return {{"index", r.index},
          {"values", values},
          {"outcome", r.fell ? "fell" : "running"},
          {"fall_reason", r.fell ? nlohmann::json(r.fall_reason) : nlohmann::json()},
          {"fall_time", n(r.fall_time)},
          {"sim_time", n(r.sim_time)},
          {"mean_vx", n(st.mean_speed)},
          {"steps", st.steps},
          {"eri_mean", n(st.eri_mean)},
          {"eri_sd", n(st.eri_sd)},
          {"step_period", n(st.step_period)},
          {"t_contact", n(st.contact_time)},
          {"t_flight", n(st.flight_time)},
          {"theta_o", n(st.touchdown_angle)},
          {"vz_i", n(st.touchdown_vz)},
          {"max_grf_leg_angle", n(st.max_grf_leg_angle)},
          {"max_friction_ratio", n(st.max_friction_ratio)}};
}

nlohmann::ordered_json sweep_description(const SweepSpec& spec, const Model& model) {
  RunConfig base = find_scenario(spec.scenario).config;
  for (const auto& [k, v] : spec.fixed) set_param(base, model, k, std::string_view(v));
  base.duration = spec.duration;
  ordered parameters = ordered::object();
  // numbers as JSON numbers: their shortest text reads back to the same double
  for (const ParamSpec& p : param_specs()) {
    if (p.kind == ParamKind::kChoice || !std::isfinite(get_param(base, p.key))) {
      parameters[p.key] = get_param_text(base, p.key);
    } else {
      parameters[p.key] = get_param(base, p.key);
    }
  }
  ordered fixed = ordered::object();
  for (const auto& [k, v] : spec.fixed) fixed[k] = v;
  ordered d;
  d["scenario"] = spec.scenario;
  d["analysis"] = spec.analysis == SweepAnalysis::kOrbit ? "orbit" : spec.analysis == SweepAnalysis::kBasin ? "basin" : "run";
  if (spec.analysis != SweepAnalysis::kRun) {
    d["period"] = spec.period;
    d["warmup"] = spec.warmup_steps;
  }
  if (spec.analysis == SweepAnalysis::kBasin) d["max_steps"] = spec.max_steps;
  d["duration"] = spec.duration;
  d["speed_window"] = spec.speed_window;
  d["settle_steps"] = spec.settle_steps;
  d["points"] = spec.total_points;
  d["swept_keys"] = spec.keys;
  d["header"] = sweep_csv_header(spec);
  d["set"] = fixed;
  d["parameters"] = parameters;
  d["model"] = model_params_to_json(model.params());
  return d;
}

std::pair<int, int> parse_shard(const std::string& text) {
  const auto slash = text.find('/');
  int i = -1, n = -1;
  // (from_chars: no sign, no spaces, no overflow into undefined behaviour)
  const auto whole = [&text](std::size_t from, std::size_t to, int& out) {
    const char* first = text.data() + from;
    const char* last = text.data() + to;
    const auto [end, ec] = std::from_chars(first, last, out);
    return first != last && ec == std::errc() && end == last;
  };
  if (slash == std::string::npos || !whole(0, slash, i) || !whole(slash + 1, text.size(), n) || n < 1 ||
      i < 0 || i >= n) {
    throw InvalidParameter("shard", "expected i/N with 0 <= i < N, got '" + text + "'");
  }
  return {i, n};
}

std::string sweep_table(const SweepSpec& spec, const std::shared_ptr<const Model>& model, int jobs,
                        const SweepProgress& on_point) {
  const std::vector<SweepPoint>& mine = spec.points;  // only the shard's were made
  std::vector<std::string> rows(mine.size());
  std::atomic<std::size_t> next{0};
  std::size_t done = 0;
  std::mutex progress_mu;
  std::atomic<bool> failed{false};  // a point failed: the others stop, its error is thrown
  std::exception_ptr error;
  std::mutex error_mu;
  auto worker = [&] {
    try {
      for (std::size_t k; !failed && (k = next.fetch_add(1)) < mine.size();) {
        rows[k] = point_csv_row(spec, mine[k], model);
        std::lock_guard lock(progress_mu);
        ++done;
        if (on_point) on_point(done, mine.size());
      }
    } catch (...) {
      failed = true;
      std::lock_guard lock(error_mu);
      if (!error) error = std::current_exception();
    }
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < std::min<int>(jobs, static_cast<int>(mine.size())); ++t) pool.emplace_back(worker);
  worker();
  for (auto& t : pool) t.join();
  if (error) std::rethrow_exception(error);
  std::string table = sweep_csv_header(spec) + "\n";
  for (const std::string& r : rows) table += r + "\n";
  return table;
}

}  // namespace biped::io
