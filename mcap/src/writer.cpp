#include "biped/mcap/writer.hpp"

#include <zstd.h>

#include <algorithm>
#include <array>
#include <cassert>
#include <stdexcept>

namespace biped::mcap {
namespace {

// CRC-32 tables for slicing by 8 bytes (about 1.5 GB/s; the data is CRC'd twice: each chunk's
// records, and the compressed data section)
using CrcTables = std::array<std::array<std::uint32_t, 256>, 8>;
CrcTables make_crc_tables() {
  CrcTables t{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
    t[0][i] = c;
  }
  for (std::size_t i = 0; i < 256; ++i) {
    for (std::size_t s = 1; s < 8; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xFFu];
  }
  return t;
}
const CrcTables& crc_tables() {
  static const CrcTables tables = make_crc_tables();
  return tables;
}

// little-endian fields of the specification's records
void put_u8(std::string& out, std::uint8_t v) { out += static_cast<char>(v); }
void put_u16(std::string& out, std::uint16_t v) {
  for (int i = 0; i < 2; ++i) out += static_cast<char>((v >> (8 * i)) & 0xFFu);
}
void put_u32(std::string& out, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) out += static_cast<char>((v >> (8 * i)) & 0xFFu);
}
void put_u64(std::string& out, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) out += static_cast<char>((v >> (8 * i)) & 0xFFu);
}
void put_string(std::string& out, std::string_view s) {
  put_u32(out, static_cast<std::uint32_t>(s.size()));
  out += s;
}
// a record: opcode, content length, content
void put_record(std::string& out, Opcode op, std::string_view content) {
  put_u8(out, static_cast<std::uint8_t>(op));
  put_u64(out, content.size());
  out += content;
}

}  // namespace

std::uint32_t crc32(std::string_view bytes, std::uint32_t crc) {
  const CrcTables& t = crc_tables();
  std::uint32_t c = ~crc;
  const auto* p = reinterpret_cast<const unsigned char*>(bytes.data());
  std::size_t n = bytes.size();
  while (n >= 8) {
    const std::uint32_t lo = c ^ (static_cast<std::uint32_t>(p[0]) | static_cast<std::uint32_t>(p[1]) << 8 |
                                  static_cast<std::uint32_t>(p[2]) << 16 | static_cast<std::uint32_t>(p[3]) << 24);
    c = t[7][lo & 0xFFu] ^ t[6][(lo >> 8) & 0xFFu] ^ t[5][(lo >> 16) & 0xFFu] ^ t[4][lo >> 24] ^ t[3][p[4]] ^
        t[2][p[5]] ^ t[1][p[6]] ^ t[0][p[7]];
    p += 8;
    n -= 8;
  }
  while (n-- > 0) c = (c >> 8) ^ t[0][(c ^ *p++) & 0xFFu];
  return ~c;
}

struct Writer::Compressor {
  ZSTD_CCtx* ctx = ZSTD_createCCtx();
  ~Compressor() { ZSTD_freeCCtx(ctx); }
};

Writer::Writer(Output& out, std::string library, int zstd_level)
    : out_(out), level_(zstd_level), zstd_(std::make_unique<Compressor>()) {
  if (zstd_->ctx == nullptr) throw std::runtime_error("mcap: zstd cannot allocate a compression context");
  std::string head(kMagic);
  std::string header;
  put_string(header, "");  // profile: none (our channels are described by their schemas)
  put_string(header, library);
  put_record(head, Opcode::kHeader, header);
  emit(head);
  chunk_.reserve(kChunkBytes + 64 * 1024);
}

Writer::~Writer() = default;

void Writer::emit(std::string_view bytes) {
  if (in_data_) data_crc_ = crc32(bytes, data_crc_);
  position_ += bytes.size();
  out_.write(bytes);
}

void Writer::schema_record(std::string& out, const Schema& s) {
  std::string body;
  put_u16(body, s.id);
  put_string(body, s.name);
  put_string(body, s.encoding);
  put_string(body, s.data);  // bytes with a u32 length, as a string
  put_record(out, Opcode::kSchema, body);
}

