#include "net/send_queue.hpp"

#if defined(__linux__)
#include <linux/sockios.h>
#include <linux/tcp.h>
#include <netinet/in.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#endif

#include <cstddef>

namespace biped::server::net {

bool socket_limit_unsent(int socket, int bytes) {
#if defined(__linux__)
  return ::setsockopt(socket, IPPROTO_TCP, TCP_NOTSENT_LOWAT, &bytes, sizeof bytes) == 0;
#else
  (void)socket;
  (void)bytes;
  return false;
#endif
}

PeerWindow socket_peer_window(int socket) {
#if defined(__linux__)
  // What is written, then the window. An acknowledgement that arrives between the two calls
  // makes the window count from further on than what is written was counted from, so the
  // room comes out smaller than it is, never larger (the other order overstated it by the
  // bytes acknowledged in between: frames written past the window, stuck in the kernel).
  int written = 0;  // written and not yet acknowledged: in flight or unsent
  if (::ioctl(socket, SIOCOUTQ, &written) != 0 || written < 0) return {};
  tcp_info info{};
  socklen_t length = sizeof info;
  // tcpi_snd_wnd came with Linux 5.4: an older kernel fills less of the struct
  if (::getsockopt(socket, IPPROTO_TCP, TCP_INFO, &info, &length) != 0 ||
      length < offsetof(tcp_info, tcpi_snd_wnd) + sizeof info.tcpi_snd_wnd) {
    return {};
  }
  const std::size_t window = info.tcpi_snd_wnd;
  const auto outstanding = static_cast<std::size_t>(written);
  return {window > outstanding ? window - outstanding : 0, window};
#else
  (void)socket;
  return {};
#endif
}

}  // namespace biped::server::net
