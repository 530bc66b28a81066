// Determinism under load: 50 runs at once, each on its own connection with a subscriber, stream
// exactly the core's frames and download exactly biped-sim's trajectory and summary.

#include <gtest/gtest.h>
#include <google/protobuf/util/message_differencer.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "server_fixture.hpp"
#include "stream_helpers.hpp"
#include "temp_files.hpp"

namespace biped::test {
namespace {

namespace pb = google::protobuf;
constexpr int kRuns = 50;
constexpr double kDuration = 3.0;
constexpr long kEvery = 100;  // ticks between frames

double stance_force(int i) { return 1300.0 + 4.0 * i; }

TEST(Determinism, FiftyConcurrentRunsMatchTheCoreAndBipedSim) {
  server::Config config = test_config();
  config.limits.max_runs = 200;
  RunningServer server(config);

  struct Client {
    std::unique_ptr<WsClient> ws;
    std::string run;
    StreamLog log;
  };
  std::vector<Client> clients(kRuns);
  // every run is created paused and subscribed before any starts, so all 50 step together
  for (int i = 0; i < kRuns; ++i) {
    Client& c = clients[static_cast<size_t>(i)];
    c.ws = std::make_unique<WsClient>(server.port());
    const bool afap = i % 2 == 0;
    v1::ClientMessage create = afap ? create_run("c", kDuration, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true)
                                    : create_run("c", kDuration, v1::PACING_MULTIPLE, 10.0, true);
    auto* p = create.mutable_create_run()->add_params();
    p->set_key("stance_force");
    p->set_number(stance_force(i));
    const Encoding enc = i % 4 < 2 ? Encoding::kJson : Encoding::kBinary;
    const auto reply = c.ws->request(create, enc);
    ASSERT_TRUE(reply.has_run_created()) << reply.DebugString();
    c.run = reply.run_created().run().run_id();
    // kEvery ticks: 10 frames per simulated second, so 100 Hz at x10
    const auto sub = c.ws->request(subscribe("s", c.run, afap ? 10.0 : 100.0), enc);
    ASSERT_TRUE(sub.has_subscribed()) << sub.DebugString();
    ASSERT_DOUBLE_EQ(sub.subscribed().frame_interval_s(), kEvery * 1e-3);
  }
  for (int i = 0; i < kRuns; ++i) {
    Client& c = clients[static_cast<size_t>(i)];
    const Encoding enc = i % 4 < 2 ? Encoding::kJson : Encoding::kBinary;
    ASSERT_TRUE(c.ws->request(control("go", c.run, v1::CONTROL_ACTION_RESUME), enc).has_controlled());
  }
  std::vector<std::thread> readers;
  for (auto& c : clients) {
    readers.emplace_back([&c] { read_stream(*c.ws, c.log, 120s); });
  }
  for (auto& t : readers) t.join();

  const auto dir = std::filesystem::temp_directory_path() / ("biped-determinism-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  size_t received = 0, expected = 0;
  for (int i = 0; i < kRuns; ++i) {
    Client& c = clients[static_cast<size_t>(i)];
    SCOPED_TRACE("run " + c.run);
    ASSERT_TRUE(c.log.ended);
    ASSERT_FALSE(c.log.events.empty());
    EXPECT_EQ(c.log.events.back().type(), v1::EVENT_TYPE_FINISHED);
    // streamed frames: exactly the core's at the same ticks
    const CoreRun core = run_core("steady", {{"stance_force", stance_force(i)}}, kDuration, kEvery);
    // a reader may miss frames (newest wins, the more so for an as-fast-as-possible run), but
    // never the last one, which comes before the finished event
    ASSERT_FALSE(c.log.frames.empty());
    EXPECT_EQ(c.log.frames.rbegin()->first, core.frames.rbegin()->first);
    received += c.log.frames.size();
    expected += core.frames.size();
    for (const auto& [seq, frame] : c.log.frames) {
      ASSERT_TRUE(core.frames.count(seq)) << seq;
      EXPECT_TRUE(pb::util::MessageDifferencer::Equals(content(frame), core.frames.at(seq))) << "seq " << seq;
    }
    // downloads: byte for byte what biped-sim writes for the same inputs
    const auto csv = dir / ("run" + std::to_string(i) + ".csv");
    const auto summary = dir / ("run" + std::to_string(i) + ".json");
    std::ostringstream cmd;
    cmd << BIPED_SIM_PATH << " run steady --set stance_force=" << stance_force(i) << " --duration " << kDuration
        << " --csv " << csv << " --summary " << summary << " --quiet";
    ASSERT_EQ(std::system(cmd.str().c_str()), 0) << cmd.str();
    const HttpResult got_csv = http_get(server.port(), "/runs/" + c.run + "/trajectory.csv");
    ASSERT_EQ(got_csv.status, 200);
    EXPECT_TRUE(got_csv.body == read_file(csv)) << "trajectory differs from biped-sim";
    const HttpResult got_summary = http_get(server.port(), "/runs/" + c.run + "/summary.json");
    ASSERT_EQ(got_summary.status, 200);
    EXPECT_EQ(got_summary.body, read_file(summary));
  }
  std::printf("frames received %zu of %zu, every one identical to the core's\n", received, expected);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace biped::test
