#include "redlab/rig/live_pipeline.hpp"

#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <numbers>
#include <stdexcept>
#include <string>
#include <utility>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/adc.hpp"
#include "redlab/rig/adxl203.hpp"
#include "redlab/rig/kx67.hpp"

namespace redlab::rig {

// ---------------------------------------------------------------------------------------------
// Nominal conversion and noise from the sensor models' figures

namespace {

/// Per-channel model, with the same checks as SensorBoardModel's constructor.
std::vector<SensorModel> channel_models(const estimators::Block& block, std::span<const SensorModel> models) {
  if (static_cast<int>(models.size()) != block.sensor_count()) {
    throw std::invalid_argument("nominal conversion for block '" + block.name() + "': " +
                                std::to_string(models.size()) + " sensor models given for " +
                                std::to_string(block.sensor_count()) +
                                " sensors; give one model per sensor");
  }
  std::vector<SensorModel> per_channel(static_cast<std::size_t>(block.channel_count()),
                                       SensorModel::kAdxl203);
  for (int s = 0; s < block.sensor_count(); ++s) {
    const estimators::Sensor& sensor = block.sensor(s);
    const SensorModel model = models[static_cast<std::size_t>(s)];
    if (model == SensorModel::kKx67 && sensor.channels.size() != 1) {
      throw std::invalid_argument("nominal conversion for block '" + block.name() + "': sensor " +
                                  sensor.name + " has " + std::to_string(sensor.channels.size()) +
                                  " axes but a KX67-041 has one; use an ADXL-203 there");
    }
    for (const int c : sensor.channels) {
      per_channel[static_cast<std::size_t>(c)] = model;
    }
  }
  return per_channel;
}

void check_supply(const SensorBoardConfig& config) {
  if (!(std::isfinite(config.nominal_supply_V) && config.nominal_supply_V > 0.0)) {
    throw std::invalid_argument("nominal conversion: nominal_supply_V = " +
                                estimators::number_text(config.nominal_supply_V) +
                                " V is not a positive voltage");
  }
}

}  // namespace

std::vector<NominalConversion> nominal_conversions(const estimators::Block& block,
                                                   std::span<const SensorModel> models,
                                                   const SensorBoardConfig& config) {
  check_supply(config);
  const std::vector<SensorModel> per_channel = channel_models(block, models);
  const AccelUnitSpec adxl_spec = adxl203_unit_spec(config.adxl203);
  const AccelUnitSpec kx_spec = kx67_unit_spec(config.kx67);
  const Adc adxl_adc(config.adxl203.adc);
  const Adc kx_adc(config.kx67.adc);
  std::vector<NominalConversion> out;
  out.reserve(per_channel.size());
  for (const SensorModel m : per_channel) {
    const bool adxl = m == SensorModel::kAdxl203;
    out.push_back(nominal_conversion(adxl ? adxl_spec : kx_spec, adxl ? adxl_adc : kx_adc,
                                     config.nominal_supply_V));
  }
  return out;
}

estimators::ChannelNoise nominal_channel_noise(const estimators::Block& block, std::span<const SensorModel> models,
                                   const SensorBoardConfig& config) {
  check_supply(config);
  const std::vector<SensorModel> per_channel = channel_models(block, models);
  const std::vector<NominalConversion> conv = nominal_conversions(block, models, config);
  const AccelUnitSpec adxl_spec = adxl203_unit_spec(config.adxl203);
  const AccelUnitSpec kx_spec = kx67_unit_spec(config.kx67);
  VecN variances(block.channel_count());
  for (int c = 0; c < block.channel_count(); ++c) {
    const auto i = static_cast<std::size_t>(c);
    const AccelUnitSpec& spec = per_channel[i] == SensorModel::kAdxl203 ? adxl_spec : kx_spec;
    // Noise fixed in volts on a ratiometric part: in g it scales with reference / actual supply.
    const double supply_ratio =
        spec.ratiometric ? config.nominal_supply_V / spec.reference_supply_V : 1.0;
    const double noise_scale = (spec.ratiometric && spec.noise_fixed_in_volts) ? 1.0 / supply_ratio : 1.0;
    const double sd_mps2 =
        single_pole_noise_rms(spec.noise_density_g_rtHz, spec.f3dB_Hz) * noise_scale * kGravity;
    const double lsb_mps2 = conv[i].scale_mps2_per_count;
    variances(c) = sd_mps2 * sd_mps2 + lsb_mps2 * lsb_mps2 / 12.0;
  }
  return estimators::ChannelNoise::independent(variances);
}

double nominal_noise_correlation(const estimators::Block& block, std::span<const SensorModel> models, double rate_Hz,
                                 const SensorBoardConfig& config) {
  if (!(rate_Hz > 0.0) || !std::isfinite(rate_Hz)) {
    throw std::invalid_argument("noise correlation: the sample rate must be a positive number of Hz");
  }
  check_supply(config);
  const std::vector<SensorModel> per_channel = channel_models(block, models);
  const double adxl_f3dB = adxl203_unit_spec(config.adxl203).f3dB_Hz;
  const double kx_f3dB = kx67_unit_spec(config.kx67).f3dB_Hz;
  double rho = 0.0;
  for (const SensorModel m : per_channel) {
    const double f3dB_Hz = m == SensorModel::kAdxl203 ? adxl_f3dB : kx_f3dB;
    rho = std::max(rho, std::exp(-2.0 * std::numbers::pi * f3dB_Hz / rate_Hz));
  }
  return rho;
}

const char* to_string(PipelineState state) noexcept {
  switch (state) {
    case PipelineState::kStopped: return "stopped";
    case PipelineState::kRunning: return "running";
    case PipelineState::kFailed: return "failed";
  }
  return "unknown";
}

// ---------------------------------------------------------------------------------------------
// The reader's scheduling and lag, and what a loss is put down to

std::string reader_scheduling_text(const ReaderScheduling& s) {
  // The policy the thread has decides the first word, whatever was asked for.
  if (s.policy == SCHED_FIFO || s.policy == SCHED_RR) {
    return std::string("real-time (") + (s.policy == SCHED_FIFO ? "SCHED_FIFO " : "SCHED_RR ") +
           std::to_string(s.priority) + ")";
  }
  switch (s.kind) {
    case ReaderPriority::kNotStarted: return "not started";
    case ReaderPriority::kTurnedOff: return "normal priority (real-time turned off)";
    case ReaderPriority::kNotPermitted: return "normal priority (no RLIMIT_RTPRIO; see app/docs/run.md)";
    case ReaderPriority::kNoDeadline: return "normal priority (a recording has no deadline)";
    case ReaderPriority::kRefused:
    case ReaderPriority::kRealtime: break;
  }
  return std::string("normal priority (SCHED_FIFO refused: ") + std::strerror(s.error) + "; see app/docs/run.md)";
}

namespace {

/// a − b for two offsets kept modulo 2⁶⁴ (their true difference is small).
std::int64_t wrapped_difference(std::int64_t a, std::int64_t b) noexcept {
  return static_cast<std::int64_t>(static_cast<std::uint64_t>(a) - static_cast<std::uint64_t>(b));
}

}  // namespace

std::int64_t ReaderLagMeter::add(std::int64_t host_time_ns, std::uint64_t device_time_us) noexcept {
  // host − device in ns, modulo 2⁶⁴: a board's clock may start anywhere.
  const auto offset =
      static_cast<std::int64_t>(static_cast<std::uint64_t>(host_time_ns) - device_time_us * 1000U);
  if (!have_ || device_time_us <= last_device_us_) {
    have_ = true;
    last_device_us_ = device_time_us;
    current_min_ = offset;
    previous_min_ = offset;
    window_end_ns_ = host_time_ns + kWindow_ns;
    return 0;
  }
  last_device_us_ = device_time_us;
  if (host_time_ns >= window_end_ns_) {
    previous_min_ = current_min_;
    current_min_ = offset;
    window_end_ns_ = host_time_ns + kWindow_ns;
  } else if (wrapped_difference(offset, current_min_) < 0) {
    current_min_ = offset;
  }
  const std::int64_t baseline =
      wrapped_difference(previous_min_, current_min_) < 0 ? previous_min_ : current_min_;
  return std::max<std::int64_t>(0, wrapped_difference(offset, baseline));
}

std::string loss_cause_text(const LinkStats& link, const ReaderTiming& reader, bool simulated) {
  if (link.sets_lost() == 0) return {};
  std::vector<std::string> causes;
  // This PC: the reader was late near a loss, or the processing thread could not keep up.
  std::string overload;
  if (reader.lag_at_loss_us >= kReaderLateLag_us) {
    overload = "the reader fell " + std::to_string((reader.lag_at_loss_us + 500) / 1000) + " ms behind";
  }
  if (link.queue_overflows > 0) {
    overload += (overload.empty() ? "" : "; ") + std::string("processing fell behind: ") +
                std::to_string(link.queue_overflows) + " sets did not fit the queue";
  }
  if (!overload.empty()) causes.push_back("this PC is overloaded (" + overload + ")");
  // The link: frames that arrived damaged.
  if (link.crc_errors + link.malformed + link.oversize > 0) {
    causes.push_back("the link damaged frames (crc errors " + std::to_string(link.crc_errors) + ", malformed " +
                     std::to_string(link.malformed) + ", oversize " + std::to_string(link.oversize) +
                     "): check the cable, its connectors and the baud rate");
  }
  if (link.disconnects > 0) {
    causes.push_back("the board was disconnected " + std::to_string(link.disconnects) +
                     (link.disconnects == 1 ? " time" : " times"));
  }
  // Sequence numbers skipped with the reader on time and nothing damaged: the sender.
  if (causes.empty() && link.sets_missed + link.incomplete_sets > 0) {
    causes.push_back(simulated ? "the simulated rig skipped them while the reader was on time (the rig runs on "
                                 "this PC: is it busy?)"
                               : "the board skipped them while the reader was on time: check the board");
  }
  if (link.sets_rejected > 0) {
    causes.push_back(std::to_string(link.sets_rejected) + " sets had another channel count than the block's");
  }
  if (link.sets_discarded > 0) {
    causes.push_back(std::to_string(link.sets_discarded) + " sets arrived after processing stopped on an error");
  }
  std::string out;
  for (const std::string& c : causes) out += (out.empty() ? "" : "; ") + c;
  return out;
}

// ---------------------------------------------------------------------------------------------
// Internals

/// Bounded single-producer single-consumer ring of sample sets. head_ counts pushes (written by
/// the reader only), tail_ counts pops (written by the processing thread only); a slot is
/// reused only after the consumer has moved tail_ past it.
struct LivePipeline::Ring {
  explicit Ring(int capacity)
      : slots(static_cast<std::size_t>(capacity)), capacity_(static_cast<std::uint64_t>(capacity)) {}

