// The network side: listener -> HTTP session -> (upgrade on /ws) -> WebSocket session, after
// Beast's advanced server example. Each session lives on its own strand; other threads only
// post onto it, except the workers' frames and events, which go through the mailbox of the
// session's io thread (see Mailbox). A WebSocket session has a single writer draining, in this order, control
// replies (never dropped; reading pauses while too many wait), then for each subscription in
// turn its queued events and frames in the order they happened. A subscription keeps a few
// unsent frames (enough to ride out a short stall); beyond that the oldest is dropped for the
// newest and counted as missed. Beast is kept to this one translation unit.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/signal_set.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <deque>
#include <fstream>
#include <functional>
#include <list>
#include <map>
#include <mutex>
#include <optional>
#include <sstream>
#include <thread>
#include <vector>

#include "biped/server/access.hpp"
#include "biped/server/codec.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/metrics.hpp"
#include "biped/server/server.hpp"
#include "biped/server/static_files.hpp"
#include "biped/server/sweeps.hpp"
#include "thread_name.hpp"

namespace biped::server {
namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;

// Anything the server must reach at shutdown.
class Closable {
 public:
  virtual ~Closable() = default;
  virtual void close_for_shutdown() = 0;
};

// What a mailbox delivers to: a WebSocket session, called on its io thread.
class StreamTarget {
 public:
  virtual ~StreamTarget() = default;
  virtual void deliver_frame(std::uint64_t sub, const std::shared_ptr<const std::string>& body,
                             std::uint32_t seq) = 0;
  virtual void deliver_event(std::uint64_t sub, v1::Event&& event) = 0;
  /// After a drain's deliveries (once or more per target): starts writing what they queued, so
  /// that everything one drain brings a connection leaves in one write.
  virtual void deliveries_done() = 0;
};

// Frames and events from the workers for the sessions of one io_context. A worker appends
// under a mutex and posts a drain only when the box was empty (and, inside a HandOverBatch,
// only when the batch closes), so the io thread takes what several ticks of several runs
// produced in one go: one cross-thread wake-up (an epoll_ctl and a futex on the io thread's
// reactor) for many messages instead of one per message, and no allocation per message. Each io_context is run by exactly one thread (Server::run), so the
// drain calling a session directly is as serial as a post to the session's strand.
class Mailbox {
 public:
  explicit Mailbox(asio::io_context& context) : context_(context) {}

  asio::io_context& context() const { return context_; }

  void push_frame(std::shared_ptr<StreamTarget> to, std::uint64_t sub,
                  std::shared_ptr<const std::string> body, std::uint32_t seq) {
    push({std::move(to), sub, std::move(body), seq, {}});
  }
  void push_event(std::shared_ptr<StreamTarget> to, std::uint64_t sub, const v1::Event& event) {
    push({std::move(to), sub, nullptr, 0, event});
  }

 private:
  struct Delivery {
    std::shared_ptr<StreamTarget> to;
    std::uint64_t sub = 0;
    std::shared_ptr<const std::string> body;  // a frame; null for an event
    std::uint32_t seq = 0;
    v1::Event event;
  };

  void push(Delivery&& d) {
    bool post = false;
    {
      std::lock_guard lock(mu_);
      pending_.push_back(std::move(d));
      post = !posted_;
      posted_ = true;
    }
    if (!post) return;
    // inside a worker's batch the drain is posted when the batch closes
    if (HandOverBatch::open()) {
      HandOverBatch::defer(this, [](void* box) { static_cast<Mailbox*>(box)->post_drain(); });
    } else {
      post_drain();
    }
  }

  void post_drain() {
    asio::post(context_, [this] { drain(); });
  }

  void drain() {
    {
      std::lock_guard lock(mu_);
      draining_.swap(pending_);
      posted_ = false;
    }
    for (Delivery& d : draining_) {
      if (d.body) {
        d.to->deliver_frame(d.sub, d.body, d.seq);
      } else {
        d.to->deliver_event(d.sub, std::move(d.event));
      }
    }
    StreamTarget* last = nullptr;
    for (const Delivery& d : draining_) {
      if (d.to.get() != last) d.to->deliveries_done();
      last = d.to.get();
    }
    draining_.clear();  // keeps its capacity for the next swap
  }

  asio::io_context& context_;
  std::mutex mu_;
  std::vector<Delivery> pending_;   // guarded by mu_
  bool posted_ = false;             // guarded by mu_: a drain is queued
  std::vector<Delivery> draining_;  // the io thread's
};

struct Server::Impl {
  explicit Impl(Config c)
      : config(std::move(c)), origins(config.allowed_origins), manager(config, metrics), sweeps(config) {
    config.io_threads = resolved_io_threads(config.io_threads);
    for (unsigned i = 1; i < config.io_threads; ++i) {
      session_contexts.push_back(std::make_unique<asio::io_context>(1));
      session_work.push_back(asio::make_work_guard(*session_contexts.back()));
    }
    mailboxes.push_back(std::make_unique<Mailbox>(ioc));
    for (auto& context : session_contexts) mailboxes.push_back(std::make_unique<Mailbox>(*context));
  }

  // The mailbox of the io_context an executor belongs to.
  Mailbox& mailbox_of(const asio::any_io_executor& executor) {
    const asio::execution_context* context = &asio::query(executor, asio::execution::context);
    for (auto& box : mailboxes) {
      if (&box->context() == context) return *box;
    }
    throw std::logic_error("a session on an io_context the server does not run");
  }

