// Hostile input over real sockets, one test per case. Each test sends one kind of bad input
// to a real server on loopback and expects the documented answer (docs/security.md), while a
// watcher streaming the demo run on another connection sees every frame on time and a new
// client is served normally afterwards.

#include <gtest/gtest.h>
#include <netinet/in.h>
#include <poll.h>
#include <sched.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <random>
#include <set>

#include <google/protobuf/descriptor.h>
#include <google/protobuf/reflection.h>
#include <spdlog/sinks/ringbuffer_sink.h>

#include "raw_socket.hpp"
#include "server_fixture.hpp"
#include "stream_helpers.hpp"
#include "wire_bytes.hpp"

namespace biped::test {
namespace {

namespace pb = google::protobuf;

// ---- raw sockets: what a hostile client can send (raw_socket.hpp) ---------------------------

// The close code of the first close frame in server bytes (after the 101 response), 0 if none.
int close_code_in(const std::string& bytes) {
  std::size_t i = bytes.find("\r\n\r\n");
  i = i == std::string::npos ? 0 : i + 4;
  while (i + 2 <= bytes.size()) {
    const auto b0 = static_cast<unsigned char>(bytes[i]);
    std::uint64_t len = static_cast<unsigned char>(bytes[i + 1]) & 0x7f;
    std::size_t h = 2;
    if (len == 126) {
      if (i + 4 > bytes.size()) return 0;
      len = (static_cast<unsigned char>(bytes[i + 2]) << 8) | static_cast<unsigned char>(bytes[i + 3]);
      h = 4;
    } else if (len == 127) {
      return 0;
    }
    if ((b0 & 0x0f) == 0x8) {
      if (len < 2 || i + h + 2 > bytes.size()) return 1005;
      return (static_cast<unsigned char>(bytes[i + h]) << 8) | static_cast<unsigned char>(bytes[i + h + 1]);
    }
    i += h + len;
  }
  return 0;
}

std::unique_ptr<RawSocket> raw_websocket(std::uint16_t port) {
  auto s = std::make_unique<RawSocket>(port);
  s->send(upgrade_request("/ws"));
  const std::string r = s->read(5s, "\r\n\r\n");
  if (http_status(r) != 101) throw std::runtime_error("no 101: " + r);
  return s;
}

std::string error_code(const v1::ServerMessage& m) { return m.has_error() ? m.error().code() : "(no error)"; }

// Sends a JSON text and returns the first reply that is not a stream message.
v1::ServerMessage reply_to(WsClient& c, const std::string& text, bool binary = false) {
  c.send(text, binary);
  for (;;) {
    auto r = c.read(10s);
    if (!r) throw std::runtime_error("no reply to " + text.substr(0, 200));
    v1::ServerMessage m;
    if (!server::decode(r->data, r->binary ? Encoding::kBinary : Encoding::kJson, m)) {
      throw std::runtime_error("undecodable reply");
    }
    if (!m.has_frame() && !m.has_event()) return m;
  }
}

server::Config hostile_config() {
  server::Config c = test_config();
  c.limits.idle_timeout_s = 2.0;
  c.limits.http_header_timeout_s = 1.0;
  c.limits.orphan_grace_s = 0.0;  // a vanished client's runs pause at once
  return c;
}

// The server in this process: shrinks the send buffer of its end of the connection from
// `client_port` (found among this process's descriptors by its peer), so that its writes end
// part-way as soon as the client reads slowly. False if not found.
bool shrink_server_send_buffer(std::uint16_t client_port, int bytes) {
  for (int fd = 3; fd < 4096; ++fd) {
    sockaddr_in peer{};
    socklen_t n = sizeof peer;
    if (::getpeername(fd, reinterpret_cast<sockaddr*>(&peer), &n) != 0 || peer.sin_family != AF_INET) continue;
    sockaddr_in self{};
    n = sizeof self;
    if (::getsockname(fd, reinterpret_cast<sockaddr*>(&self), &n) != 0) continue;
    // the server's end: its peer is the client's port (the client's own end has it as its name)
    if (ntohs(peer.sin_port) == client_port && ntohs(self.sin_port) != client_port) {
      return ::setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &bytes, sizeof bytes) == 0;
    }
  }
  return false;
}

// ---- the fixture: a server, and a watcher that must not notice anything -----------------------

class Hostile : public testing::Test {
 protected:
  explicit Hostile(server::Config config = hostile_config(), std::string ws_target = "/ws")
      : ws_target_(std::move(ws_target)), server_(std::move(config)), watcher_(server_.port(), 0, ws_target_) {
    demo_ = watcher_.request(hello("h"), Encoding::kJson).hello().demo_run_id();
    const auto sub = watcher_.request(subscribe("s", demo_, 50), Encoding::kBinary);
    if (!sub.has_subscribed()) throw std::runtime_error("watcher: " + sub.DebugString());
    // the watcher reads all the time, as a viewer does, and notes every frame
    started_ = std::chrono::steady_clock::now();
    watching_ = std::thread([this] {
      auto last = std::chrono::steady_clock::now();
      while (!stop_watching_) {
        auto m = watcher_.next_stream(100ms);
        if (!m || !m->has_frame()) continue;
        const auto now = std::chrono::steady_clock::now();
        max_gap_s_ = std::max(max_gap_s_, std::chrono::duration<double>(now - last).count());
        last = now;
        if (seqs_.empty()) first_missed_ = m->frame().missed();
        seqs_.push_back(m->frame().seq());
        missed_ = m->frame().missed() - first_missed_;  // (a running count since subscribing)
      }
    });
  }
  ~Hostile() override { stop_watching(); }

  void stop_watching() {
    stop_watching_ = true;
    if (watching_.joinable()) watching_.join();
  }

  std::uint16_t port() const { return server_.port(); }

  // Through the whole test the watcher got its 50 frames a second, without a pause; a frame
  // the server had to drop for it (newest wins, when this shared machine starves the
  // server's threads) is counted in the frames' `missed`, so none is lost silently. And
  // a new client is served.
  void expect_undisturbed(double missed_fraction = 0.1) {
    std::this_thread::sleep_for(300ms);
    stop_watching();
    const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count();
    const double expected = 50 * elapsed;
    EXPECT_GE(static_cast<double>(seqs_.size()), 0.5 * expected) << "the watcher's stream slowed down";
    EXPECT_LE(static_cast<double>(missed_), missed_fraction * expected) << "the watcher missed many frames";
    std::uint64_t skipped = 0;
    for (std::size_t i = 1; i < seqs_.size(); ++i) {
      ASSERT_GT(seqs_[i], seqs_[i - 1]) << "frames out of order";
      skipped += seqs_[i] - seqs_[i - 1] - 1;
    }
    EXPECT_EQ(skipped, missed_) << "every skipped frame is reported as missed";
    EXPECT_LT(max_gap_s_, 1.5) << "the watcher's stream paused";
    WsClient fresh(port(), 0, ws_target_);
    EXPECT_TRUE(fresh.request(hello("after"), Encoding::kJson).has_hello());
  }

