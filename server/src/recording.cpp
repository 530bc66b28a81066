#include "biped/server/recording.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <spdlog/spdlog.h>

#if defined(__x86_64__)
#include <nmmintrin.h>
#endif

#include <algorithm>
#include <bit>
#include <cassert>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <fstream>
#include <system_error>

#include "biped/io/run_record.hpp"

namespace biped::server::recording {
namespace {

static_assert(std::endian::native == std::endian::little,
              "recordings store numbers little-endian by copying them");

// ---- CRC-32C: the SSE4.2 instruction where the processor has it, else slicing by eight ----

constexpr std::array<std::array<std::uint32_t, 256>, 8> make_crc_tables() {
  std::array<std::array<std::uint32_t, 256>, 8> t{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1u) != 0 ? 0x82F63B78u ^ (c >> 1) : c >> 1;
    t[0][i] = c;
  }
  for (std::uint32_t i = 0; i < 256; ++i) {
    for (size_t s = 1; s < 8; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xFFu];
  }
  return t;
}
constexpr auto kCrcTables = make_crc_tables();

void put_u32(std::string& out, std::uint32_t v) {
  char b[4];
  std::memcpy(b, &v, 4);
  out.append(b, 4);
}

void put_u64(std::string& out, std::uint64_t v) {
  char b[8];
  std::memcpy(b, &v, 8);
  out.append(b, 8);
}

std::uint32_t get_u32(const char* p) {
  std::uint32_t v;
  std::memcpy(&v, p, 4);
  return v;
}

std::uint64_t get_u64(const char* p) {
  std::uint64_t v;
  std::memcpy(&v, p, 8);
  return v;
}

constexpr size_t row_bytes(int fields) { return sizeof(double) * static_cast<size_t>(fields); }
constexpr size_t kTrajectoryHead = 8 + 4;  // first tick, row count

nlohmann::json number_or_null(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json();
}

double number_of(const nlohmann::json& j, const char* key) {
  const auto it = j.find(key);
  if (it == j.end() || !it->is_number()) return std::nan("");
  return it->get<double>();
}

bool is_known(std::uint8_t type) {
  switch (static_cast<RecordType>(type)) {
    case RecordType::kHeader:
    case RecordType::kChange:
    case RecordType::kStep:
    case RecordType::kTrajectory:
    case RecordType::kReset:
    case RecordType::kEnd: return true;
  }
  return false;
}

#if defined(__x86_64__)
__attribute__((target("sse4.2"))) std::uint32_t crc32c_sse42(std::string_view data, std::uint32_t crc) {
  const auto* p = reinterpret_cast<const unsigned char*>(data.data());
  size_t n = data.size();
  std::uint64_t c = ~crc;
  while (n >= 8) {
    std::uint64_t v;
    std::memcpy(&v, p, 8);
    c = _mm_crc32_u64(c, v);
    p += 8;
    n -= 8;
  }
  auto c32 = static_cast<std::uint32_t>(c);
  while (n-- > 0) c32 = _mm_crc32_u8(c32, *p++);
  return ~c32;
}
#endif

}  // namespace

std::uint32_t crc32c(std::string_view data, std::uint32_t crc) {
#if defined(__x86_64__)
  static const bool has_instruction = __builtin_cpu_supports("sse4.2");
  if (has_instruction) return crc32c_sse42(data, crc);
#endif
  return crc32c_portable(data, crc);
}

std::uint32_t crc32c_portable(std::string_view data, std::uint32_t crc) {
  const auto& t = kCrcTables;
  crc = ~crc;
  const auto* p = reinterpret_cast<const unsigned char*>(data.data());
  size_t n = data.size();
  while (n >= 8) {
    std::uint32_t lo;
    std::uint32_t hi;
    std::memcpy(&lo, p, 4);
    std::memcpy(&hi, p + 4, 4);
    lo ^= crc;
    crc = t[7][lo & 0xFFu] ^ t[6][(lo >> 8) & 0xFFu] ^ t[5][(lo >> 16) & 0xFFu] ^ t[4][lo >> 24] ^
          t[3][hi & 0xFFu] ^ t[2][(hi >> 8) & 0xFFu] ^ t[1][(hi >> 16) & 0xFFu] ^ t[0][hi >> 24];
    p += 8;
    n -= 8;
  }
  while (n-- > 0) crc = t[0][(crc ^ *p++) & 0xFFu] ^ (crc >> 8);
  return ~crc;
}

// ---- rows ----

