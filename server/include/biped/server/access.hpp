#pragma once
// Who may use the service: the access token and the WebSocket Origin check. Pure functions of
// the request's header values, so they are tested without sockets. The token is compared in
// constant time and never logged; `redact_target` takes it out of a request target before the
// target is logged.

#include <string>
#include <string_view>
#include <vector>

namespace biped::server {

/// The WebSocket subprotocol the server speaks; the viewer offers it beside `bearer.<token>`.
inline constexpr std::string_view kSubprotocol = "biped.v1";
/// Prefix of the subprotocol that carries the token (browsers cannot set Authorization on a
/// WebSocket).
inline constexpr std::string_view kTokenSubprotocolPrefix = "bearer.";

/// True when `a` equals `b`; the time taken depends on the lengths only, not on where they differ.
bool constant_time_equal(std::string_view a, std::string_view b);

/// What a request presents, each as sent (empty when absent).
struct Credentials {
  std::string_view authorization;  // the Authorization header
  std::string_view subprotocols;   // Sec-WebSocket-Protocol (comma-separated)
  std::string_view target;         // the request target, for its `token` query parameter
};

/// True when `expected` is empty (no token configured) or the request presents it: as
/// `Authorization: Bearer <token>`, as a `bearer.<token>` subprotocol, or as `?token=<token>`.
bool token_presented(const Credentials& c, std::string_view expected);

/// The subprotocols a client offered, trimmed, in order.
std::vector<std::string_view> offered_subprotocols(std::string_view header);

/// The value of query parameter `name` in a request target (percent-decoded), or "" when absent.
std::string query_parameter(std::string_view target, std::string_view name);

/// `target` with the value of any `token` query parameter replaced by "***".
std::string redact_target(std::string_view target);

/// The allow-list of origins: "" (the page's own origin only), "*" (any), or a comma-separated
/// list of origins such as "https://biped.example.org,http://localhost:5173".
struct OriginPolicy {
  explicit OriginPolicy(std::string_view allowed);
  /// A request without an Origin header (not a browser) is allowed; otherwise the origin must
  /// be on the list, or, with no list, name the same host and port the request was sent to.
  bool allows(std::string_view origin, std::string_view host) const;

 private:
  bool any_ = false;
  std::vector<std::string> allowed_;
};

}  // namespace biped::server