  std::string ws_target_;
  RunningServer server_;
  WsClient watcher_;
  std::string demo_;
  std::thread watching_;
  std::atomic<bool> stop_watching_{false};
  std::chrono::steady_clock::time_point started_;
  std::vector<std::uint32_t> seqs_;  // written by the watching thread only until it is joined
  std::uint64_t missed_ = 0;
  std::uint64_t first_missed_ = 0;
  double max_gap_s_ = 0.0;
};

// ---- WebSocket framing --------------------------------------------------------------------

TEST_F(Hostile, InvalidUtf8InATextFrameClosesWith1007) {
  auto s = raw_websocket(port());
  s->send(ws_frame(0x1, "{\"requestId\":\"\xff\xfe\"}"));
  const std::string back = s->read(5s);
  EXPECT_EQ(close_code_in(back), 1007) << back.size() << " bytes back";
  expect_undisturbed();
}

TEST_F(Hostile, TruncatedFrameThenSilenceIsClosedAtTheIdleTimeout) {
  auto s = raw_websocket(port());
  // a header announcing 1000 bytes, 10 of them sent, then nothing
  s->send(ws_frame(0x1, "{\"request", true, 1000));
  const auto t0 = std::chrono::steady_clock::now();
  s->read(8s);
  const double waited = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_TRUE(s->peer_closed());
  EXPECT_LT(waited, 6.0) << "idle timeout is 2 s";
  expect_undisturbed();
}

TEST_F(Hostile, ClientDisconnectingMidFrameIsForgottenAndItsRunPausedPastTheGrace) {
  const double before = metric(port(), "biped_connections");
  std::string run;
  {
    WsClient c(port());
    run = c.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson).run_created().run().run_id();
  }
  {
    auto s = raw_websocket(port());
    std::string create = "{\"requestId\":\"c2\",\"createRun\":{\"scenario\":\"steady\"}}";
    s->send(ws_frame(0x1, create));
    const std::string r = s->read(5s, "runCreated");
    ASSERT_NE(r.find("runCreated"), std::string::npos);
    const auto at = r.find("\"runId\":\"") + 9;
    run = r.substr(at, r.find('"', at) - at);
    const std::string half = ws_frame(0x1, "{\"requestId\":\"x\",\"hello\":{}}");
    s->send(half.substr(0, half.size() / 2));
  }  // closed mid-frame
  WsClient c(port());
  v1::RunInfo info;
  for (int i = 0; i < 50; ++i) {
    info = c.request(get_run("g", run), Encoding::kJson).run().run();
    if (info.status() != v1::RUN_STATUS_RUNNING) break;
    std::this_thread::sleep_for(100ms);
  }
  EXPECT_EQ(info.status(), v1::RUN_STATUS_PAUSED) << "an owner's runs pause once it has been away past the grace";
  EXPECT_LE(metric(port(), "biped_connections"), before + 2.0);  // this one and the metric GET's
  expect_undisturbed();
}

TEST_F(Hostile, OversizedMessageIsRefusedAndTheConnectionCarriesOn) {
  WsClient c(port());
  const std::string big = "{\"requestId\":\"big\",\"hello\":{\"clientName\":\"" + std::string(100000, 'x') + "\"}}";
  const auto m = reply_to(c, big);
  EXPECT_EQ(error_code(m), "message_too_large");
  EXPECT_NE(m.error().message().find("max-message-bytes"), std::string::npos);
  EXPECT_TRUE(c.request(hello("still-here"), Encoding::kJson).has_hello());
  expect_undisturbed();
}

TEST_F(Hostile, MessageFarBeyondTheLimitClosesWith1009) {
  WsClient huge(port());
  EXPECT_NO_THROW(huge.send(std::string(2 * 1024 * 1024, 'x'), false));
  while (huge.read(10s)) {
  }
  EXPECT_TRUE(huge.closed());
  EXPECT_EQ(huge.close_code(), 1009) << huge.read_error();
  expect_undisturbed();
}

TEST_F(Hostile, ProtobufFramesOfRandomBytesEachGetOneAnswer) {
  WsClient c(port());
  std::mt19937 rng(12345);
  int errors = 0;
  for (int i = 0; i < 150; ++i) {
    std::string bytes(1 + rng() % 200, '\0');
    for (char& ch : bytes) ch = static_cast<char>(rng() & 0xff);
    const auto m = reply_to(c, bytes, true);  // exactly one reply each, or this throws
    errors += m.has_error() ? 1 : 0;
    if (m.has_error()) {
      EXPECT_FALSE(m.error().code().empty());
      EXPECT_FALSE(m.error().message().empty());
    }
  }
  EXPECT_GE(errors, 140);
  EXPECT_TRUE(c.request(hello("alive"), Encoding::kBinary).has_hello());
  expect_undisturbed();
}

// ---- JSON shape -----------------------------------------------------------------------------

TEST_F(Hostile, DuplicateKeysAreRefusedNamingTheKey) {
  WsClient c(port());
  auto m = reply_to(c, R"({"requestId":"d1","createRun":{"durationS":1,"durationS":2}})");
  EXPECT_EQ(error_code(m), "duplicate_key");
  EXPECT_EQ(m.error().field(), "createRun.durationS");
  EXPECT_EQ(m.request_id(), "d1") << "the error still names its request";
  m = reply_to(c, R"({"requestId":"d2","requestId":"d3","listRuns":{}})");
  EXPECT_EQ(error_code(m), "duplicate_key");
  EXPECT_EQ(m.error().field(), "requestId");
  EXPECT_EQ(m.request_id(), "d2");
  // nothing was created
  EXPECT_EQ(c.request(hello("h"), Encoding::kJson).has_hello(), true);
  expect_undisturbed();
}

TEST_F(Hostile, DeepNestingIsRefused) {
  WsClient c(port());
  for (const int depth : {40, 20000}) {
    const std::string text =
        "{\"requestId\":\"n\",\"hello\":{\"clientName\":" + std::string(static_cast<std::size_t>(depth), '[') +
        std::string(static_cast<std::size_t>(depth), ']') + "}}";
    const auto m = reply_to(c, text);
    EXPECT_EQ(error_code(m), "too_deep") << depth;
  }
  expect_undisturbed();
}