  Config config;
  OriginPolicy origins;
  Metrics metrics;
  Manager manager;
  Sweeps sweeps;
  std::filesystem::path web_root;
  std::atomic<bool> accepting{false};
  std::atomic<bool> shutting_down{false};
  std::atomic<std::uint64_t> next_connection{1};
  std::mutex sessions_mu;
  std::map<std::uint64_t, std::weak_ptr<Closable>> sessions;
  // The io_contexts are declared after everything a session touches: destroying one destroys
  // the sessions still queued in it.
  // One io_context per further io thread; connections are dealt round-robin over `ioc` and
  // these, so each connection's handlers stay on one thread (a shared io_context run by several
  // threads kept most of the work on one of them: a completed write continues on its thread).
  // Declared before `ioc`, so they outlive it: a pending accept in `ioc` holds a socket of one.
  std::vector<std::unique_ptr<asio::io_context>> session_contexts;
  std::vector<asio::executor_work_guard<asio::io_context::executor_type>> session_work;
  asio::io_context ioc;
  unsigned next_context = 0;  // on the listener strand
  // after the io_contexts: destroyed first, releasing the sessions they still hold
  std::vector<std::unique_ptr<Mailbox>> mailboxes;
  // the listener's own strand: accepts, shutdown and its polling never run concurrently,
  // however many io threads there are
  asio::strand<asio::io_context::executor_type> listener_strand{asio::make_strand(ioc)};
  tcp::acceptor acceptor{listener_strand};
  std::uint16_t bound_port = 0;

  void add_session(std::uint64_t id, const std::shared_ptr<Closable>& s) {
    std::lock_guard lock(sessions_mu);
    sessions[id] = s;
  }
  void remove_session(std::uint64_t id) {
    std::lock_guard lock(sessions_mu);
    sessions.erase(id);
  }

  void do_accept();
  void on_accept(beast::error_code ec, tcp::socket socket);
  void begin_shutdown();
  void poll_shutdown();
  asio::steady_timer shutdown_timer{listener_strand};
  std::chrono::steady_clock::time_point shutdown_deadline;
};

namespace {

bool starts_with(std::string_view s, std::string_view p) { return s.substr(0, p.size()) == p; }

// ---- WebSocket session ------------------------------------------------------------------------

// The WebSocket's next layer: a tcp_stream whose writes are gated, so that the session's own
// batches of whole WebSocket frames (several messages in one write: one syscall and one segment
// instead of one each) and the control frames Beast writes by itself (pongs to the client's
// pings, keep-alive pings, the close handshake) never interleave. Each write Beast starts is
// written whole before it completes, so no batch can fall between two of its pieces; one that
// Beast starts while a batch is on its way waits for it; and the session starts no batch while
// one of Beast's is on its way (`on_beast_write_done` resumes it). Everything runs on the
// session's io thread.
class WriteGate {
 public:
  using executor_type = beast::tcp_stream::executor_type;

  explicit WriteGate(beast::tcp_stream&& stream) : stream_(std::move(stream)) {}

  executor_type get_executor() noexcept { return stream_.get_executor(); }
  beast::tcp_stream& next_layer() noexcept { return stream_; }
  const beast::tcp_stream& next_layer() const noexcept { return stream_; }

  template <class MutableBufferSequence, class ReadHandler>
  auto async_read_some(const MutableBufferSequence& buffers, ReadHandler&& handler) {
    return stream_.async_read_some(buffers, std::forward<ReadHandler>(handler));
  }

