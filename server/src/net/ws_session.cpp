// The WebSocket session on TCP, compiled once here (Beast is heavy: each translation unit that
// instantiates a session costs 15-20 s).
#include "net/ws_session_impl.hpp"

namespace biped::server::net {

template void run_ws_session<beast::tcp_stream>(SessionHost&, std::uint64_t, beast::tcp_stream,
                                                http::request<http::string_body>&&);

}  // namespace biped::server::net