TEST_F(Hostile, HugeNumbersAreRefusedNamingTheField) {
  WsClient c(port());
  struct Case {
    std::string text, code, field;
  };
  for (const Case& k : std::vector<Case>{
           {R"({"requestId":"u1","createRun":{"durationS":1e400}})", "invalid_value", "createRun.durationS"},
           {R"({"requestId":"u7","createRun":{"params":[{"key":"stance_force","number":1e400}]}})", "invalid_value",
            "createRun.params[0].number"},
           {R"({"requestId":"u8","setParams":{"runId":"r1","params":[{"key":"eta","number":0.9},{"key":"stance_force","number":-1e400}]}})",
            "invalid_value", "setParams.params[1].number"},
           {R"({"requestId":"u2","createRun":{"durationS":1e300}})", "invalid_parameter", "duration"},
           {R"({"requestId":"u3","createRun":{"pacing":"PACING_MULTIPLE","speed":1e300}})", "out_of_range", "createRun.speed"},
           {R"({"requestId":"u4","subscribe":{"runId":"r1","maxRateHz":1e300}})", "out_of_range", "subscribe.maxRateHz"},
           {R"({"requestId":"u5","controlRun":{"runId":"r1","action":"CONTROL_ACTION_STEP","steps":99999999999999999999}})", "invalid_value", "controlRun.steps"},
           {R"({"requestId":"u6","createRun":{"params":[{"key":"stance_force","number":1e300}]}})", "invalid_parameter", "stance_force"},
       }) {
    const auto m = reply_to(c, k.text);
    EXPECT_EQ(error_code(m), k.code) << k.text << " -> " << m.DebugString();
    EXPECT_EQ(m.error().field(), k.field) << k.text;
    EXPECT_FALSE(m.error().message().empty());
    EXPECT_EQ(m.error().message().find("json.exception"), std::string::npos) << m.error().message();
    EXPECT_EQ(m.request_id(), k.text.substr(14, 2));
  }
  EXPECT_TRUE(c.request(hello("alive"), Encoding::kJson).has_hello());
  expect_undisturbed();
}

// Bytes protobuf's parser takes but the JSON decoder would refuse: each is refused with the
// code and field JSON gives, carries out nothing, and the connection carries on.
TEST_F(Hostile, BinaryMessagesJsonWouldRefuseAreRefusedTheSameWay) {
  WsClient c(port());
  const std::string run = c.request(create_run("c", 0.0, v1::PACING_REALTIME, 0.0, true), Encoding::kBinary)
                              .run_created().run().run_id();
  auto with_id = [](const std::string& id) {
    v1::ClientMessage m;
    m.set_request_id(id);
    return m.SerializeAsString();
  };
  auto control_bytes = [&](const std::string& id, const std::string& extra) {
    v1::ControlRunRequest body;
    body.set_run_id(run);
    return with_id(id) + field_bytes(6, body.SerializeAsString() + extra);
  };
  v1::ClientMessage list;
  list.mutable_list_runs();
  v1::ClientMessage create = create_run("", 1.0, v1::PACING_AS_FAST_AS_POSSIBLE);
  struct Case {
    std::string id, bytes, code, field;
  };
  for (const Case& k : std::vector<Case>{
           // hello and listRuns: protobuf keeps the last
           {"t1", hello("t1").SerializeAsString() + list.SerializeAsString(), "invalid_message", "listRuns"},
           // steps 2^32 + 5: protobuf reads 5
           {"t2", control_bytes("t2", varint_bytes(2, v1::CONTROL_ACTION_STEP) + varint_bytes(3, (1ULL << 32) + 5)),
            "invalid_value", "controlRun.steps"},
           // action 2^32 + 5: protobuf reads 5, a STOP
           {"t3", control_bytes("t3", varint_bytes(2, (1ULL << 32) + 5)), "invalid_value", "controlRun.action"},
           // createRun twice: protobuf merges them
           {"t4", with_id("t4") + create.SerializeAsString() + create.SerializeAsString(), "duplicate_key", "createRun"},
       }) {
    const auto m = reply_to(c, k.bytes, true);
    EXPECT_EQ(error_code(m), k.code) << k.id << " -> " << m.DebugString();
    EXPECT_EQ(m.error().field(), k.field) << k.id;
    EXPECT_NE(m.error().message().find(k.field.substr(k.field.rfind('.') + 1)), std::string::npos)
        << m.error().message();
    EXPECT_EQ(m.request_id(), k.id);
  }
  // nothing was carried out: the run is where it was, paused, and no run was created
  const v1::RunInfo info = c.request(get_run("g", run), Encoding::kBinary).run().run();
  EXPECT_EQ(info.status(), v1::RUN_STATUS_PAUSED);
  EXPECT_EQ(info.sim_time(), 0.0);
  v1::ClientMessage list_request;
  list_request.set_request_id("l");
  list_request.mutable_list_runs();
  EXPECT_EQ(c.request(list_request, Encoding::kBinary).runs().runs_size(), 2) << "the demo run and this one";
  EXPECT_TRUE(c.request(control("k", run, v1::CONTROL_ACTION_STEP, 5), Encoding::kBinary).has_controlled());
  expect_undisturbed();
}

// Every double field reachable in a ClientMessage, as (body, path of fields).
void double_fields(const pb::Descriptor* d, std::vector<const pb::FieldDescriptor*>& path,
                   std::vector<std::vector<const pb::FieldDescriptor*>>& out, int depth = 0) {
  if (depth > 4) return;
  for (int i = 0; i < d->field_count(); ++i) {
    const pb::FieldDescriptor* f = d->field(i);
    path.push_back(f);
    if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_DOUBLE || f->cpp_type() == pb::FieldDescriptor::CPPTYPE_FLOAT) {
      out.push_back(path);
    } else if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_MESSAGE) {
      double_fields(f->message_type(), path, out, depth + 1);
    }
    path.pop_back();
  }
}

// `message` with the field at `path` set to `value` (one element in repeated fields); its JSON path.
std::string set_at(pb::Message& message, const std::vector<const pb::FieldDescriptor*>& path, double value) {
  pb::Message* m = &message;
  std::string json_path;
  for (std::size_t i = 0; i < path.size(); ++i) {
    const pb::FieldDescriptor* f = path[i];
    const pb::Reflection* r = m->GetReflection();
    json_path += (json_path.empty() ? "" : ".") + f->json_name();
    const bool last = i + 1 == path.size();
    if (f->is_repeated()) {
      json_path += "[0]";
      if (last) {
        if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_DOUBLE) r->AddDouble(m, f, value);
        else r->AddFloat(m, f, static_cast<float>(value));
      } else {
        m = r->AddMessage(m, f);
      }
    } else if (last) {
      if (f->cpp_type() == pb::FieldDescriptor::CPPTYPE_DOUBLE) r->SetDouble(m, f, value);
      else r->SetFloat(m, f, static_cast<float>(value));
    } else {
      m = r->MutableMessage(m, f);
    }
  }
  return json_path;
}

