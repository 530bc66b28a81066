// A download's memory: a one-hour run's trajectory (3.6 million rows, about 700 MB of CSV) is
// streamed as it is replayed, so the server's resident memory grows by a bounded amount (the
// pieces in flight), not by the body. The client here reads and discards, so the growth
// measured is the server's.

#include <gtest/gtest.h>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <fstream>
#include <string>
#include <thread>

#include "server_fixture.hpp"

namespace biped::test {
namespace {

using namespace std::chrono_literals;

#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
constexpr double kRunSeconds = 600.0;  // a sanitizer build replays about ten times slower
#else
constexpr double kRunSeconds = 3600.0;
#endif

long rss_kib() {
  std::ifstream in("/proc/self/status");
  std::string key;
  while (in >> key) {
    if (key == "VmRSS:") {
      long kib = 0;
      in >> kib;
      return kib;
    }
    std::getline(in, key);
  }
  return -1;
}

std::string finished_run(WsClient& c, double seconds) {
  v1::ClientMessage create = create_run("long", seconds, v1::PACING_AS_FAST_AS_POSSIBLE);
  const std::string run = c.request(create, Encoding::kBinary).run_created().run().run_id();
  for (int i = 0; i < 3000; ++i) {
    if (c.request(get_run("g", run), Encoding::kBinary).run().run().status() == v1::RUN_STATUS_FINISHED) return run;
    std::this_thread::sleep_for(100ms);
  }
  throw std::runtime_error("run " + run + " did not finish");
}

TEST(DownloadMemory, AOneHourTrajectoryCostsTheServerBoundedMemory) {
  server::Config config = test_config();
  config.demo_run = false;
  config.limits.max_csv_rows = 4'000'000;
  RunningServer server(config);
  WsClient c(server.port());
  const std::string run = finished_run(c, kRunSeconds);

  const long before = rss_kib();
  std::atomic<long> peak{before};
  std::atomic<bool> reading{true};
  std::thread sampler([&] {
    while (reading) {
      const long now = rss_kib();
      if (now > peak) peak = now;
      std::this_thread::sleep_for(20ms);
    }
  });

  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(server.port());
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  const std::string req = "GET /runs/" + run + "/trajectory.csv HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
  ASSERT_EQ(::send(fd, req.data(), req.size(), 0), static_cast<ssize_t>(req.size()));
  // read to the end, keeping only what is needed to check it: the head, the newlines, the tail
  std::string head, tail;
  long long bytes = 0, newlines = 0;
  char buf[1 << 16];
  const auto t0 = std::chrono::steady_clock::now();
  for (;;) {
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) break;
    if (head.size() < 512) head.append(buf, static_cast<size_t>(std::min<ssize_t>(n, 512)));
    for (ssize_t i = 0; i < n; ++i) newlines += buf[i] == '\n';
    tail.append(buf, static_cast<size_t>(n));
    if (tail.size() > 4096) tail.erase(0, tail.size() - 4096);
    bytes += n;
  }
  ::close(fd);
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  reading = false;
  sampler.join();

  EXPECT_EQ(head.rfind("HTTP/1.1 200", 0), 0u) << head.substr(0, 200);
  EXPECT_NE(head.find("Transfer-Encoding: chunked"), std::string::npos) << head.substr(0, 300);
  ASSERT_GE(tail.size(), 5u);
  EXPECT_EQ(tail.substr(tail.size() - 5), "0\r\n\r\n") << "the body's last chunk";
  char last_row[32];
  std::snprintf(last_row, sizeof last_row, "\n%.6f,", kRunSeconds);
  EXPECT_NE(tail.find(last_row), std::string::npos) << "the last row is the run's end";
  // a row per tick and the header, beside the chunks' own lines
  EXPECT_GT(newlines, static_cast<long long>(kRunSeconds * 1000));
  const double growth_mib = static_cast<double>(peak - before) / 1024.0;
  std::cout << "downloaded " << bytes / (1024 * 1024) << " MiB (" << kRunSeconds << " s run) in " << took
            << " s; resident memory " << before / 1024 << " MiB before, peak growth " << growth_mib << " MiB\n";
  RecordProperty("download_mib", std::to_string(bytes / (1024 * 1024)));
  RecordProperty("rss_growth_mib", std::to_string(growth_mib));
  if (BIPED_SANITIZED) return;  // AddressSanitizer's quarantine keeps freed memory resident
  EXPECT_LT(growth_mib, 32.0) << "of a " << bytes / (1024 * 1024) << " MiB download";
}

}  // namespace
}  // namespace biped::test
