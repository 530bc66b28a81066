#pragma once
// Shared fixtures for physics tests: seeded random configurations of the biped.

#include <random>

#include "biped/dynamics.hpp"

namespace biped::test {

/// A random but physically sensible configuration and velocity, from a fixed seed.
inline void random_state(std::mt19937_64& rng, VecQ& q, VecQ& qd) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  q << u(rng), 1.0 + 0.2 * u(rng), 0.5 * u(rng), 0.6 * u(rng), 0.6 * u(rng), 0.8 + 0.2 * u(rng),
      0.6 + 0.2 * u(rng);
  for (int i = 0; i < kDof; ++i) qd[i] = 2.0 * u(rng);
}

/// Relative difference scaled by the larger magnitude (and at least `floor`).
inline double rel(double a, double b, double floor = 1.0) {
  return std::abs(a - b) / std::max({std::abs(a), std::abs(b), floor});
}

}  // namespace biped::test
