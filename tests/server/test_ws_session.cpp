// The WebSocket session on an in-memory stream, against a fake application: the upgrade goes
// through the HTTP session as on a real connection, then a client WebSocket stream talks to it.

#include <utility>  // before Boost: Beast in C++20 needs std::exchange

#include <gtest/gtest.h>

#include <boost/beast/core/buffers_to_string.hpp>
#include <boost/beast/core/flat_buffer.hpp>
#include <boost/beast/websocket.hpp>

#include <thread>

#include "biped/server/codec.hpp"
#include "fake_session_host.hpp"

namespace biped::test {
namespace {

namespace beast = boost::beast;
namespace websocket = beast::websocket;
using server::Encoding;

struct Received {
  bool done = false;
  beast::error_code ec;
  std::string data;
  bool binary = false;
};

class WsSessionTest : public ::testing::Test {
 protected:
  // the upgrade, answered by the session
  void open(beast::test::stream server_side) {
    client.next_layer().connect(server_side);
    host.accept(std::move(server_side));
    bool done = false;
    beast::error_code ec;
    client.async_handshake("localhost", "/ws", [&](beast::error_code e) {
      ec = e;
      done = true;
    });
    ASSERT_TRUE(host.run_until([&] { return done; }));
    ASSERT_FALSE(ec) << ec.message();
  }
  void open() { open(beast::test::stream(host.ioc)); }

  void send(const std::string& data, bool binary) {
    client.binary(binary);
    bool done = false;
    beast::error_code ec;
    client.async_write(boost::asio::buffer(data), [&](beast::error_code e, std::size_t) {
      ec = e;
      done = true;
    });
    ASSERT_TRUE(host.run_until([&] { return done; }));
    ASSERT_FALSE(ec) << ec.message();
  }

  Received receive() {
    Received r;
    buffer.clear();
    client.async_read(buffer, [&](beast::error_code e, std::size_t) {
      r.ec = e;
      r.done = true;
    });
    EXPECT_TRUE(host.run_until([&] { return r.done; }));
    r.data = beast::buffers_to_string(buffer.data());
    r.binary = client.got_binary();
    return r;
  }

  v1::ServerMessage exchange(const v1::ClientMessage& request, Encoding encoding) {
    const bool binary = encoding == Encoding::kBinary;
    send(server::encode(request, encoding), binary);
    const Received r = receive();
    EXPECT_FALSE(r.ec) << r.ec.message();
    EXPECT_EQ(r.binary, binary);
    v1::ServerMessage reply;
    EXPECT_TRUE(server::decode(r.data, encoding, reply)) << r.data;
    return reply;
  }

  static v1::ClientMessage hello(const std::string& id) {
    v1::ClientMessage m;
    m.set_request_id(id);
    m.mutable_hello()->set_client_name("test");
    return m;
  }

  static v1::ClientMessage subscribe(const std::string& id, const std::string& run) {
    v1::ClientMessage m;
    m.set_request_id(id);
    m.mutable_subscribe()->set_run_id(run);
    m.mutable_subscribe()->set_max_rate_hz(30);
    return m;
  }

  // a session that ends gives everything back: the connection, its registration
  void expect_ended_cleanly() {
    EXPECT_TRUE(host.run_until([&] { return host.no_sessions(); }));
    EXPECT_EQ(host.metrics_.connections.load(), 0);
    EXPECT_EQ(host.metrics_.sessions.load(), 0);
    EXPECT_EQ(host.metrics_.queue_bytes.load(), 0);
  }