TEST_F(Hostile, NanAndInfinityInEveryNumericFieldAreRefusedNamingIt) {
  WsClient c(port());
  std::vector<const pb::FieldDescriptor*> path;
  std::vector<std::vector<const pb::FieldDescriptor*>> fields;
  double_fields(v1::ClientMessage::descriptor(), path, fields);
  ASSERT_GE(fields.size(), 4u);  // duration, speed, max rate, parameter numbers at least
  int n = 0;
  for (const auto& field : fields) {
    for (const double bad : {std::nan(""), HUGE_VAL, -HUGE_VAL}) {
      for (const Encoding enc : {Encoding::kJson, Encoding::kBinary}) {
        v1::ClientMessage m;
        m.set_request_id("nf" + std::to_string(n++));
        const std::string where = set_at(m, field, bad);
        const auto reply = c.request(m, enc);
        EXPECT_EQ(error_code(reply), "invalid_value") << where << " = " << bad;
        EXPECT_EQ(reply.error().field(), where) << where;
      }
    }
    std::this_thread::sleep_for(20ms);  // stay under the request rate limit
  }
  expect_undisturbed();
}

TEST_F(Hostile, NegativeAndZeroRatesAndDurationsAreRefused) {
  WsClient c(port());
  const std::string run = c.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson).run_created().run().run_id();
  struct Case {
    std::string text, code, field;
  };
  for (const Case& k : std::vector<Case>{
           {R"({"requestId":"z1","subscribe":{"runId":")" + run + R"(","maxRateHz":0}})", "out_of_range", "subscribe.maxRateHz"},
           {R"({"requestId":"z2","subscribe":{"runId":")" + run + R"(","maxRateHz":-5}})", "out_of_range", "subscribe.maxRateHz"},
           {R"({"requestId":"z3","createRun":{"durationS":-1}})", "invalid_parameter", "duration"},
           {R"({"requestId":"z4","createRun":{"durationS":-0.001}})", "invalid_parameter", "duration"},
           {R"({"requestId":"z5","createRun":{"pacing":"PACING_MULTIPLE","speed":0}})", "out_of_range", "createRun.speed"},
           {R"({"requestId":"z6","createRun":{"pacing":"PACING_MULTIPLE","speed":-2}})", "out_of_range", "createRun.speed"},
           {R"({"requestId":"z7","controlRun":{"runId":")" + run + R"(","action":"CONTROL_ACTION_STEP","steps":-3}})", "invalid_value", "controlRun.steps"},
       }) {
    const auto m = reply_to(c, k.text);
    EXPECT_EQ(error_code(m), k.code) << k.text << " -> " << m.DebugString();
    if (!k.field.empty()) {
      EXPECT_EQ(m.error().field(), k.field) << k.text;
    }
  }
  // zero duration is documented: the run goes on until stopped
  EXPECT_EQ(c.request(get_run("g", run), Encoding::kJson).run().run().status(), v1::RUN_STATUS_RUNNING);
  expect_undisturbed();
}

// ---- runs that are not there -------------------------------------------------------------------

TEST_F(Hostile, UnknownRunIdsAreRefusedByEveryRequest) {
  WsClient c(port());
  for (const std::string& run : std::vector<std::string>{"r999999", "", "r1/../r2", std::string(300, 'r')}) {
    v1::ClientMessage m = get_run("g", run);
    const auto r = c.request(m, Encoding::kJson);
    EXPECT_EQ(error_code(r), "unknown_run") << run;
    for (const v1::ClientMessage& other : {set_param("p", run, "stance_force", 1500.0), subscribe("s", run, 10),
                                           control("c", run, v1::CONTROL_ACTION_PAUSE)}) {
      EXPECT_EQ(error_code(c.request(other, Encoding::kBinary)), "unknown_run") << run;
    }
  }
  expect_undisturbed();
}

TEST_F(Hostile, RequestsAfterDeleteGetUnknownRun) {
  WsClient c(port());
  const std::string run = c.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson).run_created().run().run_id();
  ASSERT_TRUE(c.request(control("d", run, v1::CONTROL_ACTION_DELETE), Encoding::kJson).has_controlled());
  for (const v1::ClientMessage& m : {get_run("g", run), set_param("p", run, "stance_force", 1500.0), subscribe("s", run, 10),
                                     control("c2", run, v1::CONTROL_ACTION_RESUME), control("c3", run, v1::CONTROL_ACTION_DELETE)}) {
    const auto r = c.request(m, Encoding::kJson);
    EXPECT_EQ(error_code(r), "unknown_run") << m.DebugString();
  }
  EXPECT_EQ(http_get(port(), "/runs/" + run + "/trajectory.csv").status, 404);
  expect_undisturbed();
}

// ---- floods and crowds ---------------------------------------------------------------------------

class HostileLimits : public Hostile {
 protected:
  static server::Config config() {
    server::Config c = hostile_config();
    c.limits.max_requests_per_s = 20;
    c.limits.request_burst = 10;
    c.limits.max_connections = 6;
    return c;
  }
  HostileLimits() : Hostile(config()) {}
};

TEST_F(HostileLimits, AFloodOfRequestsIsRateLimitedAndEveryRequestAnswered) {
  WsClient c(port());
  const int sent = 60;
  for (int i = 0; i < sent; ++i) {
    std::string id = "f";
    id += std::to_string(i);  // (not "f" + ...: GCC 12 warns falsely of an overlapping copy)
    c.send(server::encode(hello(id), Encoding::kJson), false);
  }
  int answered = 0, limited = 0;
  std::set<std::string> ids;
  while (answered < sent) {
    auto r = c.read(10s);
    ASSERT_TRUE(r) << answered << " of " << sent << " answered";
    v1::ServerMessage m;
    ASSERT_TRUE(server::decode(r->data, Encoding::kJson, m));
    if (m.has_frame() || m.has_event()) continue;
    ++answered;
    ids.insert(m.request_id());
    if (m.has_error()) {
      EXPECT_EQ(m.error().code(), "rate_limited");
      EXPECT_NE(m.error().message().find("max-requests-per-s"), std::string::npos);
      ++limited;
    }
  }
  EXPECT_EQ(ids.size(), static_cast<std::size_t>(sent)) << "each request answered once, by its id";
  EXPECT_GE(limited, sent - 10 - 10);  // the burst, and what the rate refilled meanwhile
  EXPECT_LE(limited, sent - 10);
  EXPECT_GE(metric(port(), "biped_requests_rate_limited_total"), limited);
  std::this_thread::sleep_for(600ms);
  EXPECT_TRUE(c.request(hello("later"), Encoding::kJson).has_hello()) << "the limit refills";
  expect_undisturbed();
}