  bool try_push(const daq::RawSample& s) noexcept {
    const std::uint64_t h = head_.load(std::memory_order_relaxed);
    const std::uint64_t t = tail_.load(std::memory_order_acquire);
    if (h - t >= capacity_) return false;
    slots[static_cast<std::size_t>(h % capacity_)] = s;
    head_.store(h + 1, std::memory_order_release);
    return true;
  }

  /// Empties the ring. Only while neither thread runs.
  void reset() noexcept {
    head_.store(0, std::memory_order_relaxed);
    tail_.store(0, std::memory_order_relaxed);
  }

  bool try_pop(daq::RawSample& out) noexcept {
    const std::uint64_t t = tail_.load(std::memory_order_relaxed);
    const std::uint64_t h = head_.load(std::memory_order_acquire);
    if (t == h) return false;
    out = slots[static_cast<std::size_t>(t % capacity_)];
    tail_.store(t + 1, std::memory_order_release);
    return true;
  }

  /// Bumped after every push and by stop(); the processing thread sleeps on it (futex).
  std::atomic<std::uint32_t> doorbell{0};
  void ring_doorbell() noexcept {
    doorbell.fetch_add(1, std::memory_order_release);
    doorbell.notify_one();
  }

  /// Sets in the ring now (either thread; exact for the processing thread after its pop, when
  /// only the reader can add).
  [[nodiscard]] std::uint64_t size() const noexcept {
    return head_.load(std::memory_order_acquire) - tail_.load(std::memory_order_acquire);
  }
  /// Half the slots: a reader waiting for room (back-pressure) is woken when the ring has drained
  /// to this, so that it refills half the ring per wake-up instead of one slot per pop.
  [[nodiscard]] std::uint64_t room_mark() const noexcept { return capacity_ / 2; }

