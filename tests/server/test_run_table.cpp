// The run table's rules on their own, on runs that never step: the limits and their error
// codes, client keys per owner, which ended run makes room, and when a sweep pauses, stops or
// forgets a run, at times given by the test.

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "biped/server/metrics.hpp"
#include "biped/server/request_error.hpp"
#include "runs/run_table.hpp"

namespace biped::server {
namespace {

using std::chrono::milliseconds;
using std::chrono::seconds;
using Action = OrphanVerdict::Action;

class RunTableTest : public ::testing::Test {
 protected:
  RunTableTest() {
    limits.max_runs = 3;
    limits.max_runs_per_connection = 2;
    limits.orphan_grace_s = 60.0;
    limits.run_retention_s = 300.0;
  }

  // A run of `owner` as the manager would insert it, without a driver (nothing here steps it).
  std::shared_ptr<LiveRun> add(const std::string& owner, v1::RunStatus status = v1::RUN_STATUS_RUNNING,
                               const std::string& client_key = "") {
    auto run = std::make_shared<LiveRun>(metrics);
    run->self = run;
    run->owner = owner;
    run->client_key = client_key;
    run->request.set_client_key(client_key);
    run->status = status;
    run->id = table.issue_id();
    table.insert(run);
    return run;
  }

  // Ends `run` at `when`.
  static void end(LiveRun& run, Clock::time_point when, v1::RunStatus status = v1::RUN_STATUS_FINISHED) {
    run.status = status;
    run.ended_at = when;
  }

  // The code of the RequestError `f` throws ("" when it throws none).
  template <class F>
  static std::string refusal(F&& f, std::string* message = nullptr) {
    try {
      f();
    } catch (const RequestError& e) {
      if (message) *message = e.what();
      return e.code;
    }
    return "";
  }

  static std::vector<std::string> ids(const std::vector<std::shared_ptr<LiveRun>>& runs) {
    std::vector<std::string> out;
    for (const auto& r : runs) out.push_back(r->id);
    return out;
  }

