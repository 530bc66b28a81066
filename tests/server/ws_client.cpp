#include "ws_client.hpp"

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/connect.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include <stdexcept>

namespace biped::test {
namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

struct WsClient::Impl {
  asio::io_context ioc;
  websocket::stream<tcp::socket> ws{ioc};
  beast::flat_buffer buffer;
  bool read_pending = false;
  bool read_done = false;
  beast::error_code read_ec;
  bool is_closed = false;

  // Runs the io_context until `done` or the timeout.
  template <typename Done>
  bool run_until(Done done, std::chrono::milliseconds timeout) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    while (!done()) {
      const auto now = std::chrono::steady_clock::now();
      if (now >= deadline) return false;
      ioc.restart();
      ioc.run_one_for(deadline - now);
    }
    return true;
  }
};

WsClient::WsClient(std::uint16_t port, int receive_buffer, std::string target)
    : impl_(std::make_unique<Impl>()) {
  tcp::socket& socket = impl_->ws.next_layer();
  socket.open(tcp::v4());
  if (receive_buffer > 0) socket.set_option(asio::socket_base::receive_buffer_size(receive_buffer));
  socket.connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), port));
  impl_->ws.read_message_max(64 * 1024 * 1024);
  impl_->ws.handshake("127.0.0.1:" + std::to_string(port), target);
}

WsClient::~WsClient() {
  beast::error_code ignored;
  impl_->ws.next_layer().close(ignored);
}

void WsClient::send(std::string_view data, bool binary) {
  impl_->ws.binary(binary);
  impl_->ws.write(asio::buffer(data.data(), data.size()));
}

std::optional<Received> WsClient::read(std::chrono::milliseconds timeout) {
  Impl& m = *impl_;
  if (m.is_closed) return std::nullopt;
  if (!m.read_pending) {
    m.read_pending = true;
    m.read_done = false;
    m.ws.async_read(m.buffer, [&m](beast::error_code ec, std::size_t) {
      m.read_ec = ec;
      m.read_done = true;
    });
  }
  if (!m.run_until([&m] { return m.read_done; }, timeout)) return std::nullopt;
  m.read_pending = false;
  if (m.read_ec) {
    m.is_closed = true;
    return std::nullopt;
  }
  Received r;
  r.binary = m.ws.got_binary();
  r.data = beast::buffers_to_string(m.buffer.data());
  m.buffer.consume(m.buffer.size());
  return r;
}

bool WsClient::closed() const { return impl_->is_closed; }
int WsClient::close_code() const { return static_cast<int>(impl_->ws.reason().code); }
std::string WsClient::close_reason() const { return std::string(impl_->ws.reason().reason); }
std::string WsClient::read_error() const { return impl_->read_ec ? impl_->read_ec.message() : std::string(); }

void WsClient::close() {
  beast::error_code ec;
  impl_->ws.close(websocket::close_code::normal, ec);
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
    if (m.has_frame() || m.has_event()) {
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
    if (m.has_frame() || m.has_event()) return m;
  }
}

HttpResult http_get(std::uint16_t port, const std::string& target) {
  asio::io_context ioc;
  tcp::socket socket(ioc);
  socket.connect(tcp::endpoint(asio::ip::make_address("127.0.0.1"), port));
  http::request<http::empty_body> req{http::verb::get, target, 11};
  req.set(http::field::host, "127.0.0.1");
  req.keep_alive(false);
  http::write(socket, req);
  beast::flat_buffer buffer;
  http::response_parser<http::string_body> parser;
  parser.body_limit(1024 * 1024 * 1024);
  http::read(socket, buffer, parser);
  HttpResult r;
  r.status = static_cast<int>(parser.get().result_int());
  r.content_type = std::string(parser.get()[http::field::content_type]);
  r.body = parser.get().body();
  return r;
}

}  // namespace biped::test
