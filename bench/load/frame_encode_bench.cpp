// What a streamed frame costs to encode, per encoding: the hand-written JSON the server uses,
// protobuf's own JSON printer, nlohmann-json, and binary protobuf; and what a step event (a
// touchdown with its step metrics) costs in the server's JSON writer, protobuf's printer and
// binary; and the binary frame body written by hand against through a v1::Frame message. Bytes
// per message are reported as the counter "bytes".

#include <benchmark/benchmark.h>
#include <google/protobuf/util/json_util.h>
#include <nlohmann/json.hpp>

#include <memory>

#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/server/codec.hpp"
#include "biped/simulation.hpp"

namespace {

using biped::server::Encoding;

// A stance frame from a real run.
const biped::Frame& sample() {
  static const biped::Frame frame = [] {
    auto model = std::make_shared<const biped::Model>();
    const biped::Scenario& sc = biped::find_scenario("steady");
    biped::Run run(model, biped::make_run_spec(sc, sc.config));
    while (run.tick() && run.tick_index() < 3000) {
      if (run.tick_index() > 2000 && run.frame().phase == biped::Phase::kStance) break;
    }
    return run.frame();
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

// The shared binary body alone: written by hand (what the server sends) against building the
// v1::Frame message and serializing it (the same bytes).
void BinaryBody(benchmark::State& state) {
  for (auto _ : state) {
    const std::string body = biped::server::encode_frame_body(sample(), "r123", Encoding::kBinary);
    benchmark::DoNotOptimize(body.data());
  }
}

void BinaryBodyThroughProtobuf(benchmark::State& state) {
  for (auto _ : state) {
    biped::v1::Frame m;
    biped::server::to_proto(sample(), "r123", m);
    const std::string body = m.SerializeAsString();
    benchmark::DoNotOptimize(body.data());
  }
}

// A touchdown event with its step metrics, as a subscriber receives it.
biped::v1::ServerMessage touchdown_event() {
  auto model = std::make_shared<const biped::Model>();
  const biped::Scenario& sc = biped::find_scenario("steady");
  biped::Run run(model, biped::make_run_spec(sc, sc.config));
  biped::v1::ServerMessage m;
  while (!m.has_event() && run.tick() && run.tick_index() <= 3000) {
    const long k = run.tick_index();
    for (const biped::Event& ev_core : run.events()) {
      const biped::Event* e = &ev_core;
      if (e->type != biped::EventType::kTouchdown || k < 1000) continue;
      auto* ev = m.mutable_event();
      ev->set_subscription_id("s456");
      ev->set_run_id("r123");
      ev->set_type(biped::v1::EVENT_TYPE_TOUCHDOWN);
      ev->set_sim_time(e->t);
      ev->set_leg(e->leg);
      // every step metric with a value of full precision, as a real step has
      auto* step = ev->mutable_step();
      const auto* d = step->GetDescriptor();
      const auto* r = step->GetReflection();
      for (int i = 0; i < d->field_count(); ++i) {
        const auto* f = d->field(i);
        if (f->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_DOUBLE) {
          r->SetDouble(step, f, e->t * (1.0 + 0.1234567 * i));
        } else if (f->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_INT32) {
          r->SetInt32(step, f, 4 + i);
        }
      }
    }
  }
  return m;
}

// Encodes the touchdown event with `encode` in every iteration; reports its bytes.
template <class Encode>
void event_bench(benchmark::State& state, Encode encode) {
  const auto m = touchdown_event();
  std::size_t bytes = 0;
  for (auto _ : state) {
    const std::string out = encode(m);
    bytes = out.size();
    benchmark::DoNotOptimize(out.data());
  }
  state.counters["bytes"] = static_cast<double>(bytes);
}

void EventServerJson(benchmark::State& state) {
  event_bench(state, [](const auto& m) { return biped::server::encode(m, Encoding::kJson); });
}

void EventProtobufJsonPrinter(benchmark::State& state) {
  event_bench(state, [](const auto& m) {
    std::string out;
    (void)google::protobuf::util::MessageToJsonString(m, &out);
    return out;
  });
}

void EventBinary(benchmark::State& state) {
  event_bench(state, [](const auto& m) { return biped::server::encode(m, Encoding::kBinary); });
}

BENCHMARK(HandJson);
BENCHMARK(HandJsonPerReaderOnly);
BENCHMARK(ProtobufJsonPrinter);
BENCHMARK(Nlohmann);
BENCHMARK(Binary);
BENCHMARK(BinaryBody);
BENCHMARK(BinaryBodyThroughProtobuf);
BENCHMARK(EventServerJson);
BENCHMARK(EventProtobufJsonPrinter);
BENCHMARK(EventBinary);

}  // namespace

BENCHMARK_MAIN();
