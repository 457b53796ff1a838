#include "redlab/daq/serial_codec.hpp"

#include "byte_order.hpp"

#include <cstring>

#include "redlab/daq/crc16.hpp"

namespace redlab::daq::serial {
namespace {

// Byte offsets inside a decoded sample-set frame (daq/docs/serial-protocol.md, "Frame layout").
constexpr std::size_t kOffVersion = 0;
constexpr std::size_t kOffType = 1;
constexpr std::size_t kOffWidth = 2;
constexpr std::size_t kOffChannels = 3;
constexpr std::size_t kOffSeq = 4;
constexpr std::size_t kOffTime = 8;
constexpr std::size_t kOffStatus = 16;
constexpr std::size_t kOffTemperature = 18;
constexpr std::size_t kOffSamples = kHeaderSize;

constexpr std::size_t kMinFrameSize = frame_size(1, SampleWidth::k16);

using detail::get_le;
using detail::get_sample;
using detail::put_le;

bool fits(std::int32_t v, SampleWidth width) {
  const unsigned bits = 8U * static_cast<unsigned>(width);
  if (bits >= 32) {
    return true;
  }
  const std::int64_t lim = std::int64_t{1} << (bits - 1);
  return v >= -lim && v < lim;
}

}  // namespace

const char* frame_error_text(FrameError e) {
  switch (e) {
    case FrameError::kNone: return "no error";
    case FrameError::kCobs: return "invalid COBS encoding";
    case FrameError::kTooShort: return "frame too short";
    case FrameError::kBadVersion: return "unsupported protocol version";
    case FrameError::kBadType: return "unknown frame type";
    case FrameError::kBadWidth: return "invalid sample width";
    case FrameError::kBadChannelCount: return "invalid channel count";
    case FrameError::kLengthMismatch: return "frame length does not match channel count and width";
    case FrameError::kCrc: return "CRC mismatch";
    case FrameError::kOversize: return "no delimiter within the largest frame size";
  }
  return "unknown error";
}

EncodeResult encode_frame(const RawSample& s, SampleWidth width, std::span<std::uint8_t> out) {
  const int n = s.channel_count;
  if (n < 1 || n > kMaxBoardChannels) {
    return {EncodeStatus::kBadChannelCount, 0};
  }
  const std::size_t w = static_cast<std::size_t>(width);
  const std::size_t size = frame_size(n, width);
  if (out.size() < size + 2) {
    return {EncodeStatus::kBufferTooSmall, 0};
  }
  std::uint8_t frame[kMaxFrameSize];
  frame[kOffVersion] = kProtocolVersion;
  frame[kOffType] = static_cast<std::uint8_t>(FrameType::kSampleSet);
  frame[kOffWidth] = static_cast<std::uint8_t>(width);
  frame[kOffChannels] = static_cast<std::uint8_t>(n);
  put_le(frame + kOffSeq, s.seq, 4);
  put_le(frame + kOffTime, s.device_time_us, 8);
  put_le(frame + kOffStatus, s.status, 2);
  put_le(frame + kOffTemperature, static_cast<std::uint16_t>(s.temperature_cC), 2);
  for (int c = 0; c < n; ++c) {
    const std::int32_t v = s.counts[static_cast<std::size_t>(c)];
    if (!fits(v, width)) {
      return {EncodeStatus::kCountOutOfRange, 0};
    }
    put_le(frame + kOffSamples + static_cast<std::size_t>(c) * w, static_cast<std::uint32_t>(v), w);
  }
  const std::uint16_t crc = crc16_ibm3740({frame, size - kCrcSize});
  put_le(frame + size - kCrcSize, crc, 2);

  const CobsResult enc = cobs_encode({frame, size}, out.first(out.size() - 1));
  if (enc.status != CobsStatus::kOk) {
    return {EncodeStatus::kBufferTooSmall, 0};
  }
  out[enc.size] = 0x00;
  return {EncodeStatus::kOk, enc.size + 1};
}

void SerialDecoder::reset() {
  state_ = State::kHunting;
  hunt_skipped_ = 0;
  pending_size_ = 0;
  have_seq_ = false;
  last_frame_size_ = 0;
}

void SerialDecoder::reject(FrameError e, std::size_t bytes) {
  last_error_ = e;
  ++counters_.resyncs;
  counters_.bytes_skipped += bytes;
  switch (e) {
    case FrameError::kCrc: ++counters_.crc_errors; break;
    case FrameError::kOversize: ++counters_.oversize; break;
    default: ++counters_.malformed; break;
  }
}

void SerialDecoder::track_sequence(std::uint32_t seq) {
  if (have_seq_ && seq != expected_seq_) {
    const std::uint32_t ahead = seq - expected_seq_;  // modulo 2³²
    if (ahead < (1U << 31)) {
      ++counters_.sequence_gaps;
      counters_.missing_sets += ahead;
    } else {
      ++counters_.sequence_restarts;
    }
  }
  have_seq_ = true;
  expected_seq_ = seq + 1;
}

bool SerialDecoder::decode_frame(std::span<const std::uint8_t> encoded, RawSample& s) {
  const CobsResult dec = cobs_decode(encoded, frame_);
  if (dec.status != CobsStatus::kOk) {
    reject(FrameError::kCobs, encoded.size());
    return false;
  }
  const std::size_t size = dec.size;
  FrameError e = FrameError::kNone;
  if (size < kMinFrameSize) {
    e = FrameError::kTooShort;
  } else if (frame_[kOffVersion] != kProtocolVersion) {
    e = FrameError::kBadVersion;
  } else if (frame_[kOffType] != static_cast<std::uint8_t>(FrameType::kSampleSet)) {
    e = FrameError::kBadType;
  } else if (!is_valid_width(frame_[kOffWidth])) {
    e = FrameError::kBadWidth;
  } else if (frame_[kOffChannels] < 1 || frame_[kOffChannels] > kMaxBoardChannels) {
    e = FrameError::kBadChannelCount;
  } else if (size != frame_size(frame_[kOffChannels], static_cast<SampleWidth>(frame_[kOffWidth]))) {
    e = FrameError::kLengthMismatch;
  } else if (crc16_ibm3740({frame_, size - kCrcSize}) != get_le(frame_ + size - kCrcSize, 2)) {
    e = FrameError::kCrc;
  }
  if (e != FrameError::kNone) {
    reject(e, encoded.size());
    return false;
  }
  // A byte-for-byte repeat of the frame accepted just before (same sequence number, same
  // readings, same CRC) carries nothing new: drop it. Any other frame with that sequence number
  // is a backward step, delivered and counted as a restart below (serial-protocol.md).
  if (size == last_frame_size_ && std::memcmp(frame_, last_frame_, size) == 0) {
    ++counters_.duplicate_frames;
    return false;
  }
  std::memcpy(last_frame_, frame_, size);
  last_frame_size_ = size;

  const std::size_t w = frame_[kOffWidth];
  const std::uint8_t n = frame_[kOffChannels];
  s.seq = static_cast<std::uint32_t>(get_le(frame_ + kOffSeq, 4));
  s.device_time_us = get_le(frame_ + kOffTime, 8);
  s.channel_count = n;
  s.status = static_cast<std::uint16_t>(get_le(frame_ + kOffStatus, 2));
  s.temperature_cC = static_cast<std::int16_t>(static_cast<std::uint16_t>(get_le(frame_ + kOffTemperature, 2)));
  for (std::size_t c = 0; c < kMaxBoardChannels; ++c) {
    s.counts[c] = c < n ? get_sample(frame_ + kOffSamples + c * w, w) : 0;
  }
  ++counters_.frames_ok;
  track_sequence(s.seq);
  return true;
}

std::size_t SerialDecoder::run(std::span<const std::uint8_t> bytes, std::int64_t host_time_ns, SampleSink* sink,
                               std::span<RawSample> out, std::size_t& produced) {
  const std::uint8_t* const begin = bytes.data();
  const std::size_t n = bytes.size();
  std::size_t pos = 0;
  while (pos < n && (sink != nullptr || produced < out.size())) {
    const void* hit = std::memchr(begin + pos, 0, n - pos);
    const std::size_t end = hit == nullptr ? n : static_cast<std::size_t>(static_cast<const std::uint8_t*>(hit) - begin);
    const std::size_t run_len = end - pos;

    if (state_ != State::kInFrame) {
      counters_.bytes_skipped += run_len;
      if (state_ == State::kHunting) {
        hunt_skipped_ += run_len;
      }
      if (hit == nullptr) {
        pos = n;
        break;
      }
      if (state_ == State::kHunting && hunt_skipped_ > 0) {
        ++counters_.resyncs;
      }
      state_ = State::kInFrame;
      pending_size_ = 0;
      pos = end + 1;
      continue;
    }

    if (pending_size_ + run_len > kMaxEncodedFrameSize) {
      // No delimiter within the largest frame: drop what we have and skip to the next 0x00.
      reject(FrameError::kOversize, pending_size_ + run_len);
      pending_size_ = 0;
      if (hit == nullptr) {
        state_ = State::kDiscarding;
        pos = n;
        break;
      }
      pos = end + 1;
      continue;
    }
    if (hit == nullptr) {
      std::memcpy(pending_ + pending_size_, begin + pos, run_len);
      pending_size_ += run_len;
      pos = n;
      break;
    }

    std::span<const std::uint8_t> encoded{begin + pos, run_len};
    if (pending_size_ > 0) {
      std::memcpy(pending_ + pending_size_, begin + pos, run_len);
      encoded = {pending_, pending_size_ + run_len};
    }
    pos = end + 1;
    pending_size_ = 0;
    if (encoded.empty()) {
      continue;  // consecutive delimiters: idle fill
    }
    RawSample s;
    if (decode_frame(encoded, s)) {
      s.host_time_ns = host_time_ns;
      if (sink != nullptr) {
        (*sink)(s);
      } else {
        out[produced] = s;
      }
      ++produced;
    }
  }
  counters_.bytes_in += pos;
  return pos;
}

std::size_t SerialDecoder::feed(std::span<const std::uint8_t> bytes, std::int64_t host_time_ns, SampleSink sink) {
  std::size_t produced = 0;
  run(bytes, host_time_ns, &sink, {}, produced);
  return produced;
}

FeedResult SerialDecoder::feed(std::span<const std::uint8_t> bytes, std::int64_t host_time_ns,
                               std::span<RawSample> out) {
  FeedResult r;
  r.consumed = run(bytes, host_time_ns, nullptr, out, r.produced);
  return r;
}

}  // namespace redlab::daq::serial
