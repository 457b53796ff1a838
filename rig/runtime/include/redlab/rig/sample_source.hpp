#pragma once
/// Where the live pipeline's sample sets come from: one interface over "a transport plus its
/// codec", so the pipeline's reader thread does not care whether the board talks serial or CAN.
///
/// Lifecycle (that of daq::Transport, transport.hpp, which the sources delegate to):
///
///     kClosed --open()--> kOpen --start()--> kRunning
///        ^                 |  ^                 |
///        +----close()------+  +-----stop()------+      close() is allowed from every state
///
/// - open() acquires and configures the device; start() discards stale input and resets the
///   codec. A call in the wrong state returns daq::TransportError::kWrongState.
/// - read() is allowed only in kRunning. It waits at most `timeout` for input, decodes what
///   arrived and hands every complete sample set to the sink, in order, with host_time_ns =
///   CLOCK_MONOTONIC at the moment the bytes/frames were received.
/// - When the device goes away, read() returns SourceStatus::kDisconnected once per loss, the
///   codec forgets its partial frame (so a half frame is never glued onto the next one), and
///   later reads reopen the device with bounded exponential backoff (daq::Backoff inside the
///   transport, daq::BackoffPolicy in the config). Nothing needs to be closed and reopened.
///   The sets the board sent while the link was down are still counted: the first set after
///   the loss is compared with the last one before it (one sequence gap, the skipped numbers
///   in sets_missed; a lower number counts as a sequence restart).
///
/// What each SourceStatus makes the caller do:
///   kOk           sets may have been delivered (0 if only part of a frame arrived); call again.
///   kTimeout      nothing arrived within the timeout; check the stop flag, call again.
///   kDisconnected the device is gone; the source is reopening it; keep calling.
///   kError        the source cannot go on (wrong state, unexpected errno): last_error() says
///                 why; stop calling and report it.
///
/// Counters are cumulative from construction and survive disconnections.
/// Threading: a source is owned by one thread (the pipeline's reader); no call is safe
/// concurrently with another on the same object. read() never throws and allocates nothing,
/// except when the transport records a new last_error() (rare transitions, never per sample).

#include <array>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

#include "redlab/daq/can_codec.hpp"
#include "redlab/daq/can_socket.hpp"
#include "redlab/daq/errors.hpp"
#include "redlab/daq/sample_sink.hpp"
#include "redlab/daq/serial_codec.hpp"
#include "redlab/daq/serial_port.hpp"
#include "redlab/daq/transport.hpp"

namespace redlab::rig {

/// Outcome of SampleSource::read(); the caller's reaction to each is in the header comment.
enum class SourceStatus : std::uint8_t { kOk, kTimeout, kDisconnected, kError };

/// "ok", "timeout", "disconnected", "error".
const char* to_string(SourceStatus status) noexcept;

/// Who counts a LinkStats field.
enum class CountedBy : std::uint8_t {
  kSource,      ///< the SampleSource (transport + codec): SampleSource::counters() fills these
  kReader,      ///< the live pipeline's reader thread
  kProcessing,  ///< the live pipeline's processing thread
};

/// Every counter of a board link, from the transport through the codec to the estimators, in
/// one definition: a SampleSource fills the kSource fields (counters(), the others stay 0) and
/// LivePipeline::link_stats() adds its own. Fields that a link kind cannot see stay 0 (a serial
/// link has no socket drops; CAN frames carry their CRC in hardware, so crc_errors is 0 on CAN).
/// Cumulative from construction; they survive disconnections and pipeline restarts.
/// kLinkCounterFields (below) lists every field once, with its printed name and who counts it;
/// copying and printing (link_counters_text) go through that list, and rig/docs/live-pipeline.md
/// "Counters" documents each name.
struct LinkStats {
  std::uint64_t frames{0};             ///< sample sets decoded and delivered by the source
  std::uint64_t crc_errors{0};         ///< serial: well-formed frames whose CRC did not match
  std::uint64_t malformed{0};          ///< frames rejected for structure (serial: COBS, length,
                                       ///< version, type, width, channel count; CAN: frames
                                       ///< violating the mapping). Oversize runs are not in here.
  std::uint64_t oversize{0};           ///< serial: runs longer than the largest frame without a
                                       ///< 0x00 delimiter, once per run
  std::uint64_t resyncs{0};            ///< serial: times bytes were discarded up to the next 0x00
  std::uint64_t sequence_gaps{0};      ///< delivered sets whose seq was ahead of the expected one
  std::uint64_t sets_missed{0};        ///< sequence numbers skipped over by those gaps
  std::uint64_t queue_overflows{0};    ///< decoded sets the pipeline's ring had no room for
  std::uint64_t can_socket_drops{0};   ///< CAN: frames the kernel socket queue dropped (SO_RXQ_OVFL)
  std::uint64_t incomplete_sets{0};    ///< CAN: sets whose header arrived but that lost a frame
  std::uint64_t disconnects{0};        ///< device losses seen while running
  std::uint64_t reopens{0};            ///< successful reopens after those losses
  std::uint64_t reopen_attempts{0};    ///< reopen tries after those losses (failed or not)
  std::uint64_t sequence_restarts{0};  ///< sets whose seq went backwards (board reset)
  std::uint64_t duplicates{0};         ///< exact repeats dropped, not a loss (serial: a frame equal to
                                       ///< the one before; CAN: a repeated frame of a set)
  std::uint64_t sets_processed{0};     ///< sets that went through the estimator bank
  std::uint64_t sets_rejected{0};      ///< sets whose channel count is not the block's
  std::uint64_t sets_discarded{0};     ///< sets taken off the ring unprocessed because processing
                                       ///< had stopped after on_snapshot threw (state kFailed)
  std::uint64_t snapshots_skipped{0};  ///< processed sets not published (every buffer in use)
  std::uint64_t bytes_read{0};         ///< serial: bytes read from the port
  std::uint64_t can_frames_received{0};  ///< CAN: frames received from the socket