  Metrics metrics;
  Limits limits;
  RunTable table{limits};
  const Clock::time_point t0 = Clock::time_point{} + std::chrono::hours(1);
};

TEST_F(RunTableTest, IdsCountUpFromTheNumberAfterTheArchive) {
  EXPECT_EQ(table.issue_id(), "r1");
  EXPECT_EQ(table.issue_id(), "r2");
  table.set_next_number(41);
  EXPECT_EQ(table.issue_id(), "r41");
  EXPECT_EQ(table.issue_id(), "r42");
}

TEST_F(RunTableTest, FindsWhatItHoldsAndForgetsWhatItErases) {
  auto a = add("alice");
  EXPECT_EQ(table.find(a->id), a);
  EXPECT_EQ(table.find("r99"), nullptr);
  EXPECT_TRUE(table.erase(*a));
  EXPECT_FALSE(table.erase(*a));
  EXPECT_EQ(table.find(a->id), nullptr);
  EXPECT_EQ(table.size(), 0u);
}

// The pacer's list holds exactly the map's runs, whatever order they come and go in.
TEST_F(RunTableTest, ThePacersListIsTheTablesRunsThroughInsertsErasesAndEvictions) {
  using Ids = std::set<std::string>;
  auto listed = [&] {
    Ids v;
    for (const auto& run : table.list()) EXPECT_TRUE(v.insert(run->id).second) << run->id << " twice";
    return v;
  };
  auto held = [&] {
    Ids v;
    for (const auto& [id, run] : table.runs()) {
      EXPECT_EQ(run->id, id);
      v.insert(id);
    }
    return v;
  };
  auto a = add("alice");
  auto b = add("bob");
  auto c = add("carol");
  EXPECT_EQ(listed(), (Ids{"r1", "r2", "r3"}));
  EXPECT_TRUE(table.erase(*a));  // the first: the last takes its place
  EXPECT_EQ(listed(), held());
  EXPECT_EQ(listed(), (Ids{"r2", "r3"}));
  EXPECT_FALSE(table.erase(*a));
  EXPECT_EQ(listed(), held());
  auto d = add("dave");
  end(*b, t0);
  EXPECT_EQ(table.make_room(), b);  // full: the ended run goes
  EXPECT_EQ(listed(), (Ids{"r3", "r4"}));
  EXPECT_EQ(listed(), held());
  // a run inserted again under its id replaces the one it held, once in the list
  auto again = std::make_shared<LiveRun>(metrics);
  again->id = c->id;
  again->owner = "carol";
  table.insert(again);
  EXPECT_EQ(listed(), (Ids{"r3", "r4"}));
  EXPECT_EQ(std::count(table.list().begin(), table.list().end(), again), 1);
  EXPECT_EQ(std::count(table.list().begin(), table.list().end(), c), 0);
  EXPECT_TRUE(table.erase(*d));
  EXPECT_TRUE(table.erase(*again));
  EXPECT_TRUE(table.list().empty());
}

TEST_F(RunTableTest, AnOwnerIsRefusedAtItsLimitOfUnfinishedRuns) {
  add("alice");
  auto paused = add("alice", v1::RUN_STATUS_PAUSED);  // a paused run is unfinished
  std::string message;
  EXPECT_EQ(refusal([&] { table.check_owner_limit("alice"); }, &message), "too_many_runs");
  EXPECT_EQ(message, "this connection's owner already has 2 unfinished runs (max-runs-per-connection 2)");
  // another owner has its own count
  EXPECT_EQ(refusal([&] { table.check_owner_limit("bob"); }), "");
  // an ended run no longer counts
  end(*paused, t0, v1::RUN_STATUS_STOPPED);
  EXPECT_EQ(refusal([&] { table.check_owner_limit("alice"); }), "");
}

TEST_F(RunTableTest, RoomIsMadeByForgettingTheRunThatEndedFirst) {
  auto late = add("alice", v1::RUN_STATUS_RUNNING, "k1");
  auto going = add("bob");
  auto early = add("carol", v1::RUN_STATUS_RUNNING, "k2");
  end(*late, t0 + seconds(20));
  end(*early, t0 + seconds(10), v1::RUN_STATUS_FALLEN);

  EXPECT_EQ(table.make_room(), early);
  EXPECT_EQ(table.find(early->id), nullptr);
  EXPECT_EQ(table.find_by_client_key("carol", "k2"), nullptr);  // its key is free again
  EXPECT_EQ(table.size(), 2u);
  // below the limit nothing is forgotten
  EXPECT_EQ(table.make_room(), nullptr);
  EXPECT_EQ(table.size(), 2u);

  add("dave");
  EXPECT_EQ(table.make_room(), late);
  EXPECT_EQ(table.find(going->id), going);
}

TEST_F(RunTableTest, AFullServerOfRunsGoingAndTheDemoRefusesANewRun) {
  limits.max_runs = 2;
  auto demo = add("operator");
  table.set_demo(demo->id);
  end(*demo, t0);  // even ended, the demo is never forgotten
  add("alice");
  EXPECT_EQ(table.demo_id(), demo->id);
  EXPECT_TRUE(demo->demo);
  std::string message;
  EXPECT_EQ(refusal([&] { table.make_room(); }, &message), "server_full");
  EXPECT_EQ(message, "the server holds 2 runs (max-runs 2)");
  EXPECT_EQ(table.size(), 2u);
}

TEST_F(RunTableTest, AClientKeyNamesARunOfItsOwnerOnly) {
  auto mine = add("alice", v1::RUN_STATUS_RUNNING, "retry-1");
  add("bob");
  EXPECT_EQ(table.find_by_client_key("alice", "retry-1"), mine);
  EXPECT_EQ(table.find_by_client_key("bob", "retry-1"), nullptr);
  EXPECT_EQ(table.find_by_client_key("alice", "retry-2"), nullptr);
  // another owner may use the same key for a run of its own
  auto theirs = add("bob", v1::RUN_STATUS_RUNNING, "retry-1");
  EXPECT_EQ(table.find_by_client_key("bob", "retry-1"), theirs);
  EXPECT_EQ(table.find_by_client_key("alice", "retry-1"), mine);
  table.erase(*mine);
  EXPECT_EQ(table.find_by_client_key("alice", "retry-1"), nullptr);
  EXPECT_EQ(table.find_by_client_key("bob", "retry-1"), theirs);
}

TEST_F(RunTableTest, OnlyTheSameRequestRetriesUnderAClientKey) {
  auto run = add("alice", v1::RUN_STATUS_RUNNING, "retry-1");
  run->request.set_scenario("steady");
  v1::CreateRunRequest same = run->request;
  EXPECT_EQ(refusal([&] { RunTable::check_retry(*run, same); }), "");

  v1::CreateRunRequest other = run->request;
  other.set_scenario("perturbed");
  std::string message;
  EXPECT_EQ(refusal([&] { RunTable::check_retry(*run, other); }, &message), "conflict");
  EXPECT_EQ(message, "createRun.clientKey: 'retry-1' already names run " + run->id +
                         ", created with a different request; send that request again to get it, "
                         "or use another key");
  try {
    RunTable::check_retry(*run, other);
  } catch (const RequestError& e) {
    EXPECT_EQ(e.field, "createRun.clientKey");
  }
}

TEST_F(RunTableTest, AnEndedRunExpiresAfterItsRetention) {
  auto finished = add("alice");
  auto going = add("alice");
  auto demo = add("operator");
  table.set_demo(demo->id);
  end(*finished, t0);
  end(*demo, t0);
  EXPECT_FALSE(table.expired(*finished, t0 + seconds(300)));
  EXPECT_TRUE(table.expired(*finished, t0 + seconds(300) + milliseconds(1)));
  EXPECT_FALSE(table.expired(*going, t0 + seconds(100000)));
  EXPECT_FALSE(table.expired(*demo, t0 + seconds(100000)));
}

TEST_F(RunTableTest, ASweepReturnsTheExpiredRunsInTheTablesOrder) {
  std::vector<std::shared_ptr<LiveRun>> runs;
  for (int i = 0; i < 11; ++i) runs.push_back(add("alice"));
  end(*runs[1], t0 + seconds(5));   // r2
  end(*runs[9], t0);                // r10
  end(*runs[4], t0 + seconds(50));  // r5: not yet at the sweep
  int minded = 0;
  const auto expired = table.sweep(t0 + seconds(320), [&](LiveRun&, const OrphanVerdict&) { ++minded; });
  EXPECT_EQ(ids(expired), (std::vector<std::string>{"r10", "r2"}));  // by id as text
  EXPECT_EQ(minded, 0);  // no owner is away
}

TEST_F(RunTableTest, AnAwayOwnersRunsWaitFromTheFirstTimeItLeft) {
  auto running = add("alice");
  auto paused = add("alice", v1::RUN_STATUS_PAUSED);
  auto ended_run = add("alice");
  auto other = add("bob");
  auto demo = add("alice");
  table.set_demo(demo->id);
  end(*ended_run, t0);

  table.owner_away("alice", t0);
  table.owner_away("alice", t0 + seconds(30));  // still away since t0
  EXPECT_EQ(running->away_since, t0);
  EXPECT_EQ(paused->away_since, t0);
  EXPECT_FALSE(ended_run->away_since);
  EXPECT_FALSE(other->away_since);
  EXPECT_FALSE(demo->away_since);

  EXPECT_EQ(table.owner_back("bob"), 0);
  EXPECT_EQ(table.owner_back("alice"), 2);
  EXPECT_FALSE(running->away_since);
  EXPECT_FALSE(paused->away_since);
  EXPECT_EQ(table.owner_back("alice"), 0);
}

TEST_F(RunTableTest, AnOrphanPausesAfterTheGraceAndStopsAfterTheRetention) {
  auto running = add("alice");
  auto paused = add("alice", v1::RUN_STATUS_PAUSED);
  table.owner_away("alice", t0);

  const auto verdict = [&](const LiveRun& r, Clock::duration after) {
    return table.orphan_verdict(r, t0 + after);
  };
  EXPECT_EQ(verdict(*running, seconds(59)).action, Action::kNone);
  EXPECT_EQ(verdict(*running, seconds(60)).action, Action::kPause);
  EXPECT_DOUBLE_EQ(verdict(*running, seconds(60)).away_s, 60.0);
  EXPECT_EQ(verdict(*paused, seconds(60)).action, Action::kNone);  // already paused
  EXPECT_EQ(verdict(*running, seconds(359)).action, Action::kPause);
  EXPECT_EQ(verdict(*running, seconds(360)).action, Action::kStop);
  EXPECT_EQ(verdict(*paused, seconds(360)).action, Action::kStop);
  EXPECT_DOUBLE_EQ(verdict(*paused, seconds(360)).away_s, 360.0);

  // an ended run, or one whose owner came back, has no verdict
  end(*paused, t0 + seconds(100), v1::RUN_STATUS_STOPPED);
  EXPECT_EQ(verdict(*paused, seconds(360)).action, Action::kNone);
  table.owner_back("alice");
  EXPECT_EQ(verdict(*running, seconds(360)).action, Action::kNone);
}

TEST_F(RunTableTest, SweepsPauseThenStopThenForgetAnOrphan) {
  auto run = add("alice");
  add("bob");
  table.owner_away("alice", t0);
  // what the manager does with a verdict, at the sweep's time
  std::vector<std::pair<Action, double>> minded;
  Clock::time_point sweep_time;
  const auto mind = [&](LiveRun& r, const OrphanVerdict& v) {
    minded.emplace_back(v.action, v.away_s);
    if (v.action == Action::kPause) r.status = v1::RUN_STATUS_PAUSED;
    if (v.action == Action::kStop) end(r, sweep_time, v1::RUN_STATUS_STOPPED);
  };
  const auto sweep_at = [&](Clock::duration after) {
    sweep_time = t0 + after;
    return ids(table.sweep(sweep_time, mind));
  };

  EXPECT_TRUE(sweep_at(seconds(59)).empty());
  EXPECT_TRUE(minded.empty());
  EXPECT_TRUE(sweep_at(seconds(60)).empty());
  EXPECT_EQ(minded, (std::vector<std::pair<Action, double>>{{Action::kPause, 60.0}}));
  EXPECT_EQ(run->status, v1::RUN_STATUS_PAUSED);
  EXPECT_TRUE(sweep_at(seconds(61)).empty());  // paused, waiting
  EXPECT_EQ(minded.size(), 1u);
  // stopped once grace and retention have passed; it is not forgotten at the same sweep...
  EXPECT_TRUE(sweep_at(seconds(360)).empty());
  EXPECT_EQ(minded.size(), 2u);
  EXPECT_EQ(minded.back(), (std::pair<Action, double>{Action::kStop, 360.0}));
  EXPECT_EQ(run->status, v1::RUN_STATUS_STOPPED);
  // ...but after its own retention as an ended run
  EXPECT_TRUE(sweep_at(seconds(660)).empty());
  EXPECT_EQ(sweep_at(seconds(661)), (std::vector<std::string>{run->id}));
  EXPECT_EQ(minded.size(), 2u);
}

}  // namespace
}  // namespace biped::server
