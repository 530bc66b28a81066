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
#include "biped/simulation.hpp"
#include "thread_name.hpp"
#include "thread_priority.hpp"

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

// Runs stepped in one hand-over batch: about 0.2 ms of stepping at 10 ticks a run.
constexpr size_t kRunsPerHandOver = 32;

struct DeferredFlush {
  void* key;
  void (*flush)(void*);
};
thread_local int hand_over_depth = 0;
thread_local std::vector<DeferredFlush> hand_over_flushes;

// A live parameter change, applied after the run reached `tick` (at simulated time `t`).
using Change = recording::RecordedChange;

struct Subscriber {
  std::uint64_t id = 0;
  std::weak_ptr<StreamSink> sink;
  Encoding encoding = Encoding::kJson;
  long every = 1;  // a frame every `every` ticks
  // A subscriber at kHeldEventsMinRateHz or more gets the step events (touchdown, liftoff, step
  // complete, apex, scuff) with its next frame, in the same write, instead of one write each:
  // they wait at most one frame interval. Every other event sends them at once, ahead of it.
  bool holds_events = false;
  std::vector<v1::Event> held;
};

constexpr double kHeldEventsMinRateHz = 20.0;

bool rides_with_next_frame(v1::EventType t) {
  return t == v1::EVENT_TYPE_TOUCHDOWN || t == v1::EVENT_TYPE_LIFTOFF || t == v1::EVENT_TYPE_STEP_COMPLETE ||
         t == v1::EVENT_TYPE_APEX || t == v1::EVENT_TYPE_SCUFF;
}


// A STEP request's ticks still to run on a worker, and who to tell when they have.
struct StepJob {
  long remaining = 0;
  std::function<void(v1::RunInfo)> done;
};

struct LiveRun {
  // fixed at creation
  std::string id;
  std::uint64_t owner = 0;  // 0: the server's own (demo) run
  bool demo = false;
  v1::Pacing pacing = v1::PACING_REALTIME;
  double speed = 1.0;
  bool afap = false;
  std::string client_key;

  std::mutex mu;  // guards everything below
  // the run itself: its spec, tick, change log and step log
  std::unique_ptr<biped::Run> driver;
  std::deque<StepJob> step_jobs;  // a paused run's STEP requests, oldest first
  v1::RunStatus status = v1::RUN_STATUS_RUNNING;
  std::string outcome;
  Clock::time_point origin;  // wall time of tick 0 at the run's pace
  Clock::time_point ended_at;
  std::vector<Subscriber> subs;
  bool deleted = false;
  bool lag_logged = false;
  // the run's recording in --data-dir (kept after the run ends: a reset appends to it)
  std::unique_ptr<recording::Writer> rec;
  std::filesystem::path file;  // empty: not recorded

  const Simulation& sim() const { return driver->sim(); }
  long tick() const { return driver->tick_index(); }
  const RunSpec& spec() const { return driver->spec(); }

  std::weak_ptr<LiveRun> self;
  std::atomic<bool> scheduled{false};  // a service job is queued or running
  std::atomic<bool> paced_running{false};
};

bool ended(v1::RunStatus s) {
  return s == v1::RUN_STATUS_FINISHED || s == v1::RUN_STATUS_FALLEN || s == v1::RUN_STATUS_STOPPED ||
         s == v1::RUN_STATUS_INTERRUPTED;
}

// A run recorded by an earlier server (or one of this server's recorded runs after its
// retention): listed and downloadable from its file, no longer in memory.
struct ArchivedRun {
  v1::RunInfo info;  // with params
  std::filesystem::path file;
  long end_tick = 0;   // the tick the run reached (its last row, or its end record's)
};

// A streamed download's body leaves in pieces of about this size.
constexpr std::size_t kDownloadPieceBytes = 256 * 1024;

// Niceness added to a download thread where SCHED_IDLE is refused (as for sweep threads).
constexpr int kDownloadNice = 10;

// Outcome of a recorded run whose file has no end record: the server never closed it.
constexpr const char* kCrashOutcome = "server_crashed";
// Outcome of a run that was still going when its server shut down cleanly.
constexpr const char* kShutdownOutcome = "server_shutdown";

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

// A core event as the wire carries it (run id, subscription and missed are the caller's).
void to_proto(const Event& e, v1::Event& out) {
  out.set_type(event_type(e.type));
  out.set_sim_time(e.t);
  out.set_leg(e.leg);
  if (e.type == EventType::kFall) out.set_reason(to_string(e.reason));
  if (e.type == EventType::kTouchdown || e.type == EventType::kLiftoff ||
      e.type == EventType::kStepComplete) {
    to_proto(e.step, *out.mutable_step());
  }
  if (e.type == EventType::kParamChange && e.key != nullptr) {
    out.set_key(e.key);
    out.set_value(e.value);
  }
}