Row Row::from(const Frame& f, int landing_leg) {
  Row r;
  r.v = {f.t,
         f.cm.x(),
         f.cm.y(),
         f.cm_velocity.x(),
         f.cm_velocity.y(),
         f.pitch,
         // 0 flight, 1 stance, 2 and 3 a stance sliding forward and backward (format 2)
         f.phase == Phase::kStance ? (f.slide == 0 ? 1.0 : f.slide > 0 ? 2.0 : 3.0) : 0.0,
         static_cast<double>(f.stance_leg),
         static_cast<double>(landing_leg),
         f.leg_angle[0],
         f.leg_angle[1],
         f.leg_length[0],
         f.leg_length[1],
         f.grf.x(),
         f.grf.y(),
         f.eri,
         f.hip.x(),
         f.hip.y(),
         f.knee[0].x(),
         f.knee[0].y(),
         f.knee[1].x(),
         f.knee[1].y()};
  r.fields = f.has_knees ? kKneeFields : kFields;
  if (!f.has_knees) std::fill(r.v.begin() + kFields, r.v.end(), 0.0);
  return r;
}

Frame Row::frame() const {
  Frame f;
  f.t = v[0];
  f.cm = Vec2(v[1], v[2]);
  f.cm_velocity = Vec2(v[3], v[4]);
  f.pitch = v[5];
  f.phase = v[6] >= 1.0 ? Phase::kStance : Phase::kFlight;
  f.slide = v[6] == 2.0 ? 1 : v[6] == 3.0 ? -1 : 0;
  f.stance_leg = static_cast<int>(v[7]);
  f.leg_angle[0] = v[9];
  f.leg_angle[1] = v[10];
  f.leg_length[0] = v[11];
  f.leg_length[1] = v[12];
  f.grf = Vec2(v[13], v[14]);
  f.eri = v[15];
  f.hip = Vec2(v[16], v[17]);
  if (has_knees()) {
    f.has_knees = true;
    f.knee[0] = Vec2(v[18], v[19]);
    f.knee[1] = Vec2(v[20], v[21]);
  }
  return f;
}

int Row::landing_leg() const { return static_cast<int>(v[8]); }

std::string Row::csv() const { return io::csv_row(frame(), landing_leg()); }

bool Row::plausible() const {
  return std::isfinite(v[0]) && (v[6] == 0.0 || v[6] == 1.0 || v[6] == 2.0 || v[6] == 3.0) &&
         (v[7] == -1.0 || v[7] == 0.0 || v[7] == 1.0) && (v[8] == 0.0 || v[8] == 1.0);
}

bool Row::operator==(const Row& other) const {
  // bit for bit: a NaN equals the same NaN, and -0 differs from +0
  return fields == other.fields && std::memcmp(v.data(), other.v.data(), row_bytes(fields)) == 0;
}

// ---- writer ----

Writer::Writer(std::filesystem::path path, const nlohmann::json& header, const Frame& first,
               int landing_leg)
    : path_(std::move(path)), row_fields_(first.has_knees ? Row::kKneeFields : Row::kFields) {
  fd_ = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_APPEND | O_CLOEXEC, 0644);
  if (fd_ < 0) throw std::system_error(errno, std::generic_category(), "cannot create " + path_.string());
  out_.append(kMagic);
  if (row_fields_ == Row::kFields) {
    stage(RecordType::kHeader, header.dump());
  } else {
    // rows with the knees: a reader learns their width from the header
    nlohmann::json with_knees = header;
    with_knees["format"] = kFormat;
    with_knees["row_fields"] = row_fields_;
    stage(RecordType::kHeader, with_knees.dump());
  }
  row(first, landing_leg);
  stage_rows();
  write_staged();
  if (failed_) {
    // leave no file the next server would have to skip
    std::error_code ignored;
    std::filesystem::remove(path_, ignored);
    throw std::system_error(EIO, std::generic_category(), "cannot write " + path_.string());
  }
}

Writer::~Writer() {
  flush();
  close_file();
}

void Writer::stage(RecordType type, std::string_view body) {
  const auto length = static_cast<std::uint32_t>(body.size() + 1);
  char head[4];
  std::memcpy(head, &length, 4);
  const char t = static_cast<char>(type);
  std::uint32_t crc = crc32c(std::string_view(head, 4));
  crc = crc32c(std::string_view(&t, 1), crc);
  crc = crc32c(body, crc);
  out_.append(head, 4);
  put_u32(out_, crc);
  out_ += t;
  out_.append(body);
}

