#include "biped/server/codec.hpp"

#include <algorithm>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <iomanip>
#include <limits>
#include <sstream>
#include <unordered_map>

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/util/json_util.h>
#include <google/protobuf/wire_format_lite.h>
#include <nlohmann/json.hpp>

#include "biped/mcap/channels.hpp"
#include "biped/simulation.hpp"

namespace biped::server {
namespace pb = google::protobuf;
namespace {

using Json = nlohmann::json;

std::string join(const std::string& path, const std::string& name) {
  return path.empty() ? name : path + "." + name;
}

const pb::FieldDescriptor* find_json_field(const pb::Descriptor* d, const std::string& key) {
  for (int i = 0; i < d->field_count(); ++i) {
    if (d->field(i)->json_name() == key) return d->field(i);
  }
  return d->FindFieldByName(key);
}

bool fail(CodecError& err, std::string code, std::string message, std::string field) {
  err = {std::move(code), std::move(message), std::move(field)};
  return false;
}

std::string json_kind(const Json& j) {
  switch (j.type()) {
    case Json::value_t::null: return "null";
    case Json::value_t::object: return "an object";
    case Json::value_t::array: return "an array";
    case Json::value_t::string: return "a string";
    case Json::value_t::boolean: return "a boolean";
    case Json::value_t::number_float: return "a number";
    case Json::value_t::number_integer:
    case Json::value_t::number_unsigned: return "an integer";
    default: return "an unsupported value";
  }
}

// The values of an integer field's type (exact as doubles for the 32-bit types).
struct IntegerRange {
  double lo, hi;
};

IntegerRange integer_range(const pb::FieldDescriptor* f) {
  switch (f->cpp_type()) {
    case pb::FieldDescriptor::CPPTYPE_UINT32: return {0.0, 4294967295.0};
    case pb::FieldDescriptor::CPPTYPE_UINT64: return {0.0, 18446744073709551615.0};
    case pb::FieldDescriptor::CPPTYPE_INT64: return {-9223372036854775808.0, 9223372036854775807.0};
    default: return {-2147483648.0, 2147483647.0};  // int32, and enums (their numbers are int32)
  }
}

bool integer_out_of_range(CodecError& err, const std::string& path, const IntegerRange& range,
                          const std::string& got) {
  std::ostringstream text;
  text << std::fixed << std::setprecision(0) << "[" << range.lo << ", " << range.hi << "]";
  return fail(err, "invalid_value", path + ": must be an integer in " + text.str() + ", got " + got, path);
}

// Checks one JSON value against a (non-repeated) field type.
bool check_json_value(const Json& j, const pb::FieldDescriptor* f, const std::string& path,
                      CodecError& err);

bool check_json_message(const Json& j, const pb::Descriptor* d, const std::string& path,
                        CodecError& err) {
  if (!j.is_object()) {
    return fail(err, "wrong_type", (path.empty() ? std::string("the message") : path) +
                                       ": expected an object, got " + json_kind(j), path);
  }
  const pb::OneofDescriptor* seen_oneof[16] = {};
  int oneofs = 0;
  for (const auto& [key, value] : j.items()) {
    const pb::FieldDescriptor* f = find_json_field(d, key);
    const std::string field_path = join(path, key);
    if (f == nullptr) {
      if (path.empty()) {
        return fail(err, "unknown_message",
                    "unknown message or field '" + key + "' in " + d->name(), field_path);
      }
      return fail(err, "unknown_field", "unknown field '" + key + "' in " + d->name(), field_path);
    }
    if (value.is_null()) continue;  // proto3 JSON: null means default
    if (const pb::OneofDescriptor* o = f->real_containing_oneof()) {
      for (int i = 0; i < oneofs; ++i) {
        if (seen_oneof[i] == o) {
          return fail(err, "invalid_message",
                      "only one of '" + o->name() + "' may be set, got a second: '" + key + "'",
                      field_path);
        }
      }
      if (oneofs < 16) seen_oneof[oneofs++] = o;
    }
    if (f->is_map()) {
      return fail(err, "wrong_type", "map fields are not used", field_path);
    }
    if (f->is_repeated()) {
      if (!value.is_array()) {
        return fail(err, "wrong_type", field_path + ": expected an array, got " + json_kind(value),
                    field_path);
      }
      for (size_t i = 0; i < value.size(); ++i) {
        if (!check_json_value(value[i], f, field_path + "[" + std::to_string(i) + "]", err)) {
          return false;
        }
      }
    } else if (!check_json_value(value, f, field_path, err)) {
      return false;
    }
  }
  return true;
}

bool check_json_value(const Json& j, const pb::FieldDescriptor* f, const std::string& path,
                      CodecError& err) {
  auto wrong = [&](const char* expected) {
    return fail(err, "wrong_type", path + ": expected " + std::string(expected) + ", got " + json_kind(j),
                path);
  };
  switch (f->cpp_type()) {
    case pb::FieldDescriptor::CPPTYPE_MESSAGE:
      return check_json_message(j, f->message_type(), path, err);
    case pb::FieldDescriptor::CPPTYPE_DOUBLE:
    case pb::FieldDescriptor::CPPTYPE_FLOAT:
      if (j.is_number()) {
        if (!std::isfinite(j.get<double>())) {
          return fail(err, "invalid_value", path + ": must be a finite number", path);
        }
        return true;
      }
      if (j.is_string()) {
        const auto& s = j.get_ref<const std::string&>();
        if (s == "NaN" || s == "Infinity" || s == "-Infinity") {
          return fail(err, "invalid_value", path + ": must be a finite number, got " + s, path);
        }
        // proto3 JSON allows a number in a string; it must be all number
        char* end = nullptr;
        const double v = std::strtod(s.c_str(), &end);
        if (s.empty() || *end != '\0') {
          return fail(err, "wrong_type", path + ": expected a number, got the string \"" + s + "\"", path);
        }
        if (!std::isfinite(v)) return fail(err, "invalid_value", path + ": must be a finite number", path);
        return true;
      }
      return wrong("a number");
    case pb::FieldDescriptor::CPPTYPE_INT32:
    case pb::FieldDescriptor::CPPTYPE_INT64:
    case pb::FieldDescriptor::CPPTYPE_UINT32:
    case pb::FieldDescriptor::CPPTYPE_UINT64:
    {
      double v = 0.0;
      if (j.is_number()) {
        v = j.get<double>();
      } else if (j.is_string()) {  // proto3 JSON allows an integer in a string
        const auto& text = j.get_ref<const std::string&>();
        char* end = nullptr;
        v = std::strtod(text.c_str(), &end);
        if (text.empty() || *end != '\0') {
          return fail(err, "wrong_type", path + ": expected an integer, got the string \"" + text + "\"", path);
        }
      } else {
        return wrong("an integer");
      }
      if (!std::isfinite(v) || v != std::floor(v)) {
        return fail(err, "wrong_type", path + ": expected an integer, got " + j.dump(), path);
      }
      const IntegerRange range = integer_range(f);
      if (v < range.lo || v > range.hi) return integer_out_of_range(err, path, range, j.dump());
      return true;
    }
    case pb::FieldDescriptor::CPPTYPE_BOOL:
      return j.is_boolean() ? true : wrong("true or false");
    case pb::FieldDescriptor::CPPTYPE_STRING:
      return j.is_string() ? true : wrong("a string");
    case pb::FieldDescriptor::CPPTYPE_ENUM: {
      if (j.is_string()) {
        if (f->enum_type()->FindValueByName(j.get<std::string>()) == nullptr) {
          std::string names;
          for (int i = 0; i < f->enum_type()->value_count(); ++i) {
            names += (i ? ", " : "") + f->enum_type()->value(i)->name();
          }
          return fail(err, "invalid_value",
                      path + ": unknown value '" + j.get<std::string>() + "'; one of " + names, path);
        }
        return true;
      }
      if (!j.is_number_integer()) return wrong("an enum name");
      const IntegerRange range = integer_range(f);
      const double v = j.get<double>();
      return (v >= range.lo && v <= range.hi) || integer_out_of_range(err, path, range, j.dump());
    }
  }
  return true;
}

// ---- binary: the wire against the schema ------------------------------------------------------
// protobuf's parser takes what the JSON decoder refuses: a second member of a oneof and a field
// given twice (the last wins, or two messages merge), and a varint too wide for its 32-bit
// field (cut to its low 32 bits: `steps` 2^32 + 5 reads as 5). A parsed message no longer shows
// any of it, so the bytes are walked against the descriptors, after protobuf has found them
// well-formed, and refused with the codes and paths JSON gives. The walk also names an unknown
// field, or a known one with another wire type, which protobuf keeps as unknown.

using pb::internal::WireFormatLite;

bool not_protobuf(CodecError& err) {
  return fail(err, "malformed_protobuf", "binary message is not a valid biped.v1.ClientMessage", "");
}

// Whether varint `v` is a value of `f`'s type (of a 32-bit type protobuf keeps the low 32 bits
// only); `got` is what it holds, read with 64 bits. A negative int32 or enum comes
// sign-extended to ten bytes, and fits.
bool varint_fits(const pb::FieldDescriptor* f, std::uint64_t v, std::string& got) {
  switch (f->type()) {
    case pb::FieldDescriptor::TYPE_INT32:
    case pb::FieldDescriptor::TYPE_ENUM: {
      const auto s = static_cast<std::int64_t>(v);
      got = std::to_string(s);
      return s >= std::numeric_limits<std::int32_t>::min() && s <= std::numeric_limits<std::int32_t>::max();
    }
    case pb::FieldDescriptor::TYPE_SINT32: {
      const std::int64_t s = WireFormatLite::ZigZagDecode64(v);
      got = std::to_string(s);
      return s >= std::numeric_limits<std::int32_t>::min() && s <= std::numeric_limits<std::int32_t>::max();
    }
    case pb::FieldDescriptor::TYPE_UINT32:
      got = std::to_string(v);
      return v <= std::numeric_limits<std::uint32_t>::max();
    default: return true;
  }
}

WireFormatLite::WireType wire_type_of(const pb::FieldDescriptor* f) {
  return WireFormatLite::WireTypeForFieldType(static_cast<WireFormatLite::FieldType>(f->type()));
}

bool check_varint(pb::io::CodedInputStream& in, const pb::FieldDescriptor* f, const std::string& path,
                  CodecError& err) {
  std::uint64_t v = 0;
  if (!in.ReadVarint64(&v)) return not_protobuf(err);
  std::string got;
  return varint_fits(f, v, got) || integer_out_of_range(err, path, integer_range(f), got);
}

// The fields of one message of type `d`, to the end of `in` or its limit; `path` names the message.
bool check_wire(pb::io::CodedInputStream& in, const pb::Descriptor* d, const std::string& path,
                CodecError& err) {
  std::vector<std::pair<int, int>> occurrences;  // field number, times seen
  std::vector<const pb::OneofDescriptor*> oneofs;
  for (std::uint32_t tag = in.ReadTag(); tag != 0; tag = in.ReadTag()) {
    const int number = WireFormatLite::GetTagFieldNumber(tag);
    const WireFormatLite::WireType wire = WireFormatLite::GetTagWireType(tag);
    const pb::FieldDescriptor* f = d->FindFieldByNumber(number);
    const bool packed = f != nullptr && f->is_packable() && wire == WireFormatLite::WIRETYPE_LENGTH_DELIMITED;
    if (f == nullptr || (!packed && wire != wire_type_of(f))) {
      const std::string n = std::to_string(number);
      const std::string what =
          f != nullptr ? "field number " + n + " of " + d->name() + " ('" + f->name() +
                             "') arrives with another wire type than its type's"
                       : (path.empty() ? "unknown message or field number " : "unknown field number ") + n +
                             " in " + d->name();
      if (path.empty()) return fail(err, "unknown_message", what, "#" + n);
      return fail(err, "unknown_field", what, join(path, "#" + n));
    }
    auto seen = std::find_if(occurrences.begin(), occurrences.end(),
                             [number](const auto& o) { return o.first == number; });
    if (seen == occurrences.end()) seen = occurrences.insert(occurrences.end(), {number, 0});
    std::string p = join(path, f->json_name());
    if (!f->is_repeated() && seen->second > 0) {
      return fail(err, "duplicate_key", "'" + p + "' appears twice in one message", p);
    }
    if (const pb::OneofDescriptor* o = f->real_containing_oneof()) {
      if (std::find(oneofs.begin(), oneofs.end(), o) != oneofs.end()) {
        return fail(err, "invalid_message",
                    "only one of '" + o->name() + "' may be set, got a second: '" + f->json_name() + "'", p);
      }
      oneofs.push_back(o);
    }
    if (packed) {
      std::uint32_t length = 0;
      if (!in.ReadVarint32(&length)) return not_protobuf(err);
      const auto limit = in.PushLimit(static_cast<int>(length));
      const bool varints = wire_type_of(f) == WireFormatLite::WIRETYPE_VARINT;
      if (!varints && !in.Skip(static_cast<int>(length))) return not_protobuf(err);
      while (varints && in.BytesUntilLimit() > 0) {
        if (!check_varint(in, f, p + "[" + std::to_string(seen->second++) + "]", err)) return false;
      }
      in.PopLimit(limit);
      continue;
    }
    if (f->is_repeated()) p = p + "[" + std::to_string(seen->second) + "]";
    ++seen->second;
    if (wire == WireFormatLite::WIRETYPE_VARINT) {
      if (!check_varint(in, f, p, err)) return false;
    } else if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_MESSAGE) {
      std::uint32_t length = 0;
      if (!in.ReadVarint32(&length)) return not_protobuf(err);
      const auto limit = in.PushLimit(static_cast<int>(length));
      if (!check_wire(in, f->message_type(), p, err)) return false;
      in.PopLimit(limit);
    } else if (!WireFormatLite::SkipField(&in, tag)) {
      return not_protobuf(err);
    }
  }
  return in.ConsumedEntireMessage() || not_protobuf(err);
}

// NaN and infinities can arrive in binary messages (and as JSON strings): refuse them all.
// A zero with its sign bit set becomes +0, the same number: binary keeps the sign, but JSON's
// "-0" reads back as +0, and both encodings must decode to the same message.
bool check_numbers(pb::Message& m, const std::string& path, CodecError& err) {
  const pb::Reflection* r = m.GetReflection();
  std::vector<const pb::FieldDescriptor*> fields;
  r->ListFields(m, &fields);
  for (const pb::FieldDescriptor* f : fields) {
    const std::string p = join(path, f->json_name());
    const bool rep = f->is_repeated();
    const int n = rep ? r->FieldSize(m, f) : 1;
    for (int i = 0; i < n; ++i) {
      const std::string pi = rep ? p + "[" + std::to_string(i) + "]" : p;
      switch (f->cpp_type()) {
        case pb::FieldDescriptor::CPPTYPE_DOUBLE: {
          const double v = rep ? r->GetRepeatedDouble(m, f, i) : r->GetDouble(m, f);
          if (!std::isfinite(v)) return fail(err, "invalid_value", pi + ": must be a finite number", pi);
          if (v == 0.0 && std::signbit(v) && rep) r->SetRepeatedDouble(&m, f, i, 0.0);
          if (v == 0.0 && std::signbit(v) && !rep) r->SetDouble(&m, f, 0.0);
          break;
        }
        case pb::FieldDescriptor::CPPTYPE_FLOAT: {
          const float v = rep ? r->GetRepeatedFloat(m, f, i) : r->GetFloat(m, f);
          if (!std::isfinite(v)) return fail(err, "invalid_value", pi + ": must be a finite number", pi);
          if (v == 0.0F && std::signbit(v) && rep) r->SetRepeatedFloat(&m, f, i, 0.0F);
          if (v == 0.0F && std::signbit(v) && !rep) r->SetFloat(&m, f, 0.0F);
          break;
        }
        case pb::FieldDescriptor::CPPTYPE_MESSAGE:
          if (!check_numbers(rep ? *r->MutableRepeatedMessage(&m, f, i) : *r->MutableMessage(&m, f), pi, err)) {
            return false;
          }
          break;
        default: break;
      }
    }
  }
  return true;
}

// ---- hand-written JSON for frames -----------------------------------------------------------

bool is_default(double v) {
  std::uint64_t bits;
  std::memcpy(&bits, &v, sizeof bits);
  return bits == 0;
}

// Shortest round-trip digits; NaN and the infinities as the mapping's strings.
template <typename Real>
void put_number(std::string& out, Real v) {
  if (std::isnan(v)) {
    out += "\"NaN\"";
  } else if (std::isinf(v)) {
    out += v > 0 ? "\"Infinity\"" : "\"-Infinity\"";
  } else if (v == 0 && std::signbit(v)) {
    out += "-0.0";  // "-0" reads back as the integer 0: the sign would be lost
  } else {
    char buf[32];
    const auto res = std::to_chars(buf, buf + sizeof buf, v);
    out.append(buf, res.ptr);
  }
}

void put_integer(std::string& out, long long v) {
  char buf[24];
  const auto res = std::to_chars(buf, buf + sizeof buf, v);
  out.append(buf, res.ptr);
}

// Writes `"name":value` with a leading comma when needed, skipping defaults as protobuf does.
struct JsonObjectWriter {
  std::string& out;
  bool first = true;
  void key(const char* name) {
    if (!first) out += ',';
    first = false;
    out += '"';
    out += name;
    out += "\":";
  }
  void number(const char* name, double v) {
    if (is_default(v)) return;
    key(name);
    put_number(out, v);
  }
  void integer(const char* name, long long v) {
    if (v == 0) return;
    key(name);
    put_integer(out, v);
  }
  // always present (as protobuf's printer shows a set message), "{}" when both are zero
  void vec2(const char* name, const Eigen::Vector2d& v) {
    key(name);
    out += '{';
    JsonObjectWriter inner{out};
    inner.number("x", v.x());
    inner.number("z", v.y());
    out += '}';
  }
  void pair(const char* name, const double (&v)[2]) {
    key(name);
    out += '[';
    put_number(out, v[0]);
    out += ',';
    put_number(out, v[1]);
    out += ']';
  }
};

// The protobuf wire format written by hand, as the generated serializer writes it: fields in
// number order, a proto3 scalar left out when it is zero (a double when its bits are all zero, so
// -0.0 is written), a present message always written, packed repeated doubles. Written through
// a pointer into a buffer sized for the longest body, then cut to length: no per-byte checks.
static_assert(std::endian::native == std::endian::little, "fixed64 is written as the host's bytes");

class WireWriter {
 public:
  enum Type : std::uint32_t { kVarint = 0, kFixed64 = 1, kLengthDelimited = 2 };
  explicit WireWriter(char* at) : p_(at) {}
  char* end() const { return p_; }

