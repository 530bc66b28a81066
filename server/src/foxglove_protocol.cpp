#include "biped/server/foxglove_protocol.hpp"

#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>

namespace biped::server::foxglove {
namespace {

using Json = nlohmann::json;

// The protocol's client ops this server does not take, with why (its capabilities).
const char* unsupported_reason(const std::string& op) {
  if (op == "advertise" || op == "unadvertise") return "this server has no clientPublish capability";
  if (op == "subscribeConnectionGraph" || op == "unsubscribeConnectionGraph") {
    return "this server has no connectionGraph capability";
  }
  if (op == "fetchAsset") return "this server has no assets capability";
  return nullptr;
}

bool fail(std::string& error, std::string text) {
  error = std::move(text);
  return false;
}

// A JSON number that is a uint32 (ids of the protocol).
bool get_u32(const Json& j, std::uint32_t& out) {
  if (!j.is_number_integer() && !j.is_number_unsigned()) return false;
  if (j.is_number_unsigned()) {
    const auto v = j.get<std::uint64_t>();
    if (v > 0xffffffffULL) return false;
    out = static_cast<std::uint32_t>(v);
    return true;
  }
  const auto v = j.get<std::int64_t>();
  if (v < 0 || v > 0xffffffffLL) return false;
  out = static_cast<std::uint32_t>(v);
  return true;
}

bool get_names(const Json& msg, const std::string& op, std::vector<std::string>& out, std::string& error,
               bool required) {
  auto it = msg.find("parameterNames");
  if (it == msg.end()) {
    if (required) return fail(error, op + ": parameterNames is missing (an array of strings)");
    return true;
  }
  if (!it->is_array()) return fail(error, op + ": parameterNames must be an array of strings");
  for (std::size_t i = 0; i < it->size(); ++i) {
    const Json& n = (*it)[i];
    if (!n.is_string()) return fail(error, op + ": parameterNames[" + std::to_string(i) + "] is not a string");
    out.push_back(n.get<std::string>());
  }
  return true;
}

bool get_request_id(const Json& msg, const std::string& op, std::string& out, std::string& error) {
  auto it = msg.find("id");
  if (it == msg.end() || it->is_null()) return true;
  if (!it->is_string()) return fail(error, op + ": id must be a string");
  out = it->get<std::string>();
  return true;
}

std::uint32_t read_u32(std::string_view d, std::size_t at) {
  std::uint32_t v = 0;
  for (int i = 3; i >= 0; --i) v = (v << 8) | static_cast<unsigned char>(d[at + static_cast<std::size_t>(i)]);
  return v;
}

void put_u32(std::string& out, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) out += static_cast<char>((v >> (8 * i)) & 0xff);
}

void put_u64(std::string& out, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) out += static_cast<char>((v >> (8 * i)) & 0xff);
}

Json to_json(const Parameter& p) {
  Json j{{"name", p.name}};
  if (p.value) {
    if (const double* d = std::get_if<double>(&*p.value)) {
      j["value"] = *d;
      j["type"] = "float64";
    } else {
      j["value"] = std::get<std::string>(*p.value);
    }
  }
  return j;
}

}  // namespace

