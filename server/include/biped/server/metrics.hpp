#pragma once
// Counters and gauges the service exposes at /metrics in Prometheus text format.

#include <atomic>
#include <cstdint>
#include <string>

namespace biped::server {

struct Metrics {
  std::atomic<std::int64_t> connections{0};
  std::atomic<std::uint64_t> connections_total{0};
  std::atomic<std::uint64_t> connections_refused_total{0};
  std::atomic<std::int64_t> sessions{0};
  std::atomic<std::int64_t> runs{0};
  std::atomic<std::int64_t> runs_active{0};
  std::atomic<std::uint64_t> runs_created_total{0};
  std::atomic<std::int64_t> subscriptions{0};
  std::atomic<std::uint64_t> frames_sent_total{0};
  std::atomic<std::uint64_t> frames_dropped_total{0};
  std::atomic<std::uint64_t> events_sent_total{0};
  std::atomic<std::uint64_t> events_dropped_total{0};
  std::atomic<std::uint64_t> ws_writes_total{0};
  std::atomic<std::uint64_t> sim_ticks_total{0};
  std::atomic<std::uint64_t> steps_total{0};
  std::atomic<std::int64_t> queue_bytes{0};
  std::atomic<std::uint64_t> requests_total{0};
  std::atomic<std::uint64_t> request_errors_total{0};
  std::atomic<std::uint64_t> requests_refused_total{0};
  std::atomic<std::uint64_t> requests_rate_limited_total{0};
  std::atomic<std::uint64_t> http_requests_total{0};
  std::atomic<std::uint64_t> pacer_lag_total{0};
  std::atomic<std::int64_t> downloads{0};
  std::atomic<std::uint64_t> downloads_refused_total{0};
  /// Simulated ms stepped per wall second over the last second, all runs.
  std::atomic<double> sim_tick_rate{0.0};

  /// The Prometheus text exposition of every metric, plus process CPU and resident memory.
  std::string prometheus() const;
};

}  // namespace biped::server
