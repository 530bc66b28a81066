#include "biped/server/manager.hpp"

#include <utility>  // before Boost: Asio in C++20 needs std::exchange

#include <boost/asio/post.hpp>
#include <boost/asio/thread_pool.hpp>
#include <spdlog/spdlog.h>

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cassert>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>
#include <unordered_map>
#include <vector>

#include "biped/io/run_record.hpp"
#include "biped/run.hpp"
#include "biped/scenario.hpp"
#include "biped/server/recording.hpp"
#include "biped/server/wire_step.hpp"
#include "runs/archive.hpp"
#include "runs/downloads.hpp"
#include "runs/fanout.hpp"
#include "runs/history.hpp"
#include "runs/pacer.hpp"
#include "runs/live_run.hpp"
#include "runs/owners.hpp"
#include "runs/resolve.hpp"
#include "runs/run_table.hpp"
#include "runs/wire.hpp"
#include "biped/simulation.hpp"
#include "thread_name.hpp"
#include "thread_priority.hpp"

namespace biped::server {
namespace {

constexpr double kTickSeconds = 1e-3;   // the 1 kHz grid every run advances on
constexpr long kMaxCatchUpTicks = 1000; // a late real-time run takes at most 1 s per turn
constexpr std::uint32_t kMaxSingleSteps = 60000;

double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

double unix_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// A live parameter change, applied after the run reached `tick` (at simulated time `t`).
using Change = recording::RecordedChange;

// Outcome of a run that was still going when its server shut down cleanly.
constexpr const char* kShutdownOutcome = "server_shutdown";


}  // namespace

struct Manager::Impl {
  Impl(const Config& c, Metrics& m) : config(c), metrics(m), model(std::make_shared<const Model>()) {}

  const Config& config;
  Metrics& metrics;
  std::shared_ptr<const Model> model;
  Downloads downloads{config, metrics};
  Pacer pacer{config};

  mutable std::mutex table_mu;  // guards the table and the archive; taken before any LiveRun::mu
  RunTable table{config.limits};
  Owners owners;
  std::string demo_owner{config.operator_token.empty() ? Owners::issue() : config.operator_token};
  // this start of the server, as hello and RunInfo name it
  const std::string instance_id{Owners::issue()};
  // recorded runs no longer in memory: from earlier servers, or past their retention
  Archive archive_files{model, config, downloads};
  std::map<std::string, ArchivedRun>& archive = archive_files.runs();
  std::atomic<std::uint64_t> next_subscription{1};
  std::filesystem::path data_dir;  // empty: nothing is recorded

  // The owner token `connection` holds (0: the server's own, the demo's owner).
  std::string token_of(std::uint64_t connection) {
    return connection == 0 ? demo_owner : owners.token_of(connection);
  }

  // Refuses what only the demo's owner (the operator) may do to the demo.
  void check_may_steer(const LiveRun& r, std::uint64_t connection, const char* field) {
    if (r.demo && token_of(connection) != r.owner) {
      throw RequestError("forbidden",
                         "run " + r.id + " is the server's demo: anyone may watch it, only the operator "
                         "may steer it; fork it (createRun with forkOf \"" + r.id + "\") for a copy of your own",
                         field);
    }
  }

  // a live change (setParams, a push) of `count` logged changes: refused on an ended run or
  // beyond the run's change limit; `what` says what can no longer happen
  void check_may_change(const LiveRun& r, std::size_t count, const std::string& what) const {
    if (ended(r.status)) {
      throw RequestError("invalid_state", "run " + r.id + " is " + v1::RunStatus_Name(r.status) + ": " + what, "runId");
    }
    if (r.driver->changes().size() + count > config.limits.max_param_changes_per_run) {
      throw RequestError("too_many_changes", "run " + r.id + " has logged " + std::to_string(r.driver->changes().size()) +
                                                 " live changes (max-param-changes-per-run " +
                                                 std::to_string(config.limits.max_param_changes_per_run) +
                                                 "); reset it or create a new run");
    }
  }

  std::shared_ptr<LiveRun> find(const std::string& id) const {
    std::lock_guard lock(table_mu);
    std::shared_ptr<LiveRun> run = table.find(id);
    if (!run) {
      if (auto a = archive.find(id); a != archive.end()) {
        throw RequestError("invalid_state",
                           "run " + id + " is " + v1::RunStatus_Name(a->second.info.status()) +
                               " and kept only as a recording: getRun, listRuns, its downloads and "
                               "controlRun DELETE apply",
                           "runId");
      }
      throw RequestError("unknown_run", "no run '" + id + "' (list them with listRuns)", "runId");
    }
    return run;
  }

  // ---- recording (LiveRun::mu held) ----

  void start_recording(LiveRun& r, const v1::CreateRunRequest& req) {
    nlohmann::json header = {
        {"format", recording::kFormatWithoutKnees},  // the writer raises it for rows with knees
        {"run_id", r.id},
        {"server_instance_id", instance_id},
        {"created_unix_s", unix_now()},
        {"request", nlohmann::json::parse(encode(req, Encoding::kJson))},
        {"scenario", r.spec().scenario},
        {"pacing", v1::Pacing_Name(r.pacing)},
        {"speed", r.speed},
        {"duration_s", r.spec().config.duration},
        {"config", io::config_json(r.spec().config)},
    };
    const std::filesystem::path file = data_dir / recording_file_name(r.id);
    try {
      r.rec = std::make_unique<recording::Writer>(file, header, r.driver->frame(), r.driver->landing_leg());
      r.rec->set_max_rows(static_cast<long>(config.limits.max_csv_rows));
      r.file = file;
    } catch (const std::exception& e) {
      r.rec.reset();
      spdlog::error("run {} is not recorded: {}", r.id, e.what());
    }
  }

  void record_end(LiveRun& r, v1::RunStatus status, const std::string& outcome) {
    nlohmann::json j = {
        {"status", v1::RunStatus_Name(status)},
        {"outcome", outcome},
        {"tick", r.tick()},
        {"t", r.sim().state().t},
        {"step_count", r.sim().step_count()},
        {"mean_speed", r.sim().mean_speed(10.0)},
        {"ended_unix_s", unix_now()},
        {"config", io::config_json(r.sim().config())},
    };
    if (r.sim().last_step().index >= 0 && r.sim().step_count() > 0) {
      j["last_step"] = io::step_to_json(r.sim().last_step());
    }
    r.rec->end(j);
  }

