#include "biped/server/manager.hpp"

#include <utility>  // before Boost: Asio in C++20 needs std::exchange

#include <boost/asio/post.hpp>
#include <boost/asio/thread_pool.hpp>
#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <limits>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>
#include <unordered_map>
#include <vector>

#include "biped/io/run_record.hpp"
#include "biped/scenario.hpp"
#include "biped/simulation.hpp"
#include "thread_name.hpp"

namespace biped::server {
namespace {

using Clock = std::chrono::steady_clock;
constexpr double kTickSeconds = 1e-3;   // the 1 kHz grid every run advances on
constexpr long kMaxCatchUpTicks = 1000; // a late real-time run takes at most 1 s per turn
constexpr std::uint32_t kMaxSingleSteps = 60000;

double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

double unix_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// A live parameter change, applied after the run reached `tick`.
struct Change {
  long tick = 0;
  std::string key;
  bool is_text = false;
  std::string text;
  double number = 0.0;
};

struct Subscriber {
  std::uint64_t id = 0;
  std::weak_ptr<StreamSink> sink;
  Encoding encoding = Encoding::kJson;
  long every = 1;  // a frame every `every` ticks
};

struct Run {
  // fixed at creation
  std::string id;
  std::uint64_t owner = 0;  // 0: the server's own (demo) run
  bool demo = false;
  std::string scenario;
  RunConfig config;
  std::vector<ScheduledChange> schedule;
  v1::Pacing pacing = v1::PACING_REALTIME;
  double speed = 1.0;
  bool afap = false;
  std::string client_key;

  std::mutex mu;  // guards everything below
  std::unique_ptr<Simulation> sim;
  long tick = 0;
  std::vector<Change> changes;
  v1::RunStatus status = v1::RUN_STATUS_RUNNING;
  std::string outcome;
  Clock::time_point origin;  // wall time of tick 0 at the run's pace
  Clock::time_point ended_at;
  std::vector<Subscriber> subs;
  bool deleted = false;
  bool lag_logged = false;

  std::weak_ptr<Run> self;
  std::atomic<bool> scheduled{false};  // a service job is queued or running
  std::atomic<bool> paced_running{false};
};

bool ended(v1::RunStatus s) {
  return s == v1::RUN_STATUS_FINISHED || s == v1::RUN_STATUS_FALLEN || s == v1::RUN_STATUS_STOPPED;
}

v1::EventType event_type(EventType t) {
  switch (t) {
    case EventType::kTouchdown: return v1::EVENT_TYPE_TOUCHDOWN;
    case EventType::kLiftoff: return v1::EVENT_TYPE_LIFTOFF;
    case EventType::kStepComplete: return v1::EVENT_TYPE_STEP_COMPLETE;
    case EventType::kApex: return v1::EVENT_TYPE_APEX;
    case EventType::kScuff: return v1::EVENT_TYPE_SCUFF;
    case EventType::kFall: return v1::EVENT_TYPE_FALL;
    case EventType::kParamChange: return v1::EVENT_TYPE_PARAM_CHANGE;
    case EventType::kFinished: return v1::EVENT_TYPE_FINISHED;
  }
  return v1::EVENT_TYPE_UNSPECIFIED;
}

void to_proto(const StepMetrics& s, v1::StepMetrics& out) {
  out.set_index(s.index);
  out.set_leg(s.leg);
  out.set_t_touchdown(s.t_touchdown);
  out.set_vx_i(s.vx_i);
  out.set_vz_i(s.vz_i);
  out.set_theta_o(s.theta_o);
  out.set_l_o(s.l_o);
  out.set_stance_force(s.R);
  out.set_leg_extension(s.leg_extension);
  out.set_eta(s.eta);
  out.set_eri(s.eri);
  out.set_t_contact(s.t_contact);
  out.set_t_flight(s.t_flight);
  out.set_liftoff_angle(s.liftoff_angle);
  out.set_liftoff_length(s.liftoff_length);
  out.set_max_grf_leg_angle(s.max_grf_leg_angle);
  out.set_max_friction_ratio(s.max_friction_ratio);
  out.set_impulse_x(s.impulse_x);
  out.set_impulse_z(s.impulse_z);
  out.set_impact_loss(s.impact_loss);
  out.set_unloaded(s.unloaded);
}

void apply_change(Simulation& sim, const Change& c) {
  if (c.is_text) {
    sim.set_param(c.key, c.text);
  } else {
    sim.set_param(c.key, c.number);
  }
}

// Sets a configuration key from a ParamValue; `path` names the field in errors.
void set_from(RunConfig& config, const Model& model, const v1::ParamValue& p,
              const std::string& path) {
  if (p.key().empty()) throw RequestError("invalid_value", path + ".key: a parameter key is required", path + ".key");
  try {
    switch (p.value_case()) {
      case v1::ParamValue::kNumber: biped::set_param(config, model, p.key(), p.number()); break;
      case v1::ParamValue::kText: biped::set_param(config, model, p.key(), p.text()); break;
      default:
        throw RequestError("invalid_value", path + ": '" + p.key() + "' needs a number or a text value",
                           p.key());
    }
  } catch (const InvalidParameter& e) {
    throw RequestError("invalid_parameter", e.what(), e.field());
  }
}

}  // namespace

struct Manager::Impl {
  Impl(const Config& c, Metrics& m) : config(c), metrics(m), model(std::make_shared<const Model>()) {}

