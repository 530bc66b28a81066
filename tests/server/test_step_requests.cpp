// STEP requests of up to 60 000 ticks run on a worker in chunks, like an as-fast-as-possible
// run: a client sending three of them back to back gets three replies, in order, each 60 s of
// simulated time further on, while another connection's 100 Hz frames of a real-time run keep
// arriving on time; and a STEP whose run is stopped meanwhile is answered, not lost.

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <iostream>
#include <thread>
#include <vector>

#include "server_fixture.hpp"

namespace biped::test {
namespace {

using Clock = std::chrono::steady_clock;
constexpr std::uint32_t kMaxStep = 60000;  // ticks of 1 ms: the most one STEP may ask for

// The replies (not frames or events) to requests sent with `send`, in the order they arrive,
// until `count` have or `timeout` has passed.
std::vector<v1::ServerMessage> read_replies(WsClient& c, size_t count, std::chrono::milliseconds timeout) {
  std::vector<v1::ServerMessage> out;
  const auto deadline = Clock::now() + timeout;
  while (out.size() < count) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    if (left <= 0ms) break;
    auto r = c.read(left);
    if (!r) break;
    v1::ServerMessage m;
    if (!server::decode(r->data, r->binary ? Encoding::kBinary : Encoding::kJson, m)) {
      ADD_FAILURE() << "undecodable server message: " << r->data.substr(0, 200);
      break;
    }
    if (m.has_frame() || m.has_event()) continue;
    out.push_back(std::move(m));
  }
  return out;
}

void send(WsClient& c, const v1::ClientMessage& m) { c.send(server::encode(m, Encoding::kBinary), true); }

// A paused, open-ended steady run; `dt` > 0 sets its RK4 step, s.
std::string paused_run(WsClient& c, double dt = 0.0) {
  v1::ClientMessage create = create_run("c", 0.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true);
  if (dt > 0.0) {
    auto* p = create.mutable_create_run()->add_params();
    p->set_key("dt");
    p->set_number(dt);
  }
  const auto created = c.request(create, Encoding::kBinary);
  if (!created.has_run_created()) throw std::runtime_error("createRun: " + created.DebugString());
  return created.run_created().run().run_id();
}

TEST(StepRequests, LongStepsLeaveOtherConnectionsFramesOnTime) {
  server::Config config = test_config();
  config.workers = server::Config{}.workers;  // the default pool, as deployed
  // one network thread for both connections: a STEP computed on it would hold A's frames back
  // for the whole stepping (about 1.3 s here)
  config.io_threads = 1;
  RunningServer server(config);

  // A watches a real-time run at 100 Hz and notes when each frame arrives
  WsClient a(server.port());
  const std::string watched =
      a.request(create_run("a", 0.0, v1::PACING_REALTIME), Encoding::kBinary).run_created().run().run_id();
  const auto sub = a.request(subscribe("s", watched, 100.0), Encoding::kBinary);
  ASSERT_TRUE(sub.has_subscribed()) << sub.DebugString();
  ASSERT_DOUBLE_EQ(sub.subscribed().frame_interval_s(), 0.01);
  std::vector<Clock::time_point> arrivals;  // written by the watching thread until it is joined
  std::atomic<bool> stop_watching{false};
  std::thread watching([&] {
    while (!stop_watching) {
      auto m = a.next_stream(100ms);
      if (m && m->has_frame()) arrivals.push_back(Clock::now());
    }
  });
  // the stream under way, then as long again as the stepping will take, to compare with
  std::this_thread::sleep_for(300ms);
  const Clock::time_point quiet_from = Clock::now();
  std::this_thread::sleep_for(2s);

  // B: three of the longest STEPs back to back on a paused run of its own, with ten RK4 steps
  // a tick so that its 180 000 ticks take seconds, not a fraction of one
  WsClient b(server.port());
  const std::string stepped = paused_run(b, 1e-4);
  const Clock::time_point began = Clock::now();
  for (const char* id : {"s1", "s2", "s3"}) send(b, control(id, stepped, v1::CONTROL_ACTION_STEP, kMaxStep));
  const std::vector<v1::ServerMessage> replies = read_replies(b, 3, 120s);
  const Clock::time_point answered = Clock::now();
  std::this_thread::sleep_for(100ms);  // a frame after the stepping closes the last gap
  stop_watching = true;
  watching.join();

  ASSERT_EQ(replies.size(), 3u) << "a STEP request went unanswered";
  const char* ids[] = {"s1", "s2", "s3"};
  for (size_t i = 0; i < replies.size(); ++i) {
    SCOPED_TRACE(ids[i]);
    EXPECT_EQ(replies[i].request_id(), ids[i]) << "replies out of order";
    ASSERT_TRUE(replies[i].has_controlled()) << replies[i].DebugString();
    EXPECT_EQ(replies[i].controlled().run().status(), v1::RUN_STATUS_PAUSED);
    EXPECT_NEAR(replies[i].controlled().run().sim_time(), 60.0 * static_cast<double>(i + 1), 1e-9);
  }

  // A's largest gap between consecutive frames while B's ticks ran, and before they did
  const auto largest_gap = [&arrivals](Clock::time_point from, Clock::time_point to, size_t& frames) {
    double gap_s = 0.0;
    frames = 0;
    for (size_t i = 1; i < arrivals.size(); ++i) {
      if (arrivals[i] < from || arrivals[i - 1] > to) continue;
      ++frames;
      gap_s = std::max(gap_s, std::chrono::duration<double>(arrivals[i] - arrivals[i - 1]).count());
    }
    return gap_s;
  };
  size_t during = 0, before = 0;
  const double largest_gap_s = largest_gap(began, answered, during);
  const double quiet_gap_s = largest_gap(quiet_from, began, before);
  const double stepping_s = std::chrono::duration<double>(answered - began).count();
  char figure[200];
  std::snprintf(figure, sizeof figure,
                "%.1f ms over %zu frames in %.2f s of stepping (180 s simulated); %.1f ms in the 2 s before",
                largest_gap_s * 1e3, during, stepping_s, quiet_gap_s * 1e3);
  std::cout << "largest gap between the watcher's 100 Hz frames: " << figure << '\n';
  RecordProperty("largest_frame_gap_ms", std::to_string(largest_gap_s * 1e3));
  RecordProperty("largest_frame_gap_before_ms", std::to_string(quiet_gap_s * 1e3));
  RecordProperty("stepping_s", std::to_string(stepping_s));
  if (!BIPED_SANITIZED) {
    EXPECT_GE(static_cast<double>(during), 0.5 * 100.0 * stepping_s) << "the watcher's stream slowed down";
  }
  // the watcher's stream keeps going while B steps: its largest gap stays well below the
  // stepping's length (on this 2-core machine, alone, 59-452 ms against 1.6-1.9 s of stepping;
  // the gap is a figure of the machine's scheduling, so the bound is relative to the stepping)
  if (BIPED_SANITIZED) return;  // a sanitizer slows every thread: the bound is for release builds
  EXPECT_LT(largest_gap_s, 0.5 * stepping_s) << figure;
}

TEST(StepRequests, AStepWhoseRunIsStoppedMeanwhileIsAnswered) {
  RunningServer server;
  WsClient c(server.port());
  // (a fine step: the 60 000 ticks take long enough for the STOP to land among them)
  const std::string run = paused_run(c, 1e-4);
  send(c, control("step", run, v1::CONTROL_ACTION_STEP, kMaxStep));
  send(c, control("stop", run, v1::CONTROL_ACTION_STOP));
  const std::vector<v1::ServerMessage> replies = read_replies(c, 2, 60s);
  ASSERT_EQ(replies.size(), 2u) << "a reply was lost";
  const v1::ServerMessage* step = nullptr;
  const v1::ServerMessage* stop = nullptr;
  for (const auto& r : replies) {
    if (r.request_id() == "step") step = &r;
    if (r.request_id() == "stop") stop = &r;
  }
  ASSERT_NE(step, nullptr);
  ASSERT_NE(stop, nullptr);
  ASSERT_TRUE(stop->has_controlled()) << stop->DebugString();
  EXPECT_EQ(stop->controlled().run().status(), v1::RUN_STATUS_STOPPED);
  ASSERT_TRUE(step->has_controlled()) << step->DebugString();
  // the STEP either finished before the STOP (paused at 60 s) or was cut short by it
  const v1::RunInfo& at = step->controlled().run();
  std::cout << "the STEP's reply: " << v1::RunStatus_Name(at.status()) << " at " << at.sim_time() << " s\n";
  if (at.status() == v1::RUN_STATUS_PAUSED) {
    EXPECT_NEAR(at.sim_time(), 60.0, 1e-9);
  } else {
    EXPECT_EQ(at.status(), v1::RUN_STATUS_STOPPED);
    EXPECT_LE(at.sim_time(), 60.0 + 1e-9);
  }
  EXPECT_LE(at.sim_time(), stop->controlled().run().sim_time() + 1e-9) << "the run moved after it stopped";
  // and the run stays where it stopped
  const v1::RunInfo later = c.request(get_run("g", run), Encoding::kBinary).run().run();
  EXPECT_EQ(later.status(), v1::RUN_STATUS_STOPPED);
  EXPECT_EQ(later.sim_time(), stop->controlled().run().sim_time());
}

}  // namespace
}  // namespace biped::test