  // An ended recorded run as the archive keeps it (LiveRun::mu held).
  ArchivedRun archived(LiveRun& r) const {
    ArchivedRun a;
    info(r, a.info, true);
    a.info.set_subscribers(0);
    a.file = r.file;
    a.end_tick = r.tick();
    return a;
  }

  // ---- state changes (LiveRun::mu held) ----

  void set_status(LiveRun& r, v1::RunStatus s) {
    const bool was = r.status == v1::RUN_STATUS_RUNNING;
    const bool now = s == v1::RUN_STATUS_RUNNING;
    if (was != now) metrics.runs_active.fetch_add(now ? 1 : -1, std::memory_order_relaxed);
    const bool ending = !ended(r.status) && ended(s);
    if (ending) r.ended_at = Clock::now();
    r.status = s;
    r.paced_running.store(now && !r.afap);
    if (r.rec) {
      if (ending) {
        record_end(r, s, r.outcome);
      } else if (s == v1::RUN_STATUS_PAUSED) {
        r.rec->flush();  // a paused run keeps no rows in memory
      }
    }
  }

  void broadcast(LiveRun& r, v1::Event& e) { r.fanout.broadcast(r.id, e); }

  // Sends every held event now (the run stops being stepped without an event that would).
  void release_held(LiveRun& r) { r.fanout.release_held(); }

  void broadcast_state(LiveRun& r, v1::EventType type, const std::string& reason = "") {
    // however a run is stopped, its readers get the state it stopped in before the event
    if (type == v1::EVENT_TYPE_STOPPED) r.fanout.publish_final(r.id, r.tick(), r.driver->frame());
    v1::Event e;
    e.set_type(type);
    e.set_sim_time(r.sim().state().t);
    e.set_reason(reason);
    broadcast(r, e);
  }

  void end_run_on_error(LiveRun& r, const std::string& what) {
    r.outcome = "error: " + what;
    set_status(r, v1::RUN_STATUS_FALLEN);
    spdlog::error("run {} ended by an error at t={:.3f}: {}", r.id, r.sim().state().t, what);
    broadcast_state(r, v1::EVENT_TYPE_FALL, r.outcome);
  }

  // One tick of 1 ms: advance, forward events, publish due frames.
  void step_once(LiveRun& r) {
    if (config.fault_before_tick) config.fault_before_tick(r.id, r.tick() + 1);
    const std::size_t logged = r.driver->changes().size();
    try {
      r.driver->tick();
    } catch (const std::exception& e) {
      end_run_on_error(r, e.what());
      return;
    }
    // changes the run made itself (a push's end) are recorded like a client's
    if (r.rec) {
      for (std::size_t i = logged; i < r.driver->changes().size(); ++i) r.rec->change(r.driver->changes()[i]);
    }
    if (r.tick() % kCheckpointTicks == 0) {
      r.checkpoints.push_back(std::make_shared<const biped::Run>(*r.driver));
      if (r.checkpoints.size() > kCheckpoints) r.checkpoints.pop_front();
    }
    // the frame at the end of the tick goes out before the tick's events, so that a reader
    // stopping at a run's last event (finished, fall) has seen its last frame
    if (r.rec) {
      const Frame frame = r.driver->frame();
      r.rec->row(frame, r.driver->landing_leg());
      r.fanout.publish(r.id, r.tick(), *r.driver, &frame);
    } else {
      r.fanout.publish(r.id, r.tick(), *r.driver, nullptr);
    }
    // a run ending between two of a reader's frames sends it the end state as one more frame
    if (r.driver->done()) r.fanout.publish_final(r.id, r.tick(), r.driver->frame());
    bool recorded_step = false;
    for (const Event& e : r.driver->events()) {
      if (e.type == EventType::kTouchdown) metrics.steps_total.fetch_add(1, std::memory_order_relaxed);
      if (r.rec && (e.type == EventType::kTouchdown || e.type == EventType::kLiftoff ||
                    e.type == EventType::kStepComplete)) {
        r.rec->step(to_string(e.type), r.tick(), e.t, e.step);
        recorded_step = true;
      }
      if (r.fanout.empty()) continue;
      v1::Event out;
      to_proto(e, out);
      broadcast(r, out);
    }
    // every step metric reaches the kernel at once, with the rows before it
    if (recorded_step) r.rec->flush();
    if (r.driver->done()) {
      const State& s = r.sim().state();
      if (s.fallen) {
        r.outcome = to_string(s.fall_reason);
        set_status(r, v1::RUN_STATUS_FALLEN);
        spdlog::info("run {} fell at t={:.3f} ({}) after {} steps", r.id, s.t, r.outcome,
                     r.sim().step_count());
        if (r.demo) {
          spdlog::info("run {} (demo) restarts", r.id);
          reset(r);
        }
      } else {
        set_status(r, v1::RUN_STATUS_FINISHED);
        spdlog::info("run {} finished at t={:.3f} after {} steps, mean speed {:.3f} m/s", r.id,
                     s.t, r.sim().step_count(), r.sim().mean_speed(10.0));
      }
    }
  }

  void reset(LiveRun& r) {
    r.driver->reset();
    ++r.generation;
    r.checkpoints.clear();
    r.outcome.clear();
    r.origin = Clock::now();
    if (r.rec) r.rec->reset(r.driver->frame(), r.driver->landing_leg());
    if (ended(r.status)) set_status(r, v1::RUN_STATUS_RUNNING);
    broadcast_state(r, v1::EVENT_TYPE_RESET);
    r.fanout.snapshot(r.id, r.tick(), r.driver->frame());
    kick(r);
  }

  // Queues an as-fast-as-possible run that is running and not queued yet.
  void kick(LiveRun& r) {
    if (r.afap && r.status == v1::RUN_STATUS_RUNNING && !r.scheduled.exchange(true)) {
      post_service(r);
    }
  }

  void post_service(LiveRun& r) {
    const bool posted = pacer.post([this, weak = r.self] {
      if (auto run = weak.lock()) service_guarded(*run);
    });
    if (!posted) r.scheduled = false;
  }

  // An exception escaping a pool task would end the process: it ends this run instead.
  void service_guarded(LiveRun& r) {
    try {
      service(r);
    } catch (const std::exception& e) {
      fail_run(r, e.what());
    } catch (...) {
      fail_run(r, "an unknown exception");
    }
  }

  void fail_run(LiveRun& r, const std::string& what) {
    try {
      std::lock_guard lock(r.mu);
      r.scheduled = false;
      if (r.status == v1::RUN_STATUS_RUNNING) end_run_on_error(r, what);
    } catch (const std::exception& e) {
      spdlog::error("run {} failed ({}) and could not be ended cleanly: {}", r.id, what, e.what());
    }
  }

