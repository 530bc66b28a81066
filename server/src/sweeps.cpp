#include "biped/server/sweeps.hpp"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <map>
#include <mutex>
#include <optional>
#include <thread>
#include <vector>

#include "biped/io/sweep.hpp"
#include "biped/server/manager.hpp"
#include "thread_name.hpp"
#include "thread_priority.hpp"

namespace biped::server {
namespace {

using Clock = std::chrono::steady_clock;

double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

struct Job {
  std::string id;
  std::uint64_t owner = 0;
  Encoding encoding = Encoding::kJson;
  std::weak_ptr<SweepSink> sink;
  io::SweepSpec spec;  // its points: those of the shard this sweep computes
  std::vector<std::optional<std::string>> rows;
  // guarded by Impl::mu
  std::size_t next = 0;     // next of spec.points to hand out
  std::size_t running = 0;  // points being computed
  std::size_t done = 0;
  bool cancelled = false;
  bool ended = false;  // the result went out
  std::string error;
  Clock::time_point started;
  Clock::time_point last_progress;
};

}  // namespace

struct Sweeps::Impl {
  explicit Impl(const Config& c) : config(c), limits(c.limits), model(std::make_shared<const Model>()) {}

  const Config& config;
  const Limits& limits;
  std::shared_ptr<const Model> model;

  std::mutex mu;  // guards everything below and every Job's counters
  std::condition_variable cv;
  std::deque<std::shared_ptr<Job>> ready;  // sweeps with points to hand out, served in turn
  std::map<std::string, std::shared_ptr<Job>> jobs;  // unfinished sweeps
  std::uint64_t next_id = 1;
  bool stopping = false;
  std::vector<std::thread> threads;

  void start_threads() {
    // by default one fewer than the simulation workers: a sweep never takes every core
    unsigned n = config.sweep_threads;
    if (n == 0) {
      n = resolved_workers(config.workers);
      n = n > 1 ? n - 1 : 1;
    }
    for (unsigned i = 0; i < n; ++i) {
      threads.emplace_back([this] {
        name_this_thread("biped-sweep");
        work();
      });
    }
  }

  void work() {
    lower_this_threads_priority("sweep", kSweepNice);
    for (;;) {
      std::shared_ptr<Job> job;
      std::size_t k = 0;
      {
        std::unique_lock lock(mu);
        cv.wait(lock, [this] { return stopping || !ready.empty(); });
        if (stopping) return;
        job = ready.front();
        ready.pop_front();
        k = job->next++;
        ++job->running;
        if (job->next < job->spec.points.size()) ready.push_back(job);  // the next sweep's turn
      }
      std::string row, error;
      try {
        row = io::point_csv_row(job->spec, job->spec.points[k], model);
      } catch (const std::exception& e) {
        error = "point " + std::to_string(job->spec.points[k].index) + ": " + e.what();
      }
      std::optional<v1::ServerMessage> progress;
      std::lock_guard lock(mu);
      --job->running;
      if (error.empty()) {
        job->rows[k] = std::move(row);
        ++job->done;
      } else if (job->error.empty()) {
        job->error = error;
        spdlog::error("sweep {} failed: {}", job->id, error);
        cancel_locked(*job);
      }
      const Clock::time_point now = Clock::now();
      if (!job->cancelled && job->done < job->spec.points.size() &&
          seconds(now - job->last_progress) >= kSweepProgressInterval) {
        job->last_progress = now;
        v1::ServerMessage m;
        auto* p = m.mutable_sweep_progress();
        p->set_sweep_id(job->id);
        p->set_done(static_cast<std::uint32_t>(job->done));
        p->set_total(static_cast<std::uint32_t>(job->spec.points.size()));
        send(*job, m);
      }
      maybe_finish(*job);
    }
  }

  void send(const Job& job, const v1::ServerMessage& m) {
    if (auto sink = job.sink.lock()) sink->push_sweep(m, job.encoding);
  }

  // Stops handing out the sweep's points (mu held).
  void cancel_locked(Job& job) {
    job.cancelled = true;
    for (auto it = ready.begin(); it != ready.end();) {
      it = it->get() == &job ? ready.erase(it) : it + 1;
    }
  }

