// biped-sim: runs the paper's scenarios from the command line.
//
//   biped-sim version
//   biped-sim scenarios
//   biped-sim params
//   biped-sim run SCENARIO [--set key=value]... [--change T:key=value]... [--push T:FX,FZ,D]...
//                          [--duration S]
//                          [--model FILE] [--csv FILE] [--mcap FILE [--mcap-run-id ID]]
//                          [--summary FILE] [--events] [--quiet]
//   biped-sim sweep FILE [--shard i/N] [--out FILE] [--jobs K] [--model FILE] [--describe]
//   biped-sim orbit SCENARIO [--set key=value]... [--period N] [--json FILE] [--tolerance X]
//                            [--warmup N] [--jacobian-step H] [--model FILE] [--quiet]
//   biped-sim continue SCENARIO --param KEY --from A --to B [--steps N] [--set key=value]...
//                               [--period N] [--json FILE] [--model FILE] [--quiet]
//   biped-sim basin SCENARIO --grid VAR=FROM:TO:N [--grid ...] [--set key=value]... [--period N]
//                            [--max-steps N] [--shard i/N] [--jobs K] [--out FILE.csv] [--quiet]
//
// Exit codes: 0 success, 2 bad usage or bad input (the message names the key), 1 I/O failure.

#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "biped/io/model_json.hpp"
#include "biped/io/orbit_json.hpp"
#include "biped/io/run_record.hpp"
#ifdef BIPED_WITH_MCAP
#include "biped/mcap/run_recording.hpp"
#endif
#include "biped/io/sweep.hpp"
#include "biped/orbit.hpp"
#include "biped/push_limit.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"

namespace {

constexpr int kExitOk = 0;
constexpr int kExitIo = 1;
constexpr int kExitUsage = 2;

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};
struct IoError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

const char* kUsage =
    "usage: biped-sim version\n"
    "       biped-sim scenarios\n"
    "       biped-sim params\n"
    "       biped-sim run SCENARIO [--set key=value]... [--change T:key=value]...\n"
    "                              [--push T:FX,FZ,DURATION]...\n"
    "                              [--duration S] [--model FILE] [--terrain FILE] [--csv FILE]\n"
    "                              [--mcap FILE [--mcap-run-id ID]] [--summary FILE]\n"
    "                              [--events] [--quiet]\n"
    "       biped-sim sweep FILE [--shard i/N] [--out FILE] [--jobs K] [--model FILE] [--quiet]\n"
    "                            [--describe]\n"
    "       biped-sim orbit SCENARIO [--set key=value]... [--period N] [--json FILE]\n"
    "                                [--tolerance X] [--warmup N] [--jacobian-step H]\n"
    "                                [--model FILE] [--quiet]\n"
    "       biped-sim continue SCENARIO --param KEY --from A --to B [--steps N]\n"
    "                                [--set key=value]... [--period N] [--json FILE]\n"
    "                                [--model FILE] [--quiet]\n"
    "       biped-sim basin SCENARIO --grid VAR=FROM:TO:N [--grid ...] [--set key=value]...\n"
    "                             [--period N] [--max-steps N] [--shard i/N] [--jobs K]\n"
    "                             [--out FILE.csv] [--model FILE] [--quiet]\n"
    "       biped-sim push-limit SCENARIO [--set key=value]... [--direction forward|backward|both]\n"
    "                             [--duration S] [--phase apex|touchdown] [--at-step N]\n"
    "                             [--settle S] [--max-impulse NS] [--json FILE] [--model FILE]\n"
    "       biped-sim limit SCENARIO --param KEY --survives A --falls B [--set key=value]...\n"
    "                        [--duration S] [--bisections N] [--json FILE] [--model FILE]\n"
    "\n"
    "  version     print the version of biped-sim\n"
    "  scenarios   list the scenarios (the paper's experiments)\n"
    "  params      list every parameter key with its unit, range and default\n"
    "  run         run a scenario and print a short summary\n"
    "    --set key=value   override a parameter (repeatable); see 'biped-sim params'\n"
    "    --change T:key=value\n"
    "                      a live change at simulated time T s (on the 1 ms grid), as a\n"
    "                      client's setParams would make it (repeatable)\n"
    "    --push T:FX,FZ,DURATION\n"
    "                      a push: force (FX, FZ) N on the torso's CM, x forward, z up, from\n"
    "                      T s for DURATION s, as a client's push would make it (repeatable)\n"
    "    --duration S      simulated seconds (0: the scenario's own)\n"
    "    --model FILE      model parameters from a JSON file (default: Table I)\n"
    "    --terrain FILE    the ground as a profile: a JSON array of [x, z] vertices, m\n"
    "    --csv FILE        trajectory at 1 kHz\n"
    "    --mcap FILE       the run as an MCAP recording for Foxglove and Lichtblick: state and\n"
    "                      GRF at 1 kHz, steps, events, the scene at 30 Hz (docs/foxglove.md)\n"
    "    --mcap-run-id ID  the run id in its topics (/runs/ID/state, ...; default 'sim'):\n"
    "                      with the server's id, the bytes of the server's recording.mcap\n"
    "    --summary FILE    outcome and per-step metrics as JSON\n"
    "    --events          print every event (touchdown, liftoff, apex, ...) as it happens\n"
    "    --quiet           print nothing on success\n"
    "  sweep       run every point of a sweep file (docs/sweeps.md) and write its table as CSV\n"
    "    --shard i/N       only the points whose index is i modulo N (0 <= i < N)\n"
    "    --out FILE        the table (default: standard output)\n"
    "    --jobs K          points computed in parallel (default 1)\n"
    "    --describe        run nothing; print as JSON the version, the point count, the table's\n"
    "                      header, every parameter of the base run and the model\n"
    "  orbit       find the periodic gait (a fixed point of the stride map at the flight apex)\n"
    "              and its Floquet multipliers (docs/stability.md); not converging is an answer\n"
    "    --period N        steps per period (default 1; 2 for a limping gait)\n"
    "    --json FILE       the orbit as JSON\n"
    "    --tolerance X     max |P(s) - s| accepted (default 1e-9)\n"
    "    --warmup N        steps of a plain run that make the starting guess (default 20)\n"
    "    --jacobian-step H relative finite-difference step (default 1e-6)\n"
    "  continue    follow the periodic gait as KEY goes from A to B, with speed, ERI and\n"
    "              multipliers along the branch and the period doublings and folds located\n"
    "    --steps N         parameter intervals (default 20)\n"
    "    --json FILE       the branch as JSON\n"
    "  basin       where starts around the periodic gait go: each grid point is the orbit's apex\n"
    "              with the grid's variables replaced (hip_vx, hip_z, pitch, ...: the names of\n"
    "              'orbit --json'), run until it reaches the orbit, another periodic gait, or\n"
    "              falls; a table with one row per point\n"
    "    --grid VAR=FROM:TO:N  N values from FROM to TO (repeatable: a product grid)\n"
    "    --max-steps N     steps before a point is 'undecided' (default 300)\n"
    "    --shard i/N       only the points whose index is i modulo N\n"
    "    --jobs K          points computed in parallel (default 1)\n"
    "    --out FILE        the table (default: standard output)\n"
    "  push-limit  the largest horizontal push on the torso the gait survives, by bisection on\n"
    "              the impulse (N s): a push of --duration S (default 0.1) from the --phase\n"
    "              (default apex) of step --at-step N (default 20), survived when the run goes\n"
    "              on --settle S (default 10) after it without a fall; also the apexes until\n"
    "              the speed is back within 5 %\n"
    "    --max-impulse NS  the largest impulse tried (default 300 N s)\n"
    "  limit       where the gait stops lasting the whole run as one parameter goes from a\n"
    "              value it survives to one it falls at, by bisection: the smallest friction\n"
    "              coefficient, the steepest grade, the highest step\n"
    "    --param KEY       the parameter (any key of 'biped-sim params')\n"
    "    --survives A      a value the run survives; --falls B a value it falls at\n"
    "    --duration S      the run's length (default the scenario's)\n"
    "    --bisections N    halvings of the bracket (default 12)\n";