  // A STEP request's ticks are run here, on a worker, in chunks like an as-fast-as-possible
  // run's, while the run stays paused; each request is answered when its ticks are done (or the
  // run stopped being paused: stopped, resumed, reset, ended or deleted).
  void service_steps(std::unique_lock<std::mutex>& lock, LiveRun& r) {
    std::vector<std::pair<std::function<void(v1::RunInfo)>, v1::RunInfo>> answers;
    long budget = static_cast<long>(config.afap_chunk_ticks);
    const long start = r.tick();
    while (!r.step_jobs.empty()) {
      StepJob& job = r.step_jobs.front();
      if (job.remaining > 0 && budget > 0 && r.status == v1::RUN_STATUS_PAUSED && !r.deleted) {
        // step_once ends the run when it falls or finishes: it steps as running (unpaced, and
        // no one sees it so while the lock is held), and pauses again after
        set_status(r, v1::RUN_STATUS_RUNNING);
        r.paced_running = false;
        while (job.remaining > 0 && budget > 0 && r.status == v1::RUN_STATUS_RUNNING) {
          step_once(r);
          --job.remaining;
          --budget;
        }
        if (r.status == v1::RUN_STATUS_RUNNING) set_status(r, v1::RUN_STATUS_PAUSED);
      }
      const bool still_paused = r.status == v1::RUN_STATUS_PAUSED && !r.deleted;
      if (job.remaining > 0 && still_paused) break;  // the budget is spent: the rest next turn
      answers.emplace_back(std::move(job.done), info(r, true));
      r.step_jobs.pop_front();
    }
    metrics.sim_ticks_total.fetch_add(static_cast<std::uint64_t>(r.tick() - start), std::memory_order_relaxed);
    release_held(r);  // a stepping client sees each tick's events at once
    const bool more = !r.step_jobs.empty();
    if (more) {
      post_service(r);
    } else {
      r.scheduled = false;
    }
    lock.unlock();
    for (auto& [done, reply] : answers) {
      if (done) done(std::move(reply));
    }
  }

  // Answers the STEP requests still waiting (the run is no longer paused).
  void answer_steps(LiveRun& r) {
    while (!r.step_jobs.empty()) {
      StepJob job = std::move(r.step_jobs.front());
      r.step_jobs.pop_front();
      if (job.done) job.done(info(r, true));
    }
  }

