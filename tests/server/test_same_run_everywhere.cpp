// One request with three live changes at given simulated times, made four ways: `biped-sim run
// --change`, a paused server run stepped to each change's tick and changed there, a one-point
// sweep with the same "changes", and a recorded server run downloaded from its file once it has
// left memory. The CSV is the same bytes and the summary the same JSON every way, with rk4 and
// with dopri5, for every scenario that is a single run (the robustness study is five).

#include <gtest/gtest.h>

#include <sys/wait.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <ostream>
#include <sstream>
#include <thread>

#include <nlohmann/json.hpp>

#include "biped/run.hpp"
#include "server_fixture.hpp"
#include "temp_files.hpp"

namespace biped::test {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr double kDuration = 6.0;  // s
constexpr long kDurationTicks = 6000;

struct TimedChange {
  long tick;  // the change follows this tick (simulated time tick * 1 ms)
  const char* key;
  double value;
};

// Three live keys, each well inside its range. In `accelerate` the last lands on the tick of the
// scenario's own schedule at 4 s (leg extension, target speed, stance force), with another key:
// both apply between the same two ticks, the live change first, every way.
constexpr TimedChange kChanges[] = {
    {1000, "stance_force", 1500.0},
    {2500, "leg_extension", 0.015},
    {4000, "touchdown_angle", 0.32},
};

struct Case {
  const char* scenario;
  const char* integrator;
  // a finite Coulomb friction, set when the run is made (0: the scenario's, no slip)
  double friction = 0.0;
};

// (a test's name in ctest carries its parameter as printed here)
void PrintTo(const Case& k, std::ostream* out) {
  *out << k.scenario << " " << k.integrator;
  if (k.friction > 0.0) *out << " mu " << k.friction;
}

std::string case_name(const testing::TestParamInfo<Case>& info) {
  std::string name = std::string(info.param.scenario) + "_" + info.param.integrator;
  if (info.param.friction > 0.0) name += "_friction";
  for (char& c : name) {
    if (c == '-') c = '_';
  }
  return name;
}

// biped-sim with `args`; its exit code (output to `log`, shown on failure).
int biped_sim(const std::string& args, const fs::path& log) {
  const std::string cmd = std::string(BIPED_SIM_PATH) + " " + args + " >" + log.string() + " 2>&1";
  const int status = std::system(cmd.c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

std::string change_args() {
  std::string args;
  for (const TimedChange& c : kChanges) {
    char buf[96];
    // the time as a client sees it (tick * 1 ms), the value in full
    std::snprintf(buf, sizeof buf, " --change %.3f:%s=%.17g", static_cast<double>(c.tick) * kTickSeconds, c.key,
                  c.value);
    args += buf;
  }
  return args;
}

struct Downloads {
  std::string csv;
  std::string summary;
};

void download(std::uint16_t port, const std::string& run, Downloads& out) {
  const HttpResult csv = http_get(port, "/runs/" + run + "/trajectory.csv");
  ASSERT_EQ(csv.status, 200) << csv.body;
  const HttpResult summary = http_get(port, "/runs/" + run + "/summary.json");
  ASSERT_EQ(summary.status, 200) << summary.body;
  out = {csv.body, summary.body};
}

// The run made on a server: created paused, stepped exactly to each change's tick (from where
// the last reply says it is), changed there, and stepped to its end. rk4 is asked for as a
// parameter, dopri5 with the request's integrator field; the two encodings alternate with it.
void run_on_server(WsClient& c, const Case& k, std::string& run, bool& recorded) {
  const bool rk4 = std::string(k.integrator) == "rk4";
  const Encoding enc = rk4 ? Encoding::kJson : Encoding::kBinary;
  v1::ClientMessage create = create_run("c", kDuration, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true);
  create.mutable_create_run()->set_scenario(k.scenario);
  if (rk4) {
    auto* p = create.mutable_create_run()->add_params();
    p->set_key("integrator");
    p->set_text(k.integrator);
  } else {
    create.mutable_create_run()->set_integrator(k.integrator);
  }
  if (k.friction > 0.0) {
    auto* p = create.mutable_create_run()->add_params();
    p->set_key("friction_coefficient");
    p->set_number(k.friction);
  }
  const auto created = c.request(create, enc);
  ASSERT_TRUE(created.has_run_created()) << created.DebugString();
  run = created.run_created().run().run_id();
  recorded = created.run_created().run().recorded();
  long tick = 0;
  const auto step_to = [&](long target, v1::RunStatus want) {
    const auto stepped = c.request(control("s", run, v1::CONTROL_ACTION_STEP, static_cast<std::uint32_t>(target - tick)),
                                   enc, 60s);
    ASSERT_TRUE(stepped.has_controlled()) << stepped.DebugString();
    const v1::RunInfo& at = stepped.controlled().run();
    ASSERT_EQ(at.status(), want) << at.DebugString();
    tick = std::lround(at.sim_time() / kTickSeconds);
    ASSERT_EQ(tick, target) << "sim_time " << at.sim_time();
  };
  for (const TimedChange& ch : kChanges) {
    ASSERT_NO_FATAL_FAILURE(step_to(ch.tick, v1::RUN_STATUS_PAUSED));
    const auto set = c.request(set_param("p", run, ch.key, ch.value), enc);
    ASSERT_TRUE(set.has_params_set()) << set.DebugString();
    EXPECT_NEAR(set.params_set().effective_sim_time(), static_cast<double>(ch.tick) * kTickSeconds, 1e-9);
  }
  ASSERT_NO_FATAL_FAILURE(step_to(kDurationTicks, v1::RUN_STATUS_FINISHED));
}

// A sweep table's columns by name, for its only row.
std::map<std::string, std::string> only_row(const std::string& table) {
  std::istringstream in(table);
  std::string header, row, extra;
  std::getline(in, header);
  std::getline(in, row);
  EXPECT_FALSE(std::getline(in, extra)) << "more than one row:\n" << table;
  const auto cells = [](const std::string& line) {
    std::vector<std::string> out;
    std::string cell;
    std::istringstream s(line);
    while (std::getline(s, cell, ',')) out.push_back(cell);
    if (!line.empty() && line.back() == ',') out.emplace_back();
    return out;
  };
  const auto names = cells(header), values = cells(row);
  EXPECT_EQ(names.size(), values.size()) << table;
  std::map<std::string, std::string> out;
  for (size_t i = 0; i < names.size() && i < values.size(); ++i) out[names[i]] = values[i];
  return out;
}

// A summary number as the sweep table prints it: %.9g, empty for a value that does not exist.
std::string as_table(const json& v) {
  if (v.is_null()) return "";
  if (v.is_number_integer()) return std::to_string(v.get<long>());
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.9g", v.get<double>());
  return buf;
}

class SameRun : public testing::TestWithParam<Case> {};

TEST_P(SameRun, EverywhereGivesTheSameCsvAndSummary) {
  const Case k = GetParam();
  TempDir dir("same-run");

  // biped-sim run --change
  const fs::path csv_file = dir.path / "run.csv", summary_file = dir.path / "run.json";
  const std::string friction_args =
      k.friction > 0.0 ? " --set friction_coefficient=" + std::to_string(k.friction) : std::string();
  const std::string base_args = std::string("run ") + k.scenario + " --set integrator=" + k.integrator +
                                friction_args + " --duration 6 --quiet";
  ASSERT_EQ(biped_sim(base_args + change_args() + " --csv " + csv_file.string() + " --summary " +
                          summary_file.string(),
                      dir.path / "run.log"),
            0)
      << read_file(dir.path / "run.log");
  const std::string csv = read_file(csv_file);
  const json summary = json::parse(read_file(summary_file));
  EXPECT_EQ(std::count(csv.begin(), csv.end(), '\n'), kDurationTicks + 2);  // header and ticks 0..6000
  EXPECT_EQ(summary.at("outcome"), "running") << "the changes were meant to keep the biped running";
  EXPECT_EQ(summary.at("config").at("integrator"), k.integrator);
  // the changes took effect, logged at their ticks (not a run that ignored them)
  ASSERT_EQ(summary.at("changes").size(), std::size(kChanges)) << summary.at("changes").dump();
  for (size_t i = 0; i < std::size(kChanges); ++i) {
    EXPECT_EQ(summary.at("changes")[i].at("tick"), kChanges[i].tick);
    EXPECT_EQ(summary.at("changes")[i].at("key"), kChanges[i].key);
    EXPECT_EQ(summary.at("changes")[i].at("value").get<double>(), kChanges[i].value);
  }
  const fs::path unchanged_csv = dir.path / "unchanged.csv";
  ASSERT_EQ(biped_sim(base_args + " --csv " + unchanged_csv.string(), dir.path / "unchanged.log"), 0)
      << read_file(dir.path / "unchanged.log");
  EXPECT_NE(read_file(unchanged_csv), csv) << "the changes made no difference";
  if (k.friction > 0.0) {
    int slips = 0;
    for (const json& step : summary.at("steps")) slips += step.at("slips").get<int>();
    EXPECT_GT(slips, 0) << "the run was meant to slide";
  }

  // the server: stepped to each change, changed, stepped to the end, downloaded
  {
    RunningServer server;
    WsClient c(server.port());
    std::string run;
    bool recorded = true;
    ASSERT_NO_FATAL_FAILURE(run_on_server(c, k, run, recorded));
    EXPECT_FALSE(recorded);
    Downloads got;
    ASSERT_NO_FATAL_FAILURE(download(server.port(), run, got));
    EXPECT_TRUE(got.csv == csv) << "the server's trajectory differs from biped-sim's";
    // nothing in a summary is wall-clock or per server: every field compares
    EXPECT_EQ(json::parse(got.summary), summary);
  }

  // a one-point sweep with the same changes: its row is the summary's outcome and statistics
  {
    json changes = json::array();
    for (const TimedChange& ch : kChanges) {
      changes.push_back({{"t", static_cast<double>(ch.tick) * kTickSeconds}, {"key", ch.key}, {"value", ch.value}});
    }
    const json sweep = {{"scenario", k.scenario},
                        {"set", k.friction > 0.0 ? json{{"integrator", k.integrator},
                                                        {"friction_coefficient", std::to_string(k.friction)}}
                                                  : json{{"integrator", k.integrator}}},
                        {"duration", kDuration},
                        {"points", json::array({json::object()})},
                        {"changes", changes}};
    const fs::path sweep_file = dir.path / "sweep.json", table_file = dir.path / "table.csv";
    {
      std::ofstream out(sweep_file);
      out << sweep.dump(2) << '\n';
    }
    ASSERT_EQ(biped_sim("sweep " + sweep_file.string() + " --out " + table_file.string() + " --quiet",
                        dir.path / "sweep.log"),
              0)
        << read_file(dir.path / "sweep.log");
    auto row = only_row(read_file(table_file));
    const json& stats = summary.at("stats");
    EXPECT_EQ(row["index"], "0");
    EXPECT_EQ(row["outcome"], summary.at("outcome").get<std::string>());
    EXPECT_EQ(row["fall_reason"], summary.at("fall_reason").is_null() ? "" : summary.at("fall_reason").get<std::string>());
    EXPECT_EQ(row["fall_time"], as_table(summary.at("fall_time")));
    EXPECT_EQ(row["sim_time"], as_table(summary.at("sim_time")));
    // the table's statistics are the summary's, with the same settle steps and speed window
    EXPECT_EQ(stats.at("settle_steps"), kDefaultSettleSteps);
    EXPECT_EQ(stats.at("speed_window"), kDefaultSpeedWindow);
    for (const char* column : {"mean_vx", "steps", "eri_mean", "eri_sd", "step_period", "t_contact", "t_flight",
                               "theta_o", "vz_i", "max_grf_leg_angle", "max_friction_ratio"}) {
      ASSERT_TRUE(row.count(column)) << column;
      EXPECT_EQ(row[column], as_table(stats.at(column))) << column;
    }
  }

  // a recorded run, past its retention: the trajectory from its recorded rows, the summary from
  // a replay of its recorded request and changes checked row by row against them
  {
    TempDir data("same-run-data");
    server::Config config = recording_config(data.path);
    config.limits.run_retention_s = 0.2;
    RunningServer server(config);
    WsClient c(server.port());
    std::string run;
    bool recorded = false;
    ASSERT_NO_FATAL_FAILURE(run_on_server(c, k, run, recorded));
    EXPECT_TRUE(recorded);
    const auto deadline = std::chrono::steady_clock::now() + 10s;
    while (std::chrono::steady_clock::now() < deadline && metric(server.port(), "biped_runs") != 0.0) {
      std::this_thread::sleep_for(50ms);
    }
    ASSERT_EQ(metric(server.port(), "biped_runs"), 0.0) << "the finished run stayed in memory";
    Downloads got;
    ASSERT_NO_FATAL_FAILURE(download(server.port(), run, got));
    EXPECT_TRUE(got.csv == csv) << "the recorded trajectory differs from biped-sim's";
    EXPECT_EQ(json::parse(got.summary), summary);
  }
}

INSTANTIATE_TEST_SUITE_P(SingleRunScenarios, SameRun,
                         testing::Values(Case{"steady", "rk4"}, Case{"steady", "dopri5"},
                                         Case{"no-extension", "rk4"}, Case{"no-extension", "dopri5"},
                                         Case{"accelerate", "rk4"}, Case{"accelerate", "dopri5"},
                                         // slides (the literal rules on rough ground, little friction)
                                         // and a grade
                                         Case{"rough", "rk4", 0.35}, Case{"uphill", "dopri5", 0.6}),
                         case_name);

}  // namespace
}  // namespace biped::test
