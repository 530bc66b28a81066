// The server: its io_contexts and threads, the listener (accept loop, connection limit) and the
// shutdown, and the application the sessions see (Server::Impl is their SessionHost: requests
// go to the manager and the sweeps). The listener stays here rather than in net/ because it is
// nothing but Server's own state (the acceptor, the io_contexts it deals connections over, the
// registry shutdown walks); the sessions, which are the reusable part, live in net/ and know
// only the SessionHost interface.
//
// Connections: listener -> HTTP session -> (upgrade on /ws) -> WebSocket session, after Beast's
// advanced server example. Each session lives on its own strand; other threads only post onto
// it, except the workers' frames and events, which go through the mailbox of the session's io
// thread (net/mailbox.hpp).

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core/bind_handler.hpp>
#include <boost/beast/core/tcp_stream.hpp>
#include <spdlog/spdlog.h>

#include <atomic>
#include <fstream>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <thread>
#include <vector>

#include "biped/server/access.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/metrics.hpp"
#include "biped/server/server.hpp"
#include "biped/server/sweeps.hpp"
#include "net/http_session.hpp"
#include "net/lingering_close.hpp"
#include "net/mailbox.hpp"
#include "net/session_host.hpp"
#include "thread_name.hpp"

namespace biped::server {
namespace asio = boost::asio;
namespace beast = boost::beast;
using tcp = asio::ip::tcp;

namespace {

// A connection beyond max-connections: told so in a short 503, then closed once the client has
// closed too (or after 2 s), so that its request still in flight does not turn into a reset
// that destroys the answer.
constexpr std::string_view kTooManyConnections =
    "HTTP/1.1 503 Service Unavailable\r\nServer: biped-server\r\nContent-Type: text/plain; "
    "charset=utf-8\r\nContent-Length: 45\r\nRetry-After: 1\r\nConnection: close\r\n\r\n"
    "too many connections open (max-connections)\n";

}  // namespace

struct Server::Impl final : net::SessionHost {
  explicit Impl(Config c)
      : config(std::move(c)), origins(config.allowed_origins), manager(config, metrics_), sweeps(config) {
    config.io_threads = resolved_io_threads(config.io_threads);
    for (unsigned i = 1; i < config.io_threads; ++i) {
      session_contexts.push_back(std::make_unique<asio::io_context>(1));
      session_work.push_back(asio::make_work_guard(*session_contexts.back()));
    }
    mailboxes.push_back(std::make_unique<net::Mailbox>(ioc));
    for (auto& context : session_contexts) mailboxes.push_back(std::make_unique<net::Mailbox>(*context));
  }

  // ---- SessionHost ----

  const Limits& limits() const override { return config.limits; }
  const std::filesystem::path& web_root() const override { return canonical_web_root; }
  Metrics& metrics() override { return metrics_; }

  bool authorized(const Credentials& credentials) const override {
    return token_presented(credentials, config.token);
  }
  bool origin_allowed(std::string_view origin, std::string_view host) const override {
    return origins.allows(origin, host);
  }

  bool ready() const override { return accepting.load() && !shutting_down_.load(); }
  bool shutting_down() const override { return shutting_down_.load(); }