  FakeHost host;  // first: its io_context outlives the client
  websocket::stream<beast::test::stream> client{host.ioc};
  beast::flat_buffer buffer;
};

TEST_F(WsSessionTest, AnswersInTheEncodingTheRequestCameIn) {
  open();
  const v1::ServerMessage text = exchange(hello("j1"), Encoding::kJson);
  EXPECT_EQ(text.request_id(), "j1");
  EXPECT_EQ(text.hello().schema_version(), "biped.v1");

  const v1::ServerMessage binary = exchange(hello("b1"), Encoding::kBinary);
  EXPECT_EQ(binary.request_id(), "b1");
  EXPECT_EQ(binary.hello().schema_version(), "biped.v1");
  EXPECT_EQ(host.metrics_.requests_total.load(), 2u);
}

TEST_F(WsSessionTest, RefusalsAreStructuredErrors) {
  open();
  v1::ClientMessage get;
  get.set_request_id("g1");
  get.mutable_get_run()->set_run_id("nope");
  const v1::ServerMessage refused = exchange(get, Encoding::kJson);
  EXPECT_EQ(refused.request_id(), "g1");
  EXPECT_EQ(refused.error().code(), "unknown_run");
  EXPECT_EQ(refused.error().field(), "getRun.runId");

  send("{\"requestId\":\"x1\",\"hello\":", false);  // not JSON
  const Received bad = receive();
  v1::ServerMessage reply;
  ASSERT_TRUE(server::decode(bad.data, Encoding::kJson, reply)) << bad.data;
  EXPECT_TRUE(reply.has_error());
  EXPECT_FALSE(reply.error().code().empty());
  EXPECT_EQ(host.metrics_.request_errors_total.load(), 2u);
}

TEST_F(WsSessionTest, AnOversizedMessageIsRefusedAndTheSessionGoesOn) {
  host.limits_.max_message_bytes = 1024;
  open();
  send(std::string(5000, 'x'), false);
  const Received r = receive();
  ASSERT_FALSE(r.ec) << r.ec.message();
  EXPECT_FALSE(r.binary);
  v1::ServerMessage reply;
  ASSERT_TRUE(server::decode(r.data, Encoding::kJson, reply)) << r.data;
  EXPECT_EQ(reply.error().code(), "message_too_large");
  EXPECT_NE(reply.error().message().find("5000 bytes"), std::string::npos) << reply.error().message();

  // a binary one is refused in binary
  send(std::string(2000, '\0'), true);
  const Received b = receive();
  EXPECT_TRUE(b.binary);
  ASSERT_TRUE(server::decode(b.data, Encoding::kBinary, reply));
  EXPECT_EQ(reply.error().code(), "message_too_large");

  EXPECT_EQ(exchange(hello("after"), Encoding::kJson).request_id(), "after");
}

TEST_F(WsSessionTest, AMessageFarBeyondTheLimitClosesWith1009) {
  host.limits_.max_message_bytes = 1024;
  open();
  send(std::string(16 * 1024 + 1, 'x'), false);
  const Received r = receive();
  EXPECT_EQ(r.ec, websocket::error::closed);
  EXPECT_EQ(client.reason().code, websocket::close_code::too_big);
  expect_ended_cleanly();
  EXPECT_EQ(host.closed_connections, (std::vector<std::uint64_t>{1}));
}

TEST_F(WsSessionTest, FramesAndEventsPushedByTheApplicationAreDelivered) {
  open();
  const v1::ServerMessage subscribed = exchange(subscribe("sub", "r1"), Encoding::kBinary);
  ASSERT_EQ(subscribed.subscribed().subscription_id(), "s1");
  ASSERT_EQ(host.subscriptions.size(), 1u);
  auto sink = host.subscriptions[0].sink.lock();
  ASSERT_TRUE(sink);

  v1::Frame shared;
  shared.set_run_id("r1");
  shared.set_sim_time(0.25);
  const auto body = std::make_shared<const std::string>(shared.SerializeAsString());
  v1::Event touchdown;
  touchdown.set_run_id("r1");
  touchdown.set_type(v1::EVENT_TYPE_TOUCHDOWN);
  // from another thread, as the workers do: through the io thread's mailbox
  std::thread worker([&] {
    sink->push_frame(1, body, 9);
    sink->push_event(1, touchdown);
  });
  worker.join();

  Received r = receive();
  ASSERT_FALSE(r.ec) << r.ec.message();
  EXPECT_TRUE(r.binary);
  v1::ServerMessage m;
  ASSERT_TRUE(server::decode(r.data, Encoding::kBinary, m));
  EXPECT_EQ(m.frame().subscription_id(), "s1");
  EXPECT_EQ(m.frame().seq(), 9u);
  EXPECT_EQ(m.frame().sim_time(), 0.25);
  r = receive();
  ASSERT_TRUE(server::decode(r.data, Encoding::kBinary, m));
  EXPECT_EQ(m.event().subscription_id(), "s1");
  EXPECT_EQ(m.event().type(), v1::EVENT_TYPE_TOUCHDOWN);
  EXPECT_EQ(host.metrics_.frames_sent_total.load(), 1u);
  EXPECT_EQ(host.metrics_.events_sent_total.load(), 1u);

  // once unsubscribed, what is still on its way is dropped
  v1::ClientMessage unsubscribe;
  unsubscribe.set_request_id("un");
  unsubscribe.mutable_unsubscribe()->set_subscription_id("s1");
  EXPECT_EQ(exchange(unsubscribe, Encoding::kBinary).unsubscribed().subscription_id(), "s1");
  EXPECT_EQ(host.unsubscribed, (std::vector<std::uint64_t>{1}));
  sink->push_frame(1, body, 11);
  EXPECT_EQ(exchange(hello("h"), Encoding::kBinary).request_id(), "h");  // no frame before it
  EXPECT_EQ(exchange(unsubscribe, Encoding::kBinary).error().code(), "unknown_subscription");
}

// the session writes its own frame headers (7, 16 and 64-bit lengths): a client reads each whole
TEST_F(WsSessionTest, MessagesOfEverySizeArriveWhole) {
  open();
  ASSERT_EQ(exchange(subscribe("sub", "r1"), Encoding::kBinary).subscribed().subscription_id(), "s1");
  auto sink = host.subscriptions.at(0).sink.lock();
  ASSERT_TRUE(sink);
  std::uint32_t seq = 0;
  for (const std::size_t n : {0u, 100u, 125u, 126u, 65535u, 65536u, 200000u}) {
    SCOPED_TRACE(n);
    v1::Frame shared;
    shared.set_run_id(std::string(n, 'r'));
    sink->push_frame(1, std::make_shared<const std::string>(shared.SerializeAsString()), ++seq);
    const Received r = receive();
    ASSERT_FALSE(r.ec) << r.ec.message();
    v1::ServerMessage m;
    ASSERT_TRUE(server::decode(r.data, Encoding::kBinary, m));
    EXPECT_EQ(m.frame().seq(), seq);
    EXPECT_EQ(m.frame().run_id().size(), n);
  }
}

TEST_F(WsSessionTest, ClosingReleasesTheSubscriptionsAndTheConnection) {
  open();
  ASSERT_EQ(exchange(subscribe("sub", "r1"), Encoding::kJson).subscribed().subscription_id(), "s1");
  EXPECT_EQ(exchange(subscribe("bad", "r9"), Encoding::kJson).error().code(), "unknown_run");
  bool done = false;
  client.async_close(websocket::close_code::normal, [&](beast::error_code) { done = true; });
  ASSERT_TRUE(host.run_until([&] { return done; }));
  expect_ended_cleanly();
  EXPECT_EQ(host.unsubscribed, (std::vector<std::uint64_t>{1}));
  EXPECT_EQ(host.closed_connections, (std::vector<std::uint64_t>{1}));
}

TEST_F(WsSessionTest, ShutdownClosesWith1001) {
  open();
  host.close_all_for_shutdown();
  const Received r = receive();
  EXPECT_EQ(r.ec, websocket::error::closed);
  EXPECT_EQ(client.reason().code, websocket::close_code::going_away);
  EXPECT_EQ(std::string(client.reason().reason), "server shutting down");
  expect_ended_cleanly();
}

// Every read or write of the server's stream, failed in turn: the session ends, gives its
// connection back, and nothing crashes.
TEST(WsSessionFailures, AFailingStreamEndsTheSessionCleanly) {
  bool reached_the_end = false;
  for (std::size_t n = 1; n < 40 && !reached_the_end; ++n) {
    SCOPED_TRACE("failing operation " + std::to_string(n));
    FakeHost host;
    beast::test::fail_count fc(n);
    beast::test::stream server_side(host.ioc, fc);
    websocket::stream<beast::test::stream> client(host.ioc);
    client.next_layer().connect(server_side);
    host.accept(std::move(server_side));

    bool done = false;
    beast::error_code ec;
    client.async_handshake("localhost", "/ws", [&](beast::error_code e) {
      ec = e;
      done = true;
    });
    ASSERT_TRUE(host.run_until([&] { return done; }));
    if (!ec) {
      // a request and its answer
      v1::ClientMessage m;
      m.set_request_id("f");
      m.mutable_hello();
      const std::string text = server::encode(m, Encoding::kJson);
      done = false;
      client.async_write(boost::asio::buffer(text), [&](beast::error_code e, std::size_t) {
        ec = e;
        done = true;
      });
      ASSERT_TRUE(host.run_until([&] { return done; }));
      beast::flat_buffer buffer;
      done = false;
      client.async_read(buffer, [&](beast::error_code e, std::size_t) {
        ec = e;
        done = true;
      });
      // a session whose write failed has closed its end: the read completes either way
      ASSERT_TRUE(host.run_until([&] { return done; }));
      // the failure came after the answer: every earlier operation has been failed once
      reached_the_end = !ec;
    }
    client.next_layer().close();
    ASSERT_TRUE(host.run_until([&] { return host.no_sessions(); }));
    EXPECT_EQ(host.metrics_.connections.load(), 0);
    EXPECT_EQ(host.metrics_.sessions.load(), 0);
    EXPECT_EQ(host.metrics_.queue_bytes.load(), 0);
    EXPECT_LE(host.closed_connections.size(), 1u);
  }
  EXPECT_TRUE(reached_the_end) << "the exchange never completed without a failure";
}

}  // namespace
}  // namespace biped::test
