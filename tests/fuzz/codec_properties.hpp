#pragma once
// What a decode of a client message must satisfy in either encoding: it succeeds, or fails
// with an error code and a message, never both or neither; a decoded message has a
// body and the request id it carries; and it re-encodes, in both encodings, to bytes that
// decode to the same message.

#include <cstdio>
#include <string>
#include <string_view>

#include <google/protobuf/util/json_util.h>
#include <google/protobuf/util/message_differencer.h>

#include "biped/server/codec.hpp"
#include "fuzz_check.hpp"

namespace biped::fuzz {

inline const char* encoding_name(server::Encoding e) {
  return e == server::Encoding::kJson ? "JSON" : "binary";
}

// a stable machine-readable code, as docs/protocol.md lists them: lower_snake_case
inline bool is_error_code(const std::string& code) {
  if (code.empty() || code.front() == '_' || code.back() == '_') return false;
  for (const char c : code) {
    if (!((c >= 'a' && c <= 'z') || c == '_')) return false;
  }
  return true;
}

inline void check_same_message(const v1::ClientMessage& original, const std::string& bytes,
                               server::Encoding encoding, const char* what) {
  v1::ClientMessage again;
  server::CodecError err;
  std::string request_id;
  const bool ok = server::decode_client(bytes, encoding, again, err, request_id);
  if (!ok) {
    std::fprintf(stderr, "%s (%s) does not decode: %s: %s\n%s\n", what, encoding_name(encoding),
                 err.code.c_str(), err.message.c_str(), bytes.c_str());
  }
  FUZZ_CHECK(ok, what);
  if (!google::protobuf::util::MessageDifferencer::Equals(original, again)) {
    std::fprintf(stderr, "%s (%s) decodes to a different message:\n%s\nvs\n%s\n", what,
                 encoding_name(encoding), original.DebugString().c_str(),
                 again.DebugString().c_str());
    FUZZ_CHECK(false, what);
  }
  FUZZ_CHECK(request_id == original.request_id(), "the re-decoded request id");
}

inline void check_decode(std::string_view data, server::Encoding encoding) {
  v1::ClientMessage message;
  server::CodecError err;
  std::string request_id;
  const bool ok = server::decode_client(data, encoding, message, err, request_id);
  if (!ok) {
    FUZZ_CHECK(!err.code.empty() && !err.message.empty(), "a failed decode names its error");
    if (!is_error_code(err.code)) std::fprintf(stderr, "code: '%s'\n", err.code.c_str());
    FUZZ_CHECK(is_error_code(err.code), "the error code is a lower_snake_case name");
    return;
  }
  FUZZ_CHECK(err.code.empty() && err.message.empty(), "a successful decode reports no error");
  FUZZ_CHECK(message.body_case() != v1::ClientMessage::BODY_NOT_SET, "a decoded message has a body");
  FUZZ_CHECK(request_id == message.request_id(), "request_id is the message's");

  check_same_message(message, server::encode(message, server::Encoding::kJson),
                     server::Encoding::kJson, "the re-encoded message");
  check_same_message(message, server::encode(message, server::Encoding::kBinary),
                     server::Encoding::kBinary, "the re-encoded message");
  // the JSON a protobuf library prints (what other clients send) decodes the same way
  std::string printed;
  FUZZ_CHECK(google::protobuf::util::MessageToJsonString(message, &printed).ok(),
             "protobuf prints the decoded message");
  check_same_message(message, printed, server::Encoding::kJson, "protobuf's JSON of the message");
}

}  // namespace biped::fuzz