bool decode_text(std::string_view data, ClientOp& out, std::string& error) {
  out = ClientOp{};
  Json msg = Json::parse(data.begin(), data.end(), nullptr, false);
  if (msg.is_discarded()) return fail(error, "malformed JSON: the text message does not parse");
  if (!msg.is_object()) return fail(error, "a text message must be a JSON object with an \"op\"");
  auto op_it = msg.find("op");
  if (op_it == msg.end() || !op_it->is_string()) return fail(error, "the message has no \"op\" string");
  const std::string op = op_it->get<std::string>();
  if (op == "subscribe") {
    out.kind = ClientOp::Kind::kSubscribe;
    auto it = msg.find("subscriptions");
    if (it == msg.end() || !it->is_array()) return fail(error, "subscribe: subscriptions must be an array");
    for (std::size_t i = 0; i < it->size(); ++i) {
      const Json& s = (*it)[i];
      const std::string at = "subscribe: subscriptions[" + std::to_string(i) + "]";
      if (!s.is_object()) return fail(error, at + " is not an object");
      std::uint32_t id = 0, channel = 0;
      auto id_it = s.find("id");
      auto ch_it = s.find("channelId");
      if (id_it == s.end() || !get_u32(*id_it, id)) return fail(error, at + ".id must be an integer 0..4294967295");
      if (ch_it == s.end() || !get_u32(*ch_it, channel)) {
        return fail(error, at + ".channelId must be an integer 0..4294967295");
      }
      out.subscriptions.emplace_back(id, channel);
    }
    return true;
  }
  if (op == "unsubscribe") {
    out.kind = ClientOp::Kind::kUnsubscribe;
    auto it = msg.find("subscriptionIds");
    if (it == msg.end() || !it->is_array()) return fail(error, "unsubscribe: subscriptionIds must be an array");
    for (std::size_t i = 0; i < it->size(); ++i) {
      std::uint32_t id = 0;
      if (!get_u32((*it)[i], id)) {
        return fail(error, "unsubscribe: subscriptionIds[" + std::to_string(i) + "] must be an integer 0..4294967295");
      }
      out.subscription_ids.push_back(id);
    }
    return true;
  }
  if (op == "getParameters") {
    out.kind = ClientOp::Kind::kGetParameters;
    return get_names(msg, op, out.names, error, true) && get_request_id(msg, op, out.request_id, error);
  }
  if (op == "subscribeParameterUpdates" || op == "unsubscribeParameterUpdates") {
    out.kind = op == "subscribeParameterUpdates" ? ClientOp::Kind::kSubscribeParameterUpdates
                                                 : ClientOp::Kind::kUnsubscribeParameterUpdates;
    return get_names(msg, op, out.names, error, true);
  }
  if (op == "setParameters") {
    out.kind = ClientOp::Kind::kSetParameters;
    if (!get_request_id(msg, op, out.request_id, error)) return false;
    auto it = msg.find("parameters");
    if (it == msg.end() || !it->is_array()) return fail(error, "setParameters: parameters must be an array");
    for (std::size_t i = 0; i < it->size(); ++i) {
      const Json& p = (*it)[i];
      const std::string at = "setParameters: parameters[" + std::to_string(i) + "]";
      if (!p.is_object()) return fail(error, at + " is not an object");
      auto name = p.find("name");
      if (name == p.end() || !name->is_string()) return fail(error, at + ".name must be a string");
      Parameter out_p{name->get<std::string>(), std::nullopt};
      auto value = p.find("value");
      if (value == p.end() || value->is_null()) {
        return fail(error, at + " (" + out_p.name + "): a value is required (this server deletes no parameter)");
      }
      if (value->is_number()) {
        const double v = value->get<double>();
        if (!std::isfinite(v)) return fail(error, at + " (" + out_p.name + "): the value is not finite");
        out_p.value = v;
      } else if (value->is_string()) {
        out_p.value = value->get<std::string>();
      } else {
        return fail(error, at + " (" + out_p.name + "): the value must be a number or a string");
      }
      out.parameters.push_back(std::move(out_p));
    }
    return true;
  }
  if (const char* why = unsupported_reason(op)) return fail(error, "op '" + op + "' is not supported: " + why);
  return fail(error, "unknown op '" + op.substr(0, 64) + "'");
}

bool decode_binary(std::string_view data, ClientOp& out, std::string& error) {
  out = ClientOp{};
  if (data.empty()) return fail(error, "an empty binary message (no opcode)");
  const auto opcode = static_cast<unsigned char>(data[0]);
  if (opcode == 0x01) return fail(error, "binary opcode 0x01 (message data) is not supported: this server has no clientPublish capability");
  if (opcode != 0x02) {
    char hex[8];
    std::snprintf(hex, sizeof hex, "0x%02x", opcode);
    return fail(error, std::string("unknown binary opcode ") + hex + " (a client may send 0x02, a service call request)");
  }
  // 0x02: service id, call id, encoding length, encoding, payload
  if (data.size() < 13) return fail(error, "service call request: " + std::to_string(data.size()) + " bytes, fewer than its 13-byte header");
  out.kind = ClientOp::Kind::kServiceCall;
  out.service_id = read_u32(data, 1);
  out.call_id = read_u32(data, 5);
  const std::uint32_t length = read_u32(data, 9);
  if (length > data.size() - 13) {
    return fail(error, "service call request: the encoding's length " + std::to_string(length) +
                           " runs past the message's end");
  }
  out.encoding.assign(data.substr(13, length));
  out.payload.assign(data.substr(13 + length));
  return true;
}

std::string base64(std::string_view bytes) {
  static constexpr char kAlphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  std::size_t i = 0;
  for (; i + 2 < bytes.size(); i += 3) {
    const std::uint32_t v = (static_cast<unsigned char>(bytes[i]) << 16) |
                            (static_cast<unsigned char>(bytes[i + 1]) << 8) | static_cast<unsigned char>(bytes[i + 2]);
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += kAlphabet[(v >> 6) & 63];
    out += kAlphabet[v & 63];
  }
  if (i + 1 == bytes.size()) {
    const std::uint32_t v = static_cast<unsigned char>(bytes[i]) << 16;
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += "==";
  } else if (i + 2 == bytes.size()) {
    const std::uint32_t v = (static_cast<unsigned char>(bytes[i]) << 16) | (static_cast<unsigned char>(bytes[i + 1]) << 8);
    out += kAlphabet[(v >> 18) & 63];
    out += kAlphabet[(v >> 12) & 63];
    out += kAlphabet[(v >> 6) & 63];
    out += '=';
  }
  return out;
}

