#pragma once
/// The live pipeline: sample sets from a SampleSource → calibration (count → m/s² per channel)
/// → EstimatorBank (six estimators + parity FDI) → snapshots that any number of consumers read.
/// The full picture, with the loss accounting, is rig/docs/live-pipeline.md.
///
/// Threads (both owned by the pipeline, started by start(), joined by stop()):
///   reader      owns the SampleSource. Calls source.read(read_timeout) in a loop and pushes
///               every decoded RawSample into a bounded single-producer single-consumer ring
///               (preallocated, `queue_capacity` slots). A full ring drops the NEW set and
///               counts it (queue_overflows): the reader never blocks, never waits on the
///               processing thread or on any consumer. The one exception is a source that
///               can hold its sets back (SampleSource::waits_for_room(): a recording being
///               replayed): then the reader waits for room, so that nothing is dropped. It also copies the source's counters into
///               atomics after every read, so link_stats() is current even while no set arrives.
///               It runs under SCHED_FIFO where the system permits it (Config::realtime_reader),
///               measures how far behind the board it reads (ReaderLagMeter) and publishes both
///               through atomics (reader_timing(), PipelineSnapshot::reader).
///   processing  pops sets in order; converts counts to m/s² with the calibration in force
///               (per channel y = scale·(counts − offset); nominal until set_calibration());
///               builds a Measurement (all channels present); runs EstimatorBank::update with
///               dt from the device clock; publishes a PipelineSnapshot. Never allocates per
///               sample (only when FDI changes the mask). Calls Config::on_snapshot if set.
///   consumers   any thread calls latest(PipelineSnapshot&) whenever it likes. Publication never
///               waits for a consumer: snapshots live in kSnapshotBuffers buffers; a consumer
///               marks the buffer it copies from (hazard count) and the processing thread writes
///               only unmarked buffers, so a copy is never torn. A slow consumer misses
///               snapshots (snapshot_count() tells how many were published) but slows nothing.
///               If every spare buffer is marked at once (more than kSnapshotBuffers − 2 consumers
///               copying at the same instant) the snapshot is not published and counted in
///               LinkStats::snapshots_skipped.
///
/// Loss accounting, end to end (every lost sample set is in exactly one of these):
///   sets_missed       sequence numbers the board sent that never decoded: corrupted frames
///                     (also in crc_errors / malformed / oversize), bytes lost while
///                     disconnected, CAN sets whose header frame was lost
///   incomplete_sets   CAN sets whose header arrived but a later frame did not (typically a
///                     socket queue overflow, also in can_socket_drops)
///   queue_overflows   decoded sets the ring had no room for (processing too slow)
///   sets_rejected     decoded sets whose channel count is not the block's
///   sets_discarded    decoded sets left unprocessed because on_snapshot threw (kFailed)
/// and, after stop() (which drains the ring), exactly
///   sets_processed = frames − queue_overflows − sets_rejected − sets_discarded.
/// See rig/docs/live-pipeline.md.
///
/// Lifecycle: construct (validates, trains the bank's net, may throw) → start() (opens and starts
/// the source, spawns the threads) → stop() (joins the reader within read_timeout, lets the
/// processing thread drain every set the reader queued, joins it, then stops and closes the
/// source) → start() again is allowed; a restart begins with an empty ring, so it never sees a
/// set of the previous run. The destructor calls stop(). start()/stop()/set_calibration() are
/// for one controlling thread.

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "redlab/daq/raw_sample.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/estimators/fdi.hpp"
#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/sensor_board_model.hpp"

