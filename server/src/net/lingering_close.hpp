#pragma once
// Writes `text` (may be empty), then closes gracefully: our side's FIN first, then whatever the
// peer still sends is read and dropped until it closes too (at most 2 s). Closing a socket
// with unread bytes in it would send a reset instead, which can destroy the answer before the
// peer reads it: a refused connection's 503, or a 400/413/431 sent in the middle of a request.

#include <boost/asio/ip/tcp.hpp>

#include <string>

namespace biped::server::net {

/// Takes the socket over; it closes itself (on the socket's executor).
void close_lingering(boost::asio::ip::tcp::socket&& socket, std::string text);

}  // namespace biped::server::net
