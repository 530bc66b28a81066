// A subscriber that stops reading: the server drops its frames (newest wins) instead of
// queueing them, another subscriber of the same run keeps its rate, and the run keeps its pace.

#include <gtest/gtest.h>

#include "server_fixture.hpp"
#include "stream_helpers.hpp"

namespace biped::test {
namespace {

TEST(SlowReader, KeepsMemoryBoundedAndOthersOnTime) {
  server::Config config = test_config();
  RunningServer server(config);
  WsClient owner(server.port());
  const std::string run = owner.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson)
                              .run_created().run().run_id();
  // the stalled reader: a tiny receive buffer and 16 subscriptions at 1 kHz, never read
  WsClient stalled(server.port(), 4096);
  for (int i = 0; i < 16; ++i) {
    std::string id = "s";
    id += std::to_string(i);
    stalled.send(server::encode(subscribe(id, run, 1000), Encoding::kJson), false);
  }
  WsClient good(server.port());
  const auto sub = good.request(subscribe("g", run, 50), Encoding::kBinary);
  ASSERT_TRUE(sub.has_subscribed());
  const double t0 = sub.subscribed().run().sim_time();

  // let the stalled connection fill its buffers, then watch for a while
  StreamLog warmup;
  read_stream(good, warmup, 1500ms, [](const StreamLog&) { return false; });
  const double rss_start = metric(server.port(), "process_resident_memory_bytes");
  const double dropped_start = metric(server.port(), "biped_frames_dropped_total");
  StreamLog log;
  const auto start = std::chrono::steady_clock::now();
  double max_queue = 0.0;
  for (int slice = 0; slice < 8; ++slice) {
    read_stream(good, log, 500ms, [](const StreamLog&) { return false; });
    max_queue = std::max(max_queue, metric(server.port(), "biped_queue_bytes"));
  }
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const double rss_end = metric(server.port(), "process_resident_memory_bytes");
  const double dropped_end = metric(server.port(), "biped_frames_dropped_total");

  // the stalled reader is being dropped, not buffered
  EXPECT_GT(dropped_end, dropped_start);
  EXPECT_LE(max_queue, static_cast<double>(config.limits.send_budget_bytes + config.limits.control_queue_bytes));
#if defined(__SANITIZE_ADDRESS__)
  // AddressSanitizer quarantines freed memory, so resident memory says nothing of what the
  // server keeps; the queue bound above is the check that holds in every build
  (void)rss_start;
  (void)rss_end;
#else
  EXPECT_LT(rss_end - rss_start, 16.0 * 1024 * 1024);
#endif
  // the good reader keeps (most of) its 50 Hz, with no gaps in its sequence beyond a few
  const double rate = static_cast<double>(log.frames.size()) / wall;
  EXPECT_GT(rate, 25.0) << log.frames.size() << " frames in " << wall << " s";
  ASSERT_FALSE(log.frames.empty());
  EXPECT_LE(log.frames.rbegin()->second.missed(), log.frames.size() / 10 + 2);
  // the run keeps real time
  const double sim_advance = log.frames.rbegin()->second.sim_time() - t0;
  const double wall_total = wall + 1.5;
  EXPECT_GT(sim_advance, 0.8 * wall_total) << sim_advance << " s simulated in " << wall_total << " s";
  EXPECT_LT(sim_advance, 1.2 * wall_total + 0.1);
}

}  // namespace
}  // namespace biped::test
