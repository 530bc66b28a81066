#pragma once
// The kernel's send queue of a connected TCP socket, by descriptor: how much of it may wait
// unsent, and how much more the peer's receive window takes. Kept out of the Beast headers:
// the kernel's <linux/tcp.h> (whose tcp_info has the peer's window) cannot be included beside
// the C library's <netinet/tcp.h>, which Asio includes.

#include <cstddef>
#include <limits>

namespace biped::server::net {

/// The room when it cannot be told (not Linux, or a kernel before 5.4).
inline constexpr std::size_t kUnknownRoom = std::numeric_limits<std::size_t>::max();

/// The peer's receive window as this end sees it.
struct PeerWindow {
  /// Bytes the peer's last advertised window takes beyond what is already written (sent but
  /// unacknowledged, or unsent): what can be written now and all be sent at once. A receiver
  /// should not move the window's right edge back (RFC 9293; Linux does not), so this stays a
  /// lower bound as bytes are acknowledged. kUnknownRoom when it cannot be told.
  std::size_t room = kUnknownRoom;
  /// The peer's last advertised window, bytes; kUnknownRoom when it cannot be told.
  std::size_t window = kUnknownRoom;
};

/// Lets the kernel hold at most about `bytes` written but not yet sent (TCP_NOTSENT_LOWAT): the
/// socket is writable only below that, so a write to a reader that has stopped completes only
/// as it drains. False when the option cannot be set (it is Linux's; the write still works).
bool socket_limit_unsent(int socket, int bytes);

/// The peer's window now (TCP_INFO's tcpi_snd_wnd, and SIOCOUTQ for what is written).
PeerWindow socket_peer_window(int socket);

}  // namespace biped::server::net
