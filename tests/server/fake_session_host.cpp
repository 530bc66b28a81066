// The sessions on beast::test::stream, compiled once for all the session tests.
#include "fake_session_host.hpp"

#include "biped/server/access.hpp"
#include "net/foxglove_session_impl.hpp"
#include "net/http_session_impl.hpp"
#include "net/ws_session_impl.hpp"

namespace biped::server::net {

template void run_ws_session<beast::test::stream>(SessionHost&, std::uint64_t, beast::test::stream,
                                                  http::request<http::string_body>&&);
template void run_http_session<beast::test::stream>(SessionHost&, std::uint64_t, beast::test::stream, bool);
template void run_foxglove_session<beast::test::stream>(SessionHost&, std::uint64_t, beast::test::stream, std::string,
                                                        http::request<http::string_body>&&);

}  // namespace biped::server::net

namespace biped::test {

FakeHost::FakeHost() : mailbox_(std::make_unique<server::net::Mailbox>(ioc)) {}

FakeHost::~FakeHost() = default;

bool FakeHost::authorized(const server::Credentials& credentials) const {
  return server::token_presented(credentials, token);
}

bool FakeHost::origin_allowed(std::string_view origin, std::string_view host) const {
  return server::OriginPolicy("").allows(origin, host);
}

std::optional<v1::ServerMessage> FakeHost::handle_request(const v1::ClientMessage& request, server::Encoding,
                                           const server::net::RequestSource&) {
  v1::ServerMessage reply;
  switch (request.body_case()) {
    case v1::ClientMessage::kHello: reply.mutable_hello()->set_schema_version("biped.v1"); break;
    case v1::ClientMessage::kListRuns: reply.mutable_runs(); break;
    case v1::ClientMessage::kGetRun:
      throw server::RequestError("unknown_run", "no run '" + request.get_run().run_id() + "'", "getRun.runId");
    default: throw server::RequestError("unsupported", "not in this test");
  }
  return reply;
}

v1::SubscribeReply FakeHost::subscribe(const v1::SubscribeRequest& request, server::Encoding,
                                       std::uint64_t subscription,
                                       const std::weak_ptr<server::StreamSink>& sink,
                                       const std::shared_ptr<server::StreamCredit>&) {
  if (request.run_id() != "r1") throw server::RequestError("unknown_run", "no run '" + request.run_id() + "'");
  subscriptions.push_back({subscription, request.run_id(), sink});
  v1::SubscribeReply reply;
  reply.set_subscription_id("s" + std::to_string(subscription));
  return reply;
}

void FakeHost::unsubscribe(const std::string&, std::uint64_t subscription) { unsubscribed.push_back(subscription); }

void FakeHost::download(const std::string& run_id, server::DownloadKind,
                        const std::shared_ptr<server::DownloadSink>& sink) {
  if (run_id == "r1") return sink->complete({200, "text/csv", "t,x\n0,1\n"});
  if (run_id == "r2" || run_id == "r3") {
    sink->begin("text/csv");
    sink->write("t,x\n");
    if (run_id == "r3") return sink->end(false);
    sink->write("0,1\n");
    sink->write("1,2\n");
    return sink->end(true);
  }
  throw server::RequestError("unknown_run", "no run '" + run_id + "'");
}

void FakeHost::add_session(std::uint64_t connection, const std::shared_ptr<server::net::Closable>& session) {
  sessions_[connection] = session;
}

server::net::Mailbox& FakeHost::mailbox_for(boost::asio::execution_context& context) {
  if (&context != &static_cast<boost::asio::execution_context&>(ioc)) {
    throw std::logic_error("a session on another io_context");
  }
  return *mailbox_;
}

void FakeHost::accept(boost::beast::test::stream server_side) {
  const std::uint64_t id = ++accepted;
  metrics_.connections.fetch_add(1);
  server::net::run_http_session(*this, id, std::move(server_side));
}

bool FakeHost::run_until(const std::function<bool()>& done, std::chrono::milliseconds limit) {
  const auto end = std::chrono::steady_clock::now() + limit;
  while (!done()) {
    if (std::chrono::steady_clock::now() >= end) return false;
    if (ioc.stopped()) ioc.restart();
    ioc.run_one_for(std::chrono::milliseconds(10));
  }
  return true;
}

bool FakeHost::no_sessions() const {
  for (const auto& [id, weak] : sessions_) {
    if (!weak.expired()) return false;
  }
  return true;
}

void FakeHost::close_all_for_shutdown() {
  shutting_down_ = true;
  std::vector<std::shared_ptr<server::net::Closable>> open;
  for (const auto& [id, weak] : sessions_) {
    if (auto s = weak.lock()) open.push_back(s);
  }
  for (const auto& s : open) s->close_for_shutdown();
}

}  // namespace biped::test
