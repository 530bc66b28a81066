// Sweeps: parsing with field-named errors, the grid's point order, and shards that concatenate
// into the single-machine table.

#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <memory>
#include <string>

#include "biped/io/model_json.hpp"
#include "biped/io/sweep.hpp"
#include "biped/orbit.hpp"

namespace biped::io {
namespace {

const Model kModel;

std::string field_of(const std::string& text) {
  try {
    parse_sweep(text, kModel);
  } catch (const InvalidParameter& e) {
    return e.field();
  }
  return "";
}

TEST(Sweep, GridIsTheCartesianProductLastAxisFastest) {
  const SweepSpec s = parse_sweep(
      R"({"scenario": "steady", "duration": 1,
          "grid": [{"key": "stance_force", "values": [1200, 1400]},
                   {"key": "controller", "values": ["paper", "regulated"]}]})",
      kModel);
  ASSERT_EQ(s.points.size(), 4u);
  EXPECT_EQ(s.keys, (std::vector<std::string>{"stance_force", "controller"}));
  EXPECT_EQ(s.points[1].values[0].second, "1200");
  EXPECT_EQ(s.points[1].values[1].second, "regulated");
  EXPECT_EQ(s.points[2].values[0].second, "1400");
  EXPECT_EQ(s.points[2].values[1].second, "paper");
  // object form keeps the file's order
  const SweepSpec o = parse_sweep(
      R"({"scenario": "steady", "duration": 1, "grid": {"target_speed": [3, 4], "eta": [0.9]}})",
      kModel);
  EXPECT_EQ(o.keys, (std::vector<std::string>{"target_speed", "eta"}));
}

TEST(Sweep, BadSweepsNameTheField) {
  EXPECT_EQ(field_of("{"), "sweep");
  EXPECT_EQ(field_of("[]"), "sweep");
  EXPECT_EQ(field_of(R"({"grid": {"eta": [1]}})"), "scenario");
  EXPECT_EQ(field_of(R"({"scenario": "nope", "grid": {"eta": [1]}})"), "scenario");
  EXPECT_EQ(field_of(R"({"scenario": "steady"})"), "grid");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "points": [{}]})"), "grid");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"bogus": [1]}})"), "grid.bogus");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": []}})"), "grid.eta");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1, true]}})"), "grid.eta[1]");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"stance_force": [1400, 500]}})"),
            "point 1: stance_force");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "points": [{"eta": 1}, {"eta": "x"}]})"),
            "point 1: eta");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "duration": -1})"),
            "duration");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "extra": 1})"), "extra");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"duration": [1]}})"), "grid.duration");
}

TEST(Sweep, AnOrbitSweepFindsEachPointsGaitAsBipedSimOrbitDoes) {
  const SweepSpec spec = parse_sweep(
      R"({"scenario": "steady", "set": {"controller": "regulated"}, "analysis": "orbit",
          "grid": {"stance_force": [1400, 1750]}})",
      kModel);
  EXPECT_EQ(spec.analysis, SweepAnalysis::kOrbit);
  const std::string header = sweep_csv_header(spec);
  EXPECT_EQ(header.rfind("index,stance_force,converged,period,iterations,residual,speed,", 0), 0u) << header;
  const auto model = std::make_shared<const Model>();
  for (const SweepPoint& p : spec.points) {
    const std::string row = point_csv_row(spec, p, model);
    const Orbit direct = find_orbit(model, point_config(spec, p, kModel));
    ASSERT_TRUE(direct.converged) << direct.why;
    char speed[40], mult[40];
    std::snprintf(speed, sizeof speed, ",%.9g,", direct.speed);
    std::snprintf(mult, sizeof mult, ",%.9g,", direct.max_abs_multiplier);
    EXPECT_NE(row.find(speed), std::string::npos) << row;
    EXPECT_NE(row.find(mult), std::string::npos) << row;
    EXPECT_NE(row.find(direct.stable ? ",true," : ",false,"), std::string::npos) << row;
    EXPECT_EQ(std::count(row.begin(), row.end(), ','), std::count(header.begin(), header.end(), ','));
  }
  // a point without a gait is a row saying why, quoted when the reason has a comma
  const SweepSpec none = parse_sweep(R"({"scenario": "no-extension", "analysis": "orbit", "grid": {"stance_force": [1400]}})", kModel);
  const std::string row = point_csv_row(none, none.points[0], model);
  EXPECT_NE(row.find(",false,"), std::string::npos) << row;
  EXPECT_EQ(parse_sweep(R"({"scenario": "steady", "analysis": "orbit", "period": 2, "grid": {"eta": [1]}})", kModel).period, 2);
}