  const Config& config;
  Metrics& metrics;
  std::shared_ptr<const Model> model;
  std::unique_ptr<boost::asio::thread_pool> pool;
  std::thread pacer;
  std::mutex pacer_mu;
  std::condition_variable pacer_cv;
  bool stopping = false;

  mutable std::mutex table_mu;  // guards the maps below; taken before any Run::mu
  std::map<std::string, std::shared_ptr<Run>> runs;
  std::unordered_map<std::string, std::string> client_keys;
  std::uint64_t next_run = 1;
  std::string demo_id;
  std::atomic<std::uint64_t> next_subscription{1};

  std::shared_ptr<Run> find(const std::string& id) const {
    std::lock_guard lock(table_mu);
    auto it = runs.find(id);
    if (it == runs.end()) {
      throw RequestError("unknown_run", "no run '" + id + "' (list them with listRuns)", "runId");
    }
    return it->second;
  }

  // ---- state changes (Run::mu held) ----

  void set_status(Run& r, v1::RunStatus s) {
    const bool was = r.status == v1::RUN_STATUS_RUNNING;
    const bool now = s == v1::RUN_STATUS_RUNNING;
    if (was != now) metrics.runs_active.fetch_add(now ? 1 : -1, std::memory_order_relaxed);
    if (!ended(r.status) && ended(s)) r.ended_at = Clock::now();
    r.status = s;
    r.paced_running.store(now && !r.afap);
  }

  void broadcast(Run& r, v1::Event& e) {
    e.set_run_id(r.id);
    for (size_t i = 0; i < r.subs.size();) {
      if (auto sink = r.subs[i].sink.lock()) {
        sink->push_event(r.subs[i].id, e);
        ++i;
      } else {
        r.subs.erase(r.subs.begin() + static_cast<long>(i));
        metrics.subscriptions.fetch_sub(1, std::memory_order_relaxed);
      }
    }
  }

  void broadcast_state(Run& r, v1::EventType type, const std::string& reason = "") {
    v1::Event e;
    e.set_type(type);
    e.set_sim_time(r.sim->state().t);
    e.set_reason(reason);
    broadcast(r, e);
  }

  std::shared_ptr<const std::string> body(Run& r, const Frame& f, Encoding enc) {
    return std::make_shared<const std::string>(encode_frame_body(f, r.id, enc));
  }

  // Frames due at the current tick, encoded at most once per encoding.
  void publish_frames(Run& r) {
    std::shared_ptr<const std::string> bodies[2];
    Frame frame;
    bool have_frame = false;
    for (size_t i = 0; i < r.subs.size();) {
      Subscriber& s = r.subs[i];
      if (r.tick % s.every != 0) {
        ++i;
        continue;
      }
      auto sink = s.sink.lock();
      if (!sink) {
        r.subs.erase(r.subs.begin() + static_cast<long>(i));
        metrics.subscriptions.fetch_sub(1, std::memory_order_relaxed);
        continue;
      }
      if (!have_frame) {
        frame = r.sim->frame();
        have_frame = true;
      }
      auto& b = bodies[s.encoding == Encoding::kBinary ? 1 : 0];
      if (!b) b = body(r, frame, s.encoding);
      sink->push_frame(s.id, b, static_cast<std::uint32_t>(r.tick / s.every));
      ++i;
    }
  }

  void push_snapshot(Run& r, const Subscriber& s) {
    if (auto sink = s.sink.lock()) {
      sink->push_frame(s.id, body(r, r.sim->frame(), s.encoding),
                       static_cast<std::uint32_t>(r.tick / s.every));
    }
  }

  void end_run_on_error(Run& r, const std::string& what) {
    r.outcome = "error: " + what;
    set_status(r, v1::RUN_STATUS_FALLEN);
    spdlog::error("run {} ended by an error at t={:.3f}: {}", r.id, r.sim->state().t, what);
    broadcast_state(r, v1::EVENT_TYPE_FALL, r.outcome);
  }