// A trajectory record is built in place: its frame and head first, the rows appended as they
// come, length, count and checksum filled in when it is sealed.
void Writer::stage_rows() {
  if (batch_rows_ == 0) return;
  const auto length = static_cast<std::uint32_t>(batch_.size() - 8);
  std::memcpy(batch_.data(), &length, 4);
  std::memcpy(batch_.data() + 9 + 8, &batch_rows_, 4);
  const std::string_view all(batch_);
  const std::uint32_t crc = crc32c(all.substr(8), crc32c(all.substr(0, 4)));
  std::memcpy(batch_.data() + 4, &crc, 4);
  if (out_.empty()) {
    out_.swap(batch_);
  } else {
    out_ += batch_;
  }
  batch_.clear();
  batch_first_ += batch_rows_;
  batch_rows_ = 0;
}

void Writer::write_staged() {
  if (out_.empty()) return;
  if (failed_ || fd_ < 0) {
    out_.clear();
    return;
  }
  // one write(2) of whole records; a short write (a full disk) is finished or fails
  const char* p = out_.data();
  size_t left = out_.size();
  while (left > 0) {
    const ssize_t n = ::write(fd_, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = n < 0 ? errno : ENOSPC;
      spdlog::error("recording {}: write failed ({}); the run carries on unrecorded from t={:.3f}",
                    path_.string(), std::strerror(err), static_cast<double>(rows_) * 1e-3);
      failed_ = true;
      close_file();
      break;
    }
    p += n;
    left -= static_cast<size_t>(n);
  }
  out_.clear();
}

void Writer::row(const Frame& frame, int landing_leg) {
  if (failed_ || (max_rows_ >= 0 && rows_ >= max_rows_)) return;
  if (batch_rows_ == 0) {
    // frame (length, crc) to fill in, type, first tick, row count to fill in
    batch_.reserve(8 + 1 + kTrajectoryHead + kRowsPerRecord * row_bytes(row_fields_));
    batch_.assign(8, '\0');
    batch_ += static_cast<char>(RecordType::kTrajectory);
    put_u64(batch_, static_cast<std::uint64_t>(batch_first_));
    put_u32(batch_, 0);
  }
  const Row r = Row::from(frame, landing_leg);
  assert(r.fields == row_fields_ && "a run's frames all have knees or none");
  batch_.append(reinterpret_cast<const char*>(r.v.data()), row_bytes(row_fields_));
  ++batch_rows_;
  ++rows_;
  if (batch_rows_ >= kRowsPerRecord) {
    stage_rows();
    write_staged();
  }
}

nlohmann::json change_json(const RecordedChange& c) {
  nlohmann::json j = {{"tick", c.tick}, {"t", c.t}, {"key", c.key}};
  if (c.is_text) {
    j["text"] = c.text;
  } else {
    j["number"] = number_or_null(c.number);
  }
  return j;
}

void Writer::change(const RecordedChange& c) {
  if (failed_) return;
  stage_rows();
  stage(RecordType::kChange, change_json(c).dump());
  write_staged();
}

void Writer::step(const char* event, long tick, double t, const StepMetrics& s) {
  if (failed_) return;
  stage_rows();
  const nlohmann::json j = {{"event", event}, {"tick", tick}, {"t", t}, {"step", io::step_to_json(s)}};
  stage(RecordType::kStep, j.dump());
}

void Writer::end(const nlohmann::json& body) {
  if (failed_) return;
  stage_rows();
  stage(RecordType::kEnd, body.dump());
  write_staged();
  close_file();
}

void Writer::reset(const Frame& first, int landing_leg) {
  if (failed_) return;
  stage_rows();
  if (fd_ < 0) open_append();
  stage(RecordType::kReset, nlohmann::json{{"tick", rows_ > 0 ? rows_ - 1 : 0}}.dump());
  rows_ = 0;
  batch_first_ = 0;
  row(first, landing_leg);
  stage_rows();
  write_staged();
}

void Writer::flush() {
  stage_rows();
  write_staged();
}

void Writer::open_append() {
  fd_ = ::open(path_.c_str(), O_WRONLY | O_APPEND | O_CLOEXEC);
  if (fd_ < 0) {
    spdlog::error("recording {}: cannot reopen ({}); the run carries on unrecorded", path_.string(),
                  std::strerror(errno));
    failed_ = true;
  }
}

void Writer::close_file() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

// ---- reader ----

namespace {

// Reads records until the end or the first one that cannot be trusted.
class Parser {
 public:
  Parser(std::string_view bytes, bool keep_rows, Recording& out)
      : bytes_(bytes), keep_rows_(keep_rows), out_(out) {}

