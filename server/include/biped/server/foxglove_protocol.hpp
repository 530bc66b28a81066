#pragma once
// The Foxglove WebSocket protocol (foxglove/ws-protocol, docs/spec.md; the server side of the
// subprotocols foxglove.websocket.v1 and foxglove.sdk.v1) as bytes: client messages decoded and
// checked, server messages encoded. Knows nothing of sockets or runs; the session
// (server/src/net/foxglove_session_impl.hpp) maps them onto the application. The fuzz target
// tests/fuzz/fuzz_foxglove.cpp drives decode_text and decode_binary.
//
// Text messages are JSON objects with an "op"; binary messages start with an opcode byte and
// carry little-endian integers. What a client may send here: subscribe, unsubscribe,
// getParameters, setParameters, subscribeParameterUpdates, unsubscribeParameterUpdates (text)
// and a service call request (binary 0x02). Anything else is refused with a message naming it,
// which the session sends back as a status message of level error.

#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

namespace biped::server::foxglove {

inline constexpr std::string_view kSubprotocol = "foxglove.websocket.v1";
/// The protocol's newer name (Foxglove SDK); the same messages.
inline constexpr std::string_view kSubprotocolSdk = "foxglove.sdk.v1";

/// Status levels of a status message.
enum class Level : int { kInfo = 0, kWarning = 1, kError = 2 };

/// A parameter's value as this server has them: a number or a text.
using ParameterValue = std::variant<double, std::string>;

struct Parameter {
  std::string name;
  /// Unset: the name alone (an unknown or unset parameter).
  std::optional<ParameterValue> value;
};

/// One decoded client message.
struct ClientOp {
  enum class Kind {
    kSubscribe,
    kUnsubscribe,
    kGetParameters,
    kSetParameters,
    kSubscribeParameterUpdates,
    kUnsubscribeParameterUpdates,
    kServiceCall,
  };
  Kind kind = Kind::kSubscribe;
  /// subscribe: (subscription id, channel id) pairs.
  std::vector<std::pair<std::uint32_t, std::uint32_t>> subscriptions;
  /// unsubscribe: subscription ids.
  std::vector<std::uint32_t> subscription_ids;
  /// getParameters, (un)subscribeParameterUpdates: parameter names.
  std::vector<std::string> names;
  /// setParameters: names with values.
  std::vector<Parameter> parameters;
  /// getParameters, setParameters: the request id the answer echoes (may be empty).
  std::string request_id;
  /// service call request
  std::uint32_t service_id = 0;
  std::uint32_t call_id = 0;
  std::string encoding;
  std::string payload;
};

/// Decodes a text message. False with `error` naming the problem (malformed JSON, a missing or
/// mistyped field, an unknown or unsupported op).
bool decode_text(std::string_view data, ClientOp& out, std::string& error);
/// Decodes a binary message. False with `error` naming the problem (an unknown opcode, a
/// truncated message).
bool decode_binary(std::string_view data, ClientOp& out, std::string& error);

// ---- server messages ----

/// A channel as advertised: `schema` is the raw serialized FileDescriptorSet (sent in base64).
struct Channel {
  std::uint32_t id = 0;
  std::string topic;
  std::string encoding;
  std::string schema_name;
  std::string schema;
  std::string schema_encoding;
};

/// A service as advertised: request and response types with their raw FileDescriptorSets.
struct Service {
  std::uint32_t id = 0;
  std::string name;
  std::string type;
  std::string request_schema_name;
  std::string request_schema;
  std::string response_schema_name;
  std::string response_schema;
};

std::string base64(std::string_view bytes);

std::string server_info(std::string_view name, const std::vector<std::string>& capabilities,
                        std::string_view session_id,
                        const std::vector<std::pair<std::string, std::string>>& metadata);
std::string advertise(const std::vector<Channel>& channels);
std::string unadvertise(const std::vector<std::uint32_t>& channel_ids);
std::string advertise_services(const std::vector<Service>& services);
std::string status(Level level, std::string_view message);
std::string parameter_values(const std::vector<Parameter>& parameters, std::string_view request_id);
std::string service_call_failure(std::uint32_t service_id, std::uint32_t call_id, std::string_view message);

/// Binary 0x01: a message of subscription `subscription` at `timestamp_ns`.
std::string message_data(std::uint32_t subscription, std::uint64_t timestamp_ns, std::string_view payload);
/// Binary 0x02: the server's time.
std::string time(std::uint64_t timestamp_ns);
/// Binary 0x03: a service call's response.
std::string service_call_response(std::uint32_t service_id, std::uint32_t call_id, std::string_view encoding,
                                  std::string_view payload);

/// "/runs/{id}/{key}" split into run id and key; false when the name has another shape.
bool split_parameter_name(std::string_view name, std::string& run_id, std::string& key);

}  // namespace biped::server::foxglove