  /// Every sample set the board sent that never reached the estimators: device sequence gaps,
  /// CAN sets that lost a frame, ring overflows, rejected sets and sets discarded after a
  /// failure. Each lost set is in exactly one of these.
  [[nodiscard]] std::uint64_t sets_lost() const noexcept {
    return sets_missed + incomplete_sets + queue_overflows + sets_rejected + sets_discarded;
  }
};

/// What a SampleSource counts: the same definition (its kReader and kProcessing fields stay 0).
using SourceCounters = LinkStats;

/// One LinkStats field: the member, the name link_counters_text() prints, who counts it.
struct LinkCounterField {
  std::uint64_t LinkStats::*member;
  std::string_view name;
  CountedBy counted_by;
  /// Printed in parentheses after the field before it: "gaps 2 (missed 11)".
  bool qualifies_previous{false};
};

/// Every LinkStats field, once, in printing order.
inline constexpr std::array kLinkCounterFields{
    LinkCounterField{&LinkStats::frames, "frames", CountedBy::kSource},
    LinkCounterField{&LinkStats::crc_errors, "crc errors", CountedBy::kSource},
    LinkCounterField{&LinkStats::malformed, "malformed", CountedBy::kSource},
    LinkCounterField{&LinkStats::oversize, "oversize", CountedBy::kSource},
    LinkCounterField{&LinkStats::resyncs, "resyncs", CountedBy::kSource},
    LinkCounterField{&LinkStats::sequence_gaps, "gaps", CountedBy::kSource},
    LinkCounterField{&LinkStats::sets_missed, "missed", CountedBy::kSource, true},
    LinkCounterField{&LinkStats::queue_overflows, "queue overflows", CountedBy::kReader},
    LinkCounterField{&LinkStats::can_socket_drops, "CAN socket drops", CountedBy::kSource},
    LinkCounterField{&LinkStats::incomplete_sets, "incomplete", CountedBy::kSource},
    LinkCounterField{&LinkStats::disconnects, "disconnects", CountedBy::kSource},
    LinkCounterField{&LinkStats::reopens, "reopens", CountedBy::kSource},
    LinkCounterField{&LinkStats::reopen_attempts, "attempts", CountedBy::kSource, true},
    LinkCounterField{&LinkStats::sequence_restarts, "restarts", CountedBy::kSource},
    LinkCounterField{&LinkStats::duplicates, "duplicates", CountedBy::kSource},
    LinkCounterField{&LinkStats::sets_processed, "processed", CountedBy::kProcessing},
    LinkCounterField{&LinkStats::sets_rejected, "rejected", CountedBy::kProcessing},
    LinkCounterField{&LinkStats::sets_discarded, "discarded", CountedBy::kProcessing},
    LinkCounterField{&LinkStats::snapshots_skipped, "snapshots skipped", CountedBy::kProcessing},
    LinkCounterField{&LinkStats::bytes_read, "bytes", CountedBy::kSource},
    LinkCounterField{&LinkStats::can_frames_received, "CAN frames", CountedBy::kSource},
};

namespace detail {
/// True if no two entries name the same member: with the size check below, every LinkStats
/// field is listed exactly once.
consteval bool link_counter_fields_distinct() {
  for (std::size_t i = 0; i < kLinkCounterFields.size(); ++i) {
    for (std::size_t j = i + 1; j < kLinkCounterFields.size(); ++j) {
      if (kLinkCounterFields[i].member == kLinkCounterFields[j].member) return false;
    }
  }
  return true;
}
}  // namespace detail
static_assert(sizeof(LinkStats) == kLinkCounterFields.size() * sizeof(std::uint64_t),
              "a LinkStats field is missing from kLinkCounterFields (or a non-counter was added)");
static_assert(detail::link_counter_fields_distinct(), "a LinkStats field is listed twice");

namespace detail {
/// Keeps the device sequence accounted across a disconnection, where the codec is reset and
/// forgets the sequence number it expected: the first set after the loss is compared with the
/// last one before it.
struct SequenceBridge {
  bool have_last{false};
  bool bridging{false};  ///< a loss happened since the last delivered set
  std::uint32_t last_seq{0};
  std::uint64_t gaps{0};
  std::uint64_t missed{0};
  std::uint64_t restarts{0};
  /// Call for every delivered set.
  void delivered(std::uint32_t seq) noexcept;
};
}  // namespace detail

class SampleSource {
 public:
  SampleSource() = default;
  SampleSource(const SampleSource&) = delete;
  SampleSource& operator=(const SampleSource&) = delete;
  virtual ~SampleSource() = default;

