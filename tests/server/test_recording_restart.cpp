// The biped-server binary with --data-dir, killed with SIGKILL while a run streams and started
// again on the same folder: the killed run is listed as interrupted with every row up to its
// last flush (checked against an independent replay on the core), a completed run is listed
// complete and downloads as before, a damaged file is reported and hides no other run, and new
// run ids follow the recorded ones.

#include <gtest/gtest.h>

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "biped/io/run_record.hpp"
#include "biped/scenario.hpp"
#include "server_fixture.hpp"
#include "temp_files.hpp"

namespace biped::test {
namespace {

namespace fs = std::filesystem;

std::vector<std::string> lines(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) out.push_back(line);
  return out;
}

// biped-server recording into `data_dir`, its log in `log`.
struct ServerProcess {
  pid_t pid = -1;
  std::uint16_t port = 0;
  fs::path port_file;

  ServerProcess(const fs::path& data_dir, const fs::path& log) {
    port_file = data_dir.parent_path() / (data_dir.filename().string() + ".port");
    fs::remove(port_file);
    pid = fork();
    if (pid == 0) {
      const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      if (fd >= 0) {
        dup2(fd, 1);
        dup2(fd, 2);
      }
      execl(BIPED_SERVER_PATH, BIPED_SERVER_PATH, "--port", "0", "--port-file", port_file.c_str(),
            "--web-root", BIPED_TEST_WEB_ROOT, "--data-dir", data_dir.c_str(), "--workers", "2",
            "--log-level", "info", static_cast<char*>(nullptr));
      _exit(127);
    }
    for (int i = 0; i < 400 && port == 0; ++i) {
      std::this_thread::sleep_for(25ms);
      std::ifstream in(port_file);
      int p = 0;
      if (in >> p) port = static_cast<std::uint16_t>(p);
    }
  }
  void kill9() {
    if (pid <= 0) return;
    kill(pid, SIGKILL);
    waitpid(pid, nullptr, 0);
    pid = -1;
  }
  ~ServerProcess() {
    kill9();
    fs::remove(port_file);
  }
};

v1::RunInfo wait_ended(WsClient& c, const std::string& run) {
  const auto deadline = std::chrono::steady_clock::now() + 30s;
  v1::RunInfo info;
  while (std::chrono::steady_clock::now() < deadline) {
    info = c.request(get_run("g", run), Encoding::kJson).run().run();
    if (info.status() == v1::RUN_STATUS_FINISHED || info.status() == v1::RUN_STATUS_FALLEN) return info;
    std::this_thread::sleep_for(20ms);
  }
  ADD_FAILURE() << "run " << run << " did not end";
  return info;
}

v1::ClientMessage list_runs() {
  v1::ClientMessage m;
  m.set_request_id("l");
  m.mutable_list_runs();
  return m;
}

struct LiveChange {
  long tick;
  std::string key;
  double value;
};

// The core's trajectory CSV rows for the steady scenario with live changes, ticks 0..end_tick.
std::vector<std::string> core_rows(const std::vector<LiveChange>& changes, long end_tick) {
  auto model = std::make_shared<const Model>();
  const Scenario& sc = find_scenario("steady");
  RunConfig config = sc.config;
  config.duration = 0.0;
  Simulation sim(model, config, scenario_schedule(sc, config));
  std::vector<std::string> rows = {io::csv_header()};
  for (long k = 0;; ++k) {
    rows.push_back(io::csv_row(sim.frame(), sim.state().memory.lead_leg));
    if (k >= end_tick) break;
    for (const LiveChange& c : changes) {
      if (c.tick == k) sim.set_param(c.key, c.value);
    }
    sim.advance_to(static_cast<double>(k + 1) * 1e-3);
  }
  return rows;
}

TEST(RecordingRestart, KillNineLosesOnlyTheUnflushedTailAndADamagedFileHidesNothing) {
  const fs::path base = fs::temp_directory_path() / ("biped-restart-" + std::to_string(::getpid()));
  fs::remove_all(base);
  fs::create_directories(base);
  const fs::path dir = base / "data";
  std::string complete, damaged, interrupted, complete_csv, complete_summary, damaged_csv;
  std::vector<LiveChange> changes;
  double t_seen = 0.0;
  std::string first_instance;
  {
    ServerProcess a(dir, base / "first.log");
    ASSERT_NE(a.port, 0) << read_file(base / "first.log");
    WsClient c(a.port);
    first_instance = c.request(hello("h"), Encoding::kJson).hello().server_instance_id();
    // a completed run with a live change
    const auto created = c.request(create_run("c1", 1.5, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true), Encoding::kBinary);
    complete = created.run_created().run().run_id();
    ASSERT_TRUE(created.run_created().run().recorded());
    ASSERT_TRUE(c.request(control("s", complete, v1::CONTROL_ACTION_STEP, 200), Encoding::kBinary).has_controlled());
    ASSERT_TRUE(c.request(set_param("p", complete, "stance_force", 1450.0), Encoding::kBinary).has_params_set());
    ASSERT_TRUE(c.request(control("r", complete, v1::CONTROL_ACTION_RESUME), Encoding::kBinary).has_controlled());
    ASSERT_EQ(wait_ended(c, complete).status(), v1::RUN_STATUS_FINISHED);
    complete_csv = http_get(a.port, "/runs/" + complete + "/trajectory.csv").body;
    complete_summary = http_get(a.port, "/runs/" + complete + "/summary.json").body;
    // a completed run whose file will be damaged
    damaged = c.request(create_run("c2", 1.0, v1::PACING_AS_FAST_AS_POSSIBLE), Encoding::kJson)
                  .run_created().run().run_id();
    ASSERT_EQ(wait_ended(c, damaged).status(), v1::RUN_STATUS_FINISHED);
    damaged_csv = http_get(a.port, "/runs/" + damaged + "/trajectory.csv").body;
    // an open-ended run at x5 with live changes, killed after a few simulated seconds
    interrupted = c.request(create_run("c3", 0.0, v1::PACING_MULTIPLE, 5.0), Encoding::kJson)
                      .run_created().run().run_id();
    const std::vector<std::pair<std::string, double>> wanted = {{"stance_force", 1460.0}, {"leg_extension", 0.012}};
    for (const auto& [key, value] : wanted) {
      std::this_thread::sleep_for(250ms);
      const auto set = c.request(set_param("p", interrupted, key, value), Encoding::kJson);
      ASSERT_TRUE(set.has_params_set()) << set.DebugString();
      changes.push_back({std::lround(set.params_set().effective_sim_time() * 1000.0), key, value});
    }
    const auto deadline = std::chrono::steady_clock::now() + 20s;
    while (t_seen < 3.0 && std::chrono::steady_clock::now() < deadline) {
      std::this_thread::sleep_for(50ms);
      t_seen = c.request(get_run("g", interrupted), Encoding::kJson).run().run().sim_time();
    }
    ASSERT_GE(t_seen, 3.0);
    a.kill9();
  }
  // damage the middle of one file; add a garbage file and an empty one
  {
    const fs::path file = dir / (damaged + ".bipedrun");
    std::string bytes = read_file(file);
    ASSERT_GT(bytes.size(), 1000u);
    bytes[bytes.size() / 2] = static_cast<char>(bytes[bytes.size() / 2] ^ 0xFF);
    std::ofstream(file, std::ios::binary | std::ios::trunc) << bytes;
    std::ofstream(dir / "r40.bipedrun", std::ios::binary) << "this is not a recording";
    std::ofstream(dir / "r41.bipedrun", std::ios::binary);
  }

  ServerProcess b(dir, base / "second.log");
  ASSERT_NE(b.port, 0) << read_file(base / "second.log");
  WsClient c(b.port);
  const auto listed = c.request(list_runs(), Encoding::kJson).runs();
  std::map<std::string, v1::RunInfo> runs;
  for (const auto& r : listed.runs()) runs[r.run_id()] = r;
  ASSERT_TRUE(runs.count(complete) && runs.count(damaged) && runs.count(interrupted)) << listed.DebugString();

  // the restarted server is another instance; the recorded runs name the one that made them
  const std::string second_instance = c.request(hello("h"), Encoding::kJson).hello().server_instance_id();
  EXPECT_EQ(first_instance.size(), 32u);
  EXPECT_NE(second_instance, first_instance);
  for (const std::string& id : {complete, damaged, interrupted}) {
    EXPECT_EQ(runs[id].server_instance_id(), first_instance) << id;
    EXPECT_EQ(runs[id].controller(), "paper") << id;
  }
  {
    // the short form of the recorded params, the live change included
    double r = 0.0;
    for (const auto& v : runs[complete].changed_params()) {
      if (v.key() == "stance_force") r = v.number();
    }
    EXPECT_EQ(r, 1450.0);
    EXPECT_EQ(runs[complete].params_size(), 0) << "listRuns carries the short form only";
  }

  // the completed run: as it was, downloads byte for byte the same
  const v1::RunInfo& done = runs[complete];
  EXPECT_EQ(done.status(), v1::RUN_STATUS_FINISHED);
  EXPECT_TRUE(done.recorded());
  EXPECT_EQ(done.damage(), "");
  EXPECT_EQ(done.scenario(), "steady");
  EXPECT_DOUBLE_EQ(done.duration_s(), 1.5);
  EXPECT_DOUBLE_EQ(done.sim_time(), 1.5);
  EXPECT_EQ(http_get(b.port, "/runs/" + complete + "/trajectory.csv").body, complete_csv);
  EXPECT_EQ(http_get(b.port, "/runs/" + complete + "/summary.json").body, complete_summary);

  // the killed run: interrupted, every row up to its last flush, identical to the core's replay
  const v1::RunInfo& cut = runs[interrupted];
  EXPECT_EQ(cut.status(), v1::RUN_STATUS_INTERRUPTED);
  EXPECT_EQ(cut.outcome(), "server_crashed");
  EXPECT_EQ(cut.damage(), "");
  EXPECT_EQ(cut.pacing(), v1::PACING_MULTIPLE);
  EXPECT_GE(cut.sim_time(), t_seen - 0.1 - 1e-9) << "more than 100 ms of rows lost";
  const HttpResult csv = http_get(b.port, "/runs/" + interrupted + "/trajectory.csv");
  ASSERT_EQ(csv.status, 200);
  const std::vector<std::string> got = lines(csv.body);
  const long end_tick = std::lround(cut.sim_time() * 1000.0);
  ASSERT_EQ(got.size(), static_cast<size_t>(end_tick + 2));
  const std::vector<std::string> want = core_rows(changes, end_tick);
  ASSERT_EQ(got.size(), want.size());
  for (size_t i = 0; i < want.size(); ++i) ASSERT_EQ(got[i], want[i]) << "line " << i;
  const HttpResult summary = http_get(b.port, "/runs/" + interrupted + "/summary.json");
  ASSERT_EQ(summary.status, 200) << summary.body;
  const auto json = nlohmann::json::parse(summary.body);
  EXPECT_DOUBLE_EQ(json.at("sim_time").get<double>(), cut.sim_time());
  EXPECT_EQ(json.at("config").at("leg_extension").get<double>(), 0.012);

  // the damaged run: reported with its file and offset, listed with the rows before the damage
  const v1::RunInfo& hurt = runs[damaged];
  EXPECT_TRUE(hurt.recorded());
  EXPECT_NE(hurt.damage().find(damaged + ".bipedrun"), std::string::npos) << hurt.damage();
  EXPECT_NE(hurt.damage().find("at byte"), std::string::npos) << hurt.damage();
  EXPECT_EQ(hurt.status(), v1::RUN_STATUS_INTERRUPTED);
  EXPECT_EQ(hurt.outcome(), "recording_damaged");
  const HttpResult part = http_get(b.port, "/runs/" + damaged + "/trajectory.csv");
  ASSERT_EQ(part.status, 200);
  const std::vector<std::string> part_lines = lines(part.body);
  const std::vector<std::string> full_lines = lines(damaged_csv);
  ASSERT_GT(part_lines.size(), 1u);
  ASSERT_LT(part_lines.size(), full_lines.size());
  for (size_t i = 0; i < part_lines.size(); ++i) ASSERT_EQ(part_lines[i], full_lines[i]) << "line " << i;

  // the log names the damaged file and offset, and the files it skipped
  const std::string log = read_file(base / "second.log");
  EXPECT_NE(log.find(damaged + ".bipedrun: damaged"), std::string::npos) << log;
  EXPECT_NE(log.find("r40.bipedrun: skipped"), std::string::npos) << log;
  EXPECT_NE(log.find("r41.bipedrun: skipped"), std::string::npos) << log;
  EXPECT_NE(log.find("at byte"), std::string::npos) << log;

  // new ids follow every recorded file, readable or not
  const std::string fresh = c.request(create_run("c4", 0.1, v1::PACING_AS_FAST_AS_POSSIBLE), Encoding::kJson)
                                .run_created().run().run_id();
  EXPECT_EQ(runs.count(fresh), 0u);
  EXPECT_GT(std::stoi(fresh.substr(1)), 41) << fresh;
  b.kill9();
  fs::remove_all(base);
}

}  // namespace
}  // namespace biped::test
