#pragma once
// Periodic orbits and continuation branches as JSON (docs/stability.md lists the fields).

#include <nlohmann/json.hpp>

#include "biped/orbit.hpp"

namespace biped::io {

/// An orbit: converged (and why not), period, residual, iterations, state (named variables
/// with units), speed, stride_time, eri per step, multipliers ({re, im, abs}, largest modulus
/// first), max_abs_multiplier, stable, wall_seconds.
nlohmann::ordered_json orbit_json(const Orbit& orbit);

/// A branch: key, complete (and why not), points ([{value, ...orbit}]), bifurcations
/// ([{kind, value, lo, hi, inside, outside}], each multiplier as {re, im, abs}), wall_seconds.
nlohmann::ordered_json branch_json(const Branch& branch);

}  // namespace biped::io
