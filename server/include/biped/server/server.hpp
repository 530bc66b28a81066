#pragma once
// biped-server's network side on one port: HTTP (static viewer, health, metrics, downloads) and
// the WebSocket API at /ws. Sessions run on network threads, each on its own strand; runs step
// on the manager's worker pool, whose frames and events reach each network thread through one
// mailbox per thread.

#include <cstdint>
#include <memory>

#include "biped/server/config.hpp"

namespace biped::server {

class Server {
 public:
  explicit Server(Config config);
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Binds, starts the manager (and the demo run) and begins accepting. Throws on failure.
  void start();
  /// Runs the network threads until shutdown completes. With `handle_signals`, SIGTERM and
  /// SIGINT begin a shutdown.
  void run(bool handle_signals);
  /// Stops accepting, closes every WebSocket with 1001 and a reason, waits (bounded) for the
  /// writes to finish. Thread-safe; returns at once.
  void shutdown();
  /// The bound port (after start).
  std::uint16_t port() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace biped::server
