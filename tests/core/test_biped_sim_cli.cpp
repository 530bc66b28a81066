// biped-sim as a user runs it: exit codes, messages naming the key, and the files it writes.

#include <gtest/gtest.h>

#include <sys/wait.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace {

struct Result {
  int code = -1;
  std::string output;  // stdout and stderr together
};

Result run(const std::string& args) {
  const std::string cmd = std::string(BIPED_SIM_PATH) + " " + args + " 2>&1";
  Result r;
  std::FILE* p = popen(cmd.c_str(), "r");
  if (p == nullptr) return r;
  std::array<char, 4096> buf{};
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) r.output.append(buf.data(), n);
  const int status = pclose(p);
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

std::string slurp(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

void expect_refused(const std::string& args, const std::string& must_mention) {
  const Result r = run(args);
  EXPECT_EQ(r.code, 2) << args << "\n" << r.output;
  EXPECT_NE(r.output.find(must_mention), std::string::npos) << args << "\n" << r.output;
}

TEST(BipedSimCli, ListsScenariosAndParams) {
  const Result s = run("scenarios");
  EXPECT_EQ(s.code, 0);
  for (const char* name : {"steady", "no-extension", "accelerate", "robustness"}) {
    EXPECT_NE(s.output.find(name), std::string::npos) << name;
  }
  const Result p = run("params");
  EXPECT_EQ(p.code, 0);
  EXPECT_NE(p.output.find("stance_force"), std::string::npos);
  EXPECT_NE(p.output.find("target_speed"), std::string::npos);
}

TEST(BipedSimCli, RunWritesCsvAndSummary) {
  const std::string csv = testing::TempDir() + "/steady.csv";
  const std::string summary = testing::TempDir() + "/steady.json";
  const Result r = run("run steady --duration 2 --csv " + csv + " --summary " + summary);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("steady"), std::string::npos);
  std::istringstream rows(slurp(csv));
  std::string header, line;
  std::getline(rows, header);
  EXPECT_EQ(header.rfind("t,x,z,vx,vz,pitch,phase,stance_leg,leg_angle,leg_length,grf_x,grf_z,eri", 0),
            0u)
      << header;
  int count = 0;
  bool saw_stance = false;
  while (std::getline(rows, line)) {
    ++count;
    if (line.find(",stance,") != std::string::npos) saw_stance = true;
  }
  EXPECT_EQ(count, 2001);  // 1 kHz from 0 to 2 s inclusive
  EXPECT_TRUE(saw_stance);
  const auto j = nlohmann::json::parse(slurp(summary));
  EXPECT_EQ(j["outcome"], "running");
  EXPECT_TRUE(j["fall_reason"].is_null());
  EXPECT_TRUE(j.contains("mean_vx_last_10s"));
  ASSERT_FALSE(j["steps"].empty());
  for (const char* key : {"t_touchdown", "vx_i", "vz_i", "theta_o", "l_o", "R", "eri", "t_contact",
                          "t_flight", "max_grf_leg_angle"}) {
    EXPECT_TRUE(j["steps"][0].contains(key)) << key;
  }
}

