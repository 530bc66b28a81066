#pragma once
// Run recordings in --data-dir: one append-only file per run holding its request, its live
// parameter changes, its step metrics and its trajectory on the 1 ms grid, written while the
// run steps, so that a server killed at any moment leaves every record it had written intact.
//
// File layout (docs/recording.md): the 8 bytes "BIPEDRUN", then records, each
//   u32 length | u32 crc | length bytes of payload       (little-endian)
// where the payload is a type byte and a body, and crc is the CRC-32C of the four length
// bytes followed by the payload. Bodies are JSON text, except a trajectory record's: u64 first
// tick, u32 row count, then per row Row::kFields doubles (Row::kKneeFields for a model with
// knees, as the header's row_fields says). Every record reaches the kernel with
// one write(2); the writer stages trajectory rows and writes them kRowsPerRecord at a time,
// step records with the rows before them when the caller flushes (the manager does at the end
// of the tick that had the step), and every other record at once. A reader stops at the first
// record it cannot trust (cut short, bad checksum, unknown type, bad body) and keeps everything
// before it.

#include <array>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "biped/io/run_record.hpp"
#include "biped/run.hpp"
#include "biped/simulation.hpp"

namespace biped::server::recording {

/// The first bytes of every recording.
inline constexpr std::string_view kMagic = "BIPEDRUN";
/// The header's `format`, the newest a reader takes (it takes every format up to it and refuses
/// another): 2, a row's phase also says whether the stance foot slides; 3, the header may give
/// `row_fields` 22, rows that end with the knees' positions (a model with knees).
inline constexpr int kFormat = 3;
/// The format of a recording whose rows have no knees: what a server that reads up to format 2
/// still reads. A writer raises it to kFormat for a run with knees.
inline constexpr int kFormatWithoutKnees = 2;
/// Trajectory rows per record: at most 100 ms of simulated time is staged in memory.
inline constexpr std::uint32_t kRowsPerRecord = 100;
/// Largest payload a reader accepts, bytes (a record this long is damage, not data).
inline constexpr std::uint32_t kMaxPayloadBytes = 16u << 20;
/// Extension of a recording's file name (`r12.bipedrun` records run r12).
inline constexpr std::string_view kExtension = ".bipedrun";

enum class RecordType : std::uint8_t {
  kHeader = 'H',      // JSON: format, run_id, created_unix_s, request, scenario, pacing, ...
  kChange = 'C',      // JSON: a live parameter change {tick, t, key, number | text}
  kStep = 'S',        // JSON: {event, tick, t, step}: event touchdown, liftoff or step (complete)
  kTrajectory = 'T',  // binary: rows of consecutive ticks
  kReset = 'X',       // JSON: {tick}: the run started again from t = 0; earlier records are void
  kEnd = 'E',         // JSON: {status, outcome, tick, t, mean_speed, config}: the run ended
};

/// CRC-32C (Castagnoli, as iSCSI and ext4 use) of `data`, continuing from `crc`: the processor's
/// instruction where it has one (SSE4.2), else crc32c_portable.
std::uint32_t crc32c(std::string_view data, std::uint32_t crc = 0);
/// The same checksum from tables (slicing by eight).
std::uint32_t crc32c_portable(std::string_view data, std::uint32_t crc = 0);

/// One trajectory row: what io::csv_row prints, bit for bit.
struct Row {
  /// Numbers in a row of a model without knees.
  static constexpr int kFields = 18;
  /// Numbers in a row of a model with knees: the knees' x and z (m, leg 0 then 1) after the others.
  static constexpr int kKneeFields = kFields + 4;
  std::array<double, kKneeFields> v{};
  /// kFields or kKneeFields: how many of `v` the row holds.
  int fields = kFields;