struct RunOptions {
  std::string scenario;
  std::vector<std::pair<std::string, std::string>> sets;
  std::vector<biped::LiveChange> changes;
  double duration = -1.0;
  std::string model_file, csv_file, summary_file, terrain_file, mcap_file;
  std::string mcap_run_id = "sim";
  bool quiet = false;
  bool events = false;
};

// A profile file's vertices become the run's ground (terrain=profile) before any --set.
void apply_terrain_file(biped::RunConfig& config, const std::string& file) {
  if (file.empty()) return;
  config.terrain.points = biped::io::load_terrain_file(file);
  config.terrain.kind = biped::TerrainKind::kProfile;
}

// The value after a flag: argv[++i], or a usage error naming the flag.
std::string flag_value(int argc, char** argv, int& i, const char* flag) {
  if (i + 1 >= argc) throw UsageError(std::string(flag) + " needs a value");
  return argv[++i];
}

RunOptions parse_run(int argc, char** argv) {
  RunOptions o;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&](const char* flag) { return flag_value(argc, argv, i, flag); };
    if (a == "--set") {
      const std::string kv = value("--set");
      const auto eq = kv.find('=');
      if (eq == std::string::npos || eq == 0) {
        throw UsageError("--set expects key=value, got '" + kv + "'");
      }
      o.sets.emplace_back(kv.substr(0, eq), kv.substr(eq + 1));
    } else if (a == "--change") {
      o.changes.push_back(biped::parse_change(value("--change")));
    } else if (a == "--push") {
      for (biped::LiveChange& c : biped::parse_push(value("--push"))) o.changes.push_back(std::move(c));
    } else if (a == "--duration") {
      const std::string v = value("--duration");
      char* end = nullptr;
      o.duration = std::strtod(v.c_str(), &end);
      if (v.empty() || *end != '\0' || !std::isfinite(o.duration) || o.duration < 0.0) {
        throw biped::InvalidParameter("duration", "must be a finite number of seconds >= 0, got '" +
                                                      v + "'");
      }
    } else if (a == "--model") {
      o.model_file = value("--model");
    } else if (a == "--terrain") {
      o.terrain_file = value("--terrain");
    } else if (a == "--csv") {
      o.csv_file = value("--csv");
    } else if (a == "--mcap") {
      o.mcap_file = value("--mcap");
    } else if (a == "--mcap-run-id") {
      o.mcap_run_id = value("--mcap-run-id");
      const bool ok = !o.mcap_run_id.empty() && o.mcap_run_id.size() <= 64 &&
                      o.mcap_run_id.find_first_not_of("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"
                                                      "0123456789_-") == std::string::npos;
      if (!ok) {
        throw UsageError("--mcap-run-id takes 1 to 64 of A-Z a-z 0-9 _ -, got '" + o.mcap_run_id + "'");
      }
    } else if (a == "--summary") {
      o.summary_file = value("--summary");
    } else if (a == "--quiet") {
      o.quiet = true;
    } else if (a == "--events") {
      o.events = true;
    } else if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      std::exit(kExitOk);
    } else if (!a.empty() && a[0] == '-') {
      throw UsageError("unknown option '" + a + "'");
    } else if (o.scenario.empty()) {
      o.scenario = a;
    } else {
      throw UsageError("unexpected argument '" + a + "'");
    }
  }
  if (o.scenario.empty()) throw UsageError("run needs a SCENARIO (see 'biped-sim scenarios')");
  return o;
}

