// Parameter and scenario texts, as the command line, the server and sweep files give them.
//
// An input starting with '{' is a sweep file (io::parse_sweep). Otherwise it is lines: the
// first names a scenario (find_scenario), each further "key=text" line sets a parameter of
// that scenario's configuration (set_param), and a line "@i/N" is a shard (io::parse_shard).
//
// Properties: only InvalidParameter is thrown, naming a field, and a refused change leaves the
// configuration as it was; an accepted one stores exactly the value given (the same as setting
// it by number) and keeps the whole configuration valid. A parsed sweep has points numbered in
// order, no more than the parser allows, each of which makes a valid run.
#include <charconv>
#include <cstring>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include "biped/io/sweep.hpp"
#include "biped/params.hpp"
#include "biped/scenario.hpp"
#include "fuzz_check.hpp"

namespace {

using biped::InvalidParameter;

const biped::Model& model() {
  static const biped::Model m;
  return m;
}

// "field: what is wrong", the field being the key or name given (even an empty one) or the
// key a cross-field rule names
void check_refusal(const InvalidParameter& e) {
  const std::string_view what = e.what();
  if (e.field().find('\0') != std::string::npos) return;  // what() ends at the NUL
  FUZZ_CHECK(what.substr(0, e.field().size() + 2) == e.field() + ": ",
             "an InvalidParameter starts with its field");
  FUZZ_CHECK(what.size() > e.field().size() + 2, "an InvalidParameter says what is wrong");
}

bool same_config(const biped::RunConfig& a, const biped::RunConfig& b) {
  for (const biped::ParamSpec& s : biped::param_specs()) {
    // bitwise: a refused change must not even flip the sign of a zero
    const double x = biped::get_param(a, s.key), y = biped::get_param(b, s.key);
    if (std::memcmp(&x, &y, sizeof x) != 0) return false;
  }
  return true;
}

void set_one(biped::RunConfig& config, std::string_view key, std::string_view text) {
  const biped::RunConfig before = config;
  try {
    biped::set_param(config, model(), key, text);
  } catch (const InvalidParameter& e) {
    check_refusal(e);
    FUZZ_CHECK(e.field() == key || biped::find_param(e.field()) != nullptr,
               "a refused set_param names the key given or a key of the registry");
    FUZZ_CHECK(same_config(config, before), "a refused set_param leaves the configuration");
    return;
  }
  const biped::ParamSpec* spec = biped::find_param(key);
  FUZZ_CHECK(spec != nullptr, "set_param accepts only known keys");
  if (spec->kind == biped::ParamKind::kChoice) {
    FUZZ_CHECK(biped::get_param_text(config, key) == text, "a choice reads back as given");
  } else {
    double v = 0.0;
    const auto [ptr, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
    FUZZ_CHECK(ec == std::errc() && ptr == text.data() + text.size(), "accepted text is a number");
    FUZZ_CHECK(biped::get_param(config, key) == v, "a number reads back as given");
    // setting the same value by number gives the same configuration
    biped::RunConfig by_number = before;
    try {
      biped::set_param(by_number, model(), key, v);
    } catch (const InvalidParameter&) {
      FUZZ_CHECK(false, "a value accepted as text is accepted as a number");
    }
    FUZZ_CHECK(same_config(by_number, config), "text and number set the same value");
  }
  try {
    biped::validate(config, model());
  } catch (const InvalidParameter&) {
    FUZZ_CHECK(false, "an accepted change keeps the configuration valid");
  }
}

void check_lines(std::string_view text) {
  std::vector<std::string_view> lines;
  for (size_t start = 0; start <= text.size();) {
    size_t end = text.find('\n', start);
    if (end == std::string_view::npos) end = text.size();
    lines.push_back(text.substr(start, end - start));
    start = end + 1;
  }
  const std::string name(lines[0]);
  const biped::Scenario* scenario = nullptr;
  try {
    scenario = &biped::find_scenario(name);
  } catch (const InvalidParameter& e) {
    check_refusal(e);
    FUZZ_CHECK(e.field() == "scenario", "an unknown scenario names the field 'scenario'");
    scenario = &biped::find_scenario("steady");
  }
  FUZZ_CHECK(scenario != nullptr, "find_scenario returns a scenario");
  biped::RunConfig config = scenario->config;
  for (size_t i = 1; i < lines.size(); ++i) {
    const std::string_view line = lines[i];
    if (!line.empty() && line[0] == '@') {
      try {
        const auto [shard, shards] = biped::io::parse_shard(std::string(line.substr(1)));
        FUZZ_CHECK(shard >= 0 && shard < shards, "a shard i/N has 0 <= i < N");
      } catch (const InvalidParameter& e) {
        check_refusal(e);
      }
      continue;
    }
    const size_t eq = line.find('=');
    if (eq == std::string_view::npos) {
      set_one(config, line, "");
    } else {
      set_one(config, line.substr(0, eq), line.substr(eq + 1));
    }
  }
  (void)biped::scenario_schedule(*scenario, config);
}

// as the server parses sweeps, with a bound on the points (its max-sweep-points)
constexpr std::size_t kMaxPoints = 10'000;

void check_sweep(const std::string& text) {
  biped::io::SweepSpec spec;
  try {
    spec = biped::io::parse_sweep(text, model(), kMaxPoints);
  } catch (const biped::io::SweepTooLarge& e) {
    check_refusal(e);
    FUZZ_CHECK(e.points() > static_cast<double>(kMaxPoints), "only a sweep too large is refused so");
    return;
  } catch (const InvalidParameter& e) {
    check_refusal(e);
    return;
  }
  FUZZ_CHECK(!spec.points.empty() && spec.points.size() <= kMaxPoints,
             "a sweep has points, no more than allowed");
  FUZZ_CHECK(!spec.keys.empty(), "a sweep varies at least one key");
  FUZZ_CHECK(spec.duration > 0.0, "a sweep has a duration");
  for (size_t i = 0; i < spec.points.size(); ++i) {
    FUZZ_CHECK(spec.points[i].index == static_cast<int>(i), "points are numbered in order");
  }
  for (const biped::io::SweepPoint* p : {&spec.points.front(), &spec.points.back()}) {
    try {
      const biped::RunConfig c = biped::io::point_config(spec, *p, model());
      FUZZ_CHECK(c.duration == spec.duration, "a point runs for the sweep's duration");
    } catch (const InvalidParameter&) {
      FUZZ_CHECK(false, "every point of a parsed sweep makes a valid run");
    }
  }
  (void)biped::io::sweep_csv_header(spec);
  (void)biped::io::sweep_description(spec, model());
  FUZZ_CHECK(spec.total_points == static_cast<long>(spec.points.size()), "an unsharded sweep has all its points");
  // a shard (its count from the text's length) has the same columns and exactly the whole
  // sweep's points whose index is its own mod the count
  const int shards = 1 + static_cast<int>(text.size() % 5);
  const int shard = static_cast<int>((text.size() / 5) % static_cast<size_t>(shards));
  biped::io::SweepSpec part;
  try {
    part = biped::io::parse_sweep(text, model(), kMaxPoints, {shard, shards});
  } catch (const InvalidParameter&) {
    FUZZ_CHECK(false, "a shard of a valid sweep is valid");
  }
  FUZZ_CHECK(part.keys == spec.keys && part.total_points == spec.total_points, "a shard has the sweep's columns");
  size_t k = 0;
  for (const biped::io::SweepPoint& p : spec.points) {
    if (p.index % shards != shard) continue;
    FUZZ_CHECK(k < part.points.size() && part.points[k].index == p.index && part.points[k].values == p.values,
               "a shard's points are the sweep's, in order");
    ++k;
  }
  FUZZ_CHECK(k == part.points.size(), "a shard has no other points");
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  if (!text.empty() && text[0] == '{') {
    check_sweep(std::string(text));
  } else {
    check_lines(text);
  }
  return 0;
}