namespace redlab::rig {

/// The nominal count → m/s² conversion of every channel of `block` when its sensors are
/// `models` (one per Block sensor), from the sensor models' configured figures (`config`:
/// datasheet defaults unless changed) and the board's nominal supply; the same values a
/// SensorBoardModel built from these arguments reports, without building one. Throws
/// std::invalid_argument if the model count differs from the block's sensors, a KX67 sits on a
/// dual-axis sensor, or a configuration is invalid.
std::vector<NominalConversion> nominal_conversions(const estimators::Block& block,
                                                   std::span<const SensorModel> models,
                                                   const SensorBoardConfig& config = {});

/// The nominal channel noise of the same board: per channel, the sensor's white noise through its
/// nominal output filter (noise density · √(π/2 · f_−3dB), in m/s²) plus the ADC's quantisation
/// (LSB²/12 in (m/s²)²), channels independent. Same checks as nominal_conversions().
estimators::ChannelNoise nominal_channel_noise(const estimators::Block& block, std::span<const SensorModel> models,
                                   const SensorBoardConfig& config = {});

/// Correlation of that noise between successive samples at `rate_Hz`, the largest over the
/// block's channels: a first-order output filter of bandwidth f_−3dB sampled every 1/rate gives
/// ρ = e^(−2π·f_−3dB/rate) (0.04 at 100 Hz, 0.53 at 500 Hz, 0.85 at 2 kHz for the ADXL-203's
/// 50 Hz). It is what FdiOptions::noise_correlation wants. Throws std::invalid_argument for a
/// rate that is not positive, and as nominal_conversions().
double nominal_noise_correlation(const estimators::Block& block, std::span<const SensorModel> models, double rate_Hz,
                                 const SensorBoardConfig& config = {});

/// The one line every summary prints for a link: each LinkStats counter under its documented
/// name (rig/docs/live-pipeline.md "Counters"), in kLinkCounterFields order, e.g.
/// "frames 123  crc errors 0  malformed 0  oversize 0  resyncs 0  gaps 0 (missed 0)  queue
/// overflows 0  CAN socket drops 0  incomplete 0  disconnects 0  reopens 0 (attempts 0)  …".
/// No trailing newline.
std::string link_counters_text(const LinkStats& s);

/// A reader this far behind the board (µs) counts as late, and lost sets counted while it was
/// late are put down to this PC's load (loss_cause_text). 20 ms is above what a working link
/// holds back by design (an FTDI USB serial adapter's default latency timer is 16 ms) and about
/// the worst wake-up measured with a busy loop on every core (19 ms; p99 under 5 ms;
/// tests/bench/bench_reader_wakeup.cpp), and far below what makes a simulated rig's pty
/// overflow (its 19 712 bytes hold 205 ms at 2 kHz), so a loss near such a lag is the PC's.
inline constexpr std::uint64_t kReaderLateLag_us = 20'000;

/// How the reader thread got scheduled (LivePipeline::Config::realtime_reader).
enum class ReaderPriority : std::uint8_t {
  kNotStarted,    ///< the reader has not run yet
  kRealtime,      ///< SCHED_FIFO at ReaderScheduling::priority
  kTurnedOff,     ///< normal priority: Config::realtime_reader is false (`redlab run --no-realtime`)
  kNotPermitted,  ///< normal priority: RLIMIT_RTPRIO is 0 and the process may not raise it
  kRefused,       ///< normal priority: pthread_setschedparam failed otherwise (ReaderScheduling::error)
  kNoDeadline,    ///< normal priority: a recording played back (waits_for_room()) is never late
};

/// What the reader thread's scheduling is, as pthread_getschedparam reported it on that thread.
struct ReaderScheduling {
  ReaderPriority kind{ReaderPriority::kNotStarted};
  int policy{0};    ///< SCHED_OTHER (0) or SCHED_FIFO (1), as <sched.h> numbers them
  int priority{0};  ///< the static priority (1…99 under SCHED_FIFO, 0 otherwise)
  int error{0};     ///< errno of the refused pthread_setschedparam (kRefused, kNotPermitted)
};

/// "real-time (SCHED_FIFO 10)", "normal priority (no RLIMIT_RTPRIO; see app/docs/run.md)",
/// "normal priority (real-time turned off)", "normal priority (SCHED_FIFO refused: …; see
/// app/docs/run.md)", "normal priority (a recording has no deadline)", "not started".
std::string reader_scheduling_text(const ReaderScheduling& s);

/// How far behind the board the reader has been: the lag of a set is the time it was read
/// (RawSample::host_time_ns) minus the time the board stamped it (device_time_us), less the
/// smallest such difference of the last one or two seconds (ReaderLagMeter). All in µs.
struct ReaderTiming {
  std::uint64_t lag_us{0};          ///< the oldest set of the newest read that delivered sets
  std::uint64_t lag_max_us{0};      ///< the largest lag since start (cumulative, like LinkStats)
  /// The largest lag seen in the one to two seconds before a read that counted a lost set (a
  /// sequence gap, an incomplete CAN set, a ring overflow), over all such reads; 0 if none.
  std::uint64_t lag_at_loss_us{0};
  std::uint64_t late_reads{0};      ///< reads whose lag was ≥ kReaderLateLag_us
  ReaderScheduling scheduling{};
};

/// The reader's lag behind the board's clock, from each delivered set's host and device times.
/// The two clocks have an unknown offset and drift apart (a board crystal by up to ~100 ppm), so
/// the lag is taken against the smallest host − device difference of the current and the
/// previous window of kWindow_ns: the best-served set of the last one to two seconds counts as
/// on time, and drift adds at most 2 s × 100 ppm = 0.2 ms. A device clock that does not advance
/// (a board reset, no clock) starts the meter over at that set (lag 0). Pure arithmetic; one
/// thread (the reader).
class ReaderLagMeter {
 public:
  static constexpr std::int64_t kWindow_ns = 1'000'000'000;
  /// Takes one delivered set; returns its lag (ns, ≥ 0).
  std::int64_t add(std::int64_t host_time_ns, std::uint64_t device_time_us) noexcept;
  void reset() noexcept { have_ = false; }