  // One tick of 1 ms: advance, forward events, publish due frames.
  void step_once(Run& r) {
    ++r.tick;
    try {
      r.sim->advance_to(static_cast<double>(r.tick) * kTickSeconds);
    } catch (const std::exception& e) {
      end_run_on_error(r, e.what());
      return;
    }
    // the frame at the end of the tick goes out before the tick's events, so that a reader
    // stopping at a run's last event (finished, fall) has seen its last frame
    publish_frames(r);
    for (const Event* e = r.sim->events_begin(); e != r.sim->events_end(); ++e) {
      if (e->type == EventType::kTouchdown) metrics.steps_total.fetch_add(1, std::memory_order_relaxed);
      if (r.subs.empty()) continue;
      v1::Event out;
      out.set_type(event_type(e->type));
      out.set_sim_time(e->t);
      out.set_leg(e->leg);
      if (e->type == EventType::kFall) out.set_reason(to_string(e->reason));
      if (e->type == EventType::kTouchdown || e->type == EventType::kLiftoff ||
          e->type == EventType::kStepComplete) {
        to_proto(e->step, *out.mutable_step());
      }
      if (e->type == EventType::kParamChange && e->key != nullptr) {
        out.set_key(e->key);
        out.set_value(e->value);
      }
      broadcast(r, out);
    }
    if (r.sim->done()) {
      const State& s = r.sim->state();
      if (s.fallen) {
        r.outcome = to_string(s.fall_reason);
        set_status(r, v1::RUN_STATUS_FALLEN);
        spdlog::info("run {} fell at t={:.3f} ({}) after {} steps", r.id, s.t, r.outcome,
                     r.sim->step_count());
        if (r.demo) {
          spdlog::info("run {} (demo) restarts", r.id);
          reset(r);
        }
      } else {
        set_status(r, v1::RUN_STATUS_FINISHED);
        spdlog::info("run {} finished at t={:.3f} after {} steps, mean speed {:.3f} m/s", r.id,
                     s.t, r.sim->step_count(), r.sim->mean_speed(10.0));
      }
    }
  }

  void reset(Run& r) {
    r.sim = std::make_unique<Simulation>(model, r.config, r.schedule);
    r.tick = 0;
    r.changes.clear();
    r.outcome.clear();
    r.origin = Clock::now();
    if (ended(r.status)) set_status(r, v1::RUN_STATUS_RUNNING);
    broadcast_state(r, v1::EVENT_TYPE_RESET);
    for (const Subscriber& s : r.subs) push_snapshot(r, s);
    kick(r);
  }

  // Queues an as-fast-as-possible run that is running and not queued yet.
  void kick(Run& r) {
    if (r.afap && r.status == v1::RUN_STATUS_RUNNING && !r.scheduled.exchange(true)) {
      post_service(r);
    }
  }

  void post_service(Run& r) {
    if (!pool || stopping_flag.load()) {
      r.scheduled = false;
      return;
    }
    boost::asio::post(*pool, [this, weak = r.self] {
      if (auto run = weak.lock()) service(*run);
    });
  }

