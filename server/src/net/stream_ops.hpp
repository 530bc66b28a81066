#pragma once
// The few things a session does to its stream that only a TCP stream has: timeouts, shutting a
// direction of the socket, lingering closes, the kernel's send queue. Sessions are templates on
// their stream so the tests run them on beast::test::stream, whose close() stands in for all of
// these (and whose send queue has no bound and no peer window).

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/beast/core/tcp_stream.hpp>

#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>

#include <chrono>
#include <string>
#include <type_traits>

#include "net/lingering_close.hpp"
#include "net/send_queue.hpp"

namespace biped::server::net {

template <class Stream>
inline constexpr bool kIsTcp = std::is_same_v<Stream, boost::beast::tcp_stream>;

/// Bounds the stream's next operations (HTTP: the request's header timeout, an answer's write).
template <class Stream>
void expire_after(Stream& stream, std::chrono::steady_clock::duration d) {
  if constexpr (kIsTcp<Stream>) stream.expires_after(d);
}

template <class Stream>
void expire_never(Stream& stream) {
  if constexpr (kIsTcp<Stream>) stream.expires_never();
}

/// At most about `bytes` written may wait unsent in the kernel (net/send_queue.hpp); false
/// when a TCP socket would not take the option.
template <class Stream>
bool limit_unsent(Stream& stream, int bytes) {
  if constexpr (kIsTcp<Stream>) {
    return socket_limit_unsent(stream.socket().native_handle(), bytes);
  } else {
    return true;
  }
}

/// The peer's receive window: what it still takes beyond what is written (net/send_queue.hpp).
template <class Stream>
PeerWindow peer_window(Stream& stream) {
  if constexpr (kIsTcp<Stream>) {
    return socket_peer_window(stream.socket().native_handle());
  } else {
    return {};
  }
}

/// Shuts both directions and closes: the session is over.
template <class Stream>
void close_now(Stream& stream) {
  boost::beast::error_code ignored;
  if constexpr (kIsTcp<Stream>) {
    stream.socket().shutdown(boost::asio::ip::tcp::socket::shutdown_both, ignored);
    stream.socket().close(ignored);
  } else {
    stream.close();
  }
}

/// Our FIN, then the socket closes (the peer sent nothing more we would read).
template <class Stream>
void close_after_send(Stream& stream) {
  boost::beast::error_code ignored;
  if constexpr (kIsTcp<Stream>) {
    stream.socket().shutdown(boost::asio::ip::tcp::socket::shutdown_send, ignored);
    stream.socket().close(ignored);
  } else {
    stream.close();
  }
}

/// Ends the pending read (shutdown): both directions shut, the operations cancelled.
template <class Stream>
void cancel_for_shutdown(Stream& stream) {
  boost::beast::error_code ignored;
  if constexpr (kIsTcp<Stream>) {
    stream.socket().shutdown(boost::asio::ip::tcp::socket::shutdown_both, ignored);
    stream.cancel();
  } else {
    stream.close();
  }
}

/// After an answer that ends the connection: the peer may still be sending, so the close
/// lingers until it has read the answer (lingering_close.hpp).
template <class Stream>
void close_after_answer(Stream& stream) {
  if constexpr (kIsTcp<Stream>) {
    close_lingering(stream.release_socket(), std::string());
  } else {
    stream.close();
  }
}

}  // namespace biped::server::net
