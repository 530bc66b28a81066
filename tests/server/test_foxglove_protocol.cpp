// The Foxglove protocol's messages as bytes (server/include/biped/server/foxglove_protocol.hpp):
// every client op decoded, every refusal naming its problem, the server's binary messages laid
// out as the spec and @foxglove/ws-protocol's parser read them (little-endian), base64 as
// RFC 4648 gives it.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <string>

#include "biped/server/foxglove_protocol.hpp"

namespace fox = biped::server::foxglove;
using Json = nlohmann::json;

namespace {

std::string refusal_text(const std::string& text) {
  fox::ClientOp op;
  std::string error;
  EXPECT_FALSE(fox::decode_text(text, op, error)) << text;
  return error;
}

std::string refusal_binary(const std::string& bytes) {
  fox::ClientOp op;
  std::string error;
  EXPECT_FALSE(fox::decode_binary(bytes, op, error));
  return error;
}

}  // namespace

TEST(FoxgloveProtocol, DecodesEveryClientOp) {
  fox::ClientOp op;
  std::string error;
  ASSERT_TRUE(fox::decode_text(R"({"op":"subscribe","subscriptions":[{"id":1,"channelId":3},{"id":2,"channelId":4}]})", op, error));
  EXPECT_EQ(op.kind, fox::ClientOp::Kind::kSubscribe);
  ASSERT_EQ(op.subscriptions.size(), 2u);
  EXPECT_EQ(op.subscriptions[1], std::make_pair(2u, 4u));

  ASSERT_TRUE(fox::decode_text(R"({"op":"unsubscribe","subscriptionIds":[7, 4294967295]})", op, error));
  EXPECT_EQ(op.kind, fox::ClientOp::Kind::kUnsubscribe);
  EXPECT_EQ(op.subscription_ids, (std::vector<std::uint32_t>{7u, 4294967295u}));

  ASSERT_TRUE(fox::decode_text(R"({"op":"getParameters","parameterNames":["/runs/r1/eta"],"id":"g"})", op, error));
  EXPECT_EQ(op.kind, fox::ClientOp::Kind::kGetParameters);
  EXPECT_EQ(op.names, std::vector<std::string>{"/runs/r1/eta"});
  EXPECT_EQ(op.request_id, "g");

  ASSERT_TRUE(fox::decode_text(
      R"({"op":"setParameters","parameters":[{"name":"/runs/r1/stance_force","value":1500},{"name":"/runs/r1/controller","value":"regulated"}]})",
      op, error));
  EXPECT_EQ(op.kind, fox::ClientOp::Kind::kSetParameters);
  ASSERT_EQ(op.parameters.size(), 2u);
  EXPECT_EQ(std::get<double>(*op.parameters[0].value), 1500.0);
  EXPECT_EQ(std::get<std::string>(*op.parameters[1].value), "regulated");
  EXPECT_TRUE(op.request_id.empty());

  ASSERT_TRUE(fox::decode_text(R"({"op":"subscribeParameterUpdates","parameterNames":["a","b"]})", op, error));
  EXPECT_EQ(op.kind, fox::ClientOp::Kind::kSubscribeParameterUpdates);
  ASSERT_TRUE(fox::decode_text(R"({"op":"unsubscribeParameterUpdates","parameterNames":["a"]})", op, error));
  EXPECT_EQ(op.kind, fox::ClientOp::Kind::kUnsubscribeParameterUpdates);

  const std::string call = std::string("\x02\x05\x00\x00\x00\x09\x00\x00\x00\x08\x00\x00\x00", 13) + "protobuf" + "PAYLOAD";
  ASSERT_TRUE(fox::decode_binary(call, op, error));
  EXPECT_EQ(op.kind, fox::ClientOp::Kind::kServiceCall);
  EXPECT_EQ(op.service_id, 5u);
  EXPECT_EQ(op.call_id, 9u);
  EXPECT_EQ(op.encoding, "protobuf");
  EXPECT_EQ(op.payload, "PAYLOAD");
}