struct RunResult {
  nlohmann::json summary;
  std::string line;
};

void print_events(const biped::Run& run) {
  for (const biped::Event& e : run.events()) {
    std::printf("%.9f %-12s", e.t, biped::to_string(e.type));
    if (e.leg >= 0) std::printf(" leg=%d", e.leg);
    if (e.type == biped::EventType::kFall) std::printf(" reason=%s", biped::to_string(e.reason));
    if (e.type == biped::EventType::kParamChange) std::printf(" %s=%g", e.key, e.value);
    if (e.type == biped::EventType::kTouchdown || e.type == biped::EventType::kStepComplete) {
      std::printf(" vx_i=%.4f vz_i=%.4f theta_o=%.4f eri=%.4f", e.step.vx_i, e.step.vz_i,
                  e.step.theta_o, e.step.eri);
    }
    std::printf("\n");
  }
}

#ifdef BIPED_WITH_MCAP
// An MCAP recording written to a file as it is produced.
class McapFile final : public biped::mcap::Output {
 public:
  McapFile(const std::string& path, const std::string& run_id)
      : path_(path), out_(path, std::ios::binary), writer_(*this, biped::mcap::kLibrary), recording_(writer_, run_id) {
    if (!out_) throw IoError("cannot write '" + path_ + "'");
  }
  void write(std::string_view bytes) override { out_.write(bytes.data(), static_cast<std::streamsize>(bytes.size())); }
  void record(const biped::Run& run) { recording_.record(run); }
  void finish() {
    writer_.finish();
    out_.flush();
    if (!out_) throw IoError("failed writing '" + path_ + "'");
  }

 private:
  std::string path_;
  std::ofstream out_;
  biped::mcap::Writer writer_;
  biped::mcap::RunRecording recording_;
};
#else
// This build has no MCAP writer (it comes with the service: protobuf and zstd).
class McapFile {
 public:
  McapFile(const std::string&, const std::string&) {
    throw UsageError("--mcap: this biped-sim was built without the service (BIPED_BUILD_SERVICE=OFF), "
                     "which writes MCAP");
  }
  void record(const biped::Run&) {}
  void finish() {}
};
#endif

RunResult run_one(const std::shared_ptr<const biped::Model>& model, const biped::Scenario& sc,
                  const biped::RunConfig& config, const std::vector<biped::LiveChange>& changes,
                  std::ostream* csv, McapFile* mcap, bool events) {
  biped::Run run(model, biped::make_run_spec(sc, config), changes);
  // the 1 kHz output grid: a row at every tick, the first and the last included
  if (csv != nullptr) *csv << biped::io::csv_header(run.frame().has_knees) << '\n';
  for (;;) {
    if (csv != nullptr) *csv << biped::io::csv_row(run.frame(), run.landing_leg()) << '\n';
    if (mcap != nullptr) mcap->record(run);
    if (!run.tick()) break;
    if (events) print_events(run);
  }
  if (mcap != nullptr) mcap->finish();
  RunResult r;
  r.summary = biped::io::summary_json(run);
  const biped::RunStats st = run.stats();
  const biped::State& state = run.sim().state();
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "%s: %s%s%s at t=%.3f s, %d steps, mean vx over last %g s %.3f m/s, ERI %.3f +- "
                "%.3f (after %d steps), max GRF-leg angle %.2f deg",
                sc.name.c_str(), state.fallen ? "fell (" : "running",
                state.fallen ? biped::to_string(state.fall_reason) : "", state.fallen ? ")" : "",
                state.t, st.steps, biped::kDefaultSpeedWindow, st.mean_speed, st.eri_mean, st.eri_sd,
                biped::kDefaultSettleSteps, st.max_grf_leg_angle * 180.0 / M_PI);
  r.line = buf;
  return r;
}

void write_file(const std::string& path, const std::string& text) {
  std::ofstream out(path);
  if (!out) throw IoError("cannot write '" + path + "'");
  out << text;
  if (!out) throw IoError("failed writing '" + path + "'");
}

