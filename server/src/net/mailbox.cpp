#include "net/mailbox.hpp"

#include <boost/asio/io_context.hpp>
#include <boost/asio/post.hpp>

#include "biped/server/manager.hpp"

namespace biped::server::net {

void Mailbox::push_frame(std::shared_ptr<StreamTarget> to, std::uint64_t sub,
                         std::shared_ptr<const std::string> body, std::uint32_t seq, bool counted) {
  push({std::move(to), sub, std::move(body), seq, counted, {}});
}

void Mailbox::push_event(std::shared_ptr<StreamTarget> to, std::uint64_t sub, const v1::Event& event,
                         bool counted) {
  push({std::move(to), sub, nullptr, 0, counted, event});
}

void Mailbox::push(Delivery&& d) {
  bool post = false;
  {
    std::lock_guard lock(mu_);
    pending_.push_back(std::move(d));
    post = !posted_;
    posted_ = true;
  }
  if (!post) return;
  // inside a worker's batch the drain is posted when the batch closes
  if (HandOverBatch::open()) {
    HandOverBatch::defer(this, [](void* box) { static_cast<Mailbox*>(box)->post_drain(); });
  } else {
    post_drain();
  }
}

void Mailbox::post_drain() {
  boost::asio::post(context_, [this] { drain(); });
}

void Mailbox::drain() {
  {
    std::lock_guard lock(mu_);
    draining_.swap(pending_);
    posted_ = false;
  }
  for (Delivery& d : draining_) {
    if (d.body) {
      d.to->deliver_frame(d.sub, d.body, d.seq, d.counted);
    } else {
      d.to->deliver_event(d.sub, std::move(d.event), d.counted);
    }
  }
  StreamTarget* last = nullptr;
  for (const Delivery& d : draining_) {
    if (d.to.get() != last) d.to->deliveries_done();
    last = d.to.get();
  }
  draining_.clear();  // keeps its capacity for the next swap
}

}  // namespace biped::server::net