  void service(LiveRun& r) {
    thread_local const bool named = (name_this_thread("biped-worker"), true);
    (void)named;
    std::unique_lock lock(r.mu);
    if (!r.step_jobs.empty()) return service_steps(lock, r);
    if (r.deleted || r.status != v1::RUN_STATUS_RUNNING) {
      r.scheduled = false;
      return;
    }
    long target;
    if (r.afap) {
      target = r.tick() + static_cast<long>(config.afap_chunk_ticks);
    } else {
      const Clock::time_point now = Clock::now();
      target = static_cast<long>(std::floor(seconds(now - r.origin) * r.speed / kTickSeconds));
      if (target - r.tick() > kMaxCatchUpTicks) {
        // too far behind (an overloaded machine): keep the pace from here instead of racing
        target = r.tick() + kMaxCatchUpTicks;
        r.origin = now - std::chrono::duration_cast<Clock::duration>(
                             std::chrono::duration<double>(static_cast<double>(target) *
                                                           kTickSeconds / r.speed));
        metrics.pacer_lag_total.fetch_add(1, std::memory_order_relaxed);
        // one line per run at most, and at most one line every 5 s for the whole server: an
        // overloaded machine slips every run at once
        const std::int64_t now_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                                        now.time_since_epoch()).count();
        std::int64_t last = last_lag_log_ns.load(std::memory_order_relaxed);
        if (!r.lag_logged && now_ns - last > 5'000'000'000 &&
            last_lag_log_ns.compare_exchange_strong(last, now_ns)) {
          r.lag_logged = true;
          spdlog::warn("run {} fell more than {} ms behind real time at t={:.3f}; its clock slips "
                       "({} slips so far over all runs; biped_pacer_lag_total counts them)",
                       r.id, kMaxCatchUpTicks, r.sim().state().t,
                       metrics.pacer_lag_total.load(std::memory_order_relaxed));
        }
      }
    }
    const long start = r.tick();
    bool waiting = false, for_join = false;
    std::shared_ptr<StreamCredit> wait_credit;
    while (r.tick() < target && r.status == v1::RUN_STATUS_RUNNING) {
      // a run that can wait does, for a lossless reader without room or one catching up
      if (const Subscriber* s = r.fanout.waiting_for()) {
        waiting = true;
        for_join = s->catching_up;
        wait_credit = s->credit;
        break;
      }
      step_once(r);
    }
    metrics.sim_ticks_total.fetch_add(static_cast<std::uint64_t>(r.tick() - start), std::memory_order_relaxed);
    if (waiting) {
      release_held(r);
      if (!r.afap) {
        // a paced run slows down: its clock stands still while it waits
        r.origin = Clock::now() - std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(
                                      static_cast<double>(r.tick()) * kTickSeconds / r.speed));
        r.scheduled = false;
      } else if (for_join) {
        r.scheduled = false;  // the join goes on with it (HistoryPlan::joined)
      } else {
        r.scheduled = false;
        wait_credit->wake_when_room([this, weak = r.self] {
          if (auto run = weak.lock()) {
            if (!run->scheduled.exchange(true)) post_service(*run);
          }
        });
      }
      return;
    }
    if (r.afap && r.status == v1::RUN_STATUS_RUNNING) {
      post_service(r);
    } else {
      r.scheduled = false;
    }
  }

  std::atomic<std::int64_t> last_lag_log_ns{std::numeric_limits<std::int64_t>::min() / 2};

  // The paced runs behind their wall-clock target, marked scheduled.
  void collect_due(std::vector<std::shared_ptr<LiveRun>>& due) {
    std::lock_guard lock(table_mu);
    for (const std::shared_ptr<LiveRun>& run : table.list()) {
      if (run->paced_running.load(std::memory_order_relaxed) && !run->scheduled.exchange(true)) {
        due.push_back(run);
      }
    }
  }

  // Once a second: the tick rate, and the runs past their retention.
  void every_second(Clock::time_point now) {
    const std::uint64_t ticks = metrics.sim_ticks_total.load(std::memory_order_relaxed);
    if (last_rate_ticks >= 0) {
      metrics.sim_tick_rate.store(static_cast<double>(ticks - static_cast<std::uint64_t>(last_rate_ticks)) /
                                      seconds(now - last_rate_time),
                                  std::memory_order_relaxed);
    }
    last_rate_ticks = static_cast<std::int64_t>(ticks);
    last_rate_time = now;
    sweep(now);
  }
  std::int64_t last_rate_ticks = -1;  // (the pacer thread's)
  Clock::time_point last_rate_time;
  std::atomic<bool> stopped{false};

  // A run whose owner stayed away: paused after the grace period, stopped after a further
  // retention, as the table's verdict says (LiveRun::mu held).
  void mind_orphan(LiveRun& r, const OrphanVerdict& verdict) {
    const double away_s = verdict.away_s;
    if (verdict.action == OrphanVerdict::Action::kStop) {
      stop_run(r, "its owner has been away for " + std::to_string(static_cast<long>(away_s)) +
                    " s (orphan-grace-s and run-retention)");
    } else if (verdict.action == OrphanVerdict::Action::kPause) {
      set_status(r, v1::RUN_STATUS_PAUSED);
      release_held(r);
      broadcast_state(r, v1::EVENT_TYPE_PAUSED,
                      "its owner has been away for " + std::to_string(static_cast<long>(away_s)) +
                          " s (orphan-grace-s)");
      spdlog::info("run {} paused at t={:.3f}: its owner has been away for {:.0f} s", r.id, r.sim().state().t,
                   away_s);
    }
  }

  // Stops a run that is going (LiveRun::mu held).
  void stop_run(LiveRun& r, const std::string& reason) {
    set_status(r, v1::RUN_STATUS_STOPPED);
    answer_steps(r);
    release_held(r);
    broadcast_state(r, v1::EVENT_TYPE_STOPPED, reason);
    spdlog::info("run {} stopped at t={:.3f}: {}", r.id, r.sim().state().t, reason);
  }

  // Deletes ended runs past their retention; pauses and stops runs whose owner stayed away.
  void sweep(Clock::time_point now) {
    std::vector<std::shared_ptr<LiveRun>> expired;
    {
      std::lock_guard lock(table_mu);
      expired = table.sweep(now, [this](LiveRun& r, const OrphanVerdict& verdict) { mind_orphan(r, verdict); });
    }
    for (auto& run : expired) {
      const bool recorded = !run->file.empty();
      spdlog::info("run {} expired after {:.0f} s of retention{}", run->id, config.limits.run_retention_s,
                   recorded ? "; it stays listed from its recording" : "");
      remove(*run, true);
    }
  }

  // Takes a run out of memory. A recorded run stays listed from its file when
  // `keep_recording`; otherwise its file is deleted too.
  void remove(LiveRun& r, bool keep_recording) {
    {
      std::lock_guard lock(table_mu);
      if (!table.erase(r)) return;
      metrics.runs.fetch_sub(1, std::memory_order_relaxed);
      if (keep_recording && !r.file.empty()) {
        std::lock_guard run_lock(r.mu);
        archive[r.id] = archived(r);
      }
    }
    std::lock_guard lock(r.mu);
    set_status(r, ended(r.status) ? r.status : v1::RUN_STATUS_STOPPED);
    answer_steps(r);
    broadcast_state(r, v1::EVENT_TYPE_DELETED);
    r.fanout.clear();
    r.deleted = true;
    if (!r.file.empty()) {
      r.rec.reset();
      if (!keep_recording) Archive::delete_recording(r.file, r.id);
    }
  }

  void info(LiveRun& r, v1::RunInfo& out, bool with_params) const {
    out.set_run_id(r.id);
    out.set_scenario(r.spec().scenario);
    out.set_status(r.status);
    const State& s = r.sim().state();
    out.set_sim_time(s.t);
    out.set_pacing(r.pacing);
    out.set_speed(r.speed);
    out.set_duration_s(r.spec().config.duration);
    out.set_outcome(r.outcome);
    out.set_step_count(static_cast<std::uint32_t>(r.sim().step_count()));
    if (r.sim().last_step().index >= 0 && r.sim().step_count() > 0) {
      to_proto(r.sim().last_step(), *out.mutable_last_step());
    }
    out.set_mean_speed(r.sim().mean_speed(10.0));
    if (!r.afap) out.set_wall_start_unix_s(unix_now() - seconds(Clock::now() - r.origin));
    out.set_subscribers(static_cast<std::uint32_t>(r.fanout.size()));
    if (!r.file.empty()) {
      out.set_recorded(true);
      if (r.rec && r.rec->failed()) {
        out.set_damage(r.file.filename().string() + ": writing failed after " +
                       std::to_string(r.rec->rows_recorded()) + " rows (see the server log)");
      }
    }
    out.set_demo(r.demo);
    if (!r.forked_from.empty()) {
      out.set_forked_from(r.forked_from);
      out.set_forked_at_sim_time(r.forked_at);
    }
    out.set_server_instance_id(instance_id);
    // listRuns carries the short form only: the controller and what differs from the defaults
    add_params(r.sim().config(), out);
    add_param_summary(out);
    if (with_params) {
      add_terrain(r.sim().config(), out);
    } else {
      out.clear_params();
    }
  }

  v1::RunInfo info(LiveRun& r, bool with_params) const {
    v1::RunInfo out;
    info(r, out, with_params);
    return out;
  }

  std::shared_ptr<LiveRun> make_run(const v1::CreateRunRequest& req, const std::string& owner) {
    auto run = std::make_shared<LiveRun>(metrics);
    run->self = run;
    const Pacing pacing = resolve_pacing(req, config.limits);
    run->pacing = pacing.pacing;
    run->speed = pacing.speed;
    run->afap = pacing.afap;
    if (!req.fork_of().empty()) {
      fork_into(*run, req);
    } else {
      const Resolved resolved = resolve(req, *model);
      try {
        // a live run streams its steps and keeps none: its summary is made by a replay
        run->driver = std::make_unique<biped::Run>(model, resolved.spec(), std::vector<LiveChange>{},
                                                   RunOptions{.keep_steps = false});
      } catch (const InvalidParameter& e) {
        throw RequestError("invalid_parameter", e.what(), e.field());
      }
    }
    run->request = req;
    run->owner = owner;
    run->client_key = req.client_key();
    // a fork's clock goes on from the tick it was copied at
    run->origin = Clock::now() - std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(
                                     static_cast<double>(run->tick()) * kTickSeconds / run->speed));
    run->status = req.start_paused() ? v1::RUN_STATUS_PAUSED : v1::RUN_STATUS_RUNNING;
    run->fanout.set_can_wait(pacing.pacing != v1::PACING_REALTIME);
    run->paced_running = run->status == v1::RUN_STATUS_RUNNING && !run->afap;
    return run;
  }

  // A copy of the run `req.fork_of()` names as it is now: its state, spec and change log (so a
  // download replays the fork's whole past, the part before the fork included).
  void fork_into(LiveRun& run, const v1::CreateRunRequest& req) {
    const auto refuse_field = [](const char* field) {
      throw RequestError("invalid_value",
                         std::string("createRun.") + field + ": a fork takes the run's own; leave it out",
                         std::string("createRun.") + field);
    };
    if (!req.scenario().empty()) refuse_field("scenario");
    if (req.params_size() != 0) refuse_field("params");
    if (!req.integrator().empty()) refuse_field("integrator");
    if (req.has_duration_s()) refuse_field("durationS");
    if (req.terrain_size() != 0) refuse_field("terrain");
    std::shared_ptr<LiveRun> source;
    try {
      source = find(req.fork_of());
    } catch (RequestError& e) {
      e.field = "createRun.forkOf";
      throw;
    }
    std::lock_guard lock(source->mu);
    if (source->deleted) throw RequestError("unknown_run", "no run '" + req.fork_of() + "'", "createRun.forkOf");
    if (ended(source->status)) {
      throw RequestError("invalid_state",
                         "run " + source->id + " is " + v1::RunStatus_Name(source->status) +
                             ": only a run that is going can be forked (download an ended one)",
                         "createRun.forkOf");
    }
    run.driver = std::make_unique<biped::Run>(*source->driver);
    run.forked_from = source->id;
    run.forked_at = source->sim().state().t;
  }

  // The end of the ended run the table gave up to make room at the server limit (table_mu
  // held): its readers are told, a recorded one stays listed from its file.
  void forget(LiveRun& oldest) {
    metrics.runs.fetch_sub(1, std::memory_order_relaxed);
    std::lock_guard lock(oldest.mu);
    broadcast_state(oldest, v1::EVENT_TYPE_DELETED);
    oldest.fanout.clear();
    oldest.deleted = true;
    const bool recorded = !oldest.file.empty();
    if (recorded) {
      archive[oldest.id] = archived(oldest);
      oldest.rec.reset();
    }
    spdlog::info("run {} forgotten to make room (max-runs {}){}", oldest.id, config.limits.max_runs,
                 recorded ? "; it stays listed from its recording" : "");
  }
};