TEST(Sweep, AnOrbitSweepsOwnFieldsAreChecked) {
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "analysis": "poincare"})"), "analysis");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "analysis": 1})"), "analysis");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "period": 2})"), "period");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "analysis": "orbit", "period": 0})"), "period");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "analysis": "orbit", "period": 1.5})"), "period");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "analysis": "orbit", "warmup": -1})"), "warmup");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "grid": {"eta": [1]}, "analysis": "orbit",
                         "changes": [{"t": 1, "key": "eta", "value": 1}]})"),
            "changes");
}

TEST(Sweep, ABasinSweepRunsFromTheOrbitWithItsApexVariablesReplaced) {
  const SweepSpec spec = parse_sweep(
      R"({"scenario": "steady", "set": {"controller": "regulated"}, "analysis": "basin", "max_steps": 200,
          "grid": [{"key": "hip_vx", "values": [2.0, 3.0]}, {"key": "hip_z", "values": [0.85]}]})",
      kModel);
  EXPECT_EQ(spec.analysis, SweepAnalysis::kBasin);
  EXPECT_EQ(sweep_csv_header(spec), "index,hip_vx,hip_z,outcome,steps,period,speed,distance,detail");
  const auto model = std::make_shared<const Model>();
  const Orbit o = find_orbit(model, point_config(spec, spec.points[0], kModel));
  ASSERT_TRUE(o.converged) << o.why;
  for (const SweepPoint& p : spec.points) {
    ApexState start = o.state;
    start[apex_state_index("hip_vx")] = std::stod(p.values[0].second);
    start[apex_state_index("hip_z")] = std::stod(p.values[1].second);
    BasinOptions bo;
    bo.max_steps = 200;
    const BasinOutcome direct = basin_outcome(model, point_config(spec, p, kModel), orbit_apexes(model, point_config(spec, p, kModel), o), start, bo);
    const std::string row = point_csv_row(spec, p, model);
    EXPECT_NE(row.find(std::string(",") + to_string(direct.kind) + "," + std::to_string(direct.steps) + ","), std::string::npos)
        << row;
  }
  EXPECT_EQ(field_of(R"({"scenario": "steady", "analysis": "basin", "grid": {"stance_force": [1400]}})"), "grid.stance_force");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "analysis": "basin", "grid": {"hip_vx": ["x"]}})"), "grid.hip_vx[0]");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "analysis": "basin", "points": [{"hip_vx": "x"}]})"), "points[0].hip_vx");
  EXPECT_EQ(field_of(R"({"scenario": "steady", "analysis": "orbit", "max_steps": 5, "grid": {"eta": [1]}})"), "max_steps");
  // no gait: the point says so, naming the analysis
  const SweepSpec none = parse_sweep(R"({"scenario": "no-extension", "analysis": "basin", "grid": {"hip_vx": [3]}})", kModel);
  EXPECT_THROW(point_csv_row(none, none.points[0], model), InvalidParameter);
}

// A few hundred bytes can describe a grid of millions of points: the point count is checked
// before any point is made, so refusing one costs no more than reading it.
TEST(Sweep, TooManyPointsAreRefusedBeforeAnyIsMade) {
  std::string axes;
  for (const char* key : {"torso_kp", "torso_kd", "swing_kp", "swing_kd", "landing_kp",
                          "landing_kd", "length_kp", "length_kd"}) {
    axes += std::string(axes.empty() ? "" : ",") + "\"" + key + "\": [1,2,3,4,5,6,7,8,9,10]";
  }
  const std::string grid = R"({"scenario": "steady", "grid": {)" + axes + "}}";  // 10^8 points
  try {
    parse_sweep(grid, kModel);
    ADD_FAILURE() << "a grid of 10^8 points was accepted";
  } catch (const SweepTooLarge& e) {
    EXPECT_EQ(e.field(), "grid");
    EXPECT_EQ(e.points(), 1e8);
  }
  const std::string small = R"({"scenario": "steady", "grid": {"eta": [0.9, 1.0, 1.1]}})";
  EXPECT_EQ(parse_sweep(small, kModel, 3).points.size(), 3u);
  EXPECT_THROW(parse_sweep(small, kModel, 2), SweepTooLarge);
  EXPECT_THROW(parse_sweep(R"({"scenario": "steady", "points": [{}, {}, {}]})", kModel, 2),
               SweepTooLarge);
}

TEST(Sweep, ShardParsing) {
  EXPECT_EQ(parse_shard("0/1"), std::make_pair(0, 1));
  EXPECT_EQ(parse_shard("3/8"), std::make_pair(3, 8));
  for (const char* bad : {"8/8", "-1/4", "1/0", "a/b", "1", "1/2x", "", "2147483648/1", "0/99999999999",
                          " 1/2", "1/ 2", "+1/2", "1/2/3", "/2", "1/"}) {
    EXPECT_THROW(parse_shard(bad), InvalidParameter) << bad;
  }
}

