#include "net/lingering_close.hpp"

#include <boost/asio/steady_timer.hpp>
#include <boost/asio/write.hpp>

#include <array>
#include <chrono>
#include <memory>

namespace biped::server::net {
namespace {

using tcp = boost::asio::ip::tcp;
using error_code = boost::system::error_code;

class LingeringClose : public std::enable_shared_from_this<LingeringClose> {
 public:
  LingeringClose(tcp::socket&& socket, std::string text)
      : socket_(std::move(socket)), timer_(socket_.get_executor()), text_(std::move(text)) {}

  void run() {
    timer_.expires_after(std::chrono::seconds(2));
    timer_.async_wait([self = shared_from_this()](error_code ec) {
      if (!ec) self->close();
    });
    boost::asio::async_write(socket_, boost::asio::buffer(text_), [self = shared_from_this()](error_code ec, std::size_t) {
      if (ec) return self->close();
      error_code ignored;
      self->socket_.shutdown(tcp::socket::shutdown_send, ignored);
      self->drain();
    });
  }

 private:
  void drain() {
    socket_.async_read_some(boost::asio::buffer(scratch_), [self = shared_from_this()](error_code ec, std::size_t) {
      if (ec) return self->close();
      self->drain();
    });
  }
  void close() {
    error_code ignored;
    timer_.cancel();
    socket_.close(ignored);
  }

  tcp::socket socket_;
  boost::asio::steady_timer timer_;
  std::string text_;
  std::array<char, 512> scratch_{};
};

}  // namespace

void close_lingering(tcp::socket&& socket, std::string text) {
  std::make_shared<LingeringClose>(std::move(socket), std::move(text))->run();
}

}  // namespace biped::server::net
