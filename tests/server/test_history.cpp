// A run's past on join (subscribe with fromSimTime) and lossless subscriptions, over real
// sockets: the past replayed on the subscription's grid and the live stream after it with no
// gap and no duplicate seq, equal to the downloaded trajectory row for row; a finished run
// reviewed whole; a lossless reader of an as-fast-as-possible run getting every frame while the
// run waits for it; a lossless reader falling behind a real-time run told so.

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <map>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "server_fixture.hpp"

namespace biped::test {
namespace {
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

v1::ClientMessage subscribe_past(const std::string& id, const std::string& run, double hz, double from,
                                 bool lossless = false) {
  v1::ClientMessage m = subscribe(id, run, hz);
  m.mutable_subscribe()->set_from_sim_time(from);
  m.mutable_subscribe()->set_lossless(lossless);
  return m;
}

// Every frame and event of one subscription, in arrival order.
struct Stream {
  std::vector<v1::Frame> frames;
  std::vector<v1::Event> events;
  int history_end_at = -1;  // frames before the HISTORY_END event
  bool ended = false;
};

// Reads `c`'s stream until `done` or the timeout.
void read_into(WsClient& c, Stream& s, std::chrono::milliseconds timeout, const std::function<bool(const Stream&)>& done,
               std::chrono::microseconds per_message = 0us) {
  const auto until = Clock::now() + timeout;
  while (Clock::now() < until && !done(s)) {
    auto m = c.next_stream(200ms);
    if (!m) continue;
    if (per_message.count() > 0) std::this_thread::sleep_for(per_message);
    if (m->has_frame()) s.frames.push_back(m->frame());
    if (m->has_event()) {
      s.events.push_back(m->event());
      const auto t = m->event().type();
      if (t == v1::EVENT_TYPE_HISTORY_END) s.history_end_at = static_cast<int>(s.frames.size());
      if (t == v1::EVENT_TYPE_FINISHED || t == v1::EVENT_TYPE_FALL || t == v1::EVENT_TYPE_STOPPED) s.ended = true;
    }
  }
}

// The trajectory CSV's rows by tick (the header dropped).
std::vector<std::string> csv_rows(std::uint16_t port, const std::string& run) {
  const HttpResult r = http_get(port, "/runs/" + run + "/trajectory.csv");
  EXPECT_EQ(r.status, 200) << r.body.substr(0, 200);
  std::vector<std::string> rows;
  std::istringstream in(r.body);
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) rows.push_back(line);
  return rows;
}

// The first five CSV columns of a frame, as the CSV prints them.
std::string csv_prefix(const v1::Frame& f) {
  char buf[200];
  std::snprintf(buf, sizeof buf, "%.6f,%.9g,%.9g,%.9g,%.9g,", f.sim_time(), f.cm().x(), f.cm().z(),
                f.cm_velocity().x(), f.cm_velocity().z());
  return buf;
}

// Every frame is the trajectory's row at its tick.
void expect_frames_are_rows(const std::vector<v1::Frame>& frames, const std::vector<std::string>& rows) {
  for (const v1::Frame& f : frames) {
    const std::size_t tick = static_cast<std::size_t>(std::lround(f.sim_time() * 1000.0));
    ASSERT_LT(tick, rows.size());
    ASSERT_EQ(rows[tick].rfind(csv_prefix(f), 0), 0u) << "at t = " << f.sim_time() << ": " << rows[tick];
  }
}

// Frames numbered 0, 1, 2, ... with their time on the grid; none missed.
void expect_whole_grid(const std::vector<v1::Frame>& frames, std::uint32_t first, double interval) {
  ASSERT_FALSE(frames.empty());
  for (std::size_t i = 0; i < frames.size(); ++i) {
    ASSERT_EQ(frames[i].seq(), first + i) << "frame " << i << ": a gap or a duplicate";
    ASSERT_NEAR(frames[i].sim_time(), static_cast<double>(frames[i].seq()) * interval, 1e-9) << "frame " << i;
    ASSERT_EQ(frames[i].missed(), 0u) << "frame " << i;
  }
}

TEST(History, ThePastThenTheLiveStreamWithNoGapNoDuplicateAndAsDownloaded) {
  RunningServer server;
  WsClient owner(server.port());
  const std::string run =
      owner.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson).run_created().run().run_id();
  std::this_thread::sleep_for(1500ms);
  // a steer in the past, and one while the past is being replayed
  ASSERT_TRUE(owner.request(set_param("p", run, "stance_force", 1450.0), Encoding::kJson).has_params_set());
  std::this_thread::sleep_for(300ms);
  WsClient late(server.port());
  const v1::ServerMessage sub = late.request(subscribe_past("s", run, 100.0, 0.0), Encoding::kBinary);
  ASSERT_TRUE(sub.has_subscribed()) << sub.DebugString();
  const double joined_at = sub.subscribed().run().sim_time();
  EXPECT_GT(joined_at, 1.7);
  ASSERT_TRUE(owner.request(set_param("q", run, "stance_force", 1420.0), Encoding::kJson).has_params_set());
  Stream s;
  read_into(late, s, 60s, [&](const Stream& x) {
    return x.history_end_at >= 0 && !x.frames.empty() && x.frames.back().sim_time() > joined_at + 1.0;
  });
  ASSERT_GE(s.history_end_at, 0) << "no HISTORY_END";
  // the past from t = 0 and the live stream after it: one unbroken grid
  expect_whole_grid(s.frames, 0, 0.01);
  EXPECT_GE(s.frames[static_cast<std::size_t>(s.history_end_at) - 1].sim_time(), joined_at - 0.01 - 1e-9);
  int ends = 0, changes = 0, touchdowns = 0;
  for (const v1::Event& e : s.events) {
    ends += e.type() == v1::EVENT_TYPE_HISTORY_END;
    changes += e.type() == v1::EVENT_TYPE_PARAM_CHANGE;
    touchdowns += e.type() == v1::EVENT_TYPE_TOUCHDOWN && e.sim_time() < joined_at;
  }
  EXPECT_EQ(ends, 1);
  std::string seen;
  for (const v1::Event& e : s.events) seen += v1::EventType_Name(e.type()) + "@" + std::to_string(e.sim_time()) + " ";
  EXPECT_EQ(changes, 2) << "the change in the past (replayed) and the one made during the replay: " << seen;
  EXPECT_GE(touchdowns, 4) << "the past's steps come with it";
  // every frame, past and live, is the trajectory's row at its tick
  owner.request(control("x", run, v1::CONTROL_ACTION_PAUSE), Encoding::kJson);
  const std::vector<std::string> rows = csv_rows(server.port(), run);
  expect_frames_are_rows(s.frames, rows);
}

