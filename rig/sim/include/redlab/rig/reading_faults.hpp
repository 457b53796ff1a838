#pragma once
/// Software faults on a real board's readings: the fault kinds of the simulated rig
/// (sensor_faults.hpp: the same command words, values and units) applied to the ADC counts a
/// board sent, channel by channel, after the fact. This is what lets `redlab run --rig FILE`
/// take `fault`, `clear` and `noise`, so that Lab 2 runs on hardware too.
///
/// What each kind does to a channel's counts c (conv: the channel's count ↔ m/s² conversion,
/// the session's nominal or calibrated one; s = conv.to_mps2(c), in m/s²):
///   scale FACTOR        s ← FACTOR · s
///   bias-step M/S2      s ← s + M/S2
///   bias-ramp RATE      s ← s + RATE · t, t the time since injection (s), counted in sample steps:
///                       the board's clock between two sets (device_time_us), or the nominal
///                       period when the clock does not advance by 0 … 1 s
///   noise FACTOR        s ← s + σ·√(FACTOR² − 1)·z, z ~ N(0,1) and σ the channel's own noise
///                       (ReadingChannel::noise_rms_mps2), so the total noise is FACTOR·σ.
///                       Software cannot remove the board's own noise: FACTOR ≥ 1 (the simulator
///                       also takes FACTOR < 1). The added noise is white; the simulator's passes
///                       its sensor's output filter.
///   then c ← round(conv⁻¹(s)), clamped to the ADC's codes (kSaturated if clamped), only when
///   one of the above acts (otherwise c is passed on exactly); then the faults that replace the
///   value, in the simulator's precedence (fault_effects.hpp):
///   dead-zero / dead-rail  c ← the code at 0 V / at the sensor's high rail
///   stuck                  c ← the counts delivered last before the injection
///   dropout P              with probability P per sample: c ← the code at 0 V (the default
///                          reading) or the last delivered counts
/// A combined sensor noise factor is its own `fault S noise F` times the board-wide
/// `noise FACTOR` (fault_effects.hpp). Every set while any fault is active, or the board-wide
/// factor is not 1, gets the kFaultInjected status bit, as the simulated board sets it.
///
/// Differences from the simulator, all from acting after the board's ADC: a bias or scale acts
/// at once (the simulator's passes the sensor's output filter, τ = 3.2 ms for the ADXL-203), a
/// scale multiplies the reading with its noise and offset error, not the acceleration alone.
///
/// Determinism: the seed fixes each channel's noise and dropout streams; the noise stream draws
/// one number per channel per set whatever the faults (as the simulator's does), the dropout
/// stream one per set only while a dropout acts (draw_replacement). The same sets with the
/// same plan changes at the same sets give the same counts.
///
/// Threads: a ReadingFaultPlan is a plain value (trivially copyable, fixed size) built on the
/// thread that takes commands and published whole to the thread that reads the sets (the
/// runtime's FaultedSampleSource does that lock-free); ReadingFaults belongs to the reading
/// thread. apply() and follow() never allocate or throw.

#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <type_traits>
#include <vector>

#include "redlab/daq/raw_sample.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/sensor_board_model.hpp"
#include "redlab/rig/sensor_faults.hpp"
#include "redlab/rig/sim_rng.hpp"