Manager::Manager(const Config& config, Metrics& metrics)
    : impl_(std::make_unique<Impl>(config, metrics)) {}

Manager::~Manager() { stop(); }

void Manager::start() {
  Impl& m = *impl_;
  if (!m.config.data_dir.empty()) {
    m.data_dir = m.config.data_dir;
    m.table.set_next_number(m.archive_files.open(m.data_dir));
  }
  m.downloads.start();
  m.last_rate_ticks = static_cast<std::int64_t>(m.metrics.sim_ticks_total.load());
  m.last_rate_time = Clock::now();
  m.pacer.start([&m](std::vector<std::shared_ptr<LiveRun>>& due) { m.collect_due(due); },
                [&m](LiveRun& r) { m.service_guarded(r); }, [&m](Clock::time_point now) { m.every_second(now); });
  if (m.config.demo_run) {
    v1::CreateRunRequest req;
    req.set_scenario("steady");
    // the paper's steady 3 m/s run as it holds its speed: the literal rules drift faster
    // (docs/reproduction.md), the regulated controller settles at 3.000 m/s
    v1::ParamValue* controller = req.add_params();
    controller->set_key("controller");
    controller->set_text("regulated");
    req.set_duration_s(0.0);
    req.set_pacing(v1::PACING_REALTIME);
    const v1::CreateRunReply reply = create_run(req, 0);
    std::lock_guard lock(m.table_mu);
    m.table.set_demo(reply.run().run_id());
  }
  spdlog::info("manager started: {} workers, pacer {} ms", resolved_workers(m.config.workers), m.config.tick_ms);
}

void Manager::stop() {
  Impl& m = *impl_;
  if (m.stopped.exchange(true)) return;
  m.pacer.stop();
  m.downloads.stop();
  // nothing steps any more: close every recording, a run still going marked as interrupted
  std::lock_guard lock(m.table_mu);
  for (auto& [id, run] : m.table.runs()) {
    std::lock_guard run_lock(run->mu);
    if (!run->rec) continue;
    if (!ended(run->status)) m.record_end(*run, v1::RUN_STATUS_INTERRUPTED, kShutdownOutcome);
    run->rec.reset();
  }
}

std::string Manager::attach_owner(std::uint64_t connection, const std::string& token) {
  Impl& m = *impl_;
  if (token.empty()) return m.token_of(connection);
  if (const std::string wrong = Owners::check(token); !wrong.empty()) {
    throw RequestError("invalid_value", "hello.ownerToken: " + wrong, "hello.ownerToken");
  }
  std::lock_guard lock(m.table_mu);
  const std::string away = m.owners.attach(connection, token);
  const Clock::time_point now = Clock::now();
  if (!away.empty()) m.table.owner_away(away, now);
  const int back = m.table.owner_back(token);
  if (back > 0) spdlog::info("connection {} takes back {} runs of its owner", connection, back);
  return token;
}

