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
#include <atomic>
#include <vector>

#include "biped/io/sweep.hpp"
#include "biped/orbit.hpp"
#include "biped/server/manager.hpp"
#include "runs/resolve.hpp"
#include "runs/wire.hpp"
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

// A gait analysis: one task on a sweep thread.
struct Analysis {
  std::string id;
  std::uint64_t owner = 0;
  Encoding encoding = Encoding::kJson;
  std::weak_ptr<SweepSink> sink;
  v1::AnalysisKind kind = v1::ANALYSIS_KIND_ORBIT;
  RunConfig config;
  OrbitOptions orbit;
  std::string param;
  double from = 0.0, to = 0.0;
  int steps = 20;
  std::atomic<bool> cancel{false};
  // guarded by Impl::mu
  std::uint32_t done = 0;
  std::uint32_t total = 1;
  bool running = false;
  Clock::time_point started;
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
  std::deque<std::shared_ptr<Analysis>> analyses_ready;      // queued, not yet started
  std::map<std::string, std::shared_ptr<Analysis>> analyses;  // unfinished
  std::uint64_t next_analysis_id = 1;
  bool analysis_turn = false;  // analyses and sweep points take turns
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
        cv.wait(lock, [this] { return stopping || !ready.empty() || !analyses_ready.empty(); });
        if (stopping) return;
        if (!analyses_ready.empty() && (ready.empty() || analysis_turn)) {
          analysis_turn = false;
          std::shared_ptr<Analysis> a = analyses_ready.front();
          analyses_ready.pop_front();
          a->running = true;
          lock.unlock();
          run_analysis(*a);
          continue;
        }
        analysis_turn = true;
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

  void send(const Analysis& a, const v1::ServerMessage& m) {
    if (auto sink = a.sink.lock()) sink->push_sweep(m, a.encoding);
  }

  // Computes an analysis on this thread, its progress sent as each orbit is found, then its
  // result.
  void run_analysis(Analysis& a) {
    v1::ServerMessage result_message;
    v1::AnalysisResult& result = *result_message.mutable_analysis_result();
    result.set_analysis_id(a.id);
    result.set_kind(a.kind);
    auto progress = [&](const Orbit& o, double value) {
      v1::ServerMessage m;
      v1::AnalysisProgress& p = *m.mutable_analysis_progress();
      p.set_analysis_id(a.id);
      to_proto(o, value, *p.mutable_orbit());
      std::lock_guard lock(mu);
      p.set_done(++a.done);
      p.set_total(a.total);
      send(a, m);
    };
    try {
      a.orbit.cancel = &a.cancel;
      if (a.kind == v1::ANALYSIS_KIND_ORBIT) {
        const Orbit o = find_orbit(model, a.config, a.orbit);
        if (o.why != "cancelled") progress(o, 0.0);
        to_proto(o, 0.0, *result.add_orbits());
        result.set_complete(o.converged);
        result.set_why(o.why);
      } else {
        ContinuationOptions opt;
        opt.orbit = a.orbit;
        opt.steps = a.steps;
        opt.on_point = [&](const BranchPoint& p) {
          progress(p.orbit, p.value);
          return !a.cancel.load(std::memory_order_relaxed);
        };
        const Branch b = continue_orbit(model, a.config, a.param, a.from, a.to, opt);
        for (const BranchPoint& p : b.points) to_proto(p.orbit, p.value, *result.add_orbits());
        for (const Bifurcation& f : b.bifurcations) to_proto(f, *result.add_bifurcations());
        result.set_complete(b.complete);
        result.set_why(b.why);
      }
    } catch (const std::exception& e) {
      result.set_error(e.what());
      spdlog::error("analysis {} failed: {}", a.id, e.what());
    }
    std::lock_guard lock(mu);
    finish_analysis(a, result_message);
  }

