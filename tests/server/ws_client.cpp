// The tests' client over the C++ clients' transport (clients/transport), with the test's
// conveniences: reads that report a closed connection as nothing, and requests that keep the
// stream messages read meanwhile.
#include "ws_client.hpp"

#include <stdexcept>


namespace biped::test {

namespace {

client::Url loopback(std::uint16_t port, std::string target) {
  return {"127.0.0.1", std::to_string(port), std::move(target)};
}

}  // namespace

struct WsClient::Impl {
  Impl(std::uint16_t port, int receive_buffer, std::string target)
      : conn(loopback(port, std::move(target)), {"", 10s, receive_buffer, "biped-tests"}) {}
  client::WsConnection conn;
  bool is_closed = false;
  std::string read_error;
};

WsClient::WsClient(std::uint16_t port, int receive_buffer, std::string target)
    : impl_(std::make_unique<Impl>(port, receive_buffer, std::move(target))) {}

WsClient::~WsClient() = default;

void WsClient::send(std::string_view data, bool binary) { impl_->conn.send(data, binary); }

std::optional<Received> WsClient::read(std::chrono::milliseconds timeout) {
  Impl& m = *impl_;
  if (m.is_closed) return std::nullopt;
  try {
    auto r = m.conn.read(timeout);
    if (!r) return std::nullopt;
    return Received{r->binary, std::move(r->data)};
  } catch (const client::ConnectionError& e) {
    m.is_closed = true;
    m.read_error = e.what();
    return std::nullopt;
  }
}

bool WsClient::closed() const { return impl_->is_closed; }
int WsClient::close_code() const { return impl_->conn.close_code(); }
std::string WsClient::close_reason() const { return impl_->conn.close_reason(); }
std::string WsClient::read_error() const { return impl_->read_error; }

void WsClient::abort() {
  impl_->conn.abort();
  impl_->is_closed = true;
}

void WsClient::close() {
  impl_->conn.close();
  impl_->is_closed = true;
}

v1::ServerMessage WsClient::request(const v1::ClientMessage& message, Encoding encoding,
                                    std::chrono::milliseconds timeout) {
  send(server::encode(message, encoding), encoding == Encoding::kBinary);
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    auto r = read(std::max(left, 1ms));
    if (!r) throw std::runtime_error("no reply to request '" + message.request_id() + "'");
    v1::ServerMessage m;
    std::string error;
    if (!server::decode(r->data, r->binary ? Encoding::kBinary : Encoding::kJson, m, &error)) {
      throw std::runtime_error("undecodable server message: " + error + ": " + r->data.substr(0, 200));
    }
    // stream messages are kept for next_stream
    if (m.has_frame() || m.has_event() || m.has_analysis_progress() || m.has_analysis_result()) {
      stream.push_back(std::move(m));
      continue;
    }
    if (m.request_id() == message.request_id()) return m;
  }
}

std::optional<v1::ServerMessage> WsClient::next_stream(std::chrono::milliseconds timeout) {
  if (!stream.empty()) {
    v1::ServerMessage m = std::move(stream.front());
    stream.pop_front();
    return m;
  }
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left <= 0ms) return std::nullopt;
    auto r = read(left);
    if (!r) return std::nullopt;
    v1::ServerMessage m;
    if (!server::decode(r->data, r->binary ? Encoding::kBinary : Encoding::kJson, m)) {
      throw std::runtime_error("undecodable server message: " + r->data.substr(0, 200));
    }
    if (m.has_frame() || m.has_event() || m.has_analysis_progress() || m.has_analysis_result()) return m;
  }
}

HttpResult http_get(std::uint16_t port, const std::string& target) {
  return client::http_get(loopback(port, "/ws"), target, "", 60s);
}

}  // namespace biped::test