  void service(Run& r) {
    thread_local const bool named = (name_this_thread("biped-worker"), true);
    (void)named;
    std::lock_guard lock(r.mu);
    if (r.deleted || r.status != v1::RUN_STATUS_RUNNING) {
      r.scheduled = false;
      return;
    }
    long target;
    if (r.afap) {
      target = r.tick + static_cast<long>(config.afap_chunk_ticks);
    } else {
      const Clock::time_point now = Clock::now();
      target = static_cast<long>(std::floor(seconds(now - r.origin) * r.speed / kTickSeconds));
      if (target - r.tick > kMaxCatchUpTicks) {
        // too far behind (an overloaded machine): keep the pace from here instead of racing
        target = r.tick + kMaxCatchUpTicks;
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
                       r.id, kMaxCatchUpTicks, r.sim->state().t,
                       metrics.pacer_lag_total.load(std::memory_order_relaxed));
        }
      }
    }
    const long start = r.tick;
    while (r.tick < target && r.status == v1::RUN_STATUS_RUNNING) step_once(r);
    metrics.sim_ticks_total.fetch_add(static_cast<std::uint64_t>(r.tick - start), std::memory_order_relaxed);
    if (r.afap && r.status == v1::RUN_STATUS_RUNNING) {
      post_service(r);
    } else {
      r.scheduled = false;
    }
  }

  std::atomic<bool> stopping_flag{false};
  std::atomic<std::int64_t> last_lag_log_ns{std::numeric_limits<std::int64_t>::min() / 2};

  void pace_loop() {
    const auto period = std::chrono::duration_cast<Clock::duration>(
        std::chrono::duration<double>(config.tick_ms * 1e-3));
    Clock::time_point next = Clock::now() + period;
    Clock::time_point next_sweep = Clock::now() + std::chrono::seconds(1);
    Clock::time_point last_rate_time = Clock::now();
    std::uint64_t last_ticks = metrics.sim_ticks_total.load(std::memory_order_relaxed);
    std::vector<std::shared_ptr<Run>> due;
    for (;;) {
      {
        std::unique_lock lock(pacer_mu);
        if (pacer_cv.wait_until(lock, next, [this] { return stopping; })) return;
      }
      const Clock::time_point now = Clock::now();
      next += period;
      if (next < now) next = now + period;
      due.clear();
      {
        std::lock_guard lock(table_mu);
        for (auto& [id, run] : runs) {
          if (run->paced_running.load(std::memory_order_relaxed) && !run->scheduled.exchange(true)) {
            due.push_back(run);
          }
        }
      }
      // one job per worker, each stepping its share of the due runs in turn: far fewer
      // hand-offs to the pool than a job per run
      const size_t jobs = std::min<size_t>(due.size(), config.workers);
      for (size_t j = 0; j < jobs; ++j) {
        auto share = std::make_shared<std::vector<std::shared_ptr<Run>>>();
        for (size_t i = j; i < due.size(); i += jobs) share->push_back(due[i]);
        boost::asio::post(*pool, [this, share] {
          for (auto& run : *share) service(*run);
        });
      }
      if (now >= next_sweep) {
        const std::uint64_t ticks = metrics.sim_ticks_total.load(std::memory_order_relaxed);
        metrics.sim_tick_rate.store(static_cast<double>(ticks - last_ticks) / seconds(now - last_rate_time),
                                    std::memory_order_relaxed);
        last_ticks = ticks;
        last_rate_time = now;
        next_sweep = now + std::chrono::seconds(1);
        sweep(now);
      }
    }
  }

  // Deletes ended runs past their retention.
  void sweep(Clock::time_point now) {
    std::vector<std::shared_ptr<Run>> expired;
    {
      std::lock_guard lock(table_mu);
      for (auto& [id, run] : runs) {
        std::lock_guard run_lock(run->mu);
        if (!run->demo && ended(run->status) &&
            seconds(now - run->ended_at) > config.limits.run_retention_s) {
          expired.push_back(run);
        }
      }
    }
    for (auto& run : expired) {
      spdlog::info("run {} expired after {:.0f} s of retention", run->id, config.limits.run_retention_s);
      remove(*run);
    }
  }

  void remove(Run& r) {
    {
      std::lock_guard lock(table_mu);
      if (runs.erase(r.id) == 0) return;
      if (!r.client_key.empty()) client_keys.erase(r.client_key);
      metrics.runs.fetch_sub(1, std::memory_order_relaxed);
    }
    std::lock_guard lock(r.mu);
    set_status(r, ended(r.status) ? r.status : v1::RUN_STATUS_STOPPED);
    broadcast_state(r, v1::EVENT_TYPE_DELETED);
    metrics.subscriptions.fetch_sub(static_cast<std::int64_t>(r.subs.size()), std::memory_order_relaxed);
    r.subs.clear();
    r.deleted = true;
  }

  void info(Run& r, v1::RunInfo& out, bool with_params) const {
    out.set_run_id(r.id);
    out.set_scenario(r.scenario);
    out.set_status(r.status);
    const State& s = r.sim->state();
    out.set_sim_time(s.t);
    out.set_pacing(r.pacing);
    out.set_speed(r.speed);
    out.set_duration_s(r.config.duration);
    out.set_outcome(r.outcome);
    out.set_step_count(static_cast<std::uint32_t>(r.sim->step_count()));
    if (r.sim->last_step().index >= 0 && r.sim->step_count() > 0) {
      to_proto(r.sim->last_step(), *out.mutable_last_step());
    }
    out.set_mean_speed(r.sim->mean_speed(10.0));
    if (!r.afap) out.set_wall_start_unix_s(unix_now() - seconds(Clock::now() - r.origin));
    out.set_subscribers(static_cast<std::uint32_t>(r.subs.size()));
    if (with_params) {
      for (const ParamSpec& spec : param_specs()) {
        v1::ParamValue* p = out.add_params();
        p->set_key(spec.key);
        if (spec.kind == ParamKind::kChoice) {
          p->set_text(get_param_text(r.sim->config(), spec.key));
        } else {
          p->set_number(get_param(r.sim->config(), spec.key));
        }
      }
    }
  }

  v1::RunInfo info(Run& r, bool with_params) const {
    v1::RunInfo out;
    info(r, out, with_params);
    return out;
  }

  std::shared_ptr<Run> make_run(const v1::CreateRunRequest& req, std::uint64_t owner) {
    auto run = std::make_shared<Run>();
    run->self = run;
    const std::string scenario_name = req.scenario().empty() ? "steady" : req.scenario();
    const Scenario* sc = nullptr;
    try {
      sc = &find_scenario(scenario_name);
    } catch (const InvalidParameter& e) {
      throw RequestError("unknown_scenario", e.what(), "createRun.scenario");
    }
    run->scenario = sc->name;
    run->config = sc->config;
    for (int i = 0; i < req.params_size(); ++i) {
      set_from(run->config, *model, req.params(i), "createRun.params[" + std::to_string(i) + "]");
    }
    try {
      if (!req.integrator().empty()) biped::set_param(run->config, *model, "integrator", req.integrator());
      if (req.has_duration_s()) biped::set_param(run->config, *model, "duration", req.duration_s());
      validate(run->config, *model);
    } catch (const InvalidParameter& e) {
      throw RequestError("invalid_parameter", e.what(), e.field());
    }
    switch (req.pacing()) {
      case v1::PACING_UNSPECIFIED:
      case v1::PACING_REALTIME: run->pacing = v1::PACING_REALTIME; break;
      case v1::PACING_MULTIPLE:
        if (!(req.speed() > 0.0 && req.speed() <= config.limits.max_speed)) {
          std::ostringstream m;
          m << "createRun.speed: a multiple of real time in (0, " << config.limits.max_speed
            << "] is required for PACING_MULTIPLE, got " << req.speed();
          throw RequestError("out_of_range", m.str(), "createRun.speed");
        }
        run->pacing = v1::PACING_MULTIPLE;
        run->speed = req.speed();
        break;
      case v1::PACING_AS_FAST_AS_POSSIBLE:
        run->pacing = v1::PACING_AS_FAST_AS_POSSIBLE;
        run->afap = true;
        break;
      default:
        throw RequestError("invalid_value",
                           "createRun.pacing: unknown value " + std::to_string(req.pacing()),
                           "createRun.pacing");
    }
    if (run->pacing == v1::PACING_REALTIME && req.speed() != 0.0 && req.speed() != 1.0) {
      throw RequestError("invalid_value",
                         "createRun.speed: only PACING_MULTIPLE takes a speed (use it for xN)",
                         "createRun.speed");
    }
    run->schedule = scenario_schedule(*sc, run->config);
    try {
      run->sim = std::make_unique<Simulation>(model, run->config, run->schedule);
    } catch (const InvalidParameter& e) {
      throw RequestError("invalid_parameter", e.what(), e.field());
    }
    run->owner = owner;
    run->client_key = req.client_key();
    run->origin = Clock::now();
    run->status = req.start_paused() ? v1::RUN_STATUS_PAUSED : v1::RUN_STATUS_RUNNING;
    run->paced_running = run->status == v1::RUN_STATUS_RUNNING && !run->afap;
    return run;
  }

  // Makes room at the server limit by forgetting the oldest ended run (table_mu held).
  bool evict_one() {
    std::shared_ptr<Run> oldest;
    Clock::time_point oldest_end = Clock::time_point::max();
    for (auto& [id, run] : runs) {
      std::lock_guard lock(run->mu);
      if (!run->demo && ended(run->status) && run->ended_at < oldest_end) {
        oldest = run;
        oldest_end = run->ended_at;
      }
    }
    if (!oldest) return false;
    runs.erase(oldest->id);
    if (!oldest->client_key.empty()) client_keys.erase(oldest->client_key);
    metrics.runs.fetch_sub(1, std::memory_order_relaxed);
    std::lock_guard lock(oldest->mu);
    broadcast_state(*oldest, v1::EVENT_TYPE_DELETED);
    metrics.subscriptions.fetch_sub(static_cast<std::int64_t>(oldest->subs.size()), std::memory_order_relaxed);
    oldest->subs.clear();
    oldest->deleted = true;
    spdlog::info("run {} forgotten to make room (max-runs {})", oldest->id, config.limits.max_runs);
    return true;
  }
};

