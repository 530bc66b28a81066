// The MCAP writer, read back by a small independent reader of the specification's records: the
// layout (magic, header, data section, summary, footer), every CRC, and every index (message
// indexes, chunk indexes, statistics, summary offsets) consistent with the records they name.

#include <gtest/gtest.h>
#include <zstd.h>

#include <cstring>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include "biped/mcap/writer.hpp"

namespace biped::mcap {
namespace {

class Bytes final : public Output {
 public:
  void write(std::string_view b) override {
    data += b;
    ++writes;
  }
  std::string data;
  int writes = 0;
};

// a cursor over little-endian fields
struct Cursor {
  std::string_view s;
  std::size_t at = 0;
  template <typename T>
  T get() {
    if (at + sizeof(T) > s.size()) throw std::runtime_error("cut short at " + std::to_string(at));
    std::uint64_t v = 0;
    for (std::size_t i = 0; i < sizeof(T); ++i) v |= std::uint64_t{static_cast<unsigned char>(s[at + i])} << (8 * i);
    at += sizeof(T);
    return static_cast<T>(v);
  }
  std::string_view bytes(std::size_t n) {
    if (at + n > s.size()) throw std::runtime_error("cut short at " + std::to_string(at));
    const std::string_view v = s.substr(at, n);
    at += n;
    return v;
  }
  std::string str() { return std::string(bytes(get<std::uint32_t>())); }
  bool done() const { return at == s.size(); }
};

struct Record {
  std::uint8_t op;
  std::uint64_t offset;  // of the opcode
  std::uint64_t length;  // whole record
  std::string_view body;
};

std::vector<Record> records(std::string_view s, std::uint64_t base = 0) {
  std::vector<Record> out;
  Cursor c{s};
  while (!c.done()) {
    const std::uint64_t at = c.at;
    const auto op = c.get<std::uint8_t>();
    const auto len = c.get<std::uint64_t>();
    out.push_back({op, base + at, 9 + len, c.bytes(len)});
  }
  return out;
}

struct Message {
  std::uint16_t channel;
  std::uint32_t sequence;
  std::uint64_t log_time, publish_time;
  std::string data;
};

Message parse_message(std::string_view body) {
  Cursor c{body};
  Message m;
  m.channel = c.get<std::uint16_t>();
  m.sequence = c.get<std::uint32_t>();
  m.log_time = c.get<std::uint64_t>();
  m.publish_time = c.get<std::uint64_t>();
  m.data = std::string(body.substr(c.at));
  return m;
}

// What a file holds, every check of its structure done on the way.
struct Read {
  std::vector<Message> messages;
  std::vector<std::uint64_t> chunk_uncompressed;
  std::uint64_t statistics_messages = 0;
  std::uint32_t statistics_chunks = 0;
  std::map<std::uint16_t, std::uint64_t> channel_counts;
  std::vector<std::string> topics;
  std::uint64_t start_time = 0, end_time = 0;
};

Read read_file(const std::string& f) {
  Read r;
  EXPECT_EQ(f.substr(0, 8), std::string(kMagic));
  EXPECT_EQ(f.substr(f.size() - 8), std::string(kMagic));
  const std::vector<Record> all = records(std::string_view(f).substr(8, f.size() - 16), 8);
  EXPECT_FALSE(all.empty());
  EXPECT_EQ(all.front().op, 0x01) << "the header comes first";
  EXPECT_EQ(all.back().op, 0x02) << "the footer comes last";
  // the footer: the summary's place and its CRC
  Cursor foot{all.back().body};
  const auto summary_start = foot.get<std::uint64_t>();
  const auto offsets_start = foot.get<std::uint64_t>();
  const auto summary_crc = foot.get<std::uint32_t>();
  const std::uint64_t footer_at = all.back().offset;
  EXPECT_EQ(summary_crc, crc32(std::string_view(f).substr(summary_start, footer_at + 1 + 8 + 16 - summary_start)));

  std::map<std::uint64_t, const Record*> by_offset;
  for (const Record& rec : all) by_offset[rec.offset] = &rec;
  bool data_ended = false;
  std::map<std::uint64_t, std::uint64_t> chunk_lengths;  // offset -> record length
  std::map<std::uint64_t, std::map<std::uint16_t, std::uint64_t>> chunk_message_indexes;
  std::uint64_t last_chunk = 0;
  for (const Record& rec : all) {
    if (rec.op == 0x0F) {
      // data end: the CRC of everything before it
      Cursor c{rec.body};
      EXPECT_EQ(c.get<std::uint32_t>(), crc32(std::string_view(f).substr(0, rec.offset)));
      EXPECT_EQ(rec.offset + rec.length, summary_start) << "the summary follows the data end";
      data_ended = true;
      continue;
    }
    if (data_ended) continue;
    if (rec.op == 0x04) {
      Cursor c{rec.body};
      c.get<std::uint16_t>();
      c.get<std::uint16_t>();
      r.topics.push_back(c.str());
    }
    if (rec.op == 0x05) ADD_FAILURE() << "a message outside a chunk";
    if (rec.op == 0x06) {
      Cursor c{rec.body};
      const auto start = c.get<std::uint64_t>(), end = c.get<std::uint64_t>();
      const auto size = c.get<std::uint64_t>();
      const auto crc = c.get<std::uint32_t>();
      EXPECT_EQ(c.str(), "zstd");
      const std::string_view packed = c.bytes(c.get<std::uint64_t>());
      EXPECT_TRUE(c.done());
      std::string raw(size, '\0');
      const std::size_t n = ZSTD_decompress(raw.data(), raw.size(), packed.data(), packed.size());
      EXPECT_FALSE(ZSTD_isError(n));
      EXPECT_EQ(n, size);
      EXPECT_EQ(crc, crc32(raw)) << "the chunk's CRC is of its uncompressed records";
      r.chunk_uncompressed.push_back(size);
      chunk_lengths[rec.offset] = rec.length;
      last_chunk = rec.offset;
      // the chunk's messages, by offset in it, for its message indexes
      std::map<std::uint64_t, Message> at;
      for (const Record& m : records(raw)) {
        EXPECT_EQ(m.op, 0x05);
        Message msg = parse_message(m.body);
        EXPECT_GE(msg.log_time, start);
        EXPECT_LE(msg.log_time, end);
        at[m.offset] = msg;
        r.messages.push_back(msg);
      }
      // the message indexes right after the chunk: one per channel in it, naming each message
      std::uint64_t next = rec.offset + rec.length;
      std::size_t indexed = 0;
      while (by_offset.count(next) != 0 && by_offset[next]->op == 0x07) {
        const Record& ix = *by_offset[next];
        Cursor m{ix.body};
        const auto channel = m.get<std::uint16_t>();
        chunk_message_indexes[rec.offset][channel] = ix.offset;
        Cursor entries{m.bytes(m.get<std::uint32_t>())};
        EXPECT_TRUE(m.done());
        while (!entries.done()) {
          const auto time = entries.get<std::uint64_t>();
          const auto offset = entries.get<std::uint64_t>();
          if (at.count(offset) != 1u) {
            ADD_FAILURE() << "a message index names no message";
            continue;
          }
          EXPECT_EQ(at[offset].channel, channel);
          EXPECT_EQ(at[offset].log_time, time);
          ++indexed;
        }
        next = ix.offset + ix.length;
      }
      EXPECT_EQ(indexed, at.size()) << "every message of the chunk is indexed";
    }
  }
  EXPECT_TRUE(data_ended);

  // the summary: schemas, channels, statistics, chunk indexes; then the summary offsets
  std::map<std::uint8_t, std::pair<std::uint64_t, std::uint64_t>> groups;
  std::uint64_t summary_end = summary_start;
  std::size_t chunk_indexes = 0;
  for (const Record& rec : all) {
    if (rec.offset < summary_start || rec.op == 0x02) continue;
    if (rec.offset < offsets_start) {
      summary_end = rec.offset + rec.length;
      auto& g = groups[rec.op];
      if (g.second == 0) g.first = rec.offset;
      EXPECT_EQ(g.first + g.second, rec.offset) << "a group's records are contiguous";
      g.second += rec.length;
    }
    if (rec.op == 0x0B) {
      Cursor c{rec.body};
      r.statistics_messages = c.get<std::uint64_t>();
      c.get<std::uint16_t>();
      c.get<std::uint32_t>();
      EXPECT_EQ(c.get<std::uint32_t>(), 0u);
      EXPECT_EQ(c.get<std::uint32_t>(), 0u);
      r.statistics_chunks = c.get<std::uint32_t>();
      r.start_time = c.get<std::uint64_t>();
      r.end_time = c.get<std::uint64_t>();
      Cursor counts{c.bytes(c.get<std::uint32_t>())};
      while (!counts.done()) {
        const auto ch = counts.get<std::uint16_t>();
        r.channel_counts[ch] = counts.get<std::uint64_t>();
      }
    }
    if (rec.op == 0x08) {
      ++chunk_indexes;
      Cursor c{rec.body};
      c.get<std::uint64_t>();
      c.get<std::uint64_t>();
      const auto offset = c.get<std::uint64_t>(), length = c.get<std::uint64_t>();
      EXPECT_EQ(chunk_lengths[offset], length) << "a chunk index names its chunk";
      Cursor offsets{c.bytes(c.get<std::uint32_t>())};
      std::map<std::uint16_t, std::uint64_t> named;
      while (!offsets.done()) {
        const auto ch = offsets.get<std::uint16_t>();
        named[ch] = offsets.get<std::uint64_t>();
      }
      EXPECT_EQ(named, chunk_message_indexes[offset]);
      const auto index_length = c.get<std::uint64_t>();
      std::uint64_t sum = 0;
      for (const auto& [ch, at] : named) sum += by_offset[at]->length;
      EXPECT_EQ(index_length, sum);
      EXPECT_EQ(c.str(), "zstd");
      const auto compressed = c.get<std::uint64_t>();
      c.get<std::uint64_t>();
      EXPECT_GT(compressed, 0u);
    }
    if (rec.op == 0x0E) {
      Cursor c{rec.body};
      const auto op = c.get<std::uint8_t>();
      const auto start = c.get<std::uint64_t>(), length = c.get<std::uint64_t>();
      EXPECT_EQ(groups[op], std::make_pair(start, length)) << "summary offset of group " << int(op);
    }
  }
  EXPECT_EQ(summary_end, offsets_start);
  EXPECT_EQ(chunk_indexes, r.chunk_uncompressed.size());
  (void)last_chunk;
  return r;
}

struct Fixture {
  Bytes out;
  Writer w{out, "test"};
  std::uint16_t a = 0, b = 0;
  Fixture() {
    const std::uint16_t s = w.add_schema("test.A", "protobuf", std::string("\x0a\x01x", 3));
    a = w.add_channel(s, "/a", "protobuf");
    b = w.add_channel(s, "/b", "protobuf", {{"k", "v"}});
  }
};

TEST(McapWriter, ARecordingOfTwoChannelsReadsBackWithEveryIndexAndCrcConsistent) {
  Fixture f;
  for (std::uint64_t i = 0; i < 1000; ++i) {
    const std::string text = std::string("a").append(std::to_string(i));
    f.w.message(f.a, i * 1000000, i * 1000000, text);
    if (i % 10 == 0) f.w.message(f.b, i * 1000000 + 5, i * 1000000 + 5, "b");
  }
  f.w.finish();
  const Read r = read_file(f.out.data);
  ASSERT_EQ(r.messages.size(), 1100u);
  EXPECT_EQ(r.statistics_messages, 1100u);
  EXPECT_EQ(r.channel_counts.at(f.a), 1000u);
  EXPECT_EQ(r.channel_counts.at(f.b), 100u);
  EXPECT_EQ(r.statistics_chunks, 1u);
  EXPECT_EQ(r.start_time, 0u);
  EXPECT_EQ(r.end_time, 999000000u);
  EXPECT_EQ(r.topics, (std::vector<std::string>{"/a", "/b"}));
  // messages in order, sequences per channel from 0
  std::uint32_t seq_a = 0;
  for (const Message& m : r.messages) {
    if (m.channel == f.a) {
      EXPECT_EQ(m.sequence, seq_a);
      EXPECT_EQ(m.data, std::string("a").append(std::to_string(seq_a)));
      ++seq_a;
    }
  }
}

TEST(McapWriter, ChunksCloseAtAboutAMebibyteAndLeaveAsTheyFill) {
  Fixture f;
  const std::string payload(1000, 'x');
  int writes_before_finish = 0;
  for (std::uint64_t i = 0; i < 5000; ++i) {
    f.w.message(i % 3 == 0 ? f.b : f.a, i, i, payload);
    if (i == 2500) writes_before_finish = f.out.writes;
  }
  EXPECT_GT(writes_before_finish, 3) << "chunks are written as they fill, not at the end";
  f.w.finish();
  const Read r = read_file(f.out.data);
  EXPECT_EQ(r.messages.size(), 5000u);
  ASSERT_EQ(r.chunk_uncompressed.size(), 5u);
  for (std::size_t i = 0; i + 1 < r.chunk_uncompressed.size(); ++i) {
    EXPECT_GE(r.chunk_uncompressed[i], Writer::kChunkBytes);
    EXPECT_LT(r.chunk_uncompressed[i], Writer::kChunkBytes + 1100);
  }
  EXPECT_EQ(r.statistics_chunks, 5u);
  // the compressed file is smaller than its payload (repetitive here)
  EXPECT_LT(f.out.data.size(), 5000u * 1000u / 10u);
}

TEST(McapWriter, TheSameMessagesGiveTheSameBytes) {
  auto make = [] {
    Fixture f;
    for (std::uint64_t i = 0; i < 3000; ++i) f.w.message(f.a, i, i, std::to_string(i * i));
    f.w.finish();
    return f.out.data;
  };
  EXPECT_EQ(make(), make());
}

TEST(McapWriter, AnEmptyRecordingIsValidAndSchemasAfterMessagesAreRefused) {
  {
    Fixture f;
    f.w.finish();
    const Read r = read_file(f.out.data);
    EXPECT_TRUE(r.messages.empty());
    EXPECT_EQ(r.statistics_chunks, 0u);
  }
  Fixture f;
  f.w.message(f.a, 1, 1, "x");
  EXPECT_THROW(f.w.add_schema("s", "protobuf", ""), std::logic_error);
  EXPECT_THROW(f.w.add_channel(1, "/c", "protobuf"), std::logic_error);
  Fixture g;
  EXPECT_THROW(g.w.add_channel(7, "/c", "protobuf"), std::logic_error) << "an unknown schema";
}

TEST(McapWriter, Crc32IsZlibsAndContinues) {
  EXPECT_EQ(crc32("123456789"), 0xCBF43926u);  // the check value of CRC-32/ISO-HDLC
  EXPECT_EQ(crc32(""), 0u);
  EXPECT_EQ(crc32("56789", crc32("1234")), crc32("123456789"));
  const std::string long_text(1000, 'q');
  EXPECT_EQ(crc32(long_text.substr(3), crc32(long_text.substr(0, 3))), crc32(long_text));
}

}  // namespace
}  // namespace biped::mcap