v1::CreateRunReply Manager::create_run(const v1::CreateRunRequest& req, std::uint64_t connection) {
  Impl& m = *impl_;
  const std::string owner = m.token_of(connection);
  v1::CreateRunReply reply;
  // a retry of a request with a client key gets the run it made; another request under the
  // same key is refused (LiveRun::mu of `existing` is taken here)
  const auto answer_existing = [&](LiveRun& existing) {
    std::lock_guard lock(existing.mu);
    RunTable::check_retry(existing, req);
    m.info(existing, *reply.mutable_run(), true);
    reply.set_existing(true);
  };
  if (!req.client_key().empty()) {
    std::shared_ptr<LiveRun> existing;
    {
      std::lock_guard lock(m.table_mu);
      existing = m.table.find_by_client_key(owner, req.client_key());
    }
    if (existing) {
      answer_existing(*existing);
      return reply;
    }
  }
  std::shared_ptr<LiveRun> run = m.make_run(req, owner);
  std::unique_lock<std::mutex> lock;
  {
    std::lock_guard table_lock(m.table_mu);
    if (!req.client_key().empty()) {
      // the same key won a race a moment ago
      if (auto existing = m.table.find_by_client_key(owner, req.client_key())) {
        answer_existing(*existing);
        return reply;
      }
    }
    if (connection != 0) m.table.check_owner_limit(owner);
    if (std::shared_ptr<LiveRun> oldest = m.table.make_room()) m.forget(*oldest);
    run->id = m.table.issue_id();
    // held until the recording has its first row: the pacer may find the run at once
    lock = std::unique_lock(run->mu);
    m.table.insert(run);
    m.metrics.runs.fetch_add(1, std::memory_order_relaxed);
    m.metrics.runs_created_total.fetch_add(1, std::memory_order_relaxed);
  }
  // the demo run runs forever and is not recorded; nor is a fork (its past is another run's:
  // it is downloadable while it is held, by a replay)
  if (!m.data_dir.empty() && connection != 0 && run->forked_from.empty()) m.start_recording(*run, req);
  if (run->status == v1::RUN_STATUS_RUNNING) m.metrics.runs_active.fetch_add(1, std::memory_order_relaxed);
  if (run->forked_from.empty()) {
    spdlog::info("run {} created by connection {}: scenario {}, {} overrides, duration {} s, pacing {} x{}",
                 run->id, connection, run->spec().scenario, req.params_size(), run->spec().config.duration,
                 v1::Pacing_Name(run->pacing), run->speed);
  } else {
    spdlog::info("run {} forked from {} at t={:.3f} by connection {}: pacing {} x{}", run->id, run->forked_from,
                 run->forked_at, connection, v1::Pacing_Name(run->pacing), run->speed);
  }
  m.info(*run, *reply.mutable_run(), true);
  m.kick(*run);
  return reply;
}

v1::ListRunsReply Manager::list_runs() const {
  const Impl& m = *impl_;
  v1::ListRunsReply reply;
  std::lock_guard lock(m.table_mu);
  for (auto& [id, run] : m.table.runs()) {
    std::lock_guard run_lock(run->mu);
    m.info(*run, *reply.add_runs(), false);
  }
  for (auto& [id, a] : m.archive) {
    v1::RunInfo* info = reply.add_runs();
    *info = a.info;
    add_param_summary(*info);
    info->clear_params();
  }
  // in the order they were created
  std::stable_sort(reply.mutable_runs()->begin(), reply.mutable_runs()->end(),
                   [](const v1::RunInfo& a, const v1::RunInfo& b) {
                     return run_number(a.run_id()) < run_number(b.run_id());
                   });
  return reply;
}

v1::RunInfo Manager::get_run(const std::string& run_id) const {
  {
    std::lock_guard lock(impl_->table_mu);
    auto it = impl_->archive.find(run_id);
    if (it != impl_->archive.end()) return it->second.info;
  }
  auto run = impl_->find(run_id);
  std::lock_guard lock(run->mu);
  return impl_->info(*run, true);
}

std::optional<v1::RunInfo> Manager::control(const v1::ControlRunRequest& req, std::uint64_t connection,
                                            std::function<void(v1::RunInfo)> stepped) {
  Impl& m = *impl_;
  if (req.action() == v1::CONTROL_ACTION_DELETE) {
    // a run kept only as a recording: deleting it deletes its file
    std::unique_lock lock(m.table_mu);
    auto it = m.archive.find(req.run_id());
    if (it != m.archive.end()) {
      ArchivedRun a = std::move(it->second);
      m.archive.erase(it);
      lock.unlock();
      Archive::delete_recording(a.file, req.run_id());
      spdlog::info("run {} deleted with its recording", req.run_id());
      return a.info;
    }
  }
  auto run = m.find(req.run_id());
  m.check_may_steer(*run, connection, "controlRun.runId");
  if (req.action() == v1::CONTROL_ACTION_DELETE) {
    if (run->demo) throw RequestError("invalid_state", "the demo run cannot be deleted", "controlRun.action");
    v1::RunInfo last;
    {
      std::lock_guard lock(run->mu);
      last = m.info(*run, true);
    }
    m.remove(*run, false);
    spdlog::info("run {} deleted{}", run->id, last.recorded() ? " with its recording" : "");
    return last;
  }
  std::lock_guard lock(run->mu);
  LiveRun& r = *run;
  auto refuse = [&](const char* what) {
    throw RequestError("invalid_state", std::string("run ") + r.id + " is " +
                                            v1::RunStatus_Name(r.status) + ": cannot " + what,
                       "controlRun.action");
  };
  switch (req.action()) {
    case v1::CONTROL_ACTION_PAUSE:
      if (r.status != v1::RUN_STATUS_RUNNING) refuse("pause");
      m.set_status(r, v1::RUN_STATUS_PAUSED);
      m.broadcast_state(r, v1::EVENT_TYPE_PAUSED);
      break;
    case v1::CONTROL_ACTION_RESUME:
      if (r.status != v1::RUN_STATUS_PAUSED) refuse("resume");
      r.origin = Clock::now() - std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(
                                    static_cast<double>(r.tick()) * kTickSeconds / r.speed));
      m.set_status(r, v1::RUN_STATUS_RUNNING);
      m.answer_steps(r);
      m.broadcast_state(r, v1::EVENT_TYPE_RESUMED);
      m.kick(r);
      break;
    case v1::CONTROL_ACTION_STEP: {
      if (r.status != v1::RUN_STATUS_PAUSED) refuse("single-step (pause it first)");
      const std::uint32_t n = req.steps() == 0 ? 1 : req.steps();
      if (n > kMaxSingleSteps) {
        throw RequestError("out_of_range", "controlRun.steps: at most " + std::to_string(kMaxSingleSteps) +
                                               " ticks of 1 ms, got " + std::to_string(n),
                           "controlRun.steps");
      }
      // the ticks run on a worker (never on this network thread); the answer comes when
      // they are done
      r.step_jobs.push_back({static_cast<long>(n), std::move(stepped)});
      if (!r.scheduled.exchange(true)) m.post_service(r);
      return std::nullopt;
    }
    case v1::CONTROL_ACTION_RESET:
      m.answer_steps(r);
      m.reset(r);
      spdlog::info("run {} reset", r.id);
      break;
    case v1::CONTROL_ACTION_STOP:
      if (ended(r.status)) refuse("stop");
      m.stop_run(r, "stopped by a client");
      break;
    default:
      throw RequestError("invalid_value",
                         "controlRun.action: one of PAUSE, RESUME, STEP, RESET, STOP, DELETE is required",
                         "controlRun.action");
  }
  return m.info(r, true);
}

