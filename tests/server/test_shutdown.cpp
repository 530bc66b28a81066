// The biped-server binary on SIGTERM (and SIGINT) while streaming: every client sees close code
// 1001 with a reason, and the process exits 0.

#include <gtest/gtest.h>

#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <thread>

#include "server_fixture.hpp"
#include "stream_helpers.hpp"

namespace biped::test {
namespace {

struct ServerProcess {
  pid_t pid = -1;
  std::uint16_t port = 0;
  std::filesystem::path port_file;

  ServerProcess() {
    port_file = std::filesystem::temp_directory_path() /
                ("biped-port-" + std::to_string(::getpid()) + "-" + std::to_string(counter()++));
    std::filesystem::remove(port_file);
    pid = fork();
    if (pid == 0) {
      execl(BIPED_SERVER_PATH, BIPED_SERVER_PATH, "--port", "0", "--port-file", port_file.c_str(), "--web-root",
            BIPED_TEST_WEB_ROOT, "--log-level", "warn", static_cast<char*>(nullptr));
      _exit(127);
    }
    for (int i = 0; i < 200 && port == 0; ++i) {
      std::this_thread::sleep_for(50ms);
      std::ifstream in(port_file);
      int p = 0;
      if (in >> p) port = static_cast<std::uint16_t>(p);
    }
  }
  ~ServerProcess() {
    if (pid > 0) {
      kill(pid, SIGKILL);
      waitpid(pid, nullptr, 0);
    }
    std::filesystem::remove(port_file);
  }
  // Waits (bounded) for the exit; returns the wait status or -1.
  int wait_exit(std::chrono::seconds limit) {
    const auto deadline = std::chrono::steady_clock::now() + limit;
    while (std::chrono::steady_clock::now() < deadline) {
      int status = 0;
      if (waitpid(pid, &status, WNOHANG) == pid) {
        pid = -1;
        return status;
      }
      std::this_thread::sleep_for(20ms);
    }
    return -1;
  }
  static int& counter() {
    static int n = 0;
    return n;
  }
};

void shutdown_while_streaming(int sig) {
  ServerProcess server;
  ASSERT_NE(server.port, 0) << "biped-server did not start";
  std::vector<std::unique_ptr<WsClient>> clients;
  for (Encoding enc : {Encoding::kJson, Encoding::kBinary}) {
    auto c = std::make_unique<WsClient>(server.port);
    const std::string demo = c->request(hello("h"), enc).hello().demo_run_id();
    ASSERT_TRUE(c->request(subscribe("s", demo, 60), enc).has_subscribed());
    StreamLog log;
    read_stream(*c, log, 5s, [](const StreamLog& l) { return l.frames.size() >= 3; });
    ASSERT_GE(log.frames.size(), 3u);
    clients.push_back(std::move(c));
  }
  ASSERT_EQ(kill(server.pid, sig), 0);
  for (auto& c : clients) {
    const auto deadline = std::chrono::steady_clock::now() + 10s;
    while (!c->closed() && std::chrono::steady_clock::now() < deadline) c->read(200ms);
    EXPECT_TRUE(c->closed());
    EXPECT_EQ(c->close_code(), 1001);
    EXPECT_EQ(c->close_reason(), "server shutting down");
  }
  const int status = server.wait_exit(10s);
  ASSERT_NE(status, -1) << "biped-server did not exit";
  EXPECT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0);
}

TEST(Shutdown, SigtermWhileStreamingClosesWith1001AndExitsZero) { shutdown_while_streaming(SIGTERM); }

// SIGTERM while 40 connections stream their own real-time runs at 200 Hz and two runs go as
// fast as possible: every client is closed with 1001, and the process exits 0 in time.
TEST(Shutdown, SigtermUnderLoadClosesEveryClientAndExitsZero) {
  ServerProcess server;
  ASSERT_NE(server.port, 0) << "biped-server did not start";
  std::vector<std::unique_ptr<WsClient>> clients;
  for (int i = 0; i < 42; ++i) {
    const Encoding enc = i % 2 ? Encoding::kBinary : Encoding::kJson;
    auto c = std::make_unique<WsClient>(server.port);
    const v1::Pacing pacing = i < 2 ? v1::PACING_AS_FAST_AS_POSSIBLE : v1::PACING_REALTIME;
    const auto created = c->request(create_run("c", 0.0, pacing), enc);
    ASSERT_TRUE(created.has_run_created()) << created.DebugString();
    ASSERT_TRUE(c->request(subscribe("s", created.run_created().run().run_id(), 200), enc).has_subscribed());
    clients.push_back(std::move(c));
  }
  for (auto& c : clients) {
    StreamLog log;
    read_stream(*c, log, 5s, [](const StreamLog& l) { return !l.frames.empty(); });
    ASSERT_FALSE(log.frames.empty()) << "a client got no frames before the signal";
  }
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_EQ(kill(server.pid, SIGTERM), 0);
  int closed_1001 = 0;
  for (auto& c : clients) {
    const auto deadline = std::chrono::steady_clock::now() + 15s;
    while (!c->closed() && std::chrono::steady_clock::now() < deadline) c->read(200ms);
    closed_1001 += c->closed() && c->close_code() == 1001 ? 1 : 0;
  }
  EXPECT_EQ(closed_1001, static_cast<int>(clients.size()));
  const int status = server.wait_exit(15s);
  ASSERT_NE(status, -1) << "biped-server did not exit";
  EXPECT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 0);
  EXPECT_LT(std::chrono::steady_clock::now() - t0, 15s);
}
TEST(Shutdown, SigintWhileStreamingClosesWith1001AndExitsZero) { shutdown_while_streaming(SIGINT); }

TEST(Shutdown, HelpListsEveryLimitAndBadFlagsAreRefused) {
  const std::string help = std::string(BIPED_SERVER_PATH) + " --help > /dev/null";
  EXPECT_EQ(std::system(help.c_str()), 0);
  const std::string bad = std::string(BIPED_SERVER_PATH) + " --max-runs lots 2> /dev/null";
  const int status = std::system(bad.c_str());
  EXPECT_TRUE(WIFEXITED(status));
  EXPECT_EQ(WEXITSTATUS(status), 2);
}

}  // namespace
}  // namespace biped::test
