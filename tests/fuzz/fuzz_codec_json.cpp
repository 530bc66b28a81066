// Client messages as text frames: the canonical proto3 JSON of biped.v1.ClientMessage.
#include <cstddef>
#include <cstdint>
#include <string_view>

#include "codec_properties.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  biped::fuzz::check_decode(std::string_view(reinterpret_cast<const char*>(data), size),
                            biped::server::Encoding::kJson);
  return 0;
}