  // Sends an analysis's result and forgets it (mu held).
  void finish_analysis(Analysis& a, v1::ServerMessage& m) {
    v1::AnalysisResult& r = *m.mutable_analysis_result();
    r.set_analysis_id(a.id);
    r.set_kind(a.kind);
    r.set_cancelled(a.cancel.load());
    const double wall = seconds(Clock::now() - a.started);
    r.set_wall_s(wall);
    send(a, m);
    spdlog::info("analysis {} {}: {} orbits in {:.3f} s", a.id,
                 r.cancelled() ? "cancelled" : (r.error().empty() ? "finished" : "failed"), r.orbits_size(), wall);
    analyses.erase(a.id);
  }

  // Cancels an analysis (mu held): a queued one ends at once, a running one at its next
  // Newton iteration.
  void cancel_analysis_locked(const std::shared_ptr<Analysis>& a) {
    a->cancel.store(true);
    if (a->running) return;
    for (auto it = analyses_ready.begin(); it != analyses_ready.end();) {
      it = *it == a ? analyses_ready.erase(it) : it + 1;
    }
    v1::ServerMessage m;
    finish_analysis(*a, m);
  }

  // Sweeps and analyses this connection owns, and all of them (mu held).
  std::pair<std::uint32_t, std::size_t> counts(std::uint64_t owner) const {
    std::uint32_t owned = 0;
    for (const auto& [id, j] : jobs) owned += j->owner == owner ? 1 : 0;
    for (const auto& [id, a] : analyses) owned += a->owner == owner ? 1 : 0;
    return {owned, jobs.size() + analyses.size()};
  }