TEST(Sweep, ShardsConcatenateIntoTheWholeTable) {
  const std::string grid =
      R"({"scenario": "steady", "duration": 3, "set": {"controller": "regulated"},
          "grid": {"stance_force": [1100, 1400, 1700], "initial_speed": [2.8, 3.2]}})";
  const std::string list =
      R"({"scenario": "steady", "duration": 3, "points": [{"stance_force": 1100}, {"initial_speed": 2.8},
          {"stance_force": 1700, "initial_speed": 3.2}, {}, {"leg_extension": 0.02}]})";
  auto model = std::make_shared<const Model>();
  for (const std::string& text : {grid, list}) {
    const SweepSpec s = parse_sweep(text, kModel);
    EXPECT_EQ(s.total_points, static_cast<long>(s.points.size()));
    std::vector<std::string> whole;
    for (const auto& p : s.points) whole.push_back(sweep_csv_row(run_point(s, p, model)));
    std::vector<std::pair<int, std::string>> pieces;
    for (int shard = 0; shard < 4; ++shard) {
      const SweepSpec part = parse_sweep(text, kModel, kMaxSweepPoints, {shard, 4});
      EXPECT_EQ(part.total_points, s.total_points);
      EXPECT_EQ(part.keys, s.keys) << "every shard has the same columns";
      EXPECT_EQ(sweep_csv_header(part), sweep_csv_header(s));
      for (const auto& p : part.points) {
        EXPECT_EQ(p.index % 4, shard);
        EXPECT_EQ(p.values, s.points[static_cast<size_t>(p.index)].values) << p.index;
        pieces.emplace_back(p.index, sweep_csv_row(run_point(part, p, model)));
      }
    }
    std::sort(pieces.begin(), pieces.end());
    ASSERT_EQ(pieces.size(), whole.size());
    for (size_t i = 0; i < whole.size(); ++i) EXPECT_EQ(pieces[i].second, whole[i]);
    EXPECT_NE(whole[0].find(",running,"), std::string::npos) << whole[0];
  }
  // the grid's order: the last axis fastest
  const SweepSpec s = parse_sweep(grid, kModel);
  ASSERT_EQ(s.points.size(), 6u);
  EXPECT_EQ(s.points[1].values[0].second, "1100");
  EXPECT_EQ(s.points[2].values[0].second, "1400");
  EXPECT_EQ(s.points[5].values[0].second, "1700");
  EXPECT_NE(s.points[0].values[1].second, s.points[1].values[1].second);
  EXPECT_EQ(s.points[1].values[1].second, s.points[5].values[1].second);
}

// A shard makes only its own points: a short request for shard 0 of 100 000 of a grid of 10^9
// points costs 10 000 points, not the whole grid. Every shard checks every value of the grid
// against its parameter's range, so all of them refuse a sweep with a bad value.
TEST(Sweep, AShardMakesOnlyItsOwnPoints) {
  std::string axes;
  for (const char* key : {"torso_kp", "torso_kd", "swing_kp", "swing_kd", "landing_kp",
                          "landing_kd", "length_kp", "length_kd", "stance_force"}) {
    axes += std::string(axes.empty() ? "" : ",") + "\"" + key + "\": [" +
            (std::string(key) == "stance_force" ? "1301,1302,1303,1304,1305,1306,1307,1308,1309,1310"
                                                : "1,2,3,4,5,6,7,8,9,10") + "]";
  }
  const std::string grid = R"({"scenario": "steady", "grid": {)" + axes + "}}";  // 10^9 points
  EXPECT_THROW(parse_sweep(grid, kModel), SweepTooLarge);
  const SweepSpec s = parse_sweep(grid, kModel, kMaxSweepPoints, {7, 100000});
  EXPECT_EQ(s.total_points, 1000000000L);
  ASSERT_EQ(s.points.size(), 10000u);
  EXPECT_EQ(s.points.front().index, 7);
  EXPECT_EQ(s.points.back().index, 7 + 9999 * 100000);
  // index 7 + 100000 k: the digits of the index, last axis fastest
  const SweepPoint& p = s.points[1234];  // index 123 400 007
  ASSERT_EQ(p.index, 123400007);
  const char* digits = "123400007";
  for (size_t a = 0; a < 9; ++a) {
    const int d = digits[a] - '0';
    const std::string want = std::to_string(a == 8 ? 1301 + d : d + 1);
    EXPECT_EQ(p.values[a].second, want) << a;
  }
  // a shard's limit counts the shard's points
  try {
    parse_sweep(grid, kModel, 1000, {0, 100000});
    ADD_FAILURE() << "10 000 points in a shard with a limit of 1000 were accepted";
  } catch (const SweepTooLarge& e) {
    EXPECT_EQ(e.points(), 10000);
    EXPECT_EQ(e.max_points(), 1000u);
    EXPECT_NE(std::string(e.what()).find("in this shard"), std::string::npos) << e.what();
  }
  // an out-of-range value is refused by every shard, also one whose points do not include it
  const std::string bad = R"({"scenario": "steady", "grid": {"eta": [0.93, 5], "torso_kp": [1, 2]}})";
  for (int shard = 0; shard < 8; ++shard) {
    try {
      parse_sweep(bad, kModel, kMaxSweepPoints, {shard, 8});
      ADD_FAILURE() << "shard " << shard << " accepted eta 5";
    } catch (const SweepTooLarge&) {
      ADD_FAILURE() << "not a size problem";
    } catch (const InvalidParameter& e) {
      EXPECT_EQ(e.field(), "grid.eta[1]") << shard;
    }
  }
  // a whole sweep beyond what an index can number is refused, however it is sharded
  try {
    parse_sweep(R"({"scenario": "steady", "grid": {)" + axes + R"(, "swing_back": [0, 0.5, 1]}})", kModel,
                kMaxSweepPoints, {0, 2000000000});
    ADD_FAILURE() << "3 * 10^9 points were accepted";
  } catch (const InvalidParameter& e) {
    EXPECT_EQ(e.field(), "grid");
    EXPECT_NE(std::string(e.what()).find("3000000000 points in the whole sweep"), std::string::npos) << e.what();
  }
  EXPECT_THROW(parse_sweep(grid, kModel, kMaxSweepPoints, {3, 3}), InvalidParameter);
  // values that are valid only together (each against the scenario's other lengths is not) are
  // checked as the points they make
  const SweepSpec lengths = parse_sweep(
      R"({"scenario": "steady", "grid": {"touchdown_length": [0.9], "retract_length": [0.85]}})", kModel,
      kMaxSweepPoints, {0, 2});
  EXPECT_EQ(lengths.points.size(), 1u);
}