int cmd_run(int argc, char** argv) {
  const RunOptions o = parse_run(argc, argv);
  const biped::Scenario& sc = biped::find_scenario(o.scenario);
  auto model = std::make_shared<const biped::Model>(
      o.model_file.empty() ? biped::Model() : biped::io::load_model_file(o.model_file));
  biped::RunConfig config = sc.config;
  apply_terrain_file(config, o.terrain_file);
  for (const auto& [k, v] : o.sets) biped::set_param(config, *model, k, v);
  if (o.duration > 0.0) config.duration = o.duration;
  if (config.duration == 0.0 && o.csv_file.empty() && o.summary_file.empty()) {
    throw biped::InvalidParameter("duration", "an open-ended run (0) needs --duration > 0 here");
  }
  if (config.duration == 0.0) {
    throw biped::InvalidParameter("duration", "biped-sim needs a duration > 0 s");
  }
  biped::validate(config, *model);
  biped::check_change_times(config, o.changes);

  std::vector<double> values = sc.study_values;
  if (values.empty()) values.push_back(biped::get_param(config, sc.study_key.empty() ? "eta" : sc.study_key));
  if (!sc.study_key.empty() && (!o.csv_file.empty() || !o.mcap_file.empty())) {
    throw UsageError(std::string(o.csv_file.empty() ? "--mcap" : "--csv") + " writes one trajectory; for the '" +
                     sc.name + "' study run 'steady' with --set " + sc.study_key + "=VALUE");
  }
  std::ofstream csv;
  if (!o.csv_file.empty()) {
    csv.open(o.csv_file);
    if (!csv) throw IoError("cannot write '" + o.csv_file + "'");
  }
  std::unique_ptr<McapFile> mcap;
  if (!o.mcap_file.empty()) {
    mcap = std::make_unique<McapFile>(o.mcap_file, o.mcap_run_id);
  }
  nlohmann::json study = nlohmann::json::array();
  RunResult last;
  for (double v : values) {
    biped::RunConfig c = config;
    if (!sc.study_key.empty()) biped::set_param(c, *model, sc.study_key, v);
    last = run_one(model, sc, c, o.changes, o.csv_file.empty() ? nullptr : &csv, mcap.get(), o.events);
    if (!o.quiet) {
      if (!sc.study_key.empty()) std::cout << sc.study_key << "=" << v << "  ";
      std::cout << last.line << '\n';
    }
    if (!sc.study_key.empty()) study.push_back({{"value", v}, {"summary", last.summary}});
  }
  if (!o.csv_file.empty()) {
    csv.flush();
    if (!csv) throw IoError("failed writing '" + o.csv_file + "'");
  }
  if (!o.summary_file.empty()) {
    nlohmann::json out = last.summary;
    if (!sc.study_key.empty()) {
      out = {{"scenario", sc.name}, {"study_key", sc.study_key}, {"runs", study}};
    }
    write_file(o.summary_file, out.dump(2) + "\n");
  }
  return kExitOk;
}

// A sweep's (or shard's) table, header first, with its progress on stderr unless quiet.
std::string sweep_table(const biped::io::SweepSpec& spec, const std::shared_ptr<const biped::Model>& model, int jobs,
                        bool quiet, const char* what, const char* unit) {
  biped::io::SweepProgress progress;
  if (!quiet) {
    progress = [what, unit](std::size_t done, std::size_t total) {
      std::fprintf(stderr, "\r%s: %zu/%zu %s", what, done, total, unit);
    };
  }
  std::string table = biped::io::sweep_table(spec, model, jobs, progress);
  if (!quiet) std::fprintf(stderr, "\n");
  return table;
}

int cmd_sweep(int argc, char** argv) {
  std::string file, out_file, model_file, shard_text = "0/1";
  int jobs = 1;
  bool quiet = false, describe = false;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&](const char* flag) { return flag_value(argc, argv, i, flag); };
    if (a == "--describe") {
      describe = true;
    } else if (a == "--shard") {
      shard_text = value("--shard");
    } else if (a == "--out") {
      out_file = value("--out");
    } else if (a == "--model") {
      model_file = value("--model");
    } else if (a == "--jobs") {
      const std::string v = value("--jobs");
      char* end = nullptr;
      const long n = std::strtol(v.c_str(), &end, 10);
      if (v.empty() || *end != '\0' || n < 1 || n > 256) {
        throw biped::InvalidParameter("jobs", "must be an integer in [1, 256], got '" + v + "'");
      }
      jobs = static_cast<int>(n);
    } else if (a == "--quiet") {
      quiet = true;
    } else if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      return kExitOk;
    } else if (!a.empty() && a[0] == '-') {
      throw UsageError("unknown option '" + a + "'");
    } else if (file.empty()) {
      file = a;
    } else {
      throw UsageError("unexpected argument '" + a + "'");
    }
  }
  if (file.empty()) throw UsageError("sweep needs a FILE");
  const auto [shard, shards] = biped::io::parse_shard(shard_text);
  auto model = std::make_shared<const biped::Model>(
      model_file.empty() ? biped::Model() : biped::io::load_model_file(model_file));
  const biped::io::SweepSpec spec =
      biped::io::load_sweep_file(file, *model, describe ? biped::io::Shard{} : biped::io::Shard{shard, shards});
  if (describe) {
    nlohmann::ordered_json d = {{"biped_sim_version", BIPED_VERSION}};
    d.update(biped::io::sweep_description(spec, *model));
    std::cout << d.dump(2) << '\n';
    return kExitOk;
  }
  const std::string table = sweep_table(spec, model, jobs, quiet, "sweep", "points");
  if (out_file.empty()) {
    std::cout << table;
  } else {
    write_file(out_file, table);
  }
  return kExitOk;
}

// A number flag's value: the whole text a finite number in [lo, hi], or InvalidParameter.
double number_flag(const std::string& key, const std::string& v, double lo, double hi) {
  char* end = nullptr;
  const double x = std::strtod(v.c_str(), &end);
  if (v.empty() || *end != '\0' || !std::isfinite(x) || x < lo || x > hi) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "must be a number in [%g, %g], got '", lo, hi);
    throw biped::InvalidParameter(key, buf + v + "'");
  }
  return x;
}

int integer_flag(const std::string& key, const std::string& v, int lo, int hi) {
  const double x = number_flag(key, v, lo, hi);
  if (x != std::floor(x)) throw biped::InvalidParameter(key, "must be an integer, got '" + v + "'");
  return static_cast<int>(x);
}

// The analysis commands' shared part: a scenario, --set overrides and a model.
struct AnalysisSetup {
  std::string scenario;
  std::vector<std::pair<std::string, std::string>> sets;
  std::string model_file, terrain_file;
  std::shared_ptr<const biped::Model> model;
  biped::RunConfig config;
};

