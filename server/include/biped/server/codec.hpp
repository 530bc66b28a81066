#pragma once
// The codec: bytes of a WebSocket message to a validated ClientMessage, or an error naming the
// problem; ServerMessages to bytes. Knows nothing of sockets. Text frames carry the canonical
// proto3 JSON mapping of the same schema that binary frames carry as protobuf.
//
// Frames are the hot path: their JSON is written by hand (shortest round-trip numbers, default
// values omitted as protobuf's printer does) and the shared part of a frame is encoded once per
// tick, with the per-subscription fields (subscription id, seq, missed) appended per reader.
// tests/server/test_codec.cpp proves the hand-written JSON parses to the same message.

#include <cstdint>
#include <string>
#include <string_view>

#include "biped/v1/biped.pb.h"

namespace biped {
struct Frame;
}

namespace biped::server {

enum class Encoding { kJson, kBinary };

struct CodecError {
  std::string code;
  std::string message;
  std::string field;
};

/// Decodes and checks one client message: well-formed, no unknown fields or messages, every
/// field of the right type, no NaN or infinite number, a body present. On failure fills `err`
/// and, when it can be read, `request_id`.
bool decode_client(std::string_view data, Encoding encoding, v1::ClientMessage& out,
                   CodecError& err, std::string& request_id);

std::string encode(const google::protobuf::Message& message, Encoding encoding);
/// The canonical proto3 JSON of `message` written by reflection (what encode() uses for
/// messages without maps or well-known types; protobuf's own printer is far slower).
std::string encode_json_by_reflection(const google::protobuf::Message& message);
/// Parses a server (or any) message; for clients and tests. Returns false with `error` set.
bool decode(std::string_view data, Encoding encoding, google::protobuf::Message& out,
            std::string* error = nullptr);

/// Fills a Frame message (without the per-subscription fields) from a core frame.
void to_proto(const biped::Frame& frame, std::string_view run_id, v1::Frame& out);

/// The shared part of a frame message, encoded once per tick and encoding.
std::string encode_frame_body(const biped::Frame& frame, std::string_view run_id,
                              Encoding encoding);
/// A complete ServerMessage{frame} from a shared body and one subscription's fields.
std::string encode_frame_message(const std::string& body, Encoding encoding,
                                 std::string_view subscription_id, std::uint32_t seq,
                                 std::uint32_t missed);

}  // namespace biped::server
