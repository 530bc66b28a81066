#include "archive.hpp"

#include <spdlog/spdlog.h>

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <stdexcept>
#include <vector>

#include "biped/io/run_record.hpp"
#include "biped/run.hpp"
#include "biped/server/codec.hpp"
#include "resolve.hpp"
#include "wire.hpp"

namespace biped::server {
namespace {

using Clock = std::chrono::steady_clock;
double seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }
constexpr double kTickSeconds = biped::kTickSeconds;


std::string text_of(const nlohmann::json& j, const char* key) {
  const auto it = j.find(key);
  return it != j.end() && it->is_string() ? it->get<std::string>() : std::string();
}
double number_of(const nlohmann::json& j, const char* key, double fallback) {
  const auto it = j.find(key);
  return it != j.end() && it->is_number() ? it->get<double>() : fallback;
}
long end_tick_of(const recording::Recording& rec) {
  const long last_row = std::max(0L, rec.row_count - 1);
  if (!rec.end.is_object()) return last_row;
  const auto it = rec.end.find("tick");
  return it != rec.end.end() && it->is_number_integer() ? it->get<long>() : last_row;
}
bool request_of(const nlohmann::json& header, v1::CreateRunRequest& out) {
  const auto it = header.find("request");
  return it != header.end() && it->is_object() && decode(it->dump(), Encoding::kJson, out);
}

}  // namespace

std::string recording_file_name(const std::string& run_id) { return run_id + std::string(recording::kExtension); }

std::uint64_t run_number(const std::string& id) {
  if (id.size() < 2 || id[0] != 'r' || id.size() > 20) return 0;
  std::uint64_t n = 0;
  for (size_t i = 1; i < id.size(); ++i) {
    if (id[i] < '0' || id[i] > '9') return 0;
    n = n * 10 + static_cast<std::uint64_t>(id[i] - '0');
  }
  return n;
}

Archive::~Archive() {
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

void Archive::delete_recording(const std::filesystem::path& file, const std::string& id) {
  std::error_code ec;
  std::filesystem::remove(file, ec);
  if (ec) spdlog::warn("run {}: cannot delete its recording {}: {}", id, file.string(), ec.message());
}


// The parameters a recorded run ended with: its end record's, or (cut short) its request's
// with the scheduled and live changes up to where the recording stops.
bool Archive::recorded_config(const recording::Recording& rec, double t_end, RunConfig& out) const {
  v1::CreateRunRequest req;
  if (!request_of(rec.header, req)) return false;
  Resolved resolved;
  try {
    resolved = resolve(req, *model_);
  } catch (const RequestError&) {
    return false;
  }
  out = resolved.config;
  const auto set = [&](const std::string& key, const nlohmann::json& v) {
    try {
      if (v.is_string()) biped::set_param(out, *model_, key, v.get<std::string>());
      if (v.is_number()) biped::set_param(out, *model_, key, v.get<double>());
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
  for (const LiveChange& c : rec.changes) {
    timed.push_back({c.t, c.key, c.is_text ? nlohmann::json(c.text) : nlohmann::json(c.number)});
  }
  std::stable_sort(timed.begin(), timed.end(), [](const Timed& a, const Timed& b) { return a.t < b.t; });
  for (const Timed& c : timed) set(c.key, c.value);
  return true;
}

ArchivedRun Archive::from_recording(const std::string& id, const std::filesystem::path& file,
                           const recording::Recording& rec) const {
  ArchivedRun a;
  a.file = file;
  a.end_tick = end_tick_of(rec);
  v1::RunInfo& out = a.info;
  const nlohmann::json& h = rec.header;
  out.set_run_id(id);
  out.set_server_instance_id(text_of(h, "server_instance_id"));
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
    add_param_summary(out);
  } else {
    spdlog::warn("recording {}: its request cannot be resolved by this build; run {} is listed "
                 "without parameters and its summary cannot be replayed", file.string(), id);
  }
  return a;
}

// Lists the recordings in dir; new run ids start after the highest one found.
std::uint64_t Archive::open(const std::filesystem::path& dir) {
  std::uint64_t next_run = 1;
  const auto started = Clock::now();
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) throw std::runtime_error("--data-dir " + dir.string() + ": " + ec.message());
  // two servers on one folder would hand out the same run ids
  const std::filesystem::path lock_file = dir / ".lock";
  lock_fd_ = ::open(lock_file.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd_ < 0) {
    throw std::runtime_error("--data-dir " + dir.string() + ": cannot open " + lock_file.string() +
                             ": " + std::strerror(errno));
  }
  if (::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    throw std::runtime_error("--data-dir " + dir.string() + " is in use by another biped-server");
  }
  std::vector<std::filesystem::path> files;
  for (std::filesystem::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->path().extension() == recording::kExtension) files.push_back(it->path());
  }
  if (ec) throw std::runtime_error("--data-dir " + dir.string() + ": cannot list it: " + ec.message());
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
      runs_[id] = from_recording(id, file, rec);
    } catch (const std::exception& e) {
      spdlog::warn("recording {}: skipped: {}", file.string(), e.what());
      ++skipped;
    }
  }
  spdlog::info("data dir {}: {} recorded runs listed ({} damaged), {} files skipped, in {:.3f} s; "
               "new runs start at r{}", dir.string(), runs_.size(), damaged, skipped,
               seconds(Clock::now() - started), next_run);
  return next_run;
}

