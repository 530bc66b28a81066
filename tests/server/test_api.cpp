// The WebSocket API over real loopback sockets against a real in-process server.

#include <gtest/gtest.h>
#include <google/protobuf/util/message_differencer.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <optional>

#include "biped/io/run_record.hpp"
#include "biped/orbit.hpp"
#include "biped/scenario.hpp"
#include "biped/terrain.hpp"
#include "server_fixture.hpp"
#include "stream_helpers.hpp"

namespace biped::test {
namespace {

namespace pb = google::protobuf;

std::string error_code(const v1::ServerMessage& m) { return m.has_error() ? m.error().code() : "(no error)"; }

double param_number(const v1::RunInfo& info, const std::string& key) {
  for (const auto& p : info.params()) {
    if (p.key() == key) return p.number();
  }
  return std::nan("");
}


TEST(Api, HelloDescribesTheServerInBothEncodings) {
  RunningServer server;
  WsClient c(server.port());
  const v1::ServerMessage json = c.request(hello("h1"), Encoding::kJson);
  const v1::ServerMessage binary = c.request(hello("h2"), Encoding::kBinary);
  ASSERT_TRUE(json.has_hello()) << json.DebugString();
  EXPECT_EQ(json.request_id(), "h1");
  EXPECT_EQ(binary.request_id(), "h2");
  EXPECT_TRUE(pb::util::MessageDifferencer::Equals(json.hello(), binary.hello()));
  const v1::HelloReply& h = json.hello();
  EXPECT_EQ(h.schema_version(), "biped.v1");
  EXPECT_EQ(h.limits().max_message_bytes(), test_config().limits.max_message_bytes);
  EXPECT_FALSE(h.demo_run_id().empty());
  bool steady = false, stance_force = false;
  for (const auto& s : h.scenarios()) steady |= s.name() == "steady";
  for (const auto& p : h.params()) {
    if (p.key() == "stance_force") {
      stance_force = true;
      EXPECT_EQ(p.unit(), "N");
      EXPECT_EQ(p.default_value(), "1400");
      EXPECT_TRUE(p.live());
    }
  }
  EXPECT_TRUE(steady);
  EXPECT_TRUE(stance_force);
  // the facts a client would otherwise bake in
  EXPECT_EQ(h.limits().max_step_ticks(), 60000u);
  EXPECT_EQ(h.limits().max_csv_rows(), test_config().limits.max_csv_rows);
  EXPECT_EQ(h.limits().max_param_changes_per_run(), test_config().limits.max_param_changes_per_run);
  EXPECT_EQ(h.limits().tick_s(), 1e-3);
  const Model table_one;
  EXPECT_EQ(h.model().weight_n(), table_one.weight());
  EXPECT_NEAR(h.model().total_mass_kg(), 73.3, 1e-9);
  EXPECT_EQ(h.model().torso_cm_distance_m(), 0.34);
  EXPECT_EQ(h.model().nominal_leg_length_m(), 0.8);
  for (const auto& s : h.scenarios()) {
    if (s.name() != "robustness") continue;
    EXPECT_EQ(s.study_key(), "stance_force");
    ASSERT_EQ(s.study_values_size(), 5);
    EXPECT_EQ(s.study_values(0), 1050.0);
    EXPECT_EQ(s.study_values(4), 1750.0);
  }
  // the demo run streams to a late joiner, which first gets the current state
  v1::ServerMessage sub = c.request(subscribe("s", h.demo_run_id(), 30), Encoding::kJson);
  ASSERT_TRUE(sub.has_subscribed()) << sub.DebugString();
  EXPECT_EQ(sub.subscribed().run().status(), v1::RUN_STATUS_RUNNING);
  auto first = c.next_stream(5s);
  ASSERT_TRUE(first && first->has_frame());
  EXPECT_EQ(first->frame().subscription_id(), sub.subscribed().subscription_id());
}

TEST(Api, AnOrbitAnalysisCarriesItsWarmUpsApexSpeeds) {
  RunningServer server;
  WsClient c(server.port());
  v1::ClientMessage m;
  m.set_request_id("a");
  auto* a = m.mutable_analyze();
  a->mutable_run()->set_scenario("steady");
  auto* p = a->mutable_run()->add_params();
  p->set_key("controller");
  p->set_text("regulated");
  a->set_kind(v1::ANALYSIS_KIND_ORBIT);
  a->set_warmup_steps(8);
  const v1::ServerMessage started = c.request(m, Encoding::kJson);
  ASSERT_TRUE(started.has_analysis_started()) << started.DebugString();
  std::optional<v1::AnalysisResult> result;
  const auto deadline = std::chrono::steady_clock::now() + 60s;
  while (!result && std::chrono::steady_clock::now() < deadline) {
    auto s = c.next_stream(100ms);
    if (s && s->has_analysis_result()) result = s->analysis_result();
  }
  ASSERT_TRUE(result) << "no analysisResult";
  ASSERT_EQ(result->orbits_size(), 1);
  const v1::OrbitInfo& o = result->orbits(0);
  ASSERT_TRUE(o.converged()) << o.why();
  // the core's orbit of the same configuration, warm-up included
  const auto model = std::make_shared<const Model>();
  RunConfig config = find_scenario("steady").config;
  set_param(config, *model, "controller", std::string_view("regulated"));
  OrbitOptions options;
  options.warmup_steps = 8;
  const Orbit core = find_orbit(model, config, options);
  ASSERT_EQ(o.warmup_apex_speeds_size(), 8);
  ASSERT_EQ(core.warmup_apex_speeds.size(), 8u);
  for (int k = 0; k < 8; ++k) {
    EXPECT_DOUBLE_EQ(o.warmup_apex_speeds(k), core.warmup_apex_speeds[static_cast<std::size_t>(k)]) << k;
  }
}

// One encoding's view of a run: created paused, subscribed, resumed, read to the end.
StreamLog drive(std::uint16_t port, Encoding enc) {
  WsClient c(port);
  const auto created = c.request(create_run("c", 3.0, v1::PACING_MULTIPLE, 2.0, true), enc);
  EXPECT_TRUE(created.has_run_created()) << created.DebugString();
  const std::string run = created.run_created().run().run_id();
  const auto sub = c.request(subscribe("s", run, 40), enc);
  EXPECT_TRUE(sub.has_subscribed()) << sub.DebugString();
  EXPECT_DOUBLE_EQ(sub.subscribed().frame_interval_s(), 0.05);
  EXPECT_TRUE(c.request(control("r", run, v1::CONTROL_ACTION_RESUME), enc).has_controlled());
  StreamLog log;
  read_stream(c, log, 60s);
  EXPECT_TRUE(log.ended);
  return log;
}

TEST(Api, BothEncodingsGiveTheSameFramesAsTheCore) {
  RunningServer server;
  const StreamLog json = drive(server.port(), Encoding::kJson);
  const StreamLog binary = drive(server.port(), Encoding::kBinary);
  const CoreRun core = run_core("steady", {}, 3.0, 50);
  ASSERT_EQ(core.frames.size(), 61u);
  int common = 0;
  for (const auto& [seq, frame] : json.frames) {
    ASSERT_TRUE(core.frames.count(seq)) << seq;
    EXPECT_TRUE(pb::util::MessageDifferencer::Equals(content(frame), core.frames.at(seq))) << "json seq " << seq;
    auto other = binary.frames.find(seq);
    if (other == binary.frames.end()) continue;
    ++common;
    EXPECT_TRUE(pb::util::MessageDifferencer::Equals(content(frame), content(other->second))) << "seq " << seq;
  }
  for (const auto& [seq, frame] : binary.frames) {
    ASSERT_TRUE(core.frames.count(seq)) << seq;
    EXPECT_TRUE(pb::util::MessageDifferencer::Equals(content(frame), core.frames.at(seq))) << "binary seq " << seq;
  }
  // frames may be dropped when the machine stalls (newest wins), but a reading client on
  // loopback sees most of them
  EXPECT_GE(common, 10);
  // the last frame is never dropped: both have it
  ASSERT_FALSE(json.frames.empty());
  ASSERT_FALSE(binary.frames.empty());
  EXPECT_EQ(json.frames.rbegin()->first, 60u);
  EXPECT_EQ(binary.frames.rbegin()->first, 60u);
  // the same touchdown events in both
  auto touchdowns = [](const StreamLog& log) {
    std::vector<double> t;
    for (const auto& e : log.events) {
      if (e.type() == v1::EVENT_TYPE_TOUCHDOWN) t.push_back(e.step().eri());
    }
    return t;
  };
  EXPECT_EQ(touchdowns(json), touchdowns(binary));
  EXPECT_FALSE(touchdowns(json).empty());
}

TEST(Api, LiveStanceForceChangeTakesEffectAtTheReportedTime) {
  RunningServer server;
  WsClient c(server.port());
  const auto created = c.request(create_run("c", 8.0, v1::PACING_REALTIME), Encoding::kJson);
  const std::string run = created.run_created().run().run_id();
  ASSERT_TRUE(c.request(subscribe("s", run, 30), Encoding::kJson).has_subscribed());
  auto count_touchdowns = [](const StreamLog& log) {
    int n = 0;
    for (const auto& e : log.events) n += e.type() == v1::EVENT_TYPE_TOUCHDOWN;
    return n;
  };
  StreamLog log;
  read_stream(c, log, 20s, [&](const StreamLog& l) { return count_touchdowns(l) >= 2; });
  ASSERT_GE(count_touchdowns(log), 2);
  const auto reply = c.request(set_param("p", run, "stance_force", 1550.0), Encoding::kJson);
  ASSERT_TRUE(reply.has_params_set()) << reply.DebugString();
  const double t_change = reply.params_set().effective_sim_time();
  EXPECT_GT(t_change, 0.0);
  read_stream(c, log, 20s, [&](const StreamLog& l) { return count_touchdowns(l) >= 5 || l.ended; });
  // the change is an event at the reported time, and every touchdown after it uses the new R
  bool saw_change = false;
  std::vector<v1::StepMetrics> after;
  for (const auto& e : log.events) {
    if (e.type() == v1::EVENT_TYPE_PARAM_CHANGE && e.key() == "stance_force") {
      saw_change = true;
      EXPECT_EQ(e.sim_time(), t_change);
      EXPECT_EQ(e.value(), 1550.0);
    }
    if (e.type() != v1::EVENT_TYPE_TOUCHDOWN) continue;
    if (e.sim_time() < t_change) {
      EXPECT_EQ(e.step().stance_force(), 1400.0);
    } else {
      EXPECT_EQ(e.step().stance_force(), 1550.0);
      after.push_back(e.step());
    }
  }
  EXPECT_TRUE(saw_change);
  ASSERT_GE(after.size(), 2u);
  // the same change at the same tick in the core gives the same steps, ERI included
  const long tick = std::lround(t_change * 1000.0);
  const CoreRun core = run_core("steady", {}, 8.0, 1000, tick, {"stance_force", 1550.0});
  size_t matched = 0;
  for (const auto& s : after) {
    for (const auto& k : core.touchdowns) {
      if (k.index != s.index()) continue;
      EXPECT_EQ(k.t_touchdown, s.t_touchdown());
      EXPECT_EQ(k.eri, s.eri());
      EXPECT_EQ(k.R, 1550.0);
      ++matched;
    }
  }
  EXPECT_EQ(matched, after.size());
  // the downloaded trajectory is that run: stop it and compare with the core's rows
  ASSERT_TRUE(c.request(control("x", run, v1::CONTROL_ACTION_STOP), Encoding::kJson).has_controlled());
  const auto info = c.request(get_run("g", run), Encoding::kJson);
  const long end_tick = std::lround(info.run().run().sim_time() * 1000.0);
  const HttpResult csv = http_get(server.port(), "/runs/" + run + "/trajectory.csv");
  ASSERT_EQ(csv.status, 200);
  auto model = std::make_shared<const Model>();
  RunConfig config = find_scenario("steady").config;
  config.duration = 8.0;
  Simulation sim(model, config);
  std::string want = io::csv_header() + "\n";
  for (long k = 0;; ++k) {
    want += io::csv_row(sim.frame(), sim.state().memory.lead_leg) + "\n";
    if (k == end_tick) break;
    if (k == tick) sim.set_param("stance_force", 1550.0);
    sim.advance_to(static_cast<double>(k + 1) * 1e-3);
  }
  EXPECT_EQ(csv.body.size(), want.size());
  EXPECT_TRUE(csv.body == want);
}

v1::ClientMessage push_message(const std::string& id, const std::string& run, double fx, double fz, double duration) {
  v1::ClientMessage m;
  m.set_request_id(id);
  auto* p = m.mutable_push();
  p->set_run_id(run);
  p->set_force_x(fx);
  p->set_force_z(fz);
  p->set_duration_s(duration);
  return m;
}

TEST(Api, APushIsAcknowledgedWithItsTimesAndTheDownloadIsTheCoresPushedRun) {
  RunningServer server;
  WsClient c(server.port());
  const auto created = c.request(create_run("c", 6.0, v1::PACING_REALTIME), Encoding::kJson);
  const std::string run = created.run_created().run().run_id();
  ASSERT_TRUE(c.request(subscribe("s", run, 30), Encoding::kJson).has_subscribed());
  StreamLog log;
  read_stream(c, log, 20s, [&](const StreamLog& l) { return !l.frames.empty() && l.frames.rbegin()->second.sim_time() > 0.5; });
  const auto reply = c.request(push_message("p", run, 300.0, -40.0, 0.1), Encoding::kJson);
  ASSERT_TRUE(reply.has_pushed()) << reply.DebugString();
  const double t0 = reply.pushed().start_sim_time(), t1 = reply.pushed().end_sim_time();
  EXPECT_NEAR(t1 - t0, 0.1, 1e-12);
  EXPECT_EQ(reply.pushed().force_x(), 300.0);
  EXPECT_EQ(reply.pushed().force_z(), -40.0);
  // the push is four parameter-change events: on at its start, off at its end
  read_stream(c, log, 20s, [&](const StreamLog& l) {
    return !l.frames.empty() && l.frames.rbegin()->second.sim_time() > t1 + 0.1;
  });
  std::vector<std::pair<double, double>> push_x;  // (time, value)
  for (const auto& e : log.events) {
    if (e.type() == v1::EVENT_TYPE_PARAM_CHANGE && e.key() == "push_force_x") push_x.emplace_back(e.sim_time(), e.value());
  }
  ASSERT_EQ(push_x.size(), 2u);
  EXPECT_EQ(push_x[0], std::make_pair(t0, 300.0));
  EXPECT_NEAR(push_x[1].first, t1, 1e-12);
  EXPECT_EQ(push_x[1].second, 0.0);
  // bad pushes: refused, naming the field, changing nothing
  const auto refused = [&](const v1::ClientMessage& m, const std::string& code, const std::string& field) {
    const auto r = c.request(m, Encoding::kJson);
    ASSERT_TRUE(r.has_error()) << r.DebugString();
    EXPECT_EQ(r.error().code(), code) << r.DebugString();
    EXPECT_EQ(r.error().field(), field) << r.DebugString();
  };
  refused(push_message("b1", run, 300.0, 0.0, 0.0), "invalid_parameter", "push.durationS");
  refused(push_message("b2", run, 300.0, 0.0, 11.0), "invalid_parameter", "push.durationS");
  refused(push_message("b3", run, 6000.0, 0.0, 0.1), "invalid_parameter", "push.forceX");
  refused(push_message("b4", run, 0.0, -1e9, 0.1), "invalid_parameter", "push.forceZ");
  refused(push_message("b5", "nope", 10.0, 0.0, 0.1), "unknown_run", "runId");
  // the downloaded trajectory is the core's run with the same push at the same tick
  ASSERT_TRUE(c.request(control("x", run, v1::CONTROL_ACTION_STOP), Encoding::kJson).has_controlled());
  const auto info = c.request(get_run("g", run), Encoding::kJson);
  const long end_tick = std::lround(info.run().run().sim_time() * 1000.0);
  const HttpResult csv = http_get(server.port(), "/runs/" + run + "/trajectory.csv");
  ASSERT_EQ(csv.status, 200);
  const long tick0 = std::lround(t0 * 1000.0), tick1 = std::lround(t1 * 1000.0);
  const std::vector<LiveChange> log_of_push = {{tick0, t0, "push_force_x", false, "", 300.0},
                                               {tick0, t0, "push_force_z", false, "", -40.0},
                                               {tick1, t1, "push_force_x", false, "", 0.0},
                                               {tick1, t1, "push_force_z", false, "", 0.0}};
  RunConfig config = find_scenario("steady").config;
  config.duration = 6.0;
  biped::Run core(std::make_shared<const Model>(), make_run_spec(find_scenario("steady"), config), log_of_push);
  std::string want = io::csv_header() + "\n";
  for (long k = 0;; ++k) {
    want += io::csv_row(core.frame(), core.landing_leg()) + "\n";
    if (k == end_tick) break;
    core.tick();
  }
  EXPECT_EQ(csv.body.size(), want.size());
  EXPECT_TRUE(csv.body == want);
}

TEST(Api, TheGroundComesOnceWithTheRunAndSlidesStreamAsEventsAndFrames) {
  RunningServer server;
  WsClient c(server.port());
  for (const Encoding enc : {Encoding::kJson, Encoding::kBinary}) {
    v1::ClientMessage create = create_run("c", 4.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true);
    create.mutable_create_run()->set_scenario("rough");
    auto* mu = create.mutable_create_run()->add_params();
    mu->set_key("friction_coefficient");
    mu->set_number(0.35);
    const auto created = c.request(create, enc);
    ASSERT_TRUE(created.has_run_created()) << created.DebugString();
    const v1::RunInfo& info = created.run_created().run();
    // the profile, vertex for vertex, as the core builds it
    const auto terrain = Terrain::from_config(find_scenario("rough").config);
    ASSERT_TRUE(terrain);
    ASSERT_EQ(info.terrain_size(), static_cast<int>(terrain->vertices().size()));
    for (int i = 0; i < info.terrain_size(); ++i) {
      EXPECT_EQ(info.terrain(i).x(), terrain->vertices()[static_cast<size_t>(i)].x());
      EXPECT_EQ(info.terrain(i).z(), terrain->vertices()[static_cast<size_t>(i)].y());
    }
    const std::string run = info.run_id();
    ASSERT_TRUE(c.request(subscribe("s", run, 1000), enc).has_subscribed());
    ASSERT_TRUE(c.request(control("go", run, v1::CONTROL_ACTION_RESUME), enc).has_controlled());
    StreamLog log;
    read_stream(c, log, 30s);
    ASSERT_TRUE(log.ended);
    int starts = 0, ends = 0, sliding_frames = 0;
    for (const auto& e : log.events) {
      if (e.type() == v1::EVENT_TYPE_SLIP_START) {
        ++starts;
        EXPECT_TRUE(e.value() == 1.0 || e.value() == -1.0) << e.DebugString();
      }
      if (e.type() == v1::EVENT_TYPE_SLIP_END) {
        ++ends;
        EXPECT_GE(e.value(), 0.0);
      }
    }
    for (const auto& [seq, f] : log.frames) {
      if (f.slide() != 0) {
        ++sliding_frames;
        EXPECT_EQ(f.phase(), v1::PHASE_STANCE);
      }
    }
    EXPECT_GT(starts, 3);
    EXPECT_GT(ends, 0);
    EXPECT_GT(sliding_frames, 3);
    // a step's slides are in its metrics
    const auto got = c.request(get_run("g", run), enc);
    EXPECT_EQ(got.run().run().terrain_size(), info.terrain_size());
    // flat ground sends no profile; friction given as the text "inf" is the paper's no slip
    v1::ClientMessage flat = create_run("f", 1.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true);
    auto* inf = flat.mutable_create_run()->add_params();
    inf->set_key("friction_coefficient");
    inf->set_text("inf");
    const auto flat_created = c.request(flat, enc);
    ASSERT_TRUE(flat_created.has_run_created()) << flat_created.DebugString();
    EXPECT_EQ(flat_created.run_created().run().terrain_size(), 0);
    EXPECT_TRUE(std::isinf(param_number(flat_created.run_created().run(), "friction_coefficient")));
    // bad ground values are refused naming the key
    v1::ClientMessage bad = create_run("b", 1.0, v1::PACING_AS_FAST_AS_POSSIBLE);
    auto* grade = bad.mutable_create_run()->add_params();
    grade->set_key("terrain_grade");
    grade->set_number(0.9);
    const auto refused = c.request(bad, enc);
    ASSERT_TRUE(refused.has_error()) << refused.DebugString();
    EXPECT_EQ(refused.error().code(), "invalid_parameter");
    EXPECT_NE(refused.error().message().find("terrain_grade"), std::string::npos) << refused.DebugString();
    v1::ClientMessage low = create_run("l", 1.0, v1::PACING_AS_FAST_AS_POSSIBLE);
    auto* tiny = low.mutable_create_run()->add_params();
    tiny->set_key("friction_coefficient");
    tiny->set_number(0.01);
    const auto low_refused = c.request(low, enc);
    ASSERT_TRUE(low_refused.has_error());
    EXPECT_NE(low_refused.error().message().find("[0.05, inf]"), std::string::npos) << low_refused.DebugString();
    // a profile given with the run: it comes back as the run's ground, and bad vertices are
    // refused naming the field and the vertex
    v1::ClientMessage profile = create_run("pr", 2.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true);
    for (auto [x, z] : {std::pair{-1.0, 0.0}, {3.0, 0.0}, {6.0, 0.15}, {6.0, 0.1}, {20.0, 0.1}}) {
      auto* v = profile.mutable_create_run()->add_terrain();
      v->set_x(x);
      v->set_z(z);
    }
    const auto with_profile = c.request(profile, enc);
    ASSERT_TRUE(with_profile.has_run_created()) << with_profile.DebugString();
    const v1::RunInfo& pinfo = with_profile.run_created().run();
    EXPECT_EQ(pinfo.terrain_size(), 5);
    EXPECT_EQ(pinfo.terrain(2).z(), 0.15);
    for (const auto& p : pinfo.params()) {
      if (p.key() == "terrain") {
        EXPECT_EQ(p.text(), "profile");
      }
    }
    v1::ClientMessage steep = create_run("st", 2.0, v1::PACING_AS_FAST_AS_POSSIBLE);
    for (auto [x, z] : {std::pair{0.0, 0.0}, {1.0, 3.0}}) {
      auto* v = steep.mutable_create_run()->add_terrain();
      v->set_x(x);
      v->set_z(z);
    }
    const auto steep_refused = c.request(steep, enc);
    ASSERT_TRUE(steep_refused.has_error());
    EXPECT_EQ(steep_refused.error().field(), "createRun.terrain");
    EXPECT_NE(steep_refused.error().message().find("vertex 1"), std::string::npos) << steep_refused.DebugString();
  }
}

TEST(Api, BadInputsGetStructuredErrorsAndDisturbNoOne) {
  RunningServer server;
  WsClient watcher(server.port());
  const std::string demo = watcher.request(hello("h"), Encoding::kJson).hello().demo_run_id();
  ASSERT_TRUE(watcher.request(subscribe("s", demo, 50), Encoding::kBinary).has_subscribed());

  WsClient bad(server.port());
  const std::string run = bad.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson)
                              .run_created().run().run_id();
  struct Case {
    std::string text;
    std::string code;
    std::string field;
  };
  const std::vector<Case> json_cases = {
      {"{\"requestId\":\"b1\",", "malformed_json", ""},
      {"{\"requestId\":\"b2\",\"createRun\":{\"durationS\":\"long\"}}", "wrong_type", "createRun.durationS"},
      {"{\"requestId\":\"b3\",\"createRun\":{\"speeed\":2}}", "unknown_field", "createRun.speeed"},
      {"{\"requestId\":\"b4\",\"fly\":{}}", "unknown_message", "fly"},
      {"{\"requestId\":\"b5\",\"setParams\":{\"runId\":\"" + run + "\",\"params\":[{\"key\":\"stance_force\",\"number\":\"NaN\"}]}}",
       "invalid_value", "setParams.params[0].number"},
      {"{\"requestId\":\"b6\",\"setParams\":{\"runId\":\"" + run + "\",\"params\":[{\"key\":\"stance_force\",\"number\":\"Infinity\"}]}}",
       "invalid_value", "setParams.params[0].number"},
      {"{\"requestId\":\"b7\",\"setParams\":{\"runId\":\"" + run + "\",\"params\":[{\"key\":\"stance_force\",\"number\":50000}]}}",
       "invalid_parameter", "stance_force"},
      {"{\"requestId\":\"b8\",\"setParams\":{\"runId\":\"" + run + "\",\"params\":[{\"key\":\"stance_force\",\"number\":100}]}}",
       "invalid_parameter", "stance_force"},  // below m g
      {"{\"requestId\":\"b9\",\"setParams\":{\"runId\":\"" + run + "\",\"params\":[{\"key\":\"warp\",\"number\":1}]}}",
       "invalid_parameter", "warp"},
      {"{\"requestId\":\"b10\",\"setParams\":{\"runId\":\"" + run + "\",\"params\":[{\"key\":\"dt\",\"number\":0.002}]}}",
       "not_live", "dt"},
      {"{\"requestId\":\"b11\",\"getRun\":{\"runId\":\"r999\"}}", "unknown_run", "runId"},
      {"{\"requestId\":\"b12\",\"subscribe\":{\"runId\":\"" + run + "\",\"maxRateHz\":0}}", "out_of_range", "subscribe.maxRateHz"},
      {"{\"requestId\":\"b13\",\"subscribe\":{\"runId\":\"" + run + "\",\"maxRateHz\":5000}}", "out_of_range", "subscribe.maxRateHz"},
      {"{\"requestId\":\"b14\",\"createRun\":{\"scenario\":\"moonwalk\"}}", "unknown_scenario", "createRun.scenario"},
      {"{\"requestId\":\"b15\",\"createRun\":{\"pacing\":\"PACING_MULTIPLE\"}}", "out_of_range", "createRun.speed"},
      {"{\"requestId\":\"b16\",\"createRun\":{\"durationS\":-1}}", "invalid_parameter", "duration"},
      {"{\"requestId\":\"b17\",\"unsubscribe\":{\"subscriptionId\":\"s77\"}}", "unknown_subscription", "unsubscribe.subscriptionId"},
      {"{\"requestId\":\"b18\",\"controlRun\":{\"runId\":\"" + run + "\",\"action\":\"CONTROL_ACTION_RESUME\"}}", "invalid_state", "controlRun.action"},
      {"{\"requestId\":\"b19\",\"controlRun\":{\"runId\":\"" + run + "\"}}", "invalid_value", "controlRun.action"},
      {"{\"requestId\":\"b20\",\"createRun\":{\"params\":[{\"key\":\"controller\",\"text\":\"magic\"}]}}", "invalid_parameter", "controller"},
      {"{\"requestId\":\"b21\"}", "missing_body", ""},
  };
  const std::uint64_t frames_before = watcher.stream.size();
  for (const Case& k : json_cases) {
    bad.send(k.text, false);
    v1::ServerMessage reply;
    for (;;) {
      auto r = bad.read(10s);
      ASSERT_TRUE(r) << "no reply to " << k.text;
      ASSERT_FALSE(r->binary);
      ASSERT_TRUE(server::decode(r->data, Encoding::kJson, reply));
      if (!reply.has_frame() && !reply.has_event()) break;
    }
    EXPECT_EQ(error_code(reply), k.code) << k.text << " -> " << reply.DebugString();
    EXPECT_EQ(reply.error().field(), k.field) << k.text;
    EXPECT_FALSE(reply.error().message().empty());
    if (k.code != "malformed_json") {
      EXPECT_EQ(reply.request_id(), k.text.substr(14, k.text.find('"', 14) - 14));
    }
  }
  // binary: not protobuf, NaN, unknown field
  {
    bad.send(std::string("\x0a\xff\xff", 3), true);
    auto r = bad.read(10s);
    ASSERT_TRUE(r && r->binary);
    v1::ServerMessage m;
    ASSERT_TRUE(server::decode(r->data, Encoding::kBinary, m));
    EXPECT_EQ(error_code(m), "malformed_protobuf");
    v1::ClientMessage nan_msg = set_param("bn", run, "stance_force", std::nan(""));
    EXPECT_EQ(error_code(bad.request(nan_msg, Encoding::kBinary)), "invalid_value");
  }
  // oversized: refused with an error, the connection carries on
  {
    const std::string big = "{\"requestId\":\"big\",\"hello\":{\"clientName\":\"" + std::string(100000, 'x') + "\"}}";
    bad.send(big, false);
    v1::ServerMessage m;
    for (;;) {
      auto r = bad.read(10s);
      ASSERT_TRUE(r);
      ASSERT_TRUE(server::decode(r->data, Encoding::kJson, m));
      if (!m.has_frame() && !m.has_event()) break;
    }
    EXPECT_EQ(error_code(m), "message_too_large");
  }
  EXPECT_TRUE(bad.request(hello("still-here"), Encoding::kJson).has_hello());
  // far beyond the limit: that one connection is closed with 1009, nobody else notices
  {
    WsClient huge(server.port());
    try {
      huge.send(std::string(2 * 1024 * 1024, 'x'), false);
    } catch (const std::exception& e) {
      ADD_FAILURE() << "the server must drain the message and close cleanly: " << e.what();
    }
    while (huge.read(10s)) {
    }
    EXPECT_TRUE(huge.closed());
    EXPECT_EQ(huge.close_code(), 1009) << huge.read_error();
  }
  // the watcher kept streaming the demo run throughout, and the bad client's run is untouched
  StreamLog seen;
  read_stream(watcher, seen, 10s, [](const StreamLog& l) { return l.frames.size() >= 5; });
  EXPECT_GE(seen.frames.size() + frames_before, 5u);
  const auto info = bad.request(get_run("g", run), Encoding::kJson);
  EXPECT_EQ(info.run().run().status(), v1::RUN_STATUS_RUNNING);
  for (const auto& p : info.run().run().params()) {
    if (p.key() == "stance_force") {
      EXPECT_EQ(p.number(), 1400.0);
    }
  }
}

TEST(Api, HttpServesTheViewerHealthMetricsAndDownloadsAndNothingElse) {
  RunningServer server;
  const HttpResult index = http_get(server.port(), "/");
  EXPECT_EQ(index.status, 200);
  EXPECT_NE(index.content_type.find("text/html"), std::string::npos);
  EXPECT_EQ(http_get(server.port(), "/healthz").status, 200);
  EXPECT_EQ(http_get(server.port(), "/readyz").status, 200);
  const HttpResult metrics = http_get(server.port(), "/metrics");
  EXPECT_EQ(metrics.status, 200);
  for (const char* name : {"biped_runs ", "biped_sessions ", "biped_frames_sent_total ", "biped_frames_dropped_total ",
                           "biped_sim_ticks_total ", "biped_sim_tick_rate ", "biped_queue_bytes ", "process_resident_memory_bytes "}) {
    EXPECT_NE(metrics.body.find(name), std::string::npos) << name;
  }
  for (const char* target : {"/../CMakeLists.txt", "/%2e%2e/CMakeLists.txt", "/%2E%2E%2FCMakeLists.txt",
                             "/..%2fCMakeLists.txt", "/web/../../CMakeLists.txt", "/%252e%252e/CMakeLists.txt",
                             "/index.html%00", "/..\\CMakeLists.txt"}) {
    const HttpResult r = http_get(server.port(), target);
    EXPECT_TRUE(r.status == 400 || r.status == 404) << target << " -> " << r.status;
    EXPECT_EQ(r.body.find("cmake_minimum_required"), std::string::npos) << target;
  }
  EXPECT_EQ(http_get(server.port(), "/runs/r999/summary.json").status, 404);
  EXPECT_EQ(http_get(server.port(), "/runs/r1/other").status, 404);
  // a short run's downloads are biped-sim's formats
  WsClient c(server.port());
  const std::string run = c.request(create_run("c", 1.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true), Encoding::kJson)
                              .run_created().run().run_id();
  ASSERT_TRUE(c.request(subscribe("s", run, 10), Encoding::kJson).has_subscribed());
  ASSERT_TRUE(c.request(control("r", run, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
  StreamLog log;
  read_stream(c, log, 30s);
  ASSERT_TRUE(log.ended);
  const HttpResult summary = http_get(server.port(), "/runs/" + run + "/summary.json");
  ASSERT_EQ(summary.status, 200);
  const auto j = nlohmann::json::parse(summary.body);
  EXPECT_EQ(j.at("config").at("stance_force"), 1400.0);
  const HttpResult csv = http_get(server.port(), "/runs/" + run + "/trajectory.csv");
  ASSERT_EQ(csv.status, 200);
  EXPECT_EQ(csv.body.substr(0, io::csv_header().size()), io::csv_header());
  EXPECT_EQ(std::count(csv.body.begin(), csv.body.end(), '\n'), 1002);  // header + ticks 0..1000
}

TEST(Api, ControlsPauseStepResumeResetStopDelete) {
  RunningServer server;
  WsClient c(server.port());
  const std::string run = c.request(create_run("c", 0.0, v1::PACING_REALTIME, 0.0, true), Encoding::kBinary)
                              .run_created().run().run_id();
  ASSERT_TRUE(c.request(subscribe("s", run, 1000), Encoding::kBinary).has_subscribed());
  auto ctl = [&](v1::ControlAction a, std::uint32_t steps = 0) {
    return c.request(control("k", run, a, steps), Encoding::kBinary);
  };
  auto step = ctl(v1::CONTROL_ACTION_STEP, 25);
  ASSERT_TRUE(step.has_controlled()) << step.DebugString();
  EXPECT_NEAR(step.controlled().run().sim_time(), 0.025, 1e-12);
  EXPECT_EQ(step.controlled().run().status(), v1::RUN_STATUS_PAUSED);
  EXPECT_EQ(ctl(v1::CONTROL_ACTION_RESUME).controlled().run().status(), v1::RUN_STATUS_RUNNING);
  EXPECT_EQ(error_code(ctl(v1::CONTROL_ACTION_STEP)), "invalid_state");
  EXPECT_EQ(ctl(v1::CONTROL_ACTION_PAUSE).controlled().run().status(), v1::RUN_STATUS_PAUSED);
  const auto reset = ctl(v1::CONTROL_ACTION_RESET);
  EXPECT_EQ(reset.controlled().run().sim_time(), 0.0);
  EXPECT_EQ(ctl(v1::CONTROL_ACTION_STOP).controlled().run().status(), v1::RUN_STATUS_STOPPED);
  EXPECT_EQ(error_code(c.request(set_param("p", run, "eta", 0.9), Encoding::kBinary)), "invalid_state");
  EXPECT_TRUE(ctl(v1::CONTROL_ACTION_DELETE).has_controlled());
  StreamLog log;
  read_stream(c, log, 10s, [](const StreamLog& l) {
    return !l.events.empty() && l.events.back().type() == v1::EVENT_TYPE_DELETED;
  });
  std::vector<v1::EventType> types;
  for (const auto& e : log.events) types.push_back(e.type());
  const std::vector<v1::EventType> want = {v1::EVENT_TYPE_RESUMED, v1::EVENT_TYPE_PAUSED, v1::EVENT_TYPE_RESET,
                                           v1::EVENT_TYPE_STOPPED, v1::EVENT_TYPE_DELETED};
  std::vector<v1::EventType> control_types;
  for (auto t : types) {
    if (t >= v1::EVENT_TYPE_PAUSED) control_types.push_back(t);
  }
  EXPECT_EQ(control_types, want);
  EXPECT_EQ(error_code(c.request(get_run("g", run), Encoding::kBinary)), "unknown_run");
}

bool is_step_event(v1::EventType t) {
  return t == v1::EVENT_TYPE_TOUCHDOWN || t == v1::EVENT_TYPE_LIFTOFF || t == v1::EVENT_TYPE_STEP_COMPLETE ||
         t == v1::EVENT_TYPE_APEX || t == v1::EVENT_TYPE_SCUFF;
}

TEST(Api, StepEventsRideWithTheNextFrameAtHighRatesOnly) {
  RunningServer server;
  struct Watched {
    double writes = 0, frames = 0, events = 0;
    std::vector<v1::ServerMessage> stream;  // in the order received
  };
  // one subscriber at `hz` reads a real-time run of 2 s to its end; the server's writes,
  // frames and events meanwhile
  auto watch = [&](double hz) {
    WsClient c(server.port());
    const std::string run = c.request(create_run("c", 2.0, v1::PACING_REALTIME), Encoding::kBinary)
                                .run_created().run().run_id();
    const double w0 = metric(server.port(), "biped_ws_writes_total");
    const double f0 = metric(server.port(), "biped_frames_sent_total");
    const double e0 = metric(server.port(), "biped_events_sent_total");
    EXPECT_TRUE(c.request(subscribe("s", run, hz), Encoding::kBinary).has_subscribed());
    Watched w;
    const auto deadline = std::chrono::steady_clock::now() + 20s;
    while (std::chrono::steady_clock::now() < deadline) {
      auto m = c.next_stream(100ms);
      if (!m) continue;
      w.stream.push_back(*m);
      if (m->has_event() && m->event().type() == v1::EVENT_TYPE_FINISHED) break;
    }
    w.writes = metric(server.port(), "biped_ws_writes_total") - w0 - 1;  // not the reply
    w.frames = metric(server.port(), "biped_frames_sent_total") - f0;
    w.events = metric(server.port(), "biped_events_sent_total") - e0;
    return w;
  };

  const Watched fast = watch(30);
  ASSERT_FALSE(fast.stream.empty());
  ASSERT_TRUE(fast.stream.back().has_event()) << "the run finished";
  EXPECT_GE(fast.events, 10) << "a 2 s run takes several steps";
  EXPECT_LE(fast.writes, fast.frames + 2) << "step events took writes of their own: " << fast.events << " events";
  // each step event comes just before the frame after it
  for (std::size_t i = 0; i < fast.stream.size(); ++i) {
    if (!fast.stream[i].has_event() || !is_step_event(fast.stream[i].event().type())) continue;
    std::size_t j = i + 1;
    while (j < fast.stream.size() && fast.stream[j].has_event()) ++j;
    ASSERT_LT(j, fast.stream.size()) << "a step event after the last frame";
    const double late = fast.stream[j].frame().sim_time() - fast.stream[i].event().sim_time();
    EXPECT_GE(late, 0.0);
    EXPECT_LT(late, 1.0 / 30 + 0.002);
  }

  const Watched slow = watch(10);
  EXPECT_GE(slow.events, 10);
  EXPECT_GE(slow.writes, slow.frames + slow.events / 2) << "below 20 Hz events are sent as they happen";
}

TEST(Api, ASingleStepSendsItsStepEventsAtOnce) {
  // the first step event of the run, from the core
  auto model = std::make_shared<const Model>();
  const Scenario& sc = find_scenario("steady");
  RunConfig config = sc.config;
  config.duration = 5.0;
  Simulation sim(model, config, scenario_schedule(sc, config));
  long ticks = 0;
  double event_time = -1.0;
  while (event_time < 0.0 && ticks < 3000) {
    ++ticks;
    sim.advance_to(static_cast<double>(ticks) * 1e-3);
    for (const Event* e = sim.events_begin(); e != sim.events_end() && event_time < 0.0; ++e) {
      if (e->type == EventType::kTouchdown || e->type == EventType::kLiftoff || e->type == EventType::kApex) {
        event_time = e->t;
      }
    }
  }
  ASSERT_GE(event_time, 0.0);

  RunningServer server;
  WsClient c(server.port());
  const std::string run = c.request(create_run("c", 0.0, v1::PACING_REALTIME, 0.0, true), Encoding::kBinary)
                              .run_created().run().run_id();
  ASSERT_TRUE(c.request(subscribe("s", run, 30), Encoding::kBinary).has_subscribed());
  ASSERT_TRUE(c.request(control("k", run, v1::CONTROL_ACTION_STEP, static_cast<std::uint32_t>(ticks)),
                        Encoding::kBinary)
                  .has_controlled());
  StreamLog log;
  read_stream(c, log, 5s, [](const StreamLog& l) { return !l.events.empty(); });
  ASSERT_FALSE(log.events.empty()) << "the paused run's step event is still held after " << ticks << " ticks";
  EXPECT_TRUE(is_step_event(log.events.front().type())) << log.events.front().DebugString();
  EXPECT_NEAR(log.events.front().sim_time(), event_time, 1e-9);
}

TEST(Api, ClientKeyMakesCreateIdempotentAndLimitsAreNamed) {
  server::Config config = test_config();
  config.limits.max_runs_per_connection = 2;
  config.limits.max_subscribers_per_run = 1;
  config.limits.max_param_changes_per_run = 2;
  config.limits.max_csv_rows = 50;
  RunningServer server(config);
  WsClient c(server.port());
  v1::ClientMessage create = create_run("a", 0.0, v1::PACING_REALTIME);
  create.mutable_create_run()->set_client_key("retry-me");
  const auto first = c.request(create, Encoding::kJson);
  const auto again = c.request(create, Encoding::kJson);
  EXPECT_FALSE(first.run_created().existing());
  EXPECT_TRUE(again.run_created().existing());
  EXPECT_EQ(first.run_created().run().run_id(), again.run_created().run().run_id());
  EXPECT_TRUE(c.request(create_run("b", 0.0, v1::PACING_REALTIME), Encoding::kJson).has_run_created());
  const auto third = c.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson);
  EXPECT_EQ(error_code(third), "too_many_runs");
  EXPECT_NE(third.error().message().find("max-runs-per-connection"), std::string::npos);
  const std::string run = first.run_created().run().run_id();
  EXPECT_TRUE(c.request(subscribe("s1", run, 10), Encoding::kJson).has_subscribed());
  EXPECT_EQ(error_code(c.request(subscribe("s2", run, 10), Encoding::kJson)), "too_many_subscribers");
  EXPECT_TRUE(c.request(set_param("p1", run, "eta", 0.9), Encoding::kJson).has_params_set());
  EXPECT_TRUE(c.request(set_param("p2", run, "eta", 0.91), Encoding::kJson).has_params_set());
  EXPECT_EQ(error_code(c.request(set_param("p3", run, "eta", 0.92), Encoding::kJson)), "too_many_changes");
  // a run past max-csv-rows ticks is not replayed for a download
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  HttpResult csv;
  do {
    csv = http_get(server.port(), "/runs/" + run + "/trajectory.csv");
  } while (csv.status == 200 && std::chrono::steady_clock::now() < deadline);
  EXPECT_EQ(csv.status, 413);
  EXPECT_NE(csv.body.find("max-csv-rows"), std::string::npos);
}

TEST(Api, AFallingRunEndsWithAnEventSayingWhyAndTheServerCarriesOn) {
  RunningServer server;
  WsClient c(server.port());
  // a stiff undamped leg on a coarse step leaves the joint's range almost at once
  v1::ClientMessage create = create_run("c", 5.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true);
  for (auto [key, value] : {std::pair{"dt", 0.02}, {"length_kp", 1e6}, {"length_kd", 0.0}}) {
    auto* p = create.mutable_create_run()->add_params();
    p->set_key(key);
    p->set_number(value);
  }
  const std::string run = c.request(create, Encoding::kJson).run_created().run().run_id();
  ASSERT_TRUE(c.request(subscribe("s", run, 100), Encoding::kJson).has_subscribed());
  ASSERT_TRUE(c.request(control("go", run, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
  StreamLog log;
  read_stream(c, log, 20s);
  ASSERT_TRUE(log.ended);
  EXPECT_EQ(log.events.back().type(), v1::EVENT_TYPE_FALL);
  EXPECT_EQ(log.events.back().reason(), "leg_length_limit");
  const auto info = c.request(get_run("g", run), Encoding::kJson);
  EXPECT_EQ(info.run().run().status(), v1::RUN_STATUS_FALLEN);
  EXPECT_EQ(info.run().run().outcome(), "leg_length_limit");
  EXPECT_TRUE(c.request(hello("after"), Encoding::kJson).has_hello());
}


TEST(Api, EveryControlledReplyCarriesTheRunsParams) {
  RunningServer server;
  WsClient c(server.port());
  v1::ClientMessage create = create_run("c", 0.0, v1::PACING_REALTIME, 0.0, true);
  auto* p = create.mutable_create_run()->add_params();
  p->set_key("stance_force");
  p->set_number(1450.0);
  const v1::RunInfo created = c.request(create, Encoding::kBinary).run_created().run();
  const std::string run = created.run_id();
  ASSERT_GT(created.params_size(), 5);
  auto ctl = [&](v1::ControlAction a, std::uint32_t steps = 0) {
    const auto reply = c.request(control("k", run, a, steps), Encoding::kJson);
    EXPECT_TRUE(reply.has_controlled()) << reply.DebugString();
    EXPECT_EQ(reply.controlled().run().params_size(), created.params_size()) << v1::ControlAction_Name(a);
    return reply.controlled().run();
  };
  EXPECT_EQ(param_number(ctl(v1::CONTROL_ACTION_STEP, 5), "stance_force"), 1450.0);
  ASSERT_TRUE(c.request(set_param("p", run, "stance_force", 1500.0), Encoding::kJson).has_params_set());
  EXPECT_EQ(param_number(ctl(v1::CONTROL_ACTION_RESUME), "stance_force"), 1500.0);
  EXPECT_EQ(param_number(ctl(v1::CONTROL_ACTION_PAUSE), "stance_force"), 1500.0);
  // a STEP that a RESET cuts short is answered with the params too
  c.send(server::encode(control("long", run, v1::CONTROL_ACTION_STEP, 60000), Encoding::kJson), false);
  c.send(server::encode(control("reset", run, v1::CONTROL_ACTION_RESET), Encoding::kJson), false);
  std::map<std::string, v1::RunInfo> replies;
  while (replies.size() < 2) {
    auto r = c.read(10s);
    ASSERT_TRUE(r) << "a reply is missing";
    v1::ServerMessage m;
    ASSERT_TRUE(server::decode(r->data, Encoding::kJson, m));
    ASSERT_TRUE(m.has_controlled()) << m.DebugString();
    replies[m.request_id()] = m.controlled().run();
  }
  EXPECT_EQ(replies["long"].params_size(), created.params_size());
  EXPECT_EQ(param_number(replies["reset"], "stance_force"), 1450.0) << "a reset forgets live changes";
  EXPECT_EQ(replies["reset"].params_size(), created.params_size());
  EXPECT_EQ(param_number(ctl(v1::CONTROL_ACTION_STOP), "stance_force"), 1450.0);
  EXPECT_EQ(param_number(ctl(v1::CONTROL_ACTION_DELETE), "stance_force"), 1450.0);
}

// listRuns carries each run's controller and the parameters that differ from hello's
// defaults (no params), in both encodings; every RunInfo names the server start that made it.
TEST(Api, ListRunsCarriesEachRunsControllerAndChangedParams) {
  RunningServer server;
  WsClient c(server.port());
  const v1::HelloReply h = c.request(hello("h"), Encoding::kBinary).hello();
  ASSERT_EQ(h.server_instance_id().size(), 32u);
  WsClient other(server.port());
  EXPECT_EQ(other.request(hello("h"), Encoding::kJson).hello().server_instance_id(), h.server_instance_id())
      << "one start of the server, one id";
  RunningServer restarted;
  WsClient later(restarted.port());
  EXPECT_NE(later.request(hello("h"), Encoding::kJson).hello().server_instance_id(), h.server_instance_id());

  v1::ClientMessage create = create_run("c", 0.0, v1::PACING_REALTIME, 0.0, true);
  auto* p = create.mutable_create_run()->add_params();
  p->set_key("controller");
  p->set_text("regulated");
  p = create.mutable_create_run()->add_params();
  p->set_key("stance_force");
  p->set_number(1450.0);
  const v1::RunInfo created = c.request(create, Encoding::kJson).run_created().run();
  ASSERT_FALSE(created.run_id().empty());
  ASSERT_TRUE(c.request(set_param("p", created.run_id(), "leg_extension", 0.015), Encoding::kJson).has_params_set());
  const v1::RunInfo full = c.request(get_run("g", created.run_id()), Encoding::kJson).run().run();
  // the short form is exactly the full list's values that differ from hello's defaults
  std::map<std::string, std::string> defaults;
  for (const auto& info : h.params()) defaults[info.key()] = info.default_value();
  std::vector<std::string> differing;
  for (const auto& v : full.params()) {
    ASSERT_TRUE(defaults.count(v.key())) << v.key();
    const bool is_default = v.has_text() ? v.text() == defaults[v.key()]
                                         : v.number() == std::strtod(defaults[v.key()].c_str(), nullptr);
    if (!is_default) differing.push_back(v.key());
  }
  for (Encoding e : {Encoding::kJson, Encoding::kBinary}) {
    const v1::ListRunsReply listed = c.request([] {
      v1::ClientMessage m;
      m.set_request_id("l");
      m.mutable_list_runs();
      return m;
    }(), e).runs();
    const v1::RunInfo* mine = nullptr;
    for (const auto& r : listed.runs()) {
      EXPECT_EQ(r.params_size(), 0) << r.run_id();
      EXPECT_FALSE(r.controller().empty()) << r.run_id();
      EXPECT_EQ(r.server_instance_id(), h.server_instance_id()) << r.run_id();
      if (r.run_id() == created.run_id()) mine = &r;
    }
    ASSERT_NE(mine, nullptr);
    EXPECT_EQ(mine->controller(), "regulated");
    std::vector<std::string> changed;
    for (const auto& v : mine->changed_params()) changed.push_back(v.key());
    EXPECT_EQ(changed, differing);
    const auto changed_number = [&](const std::string& key) {
      for (const auto& v : mine->changed_params()) {
        if (v.key() == key) return v.number();
      }
      return std::nan("");
    };
    EXPECT_EQ(changed_number("stance_force"), 1450.0);
    EXPECT_EQ(changed_number("leg_extension"), 0.015) << "a live change is the run's current value";
    EXPECT_EQ(std::count(changed.begin(), changed.end(), "controller"), 1);
  }
  EXPECT_EQ(full.controller(), "regulated");
  EXPECT_EQ(full.changed_params_size(), static_cast<int>(differing.size()));
}

// A subscription's frames and events in the order they arrived.
struct Arrivals {
  std::vector<v1::Frame> frames;
  std::vector<v1::ServerMessage> stream;
};

// Reads every subscription's stream until each got an event that ends it (or 60 s).
std::map<std::string, Arrivals> read_to_end(WsClient& c, std::size_t subscriptions) {
  std::map<std::string, Arrivals> by_sub;
  std::size_t ended = 0;
  const auto deadline = std::chrono::steady_clock::now() + 60s;
  while (ended < subscriptions && std::chrono::steady_clock::now() < deadline) {
    auto m = c.next_stream(100ms);
    if (!m) continue;
    const std::string sub = m->has_frame() ? m->frame().subscription_id() : m->event().subscription_id();
    Arrivals& a = by_sub[sub];
    a.stream.push_back(*m);
    if (m->has_frame()) a.frames.push_back(m->frame());
    if (m->has_event()) {
      const auto t = m->event().type();
      ended += t == v1::EVENT_TYPE_FINISHED || t == v1::EVENT_TYPE_FALL || t == v1::EVENT_TYPE_STOPPED;
    }
  }
  EXPECT_EQ(ended, subscriptions) << "not every subscription saw its run end";
  return by_sub;
}

// The frames arrive in seq order, once each, the last of them at the run's end (`end_time`,
// seq `last_seq`) and just before the event that ends the stream.
void expect_ends_with_frame_at(const Arrivals& a, double end_time, std::uint32_t last_seq) {
  ASSERT_FALSE(a.frames.empty());
  for (std::size_t i = 1; i < a.frames.size(); ++i) {
    EXPECT_GT(a.frames[i].seq(), a.frames[i - 1].seq()) << "frame " << i;
    EXPECT_GT(a.frames[i].sim_time(), a.frames[i - 1].sim_time()) << "frame " << i;
  }
  EXPECT_EQ(a.frames.back().sim_time(), end_time);
  EXPECT_EQ(a.frames.back().seq(), last_seq);
  // after the last frame only events, the end among them
  std::size_t last_frame = 0;
  for (std::size_t i = 0; i < a.stream.size(); ++i) {
    if (a.stream[i].has_frame()) last_frame = i;
  }
  ASSERT_TRUE(a.stream.back().has_event());
  EXPECT_LT(last_frame, a.stream.size() - 1);
}

TEST(Api, ARunEndingBetweenTwoFramesSendsItsEndStateAsOneMoreFrame) {
  RunningServer server;
  WsClient c(server.port());
  // 7 s as fast as possible: at 30 Hz a frame every 33 ticks, the grid's last at 6.996 s, so
  // the end at 7.000 s is one more frame; at 40 Hz (every 25 ticks) it is on the grid already
  {
    const std::string run = c.request(create_run("c", 7.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true), Encoding::kJson)
                                .run_created().run().run_id();
    const auto at30 = c.request(subscribe("s30", run, 30), Encoding::kJson).subscribed();
    const auto at40 = c.request(subscribe("s40", run, 40), Encoding::kBinary).subscribed();
    EXPECT_DOUBLE_EQ(at30.frame_interval_s(), 0.033);
    ASSERT_TRUE(c.request(control("go", run, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
    auto seen = read_to_end(c, 2);
    expect_ends_with_frame_at(seen[at30.subscription_id()], 7.0, 213);  // ceil(7000 / 33)
    expect_ends_with_frame_at(seen[at40.subscription_id()], 7.0, 280);
    // the end state is the core's
    const CoreRun core = run_core("steady", {}, 7.0, 25);
    EXPECT_TRUE(pb::util::MessageDifferencer::Equals(content(seen[at30.subscription_id()].frames.back()),
                                                     core.frames.at(280)));
  }
  // a fall between two frames: its frame is at the fall's time, off the grid
  {
    const std::vector<std::pair<std::string, double>> falling = {{"dt", 0.02}, {"length_kp", 1e6}, {"length_kd", 0.0}};
    auto model = std::make_shared<const Model>();
    RunConfig config = find_scenario("steady").config;
    for (const auto& [k, v] : falling) set_param(config, *model, k, v);
    config.duration = 5.0;
    Simulation sim(model, config, scenario_schedule(find_scenario("steady"), config));
    long end_tick = 0;
    while (!sim.done()) sim.advance_to(static_cast<double>(++end_tick) * 1e-3);
    ASSERT_TRUE(sim.state().fallen);
    long every = 10;
    while (end_tick % every == 0) --every;
    ASSERT_GT(every, 1);
    v1::Frame core_end;
    server::to_proto(sim.frame(), "", core_end);

    v1::ClientMessage create = create_run("c", 5.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true);
    for (const auto& [key, value] : falling) {
      auto* p = create.mutable_create_run()->add_params();
      p->set_key(key);
      p->set_number(value);
    }
    const std::string run = c.request(create, Encoding::kJson).run_created().run().run_id();
    const auto sub = c.request(subscribe("s", run, 1000.0 / static_cast<double>(every)), Encoding::kJson).subscribed();
    ASSERT_NEAR(sub.frame_interval_s(), static_cast<double>(every) * 1e-3, 1e-12);
    ASSERT_TRUE(c.request(control("go", run, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
    auto seen = read_to_end(c, 1);
    const Arrivals& a = seen[sub.subscription_id()];
    expect_ends_with_frame_at(a, sim.state().t, static_cast<std::uint32_t>((end_tick + every - 1) / every));
    EXPECT_TRUE(pb::util::MessageDifferencer::Equals(content(a.frames.back()), core_end));
    EXPECT_EQ(a.stream.back().event().type(), v1::EVENT_TYPE_FALL);
  }
  // a stop: off the grid it sends the state it stopped in, on it (or where the subscriber's
  // first frame was) nothing more
  for (const std::uint32_t steps : {50u, 0u}) {
    const std::string run = c.request(create_run("c", 0.0, v1::PACING_REALTIME, 0.0, true), Encoding::kJson)
                                .run_created().run().run_id();
    const auto sub = c.request(subscribe("s", run, 30), Encoding::kJson).subscribed();
    if (steps > 0) {
      const auto stepped = c.request(control("k", run, v1::CONTROL_ACTION_STEP, steps), Encoding::kJson);
      ASSERT_TRUE(stepped.has_controlled()) << stepped.DebugString();
    }
    ASSERT_TRUE(c.request(control("x", run, v1::CONTROL_ACTION_STOP), Encoding::kJson).has_controlled());
    auto seen = read_to_end(c, 1);
    const Arrivals& a = seen[sub.subscription_id()];
    // frames at ticks 0 and 33, then the stop at tick 50; or only the subscriber's first
    expect_ends_with_frame_at(a, steps * 1e-3, steps > 0 ? 2 : 0);
    EXPECT_EQ(a.frames.size(), steps > 0 ? 3u : 1u);
    EXPECT_EQ(a.stream.back().event().type(), v1::EVENT_TYPE_STOPPED);
  }
}

TEST(Api, ConnectionLimitAndIdleTimeoutCloseOnlyTheConnectionConcerned) {
  server::Config config = test_config();
  config.limits.max_connections = 2;
  config.limits.idle_timeout_s = 1.0;
  RunningServer server(config);
  WsClient first(server.port());
  WsClient second(server.port());
  // a third connection is closed on accept
  bool refused = false;
  try {
    WsClient third(server.port());
    refused = !third.read(2s) && third.closed();
  } catch (const std::exception&) {
    refused = true;
  }
  EXPECT_TRUE(refused);
  // `second` stops reading (it cannot answer pings); it is dropped after the idle timeout,
  // while `first`, which keeps reading, stays
  const auto until = std::chrono::steady_clock::now() + 4s;
  while (std::chrono::steady_clock::now() < until) first.read(100ms);
  EXPECT_TRUE(first.request(hello("alive"), Encoding::kJson).has_hello());
  EXPECT_FALSE(second.read(2s));
  EXPECT_TRUE(second.closed());
  // with a slot free again, plain HTTP works and counted the refusal
  EXPECT_GE(metric(server.port(), "biped_connections_refused_total"), 1.0);
}

}  // namespace
}  // namespace biped::test