 private:
  bool have_{false};
  std::uint64_t last_device_us_{0};
  std::int64_t window_end_ns_{0};
  std::int64_t current_min_{0};   ///< smallest offset (host − device, ns, modulo 2⁶⁴) this window
  std::int64_t previous_min_{0};  ///< and in the window before (current_min_ when none)
};

/// Why sets were lost, in words for a student, from the counters and the reader's timing; empty
/// when none were. The PC is blamed when the ring overflowed or the reader was ≥ kReaderLateLag_us
/// behind near a loss ("this PC is overloaded (the reader fell 40 ms behind)"); the link when
/// frames were corrupted; the board (or the simulated rig, `simulated`) when sequence numbers
/// were skipped while the reader was on time. Several causes are joined with "; ".
std::string loss_cause_text(const LinkStats& link, const ReaderTiming& reader, bool simulated);

/// What the pipeline publishes once per processed sample set. Fixed size; copying allocates
/// nothing.
struct PipelineSnapshot {
  /// The raw sample set as decoded: seq, device_time_us, host_time_ns (CLOCK_MONOTONIC, ns),
  /// counts, status.
  daq::RawSample raw{};
  /// Calibrated readings of every channel (m/s²); channel_count entries valid.
  std::array<double, kMaxChannels> y_mps2{};
  int channel_count{0};
  /// Working channels after this sample (same as bank.mask).
  estimators::ChannelMask mask{};
  /// All six estimates, the FDI result and the mask.
  estimators::BankResult bank{};
  /// Counters at publication (the reader's counters may lag by at most one read()).
  LinkStats link{};
  /// The reader's lag and scheduling at publication (same delay as link).
  ReaderTiming reader{};
  /// Time step the bank was given (s): from the device clock, or the nominal period.
  double dt_s{0.0};
  /// Calibrations installed so far (0: nominal).
  std::uint32_t calibration_version{0};
  /// Snapshot number, 1 for the first published snapshot (0 in an on_snapshot call whose
  /// snapshot could not be published, see LinkStats::snapshots_skipped).
  std::uint64_t index{0};
  /// When the snapshot was published: CLOCK_MONOTONIC (ns), the clock of raw.host_time_ns.
  std::int64_t publish_time_ns{0};
};

/// Why the pipeline is not running, when it is not.
enum class PipelineState : std::uint8_t {
  kStopped,  ///< not started, or stopped
  kRunning,  ///< both threads running
  kFailed,   ///< the source reported kError; error() says why; stop() then start() to retry
};
const char* to_string(PipelineState state) noexcept;

class LivePipeline {
 public:
  /// Number of snapshot buffers (see the header comment on consumers).
  static constexpr int kSnapshotBuffers = 8;

  struct Config {
    /// The three things a pipeline cannot do without have no defaults.
    Config(estimators::Block block_in, std::vector<NominalConversion> conversion_in, estimators::ChannelNoise noise_in)
        : block(std::move(block_in)), conversion(std::move(conversion_in)), noise(std::move(noise_in)) {}

