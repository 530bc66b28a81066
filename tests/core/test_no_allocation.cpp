// The step loop allocates nothing: global operator new is counted while a run advances, and
// while the planar trees' dynamics are evaluated.

#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdlib>
#include <new>

#include "biped/scenario.hpp"
#include "biped/simulation.hpp"
#include "biped/tree.hpp"
#include "biped/tree_models.hpp"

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

TEST_P(NoAllocation, AdvancingAnArticulatedRunAllocatesNothing) {
  RunConfig c = find_scenario("steady").config;
  c.control.mode = ControllerMode::kRegulated;
  c.model = ModelKind::kArticulated;
  c.control.length_kp = 20000.0;
  c.control.length_kd = 600.0;
  c.control.touchdown_length = 0.78;
  c.integrator = GetParam();
  Simulation sim(std::make_shared<const Model>(), c);
  sim.advance_to(0.01);
  const long before = g_allocations.load();
  for (long k = 11; k <= 5000; ++k) sim.advance_to(static_cast<double>(k) * 1e-3);
  (void)sim.frame();
  const long after = g_allocations.load();
  EXPECT_FALSE(sim.state().fallen);
  EXPECT_GT(sim.step_count(), 10);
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

TEST(NoAllocationInTrees, EvaluatingATreesDynamicsAllocatesNothing) {
  const Model model;
  for (const Tree& tree : {telescoping_tree(model), articulated_tree(model)}) {
    const int hip = tree.point_index("hip"), foot = tree.point_index("foot_0");
    TreeVec q(7), qd(7), tau(7);
    q << 0.1, 1.0, 0.1, 0.3, -0.3, 0.8, 0.6;
    qd << 3.0, -1.0, 0.5, 2.0, -2.0, 0.4, -0.4;
    tau << 0.0, 0.0, 0.0, 30.0, -30.0, 100.0, 50.0;
    double sink = 0.0;
    const long before = g_allocations.load();
    for (int i = 0; i < 100; ++i) {
      q[kTreeX] += 0.01;
      const TreeKinematics k = forward_kinematics(tree, q, qd);
      const TreeMat m = mass_matrix(tree, k);
      const TreeVec rhs = tau - bias_forces(tree, k);
      sink += solve_free(tree, m, rhs)[0];
      const PinnedAccel pinned =
          solve_pinned(tree, m, rhs, point_jacobian(tree, k, foot), point_bias_acceleration(tree, k, foot));
      sink += pinned.qdd[0] + pinned.force[1];
      sink += virtual_leg(tree, k, hip, foot).jacobian(1, 3);
      sink += cm_velocity(tree, k)[0] + angular_momentum_about_cm(tree, k) + kinetic_energy(tree, k) +
              potential_energy(tree, k) + point_velocity(tree, k, foot)[0];
    }
    const long after = g_allocations.load();
    EXPECT_TRUE(std::isfinite(sink));
    EXPECT_EQ(after - before, 0);
  }
}

INSTANTIATE_TEST_SUITE_P(BothIntegrators, NoAllocation,
                         ::testing::Values(IntegratorKind::kRk4, IntegratorKind::kDopri5));

}  // namespace
}  // namespace biped
