// The HTTP session on TCP, compiled once here; it hands upgrades to the WebSocket session
// compiled in ws_session.cpp.
#include "net/http_session_impl.hpp"

namespace biped::server::net {

template void run_http_session<beast::tcp_stream>(SessionHost&, std::uint64_t, beast::tcp_stream, bool);

}  // namespace biped::server::net