  /// Back-pressure only (a source that waits_for_room()): bumped when a pop drains the ring to
  /// room_mark(); a reader that found the ring full sleeps on it (futex). The ring drains through
  /// the mark one pop at a time after any failed push, so a sleeping reader is always woken.
  std::atomic<std::uint32_t> room_bell{0};
  void ring_room_bell() noexcept {
    room_bell.fetch_add(1, std::memory_order_release);
    room_bell.notify_one();
  }

  std::vector<daq::RawSample> slots;

 private:
  std::uint64_t capacity_;
  alignas(64) std::atomic<std::uint64_t> head_{0};
  alignas(64) std::atomic<std::uint64_t> tail_{0};
};

/// LinkStats as atomics, one per kLinkCounterFields entry; each is stored only by the thread
/// that counts it. Stores go in reverse list order with release and loads in list order with
/// acquire, so a reader that sees `frames` (first in the list) at n sees every other counter of
/// the same writer at least as new as when frames became n.
struct LivePipeline::AtomicLinkStats {
  std::array<std::atomic<std::uint64_t>, kLinkCounterFields.size()> value{};

  /// Stores the fields of `s` that `by` counts.
  void store(const LinkStats& s, CountedBy by) noexcept {
    for (std::size_t i = kLinkCounterFields.size(); i-- > 0;) {
      const LinkCounterField& f = kLinkCounterFields[i];
      if (f.counted_by == by) value[i].store(s.*f.member, std::memory_order_release);
    }
  }