    /// The block the board carries; channel k of a sample set is channel k of the block.
    estimators::Block block;
    /// Count → m/s² per channel (one entry per block channel); nominal_conversions() gives the
    /// datasheet values.
    std::vector<NominalConversion> conversion;
    /// Channel noise for the estimators and the detector; nominal_channel_noise() gives the
    /// datasheet values.
    estimators::ChannelNoise noise;
    /// Estimator and FDI options; fdi is the detector's. bank.net may carry a trained net.
    estimators::BankOptions bank{};
    /// Ring slots between the reader and the processing thread (≥ 1).
    int queue_capacity{1024};
    /// Longest single source.read(): bounds how long stop() waits for the reader.
    std::chrono::milliseconds read_timeout{50};
    /// dt for the first sample and whenever the device clock does not advance (s).
    double nominal_sample_period_s{0.01};
    /// Called on the processing thread with every published snapshot (e.g. a recorder). It
    /// runs before the next set is processed, so a slow callback fills the ring and shows up as
    /// queue_overflows; it never slows the reader. Must not call stop(). If it throws, processing
    /// stops and state() becomes kFailed with the exception's text in error(); the sets that
    /// arrive until stop() are counted in sets_discarded.
    std::function<void(const PipelineSnapshot&)> on_snapshot{};
    /// Run the reader thread under SCHED_FIFO at realtime_priority where the system permits it
    /// (RLIMIT_RTPRIO, app/docs/run.md "Real-time reader"), else at normal priority; either way
    /// reader_timing().scheduling says which it got. Not for a source that waits_for_room().
    bool realtime_reader{true};
    /// SCHED_FIFO priority (1…99); lowered to RLIMIT_RTPRIO when that is smaller. 10 is modest:
    /// below the kernel's interrupt threads (50), so the reader never delays the USB or serial
    /// interrupt that delivers its bytes, and above every normal-priority program.
    int realtime_priority{10};
  };

  /// Validates the configuration and builds the bank (training its net unless one is given).
  /// Throws std::invalid_argument naming the field: conversion entries ≠ block channels, a
  /// non-finite or zero scale, noise not matching the block, queue_capacity < 1, read_timeout
  /// not in 1 ms … 10 s, nominal_sample_period_s not finite and > 0, and whatever the bank
  /// rejects. `source` must not be null and must be kClosed; the pipeline owns it.
  LivePipeline(Config config, std::unique_ptr<SampleSource> source);
  ~LivePipeline();
  LivePipeline(const LivePipeline&) = delete;
  LivePipeline& operator=(const LivePipeline&) = delete;

  /// Opens and starts the source and spawns the threads. Returns the source's error (naming the
  /// device) and stays stopped if the source cannot be opened or started; kWrongState if running.
  [[nodiscard]] daq::Error start();
  /// Stops the reader and joins it (bounded by read_timeout), then lets the processing thread
  /// process every set still queued and joins it (bounded by queue_capacity sets' processing
  /// and on_snapshot), then stops and closes the source. When it returns, every set the source
  /// delivered is counted (see the identity in the header comment). Idempotent. Counters are kept.
  void stop() noexcept;

  [[nodiscard]] PipelineState state() const noexcept {
    return state_.load(std::memory_order_acquire);
  }
  /// The source's error when state() is kFailed (or the last reported one); empty if none.
  [[nodiscard]] std::string error() const;

  /// Copies the newest snapshot into `out`. Returns false (out untouched) before the first one.
  /// Never blocks the processing thread; lock-free; safe from any number of threads.
  bool latest(PipelineSnapshot& out) const noexcept;
  /// Snapshots published so far.
  [[nodiscard]] std::uint64_t snapshot_count() const noexcept {
    return published_.load(std::memory_order_acquire);
  }
  /// Current counters (reader and processing side), from any thread.
  [[nodiscard]] LinkStats link_stats() const noexcept;
  /// The reader's lag and the scheduling it got (kNotStarted before its first start()), from
  /// any thread; cumulative across restarts like the counters.
  [[nodiscard]] ReaderTiming reader_timing() const noexcept;

