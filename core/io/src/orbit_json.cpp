#include "biped/io/orbit_json.hpp"

#include <cmath>

namespace biped::io {

namespace {

// JSON has no infinity or NaN: such a number (a state that blew up) is written as null
nlohmann::ordered_json number(double v) {
  if (!std::isfinite(v)) return nullptr;
  return v;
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
      mult.push_back({{"re", m.real()}, {"im", m.imag()}, {"abs", std::abs(m)}});
    }
    j["multipliers"] = std::move(mult);
    j["max_abs_multiplier"] = orbit.max_abs_multiplier;
    j["stable"] = orbit.stable;
  }
  j["wall_seconds"] = orbit.wall_seconds;
  return j;
}

}  // namespace biped::io
