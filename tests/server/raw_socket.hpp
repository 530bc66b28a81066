#pragma once
// A raw TCP connection to the server and the few WebSocket bytes a test writes and reads by
// hand: for what a hostile client sends, and for tests that must see the byte stream itself
// (where a frame starts, what is still in the kernel's receive buffer).

#include <netinet/in.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

namespace biped::test {

class RawSocket {
 public:
  // A non-zero `receive_buffer` sets SO_RCVBUF before connecting.
  explicit RawSocket(std::uint16_t port, int receive_buffer = 0) {
    fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
    if (fd_ >= 0 && receive_buffer > 0) {
      ::setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &receive_buffer, sizeof receive_buffer);
    }
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(port);
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (fd_ < 0 || ::connect(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
      throw std::runtime_error(std::string("connect: ") + std::strerror(errno));
    }
  }
  ~RawSocket() { close(); }
  RawSocket(const RawSocket&) = delete;
  RawSocket& operator=(const RawSocket&) = delete;

  void close() {
    if (fd_ >= 0) ::close(fd_);
    fd_ = -1;
  }
  // false once the peer has closed (EPIPE / ECONNRESET)
  bool send(std::string_view data) {
    while (!data.empty()) {
      const ssize_t n = ::send(fd_, data.data(), data.size(), MSG_NOSIGNAL);
      if (n <= 0) return false;
      data.remove_prefix(static_cast<std::size_t>(n));
    }
    return true;
  }
  // Reads what arrives within `timeout`; stops early at `until` (if given) or when the peer closes.
  std::string read(std::chrono::milliseconds timeout, std::string_view until = {}) {
    std::string out;
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) return out;
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) return out;
      char buf[8192];
      const ssize_t n = ::recv(fd_, buf, sizeof buf, 0);
      if (n <= 0) {
        peer_closed_ = true;
        return out;
      }
      out.append(buf, static_cast<std::size_t>(n));
      if (!until.empty() && out.find(until) != std::string::npos) return out;
    }
  }
  bool peer_closed() const { return peer_closed_; }
  int fd() const { return fd_; }
  // Bytes that have arrived in this socket's kernel receive buffer and are not yet read.
  std::size_t unread_bytes() const {
    int n = 0;
    return ::ioctl(fd_, FIONREAD, &n) == 0 && n > 0 ? static_cast<std::size_t>(n) : 0;
  }
  std::uint16_t local_port() const {
    sockaddr_in a{};
    socklen_t n = sizeof a;
    ::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &n);
    return ntohs(a.sin_port);
  }
  // At most `max` bytes, whatever has arrived within `timeout` (empty if nothing).
  std::string read_some(std::size_t max, std::chrono::milliseconds timeout) {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(timeout.count())) <= 0) return {};
    std::string buf(max, '\0');
    const ssize_t n = ::recv(fd_, buf.data(), max, 0);
    if (n <= 0) {
      peer_closed_ = true;
      return {};
    }
    buf.resize(static_cast<std::size_t>(n));
    return buf;
  }

 private:
  int fd_ = -1;
  bool peer_closed_ = false;
};

inline std::string upgrade_request(const std::string& target, const std::string& extra_headers = "") {
  return "GET " + target +
         " HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
         "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n" +
         extra_headers + "\r\n";
}

inline int http_status(const std::string& response) {
  if (response.rfind("HTTP/1.1 ", 0) != 0 || response.size() < 12) return 0;
  return std::stoi(response.substr(9, 3));
}

// A client frame (masked, as RFC 6455 requires of clients). `declared` overrides the length.
inline std::string ws_frame(std::uint8_t opcode, std::string_view payload, bool fin = true,
                     std::optional<std::uint64_t> declared = std::nullopt) {
  const std::uint64_t len = declared.value_or(payload.size());
  std::string f;
  f += static_cast<char>((fin ? 0x80 : 0x00) | opcode);
  if (len < 126) {
    f += static_cast<char>(0x80 | len);
  } else if (len < 65536) {
    f += static_cast<char>(0x80 | 126);
    f += static_cast<char>(len >> 8);
    f += static_cast<char>(len & 0xff);
  } else {
    f += static_cast<char>(0x80 | 127);
    for (int i = 7; i >= 0; --i) f += static_cast<char>((len >> (8 * i)) & 0xff);
  }
  const char mask[4] = {0x11, 0x22, 0x33, 0x44};
  f.append(mask, 4);
  for (std::size_t i = 0; i < payload.size(); ++i) f += static_cast<char>(payload[i] ^ mask[i % 4]);
  return f;
}

// One whole server frame (unmasked, RFC 6455 5.2) at the start of `bytes`: its opcode, its
// payload and its size with the header; nothing while it has not all arrived.
struct ServerFrame {
  std::uint8_t opcode = 0;
  std::string_view payload;
  std::size_t size = 0;
};

inline std::optional<ServerFrame> server_frame_at(std::string_view bytes) {
  if (bytes.size() < 2) return std::nullopt;
  std::uint64_t len = static_cast<unsigned char>(bytes[1]) & 0x7f;
  std::size_t header = 2;
  if (len == 126) {
    header = 4;
  } else if (len == 127) {
    header = 10;
  }
  if (bytes.size() < header) return std::nullopt;
  if (header > 2) {
    len = 0;
    for (std::size_t i = 2; i < header; ++i) len = (len << 8) | static_cast<unsigned char>(bytes[i]);
  }
  if (bytes.size() - header < len) return std::nullopt;
  return ServerFrame{static_cast<std::uint8_t>(static_cast<unsigned char>(bytes[0]) & 0x0f),
                     bytes.substr(header, static_cast<std::size_t>(len)), header + static_cast<std::size_t>(len)};
}

}  // namespace biped::test