// Takes --set and --model (and the scenario) at argv[i]; false when argv[i] is none of them.
bool analysis_arg(AnalysisSetup& a, int argc, char** argv, int& i) {
  const std::string arg = argv[i];
  if (arg == "--set") {
    const std::string kv = flag_value(argc, argv, i, "--set");
    const auto eq = kv.find('=');
    if (eq == std::string::npos || eq == 0) throw UsageError("--set expects key=value, got '" + kv + "'");
    a.sets.emplace_back(kv.substr(0, eq), kv.substr(eq + 1));
    return true;
  }
  if (arg == "--model") {
    a.model_file = flag_value(argc, argv, i, "--model");
    return true;
  }
  if (arg == "--terrain") {
    a.terrain_file = flag_value(argc, argv, i, "--terrain");
    return true;
  }
  if (!arg.empty() && arg[0] != '-' && a.scenario.empty()) {
    a.scenario = arg;
    return true;
  }
  return false;
}

void resolve_analysis(AnalysisSetup& a, const char* command) {
  if (a.scenario.empty()) throw UsageError(std::string(command) + " needs a SCENARIO (see 'biped-sim scenarios')");
  const biped::Scenario& sc = biped::find_scenario(a.scenario);
  a.model = std::make_shared<const biped::Model>(a.model_file.empty() ? biped::Model()
                                                                      : biped::io::load_model_file(a.model_file));
  a.config = sc.config;
  apply_terrain_file(a.config, a.terrain_file);
  for (const auto& [k, v] : a.sets) biped::set_param(a.config, *a.model, k, v);
  biped::validate(a.config, *a.model);
}

std::string orbit_line(const biped::Orbit& o) {
  char buf[512];
  if (!o.converged) {
    std::snprintf(buf, sizeof buf, "period %d: not converged after %d iterations (residual %.3g): %s", o.period,
                  o.iterations, o.residual, o.why.c_str());
    return buf;
  }
  std::string eri;
  for (double e : o.eri) {
    char b[32];
    std::snprintf(b, sizeof b, "%s%.4f", eri.empty() ? "" : " ", e);
    eri += b;
  }
  std::snprintf(buf, sizeof buf,
                "period %d: %s, speed %.4f m/s, stride %.4f s, ERI %s, max |multiplier| %.4f, residual %.2g "
                "after %d iterations, %.2f s",
                o.period, o.stable ? "stable" : "unstable", o.speed, o.stride_time, eri.c_str(), o.max_abs_multiplier,
                o.residual, o.iterations, o.wall_seconds);
  return buf;
}

int cmd_orbit(int argc, char** argv) {
  AnalysisSetup a;
  biped::OrbitOptions opt;
  std::string json_file;
  bool quiet = false;
  for (int i = 2; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&](const char* flag) { return flag_value(argc, argv, i, flag); };
    if (analysis_arg(a, argc, argv, i)) continue;
    if (arg == "--period") {
      opt.period = integer_flag("period", value("--period"), 1, 16);
    } else if (arg == "--json") {
      json_file = value("--json");
    } else if (arg == "--tolerance") {
      opt.tolerance = number_flag("tolerance", value("--tolerance"), 1e-14, 1.0);
    } else if (arg == "--warmup") {
      opt.warmup_steps = integer_flag("warmup", value("--warmup"), 0, 10000);
    } else if (arg == "--jacobian-step") {
      opt.jacobian_step = number_flag("jacobian-step", value("--jacobian-step"), 1e-10, 1e-2);
    } else if (arg == "--quiet") {
      quiet = true;
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kUsage;
      return kExitOk;
    } else if (!arg.empty() && arg[0] == '-') {
      throw UsageError("unknown option '" + arg + "'");
    } else {
      throw UsageError("unexpected argument '" + arg + "'");
    }
  }
  resolve_analysis(a, "orbit");
  const biped::Orbit o = biped::find_orbit(a.model, a.config, opt);
  if (!quiet) std::cout << a.scenario << ": " << orbit_line(o) << '\n';
  if (!json_file.empty()) {
    nlohmann::ordered_json j = {{"scenario", a.scenario}};
    nlohmann::ordered_json sets = nlohmann::ordered_json::object();
    for (const auto& [k, v] : a.sets) sets[k] = v;
    j["set"] = std::move(sets);
    j.update(biped::io::orbit_json(o));
    write_file(json_file, j.dump(2) + "\n");
  }
  return kExitOk;
}

nlohmann::ordered_json push_trial_json(const biped::PushTrial& t) {
  nlohmann::ordered_json j = {{"impulse", t.impulse}, {"fell", t.fell}};
  if (t.fell) {
    j["fall_reason"] = t.fall_reason;
    j["fall_time"] = t.fall_time;
  }
  j["recovery_steps"] = t.recovery_steps < 0 ? nlohmann::ordered_json() : nlohmann::ordered_json(t.recovery_steps);
  return j;
}