  std::optional<v1::ServerMessage> handle_request(const v1::ClientMessage& msg, Encoding encoding,
                                   const net::RequestSource& source) override {
    v1::ServerMessage reply;
    reply.set_request_id(msg.request_id());
    switch (msg.body_case()) {
      case v1::ClientMessage::kHello:
        manager.describe(*reply.mutable_hello());
        reply.mutable_hello()->set_owner_token(manager.attach_owner(source.connection, msg.hello().owner_token()));
        spdlog::info("connection {} hello from '{}'", source.connection, msg.hello().client_name());
        break;
      case v1::ClientMessage::kCreateRun:
        *reply.mutable_run_created() = manager.create_run(msg.create_run(), source.connection);
        break;
      case v1::ClientMessage::kListRuns: *reply.mutable_runs() = manager.list_runs(); break;
      case v1::ClientMessage::kGetRun:
        *reply.mutable_run()->mutable_run() = manager.get_run(msg.get_run().run_id());
        break;
      case v1::ClientMessage::kControlRun: {
        // a STEP is answered from its worker when its ticks are done
        auto stepped = [sink = source.sweep_sink, request_id = msg.request_id(), encoding](v1::RunInfo info) {
          if (auto to = sink.lock()) {
            v1::ServerMessage later;
            later.set_request_id(request_id);
            *later.mutable_controlled()->mutable_run() = std::move(info);
            to->push_sweep(later, encoding);
          }
        };
        std::optional<v1::RunInfo> info = manager.control(msg.control_run(), source.connection, std::move(stepped));
        if (!info) return std::nullopt;
        *reply.mutable_controlled()->mutable_run() = std::move(*info);
        break;
      }
      case v1::ClientMessage::kSetParams: *reply.mutable_params_set() = manager.set_params(msg.set_params(), source.connection); break;
      case v1::ClientMessage::kPush: *reply.mutable_pushed() = manager.push(msg.push(), source.connection); break;
      case v1::ClientMessage::kSweep:
        *reply.mutable_sweep_started() = sweeps.start(msg.sweep(), encoding, source.connection, source.sweep_sink);
        break;
      case v1::ClientMessage::kCancelSweep:
        *reply.mutable_sweep_cancelled() = sweeps.cancel(msg.cancel_sweep());
        break;
      case v1::ClientMessage::kAnalyze:
        *reply.mutable_analysis_started() = sweeps.analyze(msg.analyze(), encoding, source.connection, source.sweep_sink);
        break;
      case v1::ClientMessage::kCancelAnalysis:
        *reply.mutable_analysis_cancelled() = sweeps.cancel_analysis(msg.cancel_analysis());
        break;
      case v1::ClientMessage::kSubscribe:
      case v1::ClientMessage::kUnsubscribe:
        throw std::logic_error("subscriptions are the session's");
      case v1::ClientMessage::BODY_NOT_SET: break;  // the codec refuses it
    }
    return reply;
  }

  std::uint64_t next_subscription_id() override { return manager.next_subscription_id(); }
  v1::SubscribeReply subscribe(const v1::SubscribeRequest& request, Encoding encoding, std::uint64_t subscription,
                               const std::weak_ptr<StreamSink>& sink,
                               const std::shared_ptr<StreamCredit>& credit) override {
    return manager.subscribe(request, encoding, subscription, sink, credit);
  }
  void unsubscribe(const std::string& run_id, std::uint64_t subscription) override {
    manager.unsubscribe(run_id, subscription);
  }
  void download(const std::string& run_id, DownloadKind kind, const std::shared_ptr<DownloadSink>& sink) override {
    manager.download(run_id, kind, sink);
  }
  void connection_closed(std::uint64_t connection) override {
    manager.connection_closed(connection);
    sweeps.connection_closed(connection);
  }

  void add_session(std::uint64_t id, const std::shared_ptr<net::Closable>& s) override {
    std::lock_guard lock(sessions_mu);
    sessions[id] = s;
  }
  void remove_session(std::uint64_t id) override {
    std::lock_guard lock(sessions_mu);
    sessions.erase(id);
  }

  // The mailbox of an io_context this server runs.
  net::Mailbox& mailbox_for(asio::execution_context& context) override {
    for (auto& box : mailboxes) {
      if (&static_cast<asio::execution_context&>(box->context()) == &context) return *box;
    }
    throw std::logic_error("a session on an io_context the server does not run");
  }

  // ---- listener and shutdown ----

  void do_accept(tcp::acceptor& from);
  void on_accept(tcp::acceptor& from, beast::error_code ec, tcp::socket socket);
  void begin_shutdown();
  void poll_shutdown();