// A model with knees writes the knees' four columns after the others, each knee a thigh's length
// from the hip and a shank's from its foot; a telescoping run's header is the 20 columns as ever.
TEST(BipedSimCli, AnArticulatedRunsCsvHasItsKnees) {
  const std::string plain = testing::TempDir() + "/plain.csv";
  ASSERT_EQ(run("run steady --duration 0.2 --csv " + plain).code, 0);
  std::string header;
  std::istringstream plain_rows(slurp(plain));
  std::getline(plain_rows, header);
  EXPECT_EQ(header, "t,x,z,vx,vz,pitch,phase,stance_leg,leg_angle,leg_length,grf_x,grf_z,eri,"
                    "hip_x,hip_z,angle_0,angle_1,length_0,length_1,slide");
  const std::string csv = testing::TempDir() + "/articulated.csv";
  const Result r = run("run steady --duration 1.5 --set model=articulated --set length_kp=20000 "
                       "--set length_kd=600 --set touchdown_length=0.78 --csv " + csv);
  ASSERT_EQ(r.code, 0) << r.output;
  std::istringstream rows(slurp(csv));
  std::getline(rows, header);
  EXPECT_EQ(header, "t,x,z,vx,vz,pitch,phase,stance_leg,leg_angle,leg_length,grf_x,grf_z,eri,"
                    "hip_x,hip_z,angle_0,angle_1,length_0,length_1,slide,knee_x_0,knee_z_0,knee_x_1,knee_z_1");
  // Table I's leg split by Winter's ratios (docs/model.md)
  const double thigh = 0.4054, shank = 0.4070;
  std::string line;
  int count = 0, stance = 0;
  while (std::getline(rows, line)) {
    std::vector<std::string> v;
    std::istringstream cells(line);
    for (std::string c; std::getline(cells, c, ',');) v.push_back(c);
    ASSERT_EQ(v.size(), 24u) << line;
    const double hx = std::stod(v[13]), hz = std::stod(v[14]);
    for (int leg = 0; leg < 2; ++leg) {
      const double angle = std::stod(v[15 + static_cast<size_t>(leg)]);
      const double length = std::stod(v[17 + static_cast<size_t>(leg)]);
      const double kx = std::stod(v[20 + 2 * static_cast<size_t>(leg)]), kz = std::stod(v[21 + 2 * static_cast<size_t>(leg)]);
      const double fx = hx + length * std::sin(angle), fz = hz - length * std::cos(angle);
      ASSERT_NEAR(std::hypot(kx - hx, kz - hz), thigh, 1e-4) << line;
      ASSERT_NEAR(std::hypot(fx - kx, fz - kz), shank, 1e-4) << line;
    }
    stance += v[6] == "stance";
    ++count;
  }
  EXPECT_EQ(count, 1501);
  EXPECT_GT(stance, 100);
}

TEST(BipedSimCli, APushIsTwoChangesAndItsWorkIsInTheEnergy) {
  const std::string summary = testing::TempDir() + "/pushed.json";
  const Result r = run("run steady --set controller=regulated --duration 8 --push 4:300,0,0.1 --summary " + summary);
  ASSERT_EQ(r.code, 0) << r.output;
  const auto j = nlohmann::json::parse(slurp(summary));
  EXPECT_EQ(j["outcome"], "running");
  ASSERT_EQ(j["changes"].size(), 4u) << j["changes"].dump();
  EXPECT_EQ(j["changes"][0]["tick"], 4000);
  EXPECT_EQ(j["changes"][2]["tick"], 4100);
  // 300 N for 0.1 s on a torso moving at about 3 m/s: about 90-100 J
  const double w = j["energy"]["external_work"].get<double>();
  EXPECT_GT(w, 60.0);
  EXPECT_LT(w, 130.0);
  expect_refused("run steady --push 4:300,0", "push");
  expect_refused("run steady --push 4:300,0,0", "push");
  expect_refused("run steady --push 4:9000,0,0.1", "push_force_x");
}

TEST(BipedSimCli, PushLimitWritesTheBracketForEachDirection) {
  const std::string path = testing::TempDir() + "/push-limit.json";
  const Result r = run("push-limit steady --set controller=regulated --settle 4 --json " + path);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("forward push"), std::string::npos) << r.output;
  const auto j = nlohmann::json::parse(slurp(path));
  ASSERT_EQ(j["limits"].size(), 2u);
  for (const auto& l : j["limits"]) {
    ASSERT_TRUE(l["found"].get<bool>()) << l.dump();
    EXPECT_LT(l["survives"].get<double>(), l["falls"].get<double>());
    EXPECT_FALSE(l["at_survives"]["fell"].get<bool>());
    EXPECT_TRUE(l["at_falls"]["fell"].get<bool>());
  }
  EXPECT_EQ(j["limits"][1]["direction"], "backward");
  expect_refused("push-limit steady --direction up", "direction");
  expect_refused("push-limit steady --phase mid", "phase");
  expect_refused("push-limit steady --duration 0", "duration");
  expect_refused("push-limit", "SCENARIO");
}

TEST(BipedSimCli, SameRunTwiceIsByteIdentical) {
  const std::string a = testing::TempDir() + "/a.csv";
  const std::string b = testing::TempDir() + "/b.csv";
  ASSERT_EQ(run("run steady --duration 3 --set controller=regulated --csv " + a).code, 0);
  ASSERT_EQ(run("run steady --duration 3 --set controller=regulated --csv " + b).code, 0);
  const std::string ta = slurp(a);
  EXPECT_GT(ta.size(), 100000u);
  EXPECT_EQ(ta, slurp(b));
}

