#pragma once
// Periodic orbits and continuation branches as JSON (docs/stability.md lists the fields).

#include <nlohmann/json.hpp>

#include "biped/orbit.hpp"

namespace biped::io {

/// An orbit: converged (and why not), period, residual, iterations, state (named variables
/// with units), speed, stride_time, eri per step, multipliers ({re, im, abs}, largest modulus
/// first), max_abs_multiplier, stable, wall_seconds.
nlohmann::ordered_json orbit_json(const Orbit& orbit);

}  // namespace biped::io