v1::SetParamsReply Manager::set_params(const v1::SetParamsRequest& req, std::uint64_t connection) {
  Impl& m = *impl_;
  if (req.params_size() == 0) {
    throw RequestError("invalid_value", "setParams.params: at least one parameter is required",
                       "setParams.params");
  }
  auto run = m.find(req.run_id());
  m.check_may_steer(*run, connection, "setParams.runId");
  std::lock_guard lock(run->mu);
  LiveRun& r = *run;
  m.check_may_change(r, static_cast<std::size_t>(req.params_size()), "its parameters can no longer change");
  std::vector<ParamSetting> settings;
  for (int i = 0; i < req.params_size(); ++i) {
    settings.push_back(setting_of(req.params(i), "setParams.params[" + std::to_string(i) + "]"));
  }
  // the run driver checks them all first (all apply, or none), applies and logs them, and
  // makes their events
  std::vector<LiveChange> applied;
  try {
    applied = r.driver->change(settings);
  } catch (const NotLive& e) {
    throw RequestError("not_live", e.what(), e.field());
  } catch (const InvalidParameter& e) {
    throw RequestError("invalid_parameter", e.what(), e.field());
  }
  v1::SetParamsReply reply;
  reply.set_run_id(r.id);
  const double t = r.sim().state().t;
  for (const LiveChange& c : applied) {
    if (r.rec) r.rec->change(c);
    v1::ParamValue* p = reply.add_params();
    p->set_key(c.key);
    const ParamSpec* spec = find_param(c.key);
    if (spec && spec->kind == ParamKind::kChoice) {
      p->set_text(get_param_text(r.sim().config(), c.key));
    } else {
      p->set_number(get_param(r.sim().config(), c.key));
    }
    spdlog::info("run {} param {} = {} at t={:.3f}", r.id, c.key, get_param_text(r.sim().config(), c.key), t);
  }
  for (const Event& e : r.driver->events()) {
    v1::Event out;
    to_proto(e, out);
    m.broadcast(r, out);
  }
  reply.set_effective_sim_time(t);
  return reply;
}

v1::PushReply Manager::push(const v1::PushRequest& req, std::uint64_t connection) {
  Impl& m = *impl_;
  auto run = m.find(req.run_id());
  m.check_may_steer(*run, connection, "push.runId");
  std::lock_guard lock(run->mu);
  LiveRun& r = *run;
  m.check_may_change(r, 4, "it can no longer be pushed");  // on and off: four logged changes
  const std::size_t logged = r.driver->changes().size();
  biped::Run::PushTimes times;
  try {
    times = r.driver->push(req.force_x(), req.force_z(), req.duration_s());
  } catch (const InvalidParameter& e) {
    const std::string field = e.field() == "push_force_x" ? "push.forceX"
                              : e.field() == "push_force_z" ? "push.forceZ"
                                                            : "push.durationS";
    throw RequestError("invalid_parameter", std::string("push: ") + e.what(), field);
  }
  for (std::size_t i = logged; i < r.driver->changes().size(); ++i) {
    if (r.rec) r.rec->change(r.driver->changes()[i]);
  }
  spdlog::info("run {} push ({}, {}) N for {} s at t={:.3f}", r.id, req.force_x(), req.force_z(),
               times.end - times.start, times.start);
  for (const Event& e : r.driver->events()) {
    v1::Event out;
    to_proto(e, out);
    m.broadcast(r, out);
  }
  v1::PushReply reply;
  reply.set_run_id(r.id);
  reply.set_start_sim_time(times.start);
  reply.set_end_sim_time(times.end);
  reply.set_force_x(r.sim().config().push_force_x);
  reply.set_force_z(r.sim().config().push_force_z);
  return reply;
}

v1::SubscribeReply Manager::subscribe(const v1::SubscribeRequest& req, Encoding encoding,
                                      std::uint64_t subscription, const std::weak_ptr<StreamSink>& sink,
                                      const std::shared_ptr<StreamCredit>& credit) {
  Impl& m = *impl_;
  const double rate = req.max_rate_hz();
  if (!(rate > 0.0 && rate <= m.config.limits.max_rate_hz)) {
    std::ostringstream msg;
    msg << "subscribe.maxRateHz: frames per second in (0, " << m.config.limits.max_rate_hz
        << "] is required, got " << rate;
    throw RequestError("out_of_range", msg.str(), "subscribe.maxRateHz");
  }
  const bool history = req.has_from_sim_time();
  if (history && !(std::isfinite(req.from_sim_time()) && req.from_sim_time() >= 0.0)) {
    std::ostringstream msg;
    msg << "subscribe.fromSimTime: a simulated time >= 0 s is required (0: from the start), got "
        << req.from_sim_time();
    throw RequestError("invalid_value", msg.str(), "subscribe.fromSimTime");
  }
  if ((history || req.lossless()) && !credit) throw std::logic_error("a lossless stream needs its session's credit");
  auto run = m.find(req.run_id());
  std::lock_guard lock(run->mu);
  LiveRun& r = *run;
  if (r.fanout.size() >= m.config.limits.max_subscribers_per_run) {
    throw RequestError("too_many_subscribers", "run " + r.id + " has " + std::to_string(r.fanout.size()) +
                                                   " subscribers (max-subscribers-per-run " +
                                                   std::to_string(m.config.limits.max_subscribers_per_run) + ")");
  }
  const long from_tick = history ? static_cast<long>(std::ceil(req.from_sim_time() / kTickSeconds - 1e-9)) : 0;
  // the replay starts at the latest checkpoint at or before the past asked for (or at tick 0)
  std::shared_ptr<const biped::Run> start;
  for (const auto& c : r.checkpoints) {
    if (c->tick_index() <= from_tick) start = c;
  }
  const long replayed = r.tick() - (start ? start->tick_index() : 0);
  if (history && replayed + 1 > static_cast<long>(m.config.limits.max_csv_rows)) {
    throw RequestError("out_of_range",
                       "subscribe.fromSimTime: the past from there is " + std::to_string(replayed + 1) +
                           " ticks to replay, more than max-csv-rows " + std::to_string(m.config.limits.max_csv_rows) +
                           " (the last " + std::to_string(kCheckpoints * kCheckpointTicks / 1000) +
                           " s of a run are replayed from a recent copy)",
                       "subscribe.fromSimTime");
  }
  Subscriber s;
  s.id = subscription;
  s.sink = sink;
  s.encoding = encoding;
  const double pace = r.afap ? 1.0 : r.speed;
  s.every = std::max(1L, std::lround(pace / (rate * kTickSeconds)));
  s.lossless = req.lossless();
  s.catching_up = history;
  s.credit = credit;
  // a lossless reader's step events go as they come (each counted), not held for the next frame
  s.holds_events = rate >= kHeldEventsMinRateHz && !s.lossless;
  const long every = s.every;
  r.fanout.add(std::move(s), r.id, r.tick(), r.driver->frame());
  if (history) {
    HistoryPlan plan;
    plan.run = run;
    plan.subscription = subscription;
    plan.sink = sink;
    plan.encoding = encoding;
    plan.every = every;
    plan.from_tick = from_tick;
    plan.start = std::move(start);
    plan.credit = credit;
    plan.model = m.model;
    plan.joined = [&m](LiveRun& joined) { m.kick(joined); };
    start_history(std::move(plan), m.downloads);
  }
  v1::SubscribeReply reply;
  reply.set_subscription_id("s" + std::to_string(subscription));
  m.info(r, *reply.mutable_run(), true);
  reply.set_frame_interval_s(static_cast<double>(every) * kTickSeconds);
  reply.set_lossless(req.lossless());
  return reply;
}

