#pragma once
// The WebSocket session's entry point (the session itself: ws_session_impl.hpp). A template
// on the stream under the WebSocket: beast::tcp_stream, instantiated once in ws_session.cpp,
// or beast::test::stream in the tests.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/http/message.hpp>
#include <boost/beast/http/string_body.hpp>

#include <cstdint>

namespace biped::server::net {

class SessionHost;

/// Takes over an upgraded connection: answers the upgrade `request` (already checked for the
/// token and origin), registers with `host`, and serves the WebSocket API until it closes.
template <class Stream>
void run_ws_session(SessionHost& host, std::uint64_t connection, Stream stream,
                    boost::beast::http::request<boost::beast::http::string_body>&& request);

extern template void run_ws_session<boost::beast::tcp_stream>(
    SessionHost&, std::uint64_t, boost::beast::tcp_stream,
    boost::beast::http::request<boost::beast::http::string_body>&&);

}  // namespace biped::server::net
