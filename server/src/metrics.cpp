#include "biped/server/metrics.hpp"

#include <unistd.h>

#include <fstream>
#include <sstream>

namespace biped::server {
namespace {

void put(std::ostringstream& out, const char* name, const char* type, const char* help,
         double value) {
  out << "# HELP " << name << ' ' << help << "\n# TYPE " << name << ' ' << type << '\n'
      << name << ' ' << value << '\n';
}

// utime + stime of this process, s, and its resident set, bytes (Linux /proc).
void process_usage(double& cpu_seconds, double& rss_bytes) {
  cpu_seconds = 0.0;
  rss_bytes = 0.0;
  std::ifstream stat("/proc/self/stat");
  std::string text((std::istreambuf_iterator<char>(stat)), std::istreambuf_iterator<char>());
  const auto close = text.rfind(')');
  if (close != std::string::npos) {
    std::istringstream fields(text.substr(close + 2));
    std::string field;
    double utime = 0, stime = 0;
    for (int i = 3; fields >> field; ++i) {
      if (i == 14) utime = std::stod(field);
      if (i == 15) {
        stime = std::stod(field);
        break;
      }
    }
    cpu_seconds = (utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
  }
  std::ifstream statm("/proc/self/statm");
  double pages = 0, resident = 0;
  if (statm >> pages >> resident) rss_bytes = resident * static_cast<double>(sysconf(_SC_PAGESIZE));
}

}  // namespace

std::string Metrics::prometheus() const {
  std::ostringstream out;
  out.precision(15);
  auto v = [](const auto& a) { return static_cast<double>(a.load(std::memory_order_relaxed)); };
  put(out, "biped_connections", "gauge", "Open connections (HTTP and WebSocket).", v(connections));
  put(out, "biped_connections_total", "counter", "Connections accepted.", v(connections_total));
  put(out, "biped_connections_refused_total", "counter", "Connections refused at the limit.",
      v(connections_refused_total));
  put(out, "biped_sessions", "gauge", "Open WebSocket sessions.", v(sessions));
  put(out, "biped_runs", "gauge", "Runs held (running, paused and ended).", v(runs));
  put(out, "biped_runs_active", "gauge", "Runs stepping now.", v(runs_active));
  put(out, "biped_runs_created_total", "counter", "Runs created.", v(runs_created_total));
  put(out, "biped_subscriptions", "gauge", "Stream subscriptions.", v(subscriptions));
  put(out, "biped_frames_sent_total", "counter", "Frames written to clients.", v(frames_sent_total));
  put(out, "biped_frames_dropped_total", "counter",
      "Frames dropped for slow readers (newest wins).", v(frames_dropped_total));
  put(out, "biped_events_sent_total", "counter", "Events written to clients.", v(events_sent_total));
  put(out, "biped_events_dropped_total", "counter", "Events dropped for slow readers.",
      v(events_dropped_total));
  put(out, "biped_ws_writes_total", "counter",
      "WebSocket writes to clients; each carries one or more messages (frames, events, replies).",
      v(ws_writes_total));
  put(out, "biped_sim_ticks_total", "counter", "Simulated milliseconds stepped, all runs.",
      v(sim_ticks_total));
  put(out, "biped_steps_total", "counter", "Touchdowns simulated, all runs.", v(steps_total));
  put(out, "biped_queue_bytes", "gauge", "Bytes queued for sending, all connections.", v(queue_bytes));
  put(out, "biped_requests_total", "counter", "WebSocket requests handled.", v(requests_total));
  put(out, "biped_request_errors_total", "counter", "WebSocket requests refused with an error.",
      v(request_errors_total));
  put(out, "biped_requests_refused_total", "counter",
      "HTTP requests and WebSocket upgrades refused for a missing token or a foreign origin.",
      v(requests_refused_total));
  put(out, "biped_requests_rate_limited_total", "counter",
      "WebSocket requests refused because the connection sent too many.", v(requests_rate_limited_total));
  put(out, "biped_downloads", "gauge", "Downloads being replayed or waiting for a download thread.",
      v(downloads));
  put(out, "biped_downloads_refused_total", "counter", "Downloads answered 503: max-downloads were in progress.",
      v(downloads_refused_total));
  put(out, "biped_http_requests_total", "counter", "HTTP requests handled.", v(http_requests_total));
  put(out, "biped_pacer_lag_total", "counter",
      "Times a real-time run fell more than a second behind and let its clock slip.",
      v(pacer_lag_total));
  put(out, "biped_sim_tick_rate", "gauge",
      "Simulated milliseconds stepped per wall second over the last second, all runs (the step rate).",
      v(sim_tick_rate));
  double cpu = 0, rss = 0;
  process_usage(cpu, rss);
  put(out, "process_cpu_seconds_total", "counter", "User and system CPU time, s.", cpu);
  put(out, "process_resident_memory_bytes", "gauge", "Resident memory, bytes.", rss);
  return out.str();
}

}  // namespace biped::server
