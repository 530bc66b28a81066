#pragma once
// A request refused by the application: it becomes an Error reply naming the code and field.

#include <stdexcept>
#include <string>

namespace biped::server {

/// A request the server refuses; becomes an Error reply.
struct RequestError : std::runtime_error {
  RequestError(std::string code_, const std::string& message, std::string field_ = "")
      : std::runtime_error(message), code(std::move(code_)), field(std::move(field_)) {}
  std::string code;
  std::string field;
};

}  // namespace biped::server
