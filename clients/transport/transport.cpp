// The only translation unit of the C++ clients that includes Beast (it is slow to compile).
#include "biped/client/transport.hpp"

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

namespace biped::client {
namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

namespace {

constexpr std::uint64_t kMaxMessageBytes = 256ull * 1024 * 1024;  // a large sweep table fits

// Runs `ioc` until `done()` or the deadline; false on timeout.
template <typename Done>
bool run_until(asio::io_context& ioc, Done done, std::chrono::steady_clock::time_point deadline) {
  while (!done()) {
    const auto now = std::chrono::steady_clock::now();
    if (now >= deadline) return false;
    ioc.restart();
    ioc.run_one_for(deadline - now);
  }
  return true;
}

std::string describe(const Url& url) { return url.host + ":" + url.port; }

}  // namespace

Url parse_url(const std::string& text) {
  const std::string scheme = "ws://";
  if (text.rfind(scheme, 0) != 0) {
    throw std::invalid_argument("--url must start with ws:// (got '" + text + "')");
  }
  const std::string rest = text.substr(scheme.size());
  const auto slash = rest.find('/');
  const std::string authority = rest.substr(0, slash);
  Url u;
  u.target = slash == std::string::npos ? "/ws" : rest.substr(slash);
  const auto colon = authority.rfind(':');
  if (colon == std::string::npos) {
    u.host = authority;
    u.port = "80";
  } else {
    u.host = authority.substr(0, colon);
    u.port = authority.substr(colon + 1);
  }
  if (u.host.empty() || u.port.empty() ||
      u.port.find_first_not_of("0123456789") != std::string::npos) {
    throw std::invalid_argument("--url needs ws://HOST:PORT/PATH (got '" + text + "')");
  }
  return u;
}

struct WsConnection::Impl {
  asio::io_context ioc;
  websocket::stream<beast::tcp_stream> ws{ioc};
  beast::flat_buffer buffer;
  bool read_pending = false;
  bool read_done = false;
  beast::error_code read_ec;
  bool closed = false;
  std::string where;
};

WsConnection::WsConnection(const Url& url, const ConnectOptions& options)
    : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  m.where = describe(url);
  const std::string& token = options.token;
  const auto deadline = std::chrono::steady_clock::now() + options.timeout;
  beast::error_code ec;
  tcp::resolver resolver(m.ioc);
  const auto endpoints = resolver.resolve(url.host, url.port, ec);
  if (ec) throw ConnectionError("cannot resolve " + m.where + ": " + ec.message());
  auto& tcp_layer = beast::get_lowest_layer(m.ws);
  tcp_layer.expires_at(deadline);
  bool done = false;
  if (options.receive_buffer > 0) {
    // the option must be set on the socket that connects: the first address only
    const tcp::endpoint endpoint = *endpoints.begin();
    tcp_layer.socket().open(endpoint.protocol(), ec);
    if (!ec) tcp_layer.socket().set_option(asio::socket_base::receive_buffer_size(options.receive_buffer), ec);
    if (ec) throw ConnectionError("cannot open a socket to " + m.where + ": " + ec.message());
    tcp_layer.async_connect(endpoint, [&](beast::error_code e) {
      ec = e;
      done = true;
    });
  } else {
    tcp_layer.async_connect(endpoints, [&](beast::error_code e, const tcp::endpoint&) {
      ec = e;
      done = true;
    });
  }
  if (!run_until(m.ioc, [&] { return done; }, deadline + std::chrono::seconds(1)) || ec) {
    throw ConnectionError("cannot connect to " + m.where + ": " +
                          (ec ? ec.message() : std::string("timed out")));
  }
  m.ws.set_option(websocket::stream_base::decorator([token, agent = options.user_agent](websocket::request_type& req) {
    req.set(http::field::user_agent, agent);
    if (!token.empty()) req.set(http::field::authorization, "Bearer " + token);
  }));
  m.ws.read_message_max(kMaxMessageBytes);
  done = false;
  websocket::response_type response;
  m.ws.async_handshake(response, m.where, url.target, [&](beast::error_code e) {
    ec = e;
    done = true;
  });
  if (!run_until(m.ioc, [&] { return done; }, deadline + std::chrono::seconds(1)) || ec) {
    std::string why = ec ? ec.message() : std::string("timed out");
    if (response.result_int() != 0 && response.result_int() != 101) {
      why = "HTTP " + std::to_string(response.result_int()) + " " + std::string(response.reason());
      std::string body = response.body().substr(0, 300);
      while (!body.empty() && (body.back() == '\n' || body.back() == '\r')) body.pop_back();
      if (!body.empty()) why += ": " + body;
      if (response.result_int() == 401) why += token.empty() ? " (pass --token or set BIPED_TOKEN)" : " (the token was refused)";
    }
    throw ConnectionError("cannot open the WebSocket at " + m.where + url.target + ": " + why);
  }
  // from here on the WebSocket's own timeouts (pings) apply, not the TCP stream's
  tcp_layer.expires_never();
  m.ws.set_option(websocket::stream_base::timeout::suggested(beast::role_type::client));
}