  void varint(std::uint64_t v) {
    while (v >= 0x80) {
      *p_++ = static_cast<char>((v & 0x7f) | 0x80);
      v >>= 7;
    }
    *p_++ = static_cast<char>(v);
  }
  void tag(std::uint32_t field, Type type) { varint((field << 3) | type); }
  void fixed64(double v) {
    const std::uint64_t bits = std::bit_cast<std::uint64_t>(v);
    std::memcpy(p_, &bits, sizeof bits);
    p_ += sizeof bits;
  }
  void double_field(std::uint32_t field, double v) {
    if (std::bit_cast<std::uint64_t>(v) == 0) return;
    tag(field, kFixed64);
    fixed64(v);
  }
  // int32 and enum: a negative value is its 64-bit two's complement, ten bytes
  void int32_field(std::uint32_t field, std::int32_t v) {
    if (v == 0) return;
    tag(field, kVarint);
    varint(static_cast<std::uint64_t>(static_cast<std::int64_t>(v)));
  }
  void uint32_field(std::uint32_t field, std::uint32_t v) {
    if (v == 0) return;
    tag(field, kVarint);
    varint(v);
  }
  // a Vec2 message: x = 1, z = 2
  void vec2_field(std::uint32_t field, const Eigen::Vector2d& v) {
    tag(field, kLengthDelimited);
    *p_++ = static_cast<char>((std::bit_cast<std::uint64_t>(v.x()) != 0 ? 9 : 0) +
                              (std::bit_cast<std::uint64_t>(v.y()) != 0 ? 9 : 0));
    double_field(1, v.x());
    double_field(2, v.y());
  }
  void packed_pair(std::uint32_t field, const double (&v)[2]) {
    tag(field, kLengthDelimited);
    *p_++ = static_cast<char>(2 * sizeof(double));
    fixed64(v[0]);
    fixed64(v[1]);
  }
  void bytes_field(std::uint32_t field, std::string_view v) {
    if (v.empty()) return;
    tag(field, kLengthDelimited);
    varint(v.size());
    std::memcpy(p_, v.data(), v.size());
    p_ += v.size();
  }

