// Run recordings: the writer and reader round trip; a recording cut at every byte, a byte
// flipped anywhere, garbage and empty files are reported at the right record and never crash
// the reader; a server with --data-dir records a run with live changes that replays from the
// file's request and change log row for row, keeps it listed past its retention and after a
// restart, and deletes the file with the run.

#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>

#include "biped/io/run_record.hpp"
#include "biped/scenario.hpp"
#include "biped/server/recording.hpp"
#include "server_fixture.hpp"
#include "temp_files.hpp"

namespace biped::test {
namespace {

namespace fs = std::filesystem;
namespace rec = server::recording;

void write_file(const fs::path& p, const std::string& bytes) {
  std::ofstream out(p, std::ios::binary | std::ios::trunc);
  out << bytes;
}

// Byte offsets where each record of a well-formed recording ends (the first is the magic's end).
std::vector<size_t> record_ends(const std::string& bytes) {
  std::vector<size_t> ends = {rec::kMagic.size()};
  size_t at = rec::kMagic.size();
  while (at + 8 <= bytes.size()) {
    std::uint32_t length;
    std::memcpy(&length, bytes.data() + at, 4);
    at += 8 + length;
    ends.push_back(at);
  }
  EXPECT_EQ(at, bytes.size());
  return ends;
}

struct Sample {
  std::string bytes;
  std::vector<rec::Row> rows;
  std::vector<size_t> rows_before;  // rows in the records before end i (same indexing as ends)
  std::vector<size_t> ends;
};

// A steady run of `ticks` ticks recorded by the writer, with a live change at `change_tick`,
// step records at each touchdown and liftoff (and one at `step_tick`), and an end record.
Sample record_sample(const fs::path& file, long ticks, long change_tick, long step_tick) {
  auto model = std::make_shared<const Model>();
  const Scenario& sc = find_scenario("steady");
  RunConfig config = sc.config;
  config.duration = 0.0;
  Simulation sim(model, config, scenario_schedule(sc, config));
  const nlohmann::json header = {{"format", 1}, {"run_id", "r7"}, {"scenario", "steady"}};
  Sample out;
  {
    rec::Writer w(file, header, sim.frame(), sim.state().memory.lead_leg);
    out.rows.push_back(rec::Row::from(sim.frame(), sim.state().memory.lead_leg));
    for (long k = 1; k <= ticks; ++k) {
      if (k - 1 == change_tick) {
        sim.set_param("stance_force", 1420.0);
        w.change({k - 1, sim.state().t, "stance_force", false, "", 1420.0});
      }
      sim.advance_to(static_cast<double>(k) * 1e-3);
      w.row(sim.frame(), sim.state().memory.lead_leg);
      out.rows.push_back(rec::Row::from(sim.frame(), sim.state().memory.lead_leg));
      bool stepped = false;
      for (const Event* e = sim.events_begin(); e != sim.events_end(); ++e) {
        if (e->type == EventType::kTouchdown || e->type == EventType::kLiftoff) {
          w.step(to_string(e->type), k, e->t, e->step);
          stepped = true;
        }
      }
      if (k == step_tick) {
        w.step("touchdown", k, sim.state().t, sim.last_step());
        stepped = true;
      }
      if (stepped) w.flush();
    }
    w.end({{"status", "RUN_STATUS_FINISHED"}, {"outcome", ""}, {"tick", ticks}, {"t", sim.state().t}});
  }
  out.bytes = read_file(file);
  out.ends = record_ends(out.bytes);
  // rows per record, from the reader's view of each whole prefix
  for (size_t end : out.ends) {
    out.rows_before.push_back(static_cast<size_t>(rec::parse(out.bytes.substr(0, end), false).row_count));
  }
  return out;
}

TEST(Recording, Crc32cMatchesTheStandardAndItsTableVersion) {
  EXPECT_EQ(rec::crc32c("123456789"), 0xE3069283u);  // the CRC-32C check value
  EXPECT_EQ(rec::crc32c_portable("123456789"), 0xE3069283u);
  EXPECT_EQ(rec::crc32c(""), 0u);
  // continuing a checksum over pieces gives the checksum of the whole
  const std::string text = "the quick brown fox jumps over the lazy dog, twice over and more";
  EXPECT_EQ(rec::crc32c(text.substr(13), rec::crc32c(text.substr(0, 13))), rec::crc32c(text));
  std::mt19937 random(7);
  std::string bytes(5000, '\0');
  for (char& c : bytes) c = static_cast<char>(random() & 0xFF);
  for (size_t start = 0; start < 9; ++start) {
    for (size_t n : {0, 1, 7, 8, 9, 63, 64, 65, 1000, 4990}) {
      const std::string_view piece = std::string_view(bytes).substr(start, n);
      ASSERT_EQ(rec::crc32c(piece), rec::crc32c_portable(piece)) << start << " " << n;
    }
  }
}

TEST(Recording, WriterAndReaderRoundTrip) {
  TempDir dir("recording-roundtrip");
  const fs::path file = dir.path / "r7.bipedrun";
  // 1.5 s: full batches of rows, real touchdowns and liftoffs, a change
  const Sample s = record_sample(file, 1500, 400, -1);
  const rec::Recording r = rec::read(file, true);
  EXPECT_EQ(r.damage, "");
  EXPECT_EQ(r.good_bytes, s.bytes.size());
  EXPECT_EQ(r.records, s.ends.size() - 1);
  EXPECT_EQ(r.header.at("run_id"), "r7");
  ASSERT_EQ(r.rows.size(), s.rows.size());
  EXPECT_EQ(r.row_count, 1501);
  for (size_t k = 0; k < s.rows.size(); ++k) {
    ASSERT_TRUE(r.rows[k] == s.rows[k]) << "row " << k;
    // the CSV row of a recorded row is io::csv_row of the frame, bit for bit
    ASSERT_EQ(r.rows[k].csv(), io::csv_row(s.rows[k].frame(), s.rows[k].landing_leg()));
  }
  ASSERT_EQ(r.changes.size(), 1u);
  EXPECT_EQ(r.changes[0].tick, 400);
  EXPECT_EQ(r.changes[0].key, "stance_force");
  EXPECT_EQ(r.changes[0].number, 1420.0);
  EXPECT_GE(r.step_count, 2u);
  ASSERT_TRUE(r.last_step.has_value());
  ASSERT_TRUE(r.end.is_object());
  EXPECT_EQ(r.end.at("status"), "RUN_STATUS_FINISHED");
  EXPECT_GT(r.mean_speed, 2.0);
  // the writer refuses to overwrite a recording
  EXPECT_THROW({ rec::Writer again(file, nlohmann::json::object(), s.rows[0].frame(), 0); }, std::system_error);
}

// A model with knees: its rows carry both knees (format 3, row_fields 22), and the frames and CSV
// rows rebuilt from the file have the knees the run had, bit for bit; a telescoping run's file
// keeps format 2 and 18 numbers a row.
TEST(Recording, ARunWithKneesKeepsItsKneesInEveryRow) {
  TempDir dir("recording-knees");
  auto model = std::make_shared<const Model>();
  RunConfig config = find_scenario("steady").config;
  config.model = ModelKind::kArticulated;
  config.control.length_kp = 20000.0;
  config.control.length_kd = 600.0;
  config.control.touchdown_length = 0.78;
  config.duration = 0.0;
  Simulation sim(model, config, scenario_schedule(find_scenario("steady"), config));
  ASSERT_TRUE(sim.frame().has_knees);
  const fs::path file = dir.path / "r3.bipedrun";
  std::vector<Frame> live = {sim.frame()};
  std::vector<int> legs = {sim.state().memory.lead_leg};
  {
    rec::Writer w(file, {{"format", rec::kFormatWithoutKnees}, {"run_id", "r3"}}, sim.frame(), legs[0]);
    for (long k = 1; k <= 1200; ++k) {
      sim.advance_to(static_cast<double>(k) * 1e-3);
      live.push_back(sim.frame());
      legs.push_back(sim.state().memory.lead_leg);
      w.row(sim.frame(), legs.back());
    }
  }
  const rec::Recording r = rec::read(file, true);
  ASSERT_EQ(r.damage, "");
  EXPECT_EQ(r.header.at("format"), rec::kFormat);
  EXPECT_EQ(r.header.at("row_fields"), rec::Row::kKneeFields);
  ASSERT_EQ(r.rows.size(), live.size());
  int stances = 0;
  for (size_t k = 0; k < live.size(); ++k) {
    const Frame f = r.rows[k].frame();
    ASSERT_TRUE(f.has_knees) << "row " << k;
    for (int leg = 0; leg < 2; ++leg) {
      ASSERT_EQ(f.knee[leg].x(), live[k].knee[leg].x()) << "row " << k << " knee " << leg;
      ASSERT_EQ(f.knee[leg].y(), live[k].knee[leg].y()) << "row " << k << " knee " << leg;
    }
    ASSERT_EQ(r.rows[k].csv(), io::csv_row(live[k], legs[k])) << "row " << k;
    stances += live[k].phase == Phase::kStance;
  }
  EXPECT_GT(stances, 100) << "the rows span stances";
  // the knees differ from frame to frame: they are the run's, not a constant
  EXPECT_NE(r.rows[0].v[18], r.rows[600].v[18]);
  // a row's CSV has the knees' four columns after the others
  const std::string row = r.rows[600].csv();
  EXPECT_EQ(std::count(row.begin(), row.end(), ','), static_cast<long>(io::kCsvKneeColumns) - 1);

  // a telescoping run's file is as before: format 2, no row_fields, 18 numbers a row
  RunConfig telescoping = find_scenario("steady").config;
  telescoping.duration = 0.0;
  Simulation plain(model, telescoping, scenario_schedule(find_scenario("steady"), telescoping));
  ASSERT_FALSE(plain.frame().has_knees);
  { rec::Writer w(dir.path / "r4.bipedrun", {{"format", rec::kFormatWithoutKnees}, {"run_id", "r4"}}, plain.frame(), 0); }
  const rec::Recording p = rec::read(dir.path / "r4.bipedrun", true);
  ASSERT_EQ(p.damage, "");
  EXPECT_EQ(p.header.at("format"), 2);
  EXPECT_FALSE(p.header.contains("row_fields"));
  EXPECT_EQ(p.good_bytes, rec::kMagic.size() + (8 + p.header.dump().size() + 1) + (8 + 1 + 12 + 18 * 8));
  ASSERT_EQ(p.rows.size(), 1u);
  EXPECT_FALSE(p.rows[0].frame().has_knees);

  // a header with another row width is damage, not a misread
  { rec::Writer w(dir.path / "r5.bipedrun", {{"format", rec::kFormat}, {"run_id", "r5"}, {"row_fields", 19}}, plain.frame(), 0); }
  const rec::Recording odd = rec::read(dir.path / "r5.bipedrun", true);
  EXPECT_TRUE(odd.header.is_null());
  EXPECT_NE(odd.damage.find("row_fields 19"), std::string::npos) << odd.damage;
}

// What is in the file (so survives a kill) at each moment: the header and first row at once, a
// batch every kRowsPerRecord rows, a change at once, a step when flushed, with the rows before.
TEST(Recording, EachRecordReachesTheFileWhenItShould) {
  TempDir dir("recording-flush");
  const fs::path file = dir.path / "r4.bipedrun";
  auto model = std::make_shared<const Model>();
  Simulation sim(model, find_scenario("steady").config);
  rec::Writer w(file, {{"run_id", "r4"}}, sim.frame(), 0);
  const auto in_file = [&] { return rec::read(file, false); };
  EXPECT_EQ(in_file().row_count, 1);
  EXPECT_EQ(in_file().header.at("run_id"), "r4");
  long k = 0;
  const auto rows = [&](long n) {
    for (long i = 0; i < n; ++i) {
      sim.advance_to(static_cast<double>(++k) * 1e-3);
      w.row(sim.frame(), sim.state().memory.lead_leg);
    }
  };
  rows(rec::kRowsPerRecord - 1);
  EXPECT_EQ(in_file().row_count, 1);
  rows(1);
  EXPECT_EQ(in_file().row_count, 1 + rec::kRowsPerRecord);
  rows(20);
  w.change({k, sim.state().t, "stance_force", false, "", 1420.0});
  EXPECT_EQ(in_file().row_count, 121);
  EXPECT_EQ(in_file().changes.size(), 1u);
  rows(10);
  w.step("touchdown", k, sim.state().t, sim.last_step());
  EXPECT_EQ(in_file().step_count, 0u);
  EXPECT_EQ(in_file().row_count, 121);
  w.flush();
  EXPECT_EQ(in_file().step_count, 1u);
  EXPECT_EQ(in_file().row_count, 131);
  EXPECT_EQ(in_file().damage, "");
}

TEST(Recording, ResetVoidsTheEarlierAttempt) {
  TempDir dir("recording-reset");
  const fs::path file = dir.path / "r3.bipedrun";
  auto model = std::make_shared<const Model>();
  RunConfig config = find_scenario("steady").config;
  {
    Simulation sim(model, config);
    rec::Writer w(file, {{"run_id", "r3"}}, sim.frame(), 0);
    for (long k = 1; k <= 250; ++k) {
      sim.advance_to(static_cast<double>(k) * 1e-3);
      w.row(sim.frame(), sim.state().memory.lead_leg);
    }
    w.change({250, 0.25, "controller", true, "regulated", 0.0});
    w.end({{"status", "RUN_STATUS_STOPPED"}});
    Simulation again(model, config);
    w.reset(again.frame(), 0);
    for (long k = 1; k <= 30; ++k) {
      again.advance_to(static_cast<double>(k) * 1e-3);
      w.row(again.frame(), again.state().memory.lead_leg);
    }
  }
  const rec::Recording r = rec::read(file, true);
  EXPECT_EQ(r.damage, "");
  EXPECT_EQ(r.resets, 1u);
  EXPECT_EQ(r.row_count, 31);  // the destructor wrote the staged rows
  EXPECT_TRUE(r.changes.empty());
  EXPECT_TRUE(r.end.is_null());
}

TEST(Recording, CutAtEveryByteKeepsTheIntactPrefixAndReportsTheRest) {
  TempDir dir("recording-cut");
  const Sample s = record_sample(dir.path / "r7.bipedrun", 30, 10, 20);
  ASSERT_GE(s.ends.size(), 6u);  // header, rows, change, rows, step, rows, end
  const rec::Recording whole = rec::parse(s.bytes, true);
  ASSERT_EQ(whole.damage, "");
  for (size_t n = 0; n < s.bytes.size(); ++n) {
    SCOPED_TRACE("cut at byte " + std::to_string(n));
    const rec::Recording r = rec::parse(std::string_view(s.bytes).substr(0, n), true);
    // the whole records before the cut, exactly
    size_t whole_records = 0;
    while (whole_records + 1 < s.ends.size() && s.ends[whole_records + 1] <= n) ++whole_records;
    const bool at_boundary = n >= rec::kMagic.size() && s.ends[whole_records] == n;
    EXPECT_EQ(r.records, whole_records);
    if (at_boundary && whole_records > 0) {
      // a recording that stops between two records is intact, only shorter (and has no end)
      EXPECT_EQ(r.damage, "");
      EXPECT_TRUE(r.end.is_null());
    } else {
      EXPECT_NE(r.damage, "");
      EXPECT_EQ(r.damage_offset, n < rec::kMagic.size() ? 0 : s.ends[whole_records]);
      EXPECT_NE(r.damage.find("at byte " + std::to_string(r.damage_offset)), std::string::npos) << r.damage;
    }
    EXPECT_EQ(r.header.is_null(), whole_records == 0);
    EXPECT_EQ(r.good_bytes, n < rec::kMagic.size() ? 0 : s.ends[whole_records]);
    ASSERT_EQ(r.rows.size(), s.rows_before[whole_records]);
    for (size_t k = 0; k < r.rows.size(); ++k) ASSERT_TRUE(r.rows[k] == s.rows[k]) << "row " << k;
  }
  EXPECT_NE(rec::parse("", true).damage.find("empty"), std::string::npos);
}

TEST(Recording, AFlippedByteIsABadRecordAndNothingAfterItIsTrusted) {
  TempDir dir("recording-flip");
  const Sample s = record_sample(dir.path / "r7.bipedrun", 30, 10, 20);
  for (size_t p = 0; p < s.bytes.size(); ++p) {
    SCOPED_TRACE("byte " + std::to_string(p));
    std::string bad = s.bytes;
    bad[p] = static_cast<char>(bad[p] ^ 0x5A);
    const rec::Recording r = rec::parse(bad, true);
    ASSERT_NE(r.damage, "");
    if (p < rec::kMagic.size()) {
      EXPECT_NE(r.damage.find("not a recording"), std::string::npos) << r.damage;
      EXPECT_TRUE(r.header.is_null());
      continue;
    }
    size_t record = 0;  // the record holding byte p
    while (s.ends[record + 1] <= p) ++record;
    EXPECT_EQ(r.records, record);
    EXPECT_EQ(r.damage_offset, s.ends[record]);
    EXPECT_NE(r.damage.find("record " + std::to_string(record)), std::string::npos) << r.damage;
    // a flip in the payload or its checksum is a checksum error; in the length, whatever
    // the new length makes of it, at the same record
    if (p >= s.ends[record] + 4) {
      EXPECT_NE(r.damage.find("bad checksum"), std::string::npos) << r.damage;
    }
    ASSERT_EQ(r.rows.size(), s.rows_before[record]);
    EXPECT_TRUE(r.end.is_null());
  }
}

TEST(Recording, GarbageAndEmptyAndUnreadableFilesAreReported) {
  TempDir dir("recording-garbage");
  std::mt19937 random(12345);
  for (int trial = 0; trial < 200; ++trial) {
    std::string junk(static_cast<size_t>(random() % 5000), '\0');
    for (char& c : junk) c = static_cast<char>(random() & 0xFF);
    // half of them behind the magic, so the framing itself meets the garbage
    if (trial % 2 == 1) junk = std::string(rec::kMagic) + junk;
    const rec::Recording r = rec::parse(junk, true);
    EXPECT_NE(r.damage, "") << "trial " << trial;
    EXPECT_TRUE(r.header.is_null());
    EXPECT_TRUE(r.rows.empty());
  }
  // garbage after a whole recording: the recording is kept, the garbage reported where it starts
  const Sample s = record_sample(dir.path / "r7.bipedrun", 30, 10, 20);
  const rec::Recording tail = rec::parse(s.bytes + "garbage garbage garbage", true);
  EXPECT_EQ(tail.records, s.ends.size() - 1);
  EXPECT_EQ(tail.damage_offset, s.bytes.size());
  EXPECT_EQ(tail.rows.size(), s.rows.size());
  EXPECT_TRUE(tail.end.is_object());

  // a header of a newer format is refused rather than misread; the older format 1 (rows whose
  // stance never slides) reads as before
  {
    const Frame f;
    { rec::Writer w(dir.path / "r8.bipedrun", {{"format", rec::kFormat + 1}, {"run_id", "r8"}}, f, 0); }
    const rec::Recording newer = rec::read(dir.path / "r8.bipedrun", true);
    EXPECT_TRUE(newer.header.is_null());
    EXPECT_NE(newer.damage.find("format " + std::to_string(rec::kFormat + 1)), std::string::npos) << newer.damage;
    { rec::Writer w(dir.path / "r9.bipedrun", {{"format", 1}, {"run_id", "r9"}}, f, 0); }
    const rec::Recording older = rec::read(dir.path / "r9.bipedrun", true);
    EXPECT_TRUE(older.damage.empty()) << older.damage;
    EXPECT_EQ(older.header.value("run_id", ""), "r9");
  }
  // a sliding stance's row keeps its slide
  {
    Frame f;
    f.phase = Phase::kStance;
    f.stance_leg = 1;
    for (int slide : {1, -1, 0}) {
      f.slide = slide;
      const rec::Row r = rec::Row::from(f, 1);
      EXPECT_TRUE(r.plausible());
      EXPECT_EQ(r.frame().slide, slide);
      EXPECT_EQ(r.frame().phase, Phase::kStance);
    }
  }

  write_file(dir.path / "empty.bipedrun", "");
  const rec::Recording empty = rec::read(dir.path / "empty.bipedrun", true);
  EXPECT_NE(empty.damage.find("empty"), std::string::npos) << empty.damage;
  EXPECT_TRUE(empty.header.is_null());
  const rec::Recording missing = rec::read(dir.path / "missing.bipedrun", true);
  EXPECT_NE(missing.damage.find("cannot read"), std::string::npos) << missing.damage;
  fs::create_directories(dir.path / "folder.bipedrun");
  const rec::Recording folder = rec::read(dir.path / "folder.bipedrun", true);
  EXPECT_NE(folder.damage.find("cannot read"), std::string::npos) << folder.damage;
}

// ---- a server with --data-dir ----

v1::RunInfo wait_ended(WsClient& c, const std::string& run) {
  const auto deadline = std::chrono::steady_clock::now() + 20s;
  v1::RunInfo info;
  while (std::chrono::steady_clock::now() < deadline) {
    info = c.request(get_run("g", run), Encoding::kJson).run().run();
    if (info.status() == v1::RUN_STATUS_FINISHED || info.status() == v1::RUN_STATUS_FALLEN ||
        info.status() == v1::RUN_STATUS_STOPPED) {
      return info;
    }
    std::this_thread::sleep_for(20ms);
  }
  ADD_FAILURE() << "run " << run << " did not end";
  return info;
}

// The independent replay: the core on the 1 ms grid from the recorded request, with the
// recorded changes applied after their ticks; rows 0..end_tick.
std::vector<rec::Row> replay_from(const rec::Recording& r, long end_tick) {
  v1::CreateRunRequest req;
  EXPECT_TRUE(server::decode(r.header.at("request").dump(), Encoding::kJson, req));
  auto model = std::make_shared<const Model>();
  const Scenario& sc = find_scenario(req.scenario());
  RunConfig config = sc.config;
  for (const auto& p : req.params()) set_param(config, *model, p.key(), p.number());
  if (req.has_duration_s()) config.duration = req.duration_s();
  Simulation sim(model, config, scenario_schedule(sc, config));
  std::vector<rec::Row> rows;
  size_t next = 0;
  for (long k = 0;; ++k) {
    rows.push_back(rec::Row::from(sim.frame(), sim.state().memory.lead_leg));
    if (k >= end_tick) break;
    for (; next < r.changes.size() && r.changes[next].tick == k; ++next) {
      sim.set_param(r.changes[next].key, r.changes[next].number);
    }
    sim.advance_to(static_cast<double>(k + 1) * 1e-3);
  }
  return rows;
}

TEST(Recording, ARunWithLiveChangesReplaysFromItsFileRowForRow) {
  TempDir dir("recording-replay");
  RunningServer server(recording_config(dir.path));
  WsClient c(server.port());
  auto create = create_run("c", 2.0, v1::PACING_AS_FAST_AS_POSSIBLE, 0.0, true);
  auto* p = create.mutable_create_run()->add_params();
  p->set_key("stance_force");
  p->set_number(1380.0);
  const auto created = c.request(create, Encoding::kJson).run_created().run();
  const std::string run = created.run_id();
  EXPECT_TRUE(created.recorded());
  // changes at known ticks: step the paused run, change, step, change, then let it finish
  ASSERT_TRUE(c.request(control("s1", run, v1::CONTROL_ACTION_STEP, 300), Encoding::kBinary).has_controlled());
  ASSERT_TRUE(c.request(set_param("p1", run, "stance_force", 1450.0), Encoding::kBinary).has_params_set());
  ASSERT_TRUE(c.request(control("s2", run, v1::CONTROL_ACTION_STEP, 437), Encoding::kBinary).has_controlled());
  ASSERT_TRUE(c.request(set_param("p2", run, "leg_extension", 0.012), Encoding::kJson).has_params_set());
  ASSERT_TRUE(c.request(control("go", run, v1::CONTROL_ACTION_RESUME), Encoding::kJson).has_controlled());
  const v1::RunInfo done = wait_ended(c, run);
  ASSERT_EQ(done.status(), v1::RUN_STATUS_FINISHED);

  const rec::Recording r = rec::read(dir.path / (run + ".bipedrun"), true);
  ASSERT_EQ(r.damage, "");
  ASSERT_TRUE(r.end.is_object());
  EXPECT_EQ(r.end.at("status"), "RUN_STATUS_FINISHED");
  ASSERT_EQ(r.changes.size(), 2u);
  EXPECT_EQ(r.changes[0].tick, 300);
  EXPECT_EQ(r.changes[1].tick, 737);
  EXPECT_EQ(r.step_count, done.step_count());
  const long end_tick = r.end.at("tick").get<long>();
  EXPECT_EQ(end_tick, 2000);
  const std::vector<rec::Row> replayed = replay_from(r, end_tick);
  ASSERT_EQ(r.rows.size(), replayed.size());
  for (size_t k = 0; k < replayed.size(); ++k) ASSERT_TRUE(r.rows[k] == replayed[k]) << "row " << k;
  // and the server's own download (a replay of its memory) is the recording's CSV
  std::string csv = io::csv_header() + "\n";
  for (const rec::Row& row : r.rows) csv += row.csv() + "\n";
  const HttpResult got = http_get(server.port(), "/runs/" + run + "/trajectory.csv");
  ASSERT_EQ(got.status, 200);
  EXPECT_TRUE(got.body == csv);
}

TEST(Recording, OneServerPerDataFolder) {
  TempDir dir("recording-lock");
  RunningServer first(recording_config(dir.path));
  try {
    RunningServer second(recording_config(dir.path));
    ADD_FAILURE() << "a second server started on the same data folder";
  } catch (const std::exception& e) {
    EXPECT_NE(std::string(e.what()).find("in use by another biped-server"), std::string::npos) << e.what();
  }
}

TEST(Recording, RecordedRunsOutliveRetentionAndShutdownAndDeleteTakesTheFile) {
  TempDir dir("recording-retention");
  std::string finished, running, csv, summary;
  {
    server::Config config = recording_config(dir.path);
    config.limits.run_retention_s = 0.2;
    config.shutdown_timeout_s = 0.2;  // the client below does not answer the close
    // the client outlives the server: the shutdown, not a closed connection, ends the runs
    std::unique_ptr<WsClient> client;
    RunningServer server(config);
    client = std::make_unique<WsClient>(server.port());
    WsClient& c = *client;
    finished = c.request(create_run("c1", 0.5, v1::PACING_AS_FAST_AS_POSSIBLE), Encoding::kJson)
                   .run_created().run().run_id();
    ASSERT_EQ(wait_ended(c, finished).status(), v1::RUN_STATUS_FINISHED);
    csv = http_get(server.port(), "/runs/" + finished + "/trajectory.csv").body;
    summary = http_get(server.port(), "/runs/" + finished + "/summary.json").body;
    running = c.request(create_run("c2", 0.0, v1::PACING_REALTIME), Encoding::kJson).run_created().run().run_id();
    // past its retention the finished run leaves memory but stays listed from its file
    const auto deadline = std::chrono::steady_clock::now() + 10s;
    while (std::chrono::steady_clock::now() < deadline && metric(server.port(), "biped_runs") != 1.0) {
      std::this_thread::sleep_for(50ms);
    }
    EXPECT_EQ(metric(server.port(), "biped_runs"), 1.0);
    const v1::RunInfo kept = c.request(get_run("g", finished), Encoding::kJson).run().run();
    EXPECT_EQ(kept.status(), v1::RUN_STATUS_FINISHED);
    EXPECT_TRUE(kept.recorded());
    EXPECT_EQ(http_get(server.port(), "/runs/" + finished + "/trajectory.csv").body, csv);
    EXPECT_EQ(http_get(server.port(), "/runs/" + finished + "/summary.json").body, summary);
    // a kept run takes no more changes
    const auto refused = c.request(set_param("p", finished, "stance_force", 1400.0), Encoding::kJson);
    ASSERT_TRUE(refused.has_error());
    EXPECT_EQ(refused.error().code(), "invalid_state");
    std::this_thread::sleep_for(150ms);
  }
  // the shutdown closed the still-running run's recording as interrupted
  RunningServer server(recording_config(dir.path));
  WsClient c(server.port());
  const auto listed = c.request([] {
    v1::ClientMessage m;
    m.set_request_id("l");
    m.mutable_list_runs();
    return m;
  }(), Encoding::kJson).runs();
  ASSERT_EQ(listed.runs_size(), 2);
  EXPECT_EQ(listed.runs(0).run_id(), finished);
  EXPECT_EQ(listed.runs(0).status(), v1::RUN_STATUS_FINISHED);
  EXPECT_EQ(listed.runs(1).run_id(), running);
  EXPECT_EQ(listed.runs(1).status(), v1::RUN_STATUS_INTERRUPTED);
  EXPECT_EQ(listed.runs(1).outcome(), "server_shutdown");
  EXPECT_GT(listed.runs(1).sim_time(), 0.1);
  EXPECT_EQ(http_get(server.port(), "/runs/" + finished + "/trajectory.csv").body, csv);
  EXPECT_EQ(http_get(server.port(), "/runs/" + finished + "/summary.json").body, summary);
  // a new run's id follows the recorded ones
  const std::string fresh = c.request(create_run("c3", 0.1, v1::PACING_AS_FAST_AS_POSSIBLE), Encoding::kJson)
                                .run_created().run().run_id();
  EXPECT_EQ(fresh, "r" + std::to_string(std::stoi(running.substr(1)) + 1));
  // deleting a recorded run deletes its file; the reply has the run as listed, with its params
  const auto deleted = c.request(control("d", finished, v1::CONTROL_ACTION_DELETE), Encoding::kJson);
  ASSERT_TRUE(deleted.has_controlled()) << deleted.DebugString();
  EXPECT_EQ(deleted.controlled().run().status(), v1::RUN_STATUS_FINISHED);
  bool stance_force = false;
  for (const auto& p : deleted.controlled().run().params()) {
    if (p.key() == "stance_force") stance_force = p.number() == 1400.0;
  }
  EXPECT_TRUE(stance_force) << deleted.DebugString();
  EXPECT_FALSE(fs::exists(dir.path / (finished + ".bipedrun")));
  EXPECT_EQ(http_get(server.port(), "/runs/" + finished + "/trajectory.csv").status, 404);
  ASSERT_TRUE(c.request(control("d2", fresh, v1::CONTROL_ACTION_DELETE), Encoding::kJson).has_controlled());
  EXPECT_FALSE(fs::exists(dir.path / (fresh + ".bipedrun")));
  EXPECT_TRUE(fs::exists(dir.path / (running + ".bipedrun")));
}

}  // namespace
}  // namespace biped::test
