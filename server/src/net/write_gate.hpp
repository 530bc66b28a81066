#pragma once
// The WebSocket's next layer: a stream whose writes are gated, so that the session's own
// batches of whole WebSocket frames (several messages in one write: one syscall and one segment
// instead of one each) and the control frames Beast writes by itself (pongs to the client's
// pings, keep-alive pings, the close handshake) never interleave. Each write Beast starts is
// written whole before it completes, so no batch can fall between two of its pieces; one that
// Beast starts while a batch is on its way waits for it; and the session starts no batch while
// one of Beast's is on its way (`on_beast_write_done` resumes it). Everything runs on the
// session's io thread. `NextLayer` is beast::tcp_stream, or beast::test::stream in the tests.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/async_result.hpp>
#include <boost/asio/buffer.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core/error.hpp>
#include <boost/beast/core/role.hpp>
#include <boost/beast/websocket/teardown.hpp>

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

namespace biped::server::net {

template <class NextLayer>
class WriteGate {
 public:
  using executor_type = typename NextLayer::executor_type;

  explicit WriteGate(NextLayer&& stream) : stream_(std::move(stream)) {}

  executor_type get_executor() noexcept { return stream_.get_executor(); }
  NextLayer& next_layer() noexcept { return stream_; }
  const NextLayer& next_layer() const noexcept { return stream_; }

  template <class MutableBufferSequence, class ReadHandler>
  auto async_read_some(const MutableBufferSequence& buffers, ReadHandler&& handler) {
    return stream_.async_read_some(buffers, std::forward<ReadHandler>(handler));
  }

  // Beast's writes.
  template <class ConstBufferSequence, class WriteHandler>
  auto async_write_some(const ConstBufferSequence& buffers, WriteHandler&& handler) {
    return boost::asio::async_initiate<WriteHandler, void(boost::beast::error_code, std::size_t)>(
        [this](auto h, const ConstBufferSequence& b) {
          if (batch_in_flight_) {
            auto held = std::make_shared<decltype(h)>(std::move(h));
            waiting_.push_back([this, held, b] { start_beast_write(b, std::move(*held)); });
            return;
          }
          start_beast_write(b, std::move(h));
        },
        handler, buffers);
  }

  bool beast_writing() const { return beast_writes_ > 0; }

  /// Called (it should only post) when Beast's last write in flight completes.
  void on_beast_write_done(std::function<void()> f) { beast_write_done_ = std::move(f); }

  /// The session's batch of whole frames, written whole.
  template <class Handler>
  void write_batch(boost::asio::const_buffer batch, Handler&& handler) {
    batch_in_flight_ = true;
    boost::asio::async_write(
        stream_, batch, [this, h = std::forward<Handler>(handler)](boost::beast::error_code ec, std::size_t n) mutable {
          batch_in_flight_ = false;
          std::vector<std::function<void()>> waiting;
          waiting.swap(waiting_);
          for (auto& start : waiting) start();
          h(ec, n);
        });
  }

 private:
  template <class Buffers, class Handler>
  void start_beast_write(const Buffers& buffers, Handler&& handler) {
    ++beast_writes_;
    // Beast's operations keep only a weak hold on the stream: the session (and this gate) may
    // be gone when the write completes (aborted)
    boost::asio::async_write(stream_, buffers,
                             [this, alive = std::weak_ptr<char>(alive_), h = std::forward<Handler>(handler)](
                                 boost::beast::error_code ec, std::size_t n) mutable {
                               if (!alive.expired() && --beast_writes_ == 0 && beast_write_done_) beast_write_done_();
                               h(ec, n);  // last: it may end the session and this gate with it
                             });
  }

  NextLayer stream_;
  std::shared_ptr<char> alive_ = std::make_shared<char>();  // expires with the gate
  bool batch_in_flight_ = false;
  int beast_writes_ = 0;
  std::vector<std::function<void()>> waiting_;  // Beast's writes held back by a batch
  std::function<void()> beast_write_done_;
};

// Beast's teardown on close goes to the stream underneath (the session only closes
// asynchronously, so the blocking teardown is not needed).
template <class NextLayer, class TeardownHandler>
void async_teardown(boost::beast::role_type role, WriteGate<NextLayer>& gate, TeardownHandler&& handler) {
  using boost::beast::websocket::async_teardown;
  async_teardown(role, gate.next_layer(), std::forward<TeardownHandler>(handler));
}

// One unmasked server-to-client WebSocket frame (RFC 6455 5.2): FIN, text or binary, the payload
// length in 7, 16 or 64 bits, the payload.
inline void append_ws_frame(std::string& out, bool binary, std::string_view payload) {
  out.push_back(static_cast<char>(0x80 | (binary ? 0x2 : 0x1)));
  const std::uint64_t n = payload.size();
  if (n < 126) {
    out.push_back(static_cast<char>(n));
  } else if (n <= 0xFFFF) {
    out.push_back(static_cast<char>(126));
    out.push_back(static_cast<char>((n >> 8) & 0xFF));
    out.push_back(static_cast<char>(n & 0xFF));
  } else {
    out.push_back(static_cast<char>(127));
    for (int shift = 56; shift >= 0; shift -= 8) out.push_back(static_cast<char>((n >> shift) & 0xFF));
  }
  out.append(payload);
}

}  // namespace biped::server::net
