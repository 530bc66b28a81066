// What recording a run (--data-dir) costs per 1 ms tick: the steady run stepped alone, with
// its frame taken each tick, and with the frame recorded to a file as the server does (rows
// batched 100 to a record, step records flushed at once); and the checksum's throughput.
//
//   build/bench/load/bench_recording --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
// The file goes to $BIPED_BENCH_DIR (default: the temporary directory).

#include <benchmark/benchmark.h>

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <memory>

#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/server/recording.hpp"
#include "biped/simulation.hpp"

namespace {

namespace rec = biped::server::recording;
constexpr double kDuration = 20.0;

std::shared_ptr<const biped::Model> model() {
  static const auto m = std::make_shared<const biped::Model>();
  return m;
}

biped::RunConfig steady() {
  biped::RunConfig c = biped::find_scenario("steady").config;
  c.duration = kDuration;
  return c;
}

std::filesystem::path bench_file() {
  const char* dir = std::getenv("BIPED_BENCH_DIR");
  return std::filesystem::path(dir != nullptr ? dir : std::filesystem::temp_directory_path().c_str()) /
         ("bench-recording-" + std::to_string(::getpid()) + ".bipedrun");
}

enum class Mode { kStep, kFrame, kRecord };

void run(benchmark::State& state, Mode mode) {
  long ticks = 0;
  std::uint64_t bytes = 0;
  const auto file = bench_file();
  for (auto _ : state) {
    biped::Run run(model(), {"steady", steady(), {}});
    std::unique_ptr<rec::Writer> w;
    if (mode == Mode::kRecord) {
      std::filesystem::remove(file);
      w = std::make_unique<rec::Writer>(file, nlohmann::json{{"run_id", "r1"}}, run.frame(), 0);
    }
    while (run.tick()) {
      const long k = run.tick_index();
      if (mode == Mode::kFrame) {
        const biped::Frame f = run.frame();
        benchmark::DoNotOptimize(rec::Row::from(f, run.landing_leg()));
      } else if (mode == Mode::kRecord) {
        w->row(run.frame(), run.landing_leg());
        bool stepped = false;
        for (const biped::Event& e : run.events()) {
          if (e.type == biped::EventType::kTouchdown || e.type == biped::EventType::kLiftoff ||
              e.type == biped::EventType::kStepComplete) {
            w->step(biped::to_string(e.type), k, e.t, e.step);
            stepped = true;
          }
        }
        if (stepped) w->flush();
      }
      ++ticks;
    }
    if (w) {
      w->end({{"status", "RUN_STATUS_FINISHED"}});
      w.reset();
      bytes += std::filesystem::file_size(file);
    }
  }
  std::filesystem::remove(file);
  // wall seconds per tick (printed with an SI prefix: 1.2u is 1.2 µs)
  state.counters["s_per_tick"] =
      benchmark::Counter(static_cast<double>(ticks), benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
  if (bytes > 0) state.counters["bytes_per_tick"] = static_cast<double>(bytes) / static_cast<double>(ticks);
}

void BM_StepOnly(benchmark::State& state) { run(state, Mode::kStep); }
void BM_StepAndFrame(benchmark::State& state) { run(state, Mode::kFrame); }
void BM_StepAndRecord(benchmark::State& state) { run(state, Mode::kRecord); }

// a trajectory record's checksum: the processor's instruction, and the tables
template <std::uint32_t (*Crc)(std::string_view, std::uint32_t)>
void BM_Crc32c(benchmark::State& state) {
  const std::string batch(rec::kRowsPerRecord * sizeof(double) * rec::Row::kFields, 'x');
  for (auto _ : state) benchmark::DoNotOptimize(Crc(batch, 0));
  state.SetBytesProcessed(static_cast<std::int64_t>(state.iterations()) * static_cast<std::int64_t>(batch.size()));
}

BENCHMARK(BM_StepOnly)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_StepAndFrame)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_StepAndRecord)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Crc32c<rec::crc32c>);
BENCHMARK(BM_Crc32c<rec::crc32c_portable>);

}  // namespace

BENCHMARK_MAIN();
