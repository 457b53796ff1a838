#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <functional>
#include <map>
#include <random>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "alloc_counter.hpp"
#include "redlab/daq/can_codec.hpp"

namespace {

using namespace redlab::daq;
using namespace redlab::daq::can;

constexpr CanWidth kWidths[] = {CanWidth::k16, CanWidth::k24};

std::uint64_t mix(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ULL;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
  return x ^ (x >> 31);
}

/// Set number `seq` of a board at 1 kHz with full-range counts of the width, 48-bit time.
RawSample sample_for(std::uint32_t seq, int channels, CanWidth w) {
  RawSample s;
  s.seq = seq;
  s.device_time_us = 0x0000'1234'FFFF'F000ULL + 1000ULL * seq;  // crosses a 2³² µs boundary
  s.channel_count = static_cast<std::uint8_t>(channels);
  const std::uint64_t h = mix(seq);
  s.status = static_cast<std::uint16_t>(h & 0x0F);
  s.temperature_cC = static_cast<std::int16_t>(-1000 + static_cast<int>((h >> 8) % 5000));
  const int bits = 8 * static_cast<int>(w);
  for (int c = 0; c < channels; ++c) {
    const auto u = static_cast<std::uint32_t>(mix(h + static_cast<std::uint64_t>(c))) >> (32 - bits);
    s.counts[static_cast<std::size_t>(c)] = static_cast<std::int32_t>(u << (32 - bits)) >> (32 - bits);
  }
  return s;
}

bool same_set(const RawSample& a, const RawSample& b) {
  return a.seq == b.seq && a.device_time_us == b.device_time_us && a.channel_count == b.channel_count &&
         a.status == b.status && a.temperature_cC == b.temperature_cC && a.counts == b.counts;
}

std::vector<CanFrame> encode(const RawSample& s, CanWidth w, std::uint32_t base = kDefaultBaseId) {
  std::vector<CanFrame> out(kMaxFramesPerSet);
  const CanEncodeResult r = encode_set(s, w, base, out);
  EXPECT_EQ(r.status, CanEncodeStatus::kOk);
  out.resize(r.frames);
  return out;
}

std::vector<RawSample> feed_all(CanReassembler& r, const std::vector<CanFrame>& frames) {
  std::vector<RawSample> got;
  r.feed(frames, 0, [&](const RawSample& s) { got.push_back(s); });
  return got;
}

std::vector<CanFrame> stream_of(std::uint32_t first, std::uint32_t count, int channels, CanWidth w,
                                std::vector<RawSample>* sent = nullptr) {
  std::vector<CanFrame> frames;
  for (std::uint32_t k = first; k < first + count; ++k) {
    const RawSample s = sample_for(k, channels, w);
    if (sent != nullptr) {
      sent->push_back(s);
    }
    const auto f = encode(s, w);
    frames.insert(frames.end(), f.begin(), f.end());
  }
  return frames;
}

TEST(CanCodec, RoundTripsEveryWidthAndChannelCountFrom1To16) {
  for (const CanWidth w : kWidths) {
    for (int n = 1; n <= kMaxBoardChannels; ++n) {
      std::vector<RawSample> sent;
      std::vector<CanFrame> frames = stream_of(1000, 20, n, w, &sent);
      RawSample extreme = sample_for(5000, n, w);
      const std::int32_t lim = std::int32_t{1} << (8 * static_cast<int>(w) - 1);
      for (int c = 0; c < n; ++c) {
        extreme.counts[static_cast<std::size_t>(c)] = c % 2 == 0 ? -lim : lim - 1;
      }
      extreme.seq = UINT32_MAX;
      extreme.device_time_us = (1ULL << 48) - 1;
      extreme.status = UINT16_MAX;
      extreme.temperature_cC = INT16_MIN;
      sent.push_back(extreme);
      const auto fe = encode(extreme, w);
      frames.insert(frames.end(), fe.begin(), fe.end());
      EXPECT_EQ(fe.size(), static_cast<std::size_t>(frames_per_set(n, w)));

      CanReassembler r;
      const auto got = feed_all(r, frames);
      ASSERT_EQ(got.size(), sent.size()) << "width " << static_cast<int>(w) << " channels " << n;
      for (std::size_t i = 0; i < sent.size(); ++i) {
        EXPECT_TRUE(same_set(got[i], sent[i])) << "width " << static_cast<int>(w) << " channels " << n << " #" << i;
      }
      const ReassemblerCounters& c = r.counters();
      EXPECT_EQ(c.sets_ok, sent.size());
      EXPECT_EQ(c.incomplete_sets + c.orphan_frames + c.malformed_frames + c.duplicate_frames, 0U);
      // 1019 -> 4294967295 is 1020 behind modulo 2³²: a restart, not a gap of 4·10⁹ sets.
      EXPECT_EQ(c.sequence_restarts, 1U);
      EXPECT_EQ(c.sequence_gaps, 0U);
    }
  }
}

TEST(CanCodec, EncoderPlacesFramesAtTheDocumentedIdentifiers) {
  const auto f16 = encode(sample_for(0x1234'5678, 8, CanWidth::k16), CanWidth::k16, 0x230);
  ASSERT_EQ(f16.size(), 5U);
  const std::uint32_t want16[] = {0x230, 0x231, 0x232, 0x233, 0x234};
  for (std::size_t i = 0; i < f16.size(); ++i) {
    EXPECT_EQ(f16[i].id, want16[i]);
    EXPECT_FALSE(f16[i].extended || f16[i].rtr || f16[i].error);
    EXPECT_EQ(f16[i].dlc, i < 2 ? 8 : 7);
    if (i > 0) {
      EXPECT_EQ(f16[i].data[0], 0x78);  // tag = low byte of seq
    }
  }
  const auto f24 = encode(sample_for(7, 5, CanWidth::k24), CanWidth::k24, 0x230);
  ASSERT_EQ(f24.size(), 5U);
  EXPECT_EQ(f24[2].id, 0x238U);
  EXPECT_EQ(f24[4].id, 0x23AU);
  // Unused sample slots of the last data frame are zero.
  EXPECT_EQ(f24[4].data[4], 0);
  EXPECT_EQ(f24[4].data[5], 0);
  EXPECT_EQ(f24[4].data[6], 0);
}

TEST(CanCodec, EncodesTheSpecExampleByteForByte) {
  // daq/docs/can-mapping.md, "Example".
  RawSample s;
  s.seq = 0x102;
  s.device_time_us = 0x1'0000'0010ULL;
  s.channel_count = 3;
  s.status = 0x0003;
  s.temperature_cC = 2500;
  s.counts[0] = 1000;
  s.counts[1] = -2;
  s.counts[2] = 32767;
  const auto f = encode(s, CanWidth::k16);
  ASSERT_EQ(f.size(), 3U);
  using D = std::array<std::uint8_t, 8>;
  EXPECT_EQ(f[0].id, 0x100U);
  EXPECT_EQ(f[0].data, (D{0x02, 0x01, 0x00, 0x00, 0x10, 0x00, 0x00, 0x00}));
  EXPECT_EQ(f[1].id, 0x101U);
  EXPECT_EQ(f[1].data, (D{0x02, 0x03, 0x03, 0x00, 0xC4, 0x09, 0x01, 0x00}));
  EXPECT_EQ(f[2].id, 0x102U);
  EXPECT_EQ(f[2].dlc, 7);
  EXPECT_EQ(f[2].data, (D{0x02, 0xE8, 0x03, 0xFE, 0xFF, 0xFF, 0x7F, 0x00}));
  CanReassembler r;
  const auto got = feed_all(r, f);
  ASSERT_EQ(got.size(), 1U);
  EXPECT_TRUE(same_set(got[0], s));
}

TEST(CanCodec, EncoderRefusesBadInput) {
  std::vector<CanFrame> out(kMaxFramesPerSet);
  RawSample s = sample_for(1, 8, CanWidth::k16);
  EXPECT_EQ(encode_set(s, CanWidth::k16, 0x105, out).status, CanEncodeStatus::kBadBaseId);
  EXPECT_EQ(encode_set(s, CanWidth::k16, 0x800, out).status, CanEncodeStatus::kBadBaseId);
  EXPECT_EQ(encode_set(s, CanWidth::k16, 0x100, std::span(out).first(4)).status, CanEncodeStatus::kBufferTooSmall);
  s.counts[3] = 40000;
  EXPECT_EQ(encode_set(s, CanWidth::k16, 0x100, out).status, CanEncodeStatus::kCountOutOfRange);
  EXPECT_EQ(encode_set(s, CanWidth::k24, 0x100, out).status, CanEncodeStatus::kOk);
  s.channel_count = 0;
  EXPECT_EQ(encode_set(s, CanWidth::k24, 0x100, out).status, CanEncodeStatus::kBadChannelCount);
}

TEST(CanCodec, BusLoadArithmeticMatchesTheSpec) {
  EXPECT_EQ(frame_bits_unstuffed(8), 111);
  EXPECT_EQ(frame_bits_worst_case(8), 135);
  EXPECT_EQ(frame_bits_unstuffed(7), 103);
  EXPECT_EQ(frame_bits_worst_case(7), 125);
  EXPECT_EQ(frames_per_set(8, CanWidth::k16), 5);
  EXPECT_EQ(set_bits_worst_case(8, CanWidth::k16), 645);
  EXPECT_EQ(set_bits_worst_case(8, CanWidth::k24), 770);
  constexpr double kBitRate = 1e6;                                                      // bit/s
  EXPECT_NEAR(set_bits_worst_case(8, CanWidth::k16) * 1000.0 / kBitRate, 0.645, 1e-9);  // 1 kHz: 64.5 %
  EXPECT_GT(set_bits_worst_case(8, CanWidth::k16) * 2000.0 / kBitRate, 1.0);            // 2 kHz does not fit
}

TEST(CanReassembler, LosingAnyOneFrameDropsExactlyThatSet) {
  for (const CanWidth w : kWidths) {
    for (const int n : {1, 8, 16}) {
      const int per_set = frames_per_set(n, w);
      for (int lost = 0; lost < per_set; ++lost) {
        std::vector<RawSample> sent;
        std::vector<CanFrame> frames = stream_of(0, 7, n, w, &sent);
        const auto victim = static_cast<std::size_t>(3 * per_set + lost);  // a frame of set 3
        frames.erase(frames.begin() + static_cast<std::ptrdiff_t>(victim));
        CanReassembler r;
        const auto got = feed_all(r, frames);
        r.flush();
        ASSERT_EQ(got.size(), 6U) << "width " << static_cast<int>(w) << " n " << n << " lost frame " << lost;
        for (std::size_t i = 0, k = 0; i < sent.size(); ++i) {
          if (i == 3) {
            continue;
          }
          EXPECT_TRUE(same_set(got[k++], sent[i]));
        }
        const ReassemblerCounters& c = r.counters();
        if (lost == 0) {  // header lost: its other frames are orphans, the gap counts the set
          EXPECT_EQ(c.missing_sets, 1U);
          EXPECT_EQ(c.incomplete_sets, 0U);
          EXPECT_EQ(c.orphan_frames, static_cast<std::uint64_t>(per_set - 1));
        } else {
          EXPECT_EQ(c.missing_sets, 0U);
          EXPECT_EQ(c.incomplete_sets, 1U);
          EXPECT_EQ(c.orphan_frames, 0U);
        }
        EXPECT_EQ(c.malformed_frames, 0U);
      }
    }
  }
}

TEST(CanReassembler, IgnoresRepeatedFramesIncludingAfterTheSetCompleted) {
  std::vector<RawSample> sent;
  std::vector<CanFrame> frames = stream_of(0, 4, 8, CanWidth::k16, &sent);
  // Double reception (CAN's last-bit-of-EOF rule) repeats a frame right after itself.
  std::vector<CanFrame> doubled;
  for (const CanFrame& f : frames) {
    doubled.push_back(f);
    doubled.push_back(f);
  }
  CanReassembler r;
  const auto got = feed_all(r, doubled);
  ASSERT_EQ(got.size(), sent.size());
  for (std::size_t i = 0; i < sent.size(); ++i) {
    EXPECT_TRUE(same_set(got[i], sent[i]));
  }
  EXPECT_EQ(r.counters().duplicate_frames, frames.size());
  EXPECT_EQ(r.counters().incomplete_sets + r.counters().orphan_frames + r.counters().malformed_frames, 0U);
}

TEST(CanReassembler, AcceptsTheFramesOfASetInAnyOrderAfterItsHeader) {
  const RawSample s = sample_for(77, 16, CanWidth::k24);
  std::vector<CanFrame> f = encode(s, CanWidth::k24);
  std::mt19937_64 rng(9);
  for (int trial = 0; trial < 20; ++trial) {
    std::shuffle(f.begin() + 1, f.end(), rng);
    CanReassembler r;
    const auto got = feed_all(r, f);
    ASSERT_EQ(got.size(), 1U);
    EXPECT_TRUE(same_set(got[0], s));
  }
}

TEST(CanReassembler, DropsASetWhoseFrameArrivesAfterTheNextHeader) {
  std::vector<RawSample> sent;
  std::vector<CanFrame> frames = stream_of(0, 3, 8, CanWidth::k16, &sent);
  // The last data frame of set 0 is overtaken by the header of set 1 (priority-ordered mailboxes).
  std::swap(frames[4], frames[5]);
  CanReassembler r;
  const auto got = feed_all(r, frames);
  ASSERT_EQ(got.size(), 2U);
  EXPECT_TRUE(same_set(got[0], sent[1]));
  EXPECT_TRUE(same_set(got[1], sent[2]));
  EXPECT_EQ(r.counters().incomplete_sets, 1U);
  EXPECT_EQ(r.counters().orphan_frames, 1U);
  EXPECT_EQ(r.last_error(), CanFrameError::kOrphan);
}

TEST(CanReassembler, NeverMixesChannelsOfDifferentSets) {
  // Set 0 loses its last data frame; set 1 loses header and status. Without tags the data
  // frames of set 1 would complete set 0.
  std::vector<RawSample> sent;
  std::vector<CanFrame> frames = stream_of(0, 3, 8, CanWidth::k16, &sent);
  std::vector<CanFrame> damaged;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    if (i != 4 && i != 5 && i != 6) {
      damaged.push_back(frames[i]);
    }
  }
  CanReassembler r;
  const auto got = feed_all(r, damaged);
  ASSERT_EQ(got.size(), 1U);
  EXPECT_TRUE(same_set(got[0], sent[2]));
  EXPECT_EQ(r.counters().incomplete_sets, 1U);
  EXPECT_EQ(r.counters().missing_sets, 1U);
  EXPECT_EQ(r.counters().orphan_frames, 3U);
}

TEST(CanReassembler, DropsASetWithTwoDifferentCopiesOfOneFrame) {
  std::vector<CanFrame> f = encode(sample_for(5, 8, CanWidth::k16), CanWidth::k16);
  CanFrame other = f[2];
  other.data[3] ^= 0x40;
  f.insert(f.begin() + 3, other);
  CanReassembler r;
  EXPECT_TRUE(feed_all(r, f).empty());
  EXPECT_EQ(r.counters().malformed_frames, 1U);
  EXPECT_EQ(r.last_error(), CanFrameError::kConflict);
  EXPECT_EQ(r.counters().incomplete_sets, 1U);
  EXPECT_EQ(r.counters().discarded_frames, 2U);  // the two data frames after the conflict
  EXPECT_EQ(r.counters().orphan_frames, 0U);
}

TEST(CanReassembler, AConflictingHeaderDropsTheOpenSetAsMalformedAndIncomplete) {
  // can-mapping.md "Which counter": a header with the open set's seq but other content.
  const std::vector<CanFrame> f = encode(sample_for(5, 8, CanWidth::k16), CanWidth::k16);  // header, status, 3 data
  CanFrame conflicting = f[0];
  conflicting.data[4] ^= 0x01;  // same seq (bytes 0-3), another device time
  std::vector<CanFrame> stream{f[0], f[1], conflicting, f[2], f[3], f[4]};
  CanReassembler r;
  EXPECT_TRUE(feed_all(r, stream).empty());
  EXPECT_EQ(r.last_error(), CanFrameError::kConflict);
  EXPECT_EQ(r.counters().malformed_frames, 1U);
  EXPECT_EQ(r.counters().incomplete_sets, 1U);
  EXPECT_EQ(r.counters().discarded_frames, 3U);  // the set's data frames after the conflict
  EXPECT_EQ(r.counters().orphan_frames + r.counters().duplicate_frames, 0U);
  EXPECT_EQ(r.counters().sequence_restarts + r.counters().sequence_gaps, 0U);

  // The same header content again after the set was delivered is a duplicate; other content
  // with the delivered set's seq is a restart, and that set is delivered too.
  CanReassembler d;
  std::vector<CanFrame> twice = f;
  twice.push_back(f[0]);
  RawSample other = sample_for(5, 8, CanWidth::k16);
  other.device_time_us += 1;  // the header differs
  const std::vector<CanFrame> again = encode(other, CanWidth::k16);
  twice.insert(twice.end(), again.begin(), again.end());
  EXPECT_EQ(feed_all(d, twice).size(), 2U);
  EXPECT_EQ(d.counters().duplicate_frames, 1U);
  EXPECT_EQ(d.counters().sequence_restarts, 1U);
  EXPECT_EQ(d.counters().malformed_frames + d.counters().incomplete_sets, 0U);
}

TEST(CanReassembler, RejectsFramesThatBreakTheMapping) {
  struct Case {
    const char* what;
    std::size_t frame;
    std::function<void(CanFrame&)> damage;
    CanFrameError error;
  };
  const std::vector<Case> cases = {
      {"short header", 0, [](CanFrame& f) { f.dlc = 7; }, CanFrameError::kBadDlc},
      {"long data frame", 2, [](CanFrame& f) { f.dlc = 8; }, CanFrameError::kBadDlc},
      {"zero channels", 1, [](CanFrame& f) { f.data[1] = 0; }, CanFrameError::kBadChannelCount},
      {"17 channels", 1, [](CanFrame& f) { f.data[1] = 17; }, CanFrameError::kBadChannelCount},
      {"data frame beyond the channel count", 3, [](CanFrame& f) { f.id = kDefaultBaseId + kData16Offset + 5; },
       CanFrameError::kBeyondChannels},
      {"24-bit frame in a 16-bit set", 3, [](CanFrame& f) { f.id = kDefaultBaseId + kData24Offset; },
       CanFrameError::kMixedWidth},
  };
  for (const Case& c : cases) {
    std::vector<CanFrame> f = stream_of(0, 2, 8, CanWidth::k16);
    c.damage(f[c.frame]);
    CanReassembler r;
    const std::vector<CanFrame> upto(f.begin(), f.begin() + static_cast<std::ptrdiff_t>(c.frame) + 1);
    EXPECT_TRUE(feed_all(r, upto).empty()) << c.what;
    EXPECT_EQ(r.counters().malformed_frames, 1U) << c.what;
    EXPECT_EQ(r.last_error(), c.error) << c.what << ": " << can_frame_error_text(r.last_error());
    const auto got = feed_all(r, std::vector<CanFrame>(f.begin() + static_cast<std::ptrdiff_t>(c.frame) + 1, f.end()));
    EXPECT_EQ(r.counters().malformed_frames, 1U) << c.what;
    if (c.frame == 0) {
      // The header was refused, so set 0's other frames are orphans.
      EXPECT_EQ(r.counters().orphan_frames, 4U) << c.what;
    } else {
      EXPECT_EQ(r.counters().incomplete_sets, 1U) << c.what;
      EXPECT_EQ(r.counters().orphan_frames, 0U) << c.what;
    }
    // Set 1 still arrives whole.
    ASSERT_EQ(got.size(), 1U) << c.what;
    EXPECT_EQ(got[0].seq, 1U) << c.what;
  }
}

TEST(CanReassembler, IgnoresOtherNodesExtendedRemoteAndErrorFrames) {
  std::vector<RawSample> sent;
  std::vector<CanFrame> ours = stream_of(0, 2, 4, CanWidth::k16, &sent);
  std::vector<CanFrame> mixed;
  for (const CanFrame& f : ours) {
    CanFrame neighbour = f;  // node 1 at 0x110 sends the same layout
    neighbour.id += 0x10;
    neighbour.data[3] ^= 0xFF;
    CanFrame extended = f;
    extended.extended = true;
    CanFrame remote = f;
    remote.rtr = true;
    CanFrame error = f;
    error.error = true;
    mixed.insert(mixed.end(), {neighbour, extended, f, remote, error});
  }
  CanReassembler r;
  const auto got = feed_all(r, mixed);
  ASSERT_EQ(got.size(), 2U);
  EXPECT_TRUE(same_set(got[0], sent[0]));
  EXPECT_TRUE(same_set(got[1], sent[1]));
  EXPECT_EQ(r.counters().foreign_frames, 4 * ours.size());
  EXPECT_EQ(r.counters().frames_in, mixed.size());
}

TEST(CanReassembler, ListensOnlyAtItsConfiguredBaseId) {
  const std::uint32_t base = base_id_for_node(3);
  EXPECT_EQ(base, 0x130U);
  std::vector<CanFrame> f = encode(sample_for(1, 8, CanWidth::k16), CanWidth::k16, base);
  CanReassembler at_base(base);
  EXPECT_EQ(feed_all(at_base, f).size(), 1U);
  CanReassembler at_default;
  EXPECT_TRUE(feed_all(at_default, f).empty());
  EXPECT_EQ(at_default.counters().foreign_frames, f.size());
  EXPECT_THROW(CanReassembler(0x108), std::invalid_argument);
  EXPECT_THROW(CanReassembler(0x800), std::invalid_argument);
}

TEST(CanReassembler, FlushDropsAnOpenIncompleteSet) {
  std::vector<CanFrame> f = encode(sample_for(1, 8, CanWidth::k16), CanWidth::k16);
  f.pop_back();
  CanReassembler r;
  EXPECT_TRUE(feed_all(r, f).empty());
  EXPECT_EQ(r.counters().incomplete_sets, 0U);
  r.flush();
  EXPECT_EQ(r.counters().incomplete_sets, 1U);
  r.flush();
  EXPECT_EQ(r.counters().incomplete_sets, 1U);
}

TEST(CanReassembler, RandomLossAndDuplicationDeliverExactlyTheUntouchedSets) {
  // 20000 sets of 8 × 16 bit; each frame is lost with probability 1 % and otherwise repeated
  // with probability 1 %. A set must be delivered iff none of its frames was lost, and then
  // equal to what was sent.
  constexpr std::uint32_t kSets = 20000;
  std::mt19937_64 rng(31);
  std::bernoulli_distribution lose(0.01);
  std::bernoulli_distribution repeat(0.01);
  CanReassembler r;
  std::uint64_t untouched = 0, delivered_ok = 0, delivered_wrong = 0, lost_frames = 0;
  std::uint32_t first_header = UINT32_MAX, last_header = 0;
  RawSample out;
  for (std::uint32_t k = 0; k < kSets; ++k) {
    const RawSample s = sample_for(k, 8, CanWidth::k16);
    const auto frames = encode(s, CanWidth::k16);
    bool any_lost = false;
    bool delivered = false;
    for (std::size_t i = 0; i < frames.size(); ++i) {
      const CanFrame& f = frames[i];
      if (lose(rng)) {
        any_lost = true;
        ++lost_frames;
        continue;
      }
      if (i == 0) {
        first_header = std::min(first_header, k);
        last_header = k;
      }
      const int copies = repeat(rng) ? 2 : 1;
      for (int c = 0; c < copies; ++c) {
        if (r.push(f, 0, out) == PushResult::kSetComplete) {
          delivered = true;
          (same_set(out, s) ? delivered_ok : delivered_wrong) += 1;
        }
      }
    }
    untouched += any_lost ? 0 : 1;
    EXPECT_EQ(delivered, !any_lost) << "set " << k;
  }
  r.flush();
  EXPECT_EQ(delivered_wrong, 0U);
  EXPECT_EQ(delivered_ok, untouched);
  // Every set from the first header received to the last is accounted for exactly once.
  const ReassemblerCounters& c = r.counters();
  EXPECT_EQ(c.sets_ok + c.incomplete_sets + c.missing_sets, last_header - first_header + 1);
  EXPECT_GT(lost_frames, 0U);
}

TEST(CanReassembler, ReassemblesWithoutAllocating) {
  const std::vector<CanFrame> frames = stream_of(0, 100, 16, CanWidth::k24);
  CanReassembler r;
  std::size_t seen = 0;
  const redlab::test::AllocationScope scope;
  r.feed(frames, 0, [&](const RawSample&) { ++seen; });
  EXPECT_EQ(scope.count(), 0U);
  EXPECT_EQ(seen, 100U);
}

// ---------------------------------------------------------------------------------------------
// The DBC file must describe exactly what the encoder sends.

struct DbcSignal {
  std::string name;
  int start{0};
  int length{0};
  bool little_endian{true};
  bool is_signed{false};
  double factor{1};
  double offset{0};
};

struct DbcMessage {
  std::string name;
  int dlc{0};
  std::vector<DbcSignal> signals;
};

/// Reads the BO_ and SG_ lines of a DBC file, strictly: a signal line that does not have the
/// exact shape `SG_ name : start|length@order sign (factor,offset) [min|max] "unit" receiver`
/// fails the test with its line number.
std::map<std::uint32_t, DbcMessage> read_dbc(const std::string& path) {
  std::ifstream in(path);
  if (!in) {
    throw std::runtime_error("cannot open " + path);
  }
  std::map<std::uint32_t, DbcMessage> messages;
  DbcMessage* current = nullptr;
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    const std::string where = path + ":" + std::to_string(line_no) + ": ";
    std::istringstream words(line);
    std::string keyword;
    words >> keyword;
    if (keyword == "BO_") {
      std::uint32_t id = 0;
      std::string name;
      int dlc = -1;
      std::string sender;
      words >> id >> name >> dlc >> sender;
      if (!words || name.size() < 2 || name.back() != ':' || dlc < 0 || dlc > 8) {
        throw std::runtime_error(where + "message line not understood: " + line);
      }
      current = &messages[id];
      current->name = name.substr(0, name.size() - 1);
      current->dlc = dlc;
    } else if (keyword == "SG_") {
      if (line.rfind(" SG_ ", 0) != 0 || current == nullptr) {
        throw std::runtime_error(where + "signal outside a message: " + line);
      }
      std::string name, colon, layout, scale, range, unit, receiver, extra;
      words >> name >> colon >> layout >> scale >> range >> unit >> receiver;
      DbcSignal s;
      s.name = name;
      char order = 0;
      char sign = 0;
      char close = 0;
      double lo = 0;
      double hi = 0;
      const bool ok = words && !(words >> extra) && colon == ":" &&
                      std::sscanf(layout.c_str(), "%d|%d@%c%c", &s.start, &s.length, &order, &sign) == 4 &&
                      (order == '0' || order == '1') && (sign == '+' || sign == '-') &&
                      std::sscanf(scale.c_str(), "(%lf,%lf%c", &s.factor, &s.offset, &close) == 3 && close == ')' &&
                      std::sscanf(range.c_str(), "[%lf|%lf%c", &lo, &hi, &close) == 3 && close == ']' &&
                      unit.size() >= 2 && unit.front() == '"' && unit.back() == '"' && lo <= hi;
      if (!ok) {
        throw std::runtime_error(where + "signal line not understood: " + line);
      }
      s.little_endian = order == '1';
      s.is_signed = sign == '-';
      current->signals.push_back(s);
    } else if (!line.empty() && line[0] != ' ' && line[0] != '\t') {
      current = nullptr;
    }
  }
  return messages;
}

/// Raw value of an Intel (little-endian) signal, as cantools and SavvyCAN extract it.
std::int64_t extract(const DbcSignal& s, const CanFrame& f) {
  std::uint64_t raw = 0;
  for (int i = 0; i < s.length; ++i) {
    const int bit = s.start + i;
    raw |= static_cast<std::uint64_t>((f.data[static_cast<std::size_t>(bit / 8)] >> (bit % 8)) & 1U) << i;
  }
  if (s.is_signed && s.length < 64 && ((raw >> (s.length - 1)) & 1U) != 0) {
    return static_cast<std::int64_t>(raw) - (std::int64_t{1} << s.length);
  }
  return static_cast<std::int64_t>(raw);
}

TEST(CanDbc, DescribesEveryFrameTheEncoderSendsAndDecodesItToTheSameValues) {
  const auto dbc = read_dbc(std::string(REDLAB_SOURCE_DIR) + "/daq/redlab-board.dbc");
  // Exactly the node's 16 identifiers, each a DLC the mapping uses.
  ASSERT_EQ(dbc.size(), kIdsPerNode);
  for (const auto& [id, msg] : dbc) {
    EXPECT_GE(id, kDefaultBaseId);
    EXPECT_LT(id, kDefaultBaseId + kIdsPerNode);
    for (const DbcSignal& s : msg.signals) {
      EXPECT_TRUE(s.little_endian) << msg.name << "." << s.name;
      EXPECT_LE(s.start + s.length, 8 * msg.dlc) << msg.name << "." << s.name << " runs past the DLC";
    }
  }
  std::set<std::uint32_t> seen_ids;
  for (const CanWidth w : kWidths) {
    for (int n = 1; n <= kMaxBoardChannels; ++n) {
      // Random counts, and the extremes, so that sign, width and position errors all show.
      const std::int32_t lim = std::int32_t{1} << (8 * static_cast<int>(w) - 1);
      std::vector<RawSample> sets = {sample_for(0xA1B2C3D4, n, w), sample_for(0xFFFF'FFFF, n, w)};
      sets[1].device_time_us = (1ULL << 48) - 1;
      sets[1].temperature_cC = INT16_MIN;
      sets[1].status = 0xFFFF;
      for (const std::int32_t v : {-lim, lim - 1, std::int32_t{-1}}) {
        RawSample e = sample_for(static_cast<std::uint32_t>(v), n, w);
        for (int c = 0; c < n; ++c) {
          e.counts[static_cast<std::size_t>(c)] = v;
        }
        sets.push_back(e);
      }
      for (const RawSample& s : sets) {
        for (const CanFrame& f : encode(s, w)) {
          seen_ids.insert(f.id);
          const auto it = dbc.find(f.id);
          ASSERT_NE(it, dbc.end()) << "frame 0x" << std::hex << f.id << " not in the DBC";
          const DbcMessage& msg = it->second;
          EXPECT_EQ(msg.dlc, f.dlc) << msg.name;
          for (const DbcSignal& sig : msg.signals) {
            const std::int64_t raw = extract(sig, f);
            const double physical = static_cast<double>(raw) * sig.factor + sig.offset;
            const std::string where = msg.name + "." + sig.name;
            if (sig.name == "Seq") {
              EXPECT_EQ(raw, s.seq) << where;
            } else if (sig.name == "DeviceTimeLo") {
              EXPECT_EQ(static_cast<std::uint64_t>(raw), s.device_time_us & 0xFFFF'FFFFULL) << where;
            } else if (sig.name == "DeviceTimeHi") {
              EXPECT_EQ(static_cast<std::uint64_t>(raw), (s.device_time_us >> 32) & 0xFFFFULL) << where;
            } else if (sig.name == "Tag") {
              EXPECT_EQ(raw, s.seq & 0xFF) << where;
            } else if (sig.name == "ChannelCount") {
              EXPECT_EQ(raw, n) << where;
            } else if (sig.name == "Temperature") {
              EXPECT_NEAR(physical, s.temperature_cC * 0.01, 1e-9) << where;
            } else if (sig.name == "SupplyOk") {
              EXPECT_EQ(raw, (s.status & status_bit::kSupplyOk) != 0 ? 1 : 0) << where;
            } else if (sig.name == "TemperatureValid") {
              EXPECT_EQ(raw, (s.status & status_bit::kTemperatureValid) != 0 ? 1 : 0) << where;
            } else if (sig.name == "Saturated") {
              EXPECT_EQ(raw, (s.status & status_bit::kSaturated) != 0 ? 1 : 0) << where;
            } else if (sig.name == "FaultInjected") {
              EXPECT_EQ(raw, (s.status & status_bit::kFaultInjected) != 0 ? 1 : 0) << where;
            } else if (sig.name == "StatusReserved") {
              EXPECT_EQ(raw, s.status >> 4) << where;
            } else if (sig.name.size() == 4 && sig.name.rfind("Ch", 0) == 0) {
              const int ch = std::stoi(sig.name.substr(2));
              if (ch < n) {
                EXPECT_EQ(raw, s.counts[static_cast<std::size_t>(ch)]) << where;
              } else {
                EXPECT_EQ(raw, 0) << where << " (unused slot)";
              }
            } else {
              ADD_FAILURE() << "signal " << where << " has no meaning in the mapping";
            }
          }
        }
      }
    }
  }
  EXPECT_EQ(seen_ids.size(), kIdsPerNode);
}

}  // namespace