// A model with knees: the past replayed to a late subscriber has, frame for frame, the knees the
// live frames had, and the trajectory download ends each row with the same knees.
TEST(History, AnArticulatedRunsPastHasTheKneesOfItsLiveFrames) {
  RunningServer server;
  WsClient owner(server.port());
  v1::ClientMessage create = create_run("c", 0.0, v1::PACING_REALTIME);
  const std::vector<std::pair<const char*, double>> numbers = {
      {"length_kp", 20000.0}, {"length_kd", 600.0}, {"touchdown_length", 0.78}};
  auto* model = create.mutable_create_run()->add_params();
  model->set_key("model");
  model->set_text("articulated");
  for (const auto& [key, value] : numbers) {
    auto* p = create.mutable_create_run()->add_params();
    p->set_key(key);
    p->set_number(value);
  }
  const v1::ServerMessage created = owner.request(create, Encoding::kJson);
  ASSERT_TRUE(created.has_run_created()) << created.DebugString();
  const std::string run = created.run_created().run().run_id();
  WsClient live(server.port());
  ASSERT_TRUE(live.request(subscribe("l", run, 100.0), Encoding::kBinary).has_subscribed());
  Stream now;
  read_into(live, now, 30s, [](const Stream& x) { return !x.frames.empty() && x.frames.back().sim_time() > 1.2; });
  WsClient late(server.port());
  ASSERT_TRUE(late.request(subscribe_past("s", run, 100.0, 0.0), Encoding::kBinary).has_subscribed());
  Stream past;
  read_into(late, past, 60s, [](const Stream& x) { return x.history_end_at >= 0; });
  ASSERT_GE(past.history_end_at, 0) << "no HISTORY_END";
  owner.request(control("x", run, v1::CONTROL_ACTION_PAUSE), Encoding::kJson);
  // the live frames by tick: a subscriber's first frame is the run's state when it subscribed,
  // whatever tick that was, so a sequence number alone does not name a tick
  auto tick_of = [](const v1::Frame& f) { return std::lround(f.sim_time() * 1000.0); };
  std::map<long, const v1::Frame*> by_tick;
  for (const v1::Frame& f : now.frames) by_tick[tick_of(f)] = &f;
  const std::vector<std::string> rows = csv_rows(server.port(), run);
  int compared = 0;
  for (int i = 0; i < past.history_end_at; ++i) {
    const v1::Frame& f = past.frames[static_cast<std::size_t>(i)];
    ASSERT_EQ(f.knee_size(), 2) << "a past frame at t = " << f.sim_time() << " without its knees";
    // the download's row at this tick ends with these knees
    const std::size_t tick = static_cast<std::size_t>(std::lround(f.sim_time() * 1000.0));
    ASSERT_LT(tick, rows.size());
    char knees[200];
    std::snprintf(knees, sizeof knees, ",%.9g,%.9g,%.9g,%.9g", f.knee(0).x(), f.knee(0).z(), f.knee(1).x(), f.knee(1).z());
    const std::string& row = rows[tick];
    ASSERT_GE(row.size(), std::strlen(knees));
    ASSERT_EQ(row.substr(row.size() - std::strlen(knees)), knees) << "at t = " << f.sim_time();
    const auto at = by_tick.find(tick_of(f));
    if (at == by_tick.end()) continue;
    const v1::Frame& l = *at->second;
    ASSERT_EQ(l.knee_size(), 2);
    for (int leg = 0; leg < 2; ++leg) {
      ASSERT_EQ(f.knee(leg).x(), l.knee(leg).x()) << "knee " << leg << " at t = " << f.sim_time();
      ASSERT_EQ(f.knee(leg).z(), l.knee(leg).z()) << "knee " << leg << " at t = " << f.sim_time();
    }
    ++compared;
  }
  EXPECT_GT(compared, 100) << "past frames that the live subscriber also had";
}