// Serves a download of an archived run from its file: the trajectory as recorded; the summary
// and the MCAP recording by replaying the recorded request and changes, checked row by row
// against it.
void Archive::download(const std::string& id, const ArchivedRun& a, DownloadKind kind,
                       const std::shared_ptr<DownloadSink>& sink) {
  if (a.end_tick + 1 > static_cast<long>(config_.limits.max_csv_rows)) {
    sink->complete({413, "text/plain", "the run has " + std::to_string(a.end_tick + 1) +
                                           " ticks, more than max-csv-rows " +
                                           std::to_string(config_.limits.max_csv_rows) + "\n"});
    return;
  }
  downloads_.post(sink, [this, id, file = a.file, kind](DownloadSink& out) {
    const recording::Recording rec = recording::read(file, true);
    if (rec.header.is_null()) {
      out.complete({500, "text/plain", "the recording of run " + id + " cannot be read: " + rec.damage + "\n"});
    } else if (kind == DownloadKind::kTrajectoryCsv) {
      out.begin("text/csv");
      std::string piece = io::csv_header(!rec.rows.empty() && rec.rows.front().has_knees()) + "\n";
      bool open = true;
      for (const recording::Row& row : rec.rows) {
        piece += row.csv();
        piece += '\n';
        if (piece.size() >= kDownloadPieceBytes) {
          downloads_.check_not_stopping();
          if (!(open = out.write(std::move(piece)))) break;
          piece.clear();
        }
      }
      if (open && !piece.empty()) open = out.write(std::move(piece));
      out.end(open);
    } else if (kind == DownloadKind::kRecordingMcap) {
      replayed_recording(id, rec, out);
    } else {
      int status = 500;
      std::string body = replayed_summary(id, rec, status);
      out.complete({status, status == 200 ? "application/json" : "text/plain", std::move(body)});
    }
  });
}

// The MCAP recording by a replay of the recorded request and changes, each tick checked
// against its recorded row before it is recorded: a difference breaks the answer off.
void Archive::replayed_recording(const std::string& id, const recording::Recording& rec, DownloadSink& out) const {
  v1::CreateRunRequest req;
  if (!request_of(rec.header, req)) {
    out.complete({500, "text/plain", "the recording of run " + id + " holds no request to replay\n"});
    return;
  }
  const Resolved resolved = resolve(req, *model_);
  biped::Run run(model_, resolved.spec(), rec.changes);
  stream_recording(run, end_tick_of(rec), id, out, downloads_, [&](long k, const biped::Run& at) {
    const auto row = static_cast<size_t>(k);
    if (row < rec.rows.size() && !(recording::Row::from(at.frame(), at.landing_leg()) == rec.rows[row])) {
      spdlog::warn("run {}: the replay of its recording differs at tick {} (a recording of another "
                   "build?); its recording.mcap is broken off there", id, k);
      return false;
    }
    return true;
  });
}

std::string Archive::replayed_summary(const std::string& id, const recording::Recording& rec, int& status) const {
  v1::CreateRunRequest req;
  if (!request_of(rec.header, req)) {
    status = 500;
    return "the recording of run " + id + " holds no request to replay\n";
  }
  const Resolved resolved = resolve(req, *model_);
  biped::Run run(model_, resolved.spec(), rec.changes);
  long differs = -1;
  replay(run, end_tick_of(rec), [&](long k, const biped::Run& at) {
    downloads_.check_not_stopping();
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


}  // namespace biped::server
