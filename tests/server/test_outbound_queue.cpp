// The per-connection outbound queue on its own, without sockets: what goes first, what is
// dropped for a slow reader and how it is counted, and where the bytes are accounted.

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <memory>
#include <string>
#include <vector>

#include "net/outbound_queue.hpp"

namespace biped::server::net {
namespace {

std::shared_ptr<const std::string> frame_body(const std::string& run_id, double sim_time) {
  v1::Frame f;
  f.set_run_id(run_id);
  f.set_sim_time(sim_time);
  return std::make_shared<const std::string>(f.SerializeAsString());
}

v1::Event event_of(v1::EventType type, double sim_time) {
  v1::Event e;
  e.set_run_id("r1");
  e.set_type(type);
  e.set_sim_time(sim_time);
  return e;
}

v1::ServerMessage decoded(const OutboundQueue::Message& m) {
  v1::ServerMessage out;
  EXPECT_TRUE(decode(m.data, m.binary ? Encoding::kBinary : Encoding::kJson, out)) << m.data;
  return out;
}

std::string control_text(const std::string& request_id) {
  v1::ServerMessage m;
  m.set_request_id(request_id);
  m.mutable_runs();
  return encode(m, Encoding::kJson);
}

class OutboundQueueTest : public ::testing::Test {
 protected:
  OutboundQueueTest() {
    limits.frames_per_subscription = 2;
    limits.events_per_subscription = 3;
    limits.send_budget_bytes = 64 * 1024;
  }

  // the kinds and sequence numbers (frames) or sim times (events) of everything queued
  std::vector<std::string> drain(OutboundQueue& q) {
    std::vector<std::string> out;
    OutboundQueue::Message m;
    while (q.next(m)) {
      const v1::ServerMessage s = decoded(m);
      if (m.kind == OutboundQueue::Kind::kControl) {
        out.push_back(fmt::format("c:{}", s.request_id()));
      } else if (m.kind == OutboundQueue::Kind::kFrame) {
        out.push_back(fmt::format("{}:f{}", s.frame().subscription_id(), s.frame().seq()));
      } else {
        out.push_back(fmt::format("{}:e{}", s.event().subscription_id(), static_cast<int>(s.event().sim_time())));
      }
    }
    return out;
  }

