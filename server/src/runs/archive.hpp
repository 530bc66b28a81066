#pragma once
// The archive: runs kept only as recordings in --data-dir, by an earlier server or by this one
// after their retention. It locks the data folder (one server per folder), lists what it holds
// at start, and serves their downloads from their files: the trajectory as recorded, the
// summary and the MCAP recording by replaying the recorded request and changes, checked row by
// row against it.

#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <string>

#include "biped/model.hpp"
#include "biped/server/config.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/recording.hpp"
#include "biped/v1/biped.pb.h"
#include "downloads.hpp"

namespace biped::server {

/// A run listed and downloadable from its file, no longer in memory.
struct ArchivedRun {
  v1::RunInfo info;  // with params
  std::filesystem::path file;
  /// The tick the run reached (its last row, or its end record's).
  long end_tick = 0;
};

/// Outcome of a recorded run whose file has no end record: the server never closed it.
inline constexpr const char* kCrashOutcome = "server_crashed";

/// The file name of run `run_id`'s recording.
std::string recording_file_name(const std::string& run_id);
/// The number of a run id "r<N>", or 0 when it is not one.
std::uint64_t run_number(const std::string& id);

class Archive {
 public:
  Archive(std::shared_ptr<const Model> model, const Config& config, Downloads& downloads)
      : model_(std::move(model)), config_(config), downloads_(downloads) {}
  ~Archive();
  Archive(const Archive&) = delete;
  Archive& operator=(const Archive&) = delete;

  /// Locks `dir` and lists its recordings. Returns the first run number after theirs. Throws
  /// std::runtime_error when the folder cannot be used (or another server has it).
  std::uint64_t open(const std::filesystem::path& dir);
  /// The archived runs by id. Not thread-safe: the run table's mutex guards them.
  std::map<std::string, ArchivedRun>& runs() { return runs_; }
  const std::map<std::string, ArchivedRun>& runs() const { return runs_; }
  /// Serves a download of archived run `id` from its file.
  void download(const std::string& id, const ArchivedRun& a, DownloadKind kind,
                const std::shared_ptr<DownloadSink>& sink);
  /// Deletes a recording (a warning in the log when it cannot).
  static void delete_recording(const std::filesystem::path& file, const std::string& id);

 private:
  bool recorded_config(const recording::Recording& rec, double t_end, RunConfig& out) const;
  ArchivedRun from_recording(const std::string& id, const std::filesystem::path& file,
                             const recording::Recording& rec) const;
  std::string replayed_summary(const std::string& id, const recording::Recording& rec, int& status) const;
  void replayed_recording(const std::string& id, const recording::Recording& rec, DownloadSink& out) const;

  std::shared_ptr<const Model> model_;
  const Config& config_;
  Downloads& downloads_;
  std::map<std::string, ArchivedRun> runs_;
  int lock_fd_ = -1;  // flock'ed: one server per data folder
};

}  // namespace biped::server