TEST(Sweep, DescriptionRecordsEveryParameterOfTheBaseRun) {
  const SweepSpec s = parse_sweep(
      R"({"scenario": "steady", "duration": 3, "set": {"controller": "regulated", "dt": 0.004},
          "grid": {"stance_force": [1100, 1400, 1700], "initial_speed": [2.8, 3.2]}})",
      kModel);
  const nlohmann::ordered_json d = sweep_description(s, kModel);
  EXPECT_EQ(d["scenario"], "steady");
  EXPECT_EQ(d["points"], 6);
  EXPECT_EQ(d["header"], sweep_csv_header(s));
  EXPECT_EQ(d["swept_keys"], (std::vector<std::string>{"stance_force", "initial_speed"}));
  EXPECT_EQ(d["set"]["controller"], "regulated");
  ASSERT_EQ(d["parameters"].size(), param_specs().size());
  for (const ParamSpec& p : param_specs()) EXPECT_TRUE(d["parameters"].contains(p.key)) << p.key;
  EXPECT_EQ(d["parameters"]["controller"], "regulated");
  EXPECT_EQ(d["parameters"]["dt"].get<double>(), 0.004);
  EXPECT_EQ(d["parameters"]["duration"].get<double>(), 3.0);
  EXPECT_EQ(d["parameters"]["stance_force"].get<double>(), 1400.0);  // swept: the base value
  EXPECT_EQ(d["model"].size(), nlohmann::json(model_params_to_json(kModel.params())).size());
}

TEST(Sweep, TableIsTheSameOnAnyNumberOfThreadsAndCountsItsPoints) {
  const auto model = std::make_shared<const Model>();
  const SweepSpec spec = parse_sweep(
      R"({"scenario": "steady", "duration": 2,
          "grid": [{"key": "stance_force", "values": [1300, 1400, 1500]}]})", *model);
  std::size_t calls = 0, last_done = 0, total = 0;
  const std::string one = sweep_table(spec, model, 1, [&](std::size_t done, std::size_t all) {
    ++calls;
    last_done = done;
    total = all;
  });
  EXPECT_EQ(calls, 3u);
  EXPECT_EQ(last_done, 3u);
  EXPECT_EQ(total, 3u);
  EXPECT_EQ(sweep_table(spec, model, 3), one);
  std::string expected = sweep_csv_header(spec) + "\n";
  for (const SweepPoint& p : spec.points) expected += point_csv_row(spec, p, model) + "\n";
  EXPECT_EQ(one, expected);
}

TEST(Sweep, TableRethrowsAFailedPointsError) {
  const auto model = std::make_shared<const Model>();
  SweepSpec spec = parse_sweep(R"({"scenario": "steady", "duration": 1, "grid": {"stance_force": [1300, 1400]}})",
                               *model);
  spec.points[1].values[0].second = "1";  // below m g: the point's configuration is refused
  EXPECT_THROW(sweep_table(spec, model, 2), InvalidParameter);
}

}  // namespace
}  // namespace biped::io
