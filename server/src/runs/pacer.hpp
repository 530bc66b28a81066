#pragma once
// Pacing and the workers. The pacer thread wakes every tick_ms and hands the runs that are due
// (real-time or xN runs behind their wall-clock target) to the worker pool, one job per worker
// with its share of them, each stepped inside a HandOverBatch of up to 32 runs so a network
// thread is woken once for what many runs produced. Other work (as-fast-as-possible chunks,
// STEP requests) is posted onto the same workers. Once a second it also runs the caller's
// housekeeping (rates, retention).

#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "biped/server/config.hpp"
#include "live_run.hpp"

namespace boost::asio {
class thread_pool;
}

namespace biped::server {

class Pacer {
 public:
  /// Fills the runs due now (the caller marks them scheduled).
  using Collect = std::function<void(std::vector<std::shared_ptr<LiveRun>>&)>;
  /// Steps one run (on a worker); must not throw.
  using Service = std::function<void(LiveRun&)>;
  using EverySecond = std::function<void(Clock::time_point)>;

  explicit Pacer(const Config& config);
  ~Pacer();
  Pacer(const Pacer&) = delete;
  Pacer& operator=(const Pacer&) = delete;

  void start(Collect collect, Service service, EverySecond every_second);
  /// Runs `job` on a worker inside a hand-over batch. False, doing nothing, once stopping.
  bool post(std::function<void()> job);
  /// Stops the pacer and joins it and the workers (queued jobs are dropped).
  void stop();
  bool stopping() const { return stopping_flag_.load(std::memory_order_relaxed); }

 private:
  void loop();

  const Config& config_;
  Collect collect_;
  Service service_;
  EverySecond every_second_;
  unsigned workers_ = 1;  // config.workers, or one per core for 0
  std::unique_ptr<boost::asio::thread_pool> pool_;
  std::thread thread_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool stopping_ = false;
  std::atomic<bool> stopping_flag_{false};
};

}  // namespace biped::server