TEST_F(HostileLimits, TooManyConnectionsGet503AndOthersStay) {
  std::vector<std::unique_ptr<RawSocket>> crowd;  // open WebSockets, kept open
  std::string refusal;
  for (int i = 0; i < 10 && refusal.empty(); ++i) {
    auto s = std::make_unique<RawSocket>(port());
    s->send(upgrade_request("/ws"));
    const std::string r = s->read(3s, "\r\n\r\n");
    if (http_status(r) == 503) {
      refusal = r + s->read(1s);
    } else {
      ASSERT_EQ(http_status(r), 101) << r;
      crowd.push_back(std::move(s));
    }
  }
  EXPECT_EQ(http_status(refusal), 503);
  EXPECT_NE(refusal.find("max-connections"), std::string::npos);
  EXPECT_EQ(crowd.size(), 5u) << "max-connections 6, the watcher holds one";
  crowd.clear();
  std::this_thread::sleep_for(300ms);
  expect_undisturbed();
}

TEST_F(Hostile, AClientThatNeverReadsIsBoundedAndHarmsNoOne) {
  WsClient sink(port(), 4096);
  for (int i = 0; i < 4; ++i) {
    const std::string run = sink.request(create_run("c" + std::to_string(i), 0.0, v1::PACING_REALTIME), Encoding::kBinary)
                                .run_created().run().run_id();
    ASSERT_TRUE(sink.request(subscribe("s" + std::to_string(i), run, 1000), Encoding::kJson).has_subscribed());
  }
  // it stops reading now; its queue is capped by send-budget-bytes plus what the kernel holds
  std::this_thread::sleep_for(3s);
  const double queued = metric(port(), "biped_queue_bytes");
  EXPECT_LT(queued, 2.0 * test_config().limits.send_budget_bytes + 256 * 1024);
  EXPECT_GT(metric(port(), "biped_frames_dropped_total"), 0.0) << "its frames are dropped, newest kept";
  expect_undisturbed();
}

// The server writes several WebSocket messages in one write, and Beast answers the client's
// pings by itself: the two must never interleave. Pings sent while a fast stream fills a small
// receive buffer (so that batches are often only partly written when a ping arrives) are
// answered in order, between whole frames: the byte stream parses frame by frame, every message
// decodes, every pong carries its ping's payload.
TEST_F(Hostile, PingsDuringAFullStreamArePongedBetweenWholeFrames) {
  RawSocket s(port(), 4096);
  s.send(upgrade_request("/ws"));
  std::string bytes = s.read(5s, "\r\n\r\n");
  ASSERT_EQ(http_status(bytes), 101) << bytes.substr(0, 200);
  bytes.erase(0, bytes.find("\r\n\r\n") + 4);
  ASSERT_TRUE(shrink_server_send_buffer(s.local_port(), 4096));

  std::size_t messages = 0, frames = 0;
  std::vector<std::string> pongs;
  std::string run_id, bad;
  bool subscribed = false;
  // takes every whole server frame off the front of `bytes`
  auto parse = [&] {
    for (;;) {
      if (bytes.size() < 2) return;
      const auto b0 = static_cast<unsigned char>(bytes[0]);
      const auto b1 = static_cast<unsigned char>(bytes[1]);
      if ((b1 & 0x80) != 0 || (b0 & 0x70) != 0 || (b0 & 0x80) == 0) {
        bad = "a masked, reserved-bit or unfinished frame";
        return;
      }
      std::uint64_t len = b1 & 0x7f;
      std::size_t h = 2;
      if (len == 126) {
        if (bytes.size() < 4) return;
        len = (std::uint64_t{static_cast<unsigned char>(bytes[2])} << 8) | static_cast<unsigned char>(bytes[3]);
        h = 4;
      } else if (len == 127) {
        if (bytes.size() < 10) return;
        len = 0;
        for (int i = 0; i < 8; ++i) len = (len << 8) | static_cast<unsigned char>(bytes[2 + static_cast<std::size_t>(i)]);
        h = 10;
      }
      if (bytes.size() < h + len) return;
      const std::string payload = bytes.substr(h, len);
      bytes.erase(0, h + len);
      const int opcode = b0 & 0x0f;
      if (opcode == 0xA) {
        pongs.push_back(payload);
      } else if (opcode == 0x1 || opcode == 0x2) {
        v1::ServerMessage m;
        std::string error;
        if (!server::decode(payload, opcode == 0x2 ? Encoding::kBinary : Encoding::kJson, m, &error)) {
          bad = "an undecodable message: " + error;
          return;
        }
        ++messages;
        if (m.has_frame()) ++frames;
        if (m.has_run_created()) run_id = m.run_created().run().run_id();
        if (m.has_subscribed()) subscribed = true;
      } else if (opcode != 0x9) {
        bad = "opcode " + std::to_string(opcode);
        return;
      }
    }
  };
  auto pump = [&](std::chrono::milliseconds timeout) {
    bytes += s.read_some(1024, timeout);
    parse();
  };

  s.send(ws_frame(0x2, server::encode(create_run("c", 0.0, v1::PACING_AS_FAST_AS_POSSIBLE), Encoding::kBinary)));
  for (int i = 0; i < 100 && run_id.empty() && bad.empty(); ++i) pump(100ms);
  ASSERT_FALSE(run_id.empty()) << bad;
  s.send(ws_frame(0x2, server::encode(subscribe("s", run_id, 1000), Encoding::kBinary)));
  for (int i = 0; i < 100 && !subscribed && bad.empty(); ++i) pump(100ms);
  ASSERT_TRUE(subscribed) << bad;

  int pings = 0;
  auto ping = [&] { s.send(ws_frame(0x9, "ping " + std::to_string(pings++))); };
  // reading slowly, then not at all (for less than the idle timeout of 2 s): the server's send
  // buffer fills, its writes end part-way, and the pongs must wait for the rest of the batch
  // they fall into
  for (const auto phase : {1000ms, 800ms}) {
    const auto until = std::chrono::steady_clock::now() + phase;
    const bool reading = phase == 1000ms;
    while (std::chrono::steady_clock::now() < until && bad.empty()) {
      ping();
      if (reading) pump(1ms);
      std::this_thread::sleep_for(reading ? 1ms : 10ms);
    }
  }
  const auto drained = std::chrono::steady_clock::now() + 10s;
  while (std::chrono::steady_clock::now() < drained && pongs.size() < static_cast<std::size_t>(pings) && bad.empty()) {
    pump(20ms);
  }
  ASSERT_TRUE(bad.empty()) << bad << " after " << messages << " messages";
  ASSERT_EQ(pongs.size(), static_cast<std::size_t>(pings))
      << messages << " messages, " << bytes.size() << " bytes not yet a whole frame, peer closed "
      << s.peer_closed();
  for (int i = 0; i < pings; ++i) EXPECT_EQ(pongs[static_cast<std::size_t>(i)], "ping " + std::to_string(i));
  // The stream kept flowing. It is counted in messages, not frames: an as-fast-as-possible run
  // makes thousands of step events a second, a reader this slow cannot take them all, and in a
  // stream kept in the order things happened the few newest frames a subscription keeps are
  // mostly still behind older events when newer frames replace them (docs/protocol.md, "Slow
  // readers"). Frames were 17 to 1948 of 1300 to 5300 messages, depending on the load.
  EXPECT_GT(messages, 200u) << frames << " of them frames";
  EXPECT_GE(frames, 1u) << "the current state, first";
  EXPECT_FALSE(s.peer_closed());
  // an as-fast-as-possible run streamed at 1000 Hz into a stalled reader keeps a worker and a
  // network thread busy for the whole test: on 2 cores under a sanitizer the watcher may miss
  // (and is told of) somewhat more of its frames in this short test
  expect_undisturbed(0.25);
}