TEST(History, AFinishedRunIsReviewedWholeFromAnyTime) {
  RunningServer server;
  WsClient c(server.port());
  const std::string run = c.request(create_run("c", 3.0, v1::PACING_AS_FAST_AS_POSSIBLE), Encoding::kJson)
                              .run_created().run().run_id();
  for (int i = 0; i < 100 && c.request(get_run("g", run), Encoding::kJson).run().run().status() ==
                                  v1::RUN_STATUS_RUNNING; ++i) {
    std::this_thread::sleep_for(20ms);
  }
  WsClient reviewer(server.port());
  const v1::ServerMessage sub = reviewer.request(subscribe_past("s", run, 50.0, 1.0), Encoding::kJson);
  ASSERT_TRUE(sub.has_subscribed()) << sub.DebugString();
  EXPECT_EQ(sub.subscribed().run().status(), v1::RUN_STATUS_FINISHED);
  Stream s;
  read_into(reviewer, s, 60s, [](const Stream& x) { return x.history_end_at >= 0; });
  ASSERT_GE(s.history_end_at, 0);
  // 1.00 s to 3.00 s on the 50 Hz grid (an as-fast-as-possible run's rate is per simulated second)
  expect_whole_grid(s.frames, 50, 0.02);
  EXPECT_EQ(s.frames.back().seq(), 150u);
  EXPECT_NEAR(s.frames.back().sim_time(), 3.0, 1e-9);
  int touchdowns = 0;
  for (const v1::Event& e : s.events) {
    if (e.type() == v1::EVENT_TYPE_TOUCHDOWN) {
      ++touchdowns;
      EXPECT_GE(e.sim_time(), 1.0);
    }
  }
  EXPECT_GE(touchdowns, 5);
  // and nothing after it: the run has ended
  EXPECT_FALSE(reviewer.next_stream(300ms).has_value());
}