int cmd_push_limit(int argc, char** argv) {
  AnalysisSetup a;
  biped::PushLimitOptions opt;
  std::string json_file, direction = "both";
  bool quiet = false;
  for (int i = 2; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&](const char* flag) { return flag_value(argc, argv, i, flag); };
    if (analysis_arg(a, argc, argv, i)) continue;
    if (arg == "--direction") {
      direction = value("--direction");
      if (direction != "forward" && direction != "backward" && direction != "both") {
        throw biped::InvalidParameter("direction", "must be forward, backward or both, got '" + direction + "'");
      }
    } else if (arg == "--duration") {
      opt.duration = number_flag("duration", value("--duration"), 1e-3, biped::Run::kMaxPushSeconds);
    } else if (arg == "--phase") {
      const std::string phase = value("--phase");
      if (phase == "apex") {
        opt.phase = biped::PushPhase::kApex;
      } else if (phase == "touchdown") {
        opt.phase = biped::PushPhase::kTouchdown;
      } else {
        throw biped::InvalidParameter("phase", "must be apex or touchdown, got '" + phase + "'");
      }
    } else if (arg == "--at-step") {
      opt.at_step = integer_flag("at-step", value("--at-step"), 1, 100000);
    } else if (arg == "--settle") {
      opt.settle_s = number_flag("settle", value("--settle"), 1e-3, 600.0);
    } else if (arg == "--max-impulse") {
      opt.max_impulse = number_flag("max-impulse", value("--max-impulse"), 1e-3, 50000.0);
    } else if (arg == "--json") {
      json_file = value("--json");
    } else if (arg == "--quiet") {
      quiet = true;
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kUsage;
      return kExitOk;
    } else if (!arg.empty() && arg[0] == '-') {
      throw UsageError("unknown option '" + arg + "'");
    } else {
      throw UsageError("unexpected argument '" + arg + "'");
    }
  }
  resolve_analysis(a, "push-limit");
  biped::check_push_limit_options(opt);
  const biped::RunSpec spec = biped::make_run_spec(biped::find_scenario(a.scenario), a.config);
  nlohmann::ordered_json limits = nlohmann::ordered_json::array();
  for (int dir : {1, -1}) {
    if ((dir == 1 && direction == "backward") || (dir == -1 && direction == "forward")) continue;
    const biped::PushLimit l = biped::find_push_limit(a.model, spec, dir, opt);
    const char* name = dir == 1 ? "forward" : "backward";
    if (!quiet) {
      if (l.found) {
        std::printf("%s: %s push of %.3g s at the %s of step %d (t = %.3f s, %.3f m/s): survives %.2f N s "
                    "(back to speed after %s apexes), falls at %.2f N s (%s at %.3f s); %d trials, %.2f s\n",
                    a.scenario.c_str(), name, opt.duration, biped::to_string(opt.phase), opt.at_step, l.push_time,
                    l.speed_before, l.survives,
                    l.at_survives.recovery_steps < 0 ? "no" : std::to_string(l.at_survives.recovery_steps).c_str(),
                    l.falls, l.at_falls.fall_reason.c_str(), l.at_falls.fall_time, l.trials, l.wall_seconds);
      } else {
        std::printf("%s: %s push: no limit found: %s\n", a.scenario.c_str(), name, l.why.c_str());
      }
    }
    nlohmann::ordered_json j = {{"direction", name}, {"found", l.found}};
    if (!l.found) j["why"] = l.why;
    j["push_time"] = l.push_time;
    j["speed_before"] = l.speed_before;
    j["survives"] = l.survives;
    j["falls"] = l.found ? nlohmann::ordered_json(l.falls) : nlohmann::ordered_json();
    j["at_survives"] = push_trial_json(l.at_survives);
    if (l.found) j["at_falls"] = push_trial_json(l.at_falls);
    j["trials"] = l.trials;
    j["wall_seconds"] = l.wall_seconds;
    limits.push_back(std::move(j));
  }
  if (!json_file.empty()) {
    nlohmann::ordered_json j = {{"scenario", a.scenario}};
    nlohmann::ordered_json sets = nlohmann::ordered_json::object();
    for (const auto& [k, v] : a.sets) sets[k] = v;
    j["set"] = std::move(sets);
    j["duration"] = opt.duration;
    j["phase"] = biped::to_string(opt.phase);
    j["at_step"] = opt.at_step;
    j["settle"] = opt.settle_s;
    j["recover_tolerance"] = opt.recover_tolerance;
    j["limits"] = std::move(limits);
    write_file(json_file, j.dump(2) + "\n");
  }
  return kExitOk;
}

int cmd_limit(int argc, char** argv) {
  AnalysisSetup a;
  std::string key, json_file;
  double survives_at = std::nan(""), falls_at = std::nan(""), duration = -1.0;
  int bisections = 12;
  bool quiet = false;
  for (int i = 2; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&](const char* flag) { return flag_value(argc, argv, i, flag); };
    if (analysis_arg(a, argc, argv, i)) continue;
    if (arg == "--param") {
      key = value("--param");
    } else if (arg == "--survives") {
      survives_at = number_flag("survives", value("--survives"), -1e9, 1e9);
    } else if (arg == "--falls") {
      falls_at = number_flag("falls", value("--falls"), -1e9, 1e9);
    } else if (arg == "--duration") {
      duration = number_flag("duration", value("--duration"), 1e-3, 1e5);
    } else if (arg == "--bisections") {
      bisections = integer_flag("bisections", value("--bisections"), 1, 60);
    } else if (arg == "--json") {
      json_file = value("--json");
    } else if (arg == "--quiet") {
      quiet = true;
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kUsage;
      return kExitOk;
    } else if (!arg.empty() && arg[0] == '-') {
      throw UsageError("unknown option '" + arg + "'");
    } else {
      throw UsageError("unexpected argument '" + arg + "'");
    }
  }
  if (key.empty()) throw UsageError("limit needs --param KEY (see 'biped-sim params')");
  if (std::isnan(survives_at) || std::isnan(falls_at)) {
    throw UsageError("limit needs --survives A and --falls B: a value the run survives and one it falls at");
  }
  resolve_analysis(a, "limit");
  if (duration > 0.0) a.config.duration = duration;
  (void)biped::get_param(a.config, key);  // an unknown key is refused before any run
  const biped::RunSpec spec = biped::make_run_spec(biped::find_scenario(a.scenario), a.config);
  const biped::ParameterLimit l = biped::find_parameter_limit(a.model, spec, key, survives_at, falls_at, bisections);
  if (!quiet) {
    if (l.found) {
      std::printf("%s: %s: survives %.6g, falls at %.6g (%s at %.3f s) over %.3g s; %d trials, %.2f s\n",
                  a.scenario.c_str(), key.c_str(), l.survives, l.falls, l.fall_reason.c_str(), l.fall_time,
                  a.config.duration, l.trials, l.wall_seconds);
    } else {
      std::printf("%s: %s: no limit found: %s\n", a.scenario.c_str(), key.c_str(), l.why.c_str());
    }
  }
  if (!json_file.empty()) {
    nlohmann::ordered_json sets = nlohmann::ordered_json::object();
    for (const auto& [k, v] : a.sets) sets[k] = v;
    nlohmann::ordered_json j = {{"scenario", a.scenario}, {"set", std::move(sets)}, {"param", key},
                                {"duration", a.config.duration}, {"found", l.found}};
    if (!l.found) j["why"] = l.why;
    j["survives"] = l.found ? nlohmann::ordered_json(l.survives) : nlohmann::ordered_json();
    j["falls"] = l.found ? nlohmann::ordered_json(l.falls) : nlohmann::ordered_json();
    if (l.found) {
      j["fall_reason"] = l.fall_reason;
      j["fall_time"] = l.fall_time;
    }
    j["trials"] = l.trials;
    j["wall_seconds"] = l.wall_seconds;
    write_file(json_file, j.dump(2) + "\n");
  }
  return kExitOk;  // "no limit in the bracket" is an answer, as for push-limit
}

