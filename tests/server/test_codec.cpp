// The codec on its own: the hand-written frame encodings are the protobuf mapping, every message
// type round-trips in both encodings, and each kind of bad input gets its own error code.

#include <gtest/gtest.h>
#include <google/protobuf/util/json_util.h>
#include <google/protobuf/util/message_differencer.h>

#include <cmath>
#include <limits>
#include <memory>

#include "biped/scenario.hpp"
#include "biped/server/codec.hpp"
#include "biped/simulation.hpp"
#include "wire_bytes.hpp"

namespace biped::server {
namespace {

namespace pb = google::protobuf;
using test::field_bytes;
using test::varint_bytes;

// Frames from a real run, in flight and in stance.
std::vector<Frame> sample_frames() {
  auto model = std::make_shared<const Model>();
  RunConfig config = find_scenario("steady").config;
  config.duration = 2.0;
  Simulation sim(model, config);
  std::vector<Frame> out;
  out.push_back(sim.frame());
  for (int k = 1; k <= 2000; ++k) {
    sim.advance_to(k * 1e-3);
    if (k % 37 == 0) out.push_back(sim.frame());
    if (sim.done()) break;
  }
  // and the articulated model's, with its knees
  config.model = ModelKind::kArticulated;
  config.control.length_kp = 20000.0;
  config.control.length_kd = 600.0;
  config.control.touchdown_length = 0.78;
  Simulation articulated(model, config);
  for (int k = 1; k <= 2000; ++k) {
    articulated.advance_to(k * 1e-3);
    if (k % 37 == 0) out.push_back(articulated.frame());
    if (articulated.done()) break;
  }
  return out;
}

v1::ServerMessage expected_frame(const Frame& f, const std::string& sub, std::uint32_t seq, std::uint32_t missed) {
  v1::ServerMessage m;
  to_proto(f, "r42", *m.mutable_frame());
  m.mutable_frame()->set_subscription_id(sub);
  m.mutable_frame()->set_seq(seq);
  m.mutable_frame()->set_missed(missed);
  return m;
}

TEST(FrameEncoding, HandWrittenJsonIsTheProtobufMapping) {
  int stance = 0, flight = 0;
  for (const Frame& f : sample_frames()) {
    (f.phase == Phase::kStance ? stance : flight)++;
    for (std::uint32_t seq : {0u, 7u, 123456u}) {
      const std::string body = encode_frame_body(f, "r42", Encoding::kJson);
      const std::string json = encode_frame_message(body, Encoding::kJson, "s9", seq, seq / 7);
      v1::ServerMessage parsed;
      const auto status = pb::util::JsonStringToMessage(json, &parsed);
      ASSERT_TRUE(status.ok()) << status.ToString() << "\n" << json;
      const v1::ServerMessage want = expected_frame(f, "s9", seq, seq / 7);
      EXPECT_TRUE(pb::util::MessageDifferencer::Equals(parsed, want)) << json;
      // and protobuf's own printer gives a message that parses to the same
      std::string printed;
      ASSERT_TRUE(pb::util::MessageToJsonString(want, &printed).ok());
      v1::ServerMessage reparsed;
      ASSERT_TRUE(pb::util::JsonStringToMessage(printed, &reparsed).ok());
      EXPECT_TRUE(pb::util::MessageDifferencer::Equals(parsed, reparsed));
    }
  }
  EXPECT_GT(stance, 0);
  EXPECT_GT(flight, 0);
}

TEST(FrameEncoding, KneesOnlyForAModelWithKnees) {
  int with = 0, without = 0;
  for (const Frame& f : sample_frames()) {
    v1::Frame m;
    to_proto(f, "r42", m);
    const std::string json = encode_frame_body(f, "r42", Encoding::kJson);
    if (f.has_knees) {
      ++with;
      ASSERT_EQ(m.knee_size(), 2);
      for (int leg = 0; leg < 2; ++leg) {
        EXPECT_EQ(m.knee(leg).x(), f.knee[leg].x());
        EXPECT_EQ(m.knee(leg).z(), f.knee[leg].y());
      }
      EXPECT_NE(json.find("\"knee\":[{"), std::string::npos) << json;
    } else {
      ++without;
      EXPECT_EQ(m.knee_size(), 0);
      EXPECT_EQ(json.find("knee"), std::string::npos) << json;
    }
  }
  EXPECT_GT(with, 0);
  EXPECT_GT(without, 0);
}

TEST(FrameEncoding, SplicedBinaryIsTheProtobufMessage) {
  struct Reader {
    std::string sub;
    std::uint32_t seq, missed;
  };
  // zeros left out, one- to five-byte varints, an id long enough for a two-byte length
  const std::vector<Reader> readers = {{"s12345", 300, 2}, {"s1", 0, 0}, {"s7", 1, 0}, {"s8", 0, 127},
                                       {"s9", 0xffffffffu, 0xffffffffu}, {std::string(200, 's'), 128, 16384}};
  for (const Frame& f : sample_frames()) {
    const std::string body = encode_frame_body(f, "r42", Encoding::kBinary);
    for (const Reader& r : readers) {
      const std::string bytes = encode_frame_message(body, Encoding::kBinary, r.sub, r.seq, r.missed);
      v1::ServerMessage parsed;
      ASSERT_TRUE(parsed.ParseFromString(bytes));
      EXPECT_TRUE(pb::util::MessageDifferencer::Equals(parsed, expected_frame(f, r.sub, r.seq, r.missed)));
      // the fields of the message ahead of the body are protobuf's own bytes too
      v1::ServerMessage head;
      head.mutable_frame()->set_subscription_id(r.sub);
      head.mutable_frame()->set_seq(r.seq);
      head.mutable_frame()->set_missed(r.missed);
      const std::string head_bytes = head.frame().SerializeAsString();
      EXPECT_EQ(bytes.substr(bytes.size() - body.size() - head_bytes.size(), head_bytes.size()), head_bytes);
      EXPECT_EQ(bytes.substr(bytes.size() - body.size()), body);
    }
  }
}

// The binary body is written by hand: byte for byte what protobuf serializes of to_proto's
// message, for frames of real runs and for the values at the edges of proto3's rules (zeros left
// out, -0.0 kept, NaN and infinities, negative int32s as ten-byte varints, empty run id).
TEST(FrameEncoding, HandWrittenBinaryIsWhatProtobufSerializes) {
  auto protobufs = [](const Frame& f, std::string_view run_id) {
    v1::Frame m;
    to_proto(f, run_id, m);
    return m.SerializeAsString();
  };
  std::vector<Frame> frames = sample_frames();
  Frame zero;  // everything zero: flight, no stance leg, no knees
  frames.push_back(zero);
  Frame edges = frames[frames.size() / 2];
  edges.t = -0.0;
  edges.cm = Vec2(0.0, -0.0);
  edges.cm_velocity = Vec2(std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity());
  edges.grf = Vec2(-std::numeric_limits<double>::infinity(), std::numeric_limits<double>::denorm_min());
  edges.pitch = -1e-300;
  edges.eri = std::numeric_limits<double>::max();
  edges.leg_angle[0] = 0.0;
  edges.leg_length[1] = -0.0;
  edges.steps = std::numeric_limits<int>::max();
  edges.slide = -1;
  edges.stance_leg = -1;
  frames.push_back(edges);
  edges.stance_leg = 1;
  edges.phase = Phase::kStance;
  edges.has_knees = true;
  edges.knee[0] = Vec2::Zero();
  edges.knee[1] = Vec2(-0.0, 1.0);
  frames.push_back(edges);
  int with_knees = 0;
  for (const Frame& f : frames) {
    with_knees += f.has_knees ? 1 : 0;
    for (const std::string_view run_id : {std::string_view("r42"), std::string_view(""),
                                          std::string_view("r1234567890123456789")}) {
      const std::string body = encode_frame_body(f, run_id, Encoding::kBinary);
      ASSERT_EQ(body, protobufs(f, run_id)) << "t = " << f.t << ", run id '" << run_id << "'";
    }
  }
  EXPECT_GT(with_knees, 1);
}

TEST(FrameEncoding, NonFiniteValuesUseTheJsonMappingsStrings) {
  Frame f;
  f.t = 1.0;
  f.pitch = std::nan("");
  f.eri = INFINITY;
  const std::string json =
      encode_frame_message(encode_frame_body(f, "r1", Encoding::kJson), Encoding::kJson, "s1", 1, 0);
  EXPECT_NE(json.find("\"pitch\":\"NaN\""), std::string::npos) << json;
  v1::ServerMessage parsed;
  ASSERT_TRUE(pb::util::JsonStringToMessage(json, &parsed).ok()) << json;
  EXPECT_TRUE(std::isnan(parsed.frame().pitch()));
  EXPECT_TRUE(std::isinf(parsed.frame().eri()));
}

// Sets every field of `m` to a non-default value (recursively, two of each repeated field).
void fill(pb::Message& m, int depth) {
  const pb::Descriptor* d = m.GetDescriptor();
  const pb::Reflection* r = m.GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const pb::FieldDescriptor* f = d->field(i);
    const int n = f->is_repeated() ? 2 : 1;
    for (int k = 0; k < n; ++k) {
      const double x = 1.25 + i + k;
      switch (f->cpp_type()) {
        case pb::FieldDescriptor::CPPTYPE_DOUBLE:
          f->is_repeated() ? r->AddDouble(&m, f, x) : r->SetDouble(&m, f, x);
          break;
        case pb::FieldDescriptor::CPPTYPE_FLOAT:
          f->is_repeated() ? r->AddFloat(&m, f, static_cast<float>(x)) : r->SetFloat(&m, f, static_cast<float>(x));
          break;
        case pb::FieldDescriptor::CPPTYPE_INT32:
          f->is_repeated() ? r->AddInt32(&m, f, -3 - i) : r->SetInt32(&m, f, -3 - i);
          break;
        case pb::FieldDescriptor::CPPTYPE_UINT32:
          f->is_repeated() ? r->AddUInt32(&m, f, 5u + static_cast<unsigned>(i)) : r->SetUInt32(&m, f, 5u + static_cast<unsigned>(i));
          break;
        case pb::FieldDescriptor::CPPTYPE_INT64:
          f->is_repeated() ? r->AddInt64(&m, f, 1LL << 40) : r->SetInt64(&m, f, 1LL << 40);
          break;
        case pb::FieldDescriptor::CPPTYPE_UINT64:
          f->is_repeated() ? r->AddUInt64(&m, f, 1ULL << 41) : r->SetUInt64(&m, f, 1ULL << 41);
          break;
        case pb::FieldDescriptor::CPPTYPE_BOOL:
          f->is_repeated() ? r->AddBool(&m, f, true) : r->SetBool(&m, f, true);
          break;
        case pb::FieldDescriptor::CPPTYPE_STRING:
          f->is_repeated() ? r->AddString(&m, f, "t\"x" + std::to_string(i)) : r->SetString(&m, f, "t\"x" + std::to_string(i));
          break;
        case pb::FieldDescriptor::CPPTYPE_ENUM: {
          const auto* v = f->enum_type()->value(f->enum_type()->value_count() - 1);
          f->is_repeated() ? r->AddEnum(&m, f, v) : r->SetEnum(&m, f, v);
          break;
        }
        case pb::FieldDescriptor::CPPTYPE_MESSAGE:
          if (depth > 0) fill(f->is_repeated() ? *r->AddMessage(&m, f) : *r->MutableMessage(&m, f), depth - 1);
          break;
      }
    }
  }
}

// For each body of an envelope's oneof, a filled message of that kind.
template <typename Envelope>
void round_trip_every_body() {
  const pb::Descriptor* d = Envelope::descriptor();
  const pb::OneofDescriptor* body = d->FindOneofByName("body");
  ASSERT_NE(body, nullptr);
  for (int i = 0; i < body->field_count(); ++i) {
    Envelope m;
    m.set_request_id("req-" + std::to_string(i));
    fill(*m.GetReflection()->MutableMessage(&m, body->field(i)), 3);
    for (Encoding enc : {Encoding::kJson, Encoding::kBinary}) {
      const std::string bytes = encode(m, enc);
      Envelope back;
      std::string error;
      ASSERT_TRUE(decode(bytes, enc, back, &error)) << body->field(i)->name() << ": " << error;
      EXPECT_TRUE(pb::util::MessageDifferencer::Equals(m, back)) << body->field(i)->name();
    }
  }
}

// The reflective JSON writer against protobuf's own printer: for every body of both envelopes,
// filled and empty, both texts parse to the same message.
template <typename Envelope>
void reflective_json_matches_protobuf() {
  const pb::OneofDescriptor* body = Envelope::descriptor()->FindOneofByName("body");
  ASSERT_NE(body, nullptr);
  for (int i = 0; i < body->field_count(); ++i) {
    for (int depth : {0, 3}) {
      Envelope m;
      m.set_request_id("req-" + std::to_string(i));
      pb::Message* inner = m.GetReflection()->MutableMessage(&m, body->field(i));
      if (depth > 0) fill(*inner, depth);
      std::string theirs;
      ASSERT_TRUE(pb::util::MessageToJsonString(m, &theirs).ok());
      const std::string ours = encode_json_by_reflection(m);
      Envelope a, b;
      ASSERT_TRUE(pb::util::JsonStringToMessage(ours, &a).ok()) << ours;
      ASSERT_TRUE(pb::util::JsonStringToMessage(theirs, &b).ok()) << theirs;
      EXPECT_TRUE(pb::util::MessageDifferencer::Equals(a, m)) << ours;
      EXPECT_TRUE(pb::util::MessageDifferencer::Equals(a, b)) << ours << "\n" << theirs;
    }
  }
}

TEST(Schema, ReflectiveJsonIsTheProtobufMappingForEveryMessage) {
  reflective_json_matches_protobuf<v1::ClientMessage>();
  reflective_json_matches_protobuf<v1::ServerMessage>();
}

TEST(Schema, ReflectiveJsonEscapesStringsAndSpellsNonFiniteNumbers) {
  v1::ServerMessage m;
  const char request_id[] = "q\"\\\n\r\t\b\f\x01\x1f <>&/ \xc3\xa9 \xe2\x82\xac";
  m.set_request_id(std::string(request_id, sizeof request_id - 1));
  v1::Event* e = m.mutable_event();
  e->set_sim_time(std::numeric_limits<double>::quiet_NaN());
  e->set_value(-std::numeric_limits<double>::infinity());
  e->mutable_step()->set_eri(std::numeric_limits<double>::infinity());
  e->mutable_step()->set_eta(-0.0);
  e->mutable_step()->set_vx_i(5e-324);
  e->mutable_step()->set_vz_i(1.7976931348623157e308);
  e->set_type(v1::EVENT_TYPE_TOUCHDOWN);
  e->set_leg(-1);
  const std::string ours = encode_json_by_reflection(m);
  EXPECT_NE(ours.find("\"simTime\":\"NaN\""), std::string::npos) << ours;
  EXPECT_NE(ours.find("\"value\":\"-Infinity\""), std::string::npos) << ours;
  EXPECT_NE(ours.find("\"type\":\"EVENT_TYPE_TOUCHDOWN\""), std::string::npos) << ours;
  v1::ServerMessage back;
  ASSERT_TRUE(pb::util::JsonStringToMessage(ours, &back).ok()) << ours;
  EXPECT_EQ(back.request_id(), m.request_id());
  EXPECT_TRUE(std::isnan(back.event().sim_time()));
  EXPECT_EQ(back.event().value(), -std::numeric_limits<double>::infinity());
  EXPECT_EQ(back.event().step().eri(), std::numeric_limits<double>::infinity());
  EXPECT_EQ(back.event().step().eta(), 0.0);
  std::string theirs;
  ASSERT_TRUE(pb::util::MessageToJsonString(m, &theirs).ok());
  v1::ServerMessage via_protobuf;
  ASSERT_TRUE(pb::util::JsonStringToMessage(theirs, &via_protobuf).ok());
  EXPECT_EQ(via_protobuf.request_id(), back.request_id());
  EXPECT_EQ(via_protobuf.event().step().vx_i(), back.event().step().vx_i());
  EXPECT_EQ(back.event().step().vx_i(), 5e-324);
  EXPECT_EQ(back.event().step().vz_i(), 1.7976931348623157e308);
  EXPECT_EQ(back.event().leg(), -1);
}

TEST(Schema, EveryClientMessageRoundTripsInBothEncodings) { round_trip_every_body<v1::ClientMessage>(); }
TEST(Schema, EveryServerMessageRoundTripsInBothEncodings) { round_trip_every_body<v1::ServerMessage>(); }

struct BadInput {
  std::string data;
  Encoding encoding;
  std::string code;
  std::string field;
};

std::string binary_with_nan() {
  v1::ClientMessage m;
  m.set_request_id("n");
  m.mutable_subscribe()->set_run_id("r1");
  m.mutable_subscribe()->set_max_rate_hz(std::nan(""));
  return m.SerializeAsString();
}

std::string binary_with_unknown(bool nested) {
  v1::ClientMessage m;
  m.set_request_id("u");
  m.mutable_get_run()->set_run_id("r1");
  std::string bytes = m.SerializeAsString();
  if (!nested) return bytes + std::string("\xa0\x06\x01", 3);  // field 100, varint 1
  v1::GetRunRequest inner;
  inner.set_run_id("r1");
  std::string body = inner.SerializeAsString() + std::string("\xa0\x06\x01", 3);
  v1::ClientMessage outer;
  outer.set_request_id("u");
  return outer.SerializeAsString() + std::string("\x2a", 1) + static_cast<char>(body.size()) + body;
}

TEST(Decode, EachBadInputGetsItsOwnError) {
  const std::vector<BadInput> cases = {
      {"{\"requestId\":\"1\",", Encoding::kJson, "malformed_json", ""},
      {"not json", Encoding::kJson, "malformed_json", ""},
      {"[1,2]", Encoding::kJson, "wrong_type", ""},
      {"{\"requestId\":\"1\",\"launchRocket\":{}}", Encoding::kJson, "unknown_message", "launchRocket"},
      {"{\"requestId\":\"1\",\"createRun\":{\"bogus\":1}}", Encoding::kJson, "unknown_field", "createRun.bogus"},
      {"{\"requestId\":\"1\",\"createRun\":{\"params\":[{\"key\":\"eta\",\"nmber\":1}]}}", Encoding::kJson,
       "unknown_field", "createRun.params[0].nmber"},
      {"{\"requestId\":\"1\",\"createRun\":{\"durationS\":\"ten\"}}", Encoding::kJson, "wrong_type", "createRun.durationS"},
      {"{\"requestId\":\"1\",\"createRun\":{\"durationS\":true}}", Encoding::kJson, "wrong_type", "createRun.durationS"},
      {"{\"requestId\":\"1\",\"createRun\":{\"scenario\":7}}", Encoding::kJson, "wrong_type", "createRun.scenario"},
      {"{\"requestId\":\"1\",\"createRun\":{\"params\":{\"key\":\"eta\"}}}", Encoding::kJson, "wrong_type", "createRun.params"},
      {"{\"requestId\":\"1\",\"controlRun\":{\"steps\":1.5}}", Encoding::kJson, "wrong_type", "controlRun.steps"},
      {"{\"requestId\":\"1\",\"subscribe\":{\"maxRateHz\":\"NaN\"}}", Encoding::kJson, "invalid_value", "subscribe.maxRateHz"},
      {"{\"requestId\":\"1\",\"subscribe\":{\"maxRateHz\":\"-Infinity\"}}", Encoding::kJson, "invalid_value", "subscribe.maxRateHz"},
      {"{\"requestId\":\"1\",\"subscribe\":{\"maxRateHz\":1e999}}", Encoding::kJson, "invalid_value", "subscribe.maxRateHz"},
      {"{\"requestId\":\"1\",\"createRun\":{\"pacing\":\"PACING_WARP\"}}", Encoding::kJson, "invalid_value", "createRun.pacing"},
      {"{\"requestId\":\"1\",\"hello\":{},\"listRuns\":{}}", Encoding::kJson, "invalid_message", "listRuns"},
      {"{\"requestId\":\"1\"}", Encoding::kJson, "missing_body", ""},
      {std::string("\xff\xff\xff", 3), Encoding::kBinary, "malformed_protobuf", ""},
      {binary_with_nan(), Encoding::kBinary, "invalid_value", "subscribe.maxRateHz"},
      {binary_with_unknown(false), Encoding::kBinary, "unknown_message", "#100"},
      {binary_with_unknown(true), Encoding::kBinary, "unknown_field", "getRun.#100"},
  };
  for (const BadInput& c : cases) {
    v1::ClientMessage out;
    CodecError err;
    std::string request_id;
    EXPECT_FALSE(decode_client(c.data, c.encoding, out, err, request_id)) << c.data;
    EXPECT_EQ(err.code, c.code) << c.data << " -> " << err.message;
    EXPECT_EQ(err.field, c.field) << c.data << " -> " << err.message;
    EXPECT_FALSE(err.message.empty());
  }
}

TEST(Decode, ANumberBeyondADoubleNamesItsField) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {R"({"requestId":"a","createRun":{"durationS":1e400}})", "createRun.durationS"},
      {R"({"requestId":"a","createRun":{"durationS":-1e400}})", "createRun.durationS"},
      {R"({"requestId":"a","createRun":{"params":[{"key":"stance_force","number":1e400}]}})",
       "createRun.params[0].number"},
      {R"({"requestId":"a","createRun":{"params":[{"key":"eta","number":0.9},{"key":"stance_force","number":1e400}]}})",
       "createRun.params[1].number"},
      {R"({"requestId":"a","setParams":{"runId":"r1","params":[{"key":"eta","text":"x"},{"number":1e400}]}})",
       "setParams.params[1].number"},
      {R"(1e400)", ""},
  };
  for (const auto& [text, field] : cases) {
    v1::ClientMessage out;
    CodecError err;
    std::string request_id;
    EXPECT_FALSE(decode_client(text, Encoding::kJson, out, err, request_id)) << text;
    EXPECT_EQ(err.code, "invalid_value") << text;
    EXPECT_EQ(err.field, field) << text;
    EXPECT_NE(err.message.find("beyond the range of a double"), std::string::npos) << err.message;
    EXPECT_EQ(err.message.find("json.exception"), std::string::npos) << err.message;
    if (!field.empty()) {
      EXPECT_EQ(err.message.rfind(field + ": ", 0), 0u) << err.message;
      EXPECT_EQ(request_id, "a");
    }
  }
  // the array positions name a repeated key as well
  v1::ClientMessage out;
  CodecError err;
  std::string request_id;
  EXPECT_FALSE(decode_client(R"({"requestId":"a","createRun":{"params":[{"key":"eta","number":1},{"key":"x","key":"y"}]}})",
                             Encoding::kJson, out, err, request_id));
  EXPECT_EQ(err.code, "duplicate_key");
  EXPECT_EQ(err.field, "createRun.params[1].key");
}

