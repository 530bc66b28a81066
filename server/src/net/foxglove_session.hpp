#pragma once
// The Foxglove WebSocket session's entry point (the session itself: foxglove_session_impl.hpp).
// A template on the stream under the WebSocket: beast::tcp_stream, instantiated once in
// foxglove_session.cpp, or beast::test::stream in the tests.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/http/message.hpp>
#include <boost/beast/http/string_body.hpp>

#include <cstdint>
#include <string>
#include <string_view>

namespace biped::server::net {

class SessionHost;

/// The Foxglove subprotocol to answer an upgrade offering `offered` (its Sec-WebSocket-Protocol
/// header) with: foxglove.websocket.v1 or foxglove.sdk.v1, the first of them the client
/// offers; empty when it offers neither.
std::string foxglove_subprotocol(std::string_view offered);

/// Takes over an upgraded connection (already checked for the token and origin) and serves the
/// Foxglove protocol with `subprotocol` until it closes.
template <class Stream>
void run_foxglove_session(SessionHost& host, std::uint64_t connection, Stream stream, std::string subprotocol,
                          boost::beast::http::request<boost::beast::http::string_body>&& request);

extern template void run_foxglove_session<boost::beast::tcp_stream>(
    SessionHost&, std::uint64_t, boost::beast::tcp_stream, std::string,
    boost::beast::http::request<boost::beast::http::string_body>&&);

}  // namespace biped::server::net
