#pragma once
// The HTTP session's entry point (the session itself: http_session_impl.hpp). A template on
// the stream: beast::tcp_stream, instantiated once in http_session.cpp, or beast::test::stream
// in the tests.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/beast/core/tcp_stream.hpp>

#include <cstdint>

namespace biped::server::net {

class SessionHost;

/// Serves HTTP on an accepted connection (static viewer, probes, metrics, downloads) until it
/// closes or upgrades to the WebSocket at /ws (or the Foxglove protocol at /foxglove; at any
/// path when `foxglove_port`). Registers with `host`; the connection was already counted in
/// Metrics::connections, which the session gives back when it ends.
template <class Stream>
void run_http_session(SessionHost& host, std::uint64_t connection, Stream stream, bool foxglove_port = false);

extern template void run_http_session<boost::beast::tcp_stream>(SessionHost&, std::uint64_t,
                                                                 boost::beast::tcp_stream, bool);

}  // namespace biped::server::net