// Replays a run up to `end_tick` from its spec and change log; `on_tick` sees the run at every
// tick 0..end_tick and may stop the replay by returning false.
template <typename OnTick>
void replay(biped::Run& run, long end_tick, OnTick&& on_tick) {
  for (;;) {
    if (!on_tick(run.tick_index(), static_cast<const biped::Run&>(run))) return;
    if (run.tick_index() >= end_tick || !run.tick()) return;
  }
}

// A request's parameter value as the run driver takes it; `path` names the field in errors.
ParamSetting setting_of(const v1::ParamValue& p, const std::string& path) {
  if (p.key().empty()) throw RequestError("invalid_value", path + ".key: a parameter key is required", path + ".key");
  switch (p.value_case()) {
    case v1::ParamValue::kNumber: return {p.key(), false, "", p.number()};
    case v1::ParamValue::kText: return {p.key(), true, p.text(), 0.0};
    default:
      throw RequestError("invalid_value", path + ": '" + p.key() + "' needs a number or a text value", p.key());
  }
}

// Sets a configuration key from a ParamValue; `path` names the field in errors.
void set_from(RunConfig& config, const Model& model, const v1::ParamValue& p,
              const std::string& path) {
  const ParamSetting v = setting_of(p, path);
  try {
    if (v.is_text) {
      biped::set_param(config, model, v.key, std::string_view(v.text));
    } else {
      biped::set_param(config, model, v.key, v.number);
    }
  } catch (const InvalidParameter& e) {
    throw RequestError("invalid_parameter", e.what(), e.field());
  }
}

// What a creation request resolves to: its scenario, configuration and schedule.
struct Resolved {
  const Scenario* scenario = nullptr;
  RunConfig config;
  std::vector<ScheduledChange> schedule;
  RunSpec spec() const { return {scenario->name, config, schedule}; }
};

Resolved resolve(const v1::CreateRunRequest& req, const Model& model) {
  Resolved out;
  const std::string scenario_name = req.scenario().empty() ? "steady" : req.scenario();
  try {
    out.scenario = &find_scenario(scenario_name);
  } catch (const InvalidParameter& e) {
    throw RequestError("unknown_scenario", e.what(), "createRun.scenario");
  }
  out.config = out.scenario->config;
  for (int i = 0; i < req.params_size(); ++i) {
    set_from(out.config, model, req.params(i), "createRun.params[" + std::to_string(i) + "]");
  }
  try {
    if (!req.integrator().empty()) biped::set_param(out.config, model, "integrator", req.integrator());
    if (req.has_duration_s()) biped::set_param(out.config, model, "duration", req.duration_s());
    validate(out.config, model);
  } catch (const InvalidParameter& e) {
    throw RequestError("invalid_parameter", e.what(), e.field());
  }
  out.schedule = scenario_schedule(*out.scenario, out.config);
  return out;
}

// Every parameter's value in `config`, as RunInfo lists them.
void add_params(const RunConfig& config, v1::RunInfo& out) {
  for (const ParamSpec& spec : param_specs()) {
    v1::ParamValue* p = out.add_params();
    p->set_key(spec.key);
    if (spec.kind == ParamKind::kChoice) {
      p->set_text(get_param_text(config, spec.key));
    } else {
      p->set_number(get_param(config, spec.key));
    }
  }
}

std::string file_name(const std::string& run_id) {
  return run_id + std::string(recording::kExtension);
}

// The number of a run id "r<N>", or 0 when it is not one.
std::uint64_t run_number(const std::string& id) {
  if (id.size() < 2 || id[0] != 'r' || id.size() > 20) return 0;
  std::uint64_t n = 0;
  for (size_t i = 1; i < id.size(); ++i) {
    if (id[i] < '0' || id[i] > '9') return 0;
    n = n * 10 + static_cast<std::uint64_t>(id[i] - '0');
  }
  return n;
}

}  // namespace

struct Manager::Impl {
  Impl(const Config& c, Metrics& m)
      : config(c), workers(resolved_workers(c.workers)), metrics(m), model(std::make_shared<const Model>()) {}
  ~Impl() {
    if (data_dir_lock >= 0) ::close(data_dir_lock);
  }

  const Config& config;
  // the simulation workers (config.workers, or one per core for 0)
  const unsigned workers;
  Metrics& metrics;
  std::shared_ptr<const Model> model;
  std::unique_ptr<boost::asio::thread_pool> pool;
  std::unique_ptr<boost::asio::thread_pool> downloads;  // see post_download
  std::thread pacer;
  std::mutex pacer_mu;
  std::condition_variable pacer_cv;
  bool stopping = false;

  mutable std::mutex table_mu;  // guards the maps below; taken before any LiveRun::mu
  std::map<std::string, std::shared_ptr<LiveRun>> runs;
  std::unordered_map<std::string, std::string> client_keys;
  // recorded runs no longer in memory: from earlier servers, or past their retention
  std::map<std::string, ArchivedRun> archive;
  std::uint64_t next_run = 1;
  std::string demo_id;
  std::atomic<std::uint64_t> next_subscription{1};
  std::filesystem::path data_dir;  // empty: nothing is recorded
  int data_dir_lock = -1;          // flock'ed: one server per data folder