  // Sends the result once nothing more will come (mu held).
  void maybe_finish(Job& job) {
    if (job.ended || job.running > 0) return;
    if (!job.cancelled && job.next < job.spec.points.size()) return;
    job.ended = true;
    const double wall = seconds(Clock::now() - job.started);
    if (job.done == job.spec.points.size()) job.cancelled = false;  // a late cancel found nothing to stop
    v1::ServerMessage m;
    auto* r = m.mutable_sweep_result();
    r->set_sweep_id(job.id);
    r->set_done(static_cast<std::uint32_t>(job.done));
    r->set_total(static_cast<std::uint32_t>(job.spec.points.size()));
    r->set_cancelled(job.cancelled);
    r->set_error(job.error);
    r->set_wall_s(wall);
    // the bytes biped-sim sweep writes: header, then the rows in index order
    std::string table = io::sweep_csv_header(job.spec) + "\n";
    for (const auto& row : job.rows) {
      if (row) table += *row + "\n";
    }
    r->set_table_csv(std::move(table));
    send(job, m);
    spdlog::info("sweep {} {}: {}/{} points in {:.3f} s", job.id,
                 job.cancelled ? "cancelled" : (job.error.empty() ? "finished" : "failed"), job.done,
                 job.spec.points.size(), wall);
    jobs.erase(job.id);
  }
};

Sweeps::Sweeps(const Config& config) : impl_(std::make_unique<Impl>(config)) {
  impl_->start_threads();
}

Sweeps::~Sweeps() {
  stop();
  for (auto& t : impl_->threads) t.join();
}

void Sweeps::stop() {
  Impl& m = *impl_;
  {
    std::lock_guard lock(m.mu);
    m.stopping = true;
    m.ready.clear();
  }
  m.cv.notify_all();
}

v1::SweepStarted Sweeps::start(const v1::SweepRequest& req, Encoding encoding, std::uint64_t owner,
                               const std::weak_ptr<SweepSink>& sink) {
  Impl& m = *impl_;
  if (req.spec_json().empty()) {
    throw RequestError("invalid_value", "sweep.specJson: the sweep file's JSON is required (docs/sweeps.md)",
                       "sweep.specJson");
  }
  auto job = std::make_shared<Job>();
  int shard = 0, shards = 1;
  try {
    if (!req.shard().empty()) std::tie(shard, shards) = io::parse_shard(req.shard());
  } catch (const InvalidParameter& e) {
    throw RequestError("out_of_range", std::string("sweep.shard: ") + e.what(), "sweep.shard");
  }
  // Only the shard's points are made (and each of them checked), so the work and memory a
  // request costs are its own shard's: at most max-sweep-points, refused before any point is made.
  try {
    job->spec = io::parse_sweep(req.spec_json(), *m.model, m.limits.max_sweep_points, {shard, shards});
  } catch (const io::SweepTooLarge& e) {
    throw RequestError("out_of_range", "sweep: " + fmt::format("{}", e.points()) + " points" +
                                           (shards > 1 ? " in this shard" : "") + ", at most " +
                                           std::to_string(e.max_points()) +
                                           " per sweep (max-sweep-points; split it with shards)",
                       "sweep.specJson");
  } catch (const InvalidParameter& e) {
    throw RequestError("invalid_parameter", e.what(), e.field());
  }
  job->rows.resize(job->spec.points.size());
  job->owner = owner;
  job->encoding = encoding;
  job->sink = sink;
  job->started = job->last_progress = Clock::now();
  v1::SweepStarted reply;
  std::lock_guard lock(m.mu);
  if (m.stopping) throw RequestError("invalid_state", "the server is shutting down", "");
  std::uint32_t owned = 0;
  for (const auto& [id, j] : m.jobs) owned += j->owner == owner ? 1 : 0;
  if (owned >= m.limits.max_sweeps_per_connection) {
    throw RequestError("too_many_sweeps", "this connection already runs " + std::to_string(owned) +
                                              " sweeps (max-sweeps-per-connection " + std::to_string(m.limits.max_sweeps_per_connection) + ")");
  }
  if (m.jobs.size() >= m.limits.max_sweeps) {
    throw RequestError("too_many_sweeps", "the server runs " + std::to_string(m.jobs.size()) +
                                              " sweeps (max-sweeps " + std::to_string(m.limits.max_sweeps) + ")");
  }
  job->id = std::to_string(m.next_id++);
  job->id.insert(0, 1, 'w');  // not "w" + ...: g++ 12 warns falsely about that temporary
  m.jobs[job->id] = job;
  reply.set_sweep_id(job->id);
  reply.set_total(static_cast<std::uint32_t>(job->spec.points.size()));
  reply.set_header(io::sweep_csv_header(job->spec));
  spdlog::info("sweep {} started by connection {}: scenario {}, {} points (shard {}/{})", job->id, owner,
               job->spec.scenario, job->spec.points.size(), shard, shards);
  if (job->spec.points.empty()) {
    m.maybe_finish(*job);  // an empty shard: the result (a header only) follows the reply
  } else {
    m.ready.push_back(job);
    m.cv.notify_all();
  }
  return reply;
}

v1::CancelSweepReply Sweeps::cancel(const v1::CancelSweepRequest& req) {
  Impl& m = *impl_;
  std::lock_guard lock(m.mu);
  auto it = m.jobs.find(req.sweep_id());
  if (it == m.jobs.end()) {
    throw RequestError("unknown_sweep", "no running sweep '" + req.sweep_id() + "'", "cancelSweep.sweepId");
  }
  std::shared_ptr<Job> job = it->second;
  v1::CancelSweepReply reply;
  reply.set_sweep_id(job->id);
  reply.set_done(static_cast<std::uint32_t>(job->done));
  reply.set_total(static_cast<std::uint32_t>(job->spec.points.size()));
  m.cancel_locked(*job);
  m.maybe_finish(*job);
  return reply;
}

void Sweeps::connection_closed(std::uint64_t owner) {
  Impl& m = *impl_;
  std::lock_guard lock(m.mu);
  std::vector<std::shared_ptr<Job>> owned;
  for (const auto& [id, j] : m.jobs) {
    if (j->owner == owner) owned.push_back(j);
  }
  for (auto& job : owned) {
    spdlog::info("sweep {} cancelled: connection {} closed", job->id, owner);
    m.cancel_locked(*job);
    m.maybe_finish(*job);
  }
}

}  // namespace biped::server