TEST(FoxgloveProtocol, RefusalsNameTheProblem) {
  EXPECT_EQ(refusal_text("{\"op\": "), "malformed JSON: the text message does not parse");
  EXPECT_EQ(refusal_text("[1]"), "a text message must be a JSON object with an \"op\"");
  EXPECT_EQ(refusal_text("{\"x\":1}"), "the message has no \"op\" string");
  EXPECT_EQ(refusal_text(R"({"op":"frobnicate"})"), "unknown op 'frobnicate'");
  EXPECT_EQ(refusal_text(R"({"op":"advertise","channels":[]})"),
            "op 'advertise' is not supported: this server has no clientPublish capability");
  EXPECT_EQ(refusal_text(R"({"op":"fetchAsset","uri":"u","requestId":1})"),
            "op 'fetchAsset' is not supported: this server has no assets capability");
  EXPECT_EQ(refusal_text(R"({"op":"subscribe","subscriptions":[{"id":-1,"channelId":1}]})"),
            "subscribe: subscriptions[0].id must be an integer 0..4294967295");
  EXPECT_EQ(refusal_text(R"({"op":"subscribe","subscriptions":[{"id":1,"channelId":4294967296}]})"),
            "subscribe: subscriptions[0].channelId must be an integer 0..4294967295");
  EXPECT_EQ(refusal_text(R"({"op":"subscribe"})"), "subscribe: subscriptions must be an array");
  EXPECT_EQ(refusal_text(R"({"op":"unsubscribe","subscriptionIds":[1.5]})"),
            "unsubscribe: subscriptionIds[0] must be an integer 0..4294967295");
  EXPECT_EQ(refusal_text(R"({"op":"getParameters","parameterNames":[1]})"),
            "getParameters: parameterNames[0] is not a string");
  EXPECT_EQ(refusal_text(R"({"op":"getParameters","parameterNames":[],"id":3})"), "getParameters: id must be a string");
  EXPECT_EQ(refusal_text(R"({"op":"setParameters","parameters":[{"name":"/runs/r1/eta","value":[1]}]})"),
            "setParameters: parameters[0] (/runs/r1/eta): the value must be a number or a string");
  EXPECT_EQ(refusal_text(R"({"op":"setParameters","parameters":[{"name":"/runs/r1/eta"}]})"),
            "setParameters: parameters[0] (/runs/r1/eta): a value is required (this server deletes no parameter)");

  EXPECT_EQ(refusal_binary(""), "an empty binary message (no opcode)");
  EXPECT_EQ(refusal_binary("\x07"), "unknown binary opcode 0x07 (a client may send 0x02, a service call request)");
  EXPECT_EQ(refusal_binary(std::string("\x01\x00\x00\x00\x00", 5)),
            "binary opcode 0x01 (message data) is not supported: this server has no clientPublish capability");
  EXPECT_EQ(refusal_binary("\x02\x01"), "service call request: 2 bytes, fewer than its 13-byte header");
  EXPECT_EQ(refusal_binary(std::string("\x02\x01\x00\x00\x00\x01\x00\x00\x00\x09\x00\x00\x00pro", 16)),
            "service call request: the encoding's length 9 runs past the message's end");
}

TEST(FoxgloveProtocol, ServerMessagesAsTheSpecLaysThemOut) {
  EXPECT_EQ(fox::message_data(0x01020304u, 0x1122334455667788ull, "ab"),
            std::string("\x01\x04\x03\x02\x01\x88\x77\x66\x55\x44\x33\x22\x11" "ab", 15));
  EXPECT_EQ(fox::time(1), std::string("\x02\x01\x00\x00\x00\x00\x00\x00\x00", 9));
  EXPECT_EQ(fox::service_call_response(1, 2, "protobuf", "x"),
            std::string("\x03\x01\x00\x00\x00\x02\x00\x00\x00\x08\x00\x00\x00", 13) + "protobufx");

  const Json info = Json::parse(fox::server_info("biped-server", {"parameters", "time"}, "7", {{"k", "v"}}));
  EXPECT_EQ(info["op"], "serverInfo");
  EXPECT_EQ(info["capabilities"], Json::array({"parameters", "time"}));
  EXPECT_EQ(info["sessionId"], "7");
  EXPECT_EQ(info["metadata"]["k"], "v");

  const Json adv = Json::parse(fox::advertise({{3, "/runs/r1/state", "protobuf", "biped.v1.Frame", "\x01\x02", "protobuf"}}));
  EXPECT_EQ(adv["channels"][0]["id"], 3);
  EXPECT_EQ(adv["channels"][0]["schema"], "AQI=");
  EXPECT_EQ(Json::parse(fox::unadvertise({3, 4}))["channelIds"], Json::array({3, 4}));

  const Json status = Json::parse(fox::status(fox::Level::kError, "bad \xff byte"));
  EXPECT_EQ(status["level"], 2);
  EXPECT_EQ(status["op"], "status");

  const Json values = Json::parse(fox::parameter_values({{"/runs/r1/eta", 0.9}, {"/runs/r1/controller", std::string("paper")}}, "id1"));
  EXPECT_EQ(values["id"], "id1");
  EXPECT_EQ(values["parameters"][0]["value"], 0.9);
  EXPECT_EQ(values["parameters"][0]["type"], "float64");
  EXPECT_EQ(values["parameters"][1]["value"], "paper");
  EXPECT_FALSE(Json::parse(fox::parameter_values({}, "")).contains("id"));

  const Json failure = Json::parse(fox::service_call_failure(1, 9, "no"));
  EXPECT_EQ(failure["op"], "serviceCallFailure");
  EXPECT_EQ(failure["callId"], 9);
}

TEST(FoxgloveProtocol, Base64AsRfc4648) {
  EXPECT_EQ(fox::base64(""), "");
  EXPECT_EQ(fox::base64("f"), "Zg==");
  EXPECT_EQ(fox::base64("fo"), "Zm8=");
  EXPECT_EQ(fox::base64("foo"), "Zm9v");
  EXPECT_EQ(fox::base64("foob"), "Zm9vYg==");
  EXPECT_EQ(fox::base64("fooba"), "Zm9vYmE=");
  EXPECT_EQ(fox::base64("foobar"), "Zm9vYmFy");
  EXPECT_EQ(fox::base64(std::string("\xff\xfe\x00", 3)), "//4A");
}

TEST(FoxgloveProtocol, ParameterNames) {
  std::string run, key;
  ASSERT_TRUE(fox::split_parameter_name("/runs/r12/stance_force", run, key));
  EXPECT_EQ(run, "r12");
  EXPECT_EQ(key, "stance_force");
  for (const char* bad : {"stance_force", "/runs/r1", "/runs/r1/", "/runs//k", "/runs/r1/a/b", "/run/r1/k"}) {
    EXPECT_FALSE(fox::split_parameter_name(bad, run, key)) << bad;
  }
}