// A recent past starts from the run's latest copy at or before it (every 10 s), not from t = 0:
// with a change between that copy and the asked-for time, the frames still equal the download.
TEST(History, ARecentPastReplayedFromTheRunsCopyIsTheRunsPast) {
  RunningServer server;
  WsClient c(server.port());
  const std::string run =
      c.request(create_run("c", 0.0, v1::PACING_REALTIME, 0.0, true), Encoding::kJson).run_created().run().run_id();
  auto step = [&](std::uint32_t ticks) {
    const v1::ServerMessage r = c.request(control("st", run, v1::CONTROL_ACTION_STEP, ticks), Encoding::kJson, 60s);
    ASSERT_TRUE(r.has_controlled()) << r.DebugString();
  };
  step(32000);
  ASSERT_TRUE(c.request(set_param("p", run, "stance_force", 1450.0), Encoding::kJson).has_params_set());
  step(13000);
  WsClient reviewer(server.port());
  const v1::ServerMessage sub = reviewer.request(subscribe_past("s", run, 50.0, 35.0), Encoding::kJson);
  ASSERT_TRUE(sub.has_subscribed()) << sub.DebugString();
  Stream s;
  read_into(reviewer, s, 60s, [](const Stream& x) { return x.history_end_at >= 0; });
  ASSERT_GE(s.history_end_at, 0);
  expect_whole_grid(s.frames, 35 * 50, 0.02);
  EXPECT_NEAR(s.frames.back().sim_time(), 45.0, 1e-9);
  const std::vector<std::string> rows = csv_rows(server.port(), run);
  ASSERT_EQ(rows.size(), 45001u);
  expect_frames_are_rows(s.frames, rows);
}

TEST(History, AFromTimeThatIsNoTimeIsRefusedNamingTheField) {
  RunningServer server;
  WsClient c(server.port());
  const std::string run =
      c.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson).run_created().run().run_id();
  const v1::ServerMessage r = c.request(subscribe_past("s", run, 30.0, -1.0), Encoding::kJson);
  ASSERT_TRUE(r.has_error()) << r.DebugString();
  EXPECT_EQ(r.error().code(), "invalid_value");
  EXPECT_EQ(r.error().field(), "subscribe.fromSimTime");
  EXPECT_TRUE(c.request(subscribe("s2", run, 30.0), Encoding::kJson).has_subscribed()) << "the connection goes on";
}

