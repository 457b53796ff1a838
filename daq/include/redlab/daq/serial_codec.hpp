#pragma once
/// The sensor board's serial protocol, version 1 (specified in daq/docs/serial-protocol.md): one
/// sample set per frame, COBS-encoded and terminated by 0x00, protected by CRC-16/IBM-3740.
///
/// encode_frame() is what the board (and the simulated board) sends; SerialDecoder is the host
/// side. The decoder takes whatever byte chunks a transport read, in any split, trusts no field
/// until the frame's structure and CRC check out, drops a bad frame and resynchronises at the
/// next 0x00, drops an exact repeat of the frame it accepted just before (as the CAN mapping
/// ignores a duplicate), and counts every outcome. One decoder serves one byte stream from one thread; it
/// allocates nothing after construction and never throws.

#include <cstddef>
#include <cstdint>
#include <span>

#include "redlab/daq/cobs.hpp"
#include "redlab/daq/raw_sample.hpp"
#include "redlab/daq/sample_sink.hpp"

namespace redlab::daq::serial {

/// Protocol version this code speaks (frame byte 0).
inline constexpr std::uint8_t kProtocolVersion = 1;

/// Frame types (frame byte 1). Version 1 defines one.
enum class FrameType : std::uint8_t {
  kSampleSet = 0x01,  ///< one sample set: header, samples, CRC
};

/// Bytes per sample on the wire (frame byte 2): signed two's complement, little-endian.
enum class SampleWidth : std::uint8_t {
  k16 = 2,
  k24 = 3,
  k32 = 4,
};

/// Fixed part of a sample-set frame before the samples (bytes 0..19).
inline constexpr std::size_t kHeaderSize = 20;
/// Trailing CRC (little-endian u16).
inline constexpr std::size_t kCrcSize = 2;
/// Largest decoded frame: 16 channels of 32 bits.
inline constexpr std::size_t kMaxFrameSize = kHeaderSize + kMaxBoardChannels * 4 + kCrcSize;
/// Largest COBS-encoded frame, without its 0x00 delimiter. A longer run is "oversize".
inline constexpr std::size_t kMaxEncodedFrameSize = cobs_max_encoded_size(kMaxFrameSize);
/// Largest frame on the wire, delimiter included: the buffer encode_frame() needs at most.
inline constexpr std::size_t kMaxWireFrameSize = kMaxEncodedFrameSize + 1;

/// Decoded size of a sample-set frame (header + samples + CRC).
constexpr std::size_t frame_size(int channels, SampleWidth width) {
  return kHeaderSize + static_cast<std::size_t>(channels) * static_cast<std::size_t>(width) + kCrcSize;
}

/// Bytes a sample-set frame occupies on the wire: COBS adds exactly one byte to any frame of at
/// most 254 bytes (every version-1 frame), plus the 0x00 delimiter.
constexpr std::size_t wire_frame_size(int channels, SampleWidth width) { return frame_size(channels, width) + 2; }

/// Whether `width` is one of the defined sample widths (a checked cast from the wire byte).
constexpr bool is_valid_width(std::uint8_t bytes_per_sample) { return bytes_per_sample >= 2 && bytes_per_sample <= 4; }

// ---------------------------------------------------------------------------------------------
// Encoder (board side)

enum class EncodeStatus : std::uint8_t {
  kOk,
  kBadChannelCount,  ///< channel_count is not 1..16
  kCountOutOfRange,  ///< a channel's count does not fit the sample width (nothing is clipped)
  kBufferTooSmall,   ///< `out` is shorter than wire_frame_size()
};

struct EncodeResult {
  EncodeStatus status{EncodeStatus::kOk};
  std::size_t size{0};  ///< bytes written, delimiter included (when kOk)
};

/// Writes `s` as one complete wire frame into `out`: COBS-encoded frame followed by 0x00.
/// Uses s.seq, device_time_us, channel_count, status, temperature_cC and counts[0..n);
/// host_time_ns is not sent. A stream should start with one extra 0x00 (see the spec) so the
/// receiver's first frame is not taken for the tail of an earlier one.
EncodeResult encode_frame(const RawSample& s, SampleWidth width, std::span<std::uint8_t> out);

// ---------------------------------------------------------------------------------------------
// Decoder (host side)

/// Why the decoder rejected the most recent bad frame.
enum class FrameError : std::uint8_t {
  kNone,
  kCobs,             ///< the COBS encoding is invalid (a code byte runs past the frame's end)
  kTooShort,         ///< shorter than the smallest sample-set frame
  kBadVersion,       ///< byte 0 is not kProtocolVersion
  kBadType,          ///< byte 1 is not a defined frame type
  kBadWidth,         ///< byte 2 is not 2, 3 or 4
  kBadChannelCount,  ///< byte 3 is not 1..16
  kLengthMismatch,   ///< frame length differs from 20 + channels × width + 2
  kCrc,              ///< well-formed, but the CRC does not match
  kOversize,         ///< more than kMaxEncodedFrameSize bytes without a 0x00
};

/// A short lowercase description, e.g. "CRC mismatch".
const char* frame_error_text(FrameError e);

/// Everything the decoder has seen since construction (or reset_counters()).
struct DecoderCounters {
  std::uint64_t bytes_in{0};           ///< bytes passed to feed()
  std::uint64_t frames_ok{0};          ///< frames accepted and delivered as RawSample
  std::uint64_t crc_errors{0};         ///< well-formed frames whose CRC did not match
  std::uint64_t malformed{0};          ///< frames rejected for structure: COBS, length, version, type,
                                       ///< width, channel count
  std::uint64_t oversize{0};           ///< runs longer than kMaxEncodedFrameSize without a delimiter
  std::uint64_t resyncs{0};            ///< times bytes were discarded up to the next 0x00: every
                                       ///< rejected frame, every oversize run, and leading garbage
  std::uint64_t bytes_skipped{0};      ///< bytes discarded (delimiters not included)
  std::uint64_t sequence_gaps{0};      ///< accepted frames whose seq was ahead of the expected one
  std::uint64_t missing_sets{0};       ///< sequence numbers skipped over by those gaps
  std::uint64_t sequence_restarts{0};  ///< accepted frames whose seq went backwards (board reset)
  std::uint64_t duplicate_frames{0};   ///< exact repeats of the frame accepted just before: dropped,
                                       ///< not delivered (CAN's rule for a repeated frame)
};

/// How far a buffer-filling feed() got.
struct FeedResult {
  std::size_t consumed{0};  ///< bytes of the input used; feed the rest in the next call
  std::size_t produced{0};  ///< sample sets written to the front of `out`
};

class SerialDecoder {
 public:
  /// Starts hunting: bytes before the first 0x00 are skipped (one resync if there are any).
  SerialDecoder() = default;

