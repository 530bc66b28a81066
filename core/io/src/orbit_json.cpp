#include "biped/io/orbit_json.hpp"

#include <cmath>

namespace biped::io {

namespace {

// JSON has no infinity or NaN: such a number (a state that blew up) is written as null
nlohmann::ordered_json number(double v) {
  if (!std::isfinite(v)) return nullptr;
  return v;
}

nlohmann::ordered_json multiplier_json(const std::complex<double>& m) {
  return {{"re", m.real()}, {"im", m.imag()}, {"abs", std::abs(m)}};
}

}  // namespace

nlohmann::ordered_json orbit_json(const Orbit& orbit) {
  nlohmann::ordered_json j;
  j["converged"] = orbit.converged;
  if (!orbit.converged) j["why"] = orbit.why;
  j["period"] = orbit.period;
  j["iterations"] = orbit.iterations;
  j["residual"] = number(orbit.residual);
  nlohmann::ordered_json state = nlohmann::ordered_json::array();
  const auto& vars = apex_state_variables();
  for (int k = 0; k < kApexStateSize; ++k) {
    state.push_back({{"name", vars[static_cast<std::size_t>(k)].name},
                     {"value", number(orbit.state[k])},
                     {"unit", vars[static_cast<std::size_t>(k)].unit}});
  }
  j["section"] = "flight apex (CM vertical speed 0), legs relabelled each step: lead = landing next";
  j["state"] = std::move(state);
  if (orbit.converged) {
    j["speed"] = number(orbit.speed);
    j["stride_time"] = number(orbit.stride_time);
    nlohmann::ordered_json eri = nlohmann::ordered_json::array();
    for (double e : orbit.eri) eri.push_back(number(e));
    j["eri"] = std::move(eri);
    nlohmann::ordered_json mult = nlohmann::ordered_json::array();
    for (const auto& m : orbit.multipliers) {
      mult.push_back(multiplier_json(m));
    }
    j["multipliers"] = std::move(mult);
    j["max_abs_multiplier"] = orbit.max_abs_multiplier;
    j["stable"] = orbit.stable;
  }
  if (!orbit.warmup_apex_speeds.empty()) {
    nlohmann::ordered_json speeds = nlohmann::ordered_json::array();
    for (double v : orbit.warmup_apex_speeds) speeds.push_back(number(v));
    j["warmup_apex_speeds"] = std::move(speeds);  // m/s, the return map's transient
  }
  j["wall_seconds"] = orbit.wall_seconds;
  return j;
}

nlohmann::ordered_json branch_json(const Branch& branch) {
  nlohmann::ordered_json j;
  j["param"] = branch.key;
  j["complete"] = branch.complete;
  if (!branch.complete) j["why"] = branch.why;
  nlohmann::ordered_json points = nlohmann::ordered_json::array();
  for (const BranchPoint& p : branch.points) {
    nlohmann::ordered_json o = {{"value", p.value}};
    o.update(orbit_json(p.orbit));
    points.push_back(std::move(o));
  }
  j["points"] = std::move(points);
  nlohmann::ordered_json bif = nlohmann::ordered_json::array();
  for (const Bifurcation& b : branch.bifurcations) {
    bif.push_back({{"kind", to_string(b.kind)},
                   {"value", b.value},
                   {"lo", b.lo},
                   {"hi", b.hi},
                   {"inside", multiplier_json(b.inside)},
                   {"outside", multiplier_json(b.outside)}});
  }
  j["bifurcations"] = std::move(bif);
  j["wall_seconds"] = branch.wall_seconds;
  return j;
}

}  // namespace biped::io
