#pragma once
// Frames and events from the workers for the sessions of one io_context. A worker appends
// under a mutex and posts a drain only when the box was empty (and, inside a HandOverBatch,
// only when the batch closes), so the io thread takes what several ticks of several runs
// produced in one go: one cross-thread wake-up (an epoll_ctl and a futex on the io thread's
// reactor) for many messages instead of one per message, and no allocation per message. Each
// io_context is run by exactly one thread (Server::run), so the drain calling a session
// directly is as serial as a post to the session's strand.

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "biped/v1/biped.pb.h"

namespace boost::asio {
class io_context;
}

namespace biped::server::net {

/// What a mailbox delivers to: a WebSocket session, called on its io thread.
class StreamTarget {
 public:
  virtual ~StreamTarget() = default;
  virtual void deliver_frame(std::uint64_t sub, const std::shared_ptr<const std::string>& body,
                             std::uint32_t seq, bool counted) = 0;
  virtual void deliver_event(std::uint64_t sub, v1::Event&& event, bool counted) = 0;
  /// After a drain's deliveries (once or more per target): starts writing what they queued, so
  /// that everything one drain brings a connection leaves in one write.
  virtual void deliveries_done() = 0;
};

class Mailbox {
 public:
  explicit Mailbox(boost::asio::io_context& context) : context_(context) {}
  Mailbox(const Mailbox&) = delete;
  Mailbox& operator=(const Mailbox&) = delete;

  boost::asio::io_context& context() const { return context_; }

  /// From any thread.
  void push_frame(std::shared_ptr<StreamTarget> to, std::uint64_t sub,
                  std::shared_ptr<const std::string> body, std::uint32_t seq, bool counted);
  void push_event(std::shared_ptr<StreamTarget> to, std::uint64_t sub, const v1::Event& event, bool counted);

 private:
  struct Delivery {
    std::shared_ptr<StreamTarget> to;
    std::uint64_t sub = 0;
    std::shared_ptr<const std::string> body;  // a frame; null for an event
    std::uint32_t seq = 0;
    bool counted = false;
    v1::Event event;
  };

  void push(Delivery&& d);
  void post_drain();
  void drain();

  boost::asio::io_context& context_;
  std::mutex mu_;
  std::vector<Delivery> pending_;   // guarded by mu_
  bool posted_ = false;             // guarded by mu_: a drain is queued
  std::vector<Delivery> draining_;  // the io thread's
};

}  // namespace biped::server::net
