// The step loop allocates nothing: global operator new is counted while a run advances.

#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <new>

#include "biped/scenario.hpp"
#include "biped/simulation.hpp"

namespace {
std::atomic<long> g_allocations{0};
}  // namespace

void* operator new(std::size_t size) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(size == 0 ? 1 : size)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }

namespace biped {
namespace {

class NoAllocation : public ::testing::TestWithParam<IntegratorKind> {};

TEST_P(NoAllocation, AdvancingARunAllocatesNothing) {
  RunConfig c = find_scenario("steady").config;
  c.control.mode = ControllerMode::kRegulated;
  c.integrator = GetParam();
  Simulation sim(std::make_shared<const Model>(), c);
  sim.advance_to(0.01);  // warm up
  const long before = g_allocations.load();
  for (long k = 11; k <= 5000; ++k) sim.advance_to(static_cast<double>(k) * 1e-3);
  (void)sim.frame();
  const long after = g_allocations.load();
  EXPECT_FALSE(sim.state().fallen);
  EXPECT_GT(sim.step_count(), 10);  // touchdowns, liftoffs and apexes happened meanwhile
  EXPECT_EQ(after - before, 0);
}

TEST(NoAllocationOnGround, SlidingOnRoughGroundAllocatesNothing) {
  RunConfig c = find_scenario("rough").config;
  c.control.friction_coefficient = 0.35;  // the literal rules slip on it, every few steps
  Simulation sim(std::make_shared<const Model>(), c);
  sim.advance_to(0.01);
  const long before = g_allocations.load();
  int slips = 0;
  for (long k = 11; k <= 8000; ++k) {
    sim.advance_to(static_cast<double>(k) * 1e-3);
    for (const Event* e = sim.events_begin(); e != sim.events_end(); ++e) slips += e->type == EventType::kSlipStart;
  }
  (void)sim.frame();
  const long after = g_allocations.load();
  EXPECT_FALSE(sim.state().fallen);
  EXPECT_GT(slips, 3);
  EXPECT_EQ(after - before, 0);
}

INSTANTIATE_TEST_SUITE_P(BothIntegrators, NoAllocation,
                         ::testing::Values(IntegratorKind::kRk4, IntegratorKind::kDopri5));

}  // namespace
}  // namespace biped