WsConnection::~WsConnection() {
  beast::error_code ignored;
  beast::get_lowest_layer(impl_->ws).socket().close(ignored);
}

void WsConnection::send(std::string_view data, bool binary) {
  Impl& m = *impl_;
  if (m.closed) throw ConnectionError("the connection to " + m.where + " is closed");
  m.ws.binary(binary);
  beast::error_code ec;
  m.ws.write(asio::buffer(data.data(), data.size()), ec);
  if (ec) {
    m.closed = true;
    throw ConnectionError("lost the connection to " + m.where + ": " + ec.message());
  }
}

std::optional<WsMessage> WsConnection::read(std::chrono::milliseconds timeout) {
  Impl& m = *impl_;
  if (m.closed) throw ConnectionError("the connection to " + m.where + " is closed");
  if (!m.read_pending) {
    m.read_pending = true;
    m.read_done = false;
    m.ws.async_read(m.buffer, [&m](beast::error_code ec, std::size_t) {
      m.read_ec = ec;
      m.read_done = true;
    });
  }
  if (!run_until(m.ioc, [&m] { return m.read_done; }, std::chrono::steady_clock::now() + timeout)) {
    return std::nullopt;
  }
  m.read_pending = false;
  if (m.read_ec) {
    m.closed = true;
    std::string why = m.read_ec.message();
    if (m.read_ec == websocket::error::closed) {
      why = "closed by the server (" + std::to_string(m.ws.reason().code) + " " +
            std::string(m.ws.reason().reason) + ")";
    }
    throw ConnectionError("lost the connection to " + m.where + ": " + why);
  }
  WsMessage out;
  out.binary = m.ws.got_binary();
  out.data = beast::buffers_to_string(m.buffer.data());
  m.buffer.consume(m.buffer.size());
  return out;
}

void WsConnection::abort() {
  Impl& m = *impl_;
  if (m.closed) return;
  m.closed = true;
  beast::error_code ignored;
  auto& socket = beast::get_lowest_layer(m.ws).socket();
  socket.set_option(asio::socket_base::linger(true, 0), ignored);
  socket.close(ignored);
}

void WsConnection::close() {
  Impl& m = *impl_;
  if (m.closed) return;
  m.closed = true;
  bool done = false;
  m.ws.async_close(websocket::close_code::normal, [&done](beast::error_code) { done = true; });
  // a read may be pending: it completes when the close handshake does
  run_until(m.ioc, [&] { return done && (!m.read_pending || m.read_done); },
            std::chrono::steady_clock::now() + std::chrono::seconds(2));
}

int WsConnection::close_code() const { return static_cast<int>(impl_->ws.reason().code); }

std::string WsConnection::close_reason() const { return std::string(impl_->ws.reason().reason); }

HttpResponse http_get(const Url& url, const std::string& target, const std::string& token,
                      std::chrono::milliseconds timeout) {
  asio::io_context ioc;
  beast::tcp_stream stream(ioc);
  const std::string where = describe(url);
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  beast::error_code ec;
  tcp::resolver resolver(ioc);
  const auto endpoints = resolver.resolve(url.host, url.port, ec);
  if (ec) throw ConnectionError("cannot resolve " + where + ": " + ec.message());
  stream.expires_at(deadline);
  bool done = false;
  stream.async_connect(endpoints, [&](beast::error_code e, const tcp::endpoint&) {
    ec = e;
    done = true;
  });
  run_until(ioc, [&] { return done; }, deadline + std::chrono::seconds(1));
  if (!done || ec) {
    throw ConnectionError("cannot connect to " + where + ": " + (ec ? ec.message() : std::string("timed out")));
  }
  http::request<http::empty_body> req{http::verb::get, target, 11};
  req.set(http::field::host, where);
  req.set(http::field::user_agent, "bipedctl");
  if (!token.empty()) req.set(http::field::authorization, "Bearer " + token);
  req.keep_alive(false);
  beast::flat_buffer buffer;
  http::response_parser<http::string_body> parser;
  parser.body_limit(4ull * 1024 * 1024 * 1024);
  done = false;
  http::async_write(stream, req, [&](beast::error_code e, std::size_t) {
    if (e) {
      ec = e;
      done = true;
      return;
    }
    http::async_read(stream, buffer, parser, [&](beast::error_code e2, std::size_t) {
      ec = e2;
      done = true;
    });
  });
  run_until(ioc, [&] { return done; }, deadline + std::chrono::seconds(1));
  if (!done || ec) {
    throw ConnectionError("GET " + target + " from " + where + " failed: " +
                          (ec ? ec.message() : std::string("timed out")));
  }
  HttpResponse r;
  r.status = static_cast<int>(parser.get().result_int());
  r.content_type = std::string(parser.get()[http::field::content_type]);
  r.body = std::move(parser.get().body());
  return r;
}

}  // namespace biped::client
