// Core throughput: simulated seconds per wall second for the steady run with each integrator,
// driven as every product path drives it (biped::Run, the 1 ms output tick),
// the cost of one dynamics evaluation (the closed form, and the generic planar tree for the
// telescoping and the articulated model: kinematics, M by CRBA, h by RNEA and the solve, as
// separate calls and in one, biped::evaluate_dynamics), and
// the fixed-step method's accuracy against a tight adaptive reference in the same controller
// mode (the counter cm_error_mm_at_20s, in mm, beside each RK4 speed).
//
//   build/bench/bench_core --benchmark_repetitions=5 --benchmark_report_aggregates_only=true

#include <benchmark/benchmark.h>

#include <memory>
#include <random>

#include "biped/dynamics.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/simulation.hpp"
#include "biped/tree.hpp"
#include "biped/tree_models.hpp"

namespace {

using biped::IntegratorKind;

std::shared_ptr<const biped::Model> model() {
  static const auto m = std::make_shared<const biped::Model>();
  return m;
}

biped::RunConfig steady(IntegratorKind kind, biped::ControllerMode mode) {
  biped::RunConfig c = biped::find_scenario("steady").config;
  c.control.mode = mode;
  c.integrator = kind;
  c.duration = 20.0;
  if (kind == IntegratorKind::kDopri5) {
    c.dt = 0.01;
    c.rtol = 1e-9;
    c.atol = 1e-11;
  }
  return c;
}

biped::RunSpec spec(const biped::RunConfig& c) { return {"steady", c, {}}; }

biped::Vec2 final_cm(const biped::RunConfig& c) {
  biped::Run run(model(), spec(c));
  while (run.tick()) {
  }
  return biped::cm_position(run.sim().model(), run.sim().state().q);
}

// A run through the run driver, as biped-sim, sweeps and the server make it: the 1 ms output
// tick, whatever the integrator's step
void run_steady(benchmark::State& state, const biped::RunConfig& c) {
  double simulated = 0.0;
  std::uint64_t evaluations = 0;
  for (auto _ : state) {
    biped::Run run(model(), spec(c));
    while (run.tick()) {
    }
    benchmark::DoNotOptimize(run.sim().state().q);
    simulated += run.sim().state().t;
    evaluations += run.sim().evaluations();
  }
  state.counters["realtime_x"] = benchmark::Counter(simulated, benchmark::Counter::kIsRate);
  state.counters["evals_per_sim_s"] = static_cast<double>(evaluations) / simulated;
}

double cm_error_mm(const biped::RunConfig& c) {
  // CM after 20 s against Dormand-Prince at rtol 1e-12, in the same controller mode
  biped::RunConfig ref = steady(IntegratorKind::kDopri5, c.control.mode);
  ref.rtol = 1e-12;
  ref.atol = 1e-14;
  return (final_cm(c) - final_cm(ref)).norm() * 1e3;
}

// RK4 with step dt (s) on the 1 ms output grid: steps longer than a tick serve the ticks inside
// them from the step's dense output
void rk4_steady(benchmark::State& state, biped::ControllerMode mode, double dt) {
  auto c = steady(IntegratorKind::kRk4, mode);
  c.dt = dt;
  run_steady(state, c);
  state.counters["cm_error_mm_at_20s"] = cm_error_mm(c);
}

void BM_SteadyRk4_1msGrid(benchmark::State& state) {
  // the default step
  rk4_steady(state, biped::ControllerMode::kRegulated, biped::RunConfig{}.dt);
}
BENCHMARK(BM_SteadyRk4_1msGrid)->Unit(benchmark::kMillisecond);

void BM_SteadyRk4PaperMode_1msGrid(benchmark::State& state) {
  rk4_steady(state, biped::ControllerMode::kPaper, biped::RunConfig{}.dt);
}
BENCHMARK(BM_SteadyRk4PaperMode_1msGrid)->Unit(benchmark::kMillisecond);

// the step as a number of microseconds (1000: a step per tick; 2500 and 3000: longer steps on the
// same grid, their error beside them; 4000: the sweeps' setting)
void BM_SteadyRk4_Dt_1msGrid(benchmark::State& state) {
  rk4_steady(state, biped::ControllerMode::kRegulated, static_cast<double>(state.range(0)) * 1e-6);
}
BENCHMARK(BM_SteadyRk4_Dt_1msGrid)->Arg(1000)->Arg(2000)->Arg(2500)->Arg(3000)->Arg(4000)->Unit(benchmark::kMillisecond);

void BM_SteadyRk4PaperMode_Dt_1msGrid(benchmark::State& state) {
  rk4_steady(state, biped::ControllerMode::kPaper, static_cast<double>(state.range(0)) * 1e-6);
}
BENCHMARK(BM_SteadyRk4PaperMode_Dt_1msGrid)->Arg(1000)->Arg(2000)->Arg(2500)->Arg(3000)->Arg(4000)->Unit(benchmark::kMillisecond);

void BM_SteadyDopri5_1msGrid(benchmark::State& state) {
  run_steady(state, steady(IntegratorKind::kDopri5, biped::ControllerMode::kRegulated));
}
BENCHMARK(BM_SteadyDopri5_1msGrid)->Unit(benchmark::kMillisecond);

// the articulated model (the torque scheme, the articulated settings of docs/model.md)
void BM_SteadyArticulatedRk4_1msGrid(benchmark::State& state) {
  auto c = steady(IntegratorKind::kRk4, biped::ControllerMode::kRegulated);
  c.model = biped::ModelKind::kArticulated;
  c.control.length_kp = 20000.0;
  c.control.length_kd = 600.0;
  c.control.touchdown_length = 0.78;
  run_steady(state, c);
}
BENCHMARK(BM_SteadyArticulatedRk4_1msGrid)->Unit(benchmark::kMillisecond);

struct RandomStates {
  std::vector<biped::VecQ> q, qd;
  RandomStates() {
    std::mt19937_64 rng(7);
    std::uniform_real_distribution<double> u(-1, 1);
    for (int i = 0; i < 256; ++i) {
      biped::VecQ a, b;
      a << u(rng), 1.0, 0.2 * u(rng), 0.5 * u(rng), 0.5 * u(rng), 0.8, 0.6;
      for (int k = 0; k < biped::kDof; ++k) b[k] = u(rng);
      q.push_back(a);
      qd.push_back(b);
    }
  }
};

void BM_FlightDynamics(benchmark::State& state) {
  const RandomStates s;
  const biped::VecQ tau = biped::VecQ::Constant(10.0);
  size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(biped::flight_dynamics(*model(), s.q[i & 255], s.qd[i & 255], tau));
    ++i;
  }
}
BENCHMARK(BM_FlightDynamics);

