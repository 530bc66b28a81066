// biped._core: the simulation core in-process, for Python. The package biped (biped/__init__.py)
// wraps it; its docstrings and biped/__init__.pyi are the reference.
//
// Every run here is a biped::Run, as in biped-sim, the server and sweeps, and each result is
// made by the functions they use (io::csv_values and io::csv_row for the trajectory,
// io::summary_json for the summary, io::sweep_table for a sweep), so the same request gives the
// same numbers and the same bytes everywhere. Requests are resolved as biped-sim resolves its
// flags: the scenario's configuration, then each keyword through set_param, changes through
// parse_change, then validate.
//
// The GIL is released while the core computes: a run, an advance, a sweep (on its own threads)
// and the analyses. Python objects are made only before and after, with the GIL held. Bad input
// raises biped.InvalidParameter, a ValueError whose message names the key and its range and
// whose `key` attribute is the key; nothing a caller passes ends the interpreter.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include "biped/io/model_json.hpp"
#include "biped/io/orbit_json.hpp"
#include "biped/io/run_record.hpp"
#include "biped/io/sweep.hpp"
#include "biped/orbit.hpp"
#include "biped/params.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/terrain.hpp"

namespace py = pybind11;
using namespace pybind11::literals;

namespace {

constexpr int kMaxJobs = 256;
/// Most trajectory rows one run keeps (1.5 GB of arrays, 2.8 h simulated): a longer run is asked
/// for trajectory=False rather than left to exhaust the memory.
constexpr double kMaxTrajectoryRows = 1e7;
/// Ticks between two looks for a pending KeyboardInterrupt while a run computes.
constexpr long kSignalCheckTicks = 1 << 16;

// Takes the GIL for a moment to see whether Ctrl-C was pressed (in the main thread); raises
// KeyboardInterrupt out of the computing loop when it was.
void check_signals() {
  py::gil_scoped_acquire gil;
  if (PyErr_CheckSignals() != 0) throw py::error_already_set();
}

// a vector handed to NumPy without a copy: the array owns it
template <typename T>
py::array_t<T> to_array(std::vector<T>&& v) {
  auto* owned = new std::vector<T>(std::move(v));
  py::capsule owner(owned, [](void* p) { delete static_cast<std::vector<T>*>(p); });
  return py::array_t<T>(static_cast<py::ssize_t>(owned->size()), owned->data(), owner);
}

// JSON text to a Python object, through the json module (the summary and analyses are made as
// JSON by core_io, the same text biped-sim writes)
py::object from_json(const std::string& text) { return py::module_::import("json").attr("loads")(text); }

std::string text_of(const py::handle& v) { return py::repr(v).cast<std::string>(); }

// The model: None (Table I), a path to a model file (as biped-sim --model), or a dict of model
// parameters (the file's keys).
std::shared_ptr<const biped::Model> make_model(const py::object& model) {
  if (model.is_none()) return std::make_shared<const biped::Model>();
  if (py::isinstance<py::dict>(model)) {
    std::string text;
    try {
      text = py::module_::import("json").attr("dumps")(model).cast<std::string>();
    } catch (const py::error_already_set&) {
      throw biped::InvalidParameter("model", "a model's values must be numbers, got " + text_of(model));
    }
    return std::make_shared<const biped::Model>(biped::io::model_params_from_json(nlohmann::json::parse(text)));
  }
  py::object path;
  try {
    path = py::module_::import("os").attr("fspath")(model);
  } catch (const py::error_already_set&) {
    throw biped::InvalidParameter("model", "must be None, a dict of model parameters or a path, got " + text_of(model));
  }
  if (!py::isinstance<py::str>(path)) throw biped::InvalidParameter("model", "a path must be text, got " + text_of(model));
  return std::make_shared<const biped::Model>(biped::io::load_model_file(path.cast<std::string>()));
}

// A value for set_param: text, or a number (bool is refused: no key is a flag).
struct Value {
  bool is_text = false;
  std::string text;
  double number = 0.0;
};

Value to_value(const std::string& key, const py::handle& v) {
  Value out;
  if (py::isinstance<py::str>(v)) {
    out.is_text = true;
    out.text = v.cast<std::string>();
    return out;
  }
  if (py::isinstance<py::bool_>(v) || PyNumber_Check(v.ptr()) == 0) {
    throw biped::InvalidParameter(key, "must be a number or a choice's name, got " + text_of(v));
  }
  try {
    out.number = py::float_(py::reinterpret_borrow<py::object>(v)).cast<double>();
  } catch (const py::error_already_set&) {
    throw biped::InvalidParameter(key, "must be a number or a choice's name, got " + text_of(v));
  }
  return out;
}

void set_value(biped::RunConfig& config, const biped::Model& model, const std::string& key, const Value& v) {
  if (v.is_text) {
    biped::set_param(config, model, key, std::string_view(v.text));
  } else {
    biped::set_param(config, model, key, v.number);
  }
}

// terrain= beyond a kind's name: a profile's vertices, [(x, z), ...] in m, or the path of a
// profile file (biped-sim --terrain FILE). Either makes the run's ground that profile.
bool set_terrain_profile(biped::RunConfig& config, const py::handle& v) {
  static const char* const kinds[] = {"flat", "grade", "step", "rough", "profile"};
  const py::object os_path = py::module_::import("os").attr("PathLike");
  if (py::isinstance<py::str>(v)) {
    const std::string text = v.cast<std::string>();
    for (const char* k : kinds) {
      if (text == k) return false;  // a kind: set_param takes it
    }
    std::FILE* f = std::fopen(text.c_str(), "r");
    if (f == nullptr) {
      throw biped::InvalidParameter("terrain", "'" + text +
                                                   "' is neither a kind (flat, grade, step, rough, profile) "
                                                   "nor a readable profile file");
    }
    std::fclose(f);
    config.terrain.points = biped::io::load_terrain_file(text);
  } else if (py::isinstance(v, os_path)) {
    config.terrain.points = biped::io::load_terrain_file(py::str(py::module_::import("os").attr("fspath")(v)).cast<std::string>());
  } else if (py::isinstance<py::sequence>(v) || py::hasattr(v, "__array__")) {
    const py::sequence seq = py::isinstance<py::sequence>(v) ? py::reinterpret_borrow<py::sequence>(v)
                                                             : py::sequence(py::module_::import("numpy").attr("asarray")(v).attr("tolist")());
    std::vector<Eigen::Vector2d> check;
    auto points = std::make_shared<std::vector<std::array<double, 2>>>();
    for (size_t i = 0; i < seq.size(); ++i) {
      const py::object p = seq[i];  // owned: a row of an array exists only here
      const std::string where = "vertex " + std::to_string(i) + " must be (x, z), two numbers in m, got ";
      if (py::isinstance<py::str>(p) || !py::isinstance<py::sequence>(p) || py::len(p) != 2) {
        throw biped::InvalidParameter("terrain", where + text_of(p));
      }
      const py::sequence xz = py::reinterpret_borrow<py::sequence>(p);
      std::array<double, 2> xy{};
      for (size_t j = 0; j < 2; ++j) {
        const py::object c = xz[j];
        if (py::isinstance<py::bool_>(c) || PyNumber_Check(c.ptr()) == 0) throw biped::InvalidParameter("terrain", where + text_of(p));
        xy[j] = py::float_(py::reinterpret_borrow<py::object>(c)).cast<double>();
      }
      points->push_back(xy);
      check.emplace_back(xy[0], xy[1]);
    }
    const biped::Terrain validated(std::move(check));  // throws naming the first bad vertex
    config.terrain.points = std::move(points);
  } else {
    throw biped::InvalidParameter("terrain", "must be a kind's name, a profile's vertices [(x, z), ...] or a profile "
                                             "file's path, got " + text_of(v));
  }
  config.terrain.kind = biped::TerrainKind::kProfile;
  return true;
}

// A scenario's configuration with keyword overrides, as biped-sim's --set makes it.
biped::RunConfig make_config(const biped::Scenario& scenario, const biped::Model& model, const py::dict& params) {
  biped::RunConfig config = scenario.config;
  for (const auto& [k, v] : params) {
    const std::string key = py::str(k).cast<std::string>();
    if (key == "terrain" && set_terrain_profile(config, v)) continue;
    set_value(config, model, key, to_value(key, v));
  }
  return config;
}

void set_duration(biped::RunConfig& config, const py::object& duration, bool open_ended_allowed) {
  if (duration.is_none()) return;
  const Value v = to_value("duration", duration);
  if (v.is_text || !std::isfinite(v.number) || v.number < 0.0 || (v.number == 0.0 && !open_ended_allowed)) {
    throw biped::InvalidParameter("duration", open_ended_allowed ? "must be a finite number of seconds >= 0 (0: open-ended), got " + text_of(duration)
                                                                 : "must be a finite number of seconds > 0, got " + text_of(duration));
  }
  config.duration = v.number;
}

// the shortest text that reads back as x (Python's repr of a float)
std::string format_number(double x) { return py::repr(py::float_(x)).cast<std::string>(); }

// (t, key, value) tuples to live changes, through parse_change as biped-sim's --change T:KEY=VALUE
std::vector<biped::LiveChange> make_changes(const py::object& changes) {
  std::vector<biped::LiveChange> out;
  if (changes.is_none()) return out;
  for (const py::handle& item : changes) {
    if (!py::isinstance<py::sequence>(item) || py::isinstance<py::str>(item) || py::len(item) != 3) {
      throw biped::InvalidParameter("changes", "each change is a tuple (t, key, value), got " + text_of(item));
    }
    const py::sequence c = py::reinterpret_borrow<py::sequence>(item);
    const Value t = to_value("changes", c[0]);
    if (t.is_text || !py::isinstance<py::str>(c[1])) {
      throw biped::InvalidParameter("changes", "each change is a tuple (t s, key, value), got " + text_of(item));
    }
    const std::string key = c[1].cast<std::string>();
    const Value v = to_value(key, c[2]);
    out.push_back(biped::parse_change(format_number(t.number) + ":" + key + "=" + (v.is_text ? v.text : format_number(v.number))));
  }
  return out;
}

py::dict step_dict(const biped::StepMetrics& s) {
  py::dict d;
#define BIPED_STEP_METRIC_TO_DICT(type, name, proto_name, initial, unit, description) d[#name] = s.name;
  BIPED_STEP_METRICS(BIPED_STEP_METRIC_TO_DICT)
#undef BIPED_STEP_METRIC_TO_DICT
  return d;
}

// per-step metrics as one array per field of BIPED_STEP_METRICS
py::dict steps_arrays(const std::vector<biped::StepMetrics>& steps) {
  py::dict d;
  const auto n = static_cast<py::ssize_t>(steps.size());
#define BIPED_STEP_METRIC_COLUMN(type, name, proto_name, initial, unit, description) \
  {                                                                                   \
    py::array_t<type> a(n);                                                           \
    type* p = a.mutable_data();                                                       \
    for (py::ssize_t i = 0; i < n; ++i) p[i] = steps[static_cast<size_t>(i)].name;    \
    d[#name] = std::move(a);                                                          \
  }
  BIPED_STEP_METRICS(BIPED_STEP_METRIC_COLUMN)
#undef BIPED_STEP_METRIC_COLUMN
  return d;
}

bool has_step(biped::EventType t) {
  return t == biped::EventType::kTouchdown || t == biped::EventType::kLiftoff || t == biped::EventType::kStepComplete;
}

py::dict event_dict(const biped::Event& e) {
  py::dict d("t"_a = e.t, "type"_a = biped::to_string(e.type));
  d["leg"] = e.leg >= 0 ? py::object(py::int_(e.leg)) : py::object(py::none());
  if (e.type == biped::EventType::kFall) d["reason"] = biped::to_string(e.reason);
  if (e.type == biped::EventType::kParamChange) {
    d["key"] = e.key;
    d["value"] = e.value;
  }
  if (e.type == biped::EventType::kSlipStart) d["direction"] = static_cast<int>(e.value);
  if (e.type == biped::EventType::kSlipEnd) d["distance"] = e.value;
  if (has_step(e.type)) d["step"] = step_dict(e.step);
  return d;
}

py::list event_list(const std::vector<biped::Event>& events) {
  py::list out;
  for (const biped::Event& e : events) out.append(event_dict(e));
  return out;
}

py::dict config_dict(const biped::RunConfig& config) {
  py::dict d;
  for (const biped::ParamSpec& s : biped::param_specs()) {
    if (s.kind == biped::ParamKind::kChoice) {
      d[s.key.c_str()] = biped::get_param_text(config, s.key);
    } else {
      d[s.key.c_str()] = biped::get_param(config, s.key);
    }
  }
  return d;
}

py::list changes_list(const std::vector<biped::LiveChange>& changes) {
  py::list out;
  for (const biped::LiveChange& c : changes) {
    out.append(py::make_tuple(c.t, c.key, c.is_text ? py::object(py::str(c.text)) : py::object(py::float_(c.number))));
  }
  return out;
}

const biped::Scenario& single_run_scenario(const std::string& name) {
  const biped::Scenario& sc = biped::find_scenario(name);
  if (!sc.study_key.empty()) {
    std::string values;
    for (double v : sc.study_values) values += (values.empty() ? "" : ", ") + format_number(v);
    throw biped::InvalidParameter("scenario", "'" + sc.name + "' is a study of " + sc.study_key + " over " + values +
                                                  ": run 'steady' with " + sc.study_key +
                                                  "=VALUE for each, or sweep them (biped.sweep)");
  }
  return sc;
}

// ---- biped.run

py::dict run(const std::string& scenario_name, const py::object& duration, const py::object& changes,
             const py::dict& params, const py::object& model_arg, bool trajectory) {
  const biped::Scenario& sc = single_run_scenario(scenario_name);
  const auto model = make_model(model_arg);
  biped::RunConfig config = make_config(sc, *model, params);
  set_duration(config, duration, false);
  if (config.duration == 0.0) throw biped::InvalidParameter("duration", "a run here needs a duration > 0 s");
  biped::validate(config, *model);
  const std::vector<biped::LiveChange> live = make_changes(changes);
  biped::check_change_times(config, live);
  const double rows = std::round(config.duration / biped::kTickSeconds) + 1.0;
  if (trajectory && rows > kMaxTrajectoryRows) {
    throw biped::InvalidParameter("duration", "a trajectory keeps at most " + format_number(kMaxTrajectoryRows) +
                                                  " rows (1 ms each): run " + format_number(config.duration) +
                                                  " s with trajectory=False");
  }

  std::array<std::vector<double>, biped::io::kCsvKneeColumns> storage;
  std::span<std::vector<double>> columns;
  std::vector<biped::Event> events;
  std::string summary;
  std::vector<biped::StepMetrics> steps;
  bool knees = false;
  {
    py::gil_scoped_release release;
    biped::Run r(model, biped::make_run_spec(sc, config), live);
    // the knees' columns for a model with knees, as the CSV has them
    knees = r.frame().has_knees;
    columns = std::span(storage).first(knees ? biped::io::kCsvKneeColumns : biped::io::kCsvColumns);
    if (trajectory) {
      for (auto& c : columns) c.reserve(static_cast<size_t>(rows));
    }
    // the 1 kHz output grid: a row at every tick, the first and the last included (biped-sim's)
    for (;;) {
      if (trajectory) {
        const biped::io::CsvValues v = biped::io::csv_values(r.frame(), r.landing_leg());
        for (size_t i = 0; i < columns.size(); ++i) columns[i].push_back(v[i]);
      }
      if (!r.tick()) break;
      events.insert(events.end(), r.events().begin(), r.events().end());
      if (r.tick_index() % kSignalCheckTicks == 0) check_signals();
    }
    summary = biped::io::summary_json(r).dump();
    steps = r.steps();
  }
  py::list names;
  py::list arrays;
  if (trajectory) {
    const std::string& header = biped::io::csv_header(knees);
    size_t from = 0;
    for (auto& c : columns) {
      const size_t comma = header.find(',', from);
      names.append(header.substr(from, comma == std::string::npos ? std::string::npos : comma - from));
      arrays.append(to_array(std::move(c)));
      from = comma + 1;
    }
  }
  // the columns the CSV writes as integers (the phase, written as its name, aside)
  py::list integer_columns;
  if (trajectory) {
    for (size_t i : {biped::io::kCsvStanceLegColumn, biped::io::kCsvSlideColumn}) integer_columns.append(names[i]);
  }
  return py::dict("columns"_a = names, "arrays"_a = arrays, "integer_columns"_a = integer_columns,
                  "steps"_a = steps_arrays(steps),
                  "summary"_a = from_json(summary), "events"_a = event_list(events));
}

// The CSV text of trajectory columns (csv_header() order), as biped-sim --csv writes it.
std::string trajectory_csv(const std::vector<py::array_t<double, py::array::c_style | py::array::forcecast>>& cols) {
  if (cols.size() != biped::io::kCsvColumns && cols.size() != biped::io::kCsvKneeColumns) {
    throw biped::InvalidParameter("columns", "a trajectory has " + std::to_string(biped::io::kCsvColumns) + " columns (" +
                                                 std::to_string(biped::io::kCsvKneeColumns) + " with knees)");
  }
  const bool knees = cols.size() == biped::io::kCsvKneeColumns;
  const py::ssize_t n = cols[0].size();
  std::array<const double*, biped::io::kCsvKneeColumns> p{};
  for (size_t i = 0; i < cols.size(); ++i) {
    if (cols[i].ndim() != 1 || cols[i].size() != n) throw biped::InvalidParameter("columns", "columns of one length");
    p[i] = cols[i].data();
  }
  std::string out = biped::io::csv_header(knees) + "\n";
  out.reserve(static_cast<size_t>(n) * 160);
  for (py::ssize_t r = 0; r < n; ++r) {
    biped::io::CsvValues v{};
    for (size_t i = 0; i < cols.size(); ++i) v[i] = p[i][r];
    out += biped::io::csv_row(v, knees);
    out += '\n';
  }
  return out;
}

// ---- biped.Simulation

class PySimulation {
 public:
  PySimulation(const std::string& scenario_name, const py::object& duration, const py::dict& params,
               const py::object& model_arg) {
    const biped::Scenario& sc = single_run_scenario(scenario_name);
    model_ = make_model(model_arg);
    biped::RunConfig config = make_config(sc, *model_, params);
    config.duration = 0.0;
    set_duration(config, duration, true);
    biped::validate(config, *model_);
    run_ = std::make_unique<biped::Run>(model_, biped::make_run_spec(sc, config));
  }
  PySimulation(const PySimulation& other) : model_(other.model_) {
    const auto guard = other.lock();
    run_ = std::make_unique<biped::Run>(*other.run_);
    events_ = other.events_;
  }

  bool advance(double dt) {
    const double ticks = std::round(dt / biped::kTickSeconds);
    if (!std::isfinite(dt) || dt <= 0.0 || ticks < 1.0 || ticks > 1e9 ||
        std::abs(ticks * biped::kTickSeconds - dt) > 1e-9) {
      throw biped::InvalidParameter("dt", "must be a positive whole number of 1 ms ticks (at most 1e6 s), got " +
                                              format_number(dt));  // before the GIL is released: format_number needs it
    }
    py::gil_scoped_release release;
    const std::lock_guard lock(mu_);
    events_.clear();
    for (long k = 0; k < static_cast<long>(ticks); ++k) {
      if (!run_->tick()) break;
      events_.insert(events_.end(), run_->events().begin(), run_->events().end());
      if (run_->tick_index() % kSignalCheckTicks == 0) check_signals();
    }
    return !run_->done();
  }

  double set(const std::string& key, const py::handle& value) {
    const Value v = to_value(key, value);
    biped::ParamSetting s;
    s.key = key;
    s.is_text = v.is_text;
    s.text = v.text;
    s.number = v.number;
    const auto guard = lock();
    run_->change({s});
    events_ = run_->events();
    return run_->sim().state().t;
  }

  std::pair<double, double> push(double force_x, double force_z, double duration) {
    const auto guard = lock();
    const biped::Run::PushTimes t = run_->push(force_x, force_z, duration);
    events_ = run_->events();
    return {t.start, t.end};
  }

  void reset() {
    const auto guard = lock();
    run_->reset();
    events_.clear();
  }

  py::dict state() const {
    const auto guard = lock();
    const biped::State& s = run_->sim().state();
    const biped::Frame f = run_->frame();
    auto vec = [](const biped::Vec2& v) { return to_array(std::vector<double>{v.x(), v.y()}); };
    std::vector<double> feet{f.foot[0].x(), f.foot[0].y(), f.foot[1].x(), f.foot[1].y()};
    py::array_t<double> foot = to_array(std::move(feet));
    foot.resize({2, 2});
    py::dict d;
    d["t"] = s.t;
    d["q"] = to_array(std::vector<double>(s.q.data(), s.q.data() + s.q.size()));
    d["qd"] = to_array(std::vector<double>(s.qd.data(), s.qd.data() + s.qd.size()));
    d["phase"] = biped::to_string(s.phase);
    d["stance_leg"] = f.stance_leg;
    d["landing_leg"] = run_->landing_leg();
    d["anchor"] = vec(s.anchor);
    d["cm"] = vec(f.cm);
    d["cm_velocity"] = vec(f.cm_velocity);
    d["hip"] = vec(f.hip);
    d["pitch"] = f.pitch;
    d["leg_angle"] = to_array(std::vector<double>{f.leg_angle[0], f.leg_angle[1]});
    d["leg_length"] = to_array(std::vector<double>{f.leg_length[0], f.leg_length[1]});
    d["foot"] = std::move(foot);
    if (f.has_knees) {
      py::array_t<double> knee =
          to_array(std::vector<double>{f.knee[0].x(), f.knee[0].y(), f.knee[1].x(), f.knee[1].y()});
      knee.resize({2, 2});
      d["knee"] = std::move(knee);
    } else {
      d["knee"] = py::none();
    }
    d["grf"] = vec(f.grf);
    d["eri"] = f.eri;
    d["steps"] = f.steps;
    d["energy"] = run_->sim().energy();
    d["actuator_work"] = s.actuator_work;
    d["impact_loss"] = s.impact_loss;
    d["external_work"] = run_->sim().external_work();
    d["friction_loss"] = run_->sim().friction_loss();
    d["slide"] = f.slide;
    d["ground_height"] = run_->sim().ground_height(f.cm.x());
    d["fallen"] = s.fallen;
    d["fall_reason"] = s.fallen ? py::object(py::str(biped::to_string(s.fall_reason))) : py::object(py::none());
    d["finished"] = s.finished;
    return d;
  }

  py::list events() const {
    const auto guard = lock();
    return event_list(events_);
  }
  double t() const {
    const auto guard = lock();
    return run_->sim().state().t;
  }
  long tick() const {
    const auto guard = lock();
    return run_->tick_index();
  }
  bool done() const {
    const auto guard = lock();
    return run_->done();
  }
  py::dict config() const {
    const auto guard = lock();
    return config_dict(run_->config());
  }
  py::dict steps() const {
    const auto guard = lock();
    return steps_arrays(run_->steps());
  }
  py::list changes() const {
    const auto guard = lock();
    return changes_list(run_->changes());
  }
  py::object summary() const {
    const auto guard = lock();
    return from_json(biped::io::summary_json(*run_).dump());
  }

 private:
  std::shared_ptr<const biped::Model> model_;
  std::unique_ptr<biped::Run> run_;
  std::vector<biped::Event> events_;
  // one call at a time: an advance holds it with the GIL released, and takes the GIL for a
  // moment to look for Ctrl-C, so every other call waits for it with the GIL released too
  mutable std::mutex mu_;

  std::unique_lock<std::mutex> lock() const {
    py::gil_scoped_release release;
    return std::unique_lock(mu_);
  }
};

// ---- sweeps and analyses

std::string sweep(const std::string& json_text, int jobs, const py::object& model_arg) {
  if (jobs < 1 || jobs > kMaxJobs) {
    throw biped::InvalidParameter("jobs", "must be an integer in [1, " + std::to_string(kMaxJobs) + "], got " +
                                              std::to_string(jobs));
  }
  const auto model = make_model(model_arg);
  const biped::io::SweepSpec spec = biped::io::parse_sweep(json_text, *model);
  py::gil_scoped_release release;
  return biped::io::sweep_table(spec, model, jobs);
}

struct Analysis {
  std::shared_ptr<const biped::Model> model;
  biped::RunConfig config;
};

Analysis analysis(const std::string& scenario, const py::dict& params, const py::object& model_arg) {
  Analysis a;
  a.model = make_model(model_arg);
  a.config = make_config(biped::find_scenario(scenario), *a.model, params);
  biped::validate(a.config, *a.model);
  return a;
}

biped::OrbitOptions orbit_options(int period, double tolerance, int warmup, double jacobian_step) {
  biped::OrbitOptions o;
  o.period = period;
  o.tolerance = tolerance;
  o.warmup_steps = warmup;
  o.jacobian_step = jacobian_step;
  biped::check_orbit_options(o);
  return o;
}

py::object orbit(const std::string& scenario, const py::dict& params, const py::object& model_arg, int period,
                 double tolerance, int warmup, double jacobian_step) {
  const biped::OrbitOptions o = orbit_options(period, tolerance, warmup, jacobian_step);
  const Analysis a = analysis(scenario, params, model_arg);
  std::string text;
  {
    py::gil_scoped_release release;
    text = biped::io::orbit_json(biped::find_orbit(a.model, a.config, o)).dump();
  }
  return from_json(text);
}

py::object continue_branch(const std::string& scenario, const std::string& key, double start, double stop, int steps,
                           const py::dict& params, const py::object& model_arg, int period, int warmup) {
  biped::ContinuationOptions o;
  o.orbit = orbit_options(period, o.orbit.tolerance, warmup, o.orbit.jacobian_step);
  o.steps = steps;
  const Analysis a = analysis(scenario, params, model_arg);
  biped::check_continuation(*a.model, a.config, key, start, stop, steps);
  std::string text;
  {
    py::gil_scoped_release release;
    text = biped::io::branch_json(biped::continue_orbit(a.model, a.config, key, start, stop, o)).dump();
  }
  return from_json(text);
}

// ---- the registries

py::list scenarios() {
  py::list out;
  for (const biped::Scenario& s : biped::scenarios()) {
    out.append(py::dict("name"_a = s.name, "description"_a = s.description, "duration"_a = s.config.duration,
                        "study_key"_a = s.study_key.empty() ? py::object(py::none()) : py::object(py::str(s.study_key)),
                        "study_values"_a = s.study_values, "config"_a = config_dict(s.config)));
  }
  return out;
}

py::list params() {
  py::list out;
  for (const biped::ParamSpec& s : biped::param_specs()) {
    py::dict d("key"_a = s.key, "unit"_a = s.unit, "kind"_a = s.kind == biped::ParamKind::kChoice ? "choice" : "number",
               "default"_a = s.default_text, "live"_a = s.live, "description"_a = s.description);
    if (s.kind == biped::ParamKind::kChoice) {
      d["range"] = py::none();
      d["choices"] = s.choices;
    } else {
      d["range"] = py::make_tuple(s.min, s.max);
      d["min_exclusive"] = s.min_exclusive;
      d["choices"] = py::none();
    }
    out.append(std::move(d));
  }
  return out;
}

py::list step_fields() {
  py::list out;
  for (const biped::StepMetricField& f : biped::step_metric_fields()) {
    out.append(py::dict("name"_a = f.name, "unit"_a = f.unit, "description"_a = f.description));
  }
  return out;
}

py::list apex_variables() {
  py::list out;
  for (const biped::StateVariable& v : biped::apex_state_variables()) {
    out.append(py::dict("name"_a = v.name, "unit"_a = v.unit, "description"_a = v.description));
  }
  return out;
}

}  // namespace

PYBIND11_MODULE(_core, m) {
  m.doc() = "The biped core in-process (the package biped wraps it; see its docstrings).";
  m.attr("__version__") = BIPED_VERSION;
  m.attr("TICK_SECONDS") = biped::kTickSeconds;

  static py::exception<biped::InvalidParameter> invalid(m, "InvalidParameter", PyExc_ValueError);
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const biped::InvalidParameter& e) {
      py::object err = py::handle(invalid.ptr())(e.what());
      err.attr("key") = e.field();
      PyErr_SetObject(invalid.ptr(), err.ptr());
    } catch (const nlohmann::json::exception& e) {
      PyErr_SetString(PyExc_ValueError, e.what());
    }
  });

  m.def("scenarios", &scenarios);
  m.def("params", &params);
  m.def("step_fields", &step_fields);
  m.def("apex_variables", &apex_variables);
  m.def("run", &run, "scenario"_a, "duration"_a, "changes"_a, "params"_a, "model"_a, "trajectory"_a);
  m.def("trajectory_csv", &trajectory_csv, "columns"_a);
  m.def("sweep", &sweep, "spec_json"_a, "jobs"_a, "model"_a);
  m.def("orbit", &orbit, "scenario"_a, "params"_a, "model"_a, "period"_a, "tolerance"_a, "warmup"_a,
        "jacobian_step"_a);
  m.def("continue_branch", &continue_branch, "scenario"_a, "key"_a, "start"_a, "stop"_a, "steps"_a, "params"_a,
        "model"_a, "period"_a, "warmup"_a);

  py::class_<PySimulation>(m, "Simulation")
      .def(py::init<const std::string&, const py::object&, const py::dict&, const py::object&>(), "scenario"_a,
           "duration"_a, "params"_a, "model"_a)
      .def("advance", &PySimulation::advance, "dt"_a)
      .def("set", &PySimulation::set, "key"_a, "value"_a)
      .def("push", &PySimulation::push, "force_x"_a, "force_z"_a, "duration"_a)
      .def("reset", &PySimulation::reset)
      .def("fork", [](const PySimulation& s) { return PySimulation(s); })
      .def_property_readonly("state", &PySimulation::state)
      .def_property_readonly("events", &PySimulation::events)
      .def_property_readonly("t", &PySimulation::t)
      .def_property_readonly("tick", &PySimulation::tick)
      .def_property_readonly("done", &PySimulation::done)
      .def_property_readonly("config", &PySimulation::config)
      .def_property_readonly("steps", &PySimulation::steps)
      .def_property_readonly("changes", &PySimulation::changes)
      .def_property_readonly("summary", &PySimulation::summary);
}