  [[nodiscard]] LinkStats load() const noexcept {
    LinkStats s;
    for (std::size_t i = 0; i < kLinkCounterFields.size(); ++i) {
      s.*kLinkCounterFields[i].member = value[i].load(std::memory_order_acquire);
    }
    return s;
  }
};

/// ReaderTiming as atomics, stored by the reader only: the scheduling's kind last with release,
/// loaded first with acquire, so a reader of it sees the policy that goes with it.
struct LivePipeline::AtomicReaderTiming {
  std::atomic<std::uint64_t> lag_us{0};
  std::atomic<std::uint64_t> lag_max_us{0};
  std::atomic<std::uint64_t> lag_at_loss_us{0};
  std::atomic<std::uint64_t> late_reads{0};
  std::atomic<int> policy{0};
  std::atomic<int> priority{0};
  std::atomic<int> error{0};
  std::atomic<ReaderPriority> kind{ReaderPriority::kNotStarted};

  void store(const ReaderTiming& t) noexcept {
    lag_us.store(t.lag_us, std::memory_order_release);
    lag_max_us.store(t.lag_max_us, std::memory_order_release);
    lag_at_loss_us.store(t.lag_at_loss_us, std::memory_order_release);
    late_reads.store(t.late_reads, std::memory_order_release);
    policy.store(t.scheduling.policy, std::memory_order_release);
    priority.store(t.scheduling.priority, std::memory_order_release);
    error.store(t.scheduling.error, std::memory_order_release);
    kind.store(t.scheduling.kind, std::memory_order_release);
  }

