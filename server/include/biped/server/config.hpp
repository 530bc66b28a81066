#pragma once
// The service's configuration: every limit has a name, a default, a flag and an environment
// variable (flag --max-runs, variable BIPED_MAX_RUNS). Flags win over the environment.

#include <cstdint>
#include <functional>
#include <stdexcept>
#include <string>
#include <vector>

namespace biped::server {

struct Limits {
  /// Largest WebSocket message answered normally, bytes; larger ones are drained and refused
  /// with an error. Sixteen times this closes the connection (1009).
  std::uint32_t max_message_bytes = 64 * 1024;
  std::uint32_t max_runs_per_connection = 16;
  std::uint32_t max_runs = 2000;
  std::uint32_t max_subscribers_per_run = 64;
  std::uint32_t max_subscriptions_per_connection = 64;
  double max_rate_hz = 1000.0;
  std::uint32_t max_connections = 4096;
  /// A WebSocket that answers no ping for this long is closed, s.
  double idle_timeout_s = 60.0;
  double max_speed = 1000.0;
  /// Bytes of stream messages queued per connection beyond which frames are dropped.
  std::uint32_t send_budget_bytes = 256 * 1024;
  /// Control replies queued per connection beyond which the server stops reading its requests.
  std::uint32_t control_queue_bytes = 1024 * 1024;
  /// Unsent frames kept per subscription, at least; beyond them the oldest is dropped (newest
  /// wins). A subscription keeps `frame_queue_s` of its frames when that is more.
  std::uint32_t frames_per_subscription = 4;
  /// Unsent frames kept per subscription as a time, s: a subscription at f Hz keeps up to
  /// ceil(f x frame_queue_s) frames (at least frames_per_subscription). What a reader that
  /// keeps up rides out without losing a frame, and the most a reader that stalls gets stale.
  double frame_queue_s = 0.5;
  /// Events queued per subscription beyond which the oldest are dropped.
  std::uint32_t events_per_subscription = 256;
  /// HTTP request header limit, bytes.
  std::uint32_t max_http_header_bytes = 8 * 1024;
  /// A download replays at most this many 1 ms ticks (413 beyond): 2e6 is 33 min of a run.
  std::uint32_t max_csv_rows = 2'000'000;
  /// Live parameter changes one run may log (its replay log stays bounded).
  std::uint32_t max_param_changes_per_run = 10000;
  /// Points one sweep (or shard of a sweep) may have.
  std::uint32_t max_sweep_points = 100000;
  /// Unfinished sweeps one connection may own.
  std::uint32_t max_sweeps_per_connection = 4;
  /// Unfinished sweeps on the server.
  std::uint32_t max_sweeps = 64;
  /// Downloads being replayed or waiting for a download thread; beyond it a download gets 503.
  std::uint32_t max_downloads = 8;
  /// Ended runs stay listed and downloadable this long, s.
  double run_retention_s = 300.0;
  /// An owner's unfinished runs keep going this long after its last connection closed, s; then
  /// they pause, and after a further run_retention_s they stop.
  double orphan_grace_s = 60.0;
  /// Requests (WebSocket messages) one connection may send per second, sustained; a burst of
  /// `request_burst` is allowed. Beyond it a request gets a rate_limited error and is not run.
  double max_requests_per_s = 200.0;
  std::uint32_t request_burst = 400;
  /// Longest time an HTTP client may take to send a request's headers, s (slow senders are cut).
  double http_header_timeout_s = 10.0;
};

struct Config {
  std::string bind_address = "127.0.0.1";
  /// 0 picks a free port.
  std::uint16_t port = 8080;
  /// A second port serving the Foxglove WebSocket protocol at any path (the Foxglove and
  /// Lichtblick apps connect to ws://host:port with no path); 0: none (it is at /foxglove on
  /// `port` either way).
  std::uint16_t foxglove_port = 0;
  std::string web_root = "web";
  /// Simulation worker threads; 0 means one per core.
  unsigned workers = 0;
  /// Network threads, each with its own connections; 0 means max(2, cores / 2).
  unsigned io_threads = 0;
  /// Sweep threads, below live runs in priority; 0 means one fewer than the workers (at least 1).
  unsigned sweep_threads = 0;
  /// Threads that replay runs for downloads, below live runs in priority.
  unsigned download_threads = 1;
  std::string log_level = "info";
  /// Wall-clock period of the real-time pacer, ms.
  double tick_ms = 10.0;
  /// Ticks (1 ms of simulated time each) an as-fast-as-possible run takes per turn.
  unsigned afap_chunk_ticks = 50;
  /// Start the demo run (steady scenario, real time, open-ended, restarted if it falls).
  bool demo_run = true;
  /// Write the bound port to this file once listening (for scripts and tests).
  std::string port_file;
  /// Longest wait for clients to close on SIGTERM/SIGINT, s.
  double shutdown_timeout_s = 5.0;
  /// When set, every WebSocket upgrade, download and API request must present it (Bearer
  /// header, `bearer.<token>` subprotocol or `token` query parameter); never logged.
  std::string token;
  /// When set, the owner token (a hello's ownerToken) that owns the demo run: only a connection
  /// presenting it may control the demo. Unset: nobody may (visitors fork it). Never logged.
  std::string operator_token;
  /// Origins allowed to open a WebSocket, comma-separated ("*": any). Empty: only the page's
  /// own origin (the Host the request was sent to). A request without Origin (a script) is let in.
  std::string allowed_origins;
  /// When set, each run is recorded here as it happens and old runs are listed after a restart.
  std::string data_dir;
  Limits limits;
  /// Fault injection for tests of an embedded server (no flag): called on the worker before each
  /// tick of each run; whatever it throws is what a failing run throws.
  std::function<void(const std::string& run_id, long tick)> fault_before_tick;
};

/// Thrown for a bad flag or environment value; the message names it.
struct ConfigError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

/// Reads the environment, then the flags. Throws ConfigError. Sets `help` when --help is given.
Config parse_config(const std::vector<std::string>& args, bool& help);
/// The --help text: every flag, its variable and its default.
std::string config_help();

/// `io_threads` as given, or for 0 the default: max(2, cores / 2).
unsigned resolved_io_threads(unsigned io_threads);
/// `workers` as given, or for 0 the default: one per core (at least 1).
unsigned resolved_workers(unsigned workers);

}  // namespace biped::server
