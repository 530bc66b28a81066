// bench_pacer: what the real-time pacer costs per run. A Manager (no network) with one worker
// thread holds N open-ended real-time runs of the steady scenario, without subscribers; over a
// window it counts the ticks its runs advanced and the CPU time the process spent (the pacer
// thread, the worker, everything), and reports ticks per CPU-second and CPU per tick. The same
// steps taken by one biped::Run in a loop, in this thread, are the physics alone: the difference
// is what pacing costs (waking, finding the due runs, handing them to the worker, locking, the
// run's bookkeeping). Counting CPU rather than wall-clock time keeps other tenants' load out of
// the figure (though not out of the caches).
//
//   bench_pacer [--runs 1,10,100,1000] [--seconds 5] [--warmup 1] [--repeat 3]

#include <sys/resource.h>

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "biped/model.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/server/config.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/metrics.hpp"

namespace {

struct Options {
  std::vector<int> runs = {1, 10, 100, 1000};
  double seconds = 5.0;
  double warmup = 1.0;
  int repeat = 3;
};

// CPU time, s, of the whole process (RUSAGE_SELF) or of the calling thread (RUSAGE_THREAD).
double cpu_seconds(int who = RUSAGE_SELF) {
  rusage u{};
  getrusage(who, &u);
  auto s = [](const timeval& t) { return static_cast<double>(t.tv_sec) + static_cast<double>(t.tv_usec) * 1e-6; };
  return s(u.ru_utime) + s(u.ru_stime);
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.size() % 2 == 1 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
}

struct Window {
  double ticks_per_cpu_s = 0.0;
  double cpu_cores = 0.0;      // CPU seconds per wall second
  double ticks_per_s = 0.0;    // over all runs, per wall second
};

// N paced runs in a Manager with one worker; `repeat` windows of `seconds` each.
std::vector<Window> paced(int n, const Options& o) {
  biped::server::Config config;
  config.workers = 1;
  config.sweep_threads = 1;
  config.demo_run = false;
  config.log_level = "warn";
  config.limits.max_runs = static_cast<std::uint32_t>(n) + 16;
  config.limits.max_runs_per_connection = static_cast<std::uint32_t>(n) + 16;
  biped::server::Metrics metrics;
  biped::server::Manager manager(config, metrics);
  manager.start();
  manager.attach_owner(1, "");
  for (int i = 0; i < n; ++i) {
    biped::v1::CreateRunRequest req;
    req.set_scenario("steady");
    req.set_duration_s(0.0);
    req.set_pacing(biped::v1::PACING_REALTIME);
    manager.create_run(req, 1);
  }
  std::this_thread::sleep_for(std::chrono::duration<double>(o.warmup));
  std::vector<Window> out;
  for (int rep = 0; rep < o.repeat; ++rep) {
    const std::uint64_t ticks0 = metrics.sim_ticks_total.load();
    const double cpu0 = cpu_seconds();
    const auto t0 = std::chrono::steady_clock::now();
    std::this_thread::sleep_for(std::chrono::duration<double>(o.seconds));
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const double cpu = cpu_seconds() - cpu0;
    const double ticks = static_cast<double>(metrics.sim_ticks_total.load() - ticks0);
    out.push_back({ticks / cpu, cpu / wall, ticks / wall});
  }
  manager.stop();
  return out;
}

// The physics alone: one run ticked in a loop in this thread, ticks per CPU-second.
double alone(double seconds) {
  auto model = std::make_shared<const biped::Model>();
  const biped::Scenario& sc = biped::find_scenario("steady");
  biped::RunConfig config = sc.config;
  config.duration = 0.0;
  biped::Run run(model, biped::make_run_spec(sc, config), {});
  const double cpu0 = cpu_seconds(RUSAGE_THREAD);
  long ticks = 0;
  while (cpu_seconds(RUSAGE_THREAD) - cpu0 < seconds) {
    for (int i = 0; i < 1000; ++i) run.tick();
    ticks += 1000;
  }
  return static_cast<double>(ticks) / (cpu_seconds(RUSAGE_THREAD) - cpu0);
}

Options parse(int argc, char** argv) {
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) throw std::runtime_error(a + " needs a value");
      return argv[++i];
    };
    if (a == "--runs") {
      o.runs.clear();
      std::stringstream list(next());
      for (std::string item; std::getline(list, item, ',');) {
        const int n = std::stoi(item);
        if (n < 1 || n > 5000) throw std::runtime_error("--runs takes counts from 1 to 5000");
        o.runs.push_back(n);
      }
      if (o.runs.empty()) throw std::runtime_error("--runs needs at least one count");
    } else if (a == "--seconds") {
      o.seconds = std::stod(next());
      if (!(o.seconds > 0.0)) throw std::runtime_error("--seconds must be positive");
    } else if (a == "--warmup") {
      o.warmup = std::stod(next());
      if (!(o.warmup >= 0.0)) throw std::runtime_error("--warmup must not be negative");
    } else if (a == "--repeat") {
      o.repeat = std::stoi(next());
      if (o.repeat < 1 || o.repeat > 100) throw std::runtime_error("--repeat is 1 to 100 windows");
    } else if (a == "--help" || a == "-h") {
      std::cout << "usage: bench_pacer [--runs 1,10,100,1000] [--seconds 5] [--warmup 1] [--repeat 3]\n";
      std::exit(0);
    } else {
      throw std::runtime_error("unknown option " + a);
    }
  }
  return o;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  try {
    o = parse(argc, argv);
  } catch (const std::exception& e) {
    std::cerr << "bench_pacer: " << e.what() << "\n";
    return 2;
  }
  spdlog::set_level(spdlog::level::warn);
  std::printf("%6s  %16s  %12s  %16s  %10s  %8s  %s\n", "runs", "ticks/CPU-s", "us/tick", "alone ticks/CPU-s",
              "overhead", "cores", "windows (ticks/CPU-s)");
  for (const int n : o.runs) {
    // the physics alone just before, so that a change in the machine's load between rows
    // does not show as overhead
    const double physics = alone(std::min(o.seconds, 2.0));
    const std::vector<Window> w = paced(n, o);
    std::vector<double> rate, cores;
    for (const Window& x : w) {
      rate.push_back(x.ticks_per_cpu_s);
      cores.push_back(x.cpu_cores);
    }
    const double r = median(rate);
    std::printf("%6d  %16.0f  %12.3f  %16.0f  %9.0f%%  %8.3f  [", n, r, 1e6 / r, physics, 100.0 * (physics / r - 1.0),
                median(cores));
    for (size_t i = 0; i < rate.size(); ++i) std::printf("%s%.0f", i == 0 ? "" : " ", rate[i]);
    std::printf("]\n");
    std::fflush(stdout);
  }
  std::printf("overhead: CPU per paced tick over the physics alone; medians of %d windows of %.1f s\n", o.repeat,
              o.seconds);
  return 0;
}
