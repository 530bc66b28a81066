// What a streamed frame costs to encode, per encoding: the hand-written JSON the server uses,
// protobuf's own JSON printer, nlohmann-json, and binary protobuf. Bytes per frame are reported
// as the counter "bytes".

#include <benchmark/benchmark.h>
#include <google/protobuf/util/json_util.h>
#include <nlohmann/json.hpp>

#include <memory>

#include "biped/scenario.hpp"
#include "biped/server/codec.hpp"
#include "biped/simulation.hpp"

namespace {

using biped::server::Encoding;

// A stance frame from a real run.
const biped::Frame& sample() {
  static const biped::Frame frame = [] {
    auto model = std::make_shared<const biped::Model>();
    biped::Simulation sim(model, biped::find_scenario("steady").config);
    for (int k = 1; k <= 3000; ++k) {
      sim.advance_to(k * 1e-3);
      if (k > 2000 && sim.frame().phase == biped::Phase::kStance) break;
    }
    return sim.frame();
  }();
  return frame;
}

void HandJson(benchmark::State& state) {
  std::size_t bytes = 0;
  for (auto _ : state) {
    const std::string body = biped::server::encode_frame_body(sample(), "r123", Encoding::kJson);
    const std::string m = biped::server::encode_frame_message(body, Encoding::kJson, "s456", 1234, 3);
    bytes = m.size();
    benchmark::DoNotOptimize(m.data());
  }
  state.counters["bytes"] = static_cast<double>(bytes);
}

void HandJsonPerReaderOnly(benchmark::State& state) {
  const std::string body = biped::server::encode_frame_body(sample(), "r123", Encoding::kJson);
  for (auto _ : state) {
    const std::string m = biped::server::encode_frame_message(body, Encoding::kJson, "s456", 1234, 3);
    benchmark::DoNotOptimize(m.data());
  }
}

void ProtobufJsonPrinter(benchmark::State& state) {
  std::size_t bytes = 0;
  for (auto _ : state) {
    biped::v1::ServerMessage m;
    biped::server::to_proto(sample(), "r123", *m.mutable_frame());
    m.mutable_frame()->set_subscription_id("s456");
    m.mutable_frame()->set_seq(1234);
    m.mutable_frame()->set_missed(3);
    std::string out;
    (void)google::protobuf::util::MessageToJsonString(m, &out);
    bytes = out.size();
    benchmark::DoNotOptimize(out.data());
  }
  state.counters["bytes"] = static_cast<double>(bytes);
}

void Nlohmann(benchmark::State& state) {
  std::size_t bytes = 0;
  const biped::Frame& f = sample();
  for (auto _ : state) {
    nlohmann::json j = {{"frame",
                         {{"subscriptionId", "s456"}, {"seq", 1234}, {"missed", 3}, {"runId", "r123"},
                          {"simTime", f.t}, {"cm", {{"x", f.cm.x()}, {"z", f.cm.y()}}},
                          {"cmVelocity", {{"x", f.cm_velocity.x()}, {"z", f.cm_velocity.y()}}},
                          {"grf", {{"x", f.grf.x()}, {"z", f.grf.y()}}},
                          {"stanceFoot", {{"x", f.foot[0].x()}, {"z", f.foot[0].y()}}},
                          {"phase", "PHASE_STANCE"}, {"stanceLeg", f.stance_leg},
                          {"hip", {{"x", f.hip.x()}, {"z", f.hip.y()}}}, {"pitch", f.pitch},
                          {"legAngle", {f.leg_angle[0], f.leg_angle[1]}},
                          {"legLength", {f.leg_length[0], f.leg_length[1]}}, {"eri", f.eri}, {"steps", f.steps}}}};
    const std::string out = j.dump();
    bytes = out.size();
    benchmark::DoNotOptimize(out.data());
  }
  state.counters["bytes"] = static_cast<double>(bytes);
}

void Binary(benchmark::State& state) {
  std::size_t bytes = 0;
  for (auto _ : state) {
    const std::string body = biped::server::encode_frame_body(sample(), "r123", Encoding::kBinary);
    const std::string m = biped::server::encode_frame_message(body, Encoding::kBinary, "s456", 1234, 3);
    bytes = m.size();
    benchmark::DoNotOptimize(m.data());
  }
  state.counters["bytes"] = static_cast<double>(bytes);
}

BENCHMARK(HandJson);
BENCHMARK(HandJsonPerReaderOnly);
BENCHMARK(ProtobufJsonPrinter);
BENCHMARK(Nlohmann);
BENCHMARK(Binary);

}  // namespace

BENCHMARK_MAIN();
