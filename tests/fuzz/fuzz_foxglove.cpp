// Foxglove WebSocket client messages (server/include/biped/server/foxglove_protocol.hpp): each
// input decoded as a text message and as a binary one.
//
// Properties: a refusal names the problem (a non-empty message, which a status message then
// encodes whatever bytes it echoes); a decoded service call request accounts for every byte
// (13-byte header, the encoding, the payload) and its response encodes to the same shape; a
// decoded setParameters has a value for every parameter and a finite number where it is one;
// parameter names split only into a non-empty run id and key without '/'.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <variant>

#include "biped/server/foxglove_protocol.hpp"
#include "fuzz_check.hpp"

namespace fox = biped::server::foxglove;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view input(reinterpret_cast<const char*>(data), size);
  fox::ClientOp op;
  std::string error;
  if (fox::decode_text(input, op, error)) {
    if (op.kind == fox::ClientOp::Kind::kSetParameters) {
      for (const fox::Parameter& p : op.parameters) {
        FUZZ_CHECK(p.value.has_value(), "every parameter set has a value");
        if (const double* d = std::get_if<double>(&*p.value)) FUZZ_CHECK(std::isfinite(*d), "finite numbers only");
      }
      FUZZ_CHECK(!fox::parameter_values(op.parameters, op.request_id).empty(), "the answer encodes");
    }
    FUZZ_CHECK(op.kind != fox::ClientOp::Kind::kServiceCall, "a service call only in binary");
    for (const std::string& n : op.names) {
      std::string run, key;
      if (fox::split_parameter_name(n, run, key)) {
        FUZZ_CHECK(!run.empty() && !key.empty(), "a parameter name splits into a run id and a key");
        FUZZ_CHECK(run.find('/') == std::string::npos && key.find('/') == std::string::npos, "no '/' in either");
      }
    }
  } else {
    FUZZ_CHECK(!error.empty(), "a refused text message names the problem");
    FUZZ_CHECK(!fox::status(fox::Level::kError, error).empty(), "the status message encodes");
  }
  error.clear();
  if (fox::decode_binary(input, op, error)) {
    FUZZ_CHECK(op.kind == fox::ClientOp::Kind::kServiceCall, "a binary message is a service call request");
    FUZZ_CHECK(13 + op.encoding.size() + op.payload.size() == size, "every byte accounted for");
    const std::string response = fox::service_call_response(op.service_id, op.call_id, op.encoding, op.payload);
    FUZZ_CHECK(response.size() == size && response[0] == 0x03 && input.substr(1) == std::string_view(response).substr(1),
               "the response has the request's shape");
  } else {
    FUZZ_CHECK(!error.empty(), "a refused binary message names the problem");
    FUZZ_CHECK(!fox::status(fox::Level::kError, error).empty(), "the status message encodes");
  }
  return 0;
}