  void run() {
    if (bytes_.empty()) return fail(0, "the file is empty");
    if (bytes_.size() < kMagic.size() || bytes_.substr(0, kMagic.size()) != kMagic) {
      if (kMagic.substr(0, bytes_.size()) == bytes_.substr(0, kMagic.size())) {
        return fail(0, "the file ends inside its magic bytes");
      }
      return fail(0, "not a recording (no BIPEDRUN magic)");
    }
    size_t at = kMagic.size();
    out_.good_bytes = at;
    while (at < bytes_.size()) {
      const std::uint64_t n = out_.records;
      if (bytes_.size() - at < 8) return fail(at, "record " + std::to_string(n) + " is cut short in its frame");
      const std::uint32_t length = get_u32(bytes_.data() + at);
      const std::uint32_t crc = get_u32(bytes_.data() + at + 4);
      if (length == 0 || length > kMaxPayloadBytes) {
        return fail(at, "record " + std::to_string(n) + " has an impossible length " + std::to_string(length));
      }
      if (bytes_.size() - at - 8 < length) {
        return fail(at, "record " + std::to_string(n) + " is cut short (" + std::to_string(length) +
                            " bytes announced, " + std::to_string(bytes_.size() - at - 8) + " present)");
      }
      const std::string_view payload = bytes_.substr(at + 8, length);
      const std::uint32_t actual = crc32c(payload, crc32c(bytes_.substr(at, 4)));
      if (actual != crc) return fail(at, "record " + std::to_string(n) + " has a bad checksum");
      const auto type = static_cast<std::uint8_t>(payload[0]);
      if (!is_known(type)) return fail(at, "record " + std::to_string(n) + " has an unknown type");
      if (n == 0 && static_cast<RecordType>(type) != RecordType::kHeader) {
        return fail(at, "the first record is not a header");
      }
      if (n > 0 && static_cast<RecordType>(type) == RecordType::kHeader) {
        return fail(at, "record " + std::to_string(n) + " is a second header");
      }
      std::string why;
      if (!apply(static_cast<RecordType>(type), payload.substr(1), why)) {
        return fail(at, "record " + std::to_string(n) + " " + why);
      }
      at += 8 + length;
      ++out_.records;
      out_.good_bytes = at;
    }
    if (out_.records == 0) return fail(at, "the file holds no header record");
    finish();
  }

 private:
  void fail(std::uint64_t offset, const std::string& what) {
    out_.damage = what + " at byte " + std::to_string(offset);
    out_.damage_offset = offset;
    finish();
  }

  void finish() {
    if (out_.last_row && out_.row_count >= 2) {
      // as Simulation::mean_speed: over the last 10 s, or since the start when shorter
      const Row& last = *out_.last_row;
      const long back = std::min<long>(out_.row_count - 1, kWindowTicks);
      const double x_old = ring_[static_cast<size_t>((out_.row_count - 1 - back) % kRing)];
      const double t_old = t_ring_[static_cast<size_t>((out_.row_count - 1 - back) % kRing)];
      if (last.t() > t_old) out_.mean_speed = (last.cm_x() - x_old) / (last.t() - t_old);
    }
  }

  bool apply(RecordType type, std::string_view body, std::string& why) {
    if (type == RecordType::kTrajectory) return apply_rows(body, why);
    nlohmann::json j = nlohmann::json::parse(body, nullptr, false);
    if (j.is_discarded() || !j.is_object()) {
      why = "is not a JSON object";
      return false;
    }
    switch (type) {
      case RecordType::kHeader: {
        const auto format = j.find("format");
        // format 1 is format 2 without sliding stances: both read the same
        if (format != j.end() && (!format->is_number_integer() || format->get<long>() < 1 ||
                                  format->get<long>() > kFormat)) {
          why = "is a header of format " + format->dump() + " (this server reads 1 to " +
                std::to_string(kFormat) + ")";
          return false;
        }
        // rows with the knees (format 3) say so; every older file has rows without
        if (const auto fields = j.find("row_fields"); fields != j.end()) {
          if (!fields->is_number_integer() ||
              (fields->get<long>() != Row::kFields && fields->get<long>() != Row::kKneeFields)) {
            why = "is a header with row_fields " + fields->dump() + " (this server reads " +
                  std::to_string(Row::kFields) + " or " + std::to_string(Row::kKneeFields) + ")";
            return false;
          }
          row_fields_ = static_cast<int>(fields->get<long>());
        }
        out_.header = std::move(j);
        return true;
      }
      case RecordType::kChange: {
        RecordedChange c;
        const auto tick = j.find("tick");
        const auto key = j.find("key");
        if (tick == j.end() || !tick->is_number_integer() || key == j.end() || !key->is_string()) {
          why = "is a change without tick or key";
          return false;
        }
        c.tick = tick->get<long>();
        c.t = number_of(j, "t");
        c.key = key->get<std::string>();
        if (const auto text = j.find("text"); text != j.end() && text->is_string()) {
          c.is_text = true;
          c.text = text->get<std::string>();
        } else {
          c.number = number_of(j, "number");
        }
        out_.changes.push_back(std::move(c));
        return true;
      }
      case RecordType::kStep: {
        const auto event = j.find("event");
        if (event == j.end() || !event->is_string()) {
          why = "is a step without event";
          return false;
        }
        const StepMetrics s = io::step_from_json(j.value("step", nlohmann::json()));
        if (*event == "touchdown") ++out_.step_count;
        out_.last_step = s;
        return true;
      }
      case RecordType::kReset:
        out_.changes.clear();
        out_.step_count = 0;
        out_.last_step.reset();
        out_.rows.clear();
        out_.row_count = 0;
        out_.last_row.reset();
        out_.end = nlohmann::json();
        ++out_.resets;
        return true;
      case RecordType::kEnd: out_.end = std::move(j); return true;
      case RecordType::kTrajectory: break;
    }
    return true;
  }

