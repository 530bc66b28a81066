// Runs belong to an owner token, not to a connection: a later connection presenting the token
// takes them back (after a reset or a clean close), an away owner's runs go on for the grace
// period and then pause (and stop after a further retention), a client key is scoped to its owner
// and refuses another request, and the demo is read-only for visitors, who fork it instead.
// A real server on loopback, real sockets.

#include <gtest/gtest.h>

#include <chrono>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "server_fixture.hpp"

namespace biped::test {
namespace {
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

constexpr const char* kOperator = "operator-0123456789abcdef";

server::Config owner_config(double grace_s, double retention_s = 300.0) {
  server::Config c = test_config();
  c.limits.orphan_grace_s = grace_s;
  c.limits.run_retention_s = retention_s;
  c.operator_token = kOperator;
  return c;
}

// Says hello (presenting `token` when given) and returns the token the connection holds.
std::string hello_as(WsClient& c, const std::string& token = "") {
  v1::ClientMessage m = hello("h");
  m.mutable_hello()->set_owner_token(token);
  const v1::ServerMessage r = c.request(m, Encoding::kJson);
  EXPECT_TRUE(r.has_hello()) << r.DebugString();
  return r.hello().owner_token();
}

v1::RunInfo info_of(WsClient& c, const std::string& run) {
  const v1::ServerMessage r = c.request(get_run("g", run), Encoding::kJson);
  EXPECT_TRUE(r.has_run()) << r.DebugString();
  return r.run().run();
}

std::string new_run(WsClient& c) {
  const v1::ServerMessage r = c.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson);
  EXPECT_TRUE(r.has_run_created()) << r.DebugString();
  return r.run_created().run().run_id();
}

// Polls the run until its status is `want` or `within` has passed; returns the last status.
v1::RunStatus wait_status(WsClient& c, const std::string& run, v1::RunStatus want, std::chrono::milliseconds within) {
  const auto until = Clock::now() + within;
  v1::RunStatus s = info_of(c, run).status();
  while (s != want && Clock::now() < until) {
    std::this_thread::sleep_for(50ms);
    s = info_of(c, run).status();
  }
  return s;
}

// The simulated time of the next frame of `run` on `c`.
double next_frame_time(WsClient& c, const std::string& run) {
  for (int i = 0; i < 200; ++i) {
    auto m = c.next_stream(2s);
    if (!m) break;
    if (m->has_frame() && m->frame().run_id() == run) return m->frame().sim_time();
  }
  ADD_FAILURE() << "no frame of " << run;
  return -1.0;
}

// A run taken back by its owner's next connection goes on as before: still running (it never
// stopped), steerable, its stream continuing; and the grace clock stops.
void expect_taken_back(std::uint16_t port, bool reset) {
  std::string token, run;
  double seen = 0.0;
  {
    WsClient a(port);
    token = hello_as(a);
    EXPECT_EQ(token.size(), 32u);
    run = new_run(a);
    ASSERT_TRUE(a.request(subscribe("s", run, 50.0), Encoding::kJson).has_subscribed());
    seen = next_frame_time(a, run);
    if (reset) {
      a.abort();
    } else {
      a.close();
    }
  }
  std::this_thread::sleep_for(300ms);
  WsClient b(port);
  EXPECT_EQ(hello_as(b, token), token);
  const v1::RunInfo back = info_of(b, run);
  EXPECT_EQ(back.status(), v1::RUN_STATUS_RUNNING) << "the run went on while its owner was away";
  EXPECT_GT(back.sim_time(), seen + 0.2);
  // steer it, then watch it again: the stream continues where the run is
  const v1::ServerMessage paused = b.request(control("p", run, v1::CONTROL_ACTION_PAUSE), Encoding::kJson);
  ASSERT_TRUE(paused.has_controlled()) << paused.DebugString();
  EXPECT_EQ(paused.controlled().run().status(), v1::RUN_STATUS_PAUSED);
  ASSERT_TRUE(b.request(control("r", run, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
  const v1::ServerMessage sub = b.request(subscribe("s2", run, 50.0), Encoding::kBinary);
  ASSERT_TRUE(sub.has_subscribed()) << sub.DebugString();
  const double first = next_frame_time(b, run);
  EXPECT_GE(first, paused.controlled().run().sim_time() - 1e-9);
  const double later = next_frame_time(b, run);
  EXPECT_GT(later, first);
  // the grace (1.5 s) counted from the disconnect has passed: taken back, the run is not paused
  std::this_thread::sleep_for(1800ms);
  EXPECT_EQ(info_of(b, run).status(), v1::RUN_STATUS_RUNNING);
}

TEST(Ownership, ANewConnectionWithTheTokenTakesTheRunsBackAfterAReset) {
  RunningServer server(owner_config(1.5));
  expect_taken_back(server.port(), true);
}

TEST(Ownership, ANewConnectionWithTheTokenTakesTheRunsBackAfterACleanClose) {
  RunningServer server(owner_config(1.5));
  expect_taken_back(server.port(), false);
}

TEST(Ownership, AnAwayOwnersRunsPauseAfterTheGraceAndStopAfterTheRetention) {
  constexpr double kGrace = 1.0, kRetention = 2.0;
  RunningServer server(owner_config(kGrace, kRetention));
  WsClient watcher(server.port());
  hello_as(watcher);
  std::string token, r1, r2;
  {
    WsClient a(server.port());
    token = hello_as(a);
    r1 = new_run(a);
    r2 = new_run(a);
  }
  const auto gone = Clock::now();
  ASSERT_TRUE(watcher.request(subscribe("w", r1, 10.0), Encoding::kJson).has_subscribed());
  std::this_thread::sleep_for(500ms);
  EXPECT_EQ(info_of(watcher, r1).status(), v1::RUN_STATUS_RUNNING) << "within the grace the runs go on";
  // the pause comes with an event that says why
  v1::Event paused;
  while (Clock::now() - gone < 5s && paused.type() != v1::EVENT_TYPE_PAUSED) {
    auto m = watcher.next_stream(500ms);
    if (m && m->has_event()) paused = m->event();
  }
  const double paused_after = std::chrono::duration<double>(Clock::now() - gone).count();
  ASSERT_EQ(paused.type(), v1::EVENT_TYPE_PAUSED) << "no pause within 5 s";
  EXPECT_NE(paused.reason().find("owner"), std::string::npos) << paused.reason();
  EXPECT_GE(paused_after, kGrace - 0.05);
  EXPECT_LT(paused_after, kGrace + 2.5);
  EXPECT_EQ(wait_status(watcher, r2, v1::RUN_STATUS_PAUSED, 2s), v1::RUN_STATUS_PAUSED);
  // a visitor without the token leaves them be; the owner takes them back and resumes one
  {
    WsClient again(server.port());
    EXPECT_EQ(hello_as(again, token), token);
    const v1::ServerMessage resumed = again.request(control("r", r1, v1::CONTROL_ACTION_RESUME), Encoding::kJson);
    ASSERT_TRUE(resumed.has_controlled()) << resumed.DebugString();
    EXPECT_EQ(resumed.controlled().run().status(), v1::RUN_STATUS_RUNNING);
    std::this_thread::sleep_for(std::chrono::duration<double>(kGrace + kRetention + 0.5));
    EXPECT_EQ(info_of(again, r1).status(), v1::RUN_STATUS_RUNNING) << "its owner is back: no clock runs";
    EXPECT_EQ(info_of(again, r2).status(), v1::RUN_STATUS_PAUSED);
  }
  // away again: the running one pauses after the grace, both stop after grace + retention
  const auto gone_again = Clock::now();
  EXPECT_EQ(wait_status(watcher, r1, v1::RUN_STATUS_PAUSED, 4s), v1::RUN_STATUS_PAUSED);
  EXPECT_EQ(wait_status(watcher, r1, v1::RUN_STATUS_STOPPED, 6s), v1::RUN_STATUS_STOPPED);
  EXPECT_GE(std::chrono::duration<double>(Clock::now() - gone_again).count(), kGrace + kRetention - 0.05);
  EXPECT_EQ(wait_status(watcher, r2, v1::RUN_STATUS_STOPPED, 2s), v1::RUN_STATUS_STOPPED);
  // stopped, they are ended runs: listed and downloadable for the retention
  EXPECT_EQ(http_get(server.port(), "/runs/" + r2 + "/summary.json").status, 200);
}

TEST(Ownership, AClientKeyBelongsToItsOwnerAndRefusesADifferentRequest) {
  RunningServer server(owner_config(60.0));
  auto keyed = [](const std::string& id, double stance_force) {
    v1::ClientMessage m = create_run(id, 0.0, v1::PACING_REALTIME);
    m.mutable_create_run()->set_client_key("trial-7");
    auto* p = m.mutable_create_run()->add_params();
    p->set_key("stance_force");
    p->set_number(stance_force);
    return m;
  };
  std::string token, run;
  {
    WsClient a(server.port());
    token = hello_as(a);
    const v1::ServerMessage first = a.request(keyed("1", 1450.0), Encoding::kJson);
    ASSERT_TRUE(first.has_run_created()) << first.DebugString();
    EXPECT_FALSE(first.run_created().existing());
    run = first.run_created().run().run_id();
    const v1::ServerMessage retry = a.request(keyed("2", 1450.0), Encoding::kBinary);
    ASSERT_TRUE(retry.has_run_created()) << retry.DebugString();
    EXPECT_TRUE(retry.run_created().existing());
    EXPECT_EQ(retry.run_created().run().run_id(), run);
    const v1::ServerMessage other = a.request(keyed("3", 1500.0), Encoding::kJson);
    ASSERT_TRUE(other.has_error()) << other.DebugString();
    EXPECT_EQ(other.error().code(), "conflict");
    EXPECT_EQ(other.error().field(), "createRun.clientKey");
    EXPECT_NE(other.error().message().find(run), std::string::npos) << other.error().message();
    a.abort();
  }
  // the retry that matters: after the connection dropped, from a new one with the token
  WsClient b(server.port());
  hello_as(b, token);
  const v1::ServerMessage after = b.request(keyed("4", 1450.0), Encoding::kJson);
  ASSERT_TRUE(after.has_run_created()) << after.DebugString();
  EXPECT_TRUE(after.run_created().existing());
  EXPECT_EQ(after.run_created().run().run_id(), run);
  EXPECT_EQ(after.run_created().run().status(), v1::RUN_STATUS_RUNNING);
  // another owner's key of the same name is another key
  WsClient c(server.port());
  hello_as(c);
  const v1::ServerMessage theirs = c.request(keyed("5", 1500.0), Encoding::kJson);
  ASSERT_TRUE(theirs.has_run_created()) << theirs.DebugString();
  EXPECT_FALSE(theirs.run_created().existing());
  EXPECT_NE(theirs.run_created().run().run_id(), run);
}

TEST(Ownership, ABadOwnerTokenIsRefusedNamingTheField) {
  RunningServer server(owner_config(60.0));
  WsClient c(server.port());
  for (const std::string& bad : std::vector<std::string>{"short", "has spaces in it, not allowed", std::string(129, 'a')}) {
    v1::ClientMessage m = hello("h");
    m.mutable_hello()->set_owner_token(bad);
    const v1::ServerMessage r = c.request(m, Encoding::kJson);
    ASSERT_TRUE(r.has_error()) << bad;
    EXPECT_EQ(r.error().code(), "invalid_value");
    EXPECT_EQ(r.error().field(), "hello.ownerToken");
  }
  v1::ClientMessage list;
  list.set_request_id("l");
  list.mutable_list_runs();
  EXPECT_TRUE(c.request(list, Encoding::kJson).has_runs()) << "the connection goes on";
}

std::vector<std::string> csv_lines(const std::string& body, std::size_t n) {
  std::vector<std::string> lines;
  std::istringstream in(body);
  std::string line;
  while (lines.size() < n && std::getline(in, line)) lines.push_back(line);
  return lines;
}

TEST(Ownership, VisitorsWatchAndForkTheDemoAndOnlyTheOperatorSteersIt) {
  RunningServer server(owner_config(60.0));
  WsClient visitor(server.port());
  v1::ClientMessage h = hello("h");
  const v1::ServerMessage hi = visitor.request(h, Encoding::kJson);
  const std::string demo = hi.hello().demo_run_id();
  ASSERT_FALSE(demo.empty());
  EXPECT_TRUE(info_of(visitor, demo).demo());
  std::this_thread::sleep_for(1500ms);  // some past to fork

  for (const v1::ClientMessage& steer :
       {control("p", demo, v1::CONTROL_ACTION_PAUSE), control("s", demo, v1::CONTROL_ACTION_STOP),
        control("x", demo, v1::CONTROL_ACTION_RESET), set_param("k", demo, "stance_force", 1500.0)}) {
    const v1::ServerMessage r = visitor.request(steer, Encoding::kJson);
    ASSERT_TRUE(r.has_error()) << r.DebugString();
    EXPECT_EQ(r.error().code(), "forbidden");
    EXPECT_NE(r.error().message().find("forkOf"), std::string::npos) << r.error().message();
    EXPECT_EQ(r.error().field(), steer.has_set_params() ? "setParams.runId" : "controlRun.runId");
  }
  EXPECT_EQ(info_of(visitor, demo).status(), v1::RUN_STATUS_RUNNING);

  // a fork: a copy at the demo's current state, the visitor's to steer
  v1::ClientMessage fork;
  fork.set_request_id("f");
  fork.mutable_create_run()->set_fork_of(demo);
  fork.mutable_create_run()->set_pacing(v1::PACING_REALTIME);
  const v1::ServerMessage forked = visitor.request(fork, Encoding::kJson);
  ASSERT_TRUE(forked.has_run_created()) << forked.DebugString();
  const v1::RunInfo copy = forked.run_created().run();
  EXPECT_EQ(copy.forked_from(), demo);
  EXPECT_GT(copy.forked_at_sim_time(), 1.0);
  EXPECT_NEAR(copy.sim_time(), copy.forked_at_sim_time(), 0.05);
  EXPECT_FALSE(copy.demo());
  EXPECT_GT(copy.params_size(), 0);
  const v1::ServerMessage changed = visitor.request(set_param("k", copy.run_id(), "stance_force", 1480.0), Encoding::kJson);
  EXPECT_TRUE(changed.has_params_set()) << changed.DebugString();
  ASSERT_TRUE(visitor.request(control("p", copy.run_id(), v1::CONTROL_ACTION_PAUSE), Encoding::kJson).has_controlled());
  // its past is the demo's, row for row, up to the fork
  const long rows = static_cast<long>(copy.forked_at_sim_time() * 1000.0);
  const auto mine = csv_lines(http_get(server.port(), "/runs/" + copy.run_id() + "/trajectory.csv").body, rows);
  const auto theirs = csv_lines(http_get(server.port(), "/runs/" + demo + "/trajectory.csv").body, rows);
  ASSERT_EQ(mine.size(), static_cast<std::size_t>(rows));
  EXPECT_EQ(mine, theirs);

  // a fork takes the run's own scenario and parameters
  v1::ClientMessage wrong = fork;
  wrong.mutable_create_run()->set_scenario("accelerate");
  const v1::ServerMessage refused = visitor.request(wrong, Encoding::kJson);
  ASSERT_TRUE(refused.has_error());
  EXPECT_EQ(refused.error().code(), "invalid_value");
  EXPECT_EQ(refused.error().field(), "createRun.scenario");
  v1::ClientMessage nothing = fork;
  nothing.mutable_create_run()->set_fork_of("r999");
  EXPECT_EQ(visitor.request(nothing, Encoding::kJson).error().field(), "createRun.forkOf");

  // the operator may steer the demo
  WsClient op(server.port());
  hello_as(op, kOperator);
  const v1::ServerMessage paused = op.request(control("p", demo, v1::CONTROL_ACTION_PAUSE), Encoding::kJson);
  ASSERT_TRUE(paused.has_controlled()) << paused.DebugString();
  EXPECT_EQ(paused.controlled().run().status(), v1::RUN_STATUS_PAUSED);
  EXPECT_TRUE(op.request(control("r", demo, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
}

}  // namespace
}  // namespace biped::test