  [[nodiscard]] ReaderTiming load() const noexcept {
    ReaderTiming t;
    t.scheduling.kind = kind.load(std::memory_order_acquire);
    t.scheduling.policy = policy.load(std::memory_order_acquire);
    t.scheduling.priority = priority.load(std::memory_order_acquire);
    t.scheduling.error = error.load(std::memory_order_acquire);
    t.lag_us = lag_us.load(std::memory_order_acquire);
    t.lag_max_us = lag_max_us.load(std::memory_order_acquire);
    t.lag_at_loss_us = lag_at_loss_us.load(std::memory_order_acquire);
    t.late_reads = late_reads.load(std::memory_order_acquire);
    return t;
  }
};

/// One publication buffer; `readers` is the hazard count of consumers copying from it.
struct LivePipeline::SnapshotBuffer {
  std::atomic<int> readers{0};
  PipelineSnapshot snapshot{};
};

// ---------------------------------------------------------------------------------------------
// Construction

namespace {

void check_conversion(const estimators::Block& block, std::span<const NominalConversion> conversion,
                      std::string_view what) {
  if (static_cast<int>(conversion.size()) != block.channel_count()) {
    throw std::invalid_argument(std::string(what) + ": " + std::to_string(conversion.size()) +
                                " conversions given for block '" + block.name() + "' with " +
                                std::to_string(block.channel_count()) +
                                " channels; give one count → m/s² conversion per channel");
  }
  for (std::size_t c = 0; c < conversion.size(); ++c) {
    const NominalConversion& k = conversion[c];
    if (!std::isfinite(k.scale_mps2_per_count) || k.scale_mps2_per_count == 0.0 ||
        !std::isfinite(k.offset_counts)) {
      throw std::invalid_argument(std::string(what) + ": conversion of channel " +
                                  block.channel_label(static_cast<int>(c)) + " (index " +
                                  std::to_string(c) + ") has scale " +
                                  estimators::number_text(k.scale_mps2_per_count) + " m/s² per count and offset " +
                                  estimators::number_text(k.offset_counts) +
                                  " counts; the scale must be finite and non-zero, the offset finite");
    }
  }
}

}  // namespace

LivePipeline::LivePipeline(Config config, std::unique_ptr<SampleSource> source)
    : config_(std::move(config)), source_(std::move(source)) {
  if (!source_) {
    throw std::invalid_argument("live pipeline: no sample source given");
  }
  if (source_->state() != daq::TransportState::kClosed) {
    throw std::invalid_argument("live pipeline: source " + source_->device() +
                                " is already open; hand it over closed, the pipeline opens it");
  }
  check_conversion(config_.block, config_.conversion, "live pipeline");
  require_matching_noise(config_.block, config_.noise, "live pipeline");
  if (config_.queue_capacity < 1) {
    throw std::invalid_argument("live pipeline: queue_capacity = " +
                                std::to_string(config_.queue_capacity) + "; needs ≥ 1 slot");
  }
  if (config_.read_timeout < std::chrono::milliseconds{1} ||
      config_.read_timeout > std::chrono::milliseconds{10'000}) {
    throw std::invalid_argument("live pipeline: read_timeout = " +
                                std::to_string(config_.read_timeout.count()) +
                                " ms; use 1 ms … 10 s (it bounds how long stop() waits)");
  }
  if (config_.realtime_priority < 1 || config_.realtime_priority > 99) {
    throw std::invalid_argument("live pipeline: realtime_priority = " + std::to_string(config_.realtime_priority) +
                                "; SCHED_FIFO priorities are 1 … 99 (10 is modest)");
  }
  if (!(std::isfinite(config_.nominal_sample_period_s) && config_.nominal_sample_period_s > 0.0)) {
    throw std::invalid_argument("live pipeline: nominal_sample_period_s = " +
                                estimators::number_text(config_.nominal_sample_period_s) +
                                " s; needs a finite period > 0");
  }
  bank_ = std::make_unique<estimators::EstimatorBank>(config_.block, config_.noise, config_.bank);
  ring_ = std::make_unique<Ring>(config_.queue_capacity);
  counters_ = std::make_unique<AtomicLinkStats>();
  timing_ = std::make_unique<AtomicReaderTiming>();
  buffers_ = std::make_unique<SnapshotBuffer[]>(kSnapshotBuffers);
  const int n = config_.block.channel_count();
  for (int c = 0; c < n; ++c) {
    active_conversion_[static_cast<std::size_t>(c)] = config_.conversion[static_cast<std::size_t>(c)];
  }
  measurement_.y = VecN::Zero(n);
  measurement_.mask = config_.block.all_channels();
  work_.channel_count = n;
}

LivePipeline::~LivePipeline() { stop(); }

// ---------------------------------------------------------------------------------------------
// Lifecycle

daq::Error LivePipeline::start() {
  if (reader_.joinable() || processor_.joinable()) {
    return daq::make_error(daq::TransportError::kWrongState, 0, source_->device(),
                           "live pipeline already started", "call stop() first");
  }
  if (daq::Error e = source_->open(); !e.ok()) return e;
  if (daq::Error e = source_->start(); !e.ok()) {
    source_->close();
    return e;
  }
  {
    const std::lock_guard<std::mutex> lock(error_mutex_);
    error_.clear();
  }
  // Per run: an empty ring (stop() drained it; this also drops nothing it could have kept), the
  // stop flags down, no previous device time. Counters, calibration and snapshots are kept.
  ring_->reset();
  stop_requested_.store(false, std::memory_order_release);
  reader_done_.store(false, std::memory_order_release);
  callback_failed_ = false;
  back_pressure_ = source_->waits_for_room();
  have_previous_time_ = false;
  lag_meter_.reset();  // the board's clock may have restarted
  state_.store(PipelineState::kRunning, std::memory_order_release);
  processor_ = std::thread([this] { processing_loop(); });
  reader_ = std::thread([this] { reader_loop(); });
  return {};
}

void LivePipeline::stop() noexcept {
  if (!reader_.joinable() && !processor_.joinable()) return;
  stop_requested_.store(true, std::memory_order_release);
  // The reader returns from its current read within read_timeout; until then it may still push.
  if (reader_.joinable()) reader_.join();
  // Only now can nothing more arrive: the processing thread drains the ring and then returns.
  reader_done_.store(true, std::memory_order_release);
  ring_->ring_doorbell();
  if (processor_.joinable()) processor_.join();
  source_->stop();
  source_->close();
  if (state_.load(std::memory_order_acquire) == PipelineState::kRunning) {
    state_.store(PipelineState::kStopped, std::memory_order_release);
  }
}

std::string LivePipeline::error() const {
  const std::lock_guard<std::mutex> lock(error_mutex_);
  return error_;
}

void LivePipeline::fail(const std::string& message) {
  {
    const std::lock_guard<std::mutex> lock(error_mutex_);
    error_ = message;
  }
  state_.store(PipelineState::kFailed, std::memory_order_release);
}

void LivePipeline::report_callback_failure(const char* what) noexcept {
  callback_failed_ = true;
  try {
    fail(std::string("live pipeline: the on_snapshot callback threw (") + what +
         "); processing stopped, fix the consumer and restart the pipeline");
  } catch (...) {
    state_.store(PipelineState::kFailed, std::memory_order_release);
  }
}

// ---------------------------------------------------------------------------------------------
// Reader thread

LinkStats LivePipeline::store_reader_counters() noexcept {
  LinkStats c = source_->counters();
  c.queue_overflows = reader_counts_.queue_overflows;
  counters_->store(c, CountedBy::kReader);
  counters_->store(c, CountedBy::kSource);  // last: `frames` is stored last
  return c;
}

ReaderTiming LivePipeline::reader_timing() const noexcept { return timing_->load(); }

ReaderScheduling LivePipeline::schedule_reader() const noexcept {
  ReaderScheduling out;
  const pthread_t self = ::pthread_self();
  if (!config_.realtime_reader) {
    out.kind = ReaderPriority::kTurnedOff;
    const sched_param normal{};  // also when the starting thread was real-time: off means off
    (void)::pthread_setschedparam(self, SCHED_OTHER, &normal);
  } else {
    // Under RLIMIT_RTPRIO a process may ask for SCHED_FIFO up to the limit (limits.conf
    // `rtprio`); CAP_SYS_NICE (root) may ask for any. Ask for the configured priority, lowered to
    // a non-zero limit, and take what the kernel grants.
    rlimit limit{};
    int priority = config_.realtime_priority;
    if (::getrlimit(RLIMIT_RTPRIO, &limit) == 0 && limit.rlim_cur != RLIM_INFINITY && limit.rlim_cur > 0 &&
        limit.rlim_cur < static_cast<rlim_t>(priority)) {
      priority = static_cast<int>(limit.rlim_cur);
    }
    sched_param wanted{};
    wanted.sched_priority = priority;
    const int e = ::pthread_setschedparam(self, SCHED_FIFO, &wanted);
    if (e == 0) {
      out.kind = ReaderPriority::kRealtime;
    } else {
      out.kind = e == EPERM && limit.rlim_cur == 0 ? ReaderPriority::kNotPermitted : ReaderPriority::kRefused;
      out.error = e;
    }
  }
  // Report what the thread has, not what was asked for.
  int policy = SCHED_OTHER;
  sched_param got{};
  if (::pthread_getschedparam(self, &policy, &got) == 0) {
    out.policy = policy;
    out.priority = got.sched_priority;
  }
  return out;
}

void LivePipeline::reader_loop() noexcept {
  Ring& ring = *ring_;
  std::uint64_t& overflows = reader_counts_.queue_overflows;
  const bool wait_for_room = back_pressure_;
  ReaderTiming& timing = reader_timing_;
  if (wait_for_room) {
    timing.scheduling = ReaderScheduling{};
    timing.scheduling.kind = ReaderPriority::kNoDeadline;  // a file is never late: no lag either
  } else {
    timing.scheduling = schedule_reader();
  }
  timing_->store(timing);
  // The lag of the oldest set of this read (ns; −1: no set yet), and the largest lag of the
  // current and the previous window of ReaderLagMeter::kWindow_ns, which a loss is laid at.
  ReaderLagMeter& meter = lag_meter_;
  std::int64_t read_lag_ns = -1;
  std::uint64_t recent_max_us = 0;
  std::uint64_t previous_recent_max_us = 0;
  std::int64_t recent_end_ns = 0;
  std::uint64_t lost_before = 0;
  bool have_lost_before = false;
  auto sink = [&ring, &overflows, wait_for_room, &meter, &read_lag_ns](const daq::RawSample& s) {
    if (!wait_for_room) read_lag_ns = std::max(read_lag_ns, meter.add(s.host_time_ns, s.device_time_us));
    for (;;) {
      const std::uint32_t room = ring.room_bell.load(std::memory_order_acquire);
      if (ring.try_push(s)) {
        ring.ring_doorbell();
        return;
      }
      if (!wait_for_room) {
        ++overflows;  // published with the source's counters after this read
        return;
      }
      // A recording waits: the processing thread drains the ring until the reader has been
      // joined (stop() included) and rings room_bell when it is half empty, so this wait ends.
      ring.room_bell.wait(room, std::memory_order_acquire);
    }
  };
  while (!stop_requested_.load(std::memory_order_acquire)) {
    read_lag_ns = -1;
    const SourceStatus status = source_->read(config_.read_timeout, sink);
    const LinkStats c = store_reader_counters();
    if (!wait_for_room) {
      const std::int64_t now_ns = monotonic_now_ns();
      if (now_ns >= recent_end_ns) {
        previous_recent_max_us = recent_max_us;
        recent_max_us = 0;
        recent_end_ns = now_ns + ReaderLagMeter::kWindow_ns;
      }
      if (read_lag_ns >= 0) {
        timing.lag_us = static_cast<std::uint64_t>(read_lag_ns / 1000);
        timing.lag_max_us = std::max(timing.lag_max_us, timing.lag_us);
        recent_max_us = std::max(recent_max_us, timing.lag_us);
        if (timing.lag_us >= kReaderLateLag_us) ++timing.late_reads;
      }
      // Losses the reader can see (the processing thread's rejections are not about timing).
      const std::uint64_t lost = c.sets_missed + c.incomplete_sets + c.queue_overflows;
      if (have_lost_before && lost > lost_before) {
        timing.lag_at_loss_us = std::max({timing.lag_at_loss_us, recent_max_us, previous_recent_max_us});
      }
      lost_before = lost;
      have_lost_before = true;
      timing_->store(timing);
    }
    if (status == SourceStatus::kError) {
      // Per daq/docs/transports.md: do not spin on an error; report it and stop reading.
      try {
        fail(source_->last_error().message.empty()
                 ? source_->device() + ": the source failed without a reason; restart the pipeline"
                 : source_->last_error().message);
      } catch (...) {
        state_.store(PipelineState::kFailed, std::memory_order_release);
      }
      break;
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Processing thread

LinkStats LivePipeline::link_stats() const noexcept { return counters_->load(); }

std::string link_counters_text(const LinkStats& s) {
  std::string out;
  for (const LinkCounterField& f : kLinkCounterFields) {
    if (!out.empty()) out += f.qualifies_previous ? " (" : "  ";
    out += f.name;
    out += ' ';
    out += std::to_string(s.*f.member);
    if (f.qualifies_previous) out += ')';
  }
  return out;
}

void LivePipeline::request_mask(estimators::ChannelMask working) noexcept {
  requested_mask_.store(working.bits(), std::memory_order_release);
  mask_pending_.store(true, std::memory_order_release);
}

void LivePipeline::request_false_alarm_probability(double p_fa) noexcept {
  requested_p_fa_.store(p_fa, std::memory_order_release);
  p_fa_pending_.store(true, std::memory_order_release);
}

void LivePipeline::set_calibration(std::span<const NominalConversion> conversion) {
  check_conversion(config_.block, conversion, "live pipeline calibration");
  const std::lock_guard<std::mutex> lock(calibration_mutex_);
  pending_calibration_.assign(conversion.begin(), conversion.end());
  calibration_pending_.store(true, std::memory_order_release);
}

void LivePipeline::publish(PipelineSnapshot& s) noexcept {
  const int current = latest_index_.load(std::memory_order_seq_cst);
  for (int i = 0; i < kSnapshotBuffers; ++i) {
    SnapshotBuffer& b = buffers_[static_cast<std::size_t>(i)];
    if (i == current || b.readers.load(std::memory_order_seq_cst) != 0) continue;
    s.index = published_.load(std::memory_order_relaxed) + 1;
    s.publish_time_ns = monotonic_now_ns();
    b.snapshot = s;
    latest_index_.store(i, std::memory_order_seq_cst);
    published_.fetch_add(1, std::memory_order_release);
    return;
  }
  s.index = 0;
  s.publish_time_ns = monotonic_now_ns();
  ++processing_counts_.snapshots_skipped;
  counters_->store(processing_counts_, CountedBy::kProcessing);
}

bool LivePipeline::latest(PipelineSnapshot& out) const noexcept {
  for (;;) {
    const int i = latest_index_.load(std::memory_order_seq_cst);
    if (i < 0) return false;
    SnapshotBuffer& b = buffers_[static_cast<std::size_t>(i)];
    b.readers.fetch_add(1, std::memory_order_seq_cst);
    // Still the published buffer after marking it: the writer cannot pick it until we unmark.
    if (latest_index_.load(std::memory_order_seq_cst) == i) {
      out = b.snapshot;
      b.readers.fetch_sub(1, std::memory_order_release);
      return true;
    }
    b.readers.fetch_sub(1, std::memory_order_release);
  }
}

void LivePipeline::processing_loop() noexcept {
  Ring& ring = *ring_;
  daq::RawSample raw;
  for (;;) {
    const std::uint32_t bell = ring.doorbell.load(std::memory_order_acquire);
    if (!ring.try_pop(raw)) {
      if (!reader_done_.load(std::memory_order_acquire)) {
        // The reader may still push (stop() may be joining it): wait for a push or for stop()
        // to say the reader has gone. Both ring the bell after their write.
        ring.doorbell.wait(bell, std::memory_order_acquire);
        continue;
      }
      // The reader has been joined, so every push it made is visible now: drained when empty.
      if (!ring.try_pop(raw)) return;
    }
    if (back_pressure_ && ring.size() == ring.room_mark()) ring.ring_room_bell();
    if (callback_failed_) {  // processing has stopped; the set is still accounted for
      ++processing_counts_.sets_discarded;
      counters_->store(processing_counts_, CountedBy::kProcessing);
      continue;
    }
    process(raw);
  }
}

void LivePipeline::process(const daq::RawSample& raw) noexcept {
  const int n = config_.block.channel_count();
  if (mask_pending_.exchange(false, std::memory_order_acq_rel)) {
    const estimators::ChannelMask wanted(requested_mask_.load(std::memory_order_acquire));
    try {
      (void)bank_->set_mask(wanted & config_.block.all_channels());
    } catch (...) {
      // A mask the bank refuses changes nothing; the Session checked it before asking.
    }
  }
  if (p_fa_pending_.exchange(false, std::memory_order_acq_rel)) {
    try {
      bank_->set_false_alarm_probability(requested_p_fa_.load(std::memory_order_acquire));
    } catch (...) {
      // A probability the detector refuses changes nothing; the Session checked it before asking.
    }
  }
  if (calibration_pending_.load(std::memory_order_acquire)) {
    const std::lock_guard<std::mutex> lock(calibration_mutex_);
    for (int c = 0; c < n; ++c) {
      active_conversion_[static_cast<std::size_t>(c)] = pending_calibration_[static_cast<std::size_t>(c)];
    }
    calibration_pending_.store(false, std::memory_order_relaxed);
    calibration_version_.fetch_add(1, std::memory_order_release);
  }

  if (raw.channel_count != n) {
    ++processing_counts_.sets_rejected;
    counters_->store(processing_counts_, CountedBy::kProcessing);
    return;
  }
  for (int c = 0; c < n; ++c) {
    const double y = active_conversion_[static_cast<std::size_t>(c)].to_mps2(raw.counts[static_cast<std::size_t>(c)]);
    measurement_.y(c) = y;
    work_.y_mps2[static_cast<std::size_t>(c)] = y;
  }
  double dt_s = config_.nominal_sample_period_s;
  if (have_previous_time_ && raw.device_time_us > previous_device_time_us_) {
    dt_s = static_cast<double>(raw.device_time_us - previous_device_time_us_) * 1e-6;
  }
  have_previous_time_ = true;
  previous_device_time_us_ = raw.device_time_us;

  bank_->update(measurement_, dt_s, work_.bank);
  ++processing_counts_.sets_processed;
  counters_->store(processing_counts_, CountedBy::kProcessing);

  work_.raw = raw;
  work_.channel_count = n;
  work_.mask = work_.bank.mask;
  work_.dt_s = dt_s;
  work_.calibration_version = calibration_version_.load(std::memory_order_relaxed);
  work_.link = link_stats();
  work_.reader = timing_->load();
  publish(work_);
  if (config_.on_snapshot) {
    try {
      config_.on_snapshot(work_);
    } catch (const std::exception& e) {
      report_callback_failure(e.what());
    } catch (...) {
      report_callback_failure("unknown exception");
    }
  }
}

}  // namespace redlab::rig