TEST(Lossless, AnAsFastAsPossibleRunWaitsForItsLosslessReaderWhoGetsEveryFrame) {
  RunningServer server;
  // a reader with a small receive buffer: what the kernel holds on its way is small too
  WsClient c(server.port(), 16 * 1024);
  constexpr double kDuration = 20.0;
  const std::string run = c.request(create_run("c", kDuration, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true),
                                    Encoding::kJson).run_created().run().run_id();
  v1::ClientMessage sub = subscribe("s", run, 100.0);
  sub.mutable_subscribe()->set_lossless(true);
  const v1::ServerMessage subscribed = c.request(sub, Encoding::kBinary);
  ASSERT_TRUE(subscribed.has_subscribed()) << subscribed.DebugString();
  EXPECT_TRUE(subscribed.subscribed().lossless());
  ASSERT_TRUE(c.request(control("r", run, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
  // a reader at about 500 frames a second: the run (thousands of times real time alone) waits
  WsClient watcher(server.port());
  Stream s;
  std::vector<double> run_ahead_s;
  const auto began = Clock::now();
  read_into(c, s, 60s, [&](const Stream& x) {
    if (x.frames.size() % 400 == 0 && x.frames.size() <= 1600 && run_ahead_s.size() < x.frames.size() / 400) {
      const v1::RunInfo now = watcher.request(get_run("g", run), Encoding::kJson).run().run();
      run_ahead_s.push_back(now.sim_time() - x.frames.back().sim_time());
    }
    return x.ended;
  }, 2ms);
  const double took = std::chrono::duration<double>(Clock::now() - began).count();
  ASSERT_TRUE(s.ended);
  // the run kept within the credit's window (64 messages) and what the two kernels hold on the
  // way (16 KiB unsent on the server's side, the reader's receive buffer): a few seconds of
  // frames, however far along, where alone it would have finished at once
  ASSERT_EQ(run_ahead_s.size(), 4u);
  for (const double ahead : run_ahead_s) {
    EXPECT_GE(ahead, 0.0);
    EXPECT_LT(ahead, 5.0) << "the run did not wait for its lossless reader";
  }
  EXPECT_GT(took, 3.0) << "2001 frames at a 2 ms read each";
  expect_whole_grid(s.frames, 0, 0.01);
  EXPECT_EQ(s.frames.size(), 2001u);
  const std::vector<std::string> rows = csv_rows(server.port(), run);
  ASSERT_EQ(rows.size(), 20001u);
  expect_frames_are_rows(s.frames, rows);
}

TEST(Lossless, AMultipleSpeedRunSlowsDownForItsLosslessReader) {
  RunningServer server;
  WsClient c(server.port(), 16 * 1024);
  // 40 s at 20 times real time is 2 s alone; at 10 frames per simulated second (200 a wall
  // second at that pace) and a reader taking 10 ms a frame, about 4 s
  const std::string run = c.request(create_run("c", 40.0, v1::PACING_MULTIPLE, 20.0, true), Encoding::kJson)
                              .run_created().run().run_id();
  v1::ClientMessage sub = subscribe("s", run, 200.0);
  sub.mutable_subscribe()->set_lossless(true);
  const v1::ServerMessage subscribed = c.request(sub, Encoding::kJson);
  ASSERT_TRUE(subscribed.has_subscribed()) << subscribed.DebugString();
  ASSERT_NEAR(subscribed.subscribed().frame_interval_s(), 0.1, 1e-12);
  ASSERT_TRUE(c.request(control("r", run, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
  WsClient watcher(server.port());
  Stream s;
  double ahead_s = -1.0;
  const auto began = Clock::now();
  read_into(c, s, 60s, [&](const Stream& x) {
    if (x.frames.size() == 150 && ahead_s < 0.0) {
      ahead_s = watcher.request(get_run("g", run), Encoding::kJson).run().run().sim_time() - x.frames.back().sim_time();
    }
    return x.ended;
  }, 10ms);
  const double took = std::chrono::duration<double>(Clock::now() - began).count();
  ASSERT_TRUE(s.ended);
  expect_whole_grid(s.frames, 0, 0.1);
  EXPECT_EQ(s.frames.size(), 401u);
  EXPECT_GT(took, 3.0);
  EXPECT_GE(ahead_s, 0.0);
  EXPECT_LT(ahead_s, 15.0) << "the run did not slow down for its lossless reader";
}

TEST(Lossless, AReaderFallingBehindARealTimeRunIsToldSoAndGetsTheNewest) {
  RunningServer server;
  WsClient c(server.port(), 4096);
  const std::string run =
      c.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson).run_created().run().run_id();
  v1::ClientMessage sub = subscribe("s", run, 100.0);
  sub.mutable_subscribe()->set_lossless(true);
  ASSERT_TRUE(c.request(sub, Encoding::kBinary).has_subscribed());
  std::this_thread::sleep_for(3s);  // not reading: the run cannot wait
  Stream s;
  read_into(c, s, 30s, [](const Stream& x) {
    for (const v1::Event& e : x.events) {
      if (e.type() == v1::EVENT_TYPE_LOSSLESS_ENDED) return x.frames.size() > 0 && x.frames.back().missed() > 0;
    }
    return false;
  });
  const v1::Event* ended = nullptr;
  for (const v1::Event& e : s.events) {
    if (e.type() == v1::EVENT_TYPE_LOSSLESS_ENDED) ended = &e;
  }
  ASSERT_NE(ended, nullptr) << "no LOSSLESS_ENDED";
  EXPECT_NE(ended->reason().find("real-time"), std::string::npos) << ended->reason();
  EXPECT_GT(ended->sim_time(), 0.9);
  EXPECT_LT(ended->sim_time(), 2.5) << "about a second of frames behind";
  // newest-wins from there: frames are dropped and counted
  ASSERT_FALSE(s.frames.empty());
  EXPECT_GT(s.frames.back().missed(), 0u);
}

}  // namespace
}  // namespace biped::test
