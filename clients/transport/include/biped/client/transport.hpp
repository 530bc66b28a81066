#pragma once
// The C++ clients' network side (bipedctl, the load generator's set-up, the server's tests):
// one WebSocket connection to a biped-server (blocking calls, each with a timeout) and plain
// HTTP GETs for downloads. Beast stays inside transport.cpp.

#include <chrono>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>

namespace biped::client {

/// The server could not be reached, the connection was lost, or it did not answer in time.
struct ConnectionError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// ws://host:port/path split into its parts; throws std::invalid_argument on anything else.
struct Url {
  std::string host;
  std::string port;
  std::string target;
};
Url parse_url(const std::string& text);

struct WsMessage {
  bool binary = false;
  std::string data;
};

struct ConnectOptions {
  /// Non-empty: sent as `Authorization: Bearer <token>` on the upgrade request.
  std::string token;
  /// For resolving, connecting and the upgrade together.
  std::chrono::milliseconds timeout{10000};
  /// Non-zero: SO_RCVBUF in bytes, set before connecting (a small one makes a client that
  /// stops reading stall its server quickly).
  int receive_buffer = 0;
  std::string user_agent = "bipedctl";
};

class WsConnection {
 public:
  /// Connects and opens the WebSocket; throws ConnectionError saying why it could not (with
  /// the HTTP status and body of a refused upgrade).
  WsConnection(const Url& url, const ConnectOptions& options);
  ~WsConnection();
  WsConnection(const WsConnection&) = delete;
  WsConnection& operator=(const WsConnection&) = delete;

  void send(std::string_view data, bool binary);
  /// The next message, or nothing after `timeout`. Throws ConnectionError once the connection
  /// has closed (the close reason is in the message).
  std::optional<WsMessage> read(std::chrono::milliseconds timeout);
  /// Sends a normal close and waits briefly for the server's answer.
  void close();
  /// Drops the connection without a close handshake: a TCP reset, as a crashed client's.
  void abort();
  /// The close code and reason the server sent (0 and empty if none yet).
  int close_code() const;
  std::string close_reason() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct HttpResponse {
  int status = 0;
  std::string content_type;
  std::string body;
};

/// GET `target` from the url's host and port (with the token, if any).
HttpResponse http_get(const Url& url, const std::string& target, const std::string& token,
                      std::chrono::milliseconds timeout);

}  // namespace biped::client