 private:
  char* p_;
};

// The longest body, bytes, besides the run id: tags of up to 2 bytes, varints of up to 10,
// seven Vec2s of up to 21 (two of them knees), five doubles, two packed pairs.
constexpr std::size_t kMaxBinaryBodyBytes = (2 + 10) + 5 * (2 + 8) + 7 * (2 + 1 + 18) + 2 * (2 + 1 + 16) + 3 * (2 + 10);

// v1::Frame without its per-subscription fields (1, 3, 4), as to_proto fills it.
std::string encode_binary_frame_body(const biped::Frame& f, std::string_view run_id) {
  std::string out(kMaxBinaryBodyBytes + run_id.size(), '\0');
  WireWriter w(out.data());
  w.bytes_field(2, run_id);
  w.double_field(5, f.t);
  w.vec2_field(6, f.cm);
  w.vec2_field(7, f.cm_velocity);
  w.vec2_field(8, f.grf);
  w.vec2_field(9, f.stance_leg >= 0 ? f.foot[f.stance_leg] : Eigen::Vector2d::Zero());
  w.int32_field(10, f.phase == biped::Phase::kStance ? v1::PHASE_STANCE : v1::PHASE_FLIGHT);
  w.int32_field(11, f.stance_leg);
  w.vec2_field(12, f.hip);
  w.double_field(13, f.pitch);
  w.packed_pair(14, f.leg_angle);
  w.packed_pair(15, f.leg_length);
  w.double_field(16, f.eri);
  w.uint32_field(17, static_cast<std::uint32_t>(f.steps));
  w.int32_field(18, f.slide);
  if (f.has_knees) {
    for (const Eigen::Vector2d& k : f.knee) w.vec2_field(19, k);
  }
  out.resize(static_cast<std::size_t>(w.end() - out.data()));
  return out;
}

}  // namespace

