#pragma once
// A real biped-server in this process on an ephemeral loopback port, and helpers to build
// requests. Tests talk to it only over sockets.

#include <spdlog/spdlog.h>

#include <filesystem>
#include <thread>

#include "biped/server/server.hpp"
#include "ws_client.hpp"

namespace biped::test {

inline server::Config test_config() {
  server::Config c;
  c.port = 0;
  c.web_root = BIPED_TEST_WEB_ROOT;
  c.workers = 2;
  c.io_threads = 2;  // sessions on strands over several threads: what ThreadSanitizer checks
  c.log_level = "warn";
  return c;
}

/// The test server recording its runs into `data_dir`, without the demo run.
inline server::Config recording_config(const std::filesystem::path& data_dir) {
  server::Config c = test_config();
  c.data_dir = data_dir.string();
  c.demo_run = false;
  return c;
}

class RunningServer {
 public:
  explicit RunningServer(server::Config config = test_config()) : server_(std::move(config)) {
    spdlog::set_level(spdlog::level::warn);
    server_.start();
    thread_ = std::thread([this] { server_.run(false); });
  }
  ~RunningServer() {
    server_.shutdown();
    thread_.join();
  }
  std::uint16_t port() const { return server_.port(); }

 private:
  server::Server server_;
  std::thread thread_;
};

inline v1::ClientMessage hello(const std::string& id) {
  v1::ClientMessage m;
  m.set_request_id(id);
  m.mutable_hello()->set_client_name("test");
  return m;
}

inline v1::ClientMessage create_run(const std::string& id, double duration, v1::Pacing pacing,
                                    double speed = 0.0, bool paused = false) {
  v1::ClientMessage m;
  m.set_request_id(id);
  auto* c = m.mutable_create_run();
  c->set_scenario("steady");
  c->set_duration_s(duration);
  c->set_pacing(pacing);
  c->set_speed(speed);
  c->set_start_paused(paused);
  return m;
}

inline v1::ClientMessage subscribe(const std::string& id, const std::string& run, double hz) {
  v1::ClientMessage m;
  m.set_request_id(id);
  m.mutable_subscribe()->set_run_id(run);
  m.mutable_subscribe()->set_max_rate_hz(hz);
  return m;
}

inline v1::ClientMessage get_run(const std::string& id, const std::string& run) {
  v1::ClientMessage m;
  m.set_request_id(id);
  m.mutable_get_run()->set_run_id(run);
  return m;
}

inline v1::ClientMessage control(const std::string& id, const std::string& run,
                                 v1::ControlAction action, std::uint32_t steps = 0) {
  v1::ClientMessage m;
  m.set_request_id(id);
  m.mutable_control_run()->set_run_id(run);
  m.mutable_control_run()->set_action(action);
  m.mutable_control_run()->set_steps(steps);
  return m;
}

inline v1::ClientMessage set_param(const std::string& id, const std::string& run,
                                   const std::string& key, double value) {
  v1::ClientMessage m;
  m.set_request_id(id);
  m.mutable_set_params()->set_run_id(run);
  auto* p = m.mutable_set_params()->add_params();
  p->set_key(key);
  p->set_number(value);
  return m;
}

/// Reads a metric's value from /metrics.
inline double metric(std::uint16_t port, const std::string& name) {
  const HttpResult r = http_get(port, "/metrics");
  const std::string needle = "\n" + name + " ";
  const auto at = r.body.find(needle);
  if (at == std::string::npos) return -1.0;
  return std::stod(r.body.substr(at + needle.size()));
}

}  // namespace biped::test