namespace redlab::rig {

/// What a software fault needs to know about one channel of the board.
struct ReadingChannel {
  /// counts ↔ m/s² (the session's conversion): turns fault sizes in m/s² into counts.
  NominalConversion conversion{};
  /// The channel's own noise, rms per sample (m/s²): the σ a noise factor multiplies.
  double noise_rms_mps2{0.0};
  /// The ADC code at 0 V (dead-zero, and what a lost sample reads by default) (counts).
  std::int32_t zero_volts_counts{0};
  /// The code at the sensor's high rail (dead-rail) (counts); none when the sensor model is not
  /// known, and dead-rail is then refused.
  std::optional<std::int32_t> high_rail_counts;
  /// The ADC's lowest and highest codes (counts): faulted readings are clamped into them.
  std::int32_t min_code{INT32_MIN};
  std::int32_t max_code{INT32_MAX};
};

/// The channels of a board carrying `models` (one per Block sensor), read with `conversion`
/// and `noise` (the session's, one entry per block channel): the 0 V and high-rail codes and the
/// ADC's range from each sensor model's nominal output stage and ADC at the nominal supply (the
/// simulated board's figures, `config`), σ_i = √R_ii. Throws std::invalid_argument naming the
/// count that does not match the block (models, conversions, noise), or a KX67 on a dual-axis
/// sensor.
std::vector<ReadingChannel> reading_channels(const estimators::Block& block, std::span<const SensorModel> models,
                                             std::span<const NominalConversion> conversion,
                                             const estimators::ChannelNoise& noise,
                                             const SensorBoardConfig& config = {});
/// The same without sensor models: the 0 V code is 0, the ADC's range and the high rail are not
/// known (no clamping, dead-rail refused). Throws std::invalid_argument when the counts differ.
std::vector<ReadingChannel> reading_channels(std::span<const NominalConversion> conversion,
                                             const estimators::ChannelNoise& noise);

/// Why a software fault is refused, when ReadingFaultPlan's calls return kBadValue and the
/// cause is specific to faults on readings (or nullptr when ChannelFaults::valid refuses it):
/// "a software fault adds noise to the board's readings and cannot take its own away: give a
/// FACTOR ≥ 1", "dead-rail needs the sensor model of the channel (…)".
const char* reading_fault_refusal(const Fault& fault, const ReadingChannel& channel);

/// Every software fault in force on a board, as one value. Fixed size and trivially copyable.
/// The editing calls validate like the simulator does (ChannelFaults::valid) and also refuse
/// what software cannot do (reading_fault_refusal); a refusal changes nothing.
struct ReadingFaultPlan {
  int channel_count{0};
  /// Per channel: the active faults with their parameters; kNoiseIncrease is the sensor's own
  /// noise factor.
  std::array<ChannelFaults, daq::kMaxBoardChannels> channels{};
  /// Per channel and kind: how many times it was injected. A change tells ReadingFaults to start
  /// that fault afresh (a stuck channel takes its value anew, a ramp restarts from 0), as a
  /// repeated injection does in the simulator.
  std::array<std::array<std::uint32_t, kFaultKindCount>, daq::kMaxBoardChannels> injections{};
  /// Board-wide noise factor (`noise FACTOR`, ≥ 1; 1 = nominal).
  double noise_factor{1.0};

  FaultStatus inject(int channel, const Fault& fault, std::span<const ReadingChannel> board);
  FaultStatus clear(int channel);
  void clear_all();
  /// kBadValue unless finite and ≥ 1.
  FaultStatus set_noise_factor(double factor);
  /// True while any fault acts: a channel fault, or a board-wide factor ≠ 1.
  [[nodiscard]] bool any_active() const;
};
static_assert(std::is_trivially_copyable_v<ReadingFaultPlan>);

/// The transforms of one board's readings, following a plan (reading thread only).
class ReadingFaults {
 public:
  /// `channels`: one per board channel (1 … daq::kMaxBoardChannels); `seed` fixes the noise and
  /// dropout streams; `nominal_period_s` (> 0) is a ramp's step when the board's clock does not
  /// advance. Throws std::invalid_argument naming the channel and the field (a zero or
  /// non-finite scale, a negative or non-finite noise, min_code > max_code).
  ReadingFaults(std::vector<ReadingChannel> channels, std::uint64_t seed, double nominal_period_s);

  [[nodiscard]] int channel_count() const noexcept { return static_cast<int>(channels_.size()); }
  [[nodiscard]] const std::vector<ReadingChannel>& channels() const noexcept { return channels_; }
  /// The plan in force.
  [[nodiscard]] const ReadingFaultPlan& plan() const noexcept { return plan_; }

  /// Puts `plan` in force from the next set: kinds injected since the last plan start afresh,
  /// cleared kinds stop (a ramp's clock is reset).
  void follow(const ReadingFaultPlan& plan) noexcept;
  /// Applies the plan to one set, in place (see the header comment). Channels beyond
  /// channel_count() are passed on unchanged.
  void apply(daq::RawSample& set) noexcept;

 private:
  struct ChannelState {
    SimRng noise_rng;
    SimRng dropout_rng;
    std::int32_t last_counts{0};  ///< counts delivered last (after faults)
    bool have_last{false};
    std::int32_t stuck_counts{0};
    bool take_stuck{false};       ///< a stuck fault was injected: take its value at the next set
    double ramp_elapsed_s{0.0};
  };
  double step_s(const daq::RawSample& set) noexcept;

  std::vector<ReadingChannel> channels_;
  std::vector<ChannelState> state_;
  ReadingFaultPlan plan_{};
  double nominal_period_s_;
  bool have_time_{false};
  std::uint64_t last_device_time_us_{0};
};

}  // namespace redlab::rig