namespace {

// JSON the decoder refuses before looking at its fields: a key twice in one object (which
// value counts would be a guess) and nesting deeper than any message of the schema needs.
constexpr int kMaxJsonDepth = 32;

struct JsonShapeError {
  std::string code, message, field;
};

// `request_id` gets the top-level requestId as soon as it is read, so that an error about the
// rest of the message can still name its request.
Json parse_strict_json(std::string_view data, std::string& request_id) {
  struct Level {
    bool object;
    std::vector<std::string> keys;  // an object's keys so far
    std::size_t elements = 0;       // an array's elements read so far
  };
  std::vector<Level> levels;
  // the path of the value the parser is in, within the first `n` levels
  auto path = [&levels](std::size_t n) {
    std::string out;
    for (std::size_t i = 0; i < n; ++i) {
      const Level& l = levels[i];
      if (!l.object) {
        out = out + "[" + std::to_string(l.elements) + "]";
      } else if (!l.keys.empty()) {
        out = join(out, l.keys.back());
      }
    }
    return out;
  };
  auto element_done = [&levels] {
    if (!levels.empty() && !levels.back().object) ++levels.back().elements;
  };
  auto on_event = [&](int depth, Json::parse_event_t event, Json& parsed) {
    switch (event) {
      case Json::parse_event_t::object_start:
      case Json::parse_event_t::array_start:
        if (depth >= kMaxJsonDepth) {
          throw JsonShapeError{"too_deep",
                               "the message nests objects and arrays deeper than " +
                                   std::to_string(kMaxJsonDepth) + " levels",
                               ""};
        }
        levels.push_back({event == Json::parse_event_t::object_start, {}});
        break;
      case Json::parse_event_t::object_end:
      case Json::parse_event_t::array_end:
        if (!levels.empty()) levels.pop_back();
        element_done();
        break;
      case Json::parse_event_t::key: {
        const std::string& key = parsed.get_ref<const std::string&>();
        Level& level = levels.back();
        if (std::find(level.keys.begin(), level.keys.end(), key) != level.keys.end()) {
          const std::string field = join(path(levels.size() - 1), key);
          throw JsonShapeError{"duplicate_key", "'" + field + "' appears twice in one object", field};
        }
        level.keys.push_back(key);
        break;
      }
      case Json::parse_event_t::value:
        if (levels.size() == 1 && levels.back().object && !levels.back().keys.empty() && parsed.is_string() &&
            (levels.back().keys.back() == "requestId" || levels.back().keys.back() == "request_id") &&
            request_id.empty()) {
          request_id = parsed.get<std::string>();
        }
        element_done();
        break;
    }
    return true;
  };
  try {
    return Json::parse(data.begin(), data.end(), on_event);
  } catch (const Json::out_of_range&) {
    // the parser refuses a number whose value is beyond a double (1e400) before any callback
    // sees it: the levels still say where it stands
    const std::string field = path(levels.size());
    throw JsonShapeError{"invalid_value",
                         (field.empty() ? std::string("") : field + ": ") +
                             "a number beyond the range of a double (magnitude at most "
                             "1.7976931348623157e308)",
                         field};
  }
}

}  // namespace

