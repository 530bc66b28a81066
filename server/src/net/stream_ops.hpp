#pragma once
// The few things a session does to its stream that only a TCP stream has: timeouts, shutting a
// direction of the socket, lingering closes. Sessions are templates on their stream so the
// tests run them on beast::test::stream, whose close() stands in for all of these.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/beast/core/tcp_stream.hpp>

#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>

#include <chrono>
#include <string>
#include <type_traits>

#include "net/lingering_close.hpp"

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

/// Keeps at most about `bytes` unsent in the kernel for this connection (TCP_NOTSENT_LOWAT): a
/// write completes only as the reader takes what went before, so what waits for a slow reader
/// waits in the server's own queue (where frames give way to newer ones and lossless streams
/// are paced), not in the socket. False when the kernel does not offer it.
template <class Stream>
bool limit_unsent(Stream& stream, int bytes) {
  if constexpr (kIsTcp<Stream>) {
    return ::setsockopt(stream.socket().native_handle(), IPPROTO_TCP, TCP_NOTSENT_LOWAT, &bytes, sizeof bytes) == 0;
  } else {
    (void)stream;
    (void)bytes;
    return true;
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