void Writer::channel_record(std::string& out, const Channel& c) {
  std::string body;
  put_u16(body, c.id);
  put_u16(body, c.schema);
  put_string(body, c.topic);
  put_string(body, c.encoding);
  std::string map;
  for (const auto& [k, v] : c.metadata) {
    put_string(map, k);
    put_string(map, v);
  }
  put_string(body, map);  // a map: its byte length, then its entries
  put_record(out, Opcode::kChannel, body);
}

std::uint16_t Writer::add_schema(std::string name, std::string encoding, std::string data) {
  if (message_count_ > 0 || finished_) throw std::logic_error("mcap: schemas come before the first message");
  Schema s{static_cast<std::uint16_t>(schemas_.size() + 1), std::move(name), std::move(encoding), std::move(data)};
  std::string rec;
  schema_record(rec, s);
  emit(rec);
  schemas_.push_back(std::move(s));
  return schemas_.back().id;
}

std::uint16_t Writer::add_channel(std::uint16_t schema, std::string topic, std::string message_encoding,
                                  std::vector<std::pair<std::string, std::string>> metadata) {
  if (message_count_ > 0 || finished_) throw std::logic_error("mcap: channels come before the first message");
  if (schema == 0 || schema > schemas_.size()) throw std::logic_error("mcap: a channel names an unknown schema");
  Channel c{static_cast<std::uint16_t>(channels_.size()), schema, std::move(topic), std::move(message_encoding),
            std::move(metadata)};
  std::string rec;
  channel_record(rec, c);
  emit(rec);
  channels_.push_back(std::move(c));
  return channels_.back().id;
}

void Writer::message(std::uint16_t channel, std::uint64_t log_time, std::uint64_t publish_time,
                     std::string_view data) {
  assert(!finished_ && channel < channels_.size());
  Channel& c = channels_[channel];
  if (chunk_.empty()) {
    chunk_start_ = chunk_end_ = log_time;
  }
  chunk_start_ = std::min(chunk_start_, log_time);
  chunk_end_ = std::max(chunk_end_, log_time);
  chunk_index_[channel].emplace_back(log_time, chunk_.size());
  put_u8(chunk_, static_cast<std::uint8_t>(Opcode::kMessage));
  put_u64(chunk_, 2 + 4 + 8 + 8 + data.size());
  put_u16(chunk_, channel);
  put_u32(chunk_, c.sequence++);
  put_u64(chunk_, log_time);
  put_u64(chunk_, publish_time);
  chunk_ += data;

  if (message_count_ == 0) start_time_ = end_time_ = log_time;
  start_time_ = std::min(start_time_, log_time);
  end_time_ = std::max(end_time_, log_time);
  ++message_count_;
  ++channel_counts_[channel];
  if (chunk_.size() >= kChunkBytes) flush_chunk();
}

void Writer::flush_chunk() {
  if (chunk_.empty()) return;
  compressed_.resize(ZSTD_compressBound(chunk_.size()));
  const std::size_t n = ZSTD_compressCCtx(zstd_->ctx, compressed_.data(), compressed_.size(), chunk_.data(),
                                          chunk_.size(), level_);
  if (ZSTD_isError(n)) throw std::runtime_error(std::string("mcap: zstd failed: ") + ZSTD_getErrorName(n));
  compressed_.resize(n);

  ChunkIndex index{chunk_start_, chunk_end_, position_, 0, {}, 0, n, chunk_.size()};
  std::string body;
  put_u64(body, chunk_start_);
  put_u64(body, chunk_end_);
  put_u64(body, chunk_.size());
  put_u32(body, crc32(chunk_));
  put_string(body, "zstd");
  put_u64(body, n);
  body += compressed_;
  std::string rec;
  put_record(rec, Opcode::kChunk, body);
  index.length = rec.size();
  // the message indexes follow the chunk, one per channel it holds, in channel order
  const std::uint64_t indexes_at = position_ + rec.size();
  std::string indexes;
  for (const auto& [channel, entries] : chunk_index_) {
    index.message_index_offsets[channel] = indexes_at + indexes.size();
    std::string content;
    put_u16(content, channel);
    put_u32(content, static_cast<std::uint32_t>(entries.size() * 16));
    for (const auto& [time, offset] : entries) {
      put_u64(content, time);
      put_u64(content, offset);
    }
    put_record(indexes, Opcode::kMessageIndex, content);
  }
  index.message_index_length = indexes.size();
  emit(rec);
  emit(indexes);
  chunks_.push_back(std::move(index));
  chunk_.clear();
  chunk_index_.clear();
}