bool decode_client(std::string_view data, Encoding encoding, v1::ClientMessage& out,
                   CodecError& err, std::string& request_id) {
  out.Clear();
  request_id.clear();
  if (encoding == Encoding::kBinary) {
    if (!out.ParseFromArray(data.data(), static_cast<int>(data.size()))) return not_protobuf(err);
    request_id = out.request_id();
    pb::io::CodedInputStream wire(reinterpret_cast<const std::uint8_t*>(data.data()),
                                  static_cast<int>(data.size()));
    if (!check_wire(wire, out.GetDescriptor(), "", err)) return false;
  } else {
    Json j;
    try {
      j = parse_strict_json(data, request_id);
    } catch (const JsonShapeError& e) {
      return fail(err, e.code, e.message, e.field);
    } catch (const Json::exception& e) {
      return fail(err, "malformed_json", std::string("text message is not JSON: ") + e.what(), "");
    }
    if (j.is_object()) {
      auto it = j.find("requestId");
      if (it == j.end()) it = j.find("request_id");
      if (it != j.end() && it->is_string()) request_id = it->get<std::string>();
    }
    if (!check_json_message(j, out.GetDescriptor(), "", err)) return false;
    pb::util::JsonParseOptions options;
    options.ignore_unknown_fields = false;
    const auto status = pb::util::JsonStringToMessage(
        pb::StringPiece(data.data(), data.size()), &out, options);
    if (!status.ok()) {
      return fail(err, "invalid_message", std::string(status.message().data(), status.message().size()), "");
    }
  }
  if (!check_numbers(out, "", err)) return false;
  if (out.body_case() == v1::ClientMessage::BODY_NOT_SET) {
    return fail(err, "missing_body",
                "a ClientMessage needs one of hello, createRun, listRuns, getRun, controlRun, "
                "setParams, subscribe, unsubscribe",
                "");
  }
  return true;
}