  Config config;
  OriginPolicy origins;
  Metrics metrics_;
  Manager manager;
  Sweeps sweeps;
  std::filesystem::path canonical_web_root;
  std::atomic<bool> accepting{false};
  std::atomic<bool> shutting_down_{false};
  std::atomic<std::uint64_t> next_connection{1};
  std::mutex sessions_mu;
  std::map<std::uint64_t, std::weak_ptr<net::Closable>> sessions;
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
  std::vector<std::unique_ptr<net::Mailbox>> mailboxes;
  // the listener's own strand: accepts, shutdown and its polling never run concurrently,
  // however many io threads there are
  asio::strand<asio::io_context::executor_type> listener_strand{asio::make_strand(ioc)};
  tcp::acceptor acceptor{listener_strand};
  std::uint16_t bound_port = 0;
  // --foxglove-port: its connections upgrade to the Foxglove protocol at any path
  tcp::acceptor foxglove_acceptor{listener_strand};
  asio::steady_timer shutdown_timer{listener_strand};
  std::chrono::steady_clock::time_point shutdown_deadline;
};

void Server::Impl::do_accept(tcp::acceptor& from) {
  const unsigned pick = next_context++ % (1 + static_cast<unsigned>(session_contexts.size()));
  asio::io_context& context = pick == 0 ? ioc : *session_contexts[pick - 1];
  from.async_accept(asio::make_strand(context), beast::bind_front_handler(&Impl::on_accept, this, std::ref(from)));
}

void Server::Impl::on_accept(tcp::acceptor& from, beast::error_code ec, tcp::socket socket) {
  if (!accepting.load()) return;
  if (ec) {
    spdlog::warn("accept failed: {}", ec.message());
  } else if (metrics_.connections.load() >= static_cast<std::int64_t>(config.limits.max_connections)) {
    metrics_.connections_refused_total.fetch_add(1, std::memory_order_relaxed);
    spdlog::warn("connection refused: {} open (max-connections)", metrics_.connections.load());
    net::close_lingering(std::move(socket), std::string(kTooManyConnections));
  } else {
    const std::uint64_t id = next_connection.fetch_add(1);
    metrics_.connections.fetch_add(1, std::memory_order_relaxed);
    metrics_.connections_total.fetch_add(1, std::memory_order_relaxed);
    beast::error_code ignored;
    // frames and events are small and due now: no Nagle wait for the previous one's ACK
    socket.set_option(tcp::no_delay(true), ignored);
    const auto remote = socket.remote_endpoint(ignored);
    spdlog::debug("connection {} from {}:{}", id, remote.address().to_string(), remote.port());
    net::run_http_session(*this, id, beast::tcp_stream(std::move(socket)), &from == &foxglove_acceptor);
  }
  do_accept(from);
}

void Server::Impl::begin_shutdown() {
  if (shutting_down_.exchange(true)) return;
  spdlog::info("shutting down: {} connections open", metrics_.connections.load());
  asio::post(listener_strand, [this] {
    accepting = false;
    beast::error_code ignored;
    acceptor.close(ignored);
    foxglove_acceptor.close(ignored);
    manager.stop();
    sweeps.stop();
    std::vector<std::shared_ptr<net::Closable>> open;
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

Server::~Server() { impl_->manager.stop(); }

void Server::start() {
  Impl& s = *impl_;
  std::error_code fec;
  s.canonical_web_root = std::filesystem::canonical(s.config.web_root, fec);
  if (fec) {
    spdlog::warn("web root '{}' not found: static files will 404", s.config.web_root);
    s.canonical_web_root = std::filesystem::absolute(s.config.web_root);
  }
  const auto address = asio::ip::make_address(s.config.bind_address);
  const tcp::endpoint endpoint(address, s.config.port);
  s.acceptor.open(endpoint.protocol());
  s.acceptor.set_option(asio::socket_base::reuse_address(true));
  s.acceptor.bind(endpoint);
  s.acceptor.listen(asio::socket_base::max_listen_connections);
  s.bound_port = s.acceptor.local_endpoint().port();
  if (s.config.foxglove_port != 0) {
    const tcp::endpoint foxglove(address, s.config.foxglove_port);
    s.foxglove_acceptor.open(foxglove.protocol());
    s.foxglove_acceptor.set_option(asio::socket_base::reuse_address(true));
    s.foxglove_acceptor.bind(foxglove);
    s.foxglove_acceptor.listen(asio::socket_base::max_listen_connections);
  }
  s.manager.start();
  s.accepting = true;
  s.do_accept(s.acceptor);
  if (s.foxglove_acceptor.is_open()) {
    s.do_accept(s.foxglove_acceptor);
    spdlog::info("Foxglove WebSocket protocol on {}:{} (and at /foxglove on {})", s.config.bind_address,
                 s.config.foxglove_port, port());
  }
  spdlog::info("listening on {}:{} (web root {}, {} io threads; access token {}; WebSocket origins: {})",
               s.config.bind_address, port(), s.canonical_web_root.string(), s.config.io_threads,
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