// ---- downloads ----------------------------------------------------------------------------------

// An as-fast-as-possible run of `seconds`, finished: its download replays seconds * 1000 ticks.
std::string finished_run(WsClient& c, double seconds) {
  const std::string run = c.request(create_run("long", seconds, v1::PACING_AS_FAST_AS_POSSIBLE), Encoding::kBinary)
                              .run_created()
                              .run()
                              .run_id();
  for (int i = 0; i < 600; ++i) {
    if (c.request(get_run("g", run), Encoding::kBinary).run().run().status() == v1::RUN_STATUS_FINISHED) return run;
    std::this_thread::sleep_for(100ms);
  }
  throw std::runtime_error("run " + run + " did not finish");
}

class HostileDownloads : public Hostile {
 protected:
  static server::Config config() {
    server::Config c = hostile_config();
    c.download_threads = 1;
    c.limits.max_downloads = 2;
    return c;
  }
  HostileDownloads() : Hostile(config()) {}
};

// A download replays its run: up to seconds of CPU. It does so on a download thread in Linux's
// idle class (or at +10 niceness), not on the workers that pace live runs, and beyond
// max-downloads at once a download is refused at once with 503 naming the limit; the others
// arrive whole.
TEST_F(HostileDownloads, DownloadsReplayBelowLiveRunsAndBeyondTheLimitAreRefused) {
  WsClient c(port());
  const std::string run = finished_run(c, 60.0);
  std::vector<HttpResult> got(5);
  std::vector<std::thread> clients;
  for (auto& r : got) clients.emplace_back([&r, this, run] { r = http_get(port(), "/runs/" + run + "/trajectory.csv"); });
  for (auto& t : clients) t.join();
  int whole = 0, refused = 0;
  std::string body;
  for (const auto& r : got) {
    if (r.status == 503) {
      ++refused;
      EXPECT_NE(r.body.find("max-downloads 2"), std::string::npos) << r.body;
      continue;
    }
    ASSERT_EQ(r.status, 200) << r.body.substr(0, 200);
    ++whole;
    if (body.empty()) body = r.body;
    EXPECT_EQ(r.body, body);
  }
  EXPECT_GE(refused, 1) << "five at once, two allowed, each replaying 60 000 ticks";
  EXPECT_GE(whole, 1);
  EXPECT_EQ(std::count(body.begin(), body.end(), '\n'), 60002) << "the header and a row per tick";
  EXPECT_EQ(metric(port(), "biped_downloads_refused_total"), refused);
  EXPECT_EQ(metric(port(), "biped_downloads"), 0.0);
  // the thread that replayed them (this process is the server)
  int download_threads = 0;
  for (const auto& task : std::filesystem::directory_iterator("/proc/self/task")) {
    std::ifstream comm(task.path() / "comm");
    std::string name;
    std::getline(comm, name);
    if (name != "biped-download") continue;
    ++download_threads;
    const auto tid = static_cast<pid_t>(std::stol(task.path().filename().string()));
    errno = 0;
    const int nice = getpriority(PRIO_PROCESS, static_cast<id_t>(tid));
    EXPECT_TRUE(sched_getscheduler(tid) == SCHED_IDLE || (errno == 0 && nice >= 10))
        << "policy " << sched_getscheduler(tid) << ", nice " << nice;
  }
  EXPECT_EQ(download_threads, 1);
  expect_undisturbed();
}

// The request's header timeout (1 s here) is for the request; the answer to it may take longer
// to read: a large download read slowly arrives whole.
TEST_F(Hostile, ADownloadReadSlowerThanTheHeaderTimeoutArrivesWhole) {
  WsClient c(port());
  const std::string run = finished_run(c, 40.0);
  RawSocket s(port(), 16384);
  s.send("GET /runs/" + run + "/trajectory.csv HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n");
  std::string bytes = s.read(10s, "\r\n\r\n");
  const auto head_end = bytes.find("\r\n\r\n");
  ASSERT_NE(head_end, std::string::npos) << bytes.substr(0, 200);
  ASSERT_EQ(http_status(bytes), 200) << bytes.substr(0, 200);
  // the trajectory is streamed as it is replayed: chunked, the end marked by the last chunk
  ASSERT_NE(bytes.find("Transfer-Encoding: chunked"), std::string::npos) << bytes.substr(0, head_end);
  std::string body = bytes.substr(head_end + 4);
  const auto t0 = std::chrono::steady_clock::now();
  const auto complete = [&body] { return body.size() >= 5 && body.compare(body.size() - 5, 5, "0\r\n\r\n") == 0; };
  while (!complete() && !s.peer_closed()) {
    body += s.read_some(4096, 2s);
    std::this_thread::sleep_for(1ms);
  }
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_TRUE(complete()) << "after " << took << " s, " << body.size() << " bytes";
  // every row arrived: the header, a row per tick of the 40 s run
  EXPECT_NE(body.find("\n40.000000,"), std::string::npos);
  EXPECT_GT(took, 1.5) << "read for longer than the header timeout";
  expect_undisturbed();
}

// ---- HTTP ---------------------------------------------------------------------------------------

TEST_F(Hostile, OversizedHttpHeaderGets431) {
  RawSocket s(port());
  s.send("GET / HTTP/1.1\r\nHost: x\r\nX-Big: " + std::string(20000, 'a') + "\r\n\r\n");
  const std::string r = s.read(5s, "max-http-header-bytes");
  EXPECT_EQ(http_status(r), 431) << r.substr(0, 200);
  EXPECT_NE(r.find("max-http-header-bytes"), std::string::npos);
  expect_undisturbed();
}

