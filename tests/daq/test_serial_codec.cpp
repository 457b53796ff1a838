#include "redlab/daq/serial_codec.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <random>
#include <vector>

#include "alloc_counter.hpp"
#include "redlab/daq/cobs.hpp"
#include "redlab/daq/crc16.hpp"

namespace {

using namespace redlab::daq;
using namespace redlab::daq::serial;
using Bytes = std::vector<std::uint8_t>;

constexpr SampleWidth kWidths[] = {SampleWidth::k16, SampleWidth::k24, SampleWidth::k32};

/// Line rate of 921600 baud, 8N1: 10 bit times per byte (B/s).
constexpr double kLineBytesPerSecond = 921600.0 / 10.0;

std::int32_t width_min(SampleWidth w) {
  return w == SampleWidth::k32 ? INT32_MIN : -(std::int32_t{1} << (8 * static_cast<int>(w) - 1));
}
std::int32_t width_max(SampleWidth w) {
  return w == SampleWidth::k32 ? INT32_MAX : (std::int32_t{1} << (8 * static_cast<int>(w) - 1)) - 1;
}

/// splitmix64: a stateless hash, so a sample set can be regenerated from its sequence number.
std::uint64_t mix(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

/// Sample set number `seq` of a board streaming at 2 kHz: counts uniform over the width's range.
RawSample sample_for(std::uint32_t seq, int channels, SampleWidth w, std::uint64_t salt = 0) {
  RawSample s;
  s.seq = seq;
  s.device_time_us = 1'000'000'000ULL + 500ULL * seq;
  s.channel_count = static_cast<std::uint8_t>(channels);
  const std::uint64_t h = mix(seq ^ (salt << 40));
  s.status = static_cast<std::uint16_t>(h & 0x0F);
  s.temperature_cC = static_cast<std::int16_t>(2500 + static_cast<int>((h >> 8) % 400));
  const int bits = 8 * static_cast<int>(w);
  for (int c = 0; c < channels; ++c) {
    const std::uint64_t r = mix(h + static_cast<std::uint64_t>(c));
    const std::uint32_t u = static_cast<std::uint32_t>(r) >> (32 - bits);
    s.counts[static_cast<std::size_t>(c)] = static_cast<std::int32_t>(u << (32 - bits)) >> (32 - bits);
  }
  return s;
}

bool same_set(const RawSample& a, const RawSample& b) {
  return a.seq == b.seq && a.device_time_us == b.device_time_us && a.channel_count == b.channel_count &&
         a.status == b.status && a.temperature_cC == b.temperature_cC && a.counts == b.counts;
}

Bytes encode(const RawSample& s, SampleWidth w) {
  Bytes out(kMaxWireFrameSize);
  const EncodeResult r = encode_frame(s, w, out);
  EXPECT_EQ(r.status, EncodeStatus::kOk);
  out.resize(r.size);
  return out;
}

void append(Bytes& to, const Bytes& from) { to.insert(to.end(), from.begin(), from.end()); }

/// COBS-encodes an arbitrary decoded frame and appends the delimiter, for hand-made bad frames.
Bytes wire(const Bytes& decoded) {
  Bytes out(cobs_max_encoded_size(decoded.size()) + 1);
  const CobsResult r = cobs_encode(decoded, out);
  out.resize(r.size);
  out.push_back(0x00);
  return out;
}

/// A decoded frame whose CRC is correct for whatever the header says.
Bytes with_crc(Bytes body) {
  const std::uint16_t crc = crc16_ibm3740(body);
  body.push_back(static_cast<std::uint8_t>(crc & 0xFF));
  body.push_back(static_cast<std::uint8_t>(crc >> 8));
  return body;
}

/// The decoded bytes (header + samples, no CRC) of a valid frame.
Bytes body_of(const RawSample& s, SampleWidth w) {
  const Bytes enc = encode(s, w);
  Bytes dec(enc.size());
  const CobsResult r = cobs_decode(std::span(enc).first(enc.size() - 1), dec);
  dec.resize(r.size - kCrcSize);
  return dec;
}

std::vector<RawSample> decode_all(SerialDecoder& d, const Bytes& bytes, std::int64_t host_ns = 0) {
  std::vector<RawSample> got;
  d.feed(bytes, host_ns, [&](const RawSample& s) { got.push_back(s); });
  return got;
}

TEST(SerialCodec, RoundTripsEveryWidthAndChannelCountFrom1To16) {
  for (const SampleWidth w : kWidths) {
    for (int n = 1; n <= kMaxBoardChannels; ++n) {
      std::vector<RawSample> sent;
      for (std::uint32_t k = 0; k < 16; ++k) {
        sent.push_back(sample_for(k, n, w, static_cast<std::uint64_t>(n)));
      }
      // Extremes of every field.
      RawSample lo = sent[0];
      RawSample hi = sent[1];
      for (int c = 0; c < n; ++c) {
        lo.counts[static_cast<std::size_t>(c)] = width_min(w);
        hi.counts[static_cast<std::size_t>(c)] = width_max(w);
      }
      lo.seq = 0;
      lo.device_time_us = 0;
      lo.status = 0;
      lo.temperature_cC = INT16_MIN;
      hi.seq = UINT32_MAX;
      hi.device_time_us = UINT64_MAX;
      hi.status = UINT16_MAX;
      hi.temperature_cC = INT16_MAX;
      sent.push_back(lo);
      sent.push_back(hi);

      Bytes stream = {0x00};
      for (const RawSample& s : sent) {
        const Bytes frame = encode(s, w);
        EXPECT_EQ(frame.size(), wire_frame_size(n, w));
        append(stream, frame);
      }
      SerialDecoder d;
      const std::vector<RawSample> got = decode_all(d, stream);
      ASSERT_EQ(got.size(), sent.size()) << "width " << static_cast<int>(w) << " channels " << n;
      for (std::size_t i = 0; i < sent.size(); ++i) {
        EXPECT_TRUE(same_set(got[i], sent[i])) << "width " << static_cast<int>(w) << " channels " << n << " #" << i;
        for (int c = n; c < kMaxBoardChannels; ++c) {
          EXPECT_EQ(got[i].counts[static_cast<std::size_t>(c)], 0);
        }
      }
      EXPECT_EQ(d.counters().frames_ok, sent.size());
      EXPECT_EQ(d.counters().resyncs, 0U);
      EXPECT_EQ(d.counters().bytes_skipped, 0U);
    }
  }
}

TEST(SerialCodec, EncodesTheSpecExampleByteForByte) {
  // daq/docs/serial-protocol.md, "Example" (bytes computed independently of this codec).
  const Bytes wire_bytes = {0x06, 0x01, 0x01, 0x02, 0x02, 0x01, 0x01, 0x01, 0x04, 0x40, 0x42, 0x0F, 0x01, 0x01,
                            0x01, 0x01, 0x02, 0x03, 0x09, 0xC4, 0x09, 0xE8, 0x03, 0xFE, 0xFF, 0x06, 0x36, 0x00};
  RawSample s;
  s.seq = 1;
  s.device_time_us = 1'000'000;
  s.channel_count = 2;
  s.status = status_bit::kSupplyOk | status_bit::kTemperatureValid;
  s.temperature_cC = 2500;
  s.counts[0] = 1000;
  s.counts[1] = -2;
  EXPECT_EQ(encode(s, SampleWidth::k16), wire_bytes);
  Bytes stream = {0x00};
  append(stream, wire_bytes);
  SerialDecoder d;
  const auto got = decode_all(d, stream);
  ASSERT_EQ(got.size(), 1U);
  EXPECT_TRUE(same_set(got[0], s));
}

TEST(SerialCodec, EightChannelsOf16BitsAt2kHzFitA921600BaudLine) {
  // The spec's bandwidth table, recomputed from the codec's own sizes.
  constexpr double kRate = 2000.0;  // sample sets per second
  const double need_16 = static_cast<double>(wire_frame_size(8, SampleWidth::k16)) * kRate;
  EXPECT_EQ(wire_frame_size(8, SampleWidth::k16), 40U);
  EXPECT_LT(need_16, kLineBytesPerSecond);
  EXPECT_NEAR(need_16 / kLineBytesPerSecond, 0.868, 0.001);
  // 24- and 32-bit samples do not fit at 2 kHz; the spec gives their highest rates.
  EXPECT_GT(static_cast<double>(wire_frame_size(8, SampleWidth::k24)) * kRate, kLineBytesPerSecond);
  EXPECT_EQ(std::floor(kLineBytesPerSecond / static_cast<double>(wire_frame_size(8, SampleWidth::k24))), 1920.0);
  EXPECT_EQ(std::floor(kLineBytesPerSecond / static_cast<double>(wire_frame_size(8, SampleWidth::k32))), 1645.0);
}

TEST(SerialCodec, EncoderRefusesCountsThatDoNotFitTheWidth) {
  RawSample s = sample_for(1, 4, SampleWidth::k16);
  Bytes out(kMaxWireFrameSize);
  s.counts[2] = 32768;
  EXPECT_EQ(encode_frame(s, SampleWidth::k16, out).status, EncodeStatus::kCountOutOfRange);
  s.counts[2] = -32769;
  EXPECT_EQ(encode_frame(s, SampleWidth::k16, out).status, EncodeStatus::kCountOutOfRange);
  s.counts[2] = 1 << 23;
  EXPECT_EQ(encode_frame(s, SampleWidth::k24, out).status, EncodeStatus::kCountOutOfRange);
  EXPECT_EQ(encode_frame(s, SampleWidth::k32, out).status, EncodeStatus::kOk);
}

TEST(SerialCodec, EncoderRefusesChannelCountOutside1To16AndShortBuffers) {
  RawSample s = sample_for(1, 4, SampleWidth::k16);
  Bytes out(kMaxWireFrameSize);
  s.channel_count = 0;
  EXPECT_EQ(encode_frame(s, SampleWidth::k16, out).status, EncodeStatus::kBadChannelCount);
  s.channel_count = 17;
  EXPECT_EQ(encode_frame(s, SampleWidth::k16, out).status, EncodeStatus::kBadChannelCount);
  s.channel_count = 4;
  EXPECT_EQ(encode_frame(s, SampleWidth::k16, std::span(out).first(wire_frame_size(4, SampleWidth::k16) - 1)).status,
            EncodeStatus::kBufferTooSmall);
}

TEST(SerialDecoder, DecodesTheSameSetsHoweverTheStreamIsChunked) {
  Bytes stream = {0x00};
  std::vector<RawSample> sent;
  for (std::uint32_t k = 0; k < 200; ++k) {
    sent.push_back(sample_for(k, 1 + static_cast<int>(k % 16), kWidths[k % 3]));
    append(stream, encode(sent.back(), kWidths[k % 3]));
  }
  std::mt19937_64 rng(5);
  for (const std::size_t max_chunk : {std::size_t{1}, std::size_t{3}, std::size_t{64}, std::size_t{1000}}) {
    SerialDecoder d;
    std::vector<RawSample> got;
    std::size_t pos = 0;
    while (pos < stream.size()) {
      const std::size_t len = std::min(stream.size() - pos, 1 + static_cast<std::size_t>(rng() % max_chunk));
      d.feed(std::span(stream).subspan(pos, len), 0, [&](const RawSample& s) { got.push_back(s); });
      pos += len;
    }
    ASSERT_EQ(got.size(), sent.size()) << "chunks up to " << max_chunk;
    for (std::size_t i = 0; i < sent.size(); ++i) {
      EXPECT_TRUE(same_set(got[i], sent[i])) << "chunks up to " << max_chunk << " #" << i;
    }
    EXPECT_EQ(d.counters().bytes_in, stream.size());
    EXPECT_EQ(d.counters().resyncs, 0U);
  }
}

TEST(SerialDecoder, SkipsBytesBeforeTheFirstDelimiterAsOneResync) {
  Bytes stream = {0x12, 0x34, 0x56};  // tail of a frame sent before we started listening
  const RawSample s = sample_for(9, 8, SampleWidth::k16);
  append(stream, {0x00});
  append(stream, encode(s, SampleWidth::k16));
  SerialDecoder d;
  const auto got = decode_all(d, stream);
  ASSERT_EQ(got.size(), 1U);
  EXPECT_TRUE(same_set(got[0], s));
  EXPECT_EQ(d.counters().resyncs, 1U);
  EXPECT_EQ(d.counters().bytes_skipped, 3U);
  EXPECT_EQ(d.counters().malformed + d.counters().crc_errors, 0U);
}

TEST(SerialDecoder, IgnoresRepeatedDelimitersBetweenFrames) {
  Bytes stream = {0x00, 0x00, 0x00};
  append(stream, encode(sample_for(1, 3, SampleWidth::k24), SampleWidth::k24));
  append(stream, {0x00, 0x00});
  append(stream, encode(sample_for(2, 3, SampleWidth::k24), SampleWidth::k24));
  SerialDecoder d;
  EXPECT_EQ(decode_all(d, stream).size(), 2U);
  EXPECT_EQ(d.counters().resyncs, 0U);
  EXPECT_EQ(d.counters().bytes_skipped, 0U);
}

TEST(SerialDecoder, CountsEachStructuralErrorAsMalformedAndDecodesTheNextFrame) {
  const RawSample good = sample_for(100, 4, SampleWidth::k16);
  const Bytes body = body_of(good, SampleWidth::k16);
  struct Case {
    const char* what;
    Bytes frame;
    FrameError error;
  };
  auto patched = [&](std::size_t at, std::uint8_t value) {
    Bytes b = body;
    b[at] = value;
    return wire(with_crc(b));
  };
  Bytes longer = body;
  longer.push_back(0x55);
  Bytes shorter = body;
  shorter.pop_back();
  std::vector<Case> cases = {
      {"version 2", patched(0, 2), FrameError::kBadVersion},
      {"version 0", patched(0, 0), FrameError::kBadVersion},
      {"type 0x02", patched(1, 2), FrameError::kBadType},
      {"width 1", patched(2, 1), FrameError::kBadWidth},
      {"width 5", patched(2, 5), FrameError::kBadWidth},
      {"0 channels", patched(3, 0), FrameError::kBadChannelCount},
      {"17 channels", patched(3, 17), FrameError::kBadChannelCount},
      {"5 channels in a 4-channel frame", patched(3, 5), FrameError::kLengthMismatch},
      {"one byte too many", wire(with_crc(longer)), FrameError::kLengthMismatch},
      {"one byte too few", wire(with_crc(shorter)), FrameError::kLengthMismatch},
      {"too short for any frame", wire(with_crc(Bytes(body.begin(), body.begin() + 10))), FrameError::kTooShort},
      {"COBS code past the end", {0x09, 0x01, 0x01, 0x00}, FrameError::kCobs},
  };
  for (const Case& c : cases) {
    Bytes stream = {0x00};
    append(stream, c.frame);
    append(stream, encode(good, SampleWidth::k16));
    SerialDecoder d;
    const auto got = decode_all(d, stream);
    ASSERT_EQ(got.size(), 1U) << c.what;
    EXPECT_TRUE(same_set(got[0], good)) << c.what;
    EXPECT_EQ(d.counters().malformed, 1U) << c.what;
    EXPECT_EQ(d.counters().crc_errors, 0U) << c.what;
    EXPECT_EQ(d.counters().resyncs, 1U) << c.what;
    EXPECT_EQ(d.counters().bytes_skipped, c.frame.size() - 1) << c.what;
    EXPECT_EQ(d.last_error(), c.error) << c.what << ": " << frame_error_text(d.last_error());
  }
}

TEST(SerialDecoder, CountsCrcMismatchAndDecodesTheNextFrame) {
  const RawSample a = sample_for(1, 8, SampleWidth::k16);
  const RawSample b = sample_for(2, 8, SampleWidth::k16);
  Bytes body = body_of(a, SampleWidth::k16);
  Bytes bad = with_crc(body);
  bad[bad.size() - 1] ^= 0x01;
  Bytes stream = {0x00};
  append(stream, wire(bad));
  append(stream, encode(b, SampleWidth::k16));
  SerialDecoder d;
  const auto got = decode_all(d, stream);
  ASSERT_EQ(got.size(), 1U);
  EXPECT_TRUE(same_set(got[0], b));
  EXPECT_EQ(d.counters().crc_errors, 1U);
  EXPECT_EQ(d.counters().malformed, 0U);
  EXPECT_EQ(d.last_error(), FrameError::kCrc);
}

TEST(SerialDecoder, CountsARunWithoutDelimiterOnceAsOversizeAndRecovers) {
  SerialDecoder d;
  const Bytes start = {0x00};
  d.feed(start, 0, [](const RawSample&) {});
  const Bytes junk(300, 0x5A);
  for (int k = 0; k < 4; ++k) {  // 1200 bytes over four reads
    d.feed(junk, 0, [](const RawSample&) {});
  }
  const RawSample s = sample_for(3, 16, SampleWidth::k32);
  Bytes tail = {0x00};
  append(tail, encode(s, SampleWidth::k32));
  const auto got = decode_all(d, tail);
  ASSERT_EQ(got.size(), 1U);
  EXPECT_TRUE(same_set(got[0], s));
  EXPECT_EQ(d.counters().oversize, 1U);
  EXPECT_EQ(d.counters().resyncs, 1U);
  EXPECT_EQ(d.counters().bytes_skipped, 1200U);
  EXPECT_EQ(d.last_error(), FrameError::kOversize);
}

TEST(SerialDecoder, CountsSequenceGapsAndTheSetsTheyMissed) {
  Bytes stream = {0x00};
  for (const std::uint32_t seq : {10U, 11U, 14U, 15U, 25U}) {
    append(stream, encode(sample_for(seq, 2, SampleWidth::k16), SampleWidth::k16));
  }
  SerialDecoder d;
  EXPECT_EQ(decode_all(d, stream).size(), 5U);
  EXPECT_EQ(d.counters().sequence_gaps, 2U);
  EXPECT_EQ(d.counters().missing_sets, 2U + 9U);
  EXPECT_EQ(d.counters().sequence_restarts, 0U);
}

TEST(SerialDecoder, TakesABackwardJumpAsARestartNotAHugeGap) {
  Bytes stream = {0x00};
  for (const std::uint32_t seq : {5000U, 5001U, 0U, 1U}) {
    append(stream, encode(sample_for(seq, 2, SampleWidth::k16), SampleWidth::k16));
  }
  SerialDecoder d;
  EXPECT_EQ(decode_all(d, stream).size(), 4U);
  EXPECT_EQ(d.counters().sequence_restarts, 1U);
  EXPECT_EQ(d.counters().sequence_gaps, 0U);
  EXPECT_EQ(d.counters().missing_sets, 0U);
}

TEST(SerialDecoder, DropsAnExactRepeatOfTheLastFrameAndCountsItAsADuplicate) {
  const Bytes f1 = encode(sample_for(1, 4, SampleWidth::k16), SampleWidth::k16);
  const Bytes f2 = encode(sample_for(2, 4, SampleWidth::k16), SampleWidth::k16);
  Bytes stream = {0x00};
  append(stream, encode(sample_for(0, 4, SampleWidth::k16), SampleWidth::k16));
  append(stream, f1);
  append(stream, f1);  // sent twice in a row
  append(stream, f2);
  Bytes bad = f2;
  bad[5] ^= 0x40;  // a damaged copy between two intact ones: rejected, not "the last frame"
  append(stream, bad);
  append(stream, f2);
  append(stream, encode(sample_for(3, 4, SampleWidth::k16), SampleWidth::k16));
  SerialDecoder d;
  const std::vector<RawSample> got = decode_all(d, stream);
  std::vector<std::uint32_t> seqs;
  for (const RawSample& s : got) seqs.push_back(s.seq);
  EXPECT_EQ(seqs, (std::vector<std::uint32_t>{0, 1, 2, 3}));
  EXPECT_EQ(d.counters().duplicate_frames, 2U);
  EXPECT_EQ(d.counters().frames_ok, 4U);  // delivered frames only
  EXPECT_EQ(d.counters().crc_errors, 1U);
  EXPECT_EQ(d.counters().sequence_gaps + d.counters().sequence_restarts, 0U);
  EXPECT_EQ(d.last_error(), FrameError::kCrc);  // a duplicate is not a rejection

  // After reset() (a reconnect) nothing is "the frame before": the same frame is delivered again.
  d.reset();
  Bytes again = {0x00};
  append(again, encode(sample_for(3, 4, SampleWidth::k16), SampleWidth::k16));
  EXPECT_EQ(decode_all(d, again).size(), 1U);
  EXPECT_EQ(d.counters().duplicate_frames, 2U);
}

TEST(SerialDecoder, ARepeatedSequenceNumberWithOtherContentIsDeliveredAsARestart) {
  Bytes stream = {0x00};
  append(stream, encode(sample_for(7, 4, SampleWidth::k16), SampleWidth::k16));
  append(stream, encode(sample_for(8, 4, SampleWidth::k16), SampleWidth::k16));
  append(stream, encode(sample_for(8, 4, SampleWidth::k16, /*salt=*/1), SampleWidth::k16));  // seq 8, other readings
  append(stream, encode(sample_for(9, 4, SampleWidth::k16), SampleWidth::k16));
  append(stream, encode(sample_for(8, 4, SampleWidth::k16), SampleWidth::k16));  // the first 8 again, later
  SerialDecoder d;
  const std::vector<RawSample> got = decode_all(d, stream);
  ASSERT_EQ(got.size(), 5U);
  EXPECT_TRUE(same_set(got[2], sample_for(8, 4, SampleWidth::k16, 1)));
  EXPECT_EQ(d.counters().duplicate_frames, 0U);  // only an identical copy of the frame just before is one
  EXPECT_EQ(d.counters().sequence_restarts, 2U);
  EXPECT_EQ(d.counters().sequence_gaps, 0U);
}

TEST(SerialDecoder, SequenceWrapAt2To32IsNotAGap) {
  Bytes stream = {0x00};
  for (const std::uint32_t seq : {UINT32_MAX - 1, UINT32_MAX, 0U, 1U}) {
    append(stream, encode(sample_for(seq, 2, SampleWidth::k16), SampleWidth::k16));
  }
  SerialDecoder d;
  EXPECT_EQ(decode_all(d, stream).size(), 4U);
  EXPECT_EQ(d.counters().sequence_gaps + d.counters().sequence_restarts, 0U);
}

TEST(SerialDecoder, StampsEachSetWithTheHostTimeOfItsChunk) {
  SerialDecoder d;
  Bytes first = {0x00};
  const Bytes frame = encode(sample_for(1, 2, SampleWidth::k16), SampleWidth::k16);
  append(first, Bytes(frame.begin(), frame.begin() + 10));
  EXPECT_TRUE(decode_all(d, first, 111).empty());
  const auto got = decode_all(d, Bytes(frame.begin() + 10, frame.end()), 222);
  ASSERT_EQ(got.size(), 1U);
  EXPECT_EQ(got[0].host_time_ns, 222);  // the time the frame became complete
}

TEST(SerialDecoder, BufferFeedStopsWhenFullAndResumesWhereItStopped) {
  Bytes stream = {0x00};
  std::vector<RawSample> sent;
  for (std::uint32_t k = 0; k < 10; ++k) {
    sent.push_back(sample_for(k, 6, SampleWidth::k24));
    append(stream, encode(sent.back(), SampleWidth::k24));
  }
  SerialDecoder d;
  std::array<RawSample, 3> buf{};
  std::vector<RawSample> got;
  std::span<const std::uint8_t> rest(stream);
  while (!rest.empty()) {
    const FeedResult r = d.feed(rest, 0, std::span(buf));
    ASSERT_LE(r.produced, buf.size());
    got.insert(got.end(), buf.begin(), buf.begin() + static_cast<std::ptrdiff_t>(r.produced));
    rest = rest.subspan(r.consumed);
  }
  ASSERT_EQ(got.size(), sent.size());
  for (std::size_t i = 0; i < sent.size(); ++i) {
    EXPECT_TRUE(same_set(got[i], sent[i]));
  }
}

TEST(SerialDecoder, DecodesWithoutAllocating) {
  Bytes stream = {0x00};
  for (std::uint32_t k = 0; k < 100; ++k) {
    append(stream, encode(sample_for(k, 8, SampleWidth::k16), SampleWidth::k16));
  }
  append(stream, Bytes(500, 0x33));  // an oversize run too
  SerialDecoder d;
  std::size_t seen = 0;
  const redlab::test::AllocationScope scope;
  for (std::size_t pos = 0; pos < stream.size(); pos += 7) {
    d.feed(std::span(stream).subspan(pos, std::min<std::size_t>(7, stream.size() - pos)), 0,
           [&](const RawSample&) { ++seen; });
  }
  EXPECT_EQ(scope.count(), 0U);
  EXPECT_EQ(seen, 100U);
}

// ---------------------------------------------------------------------------------------------
// Corruption. The analysis behind the bounds is in daq/docs/serial-protocol.md, "Error detection".

/// Positions of the COBS code bytes in an encoded frame (delimiter excluded).
std::vector<bool> code_positions(std::span<const std::uint8_t> enc) {
  std::vector<bool> code(enc.size(), false);
  for (std::size_t p = 0; p < enc.size(); p += enc[p]) {
    code[p] = true;
  }
  return code;
}

/// Whether a single inserted byte can leave a frame of n channels × w bytes with a length that
/// some other valid header would explain (20 + n'·w' + 2 = old length + 1).
bool insertion_can_alias(int n, SampleWidth w) {
  const int target = n * static_cast<int>(w) + 1;
  for (int w2 = 2; w2 <= 4; ++w2) {
    if (target % w2 == 0 && target / w2 >= 1 && target / w2 <= kMaxBoardChannels) {
      return true;
    }
  }
  return false;
}

/// Smallest k with P(Poisson(mean) > k) < tail.
int poisson_upper(double mean, double tail) {
  double term = std::exp(-mean);
  double cdf = term;
  int k = 0;
  while (1.0 - cdf >= tail) {
    ++k;
    term *= mean / k;
    cdf += term;
  }
  return k;
}

/// Probability that a CRC-16 accepts an error pattern it has no guarantee for.
constexpr double kCrcEscape = 1.0 / 65536.0;

TEST(SerialDecoder, RejectsEverySingleByteFlipOrInsertionItCanGuarantee) {
  // For each configuration, every byte of one frame (delimiter included) is XORed with every
  // non-zero value, and every byte value is inserted before every byte; the stream is
  // [0x00] corrupted-frame next-frame. Guaranteed rejections: a flipped data byte (a burst of
  // ≤ 8 bits, which CRC-16 always detects) and, where no other header explains the new length,
  // an inserted non-zero byte. A flipped COBS code byte rewrites where the zeros go, an error
  // pattern CRC-16 catches with probability 1 − 2⁻¹⁶; those are counted and held to that rate.
  struct Config {
    int n;
    SampleWidth w;
  };
  double expected_unguaranteed = 0.0;
  int escapes_unguaranteed = 0;
  for (const Config cfg : {Config{8, SampleWidth::k16}, Config{3, SampleWidth::k24}}) {
    const RawSample a = sample_for(40, cfg.n, cfg.w, 1);
    const RawSample b = sample_for(41, cfg.n, cfg.w, 1);
    const Bytes fa = encode(a, cfg.w);
    const Bytes fb = encode(b, cfg.w);
    const std::vector<bool> code = code_positions(std::span(fa).first(fa.size() - 1));
    const bool insertion_guaranteed = !insertion_can_alias(cfg.n, cfg.w);

    auto run = [&](const Bytes& corrupted, bool guaranteed, bool next_merged) {
      Bytes stream = {0x00};
      append(stream, corrupted);
      append(stream, fb);
      SerialDecoder d;
      int escapes = 0;
      bool got_b = false;
      d.feed(stream, 0, [&](const RawSample& s) {
        if (same_set(s, b)) {
          got_b = true;
        } else if (!same_set(s, a)) {
          ++escapes;
        }
      });
      EXPECT_TRUE(got_b || next_merged) << "the intact frame after the corrupted one was lost";
      if (guaranteed) {
        EXPECT_EQ(escapes, 0) << "a corruption CRC-16 always detects was accepted";
      } else {
        expected_unguaranteed += static_cast<double>(d.counters().crc_errors) * kCrcEscape;
        escapes_unguaranteed += escapes;
      }
    };
    for (std::size_t i = 0; i < fa.size(); ++i) {
      const bool is_delimiter = i + 1 == fa.size();
      for (int x = 1; x < 256; ++x) {
        Bytes c = fa;
        c[i] = static_cast<std::uint8_t>(c[i] ^ x);
        const bool data_flip = !is_delimiter && !code[i] && c[i] != 0;
        run(c, data_flip, is_delimiter);
      }
      for (int x = 0; x < 256; ++x) {
        Bytes c = fa;
        c.insert(c.begin() + static_cast<std::ptrdiff_t>(i), static_cast<std::uint8_t>(x));
        run(c, insertion_guaranteed && x != 0, false);
      }
    }
  }
  std::printf("single-byte corruptions without a guarantee: expected escapes %.4f, observed %d\n",
              expected_unguaranteed, escapes_unguaranteed);
  EXPECT_LE(escapes_unguaranteed, poisson_upper(expected_unguaranteed, 1e-6));
}

/// How many frames the long corruption run uses. 10⁶ takes about a second in an optimised
/// build; sanitizer builds (3–10× slower) run 2·10⁵, which keeps every assertion meaningful.
#if defined(__SANITIZE_ADDRESS__)
constexpr std::uint32_t kCorruptionFrames = 200'000;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr std::uint32_t kCorruptionFrames = 200'000;
#else
constexpr std::uint32_t kCorruptionFrames = 1'000'000;
#endif
#else
constexpr std::uint32_t kCorruptionFrames = 1'000'000;
#endif

TEST(SerialDecoder, CorruptedStreamLosesOnlyCorruptedFramesAndAcceptsNoneCrc16Could) {
  // 8 channels of 16 bits (40 bytes on the wire). Each byte, with probability 1 %, is either
  // XORed with a random non-zero value or gets a random byte inserted before it (equal odds).
  // A frame is "intact" when none of its bytes (delimiter included) was touched and the
  // delimiter before it survived; every intact frame must be decoded. A frame whose only damage
  // is one flipped data byte or one inserted non-zero byte must be rejected (guaranteed, see
  // above). Any other damage reaches the CRC as an error pattern it misses with probability
  // 2⁻¹⁶; the number of such frames that reached the CRC, times 2⁻¹⁶, is the expected number of
  // escapes, and the observed number must stay within its 1-in-10⁶ Poisson bound.
  constexpr int kChannels = 8;
  constexpr SampleWidth kWidth = SampleWidth::k16;
  constexpr double kByteErrorRate = 0.01;
  ASSERT_FALSE(insertion_can_alias(kChannels, kWidth));

  std::mt19937_64 rng(20240601);
  std::geometric_distribution<std::uint64_t> gap(kByteErrorRate);
  std::uniform_int_distribution<int> nonzero(1, 255);
  std::uniform_int_distribution<int> any_byte(0, 255);
  std::bernoulli_distribution insert(0.5);
  std::uint64_t next_event = gap(rng);
  std::uint64_t byte_index = 0;

  SerialDecoder d;
  const Bytes start = {0x00};
  d.feed(start, 0, [](const RawSample&) {});

  std::uint64_t intact = 0, intact_decoded = 0, decoded_total = 0, benign = 0;
  std::uint64_t escapes_guaranteed = 0, escapes_unguaranteed = 0, crc_trials_unguaranteed = 0;
  std::uint64_t damaged_unguaranteed = 0, crc_trials_single_event = 0;
  std::uint64_t first_seq = 0, last_seq = 0;
  bool previous_delimiter_ok = true;
  std::uint8_t wire_buf[kMaxWireFrameSize];
  Bytes chunk;
  chunk.reserve(2 * kMaxWireFrameSize);

  for (std::uint32_t seq = 0; seq < kCorruptionFrames; ++seq) {
    const RawSample sent = sample_for(seq, kChannels, kWidth);
    const EncodeResult er = encode_frame(sent, kWidth, wire_buf);
    ASSERT_EQ(er.status, EncodeStatus::kOk);
    const std::span<const std::uint8_t> frame(wire_buf, er.size);

    // Corrupt this frame's bytes and classify the damage.
    chunk.clear();
    int events = 0;
    bool single_guaranteed = false;
    bool delimiter_ok = true;
    std::size_t code_walk = 0;  // next COBS code position in the clean frame
    for (std::size_t i = 0; i < frame.size(); ++i, ++byte_index) {
      const bool is_code = i == code_walk && i + 1 < frame.size();
      if (is_code) {
        code_walk += frame[i];
      }
      std::uint8_t b = frame[i];
      if (byte_index == next_event) {
        ++events;
        if (insert(rng)) {
          const auto x = static_cast<std::uint8_t>(any_byte(rng));
          chunk.push_back(x);
          single_guaranteed = x != 0;
        } else {
          b = static_cast<std::uint8_t>(b ^ nonzero(rng));
          const bool is_delimiter = i + 1 == frame.size();
          single_guaranteed = !is_delimiter && !is_code && b != 0;
          delimiter_ok = delimiter_ok && !is_delimiter;
        }
        next_event = byte_index + 1 + gap(rng);
      }
      chunk.push_back(b);
    }
    const bool guaranteed = events == 1 && single_guaranteed && previous_delimiter_ok;
    const bool is_intact = events == 0 && previous_delimiter_ok;
    intact += is_intact ? 1 : 0;

    const std::uint64_t crc_before = d.counters().crc_errors;
    d.feed(chunk, 0, [&](const RawSample& got) {
      ++decoded_total;
      first_seq = decoded_total == 1 ? got.seq : first_seq;
      last_seq = got.seq;
      if (same_set(got, sent)) {
        if (is_intact) {
          ++intact_decoded;
        } else {
          ++benign;  // damage that left the frame's content intact, e.g. a 0x00 inserted before it
        }
      } else if (guaranteed) {
        ++escapes_guaranteed;
      } else {
        ++escapes_unguaranteed;
      }
    });
    if (!guaranteed && !is_intact) {
      const std::uint64_t trials = d.counters().crc_errors - crc_before;
      ++damaged_unguaranteed;
      crc_trials_unguaranteed += trials;
      crc_trials_single_event += events == 1 ? trials : 0;
    }
    previous_delimiter_ok = delimiter_ok;
  }

  const double expected = static_cast<double>(crc_trials_unguaranteed) * kCrcEscape;
  const DecoderCounters& c = d.counters();
  std::printf(
      "%u frames, %llu intact; decoded %llu (intact %llu, benign %llu); crc errors %llu, malformed %llu, "
      "oversize %llu, resyncs %llu; damaged without guarantee %llu, of which reached the CRC %llu (single-event %llu) "
      "-> expected escapes %.3f, observed %llu\n",
      kCorruptionFrames, static_cast<unsigned long long>(intact), static_cast<unsigned long long>(decoded_total),
      static_cast<unsigned long long>(intact_decoded), static_cast<unsigned long long>(benign),
      static_cast<unsigned long long>(c.crc_errors), static_cast<unsigned long long>(c.malformed),
      static_cast<unsigned long long>(c.oversize), static_cast<unsigned long long>(c.resyncs),
      static_cast<unsigned long long>(damaged_unguaranteed), static_cast<unsigned long long>(crc_trials_unguaranteed),
      static_cast<unsigned long long>(crc_trials_single_event), expected,
      static_cast<unsigned long long>(escapes_unguaranteed));

  EXPECT_EQ(intact_decoded, intact) << "an intact frame after a corruption was not decoded";
  EXPECT_EQ(escapes_guaranteed, 0U);
  EXPECT_LE(escapes_unguaranteed, static_cast<std::uint64_t>(poisson_upper(expected, 1e-6)));
  EXPECT_EQ(c.frames_ok, decoded_total);
  if (escapes_guaranteed + escapes_unguaranteed == 0 && decoded_total > 0) {
    // Every frame lost between the first and the last decoded one shows up as a missing set.
    EXPECT_EQ(c.missing_sets + c.frames_ok, last_seq - first_seq + 1);
    EXPECT_EQ(c.sequence_restarts, 0U);
  }
  // The damage model itself: a frame is intact with probability 0.99^40 · (1 − 0.005) (its 40
  // bytes untouched, the previous delimiter not flipped). The share's sd is < 0.0011 for
  // 2·10⁵ frames, so 0.005 is > 4 sd.
  EXPECT_NEAR(static_cast<double>(intact) / kCorruptionFrames, std::pow(1.0 - kByteErrorRate, 40) * (1.0 - 0.005),
              0.005);
}

}  // namespace
