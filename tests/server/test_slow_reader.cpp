// Readers that fall behind, over real sockets. A subscriber that stops reading: the server drops
// its frames (newest wins) instead of queueing them, another subscriber of the same run keeps
// its rate, and the run keeps its pace; when it reads again its frames are fresh, and `missed`
// says how many it lost. A subscriber that keeps up on a loaded server loses none.

#include <gtest/gtest.h>
#include <poll.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <functional>
#include <iostream>
#include <mutex>
#include <thread>
#include <vector>

#include "raw_socket.hpp"
#include "server_fixture.hpp"
#include "stream_helpers.hpp"

namespace biped::test {
namespace {

double unix_now() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

// A WebSocket client over a raw socket, so that the test sees the byte stream: where each
// message began in it and when it arrived, and what is still in the kernel's receive buffer.
class ByteStreamClient {
 public:
  /// One server message and where it was: its first byte's offset in the stream (after the
  /// upgrade response) and the wall time (Unix, s) the read that completed it returned.
  struct Arrival {
    v1::ServerMessage message;
    std::size_t offset = 0;
    double arrived_unix_s = 0.0;
  };

  ByteStreamClient(std::uint16_t port, int receive_buffer) : socket_(port, receive_buffer) {
    socket_.send(upgrade_request("/ws"));
    bytes_ = socket_.read(5s, "\r\n\r\n");
    if (http_status(bytes_) != 101) throw std::runtime_error("no 101: " + bytes_.substr(0, 200));
    bytes_.erase(0, bytes_.find("\r\n\r\n") + 4);
  }

  void send(const v1::ClientMessage& m, Encoding encoding) {
    const std::string data = server::encode(m, encoding);
    socket_.send(ws_frame(encoding == Encoding::kBinary ? 0x2 : 0x1, data));
  }