TEST_F(Hostile, OversizedHttpBodyGets413) {
  // only GET and HEAD are served, but the body is read (and limited) before the method is
  // looked at: a large one is refused by size, naming the limit
  RawSocket s(port());
  const std::string body(40000, 'b');
  s.send("POST /metrics HTTP/1.1\r\nHost: x\r\nContent-Length: " + std::to_string(body.size()) +
         "\r\n\r\n" + body);
  const std::string r = s.read(5s, "16384");
  EXPECT_EQ(http_status(r), 413) << r.substr(0, 200);
  EXPECT_NE(r.find("exceeds 16384 bytes"), std::string::npos) << r.substr(0, 300);
  expect_undisturbed();
}

TEST_F(Hostile, SlowlorisIsCutOffAtTheHeaderTimeout) {
  RawSocket s(port());
  const std::string request = "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa\r\n\r\n";
  const auto t0 = std::chrono::steady_clock::now();
  std::size_t sent = 0;
  bool cut = false;
  for (; sent < request.size(); ++sent) {
    if (!s.send(request.substr(sent, 1))) {
      cut = true;
      break;
    }
    s.read(100ms);
    if (s.peer_closed()) {
      cut = true;
      break;
    }
  }
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_TRUE(cut) << "the server waited for all " << request.size() << " bytes";
  EXPECT_LT(took, 3.0) << "header timeout is 1 s";
  // a normal request meanwhile is served at once
  EXPECT_EQ(http_get(port(), "/healthz").status, 200);
  expect_undisturbed();
}

TEST_F(Hostile, PathTraversalInEveryFormServesNothingOutside) {
  for (const std::string& target : std::vector<std::string>{"/../CMakeLists.txt", "/%2e%2e/CMakeLists.txt", "/%2E%2E%2FCMakeLists.txt", "/..%2fCMakeLists.txt",
        "/..%2FCMakeLists.txt", "/.%2e/CMakeLists.txt", "/%2e./CMakeLists.txt", "/web/../../CMakeLists.txt",
        "/js/../../CMakeLists.txt", "/%252e%252e/CMakeLists.txt", "/..\\CMakeLists.txt", "/..%5cCMakeLists.txt",
        "/%c0%ae%c0%ae/CMakeLists.txt", "/%uff0e%uff0e/CMakeLists.txt", "//etc/passwd", "/etc/passwd%00.html",
        "/index.html%00", "/./../CMakeLists.txt", "/...//CMakeLists.txt", "/runs/../CMakeLists.txt",
        "/runs/..%2f..%2fCMakeLists.txt/summary.json", "/runs/%2e%2e/summary.json", "http://127.0.0.1/../CMakeLists.txt",
        "../CMakeLists.txt", "*"}) {
    const HttpResult r = http_get(port(), target);
    EXPECT_TRUE(r.status == 400 || r.status == 403 || r.status == 404) << target << " -> " << r.status;
    EXPECT_EQ(r.body.find("cmake_minimum_required"), std::string::npos) << target;
    EXPECT_EQ(r.body.find("root:"), std::string::npos) << target;
  }
  // and a WebSocket upgrade at a traversal of /ws
  RawSocket s(port());
  s.send(upgrade_request("/ws/../../CMakeLists.txt"));
  EXPECT_EQ(http_status(s.read(3s, "\r\n\r\n")), 404);
  expect_undisturbed();
}

// ---- access control ------------------------------------------------------------------------------

constexpr const char* kToken = "s3cret-token_for.tests~1";

server::Config token_config() {
  server::Config c = hostile_config();
  c.token = kToken;
  c.allowed_origins = "https://viewer.example.org";
  return c;
}

class HostileAccess : public Hostile {
 protected:
  HostileAccess() : Hostile(token_config(), std::string("/ws?token=") + kToken) {}

  // The status of a raw upgrade with these extra headers, and the whole response head.
  std::pair<int, std::string> upgrade(const std::string& target, const std::string& headers) {
    RawSocket s(port());
    s.send(upgrade_request(target, headers));
    const std::string r = s.read(3s, "\r\n\r\n");
    return {http_status(r), r};
  }
};

TEST_F(HostileAccess, WithoutTheTokenEveryUpgradeAndApiRequestGets401) {
  const std::string wrong = std::string(kToken).substr(0, 10) + "X";
  for (const auto& [target, headers] : std::vector<std::pair<std::string, std::string>>{
           {"/ws", ""},
           {"/ws?token=" + wrong, ""},
           {"/ws?token=", ""},
           {"/ws", "Authorization: Bearer " + wrong + "\r\n"},
           {"/ws", "Authorization: Basic " + std::string(kToken) + "\r\n"},
           {"/ws", "Authorization: Bearer " + std::string(kToken) + "x\r\n"},
           {"/ws", "Sec-WebSocket-Protocol: biped.v1, bearer." + wrong + "\r\n"},
           {"/ws", "Sec-WebSocket-Protocol: " + std::string(kToken) + "\r\n"},
       }) {
    const auto [status, head] = upgrade(target, headers);
    EXPECT_EQ(status, 401) << target << " " << headers;
    EXPECT_NE(head.find("WWW-Authenticate: Bearer"), std::string::npos);
  }
  for (const std::string& target : std::vector<std::string>{"/metrics", "/runs/" + demo_ + "/summary.json", "/runs/" + demo_ + "/trajectory.csv",
                                   "/metrics?token=" + wrong}) {
    const HttpResult r = http_get(port(), target);
    EXPECT_EQ(r.status, 401) << target;
    EXPECT_NE(r.body.find("access token"), std::string::npos);
  }
  // the viewer's files and the probes stay open
  EXPECT_EQ(http_get(port(), "/").status, 200);
  EXPECT_EQ(http_get(port(), "/healthz").status, 200);
  EXPECT_EQ(http_get(port(), "/readyz").status, 200);
  expect_undisturbed();
}

TEST_F(HostileAccess, TheTokenIsTakenFromTheHeaderTheSubprotocolOrTheQuery) {
  auto [status, head] = upgrade("/ws", "Authorization: Bearer " + std::string(kToken) + "\r\n");
  EXPECT_EQ(status, 101) << head;
  std::tie(status, head) = upgrade("/ws", "Sec-WebSocket-Protocol: biped.v1, bearer." + std::string(kToken) + "\r\n");
  EXPECT_EQ(status, 101) << head;
  EXPECT_NE(head.find("Sec-WebSocket-Protocol: biped.v1\r\n"), std::string::npos) << head;
  EXPECT_EQ(head.find(kToken), std::string::npos) << "the token is never echoed";
  std::tie(status, head) = upgrade(std::string("/ws?token=") + kToken, "");
  EXPECT_EQ(status, 101) << head;
  EXPECT_EQ(http_get(port(), std::string("/metrics?token=") + kToken).status, 200);
  EXPECT_EQ(http_get(port(), "/runs/" + demo_ + "/summary.json?token=" + kToken).status, 200);
  expect_undisturbed();
}