  /// Decodes all of `bytes`, calling `sink` once per accepted frame, in order. Every delivered
  /// RawSample carries `host_time_ns` (the transport's receive time for this chunk). A frame
  /// split across calls is kept and completed by the next call. Returns the sets delivered.
  std::size_t feed(std::span<const std::uint8_t> bytes, std::int64_t host_time_ns, SampleSink sink);

  /// Same, but writes sets into `out` and stops after the one that fills it; feed the unconsumed
  /// tail again to go on.
  FeedResult feed(std::span<const std::uint8_t> bytes, std::int64_t host_time_ns, std::span<RawSample> out);

  /// Forgets any partial frame, the expected sequence number and the last accepted frame, and
  /// hunts for a 0x00 again (for a reconnect). Counters are kept.
  void reset();
  void reset_counters() { counters_ = {}; }

  const DecoderCounters& counters() const { return counters_; }
  /// Reason for the most recent rejection (kNone if nothing was rejected yet).
  FrameError last_error() const { return last_error_; }

 private:
  enum class State : std::uint8_t { kHunting, kInFrame, kDiscarding };

  std::size_t run(std::span<const std::uint8_t> bytes, std::int64_t host_time_ns, SampleSink* sink,
                  std::span<RawSample> out, std::size_t& produced);
  /// Checks and delivers one encoded frame (without delimiter). Returns true if accepted.
  bool decode_frame(std::span<const std::uint8_t> encoded, RawSample& s);
  void reject(FrameError e, std::size_t bytes);
  void track_sequence(std::uint32_t seq);

  State state_{State::kHunting};
  std::size_t hunt_skipped_{0};
  std::size_t pending_size_{0};
  std::uint8_t pending_[kMaxEncodedFrameSize]{};  // partial encoded frame carried between calls
  std::uint8_t frame_[kMaxFrameSize]{};           // decoded frame
  std::uint8_t last_frame_[kMaxFrameSize]{};      // the last accepted decoded frame, to spot a repeat
  std::size_t last_frame_size_{0};                // 0: none since construction or reset()
  bool have_seq_{false};
  std::uint32_t expected_seq_{0};
  FrameError last_error_{FrameError::kNone};
  DecoderCounters counters_{};
};

}  // namespace redlab::daq::serial