  /// Reads for up to `timeout`, handing every whole message to `on` until it returns true.
  /// False at the timeout or when the server closed.
  bool read(std::chrono::milliseconds timeout, const std::function<bool(Arrival&&)>& on) {
    const auto deadline = std::chrono::steady_clock::now() + timeout;
    for (bool looked = false;; looked = true) {
      while (auto f = server_frame_at(bytes_)) {
        Arrival a;
        a.offset = offset_;
        a.arrived_unix_s = arrived_unix_s_;
        const bool message = f->opcode == 0x1 || f->opcode == 0x2;
        if (message && !server::decode(f->payload, f->opcode == 0x2 ? Encoding::kBinary : Encoding::kJson, a.message)) {
          throw std::runtime_error("undecodable server message at offset " + std::to_string(offset_));
        }
        offset_ += f->size;
        bytes_.erase(0, f->size);
        if (message && on(std::move(a))) return true;
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
      if (looked && left.count() <= 0) return false;  // (a zero timeout still takes what has arrived)
      const std::string more = socket_.read_some(64 * 1024, std::max(left, 0ms));
      if (more.empty()) {
        if (socket_.peer_closed()) return false;
        continue;
      }
      arrived_unix_s_ = unix_now();
      bytes_ += more;
    }
  }

  /// The offset the stream will have reached once every byte already in this client's kernel
  /// receive buffer has been read: what was on its way before the server could choose.
  std::size_t offset_after_received() const { return offset_ + bytes_.size() + socket_.unread_bytes(); }
  std::size_t unread_bytes() const { return socket_.unread_bytes(); }

 private:
  RawSocket socket_;
  std::string bytes_;  // read, not yet a whole message
  std::size_t offset_ = 0;  // stream offset of bytes_[0]
  double arrived_unix_s_ = 0.0;
};

// The seconds of frames a subscription at `hz` keeps (docs/protocol.md, "Slow readers").
double queue_seconds(const server::Limits& limits, double hz) {
  const double frames = std::max(static_cast<double>(limits.frames_per_subscription), std::ceil(hz * limits.frame_queue_s));
  return frames / hz;
}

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

// The user's case: 100 Hz, a 4 KiB receive buffer, not reading for seconds. What the kernel
// had already delivered into the reader's receive buffer is old and unavoidable; every frame
// after it must be fresh (no older than two frame intervals and the server's queue), because
// the server's queue, where newest wins, is the only queue; and the frames lost meanwhile are
// all counted: the gaps in seq are exactly the growth of `missed`.
TEST(SlowReader, AStalledReaderResumesWithFreshFramesAndCountsWhatItMissed) {
  server::Config config = test_config();
  config.demo_run = false;
  RunningServer server(config);
  WsClient owner(server.port());
  const std::string run = owner.request(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kJson)
                              .run_created().run().run_id();
  constexpr double kHz = 100.0;
  ByteStreamClient reader(server.port(), 4096);
  reader.send(subscribe("s", run, kHz), Encoding::kJson);
  double wall_start = 0.0;
  double interval = 0.0;
  ASSERT_TRUE(reader.read(5s, [&](ByteStreamClient::Arrival&& a) {
    if (!a.message.has_subscribed()) return false;
    wall_start = a.message.subscribed().run().wall_start_unix_s();
    interval = a.message.subscribed().frame_interval_s();
    return true;
  }));
  ASSERT_GT(wall_start, 0.0);
  ASSERT_DOUBLE_EQ(interval, 1.0 / kHz);

  // how late a frame arrived: its run is real time, so its simulated instant was due at
  // wall_start + sim_time
  std::vector<ByteStreamClient::Arrival> frames;
  auto keep = [&](ByteStreamClient::Arrival&& a) {
    if (a.message.has_frame()) frames.push_back(std::move(a));
    return false;
  };
  auto age = [&](const ByteStreamClient::Arrival& a) {
    return a.arrived_unix_s - (wall_start + a.message.frame().sim_time());
  };
  reader.read(1s, keep);
  const std::size_t read_before = frames.size();
  EXPECT_GT(read_before, 50u);

  // the reader stalls
  std::this_thread::sleep_for(8s);
  const std::size_t in_receive_buffer = reader.unread_bytes();
  const std::size_t fresh_from = reader.offset_after_received();
  reader.read(1500ms, keep);
  ASSERT_GT(frames.size(), read_before);

  // fresh after the bytes already received
  const double bound = 2.0 * interval + queue_seconds(config.limits, kHz);
  const double tolerance = 0.1;  // a shared 2-core machine
  std::size_t stale = 0, after = 0;
  double oldest_received = 0.0, oldest_after = 0.0;
  for (std::size_t i = read_before; i < frames.size(); ++i) {
    const double late = age(frames[i]);
    if (frames[i].offset < fresh_from) {
      ++stale;
      oldest_received = std::max(oldest_received, late);
      continue;
    }
    ++after;
    oldest_after = std::max(oldest_after, late);
    EXPECT_LE(late, bound + tolerance) << "frame seq " << frames[i].message.frame().seq() << " at offset "
                                       << frames[i].offset << " (fresh from " << fresh_from << ")";
  }
  EXPECT_GT(after, 100u) << "frames after the resume";
  EXPECT_LE(stale, in_receive_buffer / 100 + 1) << "the frames already on their way fit in those bytes";

  // every frame lost is counted: the gaps in seq are the growth of `missed`, frame by frame
  std::uint64_t gaps = 0;
  const std::uint32_t missed_first = frames.front().message.frame().missed();
  for (std::size_t i = 1; i < frames.size(); ++i) {
    const v1::Frame& previous = frames[i - 1].message.frame();
    const v1::Frame& f = frames[i].message.frame();
    ASSERT_GT(f.seq(), previous.seq());
    gaps += f.seq() - previous.seq() - 1;
    ASSERT_EQ(f.missed() - missed_first, gaps) << "frame seq " << f.seq();
  }
  EXPECT_GT(gaps, 400u) << "the stall dropped frames";
  char figure[256];
  std::snprintf(figure, sizeof figure,
                "receive buffer %zu bytes (%zu frames, up to %.2f s old); then %zu frames, the oldest %.3f s "
                "(bound %.3f s); %llu missed",
                in_receive_buffer, stale, oldest_received, after, oldest_after, bound,
                static_cast<unsigned long long>(gaps));
  std::cout << figure << '\n';
  RecordProperty("oldest_after_resume_ms", std::to_string(oldest_after * 1e3));
}

// Many real-time runs streamed at 100 Hz to connections that read everything (the load
// generator's pattern, bench/load), and one more reader at 100 Hz that keeps up. Its run's
// worker stops once for 250 ms, as a loaded machine stops a thread now and then; the run then
// catches up, and the frames of that quarter second come at once. The reader still gets every
// frame, late: its subscription keeps half a second of frames (frame-queue-time), where four
// frames (40 ms at 100 Hz, the count alone) would have lost most of them. A frame may be lost
// only to a stall longer than that, and then the reader's frames show it (one arrives that
// late) and `missed` counts it.
TEST(SlowReader, AReaderThatKeepsUpOnALoadedServerLosesNothingToAShortStall) {
  constexpr double kHz = 100.0;
  constexpr auto kStall = 250ms;
  std::mutex stall_mu;
  std::string stall_run;
  long stall_tick = -1;
  server::Config config = test_config();
  config.demo_run = false;
  config.fault_before_tick = [&](const std::string& run_id, long tick) {
    {
      std::lock_guard lock(stall_mu);
      if (run_id != stall_run || tick != stall_tick) return;
    }
    std::this_thread::sleep_for(kStall);
  };
  const double queue = queue_seconds(config.limits, kHz);
  ASSERT_GT(queue, std::chrono::duration<double>(kStall).count() + 0.1) << "the queue outlasts the stall";
  RunningServer server(config);
  // the load: 16 connections with 10 runs each, every run streamed at 100 Hz (16 000 frames/s);
  // a sanitized server is several times slower, and 6 connections load it as much
  const int kLoadConnections = BIPED_SANITIZED ? 6 : 16;
  constexpr int kRunsPerConnection = 10;
  std::vector<std::unique_ptr<ByteStreamClient>> load;
  for (int c = 0; c < kLoadConnections; ++c) {
    auto client = std::make_unique<ByteStreamClient>(server.port(), 0);
    for (int r = 0; r < kRunsPerConnection; ++r) {
      client->send(create_run("c", 0.0, v1::PACING_REALTIME), Encoding::kBinary);
      std::string run;
      ASSERT_TRUE(client->read(5s, [&](ByteStreamClient::Arrival&& a) {
        if (a.message.has_error()) throw std::runtime_error(a.message.error().message());
        if (!a.message.has_run_created()) return false;
        run = a.message.run_created().run().run_id();
        return true;
      }));
      client->send(subscribe("s", run, 100), Encoding::kBinary);
    }
    load.push_back(std::move(client));
  }
  std::atomic<bool> stop{false};
  std::atomic<std::uint64_t> load_frames{0};
  std::thread drain([&] {
    while (!stop) {
      for (auto& c : load) {
        c->read(0ms, [&](ByteStreamClient::Arrival&& a) {
          if (a.message.has_frame()) load_frames.fetch_add(1, std::memory_order_relaxed);
          return false;
        });
      }
      std::this_thread::sleep_for(1ms);
    }
  });

  WsClient reader(server.port());
  const std::string run = reader.request(create_run("mine", 0.0, v1::PACING_REALTIME), Encoding::kBinary)
                              .run_created().run().run_id();
  const auto sub = reader.request(subscribe("m", run, kHz), Encoding::kBinary);
  ASSERT_TRUE(sub.has_subscribed());
  const double wall_start = sub.subscribed().run().wall_start_unix_s();
  {
    std::lock_guard lock(stall_mu);
    stall_run = run;
    stall_tick = std::lround((sub.subscribed().run().sim_time() + 3.0) / 1e-3);
  }
  // a second to settle, then 7 s (the stall 2 s in), noting how late each frame arrives
  struct Arrived {
    v1::Frame frame;
    double late_s = 0.0;
  };
  std::vector<Arrived> frames;
  auto read_for = [&](std::chrono::milliseconds d) {
    const auto end = std::chrono::steady_clock::now() + d;
    while (std::chrono::steady_clock::now() < end) {
      auto m = reader.next_stream(100ms);
      if (m && m->has_frame()) frames.push_back({m->frame(), unix_now() - (wall_start + m->frame().sim_time())});
    }
  };
  read_for(1s);
  frames.clear();
  const std::uint64_t load_start = load_frames.load();
  const auto start = std::chrono::steady_clock::now();
  read_for(7s);
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const double load_rate = static_cast<double>(load_frames.load() - load_start) / wall;
  stop = true;
  drain.join();

  // enough of the run to judge: more than 2 s of its simulated time (700 frames when the server
  // keeps real time; fewer when the machine is so loaded that the run's clock slips, which is
  // counted apart and loses no frame)
  ASSERT_GE(frames.size(), 2u);
  ASSERT_GT(frames.back().frame.sim_time() - frames.front().frame.sim_time(), 2.0) << frames.size() << " frames";
  std::uint64_t gaps = 0;
  double latest = 0.0;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    latest = std::max(latest, frames[i].late_s);
    if (i > 0) {
      ASSERT_GT(frames[i].frame.seq(), frames[i - 1].frame.seq());
      gaps += frames[i].frame.seq() - frames[i - 1].frame.seq() - 1;
    }
  }
  const std::uint64_t missed = frames.back().frame.missed() - frames.front().frame.missed();
  std::cout << frames.size() << " frames at 100 Hz, " << missed << " missed, the latest " << latest * 1e3
            << " ms late (queue " << queue * 1e3 << " ms), beside " << static_cast<long>(load_rate)
            << " frames/s of load\n";
  RecordProperty("latest_frame_ms", std::to_string(latest * 1e3));
  EXPECT_GT(latest, 0.8 * std::chrono::duration<double>(kStall).count()) << "the stall made frames late";
  EXPECT_EQ(missed, gaps) << "every lost frame is counted";
  if (latest < 0.9 * queue) {
    EXPECT_EQ(gaps, 0u) << "no frame is lost to a stall shorter than the queue";
  } else {
    // the machine stopped this process for longer than the queue: frames lost are then right
    std::cout << "(a stall longer than the queue: " << gaps << " frames lost)\n";
  }
  if (BIPED_SANITIZED) {
    // a sanitized server cannot keep 60 real-time runs at 100 Hz (their clocks slip, counted
    // apart): the load is what it made, and what this test checks above holds all the same
    EXPECT_GT(load_rate, 0.0) << "the load was read";
  } else {
    EXPECT_GT(load_rate, 0.8 * kLoadConnections * kRunsPerConnection * kHz) << "the load was read";
  }
}

}  // namespace
}  // namespace biped::test
