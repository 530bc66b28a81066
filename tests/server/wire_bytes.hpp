#pragma once
// Protobuf wire bytes written by hand, for messages protobuf's serialiser would never write
// (a field twice, two members of a oneof, a varint wider than its field).

#include <cstdint>
#include <string>

namespace biped::test {

inline void put_varint(std::string& out, std::uint64_t v) {
  while (v >= 0x80) {
    out += static_cast<char>((v & 0x7f) | 0x80);
    v >>= 7;
  }
  out += static_cast<char>(v);
}

/// A length-delimited field `number` holding `body` (a message, string or packed values).
inline std::string field_bytes(int number, const std::string& body) {
  std::string out;
  put_varint(out, static_cast<std::uint64_t>(number) << 3 | 2);
  put_varint(out, body.size());
  return out + body;
}

/// A varint field `number` holding `v`.
inline std::string varint_bytes(int number, std::uint64_t v) {
  std::string out;
  put_varint(out, static_cast<std::uint64_t>(number) << 3);
  put_varint(out, v);
  return out;
}

}  // namespace biped::test
