#pragma once
// A small blocking WebSocket and HTTP client over real loopback sockets, for the server's tests.
// Every read takes a timeout; nothing here knows the server's internals.

#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "biped/client/transport.hpp"
#include "biped/server/codec.hpp"
#include "biped/v1/biped.pb.h"

namespace biped::test {

using namespace std::chrono_literals;
using server::Encoding;

struct Received {
  bool binary = false;
  std::string data;
};

class WsClient {
 public:
  /// Connects to 127.0.0.1:port and opens /ws. A non-zero `receive_buffer` sets SO_RCVBUF
  /// before connecting (a small one makes a client that stops reading stall the server fast).
  explicit WsClient(std::uint16_t port, int receive_buffer = 0, std::string target = "/ws");
  ~WsClient();
  WsClient(const WsClient&) = delete;
  WsClient& operator=(const WsClient&) = delete;

  void send(std::string_view data, bool binary);
  /// The next message, or nothing after `timeout` or once the connection has closed.
  std::optional<Received> read(std::chrono::milliseconds timeout);
  bool closed() const;
  /// The close code and reason the server sent (0 if none).
  int close_code() const;
  // why the last read failed, empty when it did not
  std::string read_error() const;
  std::string close_reason() const;
  void close();
  /// Drops the connection with a TCP reset (no close frame).
  void abort();

  /// Sends `message` (request_id set by the caller) and reads until the reply with its
  /// request_id; stream messages read meanwhile are kept in `stream`. Throws on timeout.
  v1::ServerMessage request(const v1::ClientMessage& message, Encoding encoding,
                            std::chrono::milliseconds timeout = 10s);
  /// The next frame, event, analysis progress or result (from `stream` first), or nothing after
  /// `timeout`.
  std::optional<v1::ServerMessage> next_stream(std::chrono::milliseconds timeout);

  std::deque<v1::ServerMessage> stream;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Status, content type and body: the client transport's answer.
using HttpResult = client::HttpResponse;

/// GET `target` exactly as given (no normalisation), on a fresh connection.
HttpResult http_get(std::uint16_t port, const std::string& target);

}  // namespace biped::test