Manager::Manager(const Config& config, Metrics& metrics)
    : impl_(std::make_unique<Impl>(config, metrics)) {}

Manager::~Manager() { stop(); }

void Manager::start() {
  Impl& m = *impl_;
  m.pool = std::make_unique<boost::asio::thread_pool>(m.config.workers);
  m.pacer = std::thread([&m] {
    name_this_thread("biped-pacer");
    m.pace_loop();
  });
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
    m.demo_id = reply.run().run_id();
    std::lock_guard lock(m.table_mu);
    m.runs[m.demo_id]->demo = true;
  }
  spdlog::info("manager started: {} workers, pacer {} ms", m.config.workers, m.config.tick_ms);
}

void Manager::stop() {
  Impl& m = *impl_;
  {
    std::lock_guard lock(m.pacer_mu);
    if (m.stopping) return;
    m.stopping = true;
  }
  m.stopping_flag = true;
  m.pacer_cv.notify_all();
  if (m.pacer.joinable()) m.pacer.join();
  if (m.pool) {
    m.pool->stop();
    m.pool->join();
  }
}

v1::CreateRunReply Manager::create_run(const v1::CreateRunRequest& req, std::uint64_t owner) {
  Impl& m = *impl_;
  v1::CreateRunReply reply;
  if (!req.client_key().empty()) {
    std::shared_ptr<Run> existing;
    {
      std::lock_guard lock(m.table_mu);
      auto it = m.client_keys.find(req.client_key());
      if (it != m.client_keys.end()) existing = m.runs.at(it->second);
    }
    if (existing) {
      std::lock_guard lock(existing->mu);
      m.info(*existing, *reply.mutable_run(), true);
      reply.set_existing(true);
      return reply;
    }
  }
  std::shared_ptr<Run> run = m.make_run(req, owner);
  {
    std::lock_guard lock(m.table_mu);
    if (!req.client_key().empty() && m.client_keys.count(req.client_key()) != 0) {
      // the same key won a race a moment ago
      auto& existing = m.runs.at(m.client_keys[req.client_key()]);
      std::lock_guard run_lock(existing->mu);
      m.info(*existing, *reply.mutable_run(), true);
      reply.set_existing(true);
      return reply;
    }
    if (owner != 0) {
      std::uint32_t owned = 0;
      for (auto& [id, r] : m.runs) {
        if (r->owner != owner) continue;
        std::lock_guard run_lock(r->mu);
        if (!ended(r->status)) ++owned;
      }
      if (owned >= m.config.limits.max_runs_per_connection) {
        throw RequestError("too_many_runs",
                           "this connection already has " + std::to_string(owned) +
                               " unfinished runs (max-runs-per-connection " +
                               std::to_string(m.config.limits.max_runs_per_connection) + ")");
      }
    }
    if (m.runs.size() >= m.config.limits.max_runs && !m.evict_one()) {
      throw RequestError("server_full", "the server holds " + std::to_string(m.runs.size()) +
                                            " runs (max-runs " +
                                            std::to_string(m.config.limits.max_runs) + ")");
    }
    run->id = "r" + std::to_string(m.next_run++);
    m.runs[run->id] = run;
    if (!run->client_key.empty()) m.client_keys[run->client_key] = run->id;
    m.metrics.runs.fetch_add(1, std::memory_order_relaxed);
    m.metrics.runs_created_total.fetch_add(1, std::memory_order_relaxed);
  }
  std::lock_guard lock(run->mu);
  if (run->status == v1::RUN_STATUS_RUNNING) m.metrics.runs_active.fetch_add(1, std::memory_order_relaxed);
  spdlog::info("run {} created by connection {}: scenario {}, {} overrides, duration {} s, pacing {} x{}",
               run->id, owner, run->scenario, req.params_size(), run->config.duration,
               v1::Pacing_Name(run->pacing), run->speed);
  m.info(*run, *reply.mutable_run(), true);
  m.kick(*run);
  return reply;
}

