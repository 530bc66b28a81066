#include "biped/server/config.hpp"

#include "biped/server/access.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <sstream>
#include <thread>

namespace biped::server {
namespace {

// One option: its flag (without "--"), what it sets and how to print the default.
struct Option {
  const char* flag;
  const char* help;
  std::function<void(Config&, const std::string&)> set;
  std::function<std::string(const Config&)> show;
};

std::string env_name(const char* flag) {
  std::string out = "BIPED_";
  for (const char* p = flag; *p; ++p) out += *p == '-' ? '_' : static_cast<char>(std::toupper(*p));
  return out;
}

double parse_number(const std::string& flag, const std::string& text, double lo, double hi) {
  char* end = nullptr;
  const double v = std::strtod(text.c_str(), &end);
  if (text.empty() || *end != '\0' || !std::isfinite(v) || v < lo || v > hi) {
    std::ostringstream msg;
    msg << "--" << flag << ": expected a number in [" << lo << ", " << hi << "], got '" << text
        << "'";
    throw ConfigError(msg.str());
  }
  return v;
}

template <typename T>
Option uint_option(const char* flag, const char* help, T Config::*member, double lo, double hi) {
  return {flag, help,
          [=](Config& c, const std::string& v) {
            const double x = parse_number(flag, v, lo, hi);
            if (x != std::floor(x)) throw ConfigError(std::string("--") + flag + ": expected an integer, got '" + v + "'");
            c.*member = static_cast<T>(x);
          },
          [=](const Config& c) { return std::to_string(c.*member); }};
}

template <typename T>
Option limit_option(const char* flag, const char* help, T Limits::*member, double lo, double hi) {
  return {flag, help,
          [=](Config& c, const std::string& v) {
            const double x = parse_number(flag, v, lo, hi);
            if constexpr (std::is_integral_v<T>) {
              if (x != std::floor(x)) throw ConfigError(std::string("--") + flag + ": expected an integer, got '" + v + "'");
            }
            c.limits.*member = static_cast<T>(x);
          },
          [=](const Config& c) {
            std::ostringstream s;
            s << c.limits.*member;
            return s.str();
          }};
}

Option double_option(const char* flag, const char* help, double Config::*member, double lo,
                     double hi) {
  return {flag, help, [=](Config& c, const std::string& v) { c.*member = parse_number(flag, v, lo, hi); },
          [=](const Config& c) {
            std::ostringstream s;
            s << c.*member;
            return s.str();
          }};
}

Option string_option(const char* flag, const char* help, std::string Config::*member) {
  return {flag, help, [=](Config& c, const std::string& v) { c.*member = v; },
          [=](const Config& c) { return c.*member; }};
}

// Like string_option, but help never shows the value.
Option secret_option(const char* flag, const char* help, std::string Config::*member) {
  return {flag, help, [=](Config& c, const std::string& v) { c.*member = v; },
          [=](const Config& c) { return std::string((c.*member).empty() ? "" : "(set)"); }};
}

Option bool_option(const char* flag, const char* help, bool Config::*member) {
  return {flag, help,
          [=](Config& c, const std::string& v) {
            if (v == "1" || v == "true" || v == "on") {
              c.*member = true;
            } else if (v == "0" || v == "false" || v == "off") {
              c.*member = false;
            } else {
              throw ConfigError(std::string("--") + flag + ": expected true or false, got '" + v + "'");
            }
          },
          [=](const Config& c) { return std::string(c.*member ? "true" : "false"); }};
}

const std::vector<Option>& options() {
  static const std::vector<Option> list = {
      string_option("bind", "address to listen on", &Config::bind_address),
      uint_option("port", "TCP port (0: any free port)", &Config::port, 0, 65535),
      uint_option("foxglove-port", "a second TCP port for the Foxglove WebSocket protocol at any path (0: none)",
                  &Config::foxglove_port, 0, 65535),
      string_option("web-root", "folder of the static viewer", &Config::web_root),
      uint_option("workers", "simulation worker threads (0: one per core)", &Config::workers, 0, 256),
      uint_option("io-threads", "network threads (0: max(2, cores / 2))", &Config::io_threads, 0, 64),
      uint_option("sweep-threads", "sweep threads below live runs in priority (0: workers - 1)",
                  &Config::sweep_threads, 0, 256),
      uint_option("download-threads", "threads replaying downloads, below live runs in priority",
                  &Config::download_threads, 1, 64),
      string_option("log-level", "trace, debug, info, warn, error, off", &Config::log_level),
      double_option("tick-ms", "real-time pacer period, ms", &Config::tick_ms, 1, 100),
      uint_option("afap-chunk-ticks", "1 ms ticks an as-fast-as-possible run takes per turn",
                  &Config::afap_chunk_ticks, 1, 100000),
      bool_option("demo-run", "keep a real-time steady demo run going", &Config::demo_run),
      string_option("port-file", "write the bound port to this file", &Config::port_file),
      secret_option("token", "access token clients must present", &Config::token),
      {"token-file", "read the access token from this file (first line)",
       [](Config& c, const std::string& path) {
         std::ifstream in(path);
         std::string line;
         if (!in || !std::getline(in, line)) throw ConfigError("--token-file: cannot read '" + path + "'");
         while (!line.empty() && (line.back() == '\r' || line.back() == ' ')) line.pop_back();
         if (line.empty()) throw ConfigError("--token-file: '" + path + "' has an empty first line");
         c.token = line;
       },
       [](const Config&) { return std::string(); }},
      secret_option("operator-token", "owner token that may control the demo run (a hello's ownerToken)",
                    &Config::operator_token),
      string_option("allowed-origins",
                    "origins allowed to open a WebSocket, comma-separated, * for any (none: same origin)",
                    &Config::allowed_origins),
      string_option("data-dir", "folder where runs are recorded and found again after a restart",
                    &Config::data_dir),
      double_option("shutdown-timeout", "longest wait for clients on SIGTERM, s",
                    &Config::shutdown_timeout_s, 0, 600),
      limit_option("max-message-bytes", "largest WebSocket message read, bytes",
                   &Limits::max_message_bytes, 256, 64 * 1024 * 1024),
      limit_option("max-runs-per-connection", "runs one connection may own",
                   &Limits::max_runs_per_connection, 0, 1e6),
      limit_option("max-runs", "runs on the server", &Limits::max_runs, 0, 1e6),
      limit_option("max-subscribers-per-run", "subscriptions to one run",
                   &Limits::max_subscribers_per_run, 0, 1e6),
      limit_option("max-subscriptions-per-connection", "subscriptions of one connection",
                   &Limits::max_subscriptions_per_connection, 0, 1e6),
      limit_option("max-rate-hz", "highest subscription rate, frames/s", &Limits::max_rate_hz, 1,
                   1000),
      limit_option("max-connections", "concurrent connections (HTTP and WebSocket)",
                   &Limits::max_connections, 1, 1e6),
      limit_option("idle-timeout", "close a WebSocket that answers no ping for this long, s",
                   &Limits::idle_timeout_s, 1, 86400),
      limit_option("max-speed", "highest pacing multiple of real time", &Limits::max_speed, 1,
                   1e6),
      limit_option("send-budget-bytes", "queued stream bytes per connection before frames drop",
                   &Limits::send_budget_bytes, 1024, 1u << 30),
      limit_option("control-queue-bytes", "queued replies per connection before reading pauses",
                   &Limits::control_queue_bytes, 1024, 1u << 30),
      limit_option("frames-per-subscription", "unsent frames kept per subscription before the oldest drop, at least",
                   &Limits::frames_per_subscription, 1, 1e6),
      limit_option("frame-queue-time", "unsent frames kept per subscription, as seconds at its rate, s",
                   &Limits::frame_queue_s, 0, 60),
      limit_option("events-per-subscription", "queued events per subscription before the oldest drop",
                   &Limits::events_per_subscription, 1, 1e6),
      limit_option("max-http-header-bytes", "HTTP request header limit, bytes",
                   &Limits::max_http_header_bytes, 512, 1 << 20),
      limit_option("max-csv-rows", "ticks (rows) a download may replay", &Limits::max_csv_rows, 1,
                   1e9),
      limit_option("max-param-changes-per-run", "live parameter changes one run may log",
                   &Limits::max_param_changes_per_run, 0, 1e8),
      limit_option("max-sweep-points", "points one sweep (or shard) may have",
                   &Limits::max_sweep_points, 1, 1e9),
      limit_option("max-sweeps-per-connection", "unfinished sweeps one connection may own",
                   &Limits::max_sweeps_per_connection, 0, 1e6),
      limit_option("max-sweeps", "unfinished sweeps on the server", &Limits::max_sweeps, 0, 1e6),
      limit_option("max-downloads", "downloads replaying or waiting at once (503 beyond)",
                   &Limits::max_downloads, 1, 1e6),
      limit_option("run-retention", "ended runs stay downloadable this long, s",
                   &Limits::run_retention_s, 0, 1e7),
      limit_option("orphan-grace-s", "an owner's runs keep going this long after its last connection closed, s",
                   &Limits::orphan_grace_s, 0, 1e7),
      limit_option("max-requests-per-s", "requests one connection may send per second, sustained",
                   &Limits::max_requests_per_s, 0.1, 1e6),
      limit_option("request-burst", "requests one connection may send at once above the rate",
                   &Limits::request_burst, 1, 1e6),
      limit_option("http-header-timeout", "longest time to receive an HTTP request's headers, s",
                   &Limits::http_header_timeout_s, 0.1, 3600),
  };
  return list;
}

}  // namespace

Config parse_config(const std::vector<std::string>& args, bool& help) {
  Config config;
  help = false;
  for (const Option& o : options()) {
    if (const char* v = std::getenv(env_name(o.flag).c_str())) {
      try {
        o.set(config, v);
      } catch (const ConfigError& e) {
        throw ConfigError(env_name(o.flag) + ": " + e.what());
      }
    }
  }
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (a == "--help" || a == "-h") {
      help = true;
      return config;
    }
    if (a.rfind("--", 0) != 0) throw ConfigError("unexpected argument '" + a + "'");
    std::string name = a.substr(2), value;
    const auto eq = name.find('=');
    bool have_value = false;
    if (eq != std::string::npos) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
      have_value = true;
    }
    const Option* found = nullptr;
    for (const Option& o : options()) {
      if (name == o.flag) found = &o;
    }
    if (found == nullptr) throw ConfigError("unknown option '--" + name + "' (see --help)");
    if (!have_value) {
      if (i + 1 >= args.size()) throw ConfigError("--" + name + " needs a value");
      value = args[++i];
    }
    found->set(config, value);
  }
  if (!config.token.empty()) {
    const bool ok_chars = std::all_of(config.token.begin(), config.token.end(), [](char ch) {
      return std::isalnum(static_cast<unsigned char>(ch)) || ch == '.' || ch == '_' || ch == '~' || ch == '-';
    });
    // (the token travels in a header, a WebSocket subprotocol and a query string: keep to the
    // characters all three carry unchanged)
    if (!ok_chars || config.token.size() < 8 || config.token.size() > 256)
      throw ConfigError("--token: expected 8 to 256 characters of A-Z a-z 0-9 . _ ~ -");
  }
  if (!config.operator_token.empty()) {
    const bool ok_chars = std::all_of(config.operator_token.begin(), config.operator_token.end(), [](char ch) {
      return std::isalnum(static_cast<unsigned char>(ch)) || ch == '_' || ch == '-';
    });
    if (!ok_chars || config.operator_token.size() < 16 || config.operator_token.size() > 128)
      throw ConfigError("--operator-token: expected 16 to 128 characters of A-Z a-z 0-9 _ -");
  }
  try {
    OriginPolicy policy(config.allowed_origins);
  } catch (const std::invalid_argument& e) {
    throw ConfigError(std::string("--allowed-origins: ") + e.what());
  }
  config.workers = resolved_workers(config.workers);
  config.io_threads = resolved_io_threads(config.io_threads);
  return config;
}

unsigned resolved_io_threads(unsigned io_threads) {
  return io_threads != 0 ? io_threads : std::max(2u, std::thread::hardware_concurrency() / 2);
}

unsigned resolved_workers(unsigned workers) {
  return workers != 0 ? workers : std::max(1u, std::thread::hardware_concurrency());
}

std::string config_help() {
  std::ostringstream out;
  out << "usage: biped-server [--flag value | --flag=value]...\n\n"
         "Serves the biped running simulation over WebSocket (/ws, JSON text or protobuf binary\n"
         "frames), the static viewer, /healthz, /readyz, /metrics and run downloads.\n"
         "Every flag can also be set by the environment variable shown.\n\n";
  const Config defaults;
  for (const Option& o : options()) {
    std::string flag = std::string("--") + o.flag;
    out << "  " << flag << std::string(flag.size() < 34 ? 34 - flag.size() : 1, ' ') << o.help
        << "\n" << std::string(36, ' ') << "[" << env_name(o.flag) << ", default "
        << (o.show(defaults).empty() ? "none" : o.show(defaults)) << "]\n";
  }
  return out.str();
}

}  // namespace biped::server