  /// kClosed → kOpen. Returns an error naming the device and what to do; stays kClosed on failure.
  [[nodiscard]] virtual daq::Error open() = 0;
  /// kOpen → kRunning: discards stale input, resets the codec's partial frame and sequence.
  [[nodiscard]] virtual daq::Error start() = 0;
  /// kRunning → kOpen; no-op otherwise.
  virtual void stop() noexcept = 0;
  /// Any state → kClosed. Idempotent.
  virtual void close() noexcept = 0;

  /// Waits up to `timeout` (clamped to daq::kMaxTimeout) for input and delivers every complete
  /// sample set to `sink`. `delivered` (if given) receives the number of sets handed out.
  [[nodiscard]] virtual SourceStatus read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                          std::size_t* delivered = nullptr) noexcept = 0;

  [[nodiscard]] virtual SourceCounters counters() const noexcept = 0;
  [[nodiscard]] virtual daq::TransportState state() const noexcept = 0;
  /// Device name used in messages ("/dev/ttyUSB0", "can:vcan0").
  [[nodiscard]] virtual const std::string& device() const noexcept = 0;
  /// The most recent failure of the transport; ok() if none.
  [[nodiscard]] virtual const daq::Error& last_error() const noexcept = 0;
  /// True for a source that can hold its sets back (a recording, replay_source.hpp): the
  /// pipeline's reader then waits for room in its ring instead of dropping a set (back-pressure,
  /// so a replay as fast as possible loses nothing). A live board cannot wait: false, and a full
  /// ring drops the new set (LinkStats::queue_overflows).
  [[nodiscard]] virtual bool waits_for_room() const noexcept { return false; }
};

/// Sample sets over a serial link (daq::SerialPort) in the version-1 serial framing
/// (daq::serial::SerialDecoder). The port reopens the same path after a disconnection, so a
/// stable symlink (/dev/serial/by-id/…, socat link=) that reappears is picked up again.
class SerialSampleSource final : public SampleSource {
 public:
  /// Stores the configuration; open() validates it and touches the device.
  explicit SerialSampleSource(daq::SerialConfig config);