v1::ListRunsReply Manager::list_runs() const {
  const Impl& m = *impl_;
  v1::ListRunsReply reply;
  std::lock_guard lock(m.table_mu);
  for (auto& [id, run] : m.runs) {
    std::lock_guard run_lock(run->mu);
    m.info(*run, *reply.add_runs(), false);
  }
  return reply;
}

v1::RunInfo Manager::get_run(const std::string& run_id) const {
  auto run = impl_->find(run_id);
  std::lock_guard lock(run->mu);
  return impl_->info(*run, true);
}

v1::RunInfo Manager::control(const v1::ControlRunRequest& req) {
  Impl& m = *impl_;
  auto run = m.find(req.run_id());
  if (req.action() == v1::CONTROL_ACTION_DELETE) {
    if (run->demo) throw RequestError("invalid_state", "the demo run cannot be deleted", "controlRun.action");
    v1::RunInfo last;
    {
      std::lock_guard lock(run->mu);
      last = m.info(*run, false);
    }
    m.remove(*run);
    spdlog::info("run {} deleted", run->id);
    return last;
  }
  std::lock_guard lock(run->mu);
  Run& r = *run;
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
                                    static_cast<double>(r.tick) * kTickSeconds / r.speed));
      m.set_status(r, v1::RUN_STATUS_RUNNING);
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
      // step_once ends the run when it falls or finishes; keep going only while paused
      m.set_status(r, v1::RUN_STATUS_RUNNING);
      r.paced_running = false;
      const long start = r.tick;
      for (std::uint32_t i = 0; i < n && r.status == v1::RUN_STATUS_RUNNING; ++i) m.step_once(r);
      m.metrics.sim_ticks_total.fetch_add(static_cast<std::uint64_t>(r.tick - start), std::memory_order_relaxed);
      if (r.status == v1::RUN_STATUS_RUNNING) m.set_status(r, v1::RUN_STATUS_PAUSED);
      break;
    }
    case v1::CONTROL_ACTION_RESET:
      m.reset(r);
      spdlog::info("run {} reset", r.id);
      break;
    case v1::CONTROL_ACTION_STOP:
      if (ended(r.status)) refuse("stop");
      m.set_status(r, v1::RUN_STATUS_STOPPED);
      m.broadcast_state(r, v1::EVENT_TYPE_STOPPED, "stopped by a client");
      spdlog::info("run {} stopped at t={:.3f}", r.id, r.sim->state().t);
      break;
    default:
      throw RequestError("invalid_value",
                         "controlRun.action: one of PAUSE, RESUME, STEP, RESET, STOP, DELETE is required",
                         "controlRun.action");
  }
  return m.info(r, false);
}

