#pragma once
// The WebSocket session: reads requests, answers each through the codec and the application
// (SessionHost), and is the single writer of its connection. What it has to send waits in an
// OutboundQueue (control replies never dropped, frames newest-wins per subscription); the
// writer takes as many queued messages as fit in one batch and writes them as whole frames in
// one write, through a WriteGate that keeps Beast's own control frames out of the batches.
// Workers hand frames and events over through the mailbox of the session's io thread; a drain
// queues all it brings, then calls deliveries_done(), so they leave in one write.
//
// The OutboundQueue is the only queue of stream messages. Whatever has been handed to the
// kernel can no longer give way to a newer frame, so a reader that stops reading must not find
// seconds of frames waiting there when it resumes. Two things see to it: the kernel keeps at
// most kUnsentBytes unsent (TCP_NOTSENT_LOWAT; without it a stalled 100 Hz reader's send queue
// held 10 s of frames, 290 KiB), and a stream message is written only if the room the reader's receive window
// has left takes it whole (peer_window), so that it is sent at once: a frame never waits in the
// kernel for a reader that has stopped; it waits here, where a newer one replaces it. Control
// replies are written whatever the window (they are never dropped, so they may as well wait in
// the kernel); a reply of megabytes goes out as the reader takes it, a few KiB at a time. While
// stream messages wait for the window, each delivery looks again, and a timer every
// kWindowPoll when none comes. SO_SNDBUF is left to the kernel's tuning: it bounds the bytes in
// flight, which a fast reader at the end of a long path needs, and with the two rules above a
// stalled reader's send queue stays empty whatever the buffer may grow to.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <memory>
#include <optional>
#include <sstream>
#include <string>

#include "biped/server/access.hpp"
#include "biped/server/codec.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/sweeps.hpp"
#include "net/mailbox.hpp"
#include "net/outbound_queue.hpp"
#include "net/session_host.hpp"
#include "net/stream_ops.hpp"
#include "net/write_gate.hpp"
#include "net/ws_session.hpp"