void Writer::finish() {
  if (finished_) return;
  flush_chunk();
  std::string end;
  std::string crc;
  put_u32(crc, data_crc_);
  put_record(end, Opcode::kDataEnd, crc);
  in_data_ = false;
  emit(end);
  write_summary();
  finished_ = true;
}

void Writer::write_summary() {
  // the summary: each group's place for the summary offsets
  const std::uint64_t summary_start = position_;
  std::string summary;
  struct Group {
    Opcode op;
    std::uint64_t start, length;
  };
  std::vector<Group> groups;
  auto group = [&](Opcode op, auto&& write) {
    const std::size_t at = summary.size();
    write();
    if (summary.size() > at) groups.push_back({op, summary_start + at, summary.size() - at});
  };
  group(Opcode::kSchema, [&] {
    for (const Schema& s : schemas_) schema_record(summary, s);
  });
  group(Opcode::kChannel, [&] {
    for (const Channel& c : channels_) channel_record(summary, c);
  });
  group(Opcode::kStatistics, [&] {
    std::string body;
    put_u64(body, message_count_);
    put_u16(body, static_cast<std::uint16_t>(schemas_.size()));
    put_u32(body, static_cast<std::uint32_t>(channels_.size()));
    put_u32(body, 0);  // attachments
    put_u32(body, 0);  // metadata
    put_u32(body, static_cast<std::uint32_t>(chunks_.size()));
    put_u64(body, start_time_);
    put_u64(body, end_time_);
    std::string counts;
    for (const auto& [channel, count] : channel_counts_) {
      put_u16(counts, channel);
      put_u64(counts, count);
    }
    put_string(body, counts);
    put_record(summary, Opcode::kStatistics, body);
  });
  group(Opcode::kChunkIndex, [&] {
    for (const ChunkIndex& c : chunks_) {
      std::string body;
      put_u64(body, c.start_time);
      put_u64(body, c.end_time);
      put_u64(body, c.offset);
      put_u64(body, c.length);
      std::string offsets;
      for (const auto& [channel, at] : c.message_index_offsets) {
        put_u16(offsets, channel);
        put_u64(offsets, at);
      }
      put_string(body, offsets);
      put_u64(body, c.message_index_length);
      put_string(body, "zstd");
      put_u64(body, c.compressed_size);
      put_u64(body, c.uncompressed_size);
      put_record(summary, Opcode::kChunkIndex, body);
    }
  });
  const std::uint64_t offsets_start = summary_start + summary.size();
  for (const Group& g : groups) {
    std::string body;
    put_u8(body, static_cast<std::uint8_t>(g.op));
    put_u64(body, g.start);
    put_u64(body, g.length);
    put_record(summary, Opcode::kSummaryOffset, body);
  }
  // the footer's CRC covers the summary, the offsets and the footer up to the CRC itself
  std::string footer;
  put_u8(footer, static_cast<std::uint8_t>(Opcode::kFooter));
  put_u64(footer, 8 + 8 + 4);
  put_u64(footer, summary_start);
  put_u64(footer, offsets_start);
  put_u32(footer, crc32(footer, crc32(summary)));
  summary += footer;
  summary += kMagic;
  emit(summary);
}

}  // namespace biped::mcap
