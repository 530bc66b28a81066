#include "run_table.hpp"

#include <google/protobuf/util/message_differencer.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <mutex>

#include "biped/server/request_error.hpp"

namespace biped::server {
namespace {

double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

}  // namespace

std::shared_ptr<LiveRun> RunTable::find(const std::string& id) const {
  auto it = runs_.find(id);
  return it == runs_.end() ? nullptr : it->second;
}

std::shared_ptr<LiveRun> RunTable::find_by_client_key(const std::string& owner, const std::string& key) const {
  auto it = client_keys_.find({owner, key});
  return it == client_keys_.end() ? nullptr : runs_.at(it->second);
}

void RunTable::check_retry(const LiveRun& existing, const v1::CreateRunRequest& req) {
  if (!google::protobuf::util::MessageDifferencer::Equals(existing.request, req)) {
    throw RequestError("conflict",
                       "createRun.clientKey: '" + req.client_key() + "' already names run " + existing.id +
                           ", created with a different request; send that request again to get it, "
                           "or use another key",
                       "createRun.clientKey");
  }
}

void RunTable::check_owner_limit(const std::string& owner) const {
  std::uint32_t owned = 0;
  for (auto& [id, r] : runs_) {
    if (r->owner != owner) continue;
    std::lock_guard run_lock(r->mu);
    if (!ended(r->status)) ++owned;
  }
  if (owned >= limits_.max_runs_per_connection) {
    throw RequestError("too_many_runs",
                       "this connection's owner already has " + std::to_string(owned) +
                           " unfinished runs (max-runs-per-connection " +
                           std::to_string(limits_.max_runs_per_connection) + ")");
  }
}

std::shared_ptr<LiveRun> RunTable::make_room() {
  if (runs_.size() < limits_.max_runs) return nullptr;
  std::shared_ptr<LiveRun> oldest;
  Clock::time_point oldest_end = Clock::time_point::max();
  for (auto& [id, run] : runs_) {
    std::lock_guard lock(run->mu);
    if (!run->demo && ended(run->status) && run->ended_at < oldest_end) {
      oldest = run;
      oldest_end = run->ended_at;
    }
  }
  if (!oldest) {
    throw RequestError("server_full", "the server holds " + std::to_string(runs_.size()) + " runs (max-runs " +
                                          std::to_string(limits_.max_runs) + ")");
  }
  erase(*oldest);
  return oldest;
}

void RunTable::insert(const std::shared_ptr<LiveRun>& run) {
  std::shared_ptr<LiveRun>& slot = runs_[run->id];
  if (slot) std::erase(list_, slot);
  slot = run;
  list_.push_back(run);
  if (!run->client_key.empty()) client_keys_[{run->owner, run->client_key}] = run->id;
}

bool RunTable::erase(const LiveRun& run) {
  const auto at = runs_.find(run.id);
  if (at == runs_.end()) return false;
  // swap the last run into its place: the list has no order to keep
  const auto in_list = std::find(list_.begin(), list_.end(), at->second);
  if (in_list != list_.end()) {
    *in_list = std::move(list_.back());
    list_.pop_back();
  }
  runs_.erase(at);
  if (!run.client_key.empty()) client_keys_.erase({run.owner, run.client_key});
  return true;
}

void RunTable::set_demo(const std::string& id) {
  demo_id_ = id;
  runs_.at(id)->demo = true;
}

void RunTable::owner_away(const std::string& token, Clock::time_point now) {
  for (auto& [id, run] : runs_) {
    if (run->owner != token || run->demo) continue;
    std::lock_guard lock(run->mu);
    if (ended(run->status) || run->away_since) continue;
    run->away_since = now;
    spdlog::info("run {} goes on without its owner for {:.0f} s (orphan-grace-s)", run->id,
                 limits_.orphan_grace_s);
  }
}

int RunTable::owner_back(const std::string& token) {
  int back = 0;
  for (auto& [id, run] : runs_) {
    if (run->owner != token) continue;
    std::lock_guard run_lock(run->mu);
    if (run->away_since) ++back;
    run->away_since.reset();
  }
  return back;
}

OrphanVerdict RunTable::orphan_verdict(const LiveRun& r, Clock::time_point now) const {
  OrphanVerdict v;
  if (!r.away_since || ended(r.status)) return v;
  v.away_s = seconds(now - *r.away_since);
  const double grace = limits_.orphan_grace_s;
  if (v.away_s >= grace + limits_.run_retention_s) {
    v.action = OrphanVerdict::Action::kStop;
  } else if (v.away_s >= grace && r.status == v1::RUN_STATUS_RUNNING) {
    v.action = OrphanVerdict::Action::kPause;
  }
  return v;
}

bool RunTable::expired(const LiveRun& r, Clock::time_point now) const {
  return !r.demo && ended(r.status) && seconds(now - r.ended_at) > limits_.run_retention_s;
}

std::vector<std::shared_ptr<LiveRun>> RunTable::sweep(
    Clock::time_point now, const std::function<void(LiveRun&, const OrphanVerdict&)>& mind) const {
  std::vector<std::shared_ptr<LiveRun>> expired_runs;
  for (auto& [id, run] : runs_) {
    std::lock_guard run_lock(run->mu);
    const OrphanVerdict verdict = orphan_verdict(*run, now);
    if (verdict.action != OrphanVerdict::Action::kNone) mind(*run, verdict);
    if (expired(*run, now)) expired_runs.push_back(run);
  }
  return expired_runs;
}

}  // namespace biped::server