  // Beast's writes.
  template <class ConstBufferSequence, class WriteHandler>
  auto async_write_some(const ConstBufferSequence& buffers, WriteHandler&& handler) {
    return asio::async_initiate<WriteHandler, void(beast::error_code, std::size_t)>(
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
  void write_batch(asio::const_buffer batch, Handler&& handler) {
    batch_in_flight_ = true;
    asio::async_write(stream_, batch,
                      [this, h = std::forward<Handler>(handler)](beast::error_code ec, std::size_t n) mutable {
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
    asio::async_write(stream_, buffers,
                      [this, alive = std::weak_ptr<char>(alive_), h = std::forward<Handler>(handler)](
                          beast::error_code ec, std::size_t n) mutable {
                        if (!alive.expired() && --beast_writes_ == 0 && beast_write_done_) beast_write_done_();
                        h(ec, n);  // last: it may end the session and this gate with it
                      });
  }

  beast::tcp_stream stream_;
  std::shared_ptr<char> alive_ = std::make_shared<char>();  // expires with the gate
  bool batch_in_flight_ = false;
  int beast_writes_ = 0;
  std::vector<std::function<void()>> waiting_;  // Beast's writes held back by a batch
  std::function<void()> beast_write_done_;
};

// Beast's teardown on close goes to the TCP stream underneath (the session only closes
// asynchronously, so the blocking teardown is not needed).
template <class TeardownHandler>
void async_teardown(beast::role_type role, WriteGate& gate, TeardownHandler&& handler) {
  using beast::websocket::async_teardown;
  async_teardown(role, gate.next_layer(), std::forward<TeardownHandler>(handler));
}


// One unmasked server-to-client WebSocket frame (RFC 6455 5.2): FIN, text or binary, the payload
// length in 7, 16 or 64 bits, the payload.
void append_ws_frame(std::string& out, bool binary, std::string_view payload) {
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

class WsSession : public std::enable_shared_from_this<WsSession>,
                  public StreamSink,
                  public StreamTarget,
                  public SweepSink,
                  public Closable {
 public:
  WsSession(Server::Impl& server, std::uint64_t id, beast::tcp_stream&& stream)
      : server_(server),
        limits_(server.config.limits),
        id_(id),
        mailbox_(server.mailbox_of(stream.get_executor())),
        ws_(std::move(stream)) {}

  ~WsSession() override {
    server_.metrics.queue_bytes.fetch_sub(static_cast<std::int64_t>(control_bytes_ + stream_bytes_),
                                          std::memory_order_relaxed);
  }

  void run(http::request<http::string_body> req) {
    server_.metrics.sessions.fetch_add(1, std::memory_order_relaxed);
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
    ws_.next_layer().on_beast_write_done([weak = weak_from_this(), executor = ws_.get_executor()] {
      asio::post(executor, [weak] {
        if (auto self = weak.lock()) self->maybe_write();
      });
    });
    ws_.async_accept(req, beast::bind_front_handler(&WsSession::on_accept, shared_from_this()));
  }

  // StreamSink: called from worker threads; through the io thread's mailbox.
  void push_frame(std::uint64_t sub, std::shared_ptr<const std::string> body,
                  std::uint32_t seq) override {
    mailbox_.push_frame(shared_from_this(), sub, std::move(body), seq);
  }
  void push_event(std::uint64_t sub, const v1::Event& event) override {
    mailbox_.push_event(shared_from_this(), sub, event);
  }

  // StreamTarget: the mailbox's drain, on this session's io thread.
  void deliver_frame(std::uint64_t sub, const std::shared_ptr<const std::string>& body,
                     std::uint32_t seq) override {
    on_frame(sub, body, seq);
  }
  void deliver_event(std::uint64_t sub, v1::Event&& event) override { on_event(sub, std::move(event)); }
  void deliveries_done() override { maybe_write(); }

  // SweepSink: called from sweep threads; progress and results are never dropped.
  void push_sweep(const v1::ServerMessage& message, Encoding encoding) override {
    asio::post(ws_.get_executor(), [self = shared_from_this(), message, encoding] {
      if (!self->finished_) self->send_control(message, encoding);
    });
  }

  void close_for_shutdown() override {
    asio::post(ws_.get_executor(), [self = shared_from_this()] {
      self->closing_ = true;
      self->maybe_write();
    });
  }

 private:
  struct Subscription {
    std::string id_text;
    std::string run_id;
    Encoding encoding = Encoding::kJson;
    struct PendingFrame {
      std::shared_ptr<const std::string> body;
      std::uint32_t seq = 0;
      std::uint64_t order = 0;
    };
    std::deque<PendingFrame> frames;  // unsent, oldest first
    std::uint32_t missed = 0;
    std::uint32_t events_missed = 0;
    std::deque<std::string> events;  // encoded
    // arrival order of each queued event (frames carry theirs): sent in that order
    std::deque<std::uint64_t> event_orders;
    std::uint64_t next_order = 0;
    bool ready = false;              // in ready_
    bool ended = false;              // the run is gone: remove once drained
  };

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
    ws_.async_read_some(buffer_, 64 * 1024,
                        beast::bind_front_handler(&WsSession::on_read, shared_from_this()));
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
      server_.metrics.request_errors_total.fetch_add(1, std::memory_order_relaxed);
      buffer_.clear();
      close_code_ = websocket::close_code::too_big;
      close_text_ = "message beyond " + std::to_string(hard_message_cap()) + " bytes";
      closing_ = true;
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
        e->set_message("the message has " + std::to_string(message_bytes_) +
                       " bytes; the limit is " + std::to_string(limits_.max_message_bytes) +
                       " (max-message-bytes)");
        server_.metrics.request_errors_total.fetch_add(1, std::memory_order_relaxed);
        send_control(reply, enc);
      } else {
        const auto data = buffer_.data();
        handle(std::string_view(static_cast<const char*>(data.data()), data.size()), enc);
      }
      buffer_.clear();
      message_bytes_ = 0;
      oversized_ = false;
    }
    if (control_bytes_ > limits_.control_queue_bytes) {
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
    server_.metrics.request_errors_total.fetch_add(1, std::memory_order_relaxed);
    if (log) spdlog::info("connection {} request '{}' refused: {} {}", id_, request_id, code, message);
    send_control(reply, enc);
  }

  void handle(std::string_view data, Encoding enc) {
    server_.metrics.requests_total.fetch_add(1, std::memory_order_relaxed);
    v1::ClientMessage msg;
    CodecError err;
    std::string request_id;
    const bool decoded = decode_client(data, enc, msg, err, request_id);
    if (!take_request_token()) {  // bad requests count too
      server_.metrics.requests_rate_limited_total.fetch_add(1, std::memory_order_relaxed);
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
    reply.set_request_id(msg.request_id());
    try {
      switch (msg.body_case()) {
        case v1::ClientMessage::kHello:
          server_.manager.describe(*reply.mutable_hello());
          spdlog::info("connection {} hello from '{}'", id_, msg.hello().client_name());
          break;
        case v1::ClientMessage::kCreateRun:
          *reply.mutable_run_created() = server_.manager.create_run(msg.create_run(), id_);
          break;
        case v1::ClientMessage::kListRuns: *reply.mutable_runs() = server_.manager.list_runs(); break;
        case v1::ClientMessage::kGetRun:
          *reply.mutable_run()->mutable_run() = server_.manager.get_run(msg.get_run().run_id());
          break;
        case v1::ClientMessage::kControlRun: {
          // a STEP is answered from its worker when its ticks are done
          auto stepped = [weak = weak_from_this(), request_id = msg.request_id(), enc](v1::RunInfo info) {
            if (auto self = weak.lock()) {
              v1::ServerMessage m;
              m.set_request_id(request_id);
              *m.mutable_controlled()->mutable_run() = std::move(info);
              self->push_sweep(m, enc);
            }
          };
          std::optional<v1::RunInfo> info = server_.manager.control(msg.control_run(), std::move(stepped));
          if (!info) return;
          *reply.mutable_controlled()->mutable_run() = std::move(*info);
          break;
        }
        case v1::ClientMessage::kSetParams:
          *reply.mutable_params_set() = server_.manager.set_params(msg.set_params());
          break;
        case v1::ClientMessage::kSubscribe: subscribe(msg.subscribe(), enc, reply); break;
        case v1::ClientMessage::kUnsubscribe: unsubscribe(msg.unsubscribe(), reply); break;
        case v1::ClientMessage::kSweep:
          *reply.mutable_sweep_started() = server_.sweeps.start(msg.sweep(), enc, id_, weak_from_this());
          break;
        case v1::ClientMessage::kCancelSweep:
          *reply.mutable_sweep_cancelled() = server_.sweeps.cancel(msg.cancel_sweep());
          break;
        case v1::ClientMessage::BODY_NOT_SET: break;  // the codec refuses it
      }
    } catch (const RequestError& e) {
      return reply_error(msg.request_id(), enc, e.code, e.what(), e.field);
    } catch (const std::exception& e) {
      spdlog::error("connection {} request '{}' failed: {}", id_, msg.request_id(), e.what());
      return reply_error(msg.request_id(), enc, "internal", std::string("the server failed: ") + e.what(), "");
    }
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
    if (subs_.size() >= limits_.max_subscriptions_per_connection) {
      throw RequestError("too_many_subscriptions",
                         "this connection has " + std::to_string(subs_.size()) +
                             " subscriptions (max-subscriptions-per-connection " +
                             std::to_string(limits_.max_subscriptions_per_connection) + ")");
    }
    const std::uint64_t id = server_.manager.next_subscription_id();
    // register locally first: the manager pushes the first frame before it returns
    Subscription& s = subs_[id];
    s.id_text = "s" + std::to_string(id);
    s.run_id = req.run_id();
    s.encoding = enc;
    try {
      *reply.mutable_subscribed() = server_.manager.subscribe(req, enc, id, weak_from_this());
    } catch (...) {
      subs_.erase(id);
      throw;
    }
    spdlog::info("connection {} subscription {} to run {} at {} Hz", id_, s.id_text, s.run_id,
                 req.max_rate_hz());
  }

  void unsubscribe(const v1::UnsubscribeRequest& req, v1::ServerMessage& reply) {
    const std::string& text = req.subscription_id();
    std::uint64_t id = 0;
    auto it = subs_.end();
    if (text.size() > 1 && text[0] == 's') {
      try {
        id = std::stoull(text.substr(1));
        it = subs_.find(id);
      } catch (const std::exception&) {
      }
    }
    if (it == subs_.end()) {
      throw RequestError("unknown_subscription",
                         "no subscription '" + text + "' on this connection", "unsubscribe.subscriptionId");
    }
    server_.manager.unsubscribe(it->second.run_id, id);
    drop_subscription(it);
    reply.mutable_unsubscribed()->set_subscription_id(text);
  }

  void drop_subscription(std::map<std::uint64_t, Subscription>::iterator it) {
    std::size_t bytes = 0;
    for (const auto& f : it->second.frames) bytes += f.body->size();
    for (const auto& e : it->second.events) bytes += e.size();
    account_stream(-static_cast<std::int64_t>(bytes));
    subs_.erase(it);  // a stale id left in ready_ is skipped
  }

  // ---- stream input (on the strand) ----

  void on_frame(std::uint64_t sub, const std::shared_ptr<const std::string>& body, std::uint32_t seq) {
    auto it = subs_.find(sub);
    if (it == subs_.end() || closing_) return;
    Subscription& s = it->second;
    if (s.frames.size() >= limits_.frames_per_subscription ||
        stream_bytes_ + body->size() > limits_.send_budget_bytes) {
      ++s.missed;
      server_.metrics.frames_dropped_total.fetch_add(1, std::memory_order_relaxed);
      if (s.frames.empty()) return;  // over the connection's budget: this frame goes
      // newest wins: the oldest unsent frame makes room
      account_stream(-static_cast<std::int64_t>(s.frames.front().body->size()));
      s.frames.pop_front();
    }
    s.frames.push_back({body, seq, s.next_order++});
    account_stream(static_cast<std::int64_t>(body->size()));
    mark_ready(sub, s);  // written by deliveries_done, after the rest of the drain
  }

  void on_event(std::uint64_t sub, v1::Event event) {
    auto it = subs_.find(sub);
    if (it == subs_.end() || closing_) return;
    Subscription& s = it->second;
    if (s.events.size() >= limits_.events_per_subscription) {
      account_stream(-static_cast<std::int64_t>(s.events.front().size()));
      s.events.pop_front();
      s.event_orders.pop_front();
      ++s.events_missed;
      server_.metrics.events_dropped_total.fetch_add(1, std::memory_order_relaxed);
    }
    if (event.type() == v1::EVENT_TYPE_DELETED) s.ended = true;
    event.set_subscription_id(s.id_text);
    event.set_missed(s.events_missed);
    v1::ServerMessage m;
    *m.mutable_event() = std::move(event);
    s.events.push_back(encode(m, s.encoding));
    s.event_orders.push_back(s.next_order++);
    account_stream(static_cast<std::int64_t>(s.events.back().size()));
    mark_ready(sub, s);  // written by deliveries_done
  }

  void mark_ready(std::uint64_t sub, Subscription& s) {
    if (!s.ready) {
      s.ready = true;
      ready_.push_back(sub);
    }
  }

  void account_stream(std::int64_t delta) {
    stream_bytes_ = static_cast<std::size_t>(static_cast<std::int64_t>(stream_bytes_) + delta);
    server_.metrics.queue_bytes.fetch_add(delta, std::memory_order_relaxed);
  }

  // ---- the single writer ----

  void send_control(const v1::ServerMessage& m, Encoding enc) {
    control_.push_back({encode(m, enc), enc == Encoding::kBinary});
    control_bytes_ += control_.back().data.size();
    server_.metrics.queue_bytes.fetch_add(static_cast<std::int64_t>(control_.back().data.size()),
                                          std::memory_order_relaxed);
    maybe_write();
  }

  // Picks the next message: control replies first, then subscriptions round-robin.
  bool next_message() {
    if (!control_.empty()) {
      current_ = std::move(control_.front().data);
      current_binary_ = control_.front().binary;
      control_.pop_front();
      control_bytes_ -= current_.size();
      server_.metrics.queue_bytes.fetch_sub(static_cast<std::int64_t>(current_.size()), std::memory_order_relaxed);
      current_kind_ = Kind::kControl;
      return true;
    }
    if (closing_) return false;
    while (!ready_.empty()) {
      const std::uint64_t sub = ready_.front();
      ready_.pop_front();
      auto it = subs_.find(sub);
      if (it == subs_.end()) continue;
      Subscription& s = it->second;
      s.ready = false;
      current_binary_ = s.encoding == Encoding::kBinary;
      const bool event_first =
          !s.events.empty() && (s.frames.empty() || s.event_orders.front() < s.frames.front().order);
      if (event_first) {
        current_ = std::move(s.events.front());
        s.events.pop_front();
        s.event_orders.pop_front();
        account_stream(-static_cast<std::int64_t>(current_.size()));
        current_kind_ = Kind::kEvent;
      } else if (!s.frames.empty()) {
        const auto& f = s.frames.front();
        current_ = encode_frame_message(*f.body, s.encoding, s.id_text, f.seq, s.missed);
        account_stream(-static_cast<std::int64_t>(f.body->size()));
        s.frames.pop_front();
        current_kind_ = Kind::kFrame;
      } else {
        continue;
      }
      if (!s.events.empty() || !s.frames.empty()) {
        mark_ready(sub, s);
      } else if (s.ended) {
        subs_.erase(it);
      }
      return true;
    }
    return false;
  }

  void maybe_write() {
    if (writing_ || finished_) return;
    if (ws_.next_layer().beast_writing()) return;  // resumed when Beast's write completes
    if (!ws_.is_open()) return;  // the close handshake has begun: nothing may follow it
    // as many queued messages as fit in one batch: one write for all of them
    batch_.clear();
    batch_frames_ = batch_events_ = 0;
    std::size_t messages = 0;
    while (messages < kBatchMessages && batch_.size() < kBatchBytes && next_message()) {
      append_ws_frame(batch_, current_binary_, current_);
      batch_frames_ += current_kind_ == Kind::kFrame ? 1 : 0;
      batch_events_ += current_kind_ == Kind::kEvent ? 1 : 0;
      ++messages;
      current_.clear();
    }
    if (messages == 0) {
      if (closing_ && !close_sent_) {
        close_sent_ = true;
        writing_ = true;
        ws_.async_close(websocket::close_reason(close_code_, close_text_),
                        beast::bind_front_handler(&WsSession::on_close, shared_from_this()));
      }
      return;
    }
    writing_ = true;
    ws_.next_layer().write_batch(asio::buffer(batch_),
                                 beast::bind_front_handler(&WsSession::on_write, shared_from_this()));
  }

  void on_write(beast::error_code ec, std::size_t) {
    writing_ = false;
    if (ec) {
      spdlog::info("connection {} write failed: {}", id_, ec.message());
      return finish();
    }
    server_.metrics.ws_writes_total.fetch_add(1, std::memory_order_relaxed);
    server_.metrics.frames_sent_total.fetch_add(batch_frames_, std::memory_order_relaxed);
    server_.metrics.events_sent_total.fetch_add(batch_events_, std::memory_order_relaxed);
    if (read_paused_ && control_bytes_ <= limits_.control_queue_bytes / 2) {
      read_paused_ = false;
      if (!reading_) do_read();
    }
    maybe_write();
  }

  void on_close(beast::error_code ec) {
    writing_ = false;
    spdlog::info("connection {} closed ({}){}", id_, close_text_, ec ? " (" + ec.message() + ")" : "");
    // the pending read completes with `closed` and finishes the session
    if (!reading_) finish();
  }

  // Releases everything the session holds in the manager; runs once.
  void finish() {
    if (finished_) return;
    finished_ = true;
    for (auto& [id, s] : subs_) server_.manager.unsubscribe(s.run_id, id);
    subs_.clear();
    ready_.clear();
    account_stream(-static_cast<std::int64_t>(stream_bytes_));
    server_.manager.connection_closed(id_);
    server_.sweeps.connection_closed(id_);
    server_.metrics.sessions.fetch_sub(1, std::memory_order_relaxed);
    server_.metrics.connections.fetch_sub(1, std::memory_order_relaxed);
    server_.remove_session(id_);
    beast::error_code ignored;
    beast::get_lowest_layer(ws_).socket().shutdown(tcp::socket::shutdown_both, ignored);
    beast::get_lowest_layer(ws_).socket().close(ignored);
  }

  enum class Kind { kControl, kEvent, kFrame };
  struct Outgoing {
    std::string data;
    bool binary = false;
  };

  Server::Impl& server_;
  const Limits& limits_;
  const std::uint64_t id_;
  Mailbox& mailbox_;
  websocket::stream<WriteGate> ws_;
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
  std::deque<Outgoing> control_;
  std::size_t control_bytes_ = 0;
  std::size_t stream_bytes_ = 0;
  std::map<std::uint64_t, Subscription> subs_;
  std::deque<std::uint64_t> ready_;
  // token bucket of the request rate limit
  double request_tokens_ = static_cast<double>(limits_.request_burst);
  std::chrono::steady_clock::time_point request_refill_ = std::chrono::steady_clock::now();
  bool rate_limited_ = false;
  std::string current_;
  bool current_binary_ = false;
  Kind current_kind_ = Kind::kControl;
  // the batch being written: whole WebSocket frames of up to kBatchMessages messages (a frame
  // in it can no longer give way to a newer one, so a slow reader's batch stays small)
  static constexpr std::size_t kBatchMessages = 16;
  static constexpr std::size_t kBatchBytes = 64 * 1024;
  std::string batch_;
  std::uint64_t batch_frames_ = 0;
  std::uint64_t batch_events_ = 0;
};

// Writes `text` (may be empty), then closes gracefully: our side's FIN first, then whatever the
// peer still sends is read and dropped until it closes too (at most 2 s). Closing a socket
// with unread bytes in it would send a reset instead, which can destroy the answer before the
// peer reads it: a refused connection's 503, or a 400/413/431 sent in the middle of a request.
class LingeringClose : public std::enable_shared_from_this<LingeringClose> {
 public:
  LingeringClose(tcp::socket&& socket, std::string text)
      : socket_(std::move(socket)), timer_(socket_.get_executor()), text_(std::move(text)) {}

  void run() {
    timer_.expires_after(std::chrono::seconds(2));
    timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      if (!ec) self->close();
    });
    asio::async_write(socket_, asio::buffer(text_), [self = shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->close();
      beast::error_code ignored;
      self->socket_.shutdown(tcp::socket::shutdown_send, ignored);
      self->drain();
    });
  }

 private:
  void drain() {
    socket_.async_read_some(asio::buffer(scratch_), [self = shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->close();
      self->drain();
    });
  }
  void close() {
    beast::error_code ignored;
    timer_.cancel();
    socket_.close(ignored);
  }

  tcp::socket socket_;
  asio::steady_timer timer_;
  std::string text_;
  std::array<char, 512> scratch_{};
};

constexpr std::string_view kTooManyConnections =
    "HTTP/1.1 503 Service Unavailable\r\nServer: biped-server\r\nContent-Type: text/plain; "
    "charset=utf-8\r\nContent-Length: 45\r\nRetry-After: 1\r\nConnection: close\r\n\r\n"
    "too many connections open (max-connections)\n";

// ---- HTTP session -----------------------------------------------------------------------------

class HttpSession : public std::enable_shared_from_this<HttpSession>, public Closable {
 public:
  HttpSession(Server::Impl& server, std::uint64_t id, tcp::socket&& socket)
      : server_(server), id_(id), stream_(std::move(socket)) {}

  void run() {
    asio::dispatch(stream_.get_executor(), beast::bind_front_handler(&HttpSession::do_read, shared_from_this()));
  }

  void close_for_shutdown() override {
    asio::post(stream_.get_executor(), [self = shared_from_this()] {
      if (!self->busy_) {
        beast::error_code ignored;
        self->stream_.socket().shutdown(tcp::socket::shutdown_both, ignored);
        self->stream_.cancel();
      } else {
        self->close_after_ = true;
      }
    });
  }

 private:
  void do_read() {
    parser_.emplace();
    parser_->header_limit(server_.config.limits.max_http_header_bytes);
    parser_->body_limit(16 * 1024);
    // the whole request (headers and the small body) must arrive within the header timeout:
    // a client sending a byte now and then (slowloris) is cut off
    stream_.expires_after(
        std::chrono::milliseconds(static_cast<long>(server_.config.limits.http_header_timeout_s * 1000)));
    http::async_read(stream_, buffer_, *parser_, beast::bind_front_handler(&HttpSession::on_read, shared_from_this()));
  }

  void on_read(beast::error_code ec, std::size_t) {
    if (ec == http::error::end_of_stream || ec == beast::error::timeout || ec == asio::error::operation_aborted) {
      return do_close();
    }
    if (ec) {
      spdlog::info("connection {} bad HTTP request: {}", id_, ec.message());
      http::status status = http::status::bad_request;
      std::string text = "bad request: " + ec.message();
      if (ec == http::error::header_limit) {
        status = http::status::request_header_fields_too_large;
        text = "the request's headers exceed " + std::to_string(server_.config.limits.max_http_header_bytes) +
               " bytes (max-http-header-bytes)";
      } else if (ec == http::error::body_limit) {
        status = http::status::payload_too_large;
        text = "the request's body exceeds 16384 bytes";
      }
      http::response<http::string_body> res{status, 11};
      res.set(http::field::server, "biped-server");
      res.set(http::field::content_type, "text/plain; charset=utf-8");
      res.body() = text + "\n";
      res.prepare_payload();
      res.keep_alive(false);
      return send(std::move(res));
    }
    http::request<http::string_body> req = parser_->release();
    server_.metrics.http_requests_total.fetch_add(1, std::memory_order_relaxed);
    if (websocket::is_upgrade(req)) {
      const std::string_view target(req.target().data(), req.target().size());
      if (target != "/ws" && !starts_with(target, "/ws?")) {
        return send(text_response(req, http::status::not_found, "WebSocket is served at /ws\n"));
      }
      if (!authorized(req)) return refuse_unauthorized(req);
      const std::string_view origin = req[http::field::origin];
      if (!server_.origins.allows(origin, req[http::field::host])) {
        server_.metrics.requests_refused_total.fetch_add(1, std::memory_order_relaxed);
        spdlog::warn("connection {} WebSocket from origin '{}' refused (allowed-origins)", id_,
                     std::string(origin.substr(0, 200)));
        auto res = text_response(req, http::status::forbidden,
                                 "origin '" + std::string(origin.substr(0, 200)) +
                                     "' may not open a WebSocket here (allowed-origins)\n");
        res.keep_alive(false);
        return send(std::move(res));
      }
      stream_.expires_never();
      auto ws = std::make_shared<WsSession>(server_, id_, std::move(stream_));
      server_.add_session(id_, ws);
      handed_over_ = true;
      ws->run(std::move(req));
      return;
    }
    route(std::move(req));
  }

  bool authorized(const http::request<http::string_body>& req) const {
    const std::string_view target(req.target().data(), req.target().size());
    return token_presented({req[http::field::authorization], req[http::field::sec_websocket_protocol], target},
                           server_.config.token);
  }

  void refuse_unauthorized(const http::request<http::string_body>& req) {
    server_.metrics.requests_refused_total.fetch_add(1, std::memory_order_relaxed);
    const std::string_view target(req.target().data(), req.target().size());
    spdlog::warn("connection {} {} {} refused: no valid access token", id_, std::string(req.method_string()),
                 redact_target(target.substr(0, 200)));
    auto res = text_response(req, http::status::unauthorized,
                             "a valid access token is required: send 'Authorization: Bearer <token>', "
                             "offer the WebSocket subprotocol 'bearer.<token>', or add '?token=<token>'\n");
    res.set(http::field::www_authenticate, "Bearer realm=\"biped\"");
    res.keep_alive(false);
    send(std::move(res));
  }

  template <typename Body = http::string_body>
  http::response<http::string_body> text_response(const http::request<Body>& req, http::status status,
                                                  std::string body, const char* type = "text/plain; charset=utf-8") {
    http::response<http::string_body> res{status, req.version()};
    res.set(http::field::server, "biped-server");
    res.set(http::field::content_type, type);
    res.keep_alive(req.keep_alive());
    res.body() = std::move(body);
    res.prepare_payload();
    return res;
  }

  void route(http::request<http::string_body> req) {
    const std::string target(req.target().data(), req.target().size());
    const std::string path = target.substr(0, target.find('?'));
    if (req.method() != http::verb::get && req.method() != http::verb::head) {
      auto res = text_response(req, http::status::method_not_allowed, "only GET and HEAD\n");
      res.set(http::field::allow, "GET, HEAD");
      return send(std::move(res));
    }
    if (path == "/healthz") return send(text_response(req, http::status::ok, "ok\n"));
    if (path == "/readyz") {
      const bool ready = server_.accepting.load() && !server_.shutting_down.load();
      return send(text_response(req, ready ? http::status::ok : http::status::service_unavailable,
                                ready ? "ready\n" : "not ready\n"));
    }
    // the viewer's files and the probes are open; the API and downloads need the token
    const bool api = path == "/metrics" || starts_with(path, "/runs/");
    if (api && !authorized(req)) return refuse_unauthorized(req);
    if (path == "/metrics") {
      return send(text_response(req, http::status::ok, server_.metrics.prometheus(),
                                "text/plain; version=0.0.4"));
    }
    if (starts_with(path, "/runs/")) return download(std::move(req), path);
    serve_static(std::move(req));
  }

  void download(http::request<http::string_body> req, const std::string& path) {
    // /runs/{id}/trajectory.csv or /runs/{id}/summary.json
    const std::string rest = path.substr(6);
    const auto slash = rest.find('/');
    const std::string id = rest.substr(0, slash);
    const std::string what = slash == std::string::npos ? "" : rest.substr(slash + 1);
    DownloadKind kind;
    if (what == "trajectory.csv") {
      kind = DownloadKind::kTrajectoryCsv;
    } else if (what == "summary.json") {
      kind = DownloadKind::kSummaryJson;
    } else {
      return send(text_response(req, http::status::not_found,
                                "downloads are /runs/{id}/trajectory.csv and /runs/{id}/summary.json\n"));
    }
    busy_ = true;
    auto shared_req = std::make_shared<http::request<http::string_body>>(std::move(req));
    try {
      server_.manager.download(id, kind, [self = shared_from_this(), shared_req, id](Download d) {
        asio::post(self->stream_.get_executor(), [self, shared_req, id, d = std::move(d)]() mutable {
          self->busy_ = false;
          spdlog::info("connection {} download of run {}: {} ({} bytes)", self->id_, id, d.status, d.body.size());
          self->send(self->text_response(*shared_req, static_cast<http::status>(d.status), std::move(d.body),
                                         d.content_type.c_str()));
        });
      });
    } catch (const RequestError& e) {
      busy_ = false;
      send(text_response(*shared_req, http::status::not_found, std::string(e.what()) + "\n"));
    }
  }

  void serve_static(http::request<http::string_body> req) {
    const std::string_view target(req.target().data(), req.target().size());
    const StaticResult r = resolve_static(server_.web_root, target);
    if (r.status != 200) {
      spdlog::info("connection {} static {} refused: {} {}", id_, redact_target(target.substr(0, 200)), r.status,
                   r.reason);
      return send(text_response(req, static_cast<http::status>(r.status), r.reason + "\n"));
    }
    std::ifstream in(r.file, std::ios::binary);
    std::string body((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (!in.good() && !in.eof()) {
      return send(text_response(req, http::status::internal_server_error, "cannot read the file\n"));
    }
    auto res = text_response(req, http::status::ok, std::move(body), mime_type(r.file).c_str());
    res.set(http::field::cache_control, "no-cache");
    if (req.method() == http::verb::head) {
      const auto size = res.body().size();
      res.body().clear();
      res.content_length(size);
    }
    send(std::move(res));
  }

  void send(http::response<http::string_body>&& res) {
    auto sp = std::make_shared<http::response<http::string_body>>(std::move(res));
    // the request's header timeout (set when its read began) no longer applies: the answer
    // gets a minute, plus a second per 256 KiB of body (a 300 MB download over a slow link),
    // and a reader that stalls longer is cut off
    stream_.expires_after(std::chrono::seconds(60 + static_cast<long>(sp->body().size() / (256 * 1024))));
    http::async_write(stream_, *sp, [self = shared_from_this(), sp](beast::error_code ec, std::size_t) {
      if (ec) return self->do_close();
      if (!sp->keep_alive() || self->close_after_ || self->server_.shutting_down.load()) {
        return self->close_after_answer();
      }
      self->do_read();
    });
  }

  void do_close() {
    beast::error_code ignored;
    stream_.socket().shutdown(tcp::socket::shutdown_send, ignored);
    stream_.socket().close(ignored);
  }

  // After an answer that ends the connection (an error in the middle of a request among them):
  // the peer may still be sending, so the close lingers until it has read the answer.
  void close_after_answer() {
    std::make_shared<LingeringClose>(stream_.release_socket(), std::string())->run();
  }

 public:
  ~HttpSession() override {
    if (!handed_over_) {
      server_.metrics.connections.fetch_sub(1, std::memory_order_relaxed);
      server_.remove_session(id_);
    }
  }

 private:
  Server::Impl& server_;
  const std::uint64_t id_;
  beast::tcp_stream stream_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::string_body>> parser_;
  bool busy_ = false;
  bool close_after_ = false;
  bool handed_over_ = false;
};

}  // namespace

namespace {

// A connection beyond max-connections: told so in a short 503, then closed once the client has
// closed too (or after 2 s), so that its request still in flight does not turn into a reset
// that destroys the answer.
}  // namespace

// ---- listener and server ----------------------------------------------------------------------

void Server::Impl::do_accept() {
  const unsigned pick = next_context++ % (1 + static_cast<unsigned>(session_contexts.size()));
  asio::io_context& context = pick == 0 ? ioc : *session_contexts[pick - 1];
  acceptor.async_accept(asio::make_strand(context), beast::bind_front_handler(&Impl::on_accept, this));
}

void Server::Impl::on_accept(beast::error_code ec, tcp::socket socket) {
  if (!accepting.load()) return;
  if (ec) {
    spdlog::warn("accept failed: {}", ec.message());
  } else if (metrics.connections.load() >= static_cast<std::int64_t>(config.limits.max_connections)) {
    metrics.connections_refused_total.fetch_add(1, std::memory_order_relaxed);
    spdlog::warn("connection refused: {} open (max-connections)", metrics.connections.load());
    std::make_shared<LingeringClose>(std::move(socket), std::string(kTooManyConnections))->run();
  } else {
    const std::uint64_t id = next_connection.fetch_add(1);
    metrics.connections.fetch_add(1, std::memory_order_relaxed);
    metrics.connections_total.fetch_add(1, std::memory_order_relaxed);
    beast::error_code ignored;
    // frames and events are small and due now: no Nagle wait for the previous one's ACK
    socket.set_option(tcp::no_delay(true), ignored);
    const auto remote = socket.remote_endpoint(ignored);
    spdlog::debug("connection {} from {}:{}", id, remote.address().to_string(), remote.port());
    auto session = std::make_shared<HttpSession>(*this, id, std::move(socket));
    add_session(id, session);
    session->run();
  }
  do_accept();
}

void Server::Impl::begin_shutdown() {
  if (shutting_down.exchange(true)) return;
  spdlog::info("shutting down: {} connections open", metrics.connections.load());
  asio::post(listener_strand, [this] {
    accepting = false;
    beast::error_code ignored;
    acceptor.close(ignored);
    manager.stop();
    sweeps.stop();
    std::vector<std::shared_ptr<Closable>> open;
    {
      std::lock_guard lock(sessions_mu);
      for (auto& [id, weak] : sessions) {
        if (auto s = weak.lock()) open.push_back(s);
      }
    }
    for (auto& s : open) s->close_for_shutdown();
    // wait (bounded) for the sessions to finish their writes and closes
    shutdown_deadline = std::chrono::steady_clock::now() +
                        std::chrono::milliseconds(static_cast<long>(config.shutdown_timeout_s * 1000));
    poll_shutdown();
  });
}

void Server::Impl::poll_shutdown() {
  bool empty = true;
  {
    std::lock_guard lock(sessions_mu);
    for (auto& [id, weak] : sessions) empty = empty && weak.expired();
  }
  if (empty || std::chrono::steady_clock::now() >= shutdown_deadline) {
    if (!empty) spdlog::warn("shutdown timeout: closing the remaining connections");
    spdlog::info("shutdown complete");
    ioc.stop();
    return;
  }
  shutdown_timer.expires_after(std::chrono::milliseconds(20));
  shutdown_timer.async_wait([this](beast::error_code) { poll_shutdown(); });
}

Server::Server(Config config) : impl_(std::make_unique<Impl>(std::move(config))) {}

Server::~Server() {
  impl_->manager.stop();
}

void Server::start() {
  Impl& s = *impl_;
  std::error_code fec;
  s.web_root = std::filesystem::canonical(s.config.web_root, fec);
  if (fec) {
    spdlog::warn("web root '{}' not found: static files will 404", s.config.web_root);
    s.web_root = std::filesystem::absolute(s.config.web_root);
  }
  const auto address = asio::ip::make_address(s.config.bind_address);
  const tcp::endpoint endpoint(address, s.config.port);
  s.acceptor.open(endpoint.protocol());
  s.acceptor.set_option(asio::socket_base::reuse_address(true));
  s.acceptor.bind(endpoint);
  s.acceptor.listen(asio::socket_base::max_listen_connections);
  s.bound_port = s.acceptor.local_endpoint().port();
  s.manager.start();
  s.accepting = true;
  s.do_accept();
  spdlog::info("listening on {}:{} (web root {}, {} io threads; access token {}; WebSocket origins: {})",
               s.config.bind_address, port(), s.web_root.string(), s.config.io_threads,
               s.config.token.empty() ? "not required" : "required",
               s.config.allowed_origins.empty() ? "same origin" : s.config.allowed_origins);
  if (!s.config.port_file.empty()) {
    std::ofstream out(s.config.port_file + ".tmp");
    out << port() << '\n';
    out.close();
    std::filesystem::rename(s.config.port_file + ".tmp", s.config.port_file);
  }
}

void Server::run(bool handle_signals) {
  Impl& s = *impl_;
  std::optional<asio::signal_set> signals;
  if (handle_signals) {
    signals.emplace(s.ioc, SIGINT, SIGTERM);
    signals->async_wait([&s](beast::error_code ec, int sig) {
      if (ec) return;
      spdlog::info("signal {} received", sig);
      s.begin_shutdown();
    });
  }
  std::vector<std::thread> threads;
  for (auto& context : s.session_contexts) {
    threads.emplace_back([&context] {
      name_this_thread("biped-io");
      context->run();
    });
  }
  s.ioc.run();
  // the shutdown has closed every session (or given up on them): let the other contexts end
  for (auto& work : s.session_work) work.reset();
  for (auto& context : s.session_contexts) context->stop();
  for (auto& t : threads) t.join();
}

void Server::shutdown() { impl_->begin_shutdown(); }

std::uint16_t Server::port() const { return impl_->bound_port; }

}  // namespace biped::server