namespace {

// ---- proto3 JSON by reflection ------------------------------------------------------------
// protobuf's printer (util::MessageToJsonString) resolves the message's types anew on every
// call: about 100 us for an event with its step metrics, most of the cost of a stream. This
// writer walks the message by reflection and writes the canonical mapping directly (json_name
// keys, defaults omitted, enums by name, 64-bit integers as strings, NaN and infinities as
// strings, bytes in base64). Messages with maps or well-known types go to protobuf's printer.

bool reflective_json_supported(const pb::Descriptor* d, int depth = 0) {
  if (depth > 16 || d->file()->package() == "google.protobuf") return false;
  for (int i = 0; i < d->field_count(); ++i) {
    const pb::FieldDescriptor* f = d->field(i);
    if (f->is_map()) return false;
    if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_MESSAGE &&
        f->message_type() != d && !reflective_json_supported(f->message_type(), depth + 1)) {
      return false;
    }
  }
  return true;
}

void put_json_string(std::string& out, const std::string& v) {
  out += '"';
  for (const char ch : v) {
    const auto c = static_cast<unsigned char>(ch);
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\r': out += "\\r"; break;
      case '\t': out += "\\t"; break;
      case '\b': out += "\\b"; break;
      case '\f': out += "\\f"; break;
      default:
        if (c < 0x20) {
          static const char kHex[] = "0123456789abcdef";
          out += "\\u00";
          out += kHex[c >> 4];
          out += kHex[c & 15];
        } else {
          out += ch;  // strings in a parsed or built message are valid UTF-8
        }
    }
  }
  out += '"';
}