void BM_StanceDynamics(benchmark::State& state) {
  const RandomStates s;
  const biped::VecQ tau = biped::VecQ::Constant(10.0);
  size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(
        biped::stance_dynamics(*model(), s.q[i & 255], s.qd[i & 255], tau, 0));
    ++i;
  }
}
BENCHMARK(BM_StanceDynamics);

// the generic tree, from the same states (the telescoping one's mapped to relative hip angles)
struct TreeBench {
  biped::Tree tree;
  std::vector<biped::TreeVec> q, qd;
  biped::TreeVec tau = biped::TreeVec::Constant(biped::kDof, 10.0);
  int foot;
  explicit TreeBench(biped::Tree t, bool telescoping) : tree(std::move(t)), foot(tree.point_index("foot_0")) {
    const RandomStates s;
    for (std::size_t i = 0; i < s.q.size(); ++i) {
      biped::TreeVec a = telescoping ? biped::tree_from_telescoping(s.q[i]) : biped::TreeVec(s.q[i]);
      if (!telescoping) a.tail<2>() << 0.4, 0.7;  // knee flexions
      q.push_back(a);
      qd.push_back(s.qd[i]);
    }
  }
};

void tree_flight(benchmark::State& state, const TreeBench& b) {
  size_t i = 0;
  for (auto _ : state) {
    const biped::TreeKinematics k = biped::forward_kinematics(b.tree, b.q[i & 255], b.qd[i & 255]);
    benchmark::DoNotOptimize(
        biped::solve_free(b.tree, biped::mass_matrix(b.tree, k), b.tau - biped::bias_forces(b.tree, k)));
    ++i;
  }
}

void tree_stance(benchmark::State& state, const TreeBench& b) {
  size_t i = 0;
  for (auto _ : state) {
    const biped::TreeKinematics k = biped::forward_kinematics(b.tree, b.q[i & 255], b.qd[i & 255]);
    benchmark::DoNotOptimize(biped::solve_pinned(b.tree, biped::mass_matrix(b.tree, k), b.tau - biped::bias_forces(b.tree, k),
                                                 biped::point_jacobian(b.tree, k, b.foot),
                                                 biped::point_bias_acceleration(b.tree, k, b.foot)));
    ++i;
  }
}

// the same evaluations in one call (biped::evaluate_dynamics)
void tree_evaluate(benchmark::State& state, const TreeBench& b, int point) {
  size_t i = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(biped::evaluate_dynamics(b.tree, b.q[i & 255], b.qd[i & 255], b.tau, point));
    ++i;
  }
}

void BM_TreeFlightDynamics_Telescoping(benchmark::State& state) {
  tree_flight(state, TreeBench(biped::telescoping_tree(*model()), true));
}
BENCHMARK(BM_TreeFlightDynamics_Telescoping);

void BM_TreeStanceDynamics_Telescoping(benchmark::State& state) {
  tree_stance(state, TreeBench(biped::telescoping_tree(*model()), true));
}
BENCHMARK(BM_TreeStanceDynamics_Telescoping);

void BM_TreeFlightDynamics_Articulated(benchmark::State& state) {
  tree_flight(state, TreeBench(biped::articulated_tree(*model()), false));
}
BENCHMARK(BM_TreeFlightDynamics_Articulated);

void BM_TreeStanceDynamics_Articulated(benchmark::State& state) {
  tree_stance(state, TreeBench(biped::articulated_tree(*model()), false));
}
BENCHMARK(BM_TreeStanceDynamics_Articulated);

void BM_TreeFlightEvaluateDynamics_Telescoping(benchmark::State& state) {
  tree_evaluate(state, TreeBench(biped::telescoping_tree(*model()), true), -1);
}
BENCHMARK(BM_TreeFlightEvaluateDynamics_Telescoping);

void BM_TreeStanceEvaluateDynamics_Telescoping(benchmark::State& state) {
  const TreeBench b(biped::telescoping_tree(*model()), true);
  tree_evaluate(state, b, b.foot);
}
BENCHMARK(BM_TreeStanceEvaluateDynamics_Telescoping);

void BM_TreeFlightEvaluateDynamics_Articulated(benchmark::State& state) {
  tree_evaluate(state, TreeBench(biped::articulated_tree(*model()), false), -1);
}
BENCHMARK(BM_TreeFlightEvaluateDynamics_Articulated);

void BM_TreeStanceEvaluateDynamics_Articulated(benchmark::State& state) {
  const TreeBench b(biped::articulated_tree(*model()), false);
  tree_evaluate(state, b, b.foot);
}
BENCHMARK(BM_TreeStanceEvaluateDynamics_Articulated);

}  // namespace

BENCHMARK_MAIN();