v1::SetParamsReply Manager::set_params(const v1::SetParamsRequest& req) {
  Impl& m = *impl_;
  if (req.params_size() == 0) {
    throw RequestError("invalid_value", "setParams.params: at least one parameter is required",
                       "setParams.params");
  }
  auto run = m.find(req.run_id());
  std::lock_guard lock(run->mu);
  Run& r = *run;
  if (ended(r.status)) {
    throw RequestError("invalid_state", "run " + r.id + " is " + v1::RunStatus_Name(r.status) +
                                            ": its parameters can no longer change", "runId");
  }
  if (r.changes.size() + static_cast<size_t>(req.params_size()) > m.config.limits.max_param_changes_per_run) {
    throw RequestError("too_many_changes", "run " + r.id + " has logged " + std::to_string(r.changes.size()) +
                                               " live changes (max-param-changes-per-run " +
                                               std::to_string(m.config.limits.max_param_changes_per_run) +
                                               "); reset it or create a new run");
  }
  // check every change on a copy first: all apply, or none
  RunConfig trial = r.sim->config();
  std::vector<Change> changes;
  for (int i = 0; i < req.params_size(); ++i) {
    const v1::ParamValue& p = req.params(i);
    const std::string path = "setParams.params[" + std::to_string(i) + "]";
    const ParamSpec* spec = find_param(p.key());
    if (spec != nullptr && !spec->live) {
      throw RequestError("not_live", p.key() + ": is fixed when a run starts and cannot change live",
                         p.key());
    }
    set_from(trial, *m.model, p, path);
    Change c;
    c.tick = r.tick;
    c.key = p.key();
    c.is_text = p.value_case() == v1::ParamValue::kText;
    c.text = p.text();
    c.number = p.number();
    changes.push_back(std::move(c));
  }
  try {
    validate(trial, *m.model);
  } catch (const InvalidParameter& e) {
    throw RequestError("invalid_parameter", e.what(), e.field());
  }
  v1::SetParamsReply reply;
  reply.set_run_id(r.id);
  double t = r.sim->state().t;
  for (const Change& c : changes) {
    try {
      apply_change(*r.sim, c);
    } catch (const InvalidParameter& e) {
      // cannot happen after the trial; keep the log consistent with what the run holds
      throw RequestError("invalid_parameter", e.what(), e.field());
    }
    r.changes.push_back(c);
    v1::ParamValue* p = reply.add_params();
    p->set_key(c.key);
    const ParamSpec* spec = find_param(c.key);
    if (spec && spec->kind == ParamKind::kChoice) {
      p->set_text(get_param_text(r.sim->config(), c.key));
    } else {
      p->set_number(get_param(r.sim->config(), c.key));
    }
    v1::Event e;
    e.set_type(v1::EVENT_TYPE_PARAM_CHANGE);
    e.set_sim_time(t);
    e.set_key(c.key);
    e.set_value(get_param(r.sim->config(), c.key));
    m.broadcast(r, e);
    spdlog::info("run {} param {} = {} at t={:.3f}", r.id, c.key, get_param_text(r.sim->config(), c.key), t);
  }
  reply.set_effective_sim_time(t);
  return reply;
}

v1::SubscribeReply Manager::subscribe(const v1::SubscribeRequest& req, Encoding encoding,
                                      std::uint64_t subscription,
                                      const std::weak_ptr<StreamSink>& sink) {
  Impl& m = *impl_;
  const double rate = req.max_rate_hz();
  if (!(rate > 0.0 && rate <= m.config.limits.max_rate_hz)) {
    std::ostringstream msg;
    msg << "subscribe.maxRateHz: frames per second in (0, " << m.config.limits.max_rate_hz
        << "] is required, got " << rate;
    throw RequestError("out_of_range", msg.str(), "subscribe.maxRateHz");
  }
  auto run = m.find(req.run_id());
  std::lock_guard lock(run->mu);
  Run& r = *run;
  if (r.subs.size() >= m.config.limits.max_subscribers_per_run) {
    throw RequestError("too_many_subscribers", "run " + r.id + " has " + std::to_string(r.subs.size()) +
                                                   " subscribers (max-subscribers-per-run " +
                                                   std::to_string(m.config.limits.max_subscribers_per_run) + ")");
  }
  Subscriber s;
  s.id = subscription;
  s.sink = sink;
  s.encoding = encoding;
  const double pace = r.afap ? 1.0 : r.speed;
  s.every = std::max(1L, std::lround(pace / (rate * kTickSeconds)));
  r.subs.push_back(s);
  m.metrics.subscriptions.fetch_add(1, std::memory_order_relaxed);
  v1::SubscribeReply reply;
  reply.set_subscription_id("s" + std::to_string(subscription));
  m.info(r, *reply.mutable_run(), true);
  reply.set_frame_interval_s(static_cast<double>(s.every) * kTickSeconds);
  m.push_snapshot(r, s);
  return reply;
}