int cmd_continue(int argc, char** argv) {
  AnalysisSetup a;
  biped::ContinuationOptions opt;
  std::string json_file, key;
  std::optional<double> from, to;
  bool quiet = false;
  for (int i = 2; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&](const char* flag) { return flag_value(argc, argv, i, flag); };
    if (analysis_arg(a, argc, argv, i)) continue;
    if (arg == "--param") {
      key = value("--param");
    } else if (arg == "--from") {
      from = number_flag("from", value("--from"), -1e300, 1e300);
    } else if (arg == "--to") {
      to = number_flag("to", value("--to"), -1e300, 1e300);
    } else if (arg == "--steps") {
      opt.steps = integer_flag("steps", value("--steps"), 1, 1000);
    } else if (arg == "--period") {
      opt.orbit.period = integer_flag("period", value("--period"), 1, 16);
    } else if (arg == "--warmup") {
      opt.orbit.warmup_steps = integer_flag("warmup", value("--warmup"), 0, 10000);
    } else if (arg == "--json") {
      json_file = value("--json");
    } else if (arg == "--quiet") {
      quiet = true;
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kUsage;
      return kExitOk;
    } else if (!arg.empty() && arg[0] == '-') {
      throw UsageError("unknown option '" + arg + "'");
    } else {
      throw UsageError("unexpected argument '" + arg + "'");
    }
  }
  resolve_analysis(a, "continue");
  if (key.empty()) throw UsageError("continue needs --param KEY");
  if (!from || !to) throw UsageError("continue needs --from A and --to B");
  const biped::Branch b = biped::continue_orbit(a.model, a.config, key, *from, *to, opt);
  if (!quiet) {
    for (const biped::BranchPoint& p : b.points) std::cout << key << "=" << p.value << "  " << orbit_line(p.orbit) << '\n';
    for (const biped::Bifurcation& f : b.bifurcations) {
      std::printf("%s at %s = %.6g (in [%.6g, %.6g]), multiplier %.4f%+.4fi -> %.4f%+.4fi\n", biped::to_string(f.kind),
                  key.c_str(), f.value, f.lo, f.hi, f.inside.real(), f.inside.imag(), f.outside.real(),
                  f.outside.imag());
    }
    if (!b.complete) std::cout << "incomplete: " << b.why << '\n';
  }
  if (!json_file.empty()) {
    nlohmann::ordered_json j = {{"scenario", a.scenario}};
    nlohmann::ordered_json sets = nlohmann::ordered_json::object();
    for (const auto& [k, v] : a.sets) sets[k] = v;
    j["set"] = std::move(sets);
    j["from"] = *from;
    j["to"] = *to;
    j["steps"] = opt.steps;
    j.update(biped::io::branch_json(b));
    write_file(json_file, j.dump(2) + "\n");
  }
  return kExitOk;
}

struct GridAxis {
  std::string name;
  int index = -1;  // in the apex state
  double from = 0.0, to = 0.0;
  int count = 1;
  double value(int k) const { return count == 1 ? from : from + (to - from) * k / (count - 1); }
};

GridAxis parse_grid(const std::string& text) {
  GridAxis g;
  const auto eq = text.find('=');
  if (eq == std::string::npos || eq == 0) throw UsageError("--grid expects VAR=FROM:TO:N, got '" + text + "'");
  g.name = text.substr(0, eq);
  g.index = biped::apex_state_index(g.name);
  if (g.index < 0) {
    std::string known;
    for (const auto& v : biped::apex_state_variables()) known += (known.empty() ? "" : ", ") + std::string(v.name);
    throw biped::InvalidParameter("grid", "unknown apex variable '" + g.name + "'; known: " + known);
  }
  const std::string rest = text.substr(eq + 1);
  const auto c1 = rest.find(':');
  const auto c2 = c1 == std::string::npos ? std::string::npos : rest.find(':', c1 + 1);
  if (c2 == std::string::npos) throw UsageError("--grid expects VAR=FROM:TO:N, got '" + text + "'");
  g.from = number_flag("grid", rest.substr(0, c1), -1e6, 1e6);
  g.to = number_flag("grid", rest.substr(c1 + 1, c2 - c1 - 1), -1e6, 1e6);
  g.count = integer_flag("grid", rest.substr(c2 + 1), 1, 10000);
  if (g.count > 1 && g.from == g.to) {
    throw biped::InvalidParameter("grid", g.name + ": an empty range (FROM = TO) with N > 1");
  }
  return g;
}

