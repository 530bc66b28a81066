#pragma once
// Sessions without a server: a SessionHost that answers a few requests itself and records what
// the sessions ask of it, and the sessions instantiated on beast::test::stream (in
// fake_session_host.cpp), so the tests drive them over in-memory streams on one io_context
// run by the test's thread.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <boost/asio/io_context.hpp>
#include <boost/beast/_experimental/test/stream.hpp>
#include <boost/beast/http/message.hpp>
#include <boost/beast/http/string_body.hpp>

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "net/http_session.hpp"
#include "net/mailbox.hpp"
#include "net/session_host.hpp"
#include "net/ws_session.hpp"

namespace biped::server::net {

extern template void run_ws_session<boost::beast::test::stream>(
    SessionHost&, std::uint64_t, boost::beast::test::stream,
    boost::beast::http::request<boost::beast::http::string_body>&&);
extern template void run_http_session<boost::beast::test::stream>(SessionHost&, std::uint64_t,
                                                                  boost::beast::test::stream, bool);

}  // namespace biped::server::net

namespace biped::test {

class FakeHost final : public server::net::SessionHost {
 public:
  struct Subscription {
    std::uint64_t id = 0;
    std::string run_id;
    std::weak_ptr<server::StreamSink> sink;
  };

  FakeHost();
  ~FakeHost() override;

  // ---- SessionHost ----
  const server::Limits& limits() const override { return limits_; }
  const std::filesystem::path& web_root() const override { return web_root_; }
  server::Metrics& metrics() override { return metrics_; }
  bool authorized(const server::Credentials& credentials) const override;
  bool origin_allowed(std::string_view origin, std::string_view host) const override;
  bool ready() const override { return !shutting_down_; }
  bool shutting_down() const override { return shutting_down_; }
  /// hello and list_runs are answered; get_run is refused as an unknown run; the rest as
  /// unsupported.
  std::optional<v1::ServerMessage> handle_request(const v1::ClientMessage& request, server::Encoding encoding,
                                   const server::net::RequestSource& source) override;
  std::uint64_t next_subscription_id() override { return next_subscription_++; }
  v1::SubscribeReply subscribe(const v1::SubscribeRequest& request, server::Encoding encoding,
                               std::uint64_t subscription,
                               const std::weak_ptr<server::StreamSink>& sink,
                               const std::shared_ptr<server::StreamCredit>& credit) override;
  void unsubscribe(const std::string& run_id, std::uint64_t subscription) override;
  /// Run "r1" has a CSV answered whole; "r2" one streamed in three pieces; "r3" one that breaks
  /// off after its first piece; any other run is unknown.
  void download(const std::string& run_id, server::DownloadKind kind,
                const std::shared_ptr<server::DownloadSink>& sink) override;
  void connection_closed(std::uint64_t connection) override { closed_connections.push_back(connection); }
  void add_session(std::uint64_t connection, const std::shared_ptr<server::net::Closable>& session) override;
  void remove_session(std::uint64_t connection) override { sessions_.erase(connection); }
  server::net::Mailbox& mailbox_for(boost::asio::execution_context& context) override;

  // ---- for the tests ----
  /// Starts an HTTP session on `server_side`, counted as the listener counts a connection.
  void accept(boost::beast::test::stream server_side);
  /// Runs the io_context until `done` (true) or `limit` passes (false).
  bool run_until(const std::function<bool()>& done, std::chrono::milliseconds limit = std::chrono::seconds(5));
  /// No session left (each removed itself, or is gone).
  bool no_sessions() const;
  /// What the server's shutdown does to every open session.
  void close_all_for_shutdown();

  server::Limits limits_;
  server::Metrics metrics_;
  std::filesystem::path web_root_;
  std::string token;
  bool shutting_down_ = false;
  std::vector<Subscription> subscriptions;
  std::vector<std::uint64_t> unsubscribed;
  std::vector<std::uint64_t> closed_connections;
  std::uint64_t accepted = 0;

 private:
  std::uint64_t next_subscription_ = 1;
  std::map<std::uint64_t, std::weak_ptr<server::net::Closable>> sessions_;
  std::unique_ptr<server::net::Mailbox> mailbox_;

 public:
  // last: destroyed first, with the sessions its handlers still hold (they call back into the
  // members above as they go)
  boost::asio::io_context ioc;
};

}  // namespace biped::test