void Manager::unsubscribe(const std::string& run_id, std::uint64_t subscription) {
  Impl& m = *impl_;
  std::shared_ptr<Run> run;
  {
    std::lock_guard lock(m.table_mu);
    auto it = m.runs.find(run_id);
    if (it == m.runs.end()) return;
    run = it->second;
  }
  std::lock_guard lock(run->mu);
  for (auto it = run->subs.begin(); it != run->subs.end(); ++it) {
    if (it->id == subscription) {
      run->subs.erase(it);
      m.metrics.subscriptions.fetch_sub(1, std::memory_order_relaxed);
      return;
    }
  }
}

void Manager::connection_closed(std::uint64_t owner) {
  Impl& m = *impl_;
  std::vector<std::shared_ptr<Run>> owned;
  {
    std::lock_guard lock(m.table_mu);
    for (auto& [id, run] : m.runs) {
      if (run->owner == owner) owned.push_back(run);
    }
  }
  for (auto& run : owned) {
    std::lock_guard lock(run->mu);
    if (ended(run->status)) continue;
    m.set_status(*run, v1::RUN_STATUS_STOPPED);
    m.broadcast_state(*run, v1::EVENT_TYPE_STOPPED, "its connection closed");
    spdlog::info("run {} stopped at t={:.3f}: connection {} closed", run->id, run->sim->state().t, owner);
  }
}

void Manager::download(const std::string& run_id, DownloadKind kind,
                       std::function<void(Download)> done) {
  Impl& m = *impl_;
  auto run = m.find(run_id);
  // what defines the trajectory so far: the request, the change log and the tick reached
  struct Replay {
    RunConfig config;
    std::vector<ScheduledChange> schedule;
    std::vector<Change> changes;
    long end_tick = 0;
    std::string scenario;
  };
  auto replay = std::make_shared<Replay>();
  {
    std::lock_guard lock(run->mu);
    replay->config = run->config;
    replay->schedule = run->schedule;
    replay->changes = run->changes;
    replay->end_tick = run->tick;
    replay->scenario = run->scenario;
  }
  if (replay->end_tick + 1 > static_cast<long>(m.config.limits.max_csv_rows)) {
    done({413, "text/plain", "the run has " + std::to_string(replay->end_tick + 1) +
                                 " ticks to replay, more than max-csv-rows " +
                                 std::to_string(m.config.limits.max_csv_rows) + "\n"});
    return;
  }
  auto model = m.model;
  boost::asio::post(*m.pool, [replay, model, kind, done = std::move(done)] {
    Download out;
    try {
      Simulation sim(model, replay->config, replay->schedule);
      io::StepLog log;
      std::string csv;
      const bool want_csv = kind == DownloadKind::kTrajectoryCsv;
      if (want_csv) {
        csv.reserve(static_cast<size_t>(replay->end_tick + 2) * 200);
        csv += io::csv_header();
        csv += '\n';
      }
      size_t next = 0;
      for (long k = 0;; ++k) {
        if (want_csv) {
          csv += io::csv_row(sim.frame(), sim.state().memory.lead_leg);
          csv += '\n';
        }
        if (k >= replay->end_tick) break;
        while (next < replay->changes.size() && replay->changes[next].tick == k) {
          apply_change(sim, replay->changes[next++]);
        }
        sim.advance_to(static_cast<double>(k + 1) * kTickSeconds);
        log.collect(sim);
      }
      if (want_csv) {
        out.content_type = "text/csv";
        out.body = std::move(csv);
      } else {
        out.content_type = "application/json";
        out.body = io::summary_json(sim, log.steps(), replay->scenario).dump(2) + "\n";
      }
    } catch (const std::exception& e) {
      out.status = 500;
      out.content_type = "text/plain";
      out.body = std::string("replay failed: ") + e.what() + "\n";
    }
    done(std::move(out));
  });
}

std::string Manager::demo_run_id() const { return impl_->demo_id; }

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
  for (const Scenario& s : scenarios()) {
    v1::ScenarioInfo* si = out.add_scenarios();
    si->set_name(s.name);
    si->set_description(s.description);
    si->set_duration_s(s.config.duration);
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
  out.set_demo_run_id(impl_->demo_id);
}

}  // namespace biped::server