// ClientMessage{request_id "b", control_run{run_id "r1", then `inner_extra`}}.
std::string control_run_bytes(const std::string& inner_extra) {
  v1::ControlRunRequest c;
  c.set_run_id("r1");
  v1::ClientMessage m;
  m.set_request_id("b");
  return m.SerializeAsString() + field_bytes(6, c.SerializeAsString() + inner_extra);
}

// What protobuf's parser takes and JSON refuses is refused in binary too, with JSON's code and
// field: two bodies, a field twice, a varint beyond its 32-bit field, two members of a oneof.
TEST(Decode, BinaryRefusesWhatJsonRefusesWithTheSameCodeAndField) {
  v1::ClientMessage hello_only, list_only;
  hello_only.set_request_id("b");
  hello_only.mutable_hello()->set_client_name("x");
  list_only.mutable_list_runs();
  v1::ClientMessage create_only;
  create_only.mutable_create_run()->set_duration_s(2.0);
  v1::ClientMessage id_only;
  id_only.set_request_id("b");
  v1::ParamValue both;
  both.set_key("eta");
  both.set_number(0.9);
  const std::string text_field = field_bytes(3, "x");  // ParamValue.text after its number
  const std::string param = both.SerializeAsString() + text_field;
  struct Pair {
    std::string binary, json, code, field;
  };
  const std::vector<Pair> cases = {
      {hello_only.SerializeAsString() + list_only.SerializeAsString(),
       R"({"requestId":"b","hello":{"clientName":"x"},"listRuns":{}})", "invalid_message", "listRuns"},
      {control_run_bytes(varint_bytes(2, v1::CONTROL_ACTION_STEP) + varint_bytes(3, (1ULL << 32) + 5)),
       R"({"requestId":"b","controlRun":{"runId":"r1","action":"CONTROL_ACTION_STEP","steps":4294967301}})",
       "invalid_value", "controlRun.steps"},
      {control_run_bytes(varint_bytes(2, v1::CONTROL_ACTION_STEP) + varint_bytes(3, ~0ULL)),
       R"({"requestId":"b","controlRun":{"runId":"r1","action":"CONTROL_ACTION_STEP","steps":-1}})",
       "invalid_value", "controlRun.steps"},
      {control_run_bytes(varint_bytes(2, (1ULL << 32) + 5)),
       R"({"requestId":"b","controlRun":{"runId":"r1","action":4294967301}})", "invalid_value",
       "controlRun.action"},
      {create_only.SerializeAsString() + create_only.SerializeAsString(),
       R"({"createRun":{"durationS":2},"createRun":{"durationS":2}})", "duplicate_key", "createRun"},
      {field_bytes(3, create_only.create_run().SerializeAsString() + create_only.create_run().SerializeAsString()),
       R"({"createRun":{"durationS":2,"durationS":2}})", "duplicate_key", "createRun.durationS"},
      {id_only.SerializeAsString() + field_bytes(3, field_bytes(2, both.SerializeAsString()) + field_bytes(2, param)),
       R"({"requestId":"b","createRun":{"params":[{"key":"eta","number":0.9},{"key":"eta","number":0.9,"text":"x"}]}})",
       "invalid_message", "createRun.params[1].text"},
  };
  for (const Pair& c : cases) {
    // protobuf's own parser takes every one of them
    v1::ClientMessage parsed;
    ASSERT_TRUE(parsed.ParseFromString(c.binary)) << c.json;
    for (const auto& [bytes, enc] : {std::pair{c.binary, Encoding::kBinary}, std::pair{c.json, Encoding::kJson}}) {
      v1::ClientMessage out;
      CodecError err;
      std::string request_id;
      const char* name = enc == Encoding::kBinary ? "binary" : "JSON";
      EXPECT_FALSE(decode_client(bytes, enc, out, err, request_id)) << name << " " << c.json;
      EXPECT_EQ(err.code, c.code) << name << " " << c.json << " -> " << err.message;
      EXPECT_EQ(err.field, c.field) << name << " " << c.json << " -> " << err.message;
      EXPECT_NE(err.message.find(c.field.substr(c.field.rfind('.') + 1)), std::string::npos)
          << name << ": " << err.message;
    }
  }
}