void put_base64(std::string& out, const std::string& v) {
  static const char kAlphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  out += '"';
  size_t i = 0;
  for (; i + 2 < v.size(); i += 3) {
    const unsigned n = (static_cast<unsigned char>(v[i]) << 16) |
                       (static_cast<unsigned char>(v[i + 1]) << 8) | static_cast<unsigned char>(v[i + 2]);
    out += kAlphabet[(n >> 18) & 63];
    out += kAlphabet[(n >> 12) & 63];
    out += kAlphabet[(n >> 6) & 63];
    out += kAlphabet[n & 63];
  }
  if (i + 1 == v.size()) {
    const unsigned n = static_cast<unsigned char>(v[i]) << 16;
    out += kAlphabet[(n >> 18) & 63];
    out += kAlphabet[(n >> 12) & 63];
    out += "==";
  } else if (i + 2 == v.size()) {
    const unsigned n = (static_cast<unsigned char>(v[i]) << 16) | (static_cast<unsigned char>(v[i + 1]) << 8);
    out += kAlphabet[(n >> 18) & 63];
    out += kAlphabet[(n >> 12) & 63];
    out += kAlphabet[(n >> 6) & 63];
    out += '=';
  }
  out += '"';
}

void write_json_message(std::string& out, const pb::Message& m);

// One value of `f`: element `index` when the field is repeated, else the single value.
void write_json_value(std::string& out, const pb::Message& m, const pb::FieldDescriptor* f, int index) {
  const pb::Reflection* r = m.GetReflection();
  const bool rep = f->is_repeated();
  switch (f->cpp_type()) {
    case pb::FieldDescriptor::CPPTYPE_DOUBLE:
      put_number(out, rep ? r->GetRepeatedDouble(m, f, index) : r->GetDouble(m, f));
      break;
    case pb::FieldDescriptor::CPPTYPE_FLOAT:
      put_number(out, rep ? r->GetRepeatedFloat(m, f, index) : r->GetFloat(m, f));
      break;
    case pb::FieldDescriptor::CPPTYPE_INT32:
      put_integer(out, rep ? r->GetRepeatedInt32(m, f, index) : r->GetInt32(m, f));
      break;
    case pb::FieldDescriptor::CPPTYPE_UINT32:
      put_integer(out, rep ? r->GetRepeatedUInt32(m, f, index) : r->GetUInt32(m, f));
      break;
    case pb::FieldDescriptor::CPPTYPE_INT64:
      out += '"';
      put_integer(out, rep ? r->GetRepeatedInt64(m, f, index) : r->GetInt64(m, f));
      out += '"';
      break;
    case pb::FieldDescriptor::CPPTYPE_UINT64: {
      const std::uint64_t v = rep ? r->GetRepeatedUInt64(m, f, index) : r->GetUInt64(m, f);
      char buf[24];
      const auto res = std::to_chars(buf, buf + sizeof buf, v);
      out += '"';
      out.append(buf, res.ptr);
      out += '"';
      break;
    }
    case pb::FieldDescriptor::CPPTYPE_BOOL:
      out += (rep ? r->GetRepeatedBool(m, f, index) : r->GetBool(m, f)) ? "true" : "false";
      break;
    case pb::FieldDescriptor::CPPTYPE_STRING: {
      std::string scratch;
      const std::string& v = rep ? r->GetRepeatedStringReference(m, f, index, &scratch)
                                 : r->GetStringReference(m, f, &scratch);
      if (f->type() == pb::FieldDescriptor::TYPE_BYTES) {
        put_base64(out, v);
      } else {
        put_json_string(out, v);
      }
      break;
    }
    case pb::FieldDescriptor::CPPTYPE_ENUM: {
      const int v = rep ? r->GetRepeatedEnumValue(m, f, index) : r->GetEnumValue(m, f);
      const pb::EnumValueDescriptor* e = f->enum_type()->FindValueByNumber(v);
      if (e != nullptr) {
        put_json_string(out, e->name());
      } else {
        put_integer(out, v);
      }
      break;
    }
    case pb::FieldDescriptor::CPPTYPE_MESSAGE:
      write_json_message(out, rep ? r->GetRepeatedMessage(m, f, index) : r->GetMessage(m, f));
      break;
  }
}

void write_json_message(std::string& out, const pb::Message& m) {
  const pb::Descriptor* d = m.GetDescriptor();
  const pb::Reflection* r = m.GetReflection();
  out += '{';
  bool first = true;
  for (int i = 0; i < d->field_count(); ++i) {
    const pb::FieldDescriptor* f = d->field(i);
    // HasField is false for a proto3 scalar at its default (bitwise, so -0.0 is printed), and
    // for an unset message or oneof member: exactly what the mapping omits
    const int n = f->is_repeated() ? r->FieldSize(m, f) : (r->HasField(m, f) ? 1 : 0);
    if (n == 0) continue;
    if (!first) out += ',';
    first = false;
    out += '"';
    out += f->json_name();
    out += "\":";
    if (f->is_repeated()) {
      out += '[';
      for (int k = 0; k < n; ++k) {
        if (k > 0) out += ',';
        write_json_value(out, m, f, k);
      }
      out += ']';
    } else {
      write_json_value(out, m, f, -1);
    }
  }
  out += '}';
}

// reflective_json_supported, remembered per message type
bool json_by_reflection(const pb::Descriptor* d) {
  thread_local std::unordered_map<const pb::Descriptor*, bool> known;
  const auto it = known.find(d);
  if (it != known.end()) return it->second;
  return known[d] = reflective_json_supported(d);
}

}  // namespace

