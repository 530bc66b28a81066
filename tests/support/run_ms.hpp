#pragma once
// Advancing a simulation as the CLI and the server do: on the 1 kHz output grid.

#include "biped/simulation.hpp"

namespace biped::test {

/// Advances `sim` millisecond by millisecond up to `until` s (or its end), calling `each` after
/// every millisecond.
template <typename F>
void run_ms(Simulation& sim, double until, F each) {
  for (long k = 1; !sim.done() && static_cast<double>(k) * 1e-3 <= until + 1e-12; ++k) {
    sim.advance_to(static_cast<double>(k) * 1e-3);
    each(sim);
  }
}

}  // namespace biped::test
