// Sweeps: parsing with field-named errors, the grid's point order, and shards that concatenate
// into the single-machine table.

#include <gtest/gtest.h>

#include <algorithm>
#include <memory>
#include <string>

#include "biped/io/model_json.hpp"
#include "biped/io/sweep.hpp"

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
  const SweepSpec s = parse_sweep(
      R"({"scenario": "steady", "duration": 3, "set": {"controller": "regulated"},
          "grid": {"stance_force": [1100, 1400, 1700], "initial_speed": [2.8, 3.2]}})",
      kModel);
  auto model = std::make_shared<const Model>();
  std::vector<std::string> whole;
  for (const auto& p : s.points) whole.push_back(sweep_csv_row(run_point(s, p, model)));
  std::vector<std::pair<int, std::string>> pieces;
  for (int shard = 0; shard < 4; ++shard) {
    for (const auto& p : s.points) {
      if (p.index % 4 == shard) pieces.emplace_back(p.index, sweep_csv_row(run_point(s, p, model)));
    }
  }
  std::sort(pieces.begin(), pieces.end());
  ASSERT_EQ(pieces.size(), whole.size());
  for (size_t i = 0; i < whole.size(); ++i) EXPECT_EQ(pieces[i].second, whole[i]);
  EXPECT_NE(whole[0].find(",running,"), std::string::npos) << whole[0];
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

}  // namespace
}  // namespace biped::io
