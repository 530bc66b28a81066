#pragma once
// What a session needs from the rest of the server, and nothing more: the application's answer
// to a request, the stream calls of the manager, the access checks, the limits and metrics, and
// a place to register for shutdown. Server::Impl implements it for real; the session tests
// implement it with a fake, so a session is tested on an in-memory stream with no manager.

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>

#include "biped/server/access.hpp"
#include "biped/server/codec.hpp"
#include "biped/server/config.hpp"
#include "biped/server/manager.hpp"
#include "biped/server/metrics.hpp"
#include "biped/server/sweeps.hpp"
#include "biped/v1/biped.pb.h"

namespace boost::asio {
class execution_context;
}

namespace biped::server::net {

class Mailbox;

/// Anything the server must reach at shutdown.
class Closable {
 public:
  virtual ~Closable() = default;
  /// From any thread: finish what is being written, then close (a WebSocket with 1001).
  virtual void close_for_shutdown() = 0;
};

/// Where a request came from, for what outlives the request (a sweep's progress).
struct RequestSource {
  std::uint64_t connection = 0;
  /// Where replies made later go (a sweep's progress and result, a STEP's answer).
  std::weak_ptr<SweepSink> sweep_sink;
};

class SessionHost {
 public:
  virtual ~SessionHost() = default;

  // ---- configuration ----
  virtual const Limits& limits() const = 0;
  /// The canonical web root static files are served from.
  virtual const std::filesystem::path& web_root() const = 0;
  virtual Metrics& metrics() = 0;

  // ---- access ----
  /// The access token check (always true when no token is configured).
  virtual bool authorized(const Credentials& credentials) const = 0;
  /// The WebSocket Origin check (allowed-origins).
  virtual bool origin_allowed(std::string_view origin, std::string_view host) const = 0;

  // ---- state ----
  /// Accepting connections and not shutting down (/readyz).
  virtual bool ready() const = 0;
  virtual bool shutting_down() const = 0;

  // ---- the application ----
  /// Answers a decoded request other than subscribe and unsubscribe (the session keeps its
  /// subscriptions). Throws RequestError to refuse it.
  /// Nullopt: the reply is made later, on another thread, and goes to the source's sink.
  virtual std::optional<v1::ServerMessage> handle_request(const v1::ClientMessage& request, Encoding encoding,
                                           const RequestSource& source) = 0;
  virtual std::uint64_t next_subscription_id() = 0;
  /// Adds a subscriber; frames and events follow through `sink`. Throws RequestError.
  virtual v1::SubscribeReply subscribe(const v1::SubscribeRequest& request, Encoding encoding,
                                       std::uint64_t subscription, const std::weak_ptr<StreamSink>& sink,
                                       const std::shared_ptr<StreamCredit>& credit) = 0;
  virtual void unsubscribe(const std::string& run_id, std::uint64_t subscription) = 0;
  /// The answer goes to `sink` from some other thread, whole or piece by piece. Throws
  /// RequestError (unknown run).
  virtual void download(const std::string& run_id, DownloadKind kind, const std::shared_ptr<DownloadSink>& sink) = 0;
  /// A WebSocket connection ended: what it owned (unfinished runs, sweeps) is released.
  virtual void connection_closed(std::uint64_t connection) = 0;

  // ---- sessions ----
  /// From any thread; a session registers when it starts and removes itself when it ends.
  virtual void add_session(std::uint64_t connection, const std::shared_ptr<Closable>& session) = 0;
  virtual void remove_session(std::uint64_t connection) = 0;
  /// The mailbox of the io_context a session runs on.
  virtual Mailbox& mailbox_for(boost::asio::execution_context& context) = 0;
};

}  // namespace biped::server::net
