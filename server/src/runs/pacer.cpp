#include "pacer.hpp"

#include <utility>  // before Boost: Asio in C++20 needs std::exchange

#include <boost/asio/post.hpp>
#include <boost/asio/thread_pool.hpp>

#include <algorithm>

#include "../thread_name.hpp"
#include "biped/server/manager.hpp"

namespace biped::server {
namespace {

// Runs stepped in one hand-over batch: about 0.2 ms of stepping at 10 ticks a run.
constexpr size_t kRunsPerHandOver = 32;

struct DeferredFlush {
  void* key;
  void (*flush)(void*);
};
thread_local int hand_over_depth = 0;
thread_local std::vector<DeferredFlush> hand_over_flushes;

}  // namespace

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

Pacer::Pacer(const Config& config) : config_(config) {}

Pacer::~Pacer() { stop(); }

void Pacer::start(Collect collect, Service service, EverySecond every_second) {
  collect_ = std::move(collect);
  service_ = std::move(service);
  every_second_ = std::move(every_second);
  workers_ = resolved_workers(config_.workers);
  pool_ = std::make_unique<boost::asio::thread_pool>(workers_);
  thread_ = std::thread([this] {
    name_this_thread("biped-pacer");
    loop();
  });
}

bool Pacer::post(std::function<void()> job) {
  if (!pool_ || stopping()) return false;
  boost::asio::post(*pool_, [job = std::move(job)] {
    const HandOverBatch batch;
    job();
  });
  return true;
}

void Pacer::stop() {
  {
    std::lock_guard lock(mu_);
    if (stopping_) return;
    stopping_ = true;
  }
  stopping_flag_ = true;
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
  if (pool_) {
    pool_->stop();
    pool_->join();
  }
}

void Pacer::loop() {
  const auto period =
      std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(config_.tick_ms * 1e-3));
  Clock::time_point next = Clock::now() + period;
  Clock::time_point next_second = Clock::now() + std::chrono::seconds(1);
  std::vector<std::shared_ptr<LiveRun>> due;
  for (;;) {
    {
      std::unique_lock lock(mu_);
      if (cv_.wait_until(lock, next, [this] { return stopping_; })) return;
    }
    const Clock::time_point now = Clock::now();
    next += period;
    if (next < now) next = now + period;
    due.clear();
    collect_(due);
    // one job per worker, each stepping its share of the due runs in turn: far fewer
    // hand-offs to the pool than a job per run
    const size_t jobs = std::min<size_t>(due.size(), workers_);
    for (size_t j = 0; j < jobs; ++j) {
      auto share = std::make_shared<std::vector<std::shared_ptr<LiveRun>>>();
      for (size_t i = j; i < due.size(); i += jobs) share->push_back(due[i]);
      boost::asio::post(*pool_, [this, share] {
        for (size_t first = 0; first < share->size(); first += kRunsPerHandOver) {
          const HandOverBatch batch;
          const size_t end = std::min(share->size(), first + kRunsPerHandOver);
          for (size_t i = first; i < end; ++i) service_(*(*share)[i]);
        }
      });
    }
    if (now >= next_second) {
      next_second = now + std::chrono::seconds(1);
      every_second_(now);
    }
  }
}

}  // namespace biped::server
