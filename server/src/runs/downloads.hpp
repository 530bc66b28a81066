#pragma once
// Downloads: a run's trajectory or summary, made by replaying it (or reading its recording) on
// download threads that run below live runs in priority, never on the workers that pace them.
// At most max-downloads are replaying or waiting; another is answered 503 at once. A trajectory
// leaves in pieces as it is replayed, so its memory is bounded by a piece and what the
// connection holds unsent, whatever the run's length.

#include <atomic>
#include <cstddef>
#include <functional>
#include <memory>
#include <string>

#include "biped/run.hpp"
#include "biped/server/config.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/metrics.hpp"

namespace boost::asio {
class thread_pool;
}

namespace biped::server {

/// A streamed download's body leaves in pieces of about this size.
inline constexpr std::size_t kDownloadPieceBytes = 256 * 1024;

class Downloads {
 public:
  Downloads(const Config& config, Metrics& metrics);
  ~Downloads();
  Downloads(const Downloads&) = delete;
  Downloads& operator=(const Downloads&) = delete;

  void start();
  /// Waiting downloads are dropped; one being made gives up at its next check_not_stopping().
  void stop();
  /// Admits a download and makes it on a download thread: `make` answers into the sink it is
  /// given (complete, or begin/write.../end). An exception it throws, or an answer it never
  /// gives, ends the answer as well as it can (an error status, or a body cut short).
  void post(const std::shared_ptr<DownloadSink>& sink, std::function<void(DownloadSink&)> make);
  /// Runs `task` on a download thread, outside the max-downloads admission (a replayed past
  /// for a subscription, which yields its thread whenever its reader has no room). Dropped
  /// when the server is stopping. An exception it throws is logged.
  void post_task(std::function<void()> task);
  /// Throws (not a std::exception) when the server stops; a download's loop calls it.
  void check_not_stopping() const;

 private:
  struct Abandoned {};
  const Config& config_;
  Metrics& metrics_;
  std::unique_ptr<boost::asio::thread_pool> pool_;
  std::atomic<bool> stopping_{false};
};

/// Replays `run` up to `end_tick`; `on_tick` sees it at every tick 0..end_tick and may stop
/// the replay by returning false.
template <typename OnTick>
void replay(biped::Run& run, long end_tick, OnTick&& on_tick) {
  for (;;) {
    if (!on_tick(run.tick_index(), static_cast<const biped::Run&>(run))) return;
    if (run.tick_index() >= end_tick || !run.tick()) return;
  }
}

/// Replays `run` up to `end_tick` into `out` as the trajectory CSV, piece by piece.
void stream_trajectory(biped::Run& run, long end_tick, DownloadSink& out, const Downloads& downloads);

/// The content type of an MCAP recording.
inline constexpr const char* kMcapContentType = "application/x-mcap";
/// Sees each replayed tick before it is recorded; false breaks the answer off there.
using TickCheck = std::function<bool(long tick, const biped::Run& run)>;
/// Replays `run` up to `end_tick` into `out` as the MCAP recording of run `run_id`
/// (biped/mcap/run_recording.hpp), piece by piece; a tick `check` refuses ends it without its
/// summary and footer, broken off.
void stream_recording(biped::Run& run, long end_tick, const std::string& run_id, DownloadSink& out,
                      const Downloads& downloads, const TickCheck& check = {});

}  // namespace biped::server