TEST(BipedSimCli, BadInputExitsTwoNamingTheProblem) {
  expect_refused("run steady --set bogus=1", "bogus");
  expect_refused("run steady --set stance_force=abc", "stance_force");
  expect_refused("run steady --set stance_force=nan", "finite");
  expect_refused("run steady --set stance_force=inf", "finite");
  expect_refused("run steady --set stance_force=700", "m g");
  expect_refused("run steady --set leg_extension=5", "leg_extension");
  expect_refused("run steady --set controller=fast", "paper, regulated");
  expect_refused("run steady --set integrator=euler", "rk4, dopri5");
  expect_refused("run steady --set dt=0", "dt");
  expect_refused("run steady --set noequals", "key=value");
  expect_refused("run steady --duration -1", "duration");
  expect_refused("run steady --duration abc", "duration");
  expect_refused("run nosuch", "steady");
  expect_refused("run", "SCENARIO");
  expect_refused("frobnicate", "unknown command");
  expect_refused("run steady --bogus-flag", "--bogus-flag");
  expect_refused("run steady --model /nonexistent.json", "model_file");
}

TEST(BipedSimCli, SweepWritesItsTableAndShardsAddUp) {
  const std::string sweep = testing::TempDir() + "/sweep.json";
  {
    std::ofstream f(sweep);
    f << R"({"scenario": "steady", "duration": 2, "grid": {"stance_force": [1200, 1400, 1600]}})";
  }
  const std::string whole = testing::TempDir() + "/whole.csv";
  ASSERT_EQ(run("sweep " + sweep + " --out " + whole + " --jobs 2 --quiet").code, 0);
  const std::string table = slurp(whole);
  EXPECT_EQ(table.rfind("index,stance_force,outcome,", 0), 0u) << table;
  std::string merged;
  for (int i = 0; i < 3; ++i) {
    const std::string part = testing::TempDir() + "/part" + std::to_string(i) + ".csv";
    ASSERT_EQ(run("sweep " + sweep + " --shard " + std::to_string(i) + "/3 --out " + part +
                  " --quiet").code,
              0);
    std::istringstream rows(slurp(part));
    std::string header, row;
    std::getline(rows, header);
    if (i == 0) merged = header + "\n";
    while (std::getline(rows, row)) merged += row + "\n";
  }
  EXPECT_EQ(merged, table);  // one point per shard, in index order
  expect_refused("sweep /nonexistent.json", "sweep_file");
  expect_refused("sweep " + sweep + " --shard 3/3", "shard");
  expect_refused("sweep " + sweep + " --jobs 0", "jobs");
}

TEST(BipedSimCli, VersionAndSweepDescription) {
  const Result v = run("version");
  ASSERT_EQ(v.code, 0) << v.output;
  EXPECT_EQ(v.output.rfind("biped-sim ", 0), 0u) << v.output;
  const std::string sweep = testing::TempDir() + "/describe.json";
  {
    std::ofstream f(sweep);
    f << R"({"scenario": "steady", "duration": 2, "grid": {"stance_force": [1200, 1400, 1600]}})";
  }
  const Result r = run("sweep " + sweep + " --describe");
  ASSERT_EQ(r.code, 0) << r.output;
  const nlohmann::json d = nlohmann::json::parse(r.output);
  EXPECT_EQ("biped-sim " + d["biped_sim_version"].get<std::string>() + "\n", v.output);
  EXPECT_EQ(d["points"], 3);
  EXPECT_EQ(d["header"].get<std::string>().rfind("index,stance_force,outcome,", 0), 0u);
  EXPECT_EQ(d["parameters"]["stance_force"].get<double>(), 1400.0);
}

TEST(BipedSimCli, UnwritableOutputIsAnIoError) {
  const Result r = run("run steady --duration 0.1 --csv /nonexistent-dir/x.csv");
  EXPECT_EQ(r.code, 1) << r.output;
  EXPECT_NE(r.output.find("/nonexistent-dir/x.csv"), std::string::npos);
}