TEST_F(HostileAccess, AForeignOriginGets403AndTheAllowedOnesGetIn) {
  const std::string auth = "Authorization: Bearer " + std::string(kToken) + "\r\n";
  for (const std::string origin : {"https://evil.example.com", "http://viewer.example.org", "https://viewer.example.org.evil.com",
                                   "null", "https://127.0.0.2"}) {
    const auto [status, head] = upgrade("/ws", auth + "Origin: " + origin + "\r\n");
    EXPECT_EQ(status, 403) << origin;
  }
  for (const std::string origin : {"https://viewer.example.org", "HTTPS://Viewer.Example.org:443"}) {
    const auto [status, head] = upgrade("/ws", auth + "Origin: " + origin + "\r\n");
    EXPECT_EQ(status, 101) << origin;
  }
  // no Origin: not a browser (scripts, bipedctl); it still needs the token
  EXPECT_EQ(upgrade("/ws", auth).first, 101);
  expect_undisturbed();
}

TEST(HostileOrigin, TheDefaultIsTheServersOwnOrigin) {
  RunningServer server(hostile_config());
  auto status = [&](const std::string& headers) {
    RawSocket s(server.port());
    s.send("GET /ws HTTP/1.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
           "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n" +
           headers + "\r\n");
    return http_status(s.read(3s, "\r\n\r\n"));
  };
  const std::string host = "127.0.0.1:" + std::to_string(server.port());
  EXPECT_EQ(status("Host: " + host + "\r\nOrigin: http://" + host + "\r\n"), 101);
  EXPECT_EQ(status("Host: " + host + "\r\nOrigin: http://localhost:" + std::to_string(server.port()) + "\r\n"), 403);
  EXPECT_EQ(status("Host: " + host + "\r\nOrigin: http://127.0.0.1:1\r\n"), 403);
  EXPECT_EQ(status("Host: " + host + "\r\nOrigin: https://evil.example.com\r\n"), 403);
  EXPECT_EQ(status("Host: " + host + "\r\n"), 101);
}

TEST_F(HostileAccess, TheTokenIsNeverLogged) {
  auto ring = std::make_shared<spdlog::sinks::ringbuffer_sink_mt>(10000);
  auto logger = spdlog::default_logger();
  logger->sinks().push_back(ring);
  const auto level = logger->level();
  logger->set_level(spdlog::level::trace);
  const std::string wrong = std::string(kToken) + "WRONG";
  upgrade("/ws?token=" + wrong, "");
  upgrade("/ws", "Authorization: Bearer " + wrong + "\r\n");
  upgrade("/ws", "Sec-WebSocket-Protocol: biped.v1, bearer." + wrong + "\r\n");
  upgrade(std::string("/ws?token=") + kToken, "Origin: https://evil.example.com\r\n");
  http_get(port(), "/missing.html?token=" + wrong);
  http_get(port(), std::string("/missing.html?token=") + kToken);
  http_get(port(), "/metrics?token=" + wrong);
  {
    WsClient c(port(), 0, std::string("/ws?token=") + kToken);
    c.request(hello("h"), Encoding::kJson);
  }
  std::this_thread::sleep_for(200ms);
  logger->set_level(level);
  logger->sinks().pop_back();
  const auto lines = ring->last_formatted();
  EXPECT_GT(lines.size(), 3u) << "the refusals are logged";
  for (const std::string& line : lines) {
    EXPECT_EQ(line.find(kToken), std::string::npos) << line;
  }
}

// ---- faults ---------------------------------------------------------------------------------------

// The id of the run whose ticks throw (read on the workers).
std::mutex g_victim_mu;
std::string g_victim;

TEST(HostileFault, TheWorkerPoolSurvivesARunThatThrows) {
  server::Config config = hostile_config();
  config.fault_before_tick = [](const std::string& run_id, long tick) {
    std::lock_guard lock(g_victim_mu);
    if (run_id == g_victim && tick > 200) throw std::runtime_error("injected fault at tick " + std::to_string(tick));
  };
  RunningServer server(config);
  WsClient c(server.port());
  // as-fast-as-possible runs keep both workers busy while the victim throws on one of them
  std::vector<std::string> others;
  for (int i = 0; i < 3; ++i) {
    others.push_back(c.request(create_run("o" + std::to_string(i), 3.0, v1::PACING_AS_FAST_AS_POSSIBLE), Encoding::kJson)
                         .run_created().run().run_id());
  }
  const std::string victim = c.request(create_run("v", 0.0, v1::PACING_REALTIME, 0.0, true), Encoding::kJson)
                                 .run_created().run().run_id();
  ASSERT_TRUE(c.request(subscribe("s", victim, 20), Encoding::kJson).has_subscribed());
  {
    std::lock_guard lock(g_victim_mu);
    g_victim = victim;
  }
  ASSERT_TRUE(c.request(control("r", victim, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
  StreamLog log;
  read_stream(c, log, 10s);
  ASSERT_TRUE(log.ended) << "the failing run ends with an event";
  ASSERT_FALSE(log.events.empty());
  EXPECT_EQ(log.events.back().type(), v1::EVENT_TYPE_FALL);
  const v1::RunInfo info = c.request(get_run("g", victim), Encoding::kJson).run().run();
  EXPECT_EQ(info.status(), v1::RUN_STATUS_FALLEN);
  EXPECT_NE(info.outcome().find("injected fault at tick 201"), std::string::npos) << info.outcome();
  EXPECT_NEAR(info.sim_time(), 0.200, 1e-9) << "it stopped at the tick that threw";
  // the others ran on to their ends, and new runs still run
  for (const std::string& id : others) {
    v1::RunInfo o;
    for (int i = 0; i < 100; ++i) {
      o = c.request(get_run("g", id), Encoding::kJson).run().run();
      if (o.status() != v1::RUN_STATUS_RUNNING) break;
      std::this_thread::sleep_for(100ms);
    }
    EXPECT_EQ(o.status(), v1::RUN_STATUS_FINISHED) << id;
  }
  const std::string after = c.request(create_run("a", 1.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true), Encoding::kJson)
                                .run_created().run().run_id();
  ASSERT_TRUE(c.request(subscribe("s2", after, 10), Encoding::kJson).has_subscribed());
  ASSERT_TRUE(c.request(control("r2", after, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
  StreamLog after_log;
  read_stream(c, after_log, 20s);
  ASSERT_TRUE(after_log.ended);
  EXPECT_EQ(after_log.events.back().type(), v1::EVENT_TYPE_FINISHED);
}

}  // namespace
}  // namespace biped::test