void Manager::unsubscribe(const std::string& run_id, std::uint64_t subscription) {
  Impl& m = *impl_;
  std::shared_ptr<LiveRun> run;
  {
    std::lock_guard lock(m.table_mu);
    run = m.table.find(run_id);
    if (!run) return;
  }
  std::lock_guard lock(run->mu);
  run->fanout.remove(subscription);
  m.kick(*run);  // a run that waited for that reader goes on
}

void Manager::connection_closed(std::uint64_t connection) {
  Impl& m = *impl_;
  std::lock_guard lock(m.table_mu);
  const std::string away = m.owners.detach(connection);
  if (!away.empty()) m.table.owner_away(away, Clock::now());
}

void Manager::download(const std::string& run_id, DownloadKind kind,
                       const std::shared_ptr<DownloadSink>& sink) {
  Impl& m = *impl_;
  {
    std::unique_lock lock(m.table_mu);
    auto it = m.archive.find(run_id);
    if (it != m.archive.end()) {
      const ArchivedRun a = it->second;
      lock.unlock();
      m.archive_files.download(run_id, a, kind, sink);
      return;
    }
  }
  auto run = m.find(run_id);
  // what defines the trajectory so far: the spec, the change log and the tick reached
  struct Replay {
    RunSpec spec;
    std::vector<LiveChange> changes;
    long end_tick = 0;
  };
  auto plan = std::make_shared<Replay>();
  {
    std::lock_guard lock(run->mu);
    plan->spec = run->spec();
    plan->changes = run->driver->changes();
    plan->end_tick = run->tick();
  }
  if (plan->end_tick + 1 > static_cast<long>(m.config.limits.max_csv_rows)) {
    sink->complete({413, "text/plain", "the run has " + std::to_string(plan->end_tick + 1) +
                                           " ticks to replay, more than max-csv-rows " +
                                           std::to_string(m.config.limits.max_csv_rows) + "\n"});
    return;
  }
  auto model = m.model;
  m.downloads.post(sink, [&m, plan, model, kind, run_id](DownloadSink& out) {
    biped::Run replayed(model, plan->spec, plan->changes);
    if (kind == DownloadKind::kRecordingMcap) {
      stream_recording(replayed, plan->end_tick, run_id, out, m.downloads);
      return;
    }
    if (kind == DownloadKind::kSummaryJson) {
      replay(replayed, plan->end_tick, [&](long, const biped::Run&) {
        m.downloads.check_not_stopping();
        return true;
      });
      out.complete({200, "application/json", io::summary_json(replayed).dump(2) + "\n"});
      return;
    }
    stream_trajectory(replayed, plan->end_tick, out, m.downloads);
  });
}

std::string Manager::demo_run_id() const { return impl_->table.demo_id(); }

std::uint64_t Manager::next_subscription_id() { return impl_->next_subscription.fetch_add(1); }

void Manager::describe(v1::HelloReply& out) const {
  const Config& c = impl_->config;
  out.set_schema_version("biped.v1");
  out.set_server_version("0.1.0");
  v1::Limits* l = out.mutable_limits();
  l->set_max_message_bytes(c.limits.max_message_bytes);
  l->set_max_runs_per_connection(c.limits.max_runs_per_connection);
  l->set_max_runs(c.limits.max_runs);
  l->set_max_subscribers_per_run(c.limits.max_subscribers_per_run);
  l->set_max_subscriptions_per_connection(c.limits.max_subscriptions_per_connection);
  l->set_max_rate_hz(c.limits.max_rate_hz);
  l->set_max_connections(c.limits.max_connections);
  l->set_idle_timeout_s(c.limits.idle_timeout_s);
  l->set_max_speed(c.limits.max_speed);
  l->set_send_budget_bytes(c.limits.send_budget_bytes);
  l->set_frames_per_subscription(c.limits.frames_per_subscription);
  l->set_orphan_grace_s(c.limits.orphan_grace_s);
  l->set_frame_queue_s(c.limits.frame_queue_s);
  l->set_max_step_ticks(kMaxSingleSteps);
  l->set_max_csv_rows(c.limits.max_csv_rows);
  l->set_max_param_changes_per_run(c.limits.max_param_changes_per_run);
  l->set_tick_s(kTickSeconds);
  const Model& model = *impl_->model;
  v1::ModelInfo* mi = out.mutable_model();
  mi->set_total_mass_kg(model.total_mass());
  mi->set_weight_n(model.weight());
  mi->set_torso_cm_distance_m(model.params().torso_cm_distance);
  mi->set_nominal_leg_length_m(model.params().nominal_leg_length);
  for (const Scenario& s : scenarios()) {
    v1::ScenarioInfo* si = out.add_scenarios();
    si->set_name(s.name);
    si->set_description(s.description);
    si->set_duration_s(s.config.duration);
    si->set_study_key(s.study_key);
    for (double v : s.study_values) si->add_study_values(v);
  }
  for (const ParamSpec& s : param_specs()) {
    v1::ParamInfo* p = out.add_params();
    p->set_key(s.key);
    p->set_unit(s.unit);
    p->set_description(s.description);
    p->set_is_choice(s.kind == ParamKind::kChoice);
    p->set_min(s.min);
    p->set_max(s.max);
    p->set_min_exclusive(s.min_exclusive);
    p->set_live(s.live);
    for (const auto& ch : s.choices) p->add_choices(ch);
    p->set_default_value(s.default_text);
  }
  out.set_demo_run_id(impl_->table.demo_id());
  out.set_server_instance_id(impl_->instance_id);
  describe_step_metrics(out);
}

}  // namespace biped::server