TEST(BipedSimCli, OrbitWritesTheFixedPointAndItsMultipliers) {
  const std::string path = testing::TempDir() + "orbit.json";
  const Result r = run("orbit steady --set controller=regulated --json " + path);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("stable"), std::string::npos) << r.output;
  const nlohmann::json j = nlohmann::json::parse(slurp(path));
  EXPECT_TRUE(j.at("converged").get<bool>());
  EXPECT_EQ(j.at("period"), 1);
  EXPECT_LE(j.at("residual").get<double>(), 1e-9);
  EXPECT_NEAR(j.at("speed").get<double>(), 3.0, 0.01);
  ASSERT_EQ(j.at("eri").size(), 1u);
  ASSERT_EQ(j.at("state").size(), 25u);
  EXPECT_EQ(j.at("state")[6].at("name"), "hip_vx");
  EXPECT_EQ(j.at("state")[6].at("unit"), "m/s");
  ASSERT_EQ(j.at("multipliers").size(), 25u);
  const auto& m0 = j.at("multipliers")[0];
  EXPECT_NEAR(std::hypot(m0.at("re").get<double>(), m0.at("im").get<double>()), m0.at("abs").get<double>(), 1e-12);
  EXPECT_DOUBLE_EQ(j.at("max_abs_multiplier").get<double>(), m0.at("abs").get<double>());
  EXPECT_TRUE(j.at("stable").get<bool>());
  EXPECT_EQ(j.at("set").at("controller"), "regulated");
  // the return map's transient: one apex speed per warm-up step (20 by default), the last one
  // the apex Newton starts from, near the orbit's
  const auto& speeds = j.at("warmup_apex_speeds");
  ASSERT_EQ(speeds.size(), 20u);
  EXPECT_NEAR(speeds.back().get<double>(), j.at("state")[6].at("value").get<double>(), 0.05);
}

TEST(BipedSimCli, AnOrbitThatDoesNotConvergeIsAnAnswerAndBadFlagsAreRefused) {
  const std::string path = testing::TempDir() + "no-orbit.json";
  const Result r = run("orbit no-extension --json " + path);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("not converged"), std::string::npos) << r.output;
  const nlohmann::json j = nlohmann::json::parse(slurp(path));
  EXPECT_FALSE(j.at("converged").get<bool>());
  EXPECT_FALSE(j.at("why").get<std::string>().empty());
  EXPECT_FALSE(j.contains("multipliers"));
  expect_refused("orbit steady --period 0", "period");
  expect_refused("orbit steady --period 1.5", "period");
  expect_refused("orbit steady --set nosuch=1", "nosuch");
  expect_refused("orbit steady --tolerance -1", "tolerance");
  expect_refused("orbit nosuch", "scenario");
  expect_refused("orbit", "SCENARIO");
  expect_refused("orbit steady --wat", "--wat");
}

TEST(BipedSimCli, ContinueWritesTheBranchAndItsBifurcations) {
  const std::string path = testing::TempDir() + "branch.json";
  const Result r = run("continue steady --set controller=regulated --param stance_force --from 1400 --to 1550 "
                       "--steps 3 --json " + path);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("period_doubling"), std::string::npos) << r.output;
  const nlohmann::json j = nlohmann::json::parse(slurp(path));
  EXPECT_EQ(j.at("param"), "stance_force");
  EXPECT_TRUE(j.at("complete").get<bool>());
  ASSERT_EQ(j.at("points").size(), 4u);
  EXPECT_DOUBLE_EQ(j.at("points")[0].at("value").get<double>(), 1400.0);
  EXPECT_DOUBLE_EQ(j.at("points")[3].at("value").get<double>(), 1550.0);
  for (const auto& p : j.at("points")) {
    EXPECT_TRUE(p.at("converged").get<bool>());
    EXPECT_TRUE(p.contains("speed") && p.contains("eri") && p.contains("multipliers") && p.contains("period"));
  }
  ASSERT_EQ(j.at("bifurcations").size(), 1u);
  EXPECT_EQ(j.at("bifurcations")[0].at("kind"), "period_doubling");
  expect_refused("continue steady --param stance_force --from 1400 --to 1400", "range");
  expect_refused("continue steady --param nosuch --from 1 --to 2", "nosuch");
  expect_refused("continue steady --param stance_force --from 1400", "--to");
  expect_refused("continue steady --from 1 --to 2", "--param");
  expect_refused("continue steady --param stance_force --from 1400 --to 1500 --steps 0", "steps");
}