std::string encode_json_by_reflection(const pb::Message& message) {
  std::string out;
  out.reserve(256);
  write_json_message(out, message);
  return out;
}

std::string encode(const pb::Message& message, Encoding encoding) {
  std::string out;
  if (encoding == Encoding::kBinary) {
    message.SerializeToString(&out);
  } else if (json_by_reflection(message.GetDescriptor())) {
    out = encode_json_by_reflection(message);
  } else {
    pb::util::JsonPrintOptions options;
    (void)pb::util::MessageToJsonString(message, &out, options);
  }
  return out;
}

bool decode(std::string_view data, Encoding encoding, pb::Message& out, std::string* error) {
  out.Clear();
  if (encoding == Encoding::kBinary) {
    const bool ok = out.ParseFromArray(data.data(), static_cast<int>(data.size()));
    if (!ok && error) *error = "not a valid " + out.GetDescriptor()->full_name();
    return ok;
  }
  const auto status = pb::util::JsonStringToMessage(pb::StringPiece(data.data(), data.size()), &out);
  if (!status.ok() && error) *error = status.ToString();
  return status.ok();
}

// as the recordings' state channel carries it (biped/mcap/channels.hpp)
void to_proto(const biped::Frame& f, std::string_view run_id, v1::Frame& out) { mcap::to_proto(f, run_id, out); }

std::string encode_frame_body(const biped::Frame& f, std::string_view run_id, Encoding encoding) {
  // the bytes of to_proto's message serialized, without building it (tests/server/test_codec.cpp)
  if (encoding == Encoding::kBinary) return encode_binary_frame_body(f, run_id);
  // The members after the per-subscription ones, in field-number order, without braces.
  std::string out;
  out.reserve(420);
  JsonObjectWriter w{out};
  w.key("runId");
  out += '"';
  out.append(run_id);  // run ids are server-made: letters and digits only
  out += '"';
  w.number("simTime", f.t);
  w.vec2("cm", f.cm);
  w.vec2("cmVelocity", f.cm_velocity);
  w.vec2("grf", f.grf);
  w.vec2("stanceFoot", f.stance_leg >= 0 ? f.foot[f.stance_leg] : Eigen::Vector2d::Zero());
  if (f.phase == biped::Phase::kStance) {
    w.key("phase");
    out += "\"PHASE_STANCE\"";
  }
  w.integer("stanceLeg", f.stance_leg);
  w.vec2("hip", f.hip);
  w.number("pitch", f.pitch);
  w.pair("legAngle", f.leg_angle);
  w.pair("legLength", f.leg_length);
  w.number("eri", f.eri);
  w.integer("steps", f.steps);
  w.integer("slide", f.slide);
  if (f.has_knees) {
    w.key("knee");
    out += '[';
    for (int leg = 0; leg < 2; ++leg) {
      if (leg > 0) out += ',';
      out += '{';
      JsonObjectWriter inner{out};
      inner.number("x", f.knee[leg].x());
      inner.number("z", f.knee[leg].y());
      out += '}';
    }
    out += ']';
  }
  return out;
}

std::string encode_frame_message(const std::string& body, Encoding encoding,
                                 std::string_view subscription_id, std::uint32_t seq,
                                 std::uint32_t missed) {
  std::string out;
  if (encoding == Encoding::kBinary) {
    // Frame fields 1, 3, 4 followed by the shared body; protobuf fields may come in any order.
    auto varint_bytes = [](std::uint64_t v) {
      std::size_t n = 1;
      for (; v >= 0x80; v >>= 7) ++n;
      return n;
    };
    const std::size_t head = 1 + varint_bytes(subscription_id.size()) + subscription_id.size() +
                             (seq != 0 ? 1 + varint_bytes(seq) : 0) + (missed != 0 ? 1 + varint_bytes(missed) : 0);
    const std::size_t length = head + body.size();
    out.resize(1 + varint_bytes(length) + length);
    WireWriter w(out.data());
    w.tag(11, WireWriter::kLengthDelimited);  // ServerMessage.frame
    w.varint(length);
    w.tag(1, WireWriter::kLengthDelimited);  // written even when empty, as ever
    w.varint(subscription_id.size());
    char* at = w.end();
    std::memcpy(at, subscription_id.data(), subscription_id.size());
    WireWriter rest(at + subscription_id.size());
    rest.uint32_field(3, seq);
    rest.uint32_field(4, missed);
    std::memcpy(rest.end(), body.data(), body.size());
    return out;
  }
  out.reserve(body.size() + subscription_id.size() + 64);
  out += "{\"frame\":{\"subscriptionId\":\"";
  out.append(subscription_id);
  out += '"';
  if (seq != 0) {
    out += ",\"seq\":";
    put_integer(out, seq);
  }
  if (missed != 0) {
    out += ",\"missed\":";
    put_integer(out, missed);
  }
  out += ',';
  out += body;
  out += "}}";
  return out;
}

}  // namespace biped::server