  /// Installs a calibration (one conversion per channel) taking effect from the next processed
  /// set; its version is reported in every later snapshot. Throws std::invalid_argument naming
  /// the channel if the count differs from the block's or a scale is zero or not finite.
  void set_calibration(std::span<const NominalConversion> conversion);
  /// Asks the processing thread to make `working` the bank's mask before the next set: an
  /// operator re-admits an isolated sensor (EstimatorBank::set_mask; the detector re-arms). Any
  /// thread; the latest request wins. The mask is checked there: channels the block does not have
  /// are dropped, and a mask that leaves the block unobservable is not applied.
  void request_mask(estimators::ChannelMask working) noexcept;
  /// Asks the processing thread to make `p_fa` the detector's per-sample false-alarm
  /// probability before the next set (EstimatorBank::set_false_alarm_probability: the thresholds
  /// are recomputed, detection restarts, the mask is kept; nothing allocates). Any thread; the
  /// latest request wins. Snapshots from that set on carry it in bank.fdi.p_fa with its
  /// threshold in bank.fdi.threshold. A value the detector refuses (outside (0, 1)) changes
  /// nothing; the Session checks it before asking.
  void request_false_alarm_probability(double p_fa) noexcept;
  [[nodiscard]] std::uint32_t calibration_version() const noexcept {
    return calibration_version_.load(std::memory_order_acquire);
  }

  const estimators::Block& block() const { return config_.block; }
  const Config& config() const { return config_; }
  /// The bank (for its training report and geometry). Its state belongs to the processing
  /// thread: read only while stopped.
  const estimators::EstimatorBank& bank() const { return *bank_; }

 private:
  struct Ring;
  struct AtomicLinkStats;
  struct SnapshotBuffer;
  struct AtomicReaderTiming;

  void reader_loop() noexcept;
  void processing_loop() noexcept;
  /// Converts, estimates and publishes one set (processing thread).
  void process(const daq::RawSample& raw) noexcept;
  void publish(PipelineSnapshot& s) noexcept;
  void report_callback_failure(const char* what) noexcept;
  /// Publishes the source's counters and the reader's; returns them.
  LinkStats store_reader_counters() noexcept;
  /// Asks for SCHED_FIFO on the calling (reader) thread as the config says; what it got.
  [[nodiscard]] ReaderScheduling schedule_reader() const noexcept;
  void fail(const std::string& message);

  Config config_;
  std::unique_ptr<SampleSource> source_;
  std::unique_ptr<estimators::EstimatorBank> bank_;
  std::unique_ptr<Ring> ring_;
  /// link_stats()'s view: each field written by the one thread that counts it.
  std::unique_ptr<AtomicLinkStats> counters_;
  /// reader_timing()'s view, written by the reader only.
  std::unique_ptr<AtomicReaderTiming> timing_;
  /// The reader's own timing (reader thread only while running, kept across restarts).
  ReaderTiming reader_timing_{};
  ReaderLagMeter lag_meter_{};
  /// The reader's own counts (kReader fields), the processing thread's (kProcessing fields):
  /// each touched only by its thread while running, kept across restarts.
  LinkStats reader_counts_{};
  LinkStats processing_counts_{};
  std::unique_ptr<SnapshotBuffer[]> buffers_;
  std::atomic<int> latest_index_{-1};
  std::atomic<std::uint64_t> published_{0};

  std::atomic<PipelineState> state_{PipelineState::kStopped};
  std::atomic<bool> stop_requested_{false};  ///< tells the reader to return
  std::atomic<bool> reader_done_{false};     ///< set by stop() once the reader is joined
  std::thread reader_;
  std::thread processor_;
  mutable std::mutex error_mutex_;
  std::string error_;

  mutable std::mutex calibration_mutex_;
  std::vector<NominalConversion> pending_calibration_;
  std::atomic<bool> calibration_pending_{false};
  std::atomic<std::uint32_t> requested_mask_{0};
  std::atomic<bool> mask_pending_{false};
  std::atomic<double> requested_p_fa_{0.0};
  std::atomic<bool> p_fa_pending_{false};
  std::atomic<std::uint32_t> calibration_version_{0};

  PipelineSnapshot work_{};  ///< the processing thread's snapshot under construction
  estimators::Measurement measurement_;  ///< the processing thread's calibrated readings
  bool callback_failed_{false};  ///< on_snapshot threw in this run (processing thread)
  bool back_pressure_{false};    ///< the source waits_for_room() (set by start(), read by both threads)
  bool have_previous_time_{false};
  std::uint64_t previous_device_time_us_{0};
  std::array<NominalConversion, kMaxChannels> active_conversion_{};
};

}  // namespace redlab::rig
