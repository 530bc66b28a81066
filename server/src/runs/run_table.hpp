#pragma once
// The run table: the live runs by id, the ids they get, the client keys that name them per
// owner, and the rules of how many runs there may be and how long they stay. It decides (who
// may add a run, which ended run makes room, which runs a sweep pauses, stops or forgets); what
// a decision does to a run (its events, its recording, the archive) is the manager's.
//
// Not thread-safe: the manager's table mutex guards it (with the archive), and is taken before
// any LiveRun::mu. The functions that read a run's status take that run's mutex themselves.

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "biped/server/config.hpp"
#include "live_run.hpp"

namespace biped::server {

/// What a sweep does to a run whose owner is away.
struct OrphanVerdict {
  enum class Action { kNone, kPause, kStop };
  Action action = Action::kNone;
  /// How long the owner has been away at the sweep, s.
  double away_s = 0.0;
};

class RunTable {
 public:
  using Runs = std::map<std::string, std::shared_ptr<LiveRun>>;

  explicit RunTable(const Limits& limits) : limits_(limits) {}

  /// The live runs by id (in the order of their ids as text: "r10" before "r2").
  const Runs& runs() const { return runs_; }
  std::size_t size() const { return runs_.size(); }
  /// The same runs in one contiguous array, in no particular order: what the pacer scans every
  /// period (a walk of the map's nodes costs a cache miss a run).
  const std::vector<std::shared_ptr<LiveRun>>& list() const { return list_; }
  /// Run `id`, or null when the table does not hold it.
  std::shared_ptr<LiveRun> find(const std::string& id) const;
  /// The run `owner` created with client key `key` (not empty), or null.
  std::shared_ptr<LiveRun> find_by_client_key(const std::string& owner, const std::string& key) const;
  /// Refuses (conflict) `req` when its client key names `existing`, created by another
  /// request: only a retry of the same request gets the run its key names.
  static void check_retry(const LiveRun& existing, const v1::CreateRunRequest& req);

  /// Run ids are "r<N>"; the next one gets N = `number` (after an archive's recorded runs).
  void set_next_number(std::uint64_t number) { next_number_ = number; }
  /// The id of the next run, "r<N>", counted up from 1.
  std::string issue_id() {
    // appended rather than "r" + text: GCC 12 warns falsely (-Wrestrict) on the operator+ inlined
    std::string id = "r";
    id += std::to_string(next_number_++);
    return id;
  }

  /// Refuses a run of `owner` (too_many_runs) when it has max_runs_per_connection unfinished
  /// runs already.
  void check_owner_limit(const std::string& owner) const;
  /// Makes room for one more run: at max_runs, forgets the ended run that ended first (never
  /// the demo) and returns it, out of the table; refuses (server_full) when none has ended.
  /// Null when there was room.
  std::shared_ptr<LiveRun> make_room();
  /// Holds `run` under its id, and its client key under its owner.
  void insert(const std::shared_ptr<LiveRun>& run);
  /// Forgets `run` and its client key. False when the table did not hold it.
  bool erase(const LiveRun& run);

  /// Marks run `id` as the server's demo, which no sweep or eviction takes.
  void set_demo(const std::string& id);
  /// The demo's id (empty: no demo).
  const std::string& demo_id() const { return demo_id_; }

  /// The unfinished runs of `token` (not the demo's) wait for their owner from `now` on.
  void owner_away(const std::string& token, Clock::time_point now);
  /// The owner `token` is back: its runs stop waiting. Returns how many were waiting.
  int owner_back(const std::string& token);

  /// The verdict at `now` on run `r` (LiveRun::mu held): paused once its owner has been away
  /// for orphan_grace_s, stopped after a further run_retention_s.
  OrphanVerdict orphan_verdict(const LiveRun& r, Clock::time_point now) const;
  /// True when `r` (not the demo) ended more than run_retention_s before `now` (LiveRun::mu held).
  bool expired(const LiveRun& r, Clock::time_point now) const;
  /// A sweep at `now`: hands each run its verdict pauses or stops to `mind` (its LiveRun::mu
  /// held), then returns the runs past their retention, in the table's order, for the caller
  /// to remove once it has released the table's mutex.
  std::vector<std::shared_ptr<LiveRun>> sweep(
      Clock::time_point now, const std::function<void(LiveRun&, const OrphanVerdict&)>& mind) const;

 private:
  const Limits& limits_;
  Runs runs_;
  std::vector<std::shared_ptr<LiveRun>> list_;  // runs_'s values
  // (owner token, client key) -> run id
  std::map<std::pair<std::string, std::string>, std::string> client_keys_;
  std::uint64_t next_number_ = 1;
  std::string demo_id_;
};

}  // namespace biped::server