v1::ClientMessage control_step() {
  v1::ClientMessage m;
  m.set_request_id("c");
  m.mutable_control_run()->set_run_id("r1");
  m.mutable_control_run()->set_action(v1::CONTROL_ACTION_STEP);
  return m;
}

TEST(Decode, BinaryTakesWhatProtobufWritesAndNamesWhatItDoesNotKnow) {
  // every body, every field set (two of each repeated one), in both encodings
  const pb::OneofDescriptor* body = v1::ClientMessage::descriptor()->FindOneofByName("body");
  for (int i = 0; i < body->field_count(); ++i) {
    v1::ClientMessage filled;
    filled.set_request_id("f");
    fill(*filled.GetReflection()->MutableMessage(&filled, body->field(i)), 3);
    for (Encoding enc : {Encoding::kJson, Encoding::kBinary}) {
      v1::ClientMessage back;
      CodecError err;
      std::string request_id;
      ASSERT_TRUE(decode_client(encode(filled, enc), enc, back, err, request_id))
          << body->field(i)->name() << ": " << err.code << ": " << err.message;
      EXPECT_TRUE(pb::util::MessageDifferencer::Equals(filled, back)) << body->field(i)->name();
    }
  }
  // a negative enum value is a ten-byte varint, in range; the manager refuses the action
  v1::ClientMessage negative = control_step();
  negative.mutable_control_run()->set_action(static_cast<v1::ControlAction>(-1));
  v1::ClientMessage out;
  CodecError err;
  std::string request_id;
  ASSERT_TRUE(decode_client(negative.SerializeAsString(), Encoding::kBinary, out, err, request_id)) << err.message;
  EXPECT_EQ(static_cast<int>(out.control_run().action()), -1);
  // the largest uint32 is a uint32
  v1::ClientMessage most = control_step();
  most.mutable_control_run()->set_steps(4294967295u);
  ASSERT_TRUE(decode_client(most.SerializeAsString(), Encoding::kBinary, out, err, request_id)) << err.message;
  EXPECT_EQ(out.control_run().steps(), 4294967295u);
  // a repeated message field may come many times
  v1::ClientMessage params;
  params.set_request_id("p");
  for (int i = 0; i < 3; ++i) {
    auto* p = params.mutable_set_params()->add_params();
    p->set_key("eta");
    p->set_number(0.9);
  }
  ASSERT_TRUE(decode_client(params.SerializeAsString(), Encoding::kBinary, out, err, request_id)) << err.message;
  EXPECT_EQ(out.set_params().params_size(), 3);
  // an unknown field inside an element of a repeated field is named with its index, and a
  // known field with another wire type is unknown to protobuf too
  const std::vector<std::pair<std::string, std::string>> unknown = {
      {field_bytes(7, field_bytes(2, field_bytes(1, "eta")) + field_bytes(2, field_bytes(1, "eta") + varint_bytes(9, 1))),
       "setParams.params[1].#9"},
      {control_run_bytes(field_bytes(3, "five")), "controlRun.#3"},
  };
  for (const auto& [bytes, field] : unknown) {
    EXPECT_FALSE(decode_client(bytes, Encoding::kBinary, out, err, request_id));
    EXPECT_EQ(err.code, "unknown_field") << err.message;
    EXPECT_EQ(err.field, field) << err.message;
  }
}