  std::shared_ptr<LiveRun> find(const std::string& id) const {
    std::lock_guard lock(table_mu);
    auto it = runs.find(id);
    if (it == runs.end()) {
      if (auto a = archive.find(id); a != archive.end()) {
        throw RequestError("invalid_state",
                           "run " + id + " is " + v1::RunStatus_Name(a->second.info.status()) +
                               " and kept only as a recording: getRun, listRuns, its downloads and "
                               "controlRun DELETE apply",
                           "runId");
      }
      throw RequestError("unknown_run", "no run '" + id + "' (list them with listRuns)", "runId");
    }
    return it->second;
  }

  // ---- recording (LiveRun::mu held) ----

  void start_recording(LiveRun& r, const v1::CreateRunRequest& req) {
    nlohmann::json header = {
        {"format", recording::kFormat},
        {"run_id", r.id},
        {"created_unix_s", unix_now()},
        {"request", nlohmann::json::parse(encode(req, Encoding::kJson))},
        {"scenario", r.spec().scenario},
        {"pacing", v1::Pacing_Name(r.pacing)},
        {"speed", r.speed},
        {"duration_s", r.spec().config.duration},
        {"config", io::config_json(r.spec().config)},
    };
    const std::filesystem::path file = data_dir / file_name(r.id);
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

  static void delete_recording(const std::filesystem::path& file, const std::string& id) {
    std::error_code ec;
    std::filesystem::remove(file, ec);
    if (ec) spdlog::warn("run {}: cannot delete its recording {}: {}", id, file.string(), ec.message());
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

  // ---- recordings of earlier servers ----

  static std::string text_of(const nlohmann::json& j, const char* key) {
    const auto it = j.find(key);
    return it != j.end() && it->is_string() ? it->get<std::string>() : std::string();
  }
  static double number_of(const nlohmann::json& j, const char* key, double fallback) {
    const auto it = j.find(key);
    return it != j.end() && it->is_number() ? it->get<double>() : fallback;
  }
  static long end_tick_of(const recording::Recording& rec) {
    const long last_row = std::max(0L, rec.row_count - 1);
    if (!rec.end.is_object()) return last_row;
    const auto it = rec.end.find("tick");
    return it != rec.end.end() && it->is_number_integer() ? it->get<long>() : last_row;
  }
  static bool request_of(const nlohmann::json& header, v1::CreateRunRequest& out) {
    const auto it = header.find("request");
    return it != header.end() && it->is_object() && decode(it->dump(), Encoding::kJson, out);
  }

  // The parameters a recorded run ended with: its end record's, or (cut short) its request's
  // with the scheduled and live changes up to where the recording stops.
  bool recorded_config(const recording::Recording& rec, double t_end, RunConfig& out) const {
    v1::CreateRunRequest req;
    if (!request_of(rec.header, req)) return false;
    Resolved resolved;
    try {
      resolved = resolve(req, *model);
    } catch (const RequestError&) {
      return false;
    }
    out = resolved.config;
    const auto set = [&](const std::string& key, const nlohmann::json& v) {
      try {
        if (v.is_string()) biped::set_param(out, *model, key, v.get<std::string>());
        if (v.is_number()) biped::set_param(out, *model, key, v.get<double>());
      } catch (const InvalidParameter&) {
        // a key this build no longer knows: the request's value stays
      }
    };
    if (const auto cfg = rec.end.is_object() ? rec.end.find("config") : rec.end.end();
        rec.end.is_object() && cfg != rec.end.end() && cfg->is_object()) {
      for (const auto& [key, v] : cfg->items()) set(key, v);
      return true;
    }
    struct Timed {
      double t;
      std::string key;
      nlohmann::json value;
    };
    std::vector<Timed> timed;
    for (const ScheduledChange& c : resolved.schedule) {
      if (c.t <= t_end) timed.push_back({c.t, c.key, c.value});
    }
    for (const Change& c : rec.changes) {
      timed.push_back({c.t, c.key, c.is_text ? nlohmann::json(c.text) : nlohmann::json(c.number)});
    }
    std::stable_sort(timed.begin(), timed.end(), [](const Timed& a, const Timed& b) { return a.t < b.t; });
    for (const Timed& c : timed) set(c.key, c.value);
    return true;
  }

  ArchivedRun from_recording(const std::string& id, const std::filesystem::path& file,
                             const recording::Recording& rec) const {
    ArchivedRun a;
    a.file = file;
    a.end_tick = end_tick_of(rec);
    v1::RunInfo& out = a.info;
    const nlohmann::json& h = rec.header;
    out.set_run_id(id);
    out.set_scenario(text_of(h, "scenario"));
    v1::Pacing pacing = v1::PACING_REALTIME;
    v1::Pacing_Parse(text_of(h, "pacing"), &pacing);
    out.set_pacing(pacing);
    out.set_speed(number_of(h, "speed", 1.0));
    out.set_duration_s(number_of(h, "duration_s", 0.0));
    if (pacing != v1::PACING_AS_FAST_AS_POSSIBLE) out.set_wall_start_unix_s(number_of(h, "created_unix_s", 0.0));
    const bool has_end = rec.end.is_object();
    v1::RunStatus status = v1::RUN_STATUS_INTERRUPTED;
    if (has_end && !v1::RunStatus_Parse(text_of(rec.end, "status"), &status)) {
      status = v1::RUN_STATUS_INTERRUPTED;
    }
    out.set_status(status);
    out.set_outcome(has_end ? text_of(rec.end, "outcome")
                            : (rec.damage.empty() ? kCrashOutcome : "recording_damaged"));
    const double t_rows = rec.last_row ? rec.last_row->t() : 0.0;
    const double t_end = has_end ? number_of(rec.end, "t", t_rows) : t_rows;
    out.set_sim_time(t_end);
    out.set_step_count(has_end ? static_cast<std::uint32_t>(number_of(rec.end, "step_count", rec.step_count))
                               : rec.step_count);
    if (has_end && rec.end.contains("last_step")) {
      to_proto(recording::step_from_json(rec.end["last_step"]), *out.mutable_last_step());
    } else if (rec.last_step) {
      to_proto(*rec.last_step, *out.mutable_last_step());
    }
    out.set_mean_speed(has_end ? number_of(rec.end, "mean_speed", rec.mean_speed) : rec.mean_speed);
    out.set_recorded(true);
    if (!rec.damage.empty()) out.set_damage(file.filename().string() + ": " + rec.damage);
    RunConfig final_config;
    if (recorded_config(rec, t_end, final_config)) {
      add_params(final_config, out);
    } else {
      spdlog::warn("recording {}: its request cannot be resolved by this build; run {} is listed "
                   "without parameters and its summary cannot be replayed", file.string(), id);
    }
    return a;
  }

  // Lists the recordings in data_dir; new run ids start after the highest one found.
  void load_archive() {
    const auto started = Clock::now();
    std::error_code ec;
    std::filesystem::create_directories(data_dir, ec);
    if (ec) throw std::runtime_error("--data-dir " + data_dir.string() + ": " + ec.message());
    // two servers on one folder would hand out the same run ids
    const std::filesystem::path lock_file = data_dir / ".lock";
    data_dir_lock = ::open(lock_file.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (data_dir_lock < 0) {
      throw std::runtime_error("--data-dir " + data_dir.string() + ": cannot open " + lock_file.string() +
                               ": " + std::strerror(errno));
    }
    if (::flock(data_dir_lock, LOCK_EX | LOCK_NB) != 0) {
      throw std::runtime_error("--data-dir " + data_dir.string() + " is in use by another biped-server");
    }
    std::vector<std::filesystem::path> files;
    for (std::filesystem::directory_iterator it(data_dir, ec), end; !ec && it != end; it.increment(ec)) {
      if (it->path().extension() == recording::kExtension) files.push_back(it->path());
    }
    if (ec) throw std::runtime_error("--data-dir " + data_dir.string() + ": cannot list it: " + ec.message());
    std::sort(files.begin(), files.end());
    size_t damaged = 0, skipped = 0;
    for (const auto& file : files) {
      const std::string id = file.stem().string();
      const std::uint64_t number = run_number(id);
      if (number == 0) {
        spdlog::warn("recording {}: not named after a run id (r<N>{}): ignored", file.string(),
                     recording::kExtension);
        ++skipped;
        continue;
      }
      next_run = std::max(next_run, number + 1);
      const recording::Recording rec = recording::read(file, false);
      if (rec.header.is_null()) {
        spdlog::warn("recording {}: skipped, no header could be read: {}", file.string(), rec.damage);
        ++skipped;
        continue;
      }
      if (text_of(rec.header, "run_id") != id) {
        spdlog::warn("recording {}: skipped, its header names run '{}'", file.string(),
                     text_of(rec.header, "run_id"));
        ++skipped;
        continue;
      }
      if (!rec.damage.empty()) {
        ++damaged;
        spdlog::warn("recording {}: damaged: {}; run {} keeps the {} records before it ({} rows, t={:.3f})",
                     file.string(), rec.damage, id, rec.records, rec.row_count,
                     rec.last_row ? rec.last_row->t() : 0.0);
      }
      try {
        archive[id] = from_recording(id, file, rec);
      } catch (const std::exception& e) {
        spdlog::warn("recording {}: skipped: {}", file.string(), e.what());
        ++skipped;
      }
    }
    spdlog::info("data dir {}: {} recorded runs listed ({} damaged), {} files skipped, in {:.3f} s; "
                 "new runs start at r{}", data_dir.string(), archive.size(), damaged, skipped,
                 seconds(Clock::now() - started), next_run);
  }

  // Serves a download of an archived run from its file: the trajectory as recorded; the
  // summary by replaying the recorded request and changes, checked row by row against it.
  void download_archived(const std::string& id, const ArchivedRun& a, DownloadKind kind,
                         const std::shared_ptr<DownloadSink>& sink) {
    if (a.end_tick + 1 > static_cast<long>(config.limits.max_csv_rows)) {
      sink->complete({413, "text/plain", "the run has " + std::to_string(a.end_tick + 1) +
                                             " ticks, more than max-csv-rows " +
                                             std::to_string(config.limits.max_csv_rows) + "\n"});
      return;
    }
    post_download(sink, [this, id, file = a.file, kind](DownloadSink& out) {
      const recording::Recording rec = recording::read(file, true);
      if (rec.header.is_null()) {
        out.complete({500, "text/plain", "the recording of run " + id + " cannot be read: " + rec.damage + "\n"});
      } else if (kind == DownloadKind::kTrajectoryCsv) {
        out.begin("text/csv");
        std::string piece = io::csv_header() + "\n";
        bool open = true;
        for (const recording::Row& row : rec.rows) {
          piece += row.csv();
          piece += '\n';
          if (piece.size() >= kDownloadPieceBytes) {
            check_not_stopping();
            if (!(open = out.write(std::move(piece)))) break;
            piece.clear();
          }
        }
        if (open && !piece.empty()) open = out.write(std::move(piece));
        out.end(open);
      } else {
        int status = 500;
        std::string body = replayed_summary(id, rec, status);
        out.complete({status, status == 200 ? "application/json" : "text/plain", std::move(body)});
      }
    });
  }

  // A download's replay takes up to seconds of CPU (max-csv-rows ticks): it runs on the
  // download threads, below live runs in priority, never on the workers that pace them. At most
  // max-downloads are replaying or waiting; another is answered 503 at once.
  void post_download(const std::shared_ptr<DownloadSink>& sink, std::function<void(DownloadSink&)> make) {
    // metrics.downloads counts them (and admits them): replaying or waiting
    if (metrics.downloads.fetch_add(1) >= static_cast<std::int64_t>(config.limits.max_downloads)) {
      metrics.downloads.fetch_sub(1);
      metrics.downloads_refused_total.fetch_add(1, std::memory_order_relaxed);
      sink->complete({503, "text/plain", "too many downloads in progress (max-downloads " +
                                             std::to_string(config.limits.max_downloads) + "); try again later\n"});
      return;
    }
    boost::asio::post(*downloads, [this, sink, make = std::move(make)] {
      thread_local bool lowered = false;  // these threads run nothing but downloads
      if (!lowered) {
        name_this_thread("biped-download");
        lower_this_threads_priority("download", kDownloadNice);
        lowered = true;
      }
      // what the answer has become so far decides how a failure ends it
      class Tracked final : public DownloadSink {
       public:
        explicit Tracked(DownloadSink& to) : to_(to) {}
        void complete(Download whole) override {
          finished_ = true;
          to_.complete(std::move(whole));
        }
        void begin(std::string content_type) override {
          begun_ = true;
          to_.begin(std::move(content_type));
        }
        bool write(std::string piece) override { return to_.write(std::move(piece)); }
        void end(bool ok) override {
          finished_ = true;
          to_.end(ok);
        }
        void fail(int status, const std::string& text) {
          if (finished_) return;
          if (begun_) {
            end(false);  // the status line has gone: the answer can only break off
          } else {
            complete({status, "text/plain", text});
          }
        }

       private:
        DownloadSink& to_;
        bool begun_ = false, finished_ = false;
      };
      Tracked out(*sink);
      try {
        make(out);
      } catch (const DownloadAbandoned&) {
        out.fail(503, "the server is shutting down\n");
      } catch (const std::exception& e) {
        out.fail(500, std::string("replay failed: ") + e.what() + "\n");
      }
      metrics.downloads.fetch_sub(1);
    });
  }

  // Thrown by a download's replay when the server stops (not a std::exception: the replay's
  // own handlers let it through).
  struct DownloadAbandoned {};
  void check_not_stopping() const {
    if (stopping_flag.load(std::memory_order_relaxed)) throw DownloadAbandoned{};
  }

  std::string replayed_summary(const std::string& id, const recording::Recording& rec, int& status) const {
    v1::CreateRunRequest req;
    if (!request_of(rec.header, req)) {
      status = 500;
      return "the recording of run " + id + " holds no request to replay\n";
    }
    const Resolved resolved = resolve(req, *model);
    biped::Run run(model, resolved.spec(), rec.changes);
    long differs = -1;
    replay(run, end_tick_of(rec), [&](long k, const biped::Run& at) {
      check_not_stopping();
      const auto row = static_cast<size_t>(k);
      if (row < rec.rows.size() && !(recording::Row::from(at.frame(), at.landing_leg()) == rec.rows[row])) {
        differs = k;
        return false;
      }
      return true;
    });
    if (differs >= 0) {
      spdlog::warn("run {}: the replay of its recording differs at tick {} (a recording of another "
                   "build?)", id, differs);
      status = 500;
      return "the replay of run " + id + " differs from its recording at tick " + std::to_string(differs) +
             " (t=" + std::to_string(static_cast<double>(differs) * kTickSeconds) + " s)\n";
    }
    status = 200;
    return io::summary_json(run).dump(2) + "\n";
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

  void broadcast(LiveRun& r, v1::Event& e) {
    e.set_run_id(r.id);
    const bool holdable = rides_with_next_frame(e.type());
    for (size_t i = 0; i < r.subs.size();) {
      Subscriber& s = r.subs[i];
      if (auto sink = s.sink.lock()) {
        if (holdable && s.holds_events) {
          s.held.push_back(e);
        } else {
          release_held(s, *sink);
          sink->push_event(s.id, e);
        }
        ++i;
      } else {
        r.subs.erase(r.subs.begin() + static_cast<long>(i));
        metrics.subscriptions.fetch_sub(1, std::memory_order_relaxed);
      }
    }
  }

  void release_held(Subscriber& s, StreamSink& sink) {
    for (const v1::Event& e : s.held) sink.push_event(s.id, e);
    s.held.clear();
  }

  // Sends every held event now (the run stops being stepped without an event that would).
  void release_held(LiveRun& r) {
    for (Subscriber& s : r.subs) {
      if (s.held.empty()) continue;
      if (auto sink = s.sink.lock()) release_held(s, *sink);
      s.held.clear();
    }
  }

  void broadcast_state(LiveRun& r, v1::EventType type, const std::string& reason = "") {
    v1::Event e;
    e.set_type(type);
    e.set_sim_time(r.sim().state().t);
    e.set_reason(reason);
    broadcast(r, e);
  }

  std::shared_ptr<const std::string> body(LiveRun& r, const Frame& f, Encoding enc) {
    return std::make_shared<const std::string>(encode_frame_body(f, r.id, enc));
  }

  // Frames due at the current tick, encoded at most once per encoding; `current` is the tick's
  // frame when the caller has it already.
  void publish_frames(LiveRun& r, const Frame* current) {
    std::shared_ptr<const std::string> bodies[2];
    Frame frame;
    bool have_frame = current != nullptr;
    if (current != nullptr) frame = *current;
    for (size_t i = 0; i < r.subs.size();) {
      Subscriber& s = r.subs[i];
      if (r.tick() % s.every != 0) {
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
        frame = r.sim().frame();
        have_frame = true;
      }
      auto& b = bodies[s.encoding == Encoding::kBinary ? 1 : 0];
      if (!b) b = body(r, frame, s.encoding);
      release_held(s, *sink);
      sink->push_frame(s.id, b, static_cast<std::uint32_t>(r.tick() / s.every));
      ++i;
    }
  }

  void push_snapshot(LiveRun& r, const Subscriber& s) {
    if (auto sink = s.sink.lock()) {
      sink->push_frame(s.id, body(r, r.sim().frame(), s.encoding),
                       static_cast<std::uint32_t>(r.tick() / s.every));
    }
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
    try {
      r.driver->tick();
    } catch (const std::exception& e) {
      end_run_on_error(r, e.what());
      return;
    }
    // the frame at the end of the tick goes out before the tick's events, so that a reader
    // stopping at a run's last event (finished, fall) has seen its last frame
    if (r.rec) {
      const Frame frame = r.driver->frame();
      r.rec->row(frame, r.driver->landing_leg());
      publish_frames(r, &frame);
    } else {
      publish_frames(r, nullptr);
    }
    bool recorded_step = false;
    for (const Event& e : r.driver->events()) {
      if (e.type == EventType::kTouchdown) metrics.steps_total.fetch_add(1, std::memory_order_relaxed);
      if (r.rec && (e.type == EventType::kTouchdown || e.type == EventType::kLiftoff ||
                    e.type == EventType::kStepComplete)) {
        r.rec->step(to_string(e.type), r.tick(), e.t, e.step);
        recorded_step = true;
      }
      if (r.subs.empty()) continue;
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
    r.outcome.clear();
    r.origin = Clock::now();
    if (r.rec) r.rec->reset(r.driver->frame(), r.driver->landing_leg());
    if (ended(r.status)) set_status(r, v1::RUN_STATUS_RUNNING);
    broadcast_state(r, v1::EVENT_TYPE_RESET);
    for (const Subscriber& s : r.subs) push_snapshot(r, s);
    kick(r);
  }

  // Queues an as-fast-as-possible run that is running and not queued yet.
  void kick(LiveRun& r) {
    if (r.afap && r.status == v1::RUN_STATUS_RUNNING && !r.scheduled.exchange(true)) {
      post_service(r);
    }
  }

  void post_service(LiveRun& r) {
    if (!pool || stopping_flag.load()) {
      r.scheduled = false;
      return;
    }
    boost::asio::post(*pool, [this, weak = r.self] {
      const HandOverBatch batch;
      if (auto run = weak.lock()) service_guarded(*run);
    });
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
      answers.emplace_back(std::move(job.done), info(r, false));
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
      if (job.done) job.done(info(r, false));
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
    while (r.tick() < target && r.status == v1::RUN_STATUS_RUNNING) step_once(r);
    metrics.sim_ticks_total.fetch_add(static_cast<std::uint64_t>(r.tick() - start), std::memory_order_relaxed);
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
    std::vector<std::shared_ptr<LiveRun>> due;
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
      const size_t jobs = std::min<size_t>(due.size(), workers);
      for (size_t j = 0; j < jobs; ++j) {
        auto share = std::make_shared<std::vector<std::shared_ptr<LiveRun>>>();
        for (size_t i = j; i < due.size(); i += jobs) share->push_back(due[i]);
        boost::asio::post(*pool, [this, share] {
          for (size_t first = 0; first < share->size(); first += kRunsPerHandOver) {
            const HandOverBatch batch;
            const size_t end = std::min(share->size(), first + kRunsPerHandOver);
            for (size_t i = first; i < end; ++i) service_guarded(*(*share)[i]);
          }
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
    std::vector<std::shared_ptr<LiveRun>> expired;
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
      if (runs.erase(r.id) == 0) return;
      if (!r.client_key.empty()) client_keys.erase(r.client_key);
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
    metrics.subscriptions.fetch_sub(static_cast<std::int64_t>(r.subs.size()), std::memory_order_relaxed);
    r.subs.clear();
    r.deleted = true;
    if (!r.file.empty()) {
      r.rec.reset();
      if (!keep_recording) delete_recording(r.file, r.id);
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
    out.set_subscribers(static_cast<std::uint32_t>(r.subs.size()));
    if (!r.file.empty()) {
      out.set_recorded(true);
      if (r.rec && r.rec->failed()) {
        out.set_damage(r.file.filename().string() + ": writing failed after " +
                       std::to_string(r.rec->rows_recorded()) + " rows (see the server log)");
      }
    }
    if (with_params) add_params(r.sim().config(), out);
  }

  v1::RunInfo info(LiveRun& r, bool with_params) const {
    v1::RunInfo out;
    info(r, out, with_params);
    return out;
  }

  std::shared_ptr<LiveRun> make_run(const v1::CreateRunRequest& req, std::uint64_t owner) {
    auto run = std::make_shared<LiveRun>();
    run->self = run;
    const Resolved resolved = resolve(req, *model);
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
    try {
      run->driver = std::make_unique<biped::Run>(model, resolved.spec());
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
    std::shared_ptr<LiveRun> oldest;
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
    const bool recorded = !oldest->file.empty();
    if (recorded) {
      archive[oldest->id] = archived(*oldest);
      oldest->rec.reset();
    }
    spdlog::info("run {} forgotten to make room (max-runs {}){}", oldest->id, config.limits.max_runs,
                 recorded ? "; it stays listed from its recording" : "");
    return true;
  }
};

Manager::Manager(const Config& config, Metrics& metrics)
    : impl_(std::make_unique<Impl>(config, metrics)) {}

HandOverBatch::HandOverBatch() { ++hand_over_depth; }

HandOverBatch::~HandOverBatch() {
  if (--hand_over_depth > 0) return;
  // a flush may not throw (it hands over to an io thread), but stay safe if one defers again
  while (!hand_over_flushes.empty()) {
    std::vector<DeferredFlush> flushes;
    flushes.swap(hand_over_flushes);
    for (const DeferredFlush& f : flushes) f.flush(f.key);
  }
}

bool HandOverBatch::open() { return hand_over_depth > 0; }

void HandOverBatch::defer(void* key, void (*flush)(void*)) {
  for (const DeferredFlush& f : hand_over_flushes) {
    if (f.key == key) return;
  }
  hand_over_flushes.push_back({key, flush});
}

Manager::~Manager() { stop(); }

void Manager::start() {
  Impl& m = *impl_;
  if (!m.config.data_dir.empty()) {
    m.data_dir = m.config.data_dir;
    m.load_archive();
  }
  m.pool = std::make_unique<boost::asio::thread_pool>(m.workers);
  m.downloads = std::make_unique<boost::asio::thread_pool>(std::max(1u, m.config.download_threads));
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
  spdlog::info("manager started: {} workers, pacer {} ms", m.workers, m.config.tick_ms);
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
  if (m.downloads) {  // waiting downloads are dropped; one being replayed gives up at its next tick
    m.downloads->stop();
    m.downloads->join();
  }
  // nothing steps any more: close every recording, a run still going marked as interrupted
  std::lock_guard lock(m.table_mu);
  for (auto& [id, run] : m.runs) {
    std::lock_guard run_lock(run->mu);
    if (!run->rec) continue;
    if (!ended(run->status)) m.record_end(*run, v1::RUN_STATUS_INTERRUPTED, kShutdownOutcome);
    run->rec.reset();
  }
}

v1::CreateRunReply Manager::create_run(const v1::CreateRunRequest& req, std::uint64_t owner) {
  Impl& m = *impl_;
  v1::CreateRunReply reply;
  if (!req.client_key().empty()) {
    std::shared_ptr<LiveRun> existing;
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
  std::shared_ptr<LiveRun> run = m.make_run(req, owner);
  std::unique_lock<std::mutex> lock;
  {
    std::lock_guard table_lock(m.table_mu);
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
    // held until the recording has its first row: the pacer may find the run at once
    lock = std::unique_lock(run->mu);
    m.runs[run->id] = run;
    if (!run->client_key.empty()) m.client_keys[run->client_key] = run->id;
    m.metrics.runs.fetch_add(1, std::memory_order_relaxed);
    m.metrics.runs_created_total.fetch_add(1, std::memory_order_relaxed);
  }
  // the demo run (owner 0) runs forever and is not recorded
  if (!m.data_dir.empty() && owner != 0) m.start_recording(*run, req);
  if (run->status == v1::RUN_STATUS_RUNNING) m.metrics.runs_active.fetch_add(1, std::memory_order_relaxed);
  spdlog::info("run {} created by connection {}: scenario {}, {} overrides, duration {} s, pacing {} x{}",
               run->id, owner, run->spec().scenario, req.params_size(), run->spec().config.duration,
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
  for (auto& [id, a] : m.archive) {
    v1::RunInfo* info = reply.add_runs();
    *info = a.info;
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

std::optional<v1::RunInfo> Manager::control(const v1::ControlRunRequest& req,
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
      Impl::delete_recording(a.file, req.run_id());
      spdlog::info("run {} deleted with its recording", req.run_id());
      a.info.clear_params();
      return a.info;
    }
  }
  auto run = m.find(req.run_id());
  if (req.action() == v1::CONTROL_ACTION_DELETE) {
    if (run->demo) throw RequestError("invalid_state", "the demo run cannot be deleted", "controlRun.action");
    v1::RunInfo last;
    {
      std::lock_guard lock(run->mu);
      last = m.info(*run, false);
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
      m.set_status(r, v1::RUN_STATUS_STOPPED);
      m.answer_steps(r);
      m.broadcast_state(r, v1::EVENT_TYPE_STOPPED, "stopped by a client");
      spdlog::info("run {} stopped at t={:.3f}", r.id, r.sim().state().t);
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
  LiveRun& r = *run;
  if (ended(r.status)) {
    throw RequestError("invalid_state", "run " + r.id + " is " + v1::RunStatus_Name(r.status) +
                                            ": its parameters can no longer change", "runId");
  }
  if (r.driver->changes().size() + static_cast<size_t>(req.params_size()) > m.config.limits.max_param_changes_per_run) {
    throw RequestError("too_many_changes", "run " + r.id + " has logged " + std::to_string(r.driver->changes().size()) +
                                               " live changes (max-param-changes-per-run " +
                                               std::to_string(m.config.limits.max_param_changes_per_run) +
                                               "); reset it or create a new run");
  }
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
  LiveRun& r = *run;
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
  s.holds_events = rate >= kHeldEventsMinRateHz;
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
  std::shared_ptr<LiveRun> run;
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
  std::vector<std::shared_ptr<LiveRun>> owned;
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
    spdlog::info("run {} stopped at t={:.3f}: connection {} closed", run->id, run->sim().state().t, owner);
  }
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
      m.download_archived(run_id, a, kind, sink);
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
  m.post_download(sink, [&m, plan, model, kind](DownloadSink& out) {
    biped::Run replayed(model, plan->spec, plan->changes);
    if (kind == DownloadKind::kSummaryJson) {
      replay(replayed, plan->end_tick, [&](long, const biped::Run&) {
        m.check_not_stopping();
        return true;
      });
      out.complete({200, "application/json", io::summary_json(replayed).dump(2) + "\n"});
      return;
    }
    // the trajectory leaves in pieces as it is replayed: memory stays bounded by a piece and
    // what the connection holds unsent, whatever the run's length
    out.begin("text/csv");
    std::string piece = io::csv_header() + "\n";
    bool open = true;
    replay(replayed, plan->end_tick, [&](long, const biped::Run& at) {
      m.check_not_stopping();
      piece += io::csv_row(at.frame(), at.landing_leg());
      piece += '\n';
      if (piece.size() >= kDownloadPieceBytes) {
        open = out.write(std::move(piece));
        piece.clear();
      }
      return open;
    });
    if (open && !piece.empty()) open = out.write(std::move(piece));
    out.end(open);
  });
}

void Manager::download(const std::string& run_id, DownloadKind kind,
                       std::function<void(Download)> done) {
  // the whole answer in memory, for callers that want it so
  class Collect final : public DownloadSink {
   public:
    explicit Collect(std::function<void(Download)> done) : done_(std::move(done)) {}
    void complete(Download whole) override { done_(std::move(whole)); }
    void begin(std::string content_type) override {
      body_.status = 200;
      body_.content_type = std::move(content_type);
    }
    bool write(std::string piece) override {
      body_.body += piece;
      return true;
    }
    void end(bool ok) override {
      if (!ok) body_ = {500, "text/plain", "the download broke off\n"};
      done_(std::move(body_));
    }

   private:
    std::function<void(Download)> done_;
    Download body_;
  };
  download(run_id, kind, std::make_shared<Collect>(std::move(done)));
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