TEST(BipedSimCli, BasinWritesOnePointPerRowAndShardsAddUp) {
  const std::string args = "basin steady --set controller=regulated --grid hip_vx=2:4:3 --grid hip_z=0.8:0.9:2 --quiet";
  const Result whole = run(args);
  ASSERT_EQ(whole.code, 0) << whole.output;
  std::istringstream in(whole.output);
  std::string header, line;
  std::getline(in, header);
  EXPECT_EQ(header, "index,hip_vx,hip_z,outcome,steps,period,speed,distance,detail");
  int rows = 0;
  while (std::getline(in, line)) {
    ++rows;
    EXPECT_NE(line.find(",orbit,"), std::string::npos) << line;
  }
  EXPECT_EQ(rows, 6);
  const std::string a = testing::TempDir() + "basin0.csv", b = testing::TempDir() + "basin1.csv";
  ASSERT_EQ(run(args + " --shard 0/2 --out " + a).code, 0);
  ASSERT_EQ(run(args + " --shard 1/2 --out " + b).code, 0);
  const std::string sa = slurp(a), sb = slurp(b);
  EXPECT_EQ(sa.substr(0, sa.find('\n')), header);
  // the shards' rows, each once, are the whole table's
  std::vector<std::string> merged;
  for (const std::string* t : {&sa, &sb}) {
    std::istringstream s(*t);
    std::getline(s, line);
    while (std::getline(s, line)) merged.push_back(line);
  }
  std::sort(merged.begin(), merged.end(), [](const std::string& x, const std::string& y) {
    return std::stoi(x) < std::stoi(y);
  });
  std::string joined = header + "\n";
  for (const std::string& r : merged) joined += r + "\n";
  EXPECT_EQ(joined, whole.output);
  expect_refused("basin steady --grid nosuch=1:2:3", "nosuch");
  expect_refused("basin steady --grid hip_vx=3:3:4", "empty range");
  expect_refused("basin steady --grid hip_vx=1:2", "VAR=FROM:TO:N");
  expect_refused("basin steady --grid hip_vx=1:2:3 --grid hip_vx=1:2:3", "twice");
  expect_refused("basin steady", "--grid");
}

}  // namespace

namespace {

TEST(BipedSimCli, AProfileFromAFileIsTheRunsGroundAndBadOnesAreRefusedNamingTheVertex) {
  const std::string ground = testing::TempDir() + "/ground.json";
  {
    std::ofstream out(ground);
    out << R"({"vertices": [[-1, 0], [4, 0], [30, 0.52]]})" << '\n';  // a 2 % grade from x = 4 m
  }
  const std::string summary = testing::TempDir() + "/profile.json";
  const Result ok = run("run steady --set controller=regulated --terrain " + ground +
                        " --duration 8 --summary " + summary + " --quiet");
  ASSERT_EQ(ok.code, 0) << ok.output;
  const nlohmann::json s = nlohmann::json::parse(slurp(summary));
  EXPECT_EQ(s["config"]["terrain"], "profile");
  EXPECT_EQ(s["outcome"], "running");
  // the same ground as the grade scenario's parameters give
  const std::string graded = testing::TempDir() + "/graded.json";
  ASSERT_EQ(run("run uphill --set controller=regulated --set terrain_start=4 --set terrain_grade=0.02 "
                "--set terrain_length=26 --duration 8 --summary " + graded + " --quiet").code, 0);
  const nlohmann::json g = nlohmann::json::parse(slurp(graded));
  EXPECT_EQ(s["steps"].size(), g["steps"].size());
  EXPECT_EQ(s["energy"], g["energy"]);

  const std::string steep = testing::TempDir() + "/steep.json";
  {
    std::ofstream out(steep);
    out << "[[0, 0], [1, 0], [2, 5]]\n";
  }
  expect_refused("run steady --terrain " + steep, "vertex 2");
  const std::string bad = testing::TempDir() + "/bad.json";
  {
    std::ofstream out(bad);
    out << "[[0, 0], [1]]\n";
  }
  expect_refused("run steady --terrain " + bad, "vertex 1 must be [x, z]");
  expect_refused("run steady --terrain /nonexistent/ground.json", "cannot open");
  expect_refused("run steady --set terrain=profile", "needs its vertices");
}

}  // namespace