TEST(Decode, ANegativeZeroIsZeroInBothEncodings) {
  // binary keeps a zero's sign, but JSON's "-0" reads back as +0: every decode gives +0, so
  // that a message decodes alike in both encodings and re-encodes to itself
  v1::ClientMessage negative;
  negative.set_request_id("z");
  negative.mutable_subscribe()->set_run_id("r1");
  negative.mutable_subscribe()->set_max_rate_hz(-0.0);
  std::string binary;
  ASSERT_TRUE(negative.SerializeToString(&binary));
  v1::ClientMessage plain;
  plain.set_request_id("z");
  plain.mutable_subscribe()->set_run_id("r1");
  const std::vector<std::pair<std::string, Encoding>> inputs = {
      {binary, Encoding::kBinary},
      {R"({"requestId":"z","subscribe":{"runId":"r1","maxRateHz":-0}})", Encoding::kJson},
      {R"({"requestId":"z","subscribe":{"runId":"r1","maxRateHz":-0.0}})", Encoding::kJson},
      {R"({"requestId":"z","subscribe":{"runId":"r1","maxRateHz":"-0"}})", Encoding::kJson}};
  for (const auto& [bytes, enc] : inputs) {
    v1::ClientMessage out;
    CodecError err;
    std::string request_id;
    ASSERT_TRUE(decode_client(bytes, enc, out, err, request_id)) << err.message;
    EXPECT_FALSE(std::signbit(out.subscribe().max_rate_hz()));
    EXPECT_TRUE(pb::util::MessageDifferencer::Equals(out, plain)) << out.DebugString();
  }
  // and the server writes a negative zero it sends as -0.0, which reads back with its sign
  v1::ServerMessage m;
  m.mutable_event()->set_value(-0.0);
  const std::string json = encode(m, Encoding::kJson);
  EXPECT_NE(json.find("\"value\":-0.0"), std::string::npos) << json;
  v1::ServerMessage back;
  ASSERT_TRUE(pb::util::JsonStringToMessage(json, &back).ok()) << json;
  EXPECT_TRUE(std::signbit(back.event().value()));
  Frame f{};
  f.pitch = -0.0;
  const std::string frame = encode_frame_message(encode_frame_body(f, "r1", Encoding::kJson), Encoding::kJson, "s1", 1, 0);
  EXPECT_NE(frame.find("\"pitch\":-0.0"), std::string::npos) << frame;
}

TEST(Decode, AcceptsBothFieldNameFormsAndNumbersInStrings) {
  for (const char* text : {"{\"requestId\":\"7\",\"subscribe\":{\"runId\":\"r1\",\"maxRateHz\":30}}",
                           "{\"request_id\":\"7\",\"subscribe\":{\"run_id\":\"r1\",\"max_rate_hz\":\"30\"}}"}) {
    v1::ClientMessage out;
    CodecError err;
    std::string request_id;
    ASSERT_TRUE(decode_client(text, Encoding::kJson, out, err, request_id)) << err.message;
    EXPECT_EQ(request_id, "7");
    EXPECT_EQ(out.subscribe().run_id(), "r1");
    EXPECT_EQ(out.subscribe().max_rate_hz(), 30.0);
  }
}

}  // namespace
}  // namespace biped::server
