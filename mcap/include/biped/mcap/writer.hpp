#pragma once
// A small MCAP writer: the container format of Foxglove, Lichtblick, the `mcap` CLI and the
// MCAP libraries, as its specification defines it (https://mcap.dev/spec, major version 0:
// magic "\x89MCAP0\r\n"; records of the specification as of 2024, no profile).
//
// What it writes, in order: the magic and a Header; the Schema and Channel records (outside
// chunks, before any message); Message records inside zstd-compressed Chunks of about
// kChunkBytes uncompressed, each followed by one MessageIndex per channel it holds; then
// DataEnd (the CRC-32 of the data section), the summary section (Schema and Channel copies,
// Statistics, ChunkIndex records), the SummaryOffset records, the Footer (the CRC-32 of the
// summary) and the magic again.
//
// It is streamed: each chunk leaves through the output as it fills, and only the small index
// of what was written (one ChunkIndex per chunk, the per-channel counts) stays in memory, so a
// recording of any length costs about two chunks of memory. Everything written depends only on
// what it was given (no clock, no random id): the same messages give the same bytes.

#include <cstddef>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace biped::mcap {

/// Where the file's bytes go, in order, as they are produced.
class Output {
 public:
  virtual ~Output() = default;
  virtual void write(std::string_view bytes) = 0;
};

/// The file's leading and trailing magic.
inline constexpr std::string_view kMagic{"\x89MCAP0\r\n", 8};

/// Record opcodes (the specification's).
enum class Opcode : std::uint8_t {
  kHeader = 0x01,
  kFooter = 0x02,
  kSchema = 0x03,
  kChannel = 0x04,
  kMessage = 0x05,
  kChunk = 0x06,
  kMessageIndex = 0x07,
  kChunkIndex = 0x08,
  kStatistics = 0x0B,
  kSummaryOffset = 0x0E,
  kDataEnd = 0x0F,
};

/// CRC-32 (ISO-HDLC, as zlib: reflected polynomial 0xEDB88320), continued from `crc` (0 to
/// start).
std::uint32_t crc32(std::string_view bytes, std::uint32_t crc = 0);

class Writer {
 public:
  /// A chunk is compressed and written once its records reach this many bytes.
  static constexpr std::size_t kChunkBytes = 1024 * 1024;

  /// Writes the magic and the Header (`library` names the writer in it; profile empty).
  /// `zstd_level` is zstd's compression level.
  Writer(Output& out, std::string library, int zstd_level = 3);
  ~Writer();
  Writer(const Writer&) = delete;
  Writer& operator=(const Writer&) = delete;

  /// Adds a schema (`encoding` "protobuf": `data` a serialized FileDescriptorSet) and returns
  /// its id (1, 2, ...). Schemas and channels must be added before the first message.
  std::uint16_t add_schema(std::string name, std::string encoding, std::string data);
  /// Adds a channel on `schema` and returns its id (0, 1, ...).
  std::uint16_t add_channel(std::uint16_t schema, std::string topic, std::string message_encoding,
                            std::vector<std::pair<std::string, std::string>> metadata = {});
  /// Adds a message: its channel's next sequence number, times in ns. Messages need not come
  /// in time order; each chunk's index sorts nothing (readers sort by the index's times).
  void message(std::uint16_t channel, std::uint64_t log_time, std::uint64_t publish_time, std::string_view data);
  /// Writes the last chunk, the data end, the summary and the footer. Nothing may follow.
  void finish();

  /// Messages so far.
  std::uint64_t message_count() const { return message_count_; }
  /// Bytes handed to the output so far.
  std::uint64_t bytes_written() const { return position_; }

 private:
  struct Schema {
    std::uint16_t id;
    std::string name, encoding, data;
  };
  struct Channel {
    std::uint16_t id, schema;
    std::string topic, encoding;
    std::vector<std::pair<std::string, std::string>> metadata;
    std::uint32_t sequence = 0;
  };
  struct ChunkIndex {
    std::uint64_t start_time, end_time, offset, length;
    std::map<std::uint16_t, std::uint64_t> message_index_offsets;
    std::uint64_t message_index_length, compressed_size, uncompressed_size;
  };

  // bytes written to the output, counted, and in the data section CRC'd
  void emit(std::string_view bytes);
  void flush_chunk();
  void write_summary();
  static void schema_record(std::string& out, const Schema& s);
  static void channel_record(std::string& out, const Channel& c);

  Output& out_;
  int level_;
  std::vector<Schema> schemas_;
  std::vector<Channel> channels_;
  std::uint64_t position_ = 0;
  bool in_data_ = true;
  std::uint32_t data_crc_ = 0;
  bool finished_ = false;
  // the open chunk: its records, their time range, and per channel (log_time, offset) pairs
  std::string chunk_;
  std::uint64_t chunk_start_ = 0, chunk_end_ = 0;
  std::map<std::uint16_t, std::vector<std::pair<std::uint64_t, std::uint64_t>>> chunk_index_;
  std::string compressed_;
  std::vector<ChunkIndex> chunks_;
  // statistics
  std::uint64_t message_count_ = 0, start_time_ = 0, end_time_ = 0;
  std::map<std::uint16_t, std::uint64_t> channel_counts_;
  struct Compressor;
  std::unique_ptr<Compressor> zstd_;
};

}  // namespace biped::mcap