int cmd_basin(int argc, char** argv) {
  AnalysisSetup a;
  biped::OrbitOptions orbit_opt;
  biped::BasinOptions opt;
  std::vector<GridAxis> grid;
  std::string out_file, shard_text = "0/1";
  int jobs = 1;
  bool quiet = false;
  for (int i = 2; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&](const char* flag) { return flag_value(argc, argv, i, flag); };
    if (analysis_arg(a, argc, argv, i)) continue;
    if (arg == "--grid") {
      grid.push_back(parse_grid(value("--grid")));
    } else if (arg == "--period") {
      orbit_opt.period = integer_flag("period", value("--period"), 1, 16);
    } else if (arg == "--warmup") {
      orbit_opt.warmup_steps = integer_flag("warmup", value("--warmup"), 0, 10000);
    } else if (arg == "--max-steps") {
      opt.max_steps = integer_flag("max-steps", value("--max-steps"), 1, 100000);
    } else if (arg == "--shard") {
      shard_text = value("--shard");
    } else if (arg == "--jobs") {
      jobs = integer_flag("jobs", value("--jobs"), 1, 256);
    } else if (arg == "--out") {
      out_file = value("--out");
    } else if (arg == "--quiet") {
      quiet = true;
    } else if (arg == "--help" || arg == "-h") {
      std::cout << kUsage;
      return kExitOk;
    } else if (!arg.empty() && arg[0] == '-') {
      throw UsageError("unknown option '" + arg + "'");
    } else {
      throw UsageError("unexpected argument '" + arg + "'");
    }
  }
  resolve_analysis(a, "basin");
  if (grid.empty()) throw UsageError("basin needs at least one --grid VAR=FROM:TO:N");
  // a basin is a sweep (docs/sweeps.md): the same table as `biped-sim sweep` of this file
  nlohmann::ordered_json file = {{"scenario", a.scenario}, {"analysis", "basin"}, {"period", orbit_opt.period},
                                 {"warmup", orbit_opt.warmup_steps}, {"max_steps", opt.max_steps}};
  nlohmann::ordered_json sets = nlohmann::ordered_json::object();
  for (const auto& [k, v] : a.sets) sets[k] = v;
  if (!sets.empty()) file["set"] = std::move(sets);
  nlohmann::ordered_json axes = nlohmann::ordered_json::array();
  for (const GridAxis& g : grid) {
    nlohmann::ordered_json values = nlohmann::ordered_json::array();
    for (int k = 0; k < g.count; ++k) values.push_back(g.value(k));
    axes.push_back({{"key", g.name}, {"values", std::move(values)}});
  }
  file["grid"] = std::move(axes);
  const auto [shard, shards] = biped::io::parse_shard(shard_text);
  const biped::io::SweepSpec spec = biped::io::parse_sweep(file.dump(), *a.model, biped::io::kMaxSweepPoints,
                                                           biped::io::Shard{shard, shards});
  const std::string table = sweep_table(spec, a.model, jobs, quiet, "basin", "points");
  if (out_file.empty()) {
    std::cout << table;
  } else {
    write_file(out_file, table);
  }
  return kExitOk;
}

int cmd_scenarios() {
  for (const biped::Scenario& s : biped::scenarios()) {
    std::printf("%-14s %s\n", s.name.c_str(), s.description.c_str());
  }
  return kExitOk;
}

int cmd_params() {
  for (const biped::ParamSpec& s : biped::param_specs()) {
    std::string range;
    if (s.kind == biped::ParamKind::kChoice) {
      for (const auto& c : s.choices) range += (range.empty() ? "" : "|") + c;
    } else {
      char buf[96];
      std::snprintf(buf, sizeof buf, "%s%g, %g]", s.min_exclusive ? "(" : "[", s.min, s.max);
      range = buf;
    }
    std::printf("%-18s %-10s %-22s default %-10s %s%s\n", s.key.c_str(), s.unit.c_str(),
                range.c_str(), s.default_text.c_str(), s.description.c_str(),
                s.live ? "" : " (fixed at start)");
  }
  return kExitOk;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    if (argc < 2) throw UsageError("missing command");
    const std::string cmd = argv[1];
    if (cmd == "--help" || cmd == "-h" || cmd == "help") {
      std::cout << kUsage;
      return kExitOk;
    }
    if (cmd == "version" || cmd == "--version") {
      std::cout << "biped-sim " << BIPED_VERSION << '\n';
      return kExitOk;
    }
    if (cmd == "scenarios") return cmd_scenarios();
    if (cmd == "params") return cmd_params();
    if (cmd == "run") return cmd_run(argc, argv);
    if (cmd == "sweep") return cmd_sweep(argc, argv);
    if (cmd == "orbit") return cmd_orbit(argc, argv);
    if (cmd == "continue") return cmd_continue(argc, argv);
    if (cmd == "basin") return cmd_basin(argc, argv);
    if (cmd == "push-limit") return cmd_push_limit(argc, argv);
    if (cmd == "limit") return cmd_limit(argc, argv);
    throw UsageError("unknown command '" + cmd + "'");
  } catch (const biped::InvalidParameter& e) {
    std::cerr << "biped-sim: invalid " << e.what() << '\n';
    return kExitUsage;
  } catch (const UsageError& e) {
    std::cerr << "biped-sim: " << e.what() << "\n\n" << kUsage;
    return kExitUsage;
  } catch (const std::exception& e) {
    std::cerr << "biped-sim: " << e.what() << '\n';
    return kExitIo;
  }
}