std::string server_info(std::string_view name, const std::vector<std::string>& capabilities,
                        std::string_view session_id,
                        const std::vector<std::pair<std::string, std::string>>& metadata) {
  Json meta = Json::object();
  for (const auto& [k, v] : metadata) meta[k] = v;
  return Json{{"op", "serverInfo"},
              {"name", name},
              {"capabilities", capabilities},
              {"supportedEncodings", Json::array({"protobuf"})},
              {"metadata", meta},
              {"sessionId", session_id}}
      .dump();
}

std::string advertise(const std::vector<Channel>& channels) {
  Json list = Json::array();
  for (const Channel& c : channels) {
    list.push_back({{"id", c.id},
                    {"topic", c.topic},
                    {"encoding", c.encoding},
                    {"schemaName", c.schema_name},
                    {"schema", base64(c.schema)},
                    {"schemaEncoding", c.schema_encoding}});
  }
  return Json{{"op", "advertise"}, {"channels", list}}.dump();
}

std::string unadvertise(const std::vector<std::uint32_t>& channel_ids) {
  return Json{{"op", "unadvertise"}, {"channelIds", channel_ids}}.dump();
}

std::string advertise_services(const std::vector<Service>& services) {
  Json list = Json::array();
  for (const Service& s : services) {
    auto part = [](const std::string& schema_name, const std::string& schema) {
      return Json{{"encoding", "protobuf"},
                  {"schemaName", schema_name},
                  {"schemaEncoding", "protobuf"},
                  {"schema", base64(schema)}};
    };
    list.push_back({{"id", s.id},
                    {"name", s.name},
                    {"type", s.type},
                    {"request", part(s.request_schema_name, s.request_schema)},
                    {"response", part(s.response_schema_name, s.response_schema)}});
  }
  return Json{{"op", "advertiseServices"}, {"services", list}}.dump();
}

std::string status(Level level, std::string_view message) {
  // invalid UTF-8 (echoed client text) is replaced rather than thrown on
  return Json{{"op", "status"}, {"level", static_cast<int>(level)}, {"message", message}}.dump(
      -1, ' ', false, Json::error_handler_t::replace);
}

std::string parameter_values(const std::vector<Parameter>& parameters, std::string_view request_id) {
  Json list = Json::array();
  for (const Parameter& p : parameters) list.push_back(to_json(p));
  Json j{{"op", "parameterValues"}, {"parameters", list}};
  if (!request_id.empty()) j["id"] = request_id;
  return j.dump(-1, ' ', false, Json::error_handler_t::replace);
}

std::string service_call_failure(std::uint32_t service_id, std::uint32_t call_id, std::string_view message) {
  return Json{{"op", "serviceCallFailure"}, {"serviceId", service_id}, {"callId", call_id}, {"message", message}}
      .dump(-1, ' ', false, Json::error_handler_t::replace);
}

std::string message_data(std::uint32_t subscription, std::uint64_t timestamp_ns, std::string_view payload) {
  std::string out;
  out.reserve(13 + payload.size());
  out += static_cast<char>(0x01);
  put_u32(out, subscription);
  put_u64(out, timestamp_ns);
  out.append(payload);
  return out;
}

std::string time(std::uint64_t timestamp_ns) {
  std::string out;
  out += static_cast<char>(0x02);
  put_u64(out, timestamp_ns);
  return out;
}

std::string service_call_response(std::uint32_t service_id, std::uint32_t call_id, std::string_view encoding,
                                  std::string_view payload) {
  std::string out;
  out.reserve(13 + encoding.size() + payload.size());
  out += static_cast<char>(0x03);
  put_u32(out, service_id);
  put_u32(out, call_id);
  put_u32(out, static_cast<std::uint32_t>(encoding.size()));
  out.append(encoding);
  out.append(payload);
  return out;
}

bool split_parameter_name(std::string_view name, std::string& run_id, std::string& key) {
  constexpr std::string_view kPrefix = "/runs/";
  if (name.substr(0, kPrefix.size()) != kPrefix) return false;
  const std::string_view rest = name.substr(kPrefix.size());
  const std::size_t slash = rest.find('/');
  if (slash == std::string_view::npos || slash == 0 || slash + 1 == rest.size()) return false;
  if (rest.find('/', slash + 1) != std::string_view::npos) return false;
  run_id.assign(rest.substr(0, slash));
  key.assign(rest.substr(slash + 1));
  return true;
}

}  // namespace biped::server::foxglove