  bool apply_rows(std::string_view body, std::string& why) {
    if (body.size() < kTrajectoryHead) {
      why = "is a trajectory record without its head";
      return false;
    }
    const std::uint64_t first = get_u64(body.data());
    const std::uint32_t count = get_u32(body.data() + 8);
    const size_t bytes = row_bytes(row_fields_);
    if (body.size() != kTrajectoryHead + static_cast<std::uint64_t>(count) * bytes) {
      why = "is a trajectory record whose size does not match its " + std::to_string(count) + " rows";
      return false;
    }
    if (count == 0) {
      why = "is a trajectory record without rows";
      return false;
    }
    if (first != static_cast<std::uint64_t>(out_.row_count)) {
      why = "starts at tick " + std::to_string(first) + ", expected " + std::to_string(out_.row_count);
      return false;
    }
    for (std::uint32_t i = 0; i < count; ++i) {
      Row r;
      r.fields = row_fields_;
      std::memcpy(r.v.data(), body.data() + kTrajectoryHead + i * bytes, bytes);
      if (!r.plausible()) {
        why = "holds an impossible row (tick " + std::to_string(first + i) + ")";
        return false;
      }
      // rows are applied only once the whole record checked out, so a bad record adds none
      pending_.push_back(r);
    }
    for (const Row& r : pending_) {
      // the ring grows to its size with the first rows, then wraps
      const size_t slot = static_cast<size_t>(out_.row_count % kRing);
      if (slot == ring_.size()) {
        ring_.push_back(r.cm_x());
        t_ring_.push_back(r.t());
      }
      ring_[slot] = r.cm_x();
      t_ring_[slot] = r.t();
      ++out_.row_count;
      if (keep_rows_) out_.rows.push_back(r);
    }
    out_.last_row = pending_.back();
    pending_.clear();
    return true;
  }

  static constexpr long kWindowTicks = 10000;  // 10 s on the 1 ms grid
  static constexpr long kRing = kWindowTicks + 1;

  std::string_view bytes_;
  bool keep_rows_;
  Recording& out_;
  int row_fields_ = Row::kFields;  // as the header says
  std::vector<Row> pending_;
  std::vector<double> ring_;  // CM x of the last kRing rows, by row % kRing
  std::vector<double> t_ring_;
};

}  // namespace

Recording parse(std::string_view bytes, bool keep_rows) {
  Recording out;
  Parser(bytes, keep_rows, out).run();
  return out;
}

Recording read(const std::filesystem::path& path, bool keep_rows) {
  std::string bytes;
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  int err = fd < 0 ? errno : 0;
  if (fd >= 0) {
    char buf[1 << 16];
    for (;;) {
      const ssize_t n = ::read(fd, buf, sizeof buf);
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) err = errno;
      if (n <= 0) break;
      bytes.append(buf, static_cast<size_t>(n));
    }
    ::close(fd);
  }
  if (err != 0) {
    // what could be read is still worth having: it is checked record by record
    Recording out = parse(bytes, keep_rows);
    const std::string read_error = std::string("cannot read the file (") + std::strerror(err) +
                                   ") at byte " + std::to_string(bytes.size());
    if (out.damage.empty()) {
      out.damage = read_error;
      out.damage_offset = bytes.size();
    } else {
      out.damage = read_error + "; " + out.damage;
    }
    return out;
  }
  return parse(bytes, keep_rows);
}

}  // namespace biped::server::recording