namespace biped::server::net {
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;

template <class Stream>
class WsSession : public std::enable_shared_from_this<WsSession<Stream>>,
                  public StreamSink,
                  public StreamTarget,
                  public SweepSink,
                  public Closable {
 public:
  WsSession(SessionHost& host, std::uint64_t id, Stream&& stream)
      : host_(host),
        limits_(host.limits()),
        metrics_(host.metrics()),
        id_(id),
        mailbox_(host.mailbox_for(boost::asio::query(stream.get_executor(), boost::asio::execution::context))),
        ws_(WriteGate<Stream>(std::move(stream))),
        queue_(limits_, metrics_),
        window_timer_(ws_.get_executor()) {}

  void run(http::request<http::string_body> req) {
    metrics_.sessions.fetch_add(1, std::memory_order_relaxed);
    websocket::stream_base::timeout t{};
    t.handshake_timeout = std::chrono::seconds(30);
    t.idle_timeout = std::chrono::milliseconds(static_cast<long>(limits_.idle_timeout_s * 1000));
    t.keep_alive_pings = true;
    ws_.set_option(t);
    // a browser that offers subprotocols (the viewer: biped.v1 and bearer.<token>) fails the
    // handshake unless one is selected; the token one is never echoed
    bool offers_biped = false;
    for (const std::string_view p : offered_subprotocols(req[http::field::sec_websocket_protocol])) {
      offers_biped |= p == kSubprotocol;
    }
    ws_.set_option(websocket::stream_base::decorator([offers_biped](websocket::response_type& res) {
      res.set(http::field::server, "biped-server");
      if (offers_biped) res.set(http::field::sec_websocket_protocol, kSubprotocol);
    }));
    // Messages up to max_message_bytes are answered; larger ones are drained and refused with
    // an error, and beyond hard_message_cap() the session closes the connection with 1009.
    // The cap is enforced here rather than by Beast's read_message_max: Beast's own failure
    // path tears the socket down without draining, so the peer's unsent bytes turn into a
    // TCP reset that destroys the close frame before the client can read it.
    ws_.read_message_max(0);
    ws_.auto_fragment(false);
    if (!limit_unsent(beast::get_lowest_layer(ws_), kUnsentBytes)) {
      spdlog::debug("connection {}: the kernel keeps its own backlog (no TCP_NOTSENT_LOWAT)", id_);
    }
    ws_.next_layer().on_beast_write_done([weak = this->weak_from_this(), executor = ws_.get_executor()] {
      boost::asio::post(executor, [weak] {
        if (auto self = weak.lock()) self->maybe_write();
      });
    });
    ws_.async_accept(req, beast::bind_front_handler(&WsSession::on_accept, this->shared_from_this()));
  }

  // StreamSink: called from worker threads; through the io thread's mailbox.
  void push_frame(std::uint64_t sub, std::shared_ptr<const std::string> body, std::uint32_t seq,
                  bool counted) override {
    mailbox_.push_frame(this->shared_from_this(), sub, std::move(body), seq, counted);
  }
  void push_event(std::uint64_t sub, const v1::Event& event, bool counted) override {
    mailbox_.push_event(this->shared_from_this(), sub, event, counted);
  }

  // StreamTarget: the mailbox's drain, on this session's io thread.
  void deliver_frame(std::uint64_t sub, const std::shared_ptr<const std::string>& body, std::uint32_t seq,
                     bool counted) override {
    queue_.push_frame(sub, body, seq, counted);  // written by deliveries_done, after the rest of the drain
  }
  void deliver_event(std::uint64_t sub, v1::Event&& event, bool counted) override {
    queue_.push_event(sub, std::move(event), counted);
  }
  void deliveries_done() override { maybe_write(); }

  // SweepSink: called from sweep threads; progress and results are never dropped.
  void push_sweep(const v1::ServerMessage& message, Encoding encoding) override {
    boost::asio::post(ws_.get_executor(), [self = this->shared_from_this(), message, encoding] {
      if (!self->finished_) self->send_control(message, encoding);
    });
  }

  void close_for_shutdown() override {
    boost::asio::post(ws_.get_executor(), [self = this->shared_from_this()] {
      self->closing_ = true;
      self->queue_.stop_streams();
      self->maybe_write();
    });
  }

 private:
  void on_accept(beast::error_code ec) {
    if (ec) {
      spdlog::info("connection {} websocket handshake failed: {}", id_, ec.message());
      return finish();
    }
    spdlog::info("connection {} websocket open", id_);
    do_read();
  }

  std::uint64_t hard_message_cap() const { return std::uint64_t{limits_.max_message_bytes} * 16; }

  void do_read() {
    if (closing_ || read_paused_) return;
    reading_ = true;
    ws_.async_read_some(buffer_, 64 * 1024, beast::bind_front_handler(&WsSession::on_read, this->shared_from_this()));
  }

  void on_read(beast::error_code ec, std::size_t bytes) {
    reading_ = false;
    if (ec) {
      if (ec == websocket::error::closed) {
        spdlog::info("connection {} closed by the client ({} {})", id_, ws_.reason().code,
                     std::string(ws_.reason().reason));
      } else {
        spdlog::info("connection {} read ended: {}", id_, ec.message());
      }
      return finish();
    }
    message_bytes_ += bytes;
    if (message_bytes_ > hard_message_cap()) {
      spdlog::info("connection {} closed: a message beyond {} bytes", id_, hard_message_cap());
      metrics_.request_errors_total.fetch_add(1, std::memory_order_relaxed);
      buffer_.clear();
      close_code_ = websocket::close_code::too_big;
      close_text_ = "message beyond " + std::to_string(hard_message_cap()) + " bytes";
      closing_ = true;
      queue_.stop_streams();
      return maybe_write();  // the close handshake drains the rest of the message
    }
    if (message_bytes_ > limits_.max_message_bytes) {
      oversized_ = true;
      buffer_.clear();
    }
    if (ws_.is_message_done()) {
      const Encoding enc = ws_.got_binary() ? Encoding::kBinary : Encoding::kJson;
      if (oversized_) {
        v1::ServerMessage reply;
        auto* e = reply.mutable_error();
        e->set_code("message_too_large");
        e->set_message("the message has " + std::to_string(message_bytes_) + " bytes; the limit is " +
                       std::to_string(limits_.max_message_bytes) + " (max-message-bytes)");
        metrics_.request_errors_total.fetch_add(1, std::memory_order_relaxed);
        send_control(reply, enc);
      } else {
        const auto data = buffer_.data();
        handle(std::string_view(static_cast<const char*>(data.data()), data.size()), enc);
      }
      buffer_.clear();
      message_bytes_ = 0;
      oversized_ = false;
    }
    if (queue_.control_bytes() > limits_.control_queue_bytes) {
      read_paused_ = true;  // resumes once the client has read its replies
      return;
    }
    do_read();
  }

  // ---- requests ----

  void reply_error(const std::string& request_id, Encoding enc, const std::string& code,
                   const std::string& message, const std::string& field, bool log = true) {
    v1::ServerMessage reply;
    reply.set_request_id(request_id);
    auto* e = reply.mutable_error();
    e->set_code(code);
    e->set_message(message);
    e->set_field(field);
    metrics_.request_errors_total.fetch_add(1, std::memory_order_relaxed);
    if (log) spdlog::info("connection {} request '{}' refused: {} {}", id_, request_id, code, message);
    send_control(reply, enc);
  }

  void handle(std::string_view data, Encoding enc) {
    metrics_.requests_total.fetch_add(1, std::memory_order_relaxed);
    v1::ClientMessage msg;
    CodecError err;
    std::string request_id;
    const bool decoded = decode_client(data, enc, msg, err, request_id);
    if (!take_request_token()) {  // bad requests count too
      metrics_.requests_rate_limited_total.fetch_add(1, std::memory_order_relaxed);
      std::ostringstream text;
      text << "more than " << limits_.max_requests_per_s << " requests/s (max-requests-per-s, burst "
           << limits_.request_burst << "): this request was not carried out; send it again later";
      // logged once per refused burst, not once per request
      const bool first = !rate_limited_;
      rate_limited_ = true;
      if (first) spdlog::warn("connection {} rate limited: {}", id_, text.str());
      return reply_error(request_id, enc, "rate_limited", text.str(), "", false);
    }
    rate_limited_ = false;
    if (!decoded) return reply_error(request_id, enc, err.code, err.message, err.field);
    v1::ServerMessage reply;
    try {
      switch (msg.body_case()) {
        case v1::ClientMessage::kSubscribe: subscribe(msg.subscribe(), enc, reply); break;
        case v1::ClientMessage::kUnsubscribe: unsubscribe(msg.unsubscribe(), reply); break;
        default: {
          std::optional<v1::ServerMessage> now = host_.handle_request(msg, enc, RequestSource{id_, this->weak_from_this()});
          if (!now) return;  // answered later, through push_sweep
          reply = std::move(*now);
          break;
        }
      }
    } catch (const RequestError& e) {
      return reply_error(msg.request_id(), enc, e.code, e.what(), e.field);
    } catch (const std::exception& e) {
      spdlog::error("connection {} request '{}' failed: {}", id_, msg.request_id(), e.what());
      return reply_error(msg.request_id(), enc, "internal", std::string("the server failed: ") + e.what(), "");
    }
    reply.set_request_id(msg.request_id());
    send_control(reply, enc);
  }

  bool take_request_token() {
    const auto now = std::chrono::steady_clock::now();
    const double elapsed = std::chrono::duration<double>(now - request_refill_).count();
    request_refill_ = now;
    request_tokens_ = std::min(static_cast<double>(limits_.request_burst),
                               request_tokens_ + elapsed * limits_.max_requests_per_s);
    if (request_tokens_ < 1.0) return false;
    request_tokens_ -= 1.0;
    return true;
  }

  void subscribe(const v1::SubscribeRequest& req, Encoding enc, v1::ServerMessage& reply) {
    if (queue_.subscription_count() >= limits_.max_subscriptions_per_connection) {
      throw RequestError("too_many_subscriptions",
                         "this connection has " + std::to_string(queue_.subscription_count()) +
                             " subscriptions (max-subscriptions-per-connection " +
                             std::to_string(limits_.max_subscriptions_per_connection) + ")");
    }
    const std::uint64_t id = host_.next_subscription_id();
    // a lossless stream (or a replayed past) is paced by credit the queue gives back as it
    // writes; register locally first: the manager pushes the first frame before it returns
    std::shared_ptr<StreamCredit> credit;
    if (req.lossless() || req.has_from_sim_time()) credit = std::make_shared<StreamCredit>(kLosslessWindow);
    const std::string id_text = queue_.add_subscription(id, req.run_id(), enc, req.max_rate_hz(), credit);
    try {
      *reply.mutable_subscribed() = host_.subscribe(req, enc, id, this->weak_from_this(), credit);
    } catch (...) {
      queue_.remove_subscription(id);
      throw;
    }
    spdlog::info("connection {} subscription {} to run {} at {} Hz", id_, id_text, req.run_id(), req.max_rate_hz());
  }

  void unsubscribe(const v1::UnsubscribeRequest& req, v1::ServerMessage& reply) {
    const std::string& text = req.subscription_id();
    std::uint64_t id = 0;
    const std::string* run_id = nullptr;
    if (text.size() > 1 && text[0] == 's') {
      try {
        id = std::stoull(text.substr(1));
        run_id = queue_.run_of(id);
      } catch (const std::exception&) {
      }
    }
    if (run_id == nullptr) {
      throw RequestError("unknown_subscription", "no subscription '" + text + "' on this connection",
                         "unsubscribe.subscriptionId");
    }
    host_.unsubscribe(*run_id, id);
    queue_.remove_subscription(id);
    reply.mutable_unsubscribed()->set_subscription_id(text);
  }

  // ---- the single writer ----

  void send_control(const v1::ServerMessage& m, Encoding enc) {
    queue_.push_control(encode(m, enc), enc == Encoding::kBinary);
    maybe_write();
  }

  void maybe_write() {
    if (writing_ || finished_) return;
    if (ws_.next_layer().beast_writing()) return;  // resumed when Beast's write completes
    if (!ws_.is_open()) return;  // the close handshake has begun: nothing may follow it
    // as many queued messages as fit in one batch: one write for all of them
    batch_.clear();
    batch_frames_ = batch_events_ = 0;
    std::size_t messages = 0;
    std::optional<PeerWindow> looked;  // the reader's window, once looked at for this batch
    while (messages < kBatchMessages && batch_.size() < kBatchBytes && take_next(looked)) {
      append_ws_frame(batch_, current_.binary, current_.data);
      batch_frames_ += current_.kind == OutboundQueue::Kind::kFrame ? 1 : 0;
      batch_events_ += current_.kind == OutboundQueue::Kind::kEvent ? 1 : 0;
      ++messages;
      current_.data.clear();
    }
    window_credit_ -= std::min(window_credit_, batch_.size());
    if (messages == 0) {
      if (queue_.stream_waiting()) return look_at_window_later();
      if (closing_ && !close_sent_) {
        close_sent_ = true;
        writing_ = true;
        ws_.async_close(websocket::close_reason(close_code_, close_text_),
                        beast::bind_front_handler(&WsSession::on_close, this->shared_from_this()));
      }
      return;
    }
    writing_ = true;
    ws_.next_layer().write_batch(boost::asio::buffer(batch_),
                                 beast::bind_front_handler(&WsSession::on_write, this->shared_from_this()));
  }

  void on_write(beast::error_code ec, std::size_t) {
    writing_ = false;
    if (ec) {
      spdlog::info("connection {} write failed: {}", id_, ec.message());
      return finish();
    }
    metrics_.ws_writes_total.fetch_add(1, std::memory_order_relaxed);
    metrics_.frames_sent_total.fetch_add(batch_frames_, std::memory_order_relaxed);
    metrics_.events_sent_total.fetch_add(batch_events_, std::memory_order_relaxed);
    if (read_paused_ && queue_.control_bytes() <= limits_.control_queue_bytes / 2) {
      read_paused_ = false;
      if (!reading_) do_read();
    }
    maybe_write();
  }

  // The next message for the batch, into current_: a control reply, or a stream message that
  // the reader's receive window takes whole after the batch so far (newest wins for the rest,
  // in the queue). The window is looked at (two system calls) only when the room known from
  // the last look does not take the message, at most once per batch.
  bool take_next(std::optional<PeerWindow>& looked) {
    for (;;) {
      const std::size_t used = batch_.size() + kMaxWsHeaderBytes;
      if (queue_.next(current_, window_credit_ > used ? window_credit_ - used : 0)) return true;
      if (!queue_.stream_waiting() || looked) break;
      looked = peer_window(beast::get_lowest_layer(ws_));
      window_credit_ = looked->room;
      largest_window_ = std::max(largest_window_, looked->window);
    }
    // a message larger than this reader's window has ever been would never fit: it goes alone,
    // once the window is all open (nothing outstanding), and the kernel sends it in pieces
    const bool never_fits = queue_.refused_bytes() + kMaxWsHeaderBytes > largest_window_;
    const bool all_open = looked && looked->room > 0 && looked->room >= largest_window_;
    return batch_.empty() && never_fits && all_open && queue_.next(current_);
  }

  // Stream messages wait for the reader's window: looked at again in kWindowPoll, unless a
  // delivery (which looks at once) comes first.
  void look_at_window_later() {
    if (window_timer_pending_) return;
    window_timer_pending_ = true;
    window_timer_.expires_after(kWindowPoll);
    window_timer_.async_wait([self = this->shared_from_this()](beast::error_code) {
      self->window_timer_pending_ = false;
      self->maybe_write();
    });
  }

  void on_close(beast::error_code ec) {
    writing_ = false;
    spdlog::info("connection {} closed ({}){}", id_, close_text_, ec ? " (" + ec.message() + ")" : "");
    // the pending read completes with `closed` and finishes the session
    if (!reading_) finish();
  }

  // Releases everything the session holds in the application; runs once.
  void finish() {
    if (finished_) return;
    finished_ = true;
    window_timer_.cancel();
    for (const auto& [id, run_id] : queue_.take_subscriptions()) host_.unsubscribe(run_id, id);
    host_.connection_closed(id_);
    metrics_.sessions.fetch_sub(1, std::memory_order_relaxed);
    metrics_.connections.fetch_sub(1, std::memory_order_relaxed);
    host_.remove_session(id_);
    close_now(beast::get_lowest_layer(ws_));
  }

  SessionHost& host_;
  const Limits& limits_;
  Metrics& metrics_;
  const std::uint64_t id_;
  Mailbox& mailbox_;
  websocket::stream<WriteGate<Stream>> ws_;
  beast::flat_buffer buffer_;
  std::size_t message_bytes_ = 0;
  bool oversized_ = false;
  bool reading_ = false;
  bool read_paused_ = false;
  bool writing_ = false;
  bool closing_ = false;
  bool close_sent_ = false;
  websocket::close_code close_code_ = websocket::close_code::going_away;
  std::string close_text_ = "server shutting down";
  bool finished_ = false;
  OutboundQueue queue_;
  // token bucket of the request rate limit
  double request_tokens_ = static_cast<double>(limits_.request_burst);
  std::chrono::steady_clock::time_point request_refill_ = std::chrono::steady_clock::now();
  bool rate_limited_ = false;
  OutboundQueue::Message current_;
  // the batch being written: whole WebSocket frames of up to kBatchMessages messages (a frame
  // in it can no longer give way to a newer one, so a slow reader's batch stays small)
  static constexpr std::size_t kBatchMessages = 16;
  // counted messages (of a lossless stream) a producer may have on their way to this queue
  static constexpr long kLosslessWindow = 64;
  static constexpr std::size_t kBatchBytes = 64 * 1024;
  std::string batch_;
  std::uint64_t batch_frames_ = 0;
  std::uint64_t batch_events_ = 0;
  // Unsent bytes the kernel may hold for this connection: a few frames (JSON frames are about
  // 560 bytes, binary ones 190), and enough that a reply of megabytes leaves in writes of a few
  // KiB without a wake-up per segment.
  static constexpr int kUnsentBytes = 4 * 1024;
  static constexpr std::size_t kMaxWsHeaderBytes = 10;  // append_ws_frame's, at most
  // bytes known to fit in the reader's receive window (its room when last looked, less what has
  // been written since); looked at again only when a stream message would not fit
  std::size_t window_credit_ = 0;
  std::size_t largest_window_ = 0;  // the reader's widest advertised window seen
  static constexpr std::chrono::milliseconds kWindowPoll{10};
  boost::asio::steady_timer window_timer_;
  bool window_timer_pending_ = false;
};

template <class Stream>
void run_ws_session(SessionHost& host, std::uint64_t connection, Stream stream,
                    http::request<http::string_body>&& request) {
  auto session = std::make_shared<WsSession<Stream>>(host, connection, std::move(stream));
  host.add_session(connection, session);
  session->run(std::move(request));
}

}  // namespace biped::server::net