  void check_room(std::uint64_t owner) const {
    const auto [owned, all] = counts(owner);
    if (owned >= limits.max_sweeps_per_connection) {
      throw RequestError("too_many_sweeps", "this connection already runs " + std::to_string(owned) +
                                                " sweeps and analyses (max-sweeps-per-connection " +
                                                std::to_string(limits.max_sweeps_per_connection) + ")");
    }
    if (all >= limits.max_sweeps) {
      throw RequestError("too_many_sweeps", "the server runs " + std::to_string(all) +
                                                " sweeps and analyses (max-sweeps " + std::to_string(limits.max_sweeps) +
                                                ")");
    }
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
    m.analyses_ready.clear();
    for (auto& [id, a] : m.analyses) a->cancel.store(true);  // a running one stops at its next iteration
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
  m.check_room(owner);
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
  std::vector<std::shared_ptr<Analysis>> analyses;
  for (const auto& [id, a] : m.analyses) {
    if (a->owner == owner) analyses.push_back(a);
  }
  for (auto& a : analyses) {
    spdlog::info("analysis {} cancelled: connection {} closed", a->id, owner);
    m.cancel_analysis_locked(a);
  }
}

namespace {

std::uint32_t bounded(std::uint32_t value, std::uint32_t fallback, std::uint32_t max, const char* field) {
  if (value == 0) return fallback;
  if (value > max) {
    throw RequestError("out_of_range",
                       std::string(field) + ": at most " + std::to_string(max) + ", got " + std::to_string(value), field);
  }
  return value;
}

}  // namespace

v1::AnalysisStarted Sweeps::analyze(const v1::AnalyzeRequest& req, Encoding encoding, std::uint64_t owner,
                                    const std::weak_ptr<SweepSink>& sink) {
  Impl& m = *impl_;
  const v1::CreateRunRequest& run = req.run();
  const auto refuse = [](const std::string& field, const std::string& why) {
    throw RequestError("invalid_value", field + ": " + why, field);
  };
  if (run.pacing() != v1::PACING_UNSPECIFIED) refuse("analyze.run.pacing", "an analysis is not paced");
  if (run.speed() != 0.0) refuse("analyze.run.speed", "an analysis is not paced");
  if (!run.client_key().empty()) refuse("analyze.run.clientKey", "an analysis has no client key");
  if (run.start_paused()) refuse("analyze.run.startPaused", "an analysis is not a run");
  if (!run.fork_of().empty()) refuse("analyze.run.forkOf", "an analysis starts from its configuration, not a run");
  if (run.has_duration_s()) refuse("analyze.run.durationS", "an orbit is of fixed parameters: it has no duration");
  auto a = std::make_shared<Analysis>();
  a->config = resolve(run, *m.model, "analyze.run").config;
  if (req.kind() != v1::ANALYSIS_KIND_ORBIT && req.kind() != v1::ANALYSIS_KIND_CONTINUATION) {
    refuse("analyze.kind", "ANALYSIS_KIND_ORBIT or ANALYSIS_KIND_CONTINUATION is required");
  }
  a->kind = req.kind();
  a->orbit.period = static_cast<int>(bounded(req.period(), 1, 16, "analyze.period"));
  if (req.has_warmup_steps()) {
    if (req.warmup_steps() > 10000) {
      throw RequestError("out_of_range", "analyze.warmupSteps: at most 10000, got " + std::to_string(req.warmup_steps()),
                         "analyze.warmupSteps");
    }
    a->orbit.warmup_steps = static_cast<int>(req.warmup_steps());
  }
  if (req.tolerance() != 0.0) {
    if (!(req.tolerance() >= 1e-14 && req.tolerance() <= 1.0)) {
      throw RequestError("out_of_range", "analyze.tolerance: a residual in [1e-14, 1] is required (0: 1e-9), got " +
                                             fmt::format("{}", req.tolerance()),
                         "analyze.tolerance");
    }
    a->orbit.tolerance = req.tolerance();
  }
  if (a->kind == v1::ANALYSIS_KIND_ORBIT) {
    if (!req.param().empty()) refuse("analyze.param", "only a continuation has a parameter");
    if (req.from() != 0.0 || req.to() != 0.0 || req.steps() != 0) {
      refuse(req.steps() != 0 ? "analyze.steps" : (req.from() != 0.0 ? "analyze.from" : "analyze.to"),
             "only a continuation has a range");
    }
  } else {
    if (req.param().empty()) refuse("analyze.param", "a continuation needs the parameter it follows");
    a->param = req.param();
    a->from = req.from();
    a->to = req.to();
    a->steps = static_cast<int>(bounded(req.steps(), 20, 1000, "analyze.steps"));
    try {
      check_continuation(*m.model, a->config, a->param, a->from, a->to, a->steps);
    } catch (const InvalidParameter& e) {
      const std::string field = e.field() == "from" ? "analyze.from" : "analyze.param";
      throw RequestError("invalid_parameter", e.what(), field);
    }
    a->total = static_cast<std::uint32_t>(a->steps) + 1;
  }
  a->owner = owner;
  a->encoding = encoding;
  a->sink = sink;
  a->started = Clock::now();
  v1::AnalysisStarted reply;
  std::lock_guard lock(m.mu);
  if (m.stopping) throw RequestError("invalid_state", "the server is shutting down", "");
  m.check_room(owner);
  a->id = std::to_string(m.next_analysis_id++);
  a->id.insert(0, 1, 'a');
  m.analyses[a->id] = a;
  m.analyses_ready.push_back(a);
  reply.set_analysis_id(a->id);
  reply.set_total(a->total);
  for (const StateVariable& v : apex_state_variables()) {
    v1::StateVariable* out = reply.add_state_variables();
    out->set_name(v.name);
    out->set_unit(v.unit);
    out->set_description(v.description);
  }
  spdlog::info("analysis {} started by connection {}: {}{}", a->id, owner,
               a->kind == v1::ANALYSIS_KIND_ORBIT ? "orbit" : "continuation in " + a->param,
               a->orbit.period > 1 ? fmt::format(", period {}", a->orbit.period) : "");
  m.cv.notify_all();
  return reply;
}

v1::CancelAnalysisReply Sweeps::cancel_analysis(const v1::CancelAnalysisRequest& req) {
  Impl& m = *impl_;
  std::lock_guard lock(m.mu);
  auto it = m.analyses.find(req.analysis_id());
  if (it == m.analyses.end()) {
    throw RequestError("unknown_analysis", "no running analysis '" + req.analysis_id() + "'",
                       "cancelAnalysis.analysisId");
  }
  std::shared_ptr<Analysis> a = it->second;
  v1::CancelAnalysisReply reply;
  reply.set_analysis_id(a->id);
  reply.set_done(a->done);
  reply.set_total(a->total);
  m.cancel_analysis_locked(a);
  return reply;
}

}  // namespace biped::server