  [[nodiscard]] daq::Error open() override;
  [[nodiscard]] daq::Error start() override;
  void stop() noexcept override;
  void close() noexcept override;
  [[nodiscard]] SourceStatus read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                  std::size_t* delivered = nullptr) noexcept override;

  [[nodiscard]] SourceCounters counters() const noexcept override;
  [[nodiscard]] daq::TransportState state() const noexcept override { return port_.state(); }
  [[nodiscard]] const std::string& device() const noexcept override { return port_.device(); }
  [[nodiscard]] const daq::Error& last_error() const noexcept override { return port_.last_error(); }

  const daq::SerialPort& port() const noexcept { return port_; }
  const daq::serial::SerialDecoder& decoder() const noexcept { return decoder_; }

 private:
  daq::SerialPort port_;
  daq::serial::SerialDecoder decoder_;
  /// One read's worth of bytes: 4096, all that a tty's line discipline hands out at once (its
  /// read buffer, N_TTY_BUF_SIZE; a raw pty returns at most 4095 per read()), so one read after
  /// a late wake-up takes everything n_tty holds. What a late reader can afford is the kernel's
  /// buffer behind it, read out 4 KiB per call without sleeping in between: a pty holds
  /// 19 712 bytes before its writer gets EAGAIN (bench_reader_wakeup BM_PtyCapacity), 205 ms
  /// of n4-octa frames at 2 kHz (48 bytes each, 96 kB/s), 112 ms of the largest (88 bytes); a
  /// USB serial port adds the tty flip buffers. The worst reader wake-up measured with a busy
  /// loop on every core was 19 ms (normal priority; p99 0.5–4.5 ms): 4096 bytes (42 ms of
  /// n4-octa frames at 2 kHz) take that backlog in one read, and the pty holds ten times it.
  std::array<std::uint8_t, 4096> buffer_{};
  bool was_connected_{true};
  detail::SequenceBridge bridge_;
};

struct CanSourceConfig {
  daq::CanConfig socket{};  ///< interface, filters, receive buffer, reopen backoff
  /// Base identifier of the board (daq::can::base_id_for_node); checked by the constructor.
  std::uint32_t base_id{daq::can::kDefaultBaseId};
  /// Frames taken per read() at most before returning (the first waits up to the timeout, the
  /// rest are taken only if already queued).
  int max_frames_per_read{64};
};

/// Sample sets over SocketCAN (daq::CanSocket) in the version-1 CAN mapping
/// (daq::can::CanReassembler). Frames the kernel dropped for a full socket queue are counted
/// (SO_RXQ_OVFL, LinkStats::can_socket_drops); the sets they belonged to show up as incomplete
/// sets or sequence gaps, never as sets with stale channels. A read that times out flushes an
/// open incomplete set (the bus was silent longer than the timeout).
class CanSampleSource final : public SampleSource {
 public:
  /// Throws std::invalid_argument naming the value if the base ID is not usable or
  /// max_frames_per_read < 1. Does not touch the interface.
  explicit CanSampleSource(CanSourceConfig config);

  [[nodiscard]] daq::Error open() override;
  [[nodiscard]] daq::Error start() override;
  void stop() noexcept override;
  void close() noexcept override;
  [[nodiscard]] SourceStatus read(std::chrono::milliseconds timeout, daq::SampleSink sink,
                                  std::size_t* delivered = nullptr) noexcept override;

  [[nodiscard]] SourceCounters counters() const noexcept override;
  [[nodiscard]] daq::TransportState state() const noexcept override { return socket_.state(); }
  [[nodiscard]] const std::string& device() const noexcept override { return socket_.device(); }
  [[nodiscard]] const daq::Error& last_error() const noexcept override { return socket_.last_error(); }

  const daq::CanSocket& socket() const noexcept { return socket_; }
  const daq::can::CanReassembler& reassembler() const noexcept { return reassembler_; }

 private:
  CanSourceConfig config_;
  daq::CanSocket socket_;
  daq::can::CanReassembler reassembler_;
  bool was_connected_{true};
  detail::SequenceBridge bridge_;
};

/// CLOCK_MONOTONIC now (ns): the clock of RawSample::host_time_ns and of the pipeline's
/// publish times.
std::int64_t monotonic_now_ns() noexcept;

}  // namespace redlab::rig