  /// The row of a frame: with the knees when the frame has them.
  static Row from(const Frame& frame, int landing_leg);
  /// The frame fields the CSV row reads (the others are zero) and the landing leg.
  Frame frame() const;
  int landing_leg() const;
  bool has_knees() const { return fields == kKneeFields; }
  double t() const { return v[0]; }
  double cm_x() const { return v[1]; }
  /// The CSV row of io::csv_row (no newline).
  std::string csv() const;
  /// False for values no frame has (a phase or leg out of range, a time that is not finite).
  bool plausible() const;
  bool operator==(const Row& other) const;
};

/// A live parameter change as recorded: the run driver's change log entry.
using RecordedChange = LiveChange;

/// Appends a run's records to its file. Not thread-safe: the run's mutex guards it. A write
/// error is logged once and ends the recording (the run carries on unrecorded).
class Writer {
 public:
  /// Creates `path` (refusing an existing file), writes the magic and the header record and
  /// the first row. The rows have the knees when `first` has them: the header then says so
  /// (`row_fields` 22, `format` kFormat). Throws std::system_error.
  Writer(std::filesystem::path path, const nlohmann::json& header, const Frame& first,
         int landing_leg);
  ~Writer();
  Writer(const Writer&) = delete;
  Writer& operator=(const Writer&) = delete;

  /// Stages the row of tick `rows_written()`; a full batch is written. Beyond `max_rows` rows
  /// the trajectory is no longer recorded (no download could serve it).
  void row(const Frame& frame, int landing_leg);
  /// Writes the staged rows, then a change record.
  void change(const RecordedChange& c);
  /// Stages the staged rows' record, then a step record (`event`: touchdown, liftoff or step);
  /// both reach the file with the next flush() or full batch of rows.
  void step(const char* event, long tick, double t, const StepMetrics& s);
  /// Writes the staged rows, then an end record; the file is closed until a reset.
  void end(const nlohmann::json& body);
  /// Writes the staged rows, then a reset record and the new first row.
  void reset(const Frame& first, int landing_leg);
  /// Writes the staged rows (a paused run keeps nothing in memory).
  void flush();

  void set_max_rows(long max_rows) { max_rows_ = max_rows; }
  long rows_recorded() const { return rows_; }
  bool failed() const { return failed_; }
  const std::filesystem::path& path() const { return path_; }

 private:
  void stage(RecordType type, std::string_view body);
  void stage_rows();
  void write_staged();
  void open_append();
  void close_file();

  std::filesystem::path path_;
  int fd_ = -1;
  bool failed_ = false;
  long rows_ = 0;           // rows of the current attempt, staged or written
  long max_rows_ = -1;      // -1: no bound
  long batch_first_ = 0;    // tick of the first staged row
  std::uint32_t batch_rows_ = 0;
  int row_fields_ = Row::kFields;  // numbers per row, the same for every row of the file
  std::string batch_;       // the trajectory record being filled, row_fields_ doubles per row
  std::string out_;         // whole records waiting for one write(2)
};

/// What a reader got from a recording.
struct Recording {
  /// The header record; null when the file has none that can be read.
  nlohmann::json header;
  /// Live changes of the last attempt (after the last reset), in order.
  std::vector<RecordedChange> changes;
  /// Touchdowns of the last attempt and the latest step's metrics.
  std::uint32_t step_count = 0;
  std::optional<StepMetrics> last_step;
  /// Rows of the last attempt (filled only when asked for), their number and the last one.
  std::vector<Row> rows;
  long row_count = 0;
  std::optional<Row> last_row;
  /// Mean CM speed over the last 10 s of rows (or all of them), m/s; 0 with fewer than two.
  double mean_speed = 0.0;
  /// The end record; null when the recording stops without one (the server died first).
  nlohmann::json end;
  /// Resets seen.
  std::uint32_t resets = 0;
  /// Whole records trusted, and the byte offset just after the last of them.
  std::uint64_t records = 0;
  std::uint64_t good_bytes = 0;
  /// Empty when the whole file was read; otherwise what was wrong and where (byte offset and
  /// record number). Nothing after that point is trusted.
  std::string damage;
  /// Byte offset of the damage (valid when `damage` is set).
  std::uint64_t damage_offset = 0;
};

/// Reads a recording's bytes. Never throws for bad data: it reports it in `damage`.
Recording parse(std::string_view bytes, bool keep_rows);
/// Reads the file at `path`; an unreadable file is damage at offset 0.
Recording read(const std::filesystem::path& path, bool keep_rows);

/// The JSON of a change record body, for writers and tests.
nlohmann::json change_json(const RecordedChange& c);
/// A step record's metrics: the run record's reader (missing fields of older files are NaN).
using io::step_from_json;

}  // namespace biped::server::recording
