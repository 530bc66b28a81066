#include "downloads.hpp"

#include <utility>  // before Boost: Asio in C++20 needs std::exchange

#include <boost/asio/post.hpp>
#include <boost/asio/thread_pool.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cassert>

#include "../thread_name.hpp"
#include "../thread_priority.hpp"
#include "biped/io/run_record.hpp"
#include "biped/mcap/run_recording.hpp"

namespace biped::server {
namespace {
// Niceness added to a download thread where SCHED_IDLE is refused (as for sweep threads).
constexpr int kDownloadNice = 10;
}  // namespace

Downloads::Downloads(const Config& config, Metrics& metrics) : config_(config), metrics_(metrics) {}

Downloads::~Downloads() { stop(); }

void Downloads::start() {
  pool_ = std::make_unique<boost::asio::thread_pool>(std::max(1u, config_.download_threads));
}

void Downloads::stop() {
  stopping_ = true;
  if (pool_) {
    pool_->stop();
    pool_->join();
  }
}

void Downloads::check_not_stopping() const {
  if (stopping_.load(std::memory_order_relaxed)) throw Abandoned{};
}

void Downloads::post_task(std::function<void()> task) {
  if (!pool_ || stopping_) return;
  boost::asio::post(*pool_, [this, task = std::move(task)] {
    thread_local bool lowered = false;
    if (!lowered) {
      name_this_thread("biped-download");
      lower_this_threads_priority("download", kDownloadNice);
      lowered = true;
    }
    if (stopping_) return;
    try {
      task();
    } catch (const Abandoned&) {
    } catch (const std::exception& e) {
      spdlog::error("a replay on a download thread failed: {}", e.what());
    }
  });
}

void Downloads::post(const std::shared_ptr<DownloadSink>& sink, std::function<void(DownloadSink&)> make) {
  // metrics.downloads counts them (and admits them): replaying or waiting
  if (metrics_.downloads.fetch_add(1) >= static_cast<std::int64_t>(config_.limits.max_downloads)) {
    metrics_.downloads.fetch_sub(1);
    metrics_.downloads_refused_total.fetch_add(1, std::memory_order_relaxed);
    sink->complete({503, "text/plain", "too many downloads in progress (max-downloads " +
                                           std::to_string(config_.limits.max_downloads) + "); try again later\n"});
    return;
  }
  if (!pool_ || stopping_) {
    metrics_.downloads.fetch_sub(1);
    sink->complete({503, "text/plain", "the server is shutting down\n"});
    return;
  }
  boost::asio::post(*pool_, [this, sink, make = std::move(make)] {
    thread_local bool lowered = false;  // these threads run nothing but downloads
    if (!lowered) {
      name_this_thread("biped-download");
      lower_this_threads_priority("download", kDownloadNice);
      lowered = true;
    }
    // what the answer has become so far decides how a failure ends it; the download stops
    // counting before its last piece leaves, so a client that has its answer sees it gone
    class Tracked final : public DownloadSink {
     public:
      Tracked(DownloadSink& to, std::atomic<std::int64_t>& count) : to_(to), count_(count) {}
      void complete(Download whole) override {
        finish();
        to_.complete(std::move(whole));
      }
      void begin(std::string content_type) override {
        begun_ = true;
        to_.begin(std::move(content_type));
      }
      bool write(std::string piece) override { return to_.write(std::move(piece)); }
      void end(bool ok) override {
        finish();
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
      void finish() {
        assert(!finished_);
        finished_ = true;
        count_.fetch_sub(1);
      }
      DownloadSink& to_;
      std::atomic<std::int64_t>& count_;
      bool begun_ = false, finished_ = false;
    };
    Tracked out(*sink, metrics_.downloads);
    try {
      make(out);
    } catch (const Abandoned&) {
      out.fail(503, "the server is shutting down\n");
    } catch (const std::exception& e) {
      out.fail(500, std::string("replay failed: ") + e.what() + "\n");
    }
    out.fail(500, "the download ended without an answer\n");  // (a no-op when it has one)
  });
}

void stream_trajectory(biped::Run& run, long end_tick, DownloadSink& out, const Downloads& downloads) {
  out.begin("text/csv");
  std::string piece = io::csv_header(run.frame().has_knees) + "\n";
  bool open = true;
  replay(run, end_tick, [&](long, const biped::Run& at) {
    downloads.check_not_stopping();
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
}

namespace {
// The writer's bytes gathered into pieces for the sink.
class Pieces final : public mcap::Output {
 public:
  explicit Pieces(DownloadSink& out) : out_(out) {}
  void write(std::string_view bytes) override {
    if (!open_) return;
    piece_ += bytes;
    if (piece_.size() >= kDownloadPieceBytes) flush();
  }
  void flush() {
    if (open_ && !piece_.empty()) open_ = out_.write(std::move(piece_));
    piece_.clear();
  }
  bool open() const { return open_; }

 private:
  DownloadSink& out_;
  std::string piece_;
  bool open_ = true;
};
}  // namespace

void stream_recording(biped::Run& run, long end_tick, const std::string& run_id, DownloadSink& out,
                      const Downloads& downloads, const TickCheck& check) {
  out.begin(kMcapContentType);
  Pieces pieces(out);
  mcap::Writer writer(pieces, mcap::kLibrary);
  mcap::RunRecording recording(writer, run_id);
  bool whole = true;
  replay(run, end_tick, [&](long k, const biped::Run& at) {
    downloads.check_not_stopping();
    if (check && !check(k, at)) {
      whole = false;
      return false;
    }
    recording.record(at);
    return pieces.open();
  });
  if (whole && pieces.open()) {
    writer.finish();
    pieces.flush();
  }
  out.end(whole && pieces.open());
}

}  // namespace biped::server