  Limits limits;
  Metrics metrics;
};

TEST_F(OutboundQueueTest, ControlRepliesGoFirstAndAreNeverDropped) {
  limits.control_queue_bytes = 16;  // what pauses reading, not a reason to drop a reply
  OutboundQueue q(limits, metrics);
  q.add_subscription(1, "r1", Encoding::kBinary);
  q.push_frame(1, frame_body("r1", 0.1), 1);
  for (int i = 0; i < 100; ++i) q.push_control(control_text(fmt::format("c{}", i)), false);
  q.push_frame(1, frame_body("r1", 0.2), 2);
  EXPECT_GT(q.control_bytes(), limits.control_queue_bytes);

  const auto order = drain(q);
  ASSERT_EQ(order.size(), 102u);
  for (int i = 0; i < 100; ++i) EXPECT_EQ(order[static_cast<std::size_t>(i)], fmt::format("c:c{}", i));
  EXPECT_EQ(order[100], "s1:f1");
  EXPECT_EQ(order[101], "s1:f2");
  EXPECT_EQ(q.control_bytes(), 0u);
  EXPECT_EQ(metrics.frames_dropped_total.load(), 0u);
}

TEST_F(OutboundQueueTest, ControlRepliesKeepTheirEncoding) {
  OutboundQueue q(limits, metrics);
  q.push_control("text", false);
  q.push_control("bytes", true);
  OutboundQueue::Message m;
  ASSERT_TRUE(q.next(m));
  EXPECT_EQ(m.data, "text");
  EXPECT_FALSE(m.binary);
  ASSERT_TRUE(q.next(m));
  EXPECT_EQ(m.data, "bytes");
  EXPECT_TRUE(m.binary);
  EXPECT_FALSE(q.next(m));
}

TEST_F(OutboundQueueTest, NewestFramesWinAndTheNextFrameReportsTheMissed) {
  OutboundQueue q(limits, metrics);
  q.add_subscription(7, "r1", Encoding::kBinary);
  for (std::uint32_t seq = 1; seq <= 5; ++seq) q.push_frame(7, frame_body("r1", seq * 0.1), seq);
  EXPECT_EQ(metrics.frames_dropped_total.load(), 3u);

  OutboundQueue::Message m;
  ASSERT_TRUE(q.next(m));
  EXPECT_EQ(m.kind, OutboundQueue::Kind::kFrame);
  EXPECT_TRUE(m.binary);
  v1::ServerMessage s = decoded(m);
  EXPECT_EQ(s.frame().subscription_id(), "s7");
  EXPECT_EQ(s.frame().run_id(), "r1");
  EXPECT_EQ(s.frame().seq(), 4u);  // 1..3 gave way to the newest
  EXPECT_EQ(s.frame().missed(), 3u);
  ASSERT_TRUE(q.next(m));
  EXPECT_EQ(decoded(m).frame().seq(), 5u);
  EXPECT_FALSE(q.next(m));

  // the count is cumulative: a later frame still carries it
  q.push_frame(7, frame_body("r1", 0.6), 6);
  ASSERT_TRUE(q.next(m));
  s = decoded(m);
  EXPECT_EQ(s.frame().seq(), 6u);
  EXPECT_EQ(s.frame().missed(), 3u);
}

TEST_F(OutboundQueueTest, ASubscriptionKeepsItsFrameQueueTimeOfFrames) {
  limits.frames_per_subscription = 4;
  limits.frame_queue_s = 0.5;
  EXPECT_EQ(frames_kept(limits, 100.0), 50u);  // half a second at 100 Hz
  EXPECT_EQ(frames_kept(limits, 30.0), 15u);
  EXPECT_EQ(frames_kept(limits, 1.0), 4u) << "frames-per-subscription is the floor";
  EXPECT_EQ(frames_kept(limits, 0.0), 4u) << "a rate the manager refuses";
  limits.max_rate_hz = 200.0;
  EXPECT_EQ(frames_kept(limits, 1000.0), 100u) << "no more than the highest rate allowed";
  limits.frame_queue_s = 0.0;
  EXPECT_EQ(frames_kept(limits, 100.0), 4u) << "a count only, as before frame-queue-time";

  limits.frame_queue_s = 0.1;
  OutboundQueue q(limits, metrics);
  q.add_subscription(1, "r1", Encoding::kBinary, 100.0);  // keeps 10
  q.add_subscription(2, "r1", Encoding::kBinary, 10.0);   // keeps 4
  for (std::uint32_t seq = 1; seq <= 12; ++seq) {
    q.push_frame(1, frame_body("r1", seq * 0.01), seq);
    q.push_frame(2, frame_body("r1", seq * 0.1), seq);
  }
  std::vector<std::uint32_t> kept1, kept2;
  OutboundQueue::Message m;
  while (q.next(m)) {
    const v1::Frame f = decoded(m).frame();
    (f.subscription_id() == "s1" ? kept1 : kept2).push_back(f.seq());
  }
  EXPECT_EQ(kept1, (std::vector<std::uint32_t>{3, 4, 5, 6, 7, 8, 9, 10, 11, 12}));
  EXPECT_EQ(kept2, (std::vector<std::uint32_t>{9, 10, 11, 12}));
}

// The session takes a stream message only when the reader's window takes it whole; one that
// does not fit stays queued, where newer frames still replace older ones.
TEST_F(OutboundQueueTest, AStreamMessageThatDoesNotFitTheRoomStaysQueued) {
  OutboundQueue q(limits, metrics);  // 2 frames per subscription
  q.add_subscription(1, "r1", Encoding::kBinary);
  q.push_frame(1, frame_body("r1", 0.1), 1);
  q.push_control(control_text("c"), false);
  OutboundQueue::Message m;
  ASSERT_TRUE(q.next(m, 0));
  EXPECT_EQ(m.kind, OutboundQueue::Kind::kControl) << "control replies go whatever the room";
  EXPECT_FALSE(q.next(m, 4));
  EXPECT_TRUE(q.stream_waiting());
  q.push_frame(1, frame_body("r1", 0.2), 2);
  q.push_frame(1, frame_body("r1", 0.3), 3);  // 1 gives way
  ASSERT_TRUE(q.next(m, 1000));
  const v1::Frame f = decoded(m).frame();
  EXPECT_EQ(f.seq(), 2u);
  EXPECT_EQ(f.missed(), 1u);
  q.push_event(1, event_of(v1::EVENT_TYPE_APEX, 4));
  EXPECT_EQ(drain(q), (std::vector<std::string>{"s1:f3", "s1:e4"}));
  EXPECT_FALSE(q.stream_waiting());
  q.push_frame(1, std::make_shared<const std::string>(), 5);
  EXPECT_TRUE(q.stream_waiting()) << "a frame whose shared part is empty still waits";
  EXPECT_EQ(drain(q), (std::vector<std::string>{"s1:f5"}));
}

TEST_F(OutboundQueueTest, JsonFramesCarryTheMissedCountToo) {
  OutboundQueue q(limits, metrics);
  q.add_subscription(2, "r1", Encoding::kJson);
  // the JSON body is the frame's shared fields without the braces (encode_frame_body)
  const auto body = std::make_shared<const std::string>(R"("runId":"r1","simTime":1.5)");
  for (std::uint32_t seq = 1; seq <= 3; ++seq) q.push_frame(2, body, seq);
  OutboundQueue::Message m;
  ASSERT_TRUE(q.next(m));
  EXPECT_FALSE(m.binary);
  const v1::ServerMessage s = decoded(m);
  EXPECT_EQ(s.frame().seq(), 2u);
  EXPECT_EQ(s.frame().missed(), 1u);
  EXPECT_EQ(s.frame().sim_time(), 1.5);
}

TEST_F(OutboundQueueTest, EventsAndFramesLeaveInTheOrderTheyCame) {
  limits.frames_per_subscription = 8;
  OutboundQueue q(limits, metrics);
  q.add_subscription(1, "r1", Encoding::kBinary);
  q.push_frame(1, frame_body("r1", 0.1), 1);
  q.push_event(1, event_of(v1::EVENT_TYPE_TOUCHDOWN, 10));
  q.push_event(1, event_of(v1::EVENT_TYPE_LIFTOFF, 11));
  q.push_frame(1, frame_body("r1", 0.2), 2);
  q.push_event(1, event_of(v1::EVENT_TYPE_APEX, 12));
  EXPECT_EQ(drain(q), (std::vector<std::string>{"s1:f1", "s1:e10", "s1:e11", "s1:f2", "s1:e12"}));
}

TEST_F(OutboundQueueTest, SubscriptionsTakeTurns) {
  OutboundQueue q(limits, metrics);
  q.add_subscription(1, "r1", Encoding::kBinary);
  q.add_subscription(2, "r2", Encoding::kBinary);
  q.push_frame(1, frame_body("r1", 0.1), 1);
  q.push_frame(1, frame_body("r1", 0.2), 2);
  q.push_frame(2, frame_body("r2", 0.1), 1);
  q.push_frame(2, frame_body("r2", 0.2), 2);
  EXPECT_EQ(drain(q), (std::vector<std::string>{"s1:f1", "s2:f1", "s1:f2", "s2:f2"}));
}

TEST_F(OutboundQueueTest, OldestEventsAreDroppedBeyondTheLimitAndCounted) {
  OutboundQueue q(limits, metrics);  // 3 events per subscription
  q.add_subscription(1, "r1", Encoding::kBinary);
  for (int t = 1; t <= 5; ++t) q.push_event(1, event_of(v1::EVENT_TYPE_APEX, t));
  EXPECT_EQ(metrics.events_dropped_total.load(), 2u);
  OutboundQueue::Message m;
  std::vector<std::uint32_t> missed;
  std::vector<int> times;
  while (q.next(m)) {
    const v1::ServerMessage s = decoded(m);
    missed.push_back(s.event().missed());
    times.push_back(static_cast<int>(s.event().sim_time()));
  }
  EXPECT_EQ(times, (std::vector<int>{3, 4, 5}));
  // each event carries the count as it stood when it was queued
  EXPECT_EQ(missed, (std::vector<std::uint32_t>{0, 1, 2}));
}

TEST_F(OutboundQueueTest, TheConnectionsSendBudgetBoundsStreamBytes) {
  limits.frames_per_subscription = 100;
  const auto body = frame_body("r1", 0.1);
  limits.send_budget_bytes = static_cast<std::uint32_t>(body->size() * 2);
  OutboundQueue q(limits, metrics);
  q.add_subscription(1, "r1", Encoding::kBinary);
  q.add_subscription(2, "r1", Encoding::kBinary);
  q.push_frame(1, body, 1);
  q.push_frame(1, body, 2);
  EXPECT_EQ(q.stream_bytes(), body->size() * 2);
  // over budget: subscription 1's oldest frame gives way
  q.push_frame(1, body, 3);
  EXPECT_EQ(q.stream_bytes(), body->size() * 2);
  // subscription 2 has nothing queued to give way: its frame is dropped
  q.push_frame(2, body, 1);
  EXPECT_EQ(q.stream_bytes(), body->size() * 2);
  EXPECT_EQ(metrics.frames_dropped_total.load(), 2u);
  EXPECT_EQ(metrics.queue_bytes.load(), static_cast<std::int64_t>(body->size() * 2));

  EXPECT_EQ(drain(q), (std::vector<std::string>{"s1:f2", "s1:f3"}));
  EXPECT_EQ(q.stream_bytes(), 0u);
  q.push_frame(2, body, 2);
  OutboundQueue::Message m;
  ASSERT_TRUE(q.next(m));
  EXPECT_EQ(decoded(m).frame().missed(), 1u);
}

TEST_F(OutboundQueueTest, QueueBytesAreAccountedAndGivenBack) {
  {
    OutboundQueue q(limits, metrics);
    q.add_subscription(1, "r1", Encoding::kJson);
    q.push_control("0123456789", false);
    q.push_event(1, event_of(v1::EVENT_TYPE_APEX, 1));
    q.push_frame(1, std::make_shared<const std::string>(R"("runId":"r1")"), 1);
    EXPECT_EQ(q.control_bytes(), 10u);
    EXPECT_GT(q.stream_bytes(), 0u);
    EXPECT_EQ(metrics.queue_bytes.load(), static_cast<std::int64_t>(q.control_bytes() + q.stream_bytes()));
    OutboundQueue::Message m;
    ASSERT_TRUE(q.next(m));  // the control reply
    EXPECT_EQ(metrics.queue_bytes.load(), static_cast<std::int64_t>(q.stream_bytes()));
  }
  // what was still queued when the connection went
  EXPECT_EQ(metrics.queue_bytes.load(), 0);
}

TEST_F(OutboundQueueTest, AnUnsubscribedSubscriptionsMessagesAreDropped) {
  OutboundQueue q(limits, metrics);
  q.add_subscription(1, "r1", Encoding::kBinary);
  q.add_subscription(2, "r2", Encoding::kBinary);
  q.push_frame(1, frame_body("r1", 0.1), 1);
  q.push_event(1, event_of(v1::EVENT_TYPE_APEX, 1));
  q.push_frame(2, frame_body("r2", 0.1), 1);
  q.remove_subscription(1);
  EXPECT_EQ(q.run_of(1), nullptr);
  ASSERT_NE(q.run_of(2), nullptr);
  EXPECT_EQ(*q.run_of(2), "r2");
  // what arrives for it afterwards (already on its way from a worker) is ignored
  q.push_frame(1, frame_body("r1", 0.2), 2);
  EXPECT_EQ(drain(q), (std::vector<std::string>{"s2:f1"}));
  EXPECT_EQ(q.stream_bytes(), 0u);
  EXPECT_EQ(metrics.queue_bytes.load(), 0);
  EXPECT_EQ(q.subscription_count(), 1u);
}

TEST_F(OutboundQueueTest, ADeletedRunEndsItsSubscriptionOnceDrained) {
  OutboundQueue q(limits, metrics);
  q.add_subscription(1, "r1", Encoding::kBinary);
  q.push_frame(1, frame_body("r1", 0.1), 1);
  q.push_event(1, event_of(v1::EVENT_TYPE_DELETED, 2));
  EXPECT_NE(q.run_of(1), nullptr);
  EXPECT_EQ(drain(q), (std::vector<std::string>{"s1:f1", "s1:e2"}));
  EXPECT_EQ(q.run_of(1), nullptr);
  EXPECT_EQ(q.subscription_count(), 0u);
}

TEST_F(OutboundQueueTest, StoppedStreamsLetOnlyControlRepliesOut) {
  OutboundQueue q(limits, metrics);
  q.add_subscription(1, "r1", Encoding::kBinary);
  q.push_frame(1, frame_body("r1", 0.1), 1);
  q.stop_streams();
  q.push_frame(1, frame_body("r1", 0.2), 2);
  q.push_control(control_text("bye"), false);
  EXPECT_EQ(drain(q), (std::vector<std::string>{"c:bye"}));
}

TEST_F(OutboundQueueTest, TakingTheSubscriptionsForgetsThemAndTheirBytes) {
  OutboundQueue q(limits, metrics);
  q.add_subscription(3, "r1", Encoding::kBinary);
  q.add_subscription(4, "r2", Encoding::kBinary);
  q.push_frame(3, frame_body("r1", 0.1), 1);
  const auto taken = q.take_subscriptions();
  ASSERT_EQ(taken.size(), 2u);
  EXPECT_EQ(taken[0], (std::pair<std::uint64_t, std::string>{3, "r1"}));
  EXPECT_EQ(taken[1], (std::pair<std::uint64_t, std::string>{4, "r2"}));
  EXPECT_EQ(q.stream_bytes(), 0u);
  EXPECT_EQ(metrics.queue_bytes.load(), 0);
  OutboundQueue::Message m;
  EXPECT_FALSE(q.next(m));
}

}  // namespace
}  // namespace biped::server::net
