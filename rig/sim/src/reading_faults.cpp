#include "redlab/rig/reading_faults.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/adxl203.hpp"
#include "redlab/rig/fault_effects.hpp"
#include "redlab/rig/kx67.hpp"

namespace redlab::rig {
namespace {

/// derive_seed() streams of a board's software faults, per channel (part of the reproducibility
/// contract: changing them changes every faulted recording made from a seed).
constexpr std::uint64_t kReadingStreamNoise = 1;
constexpr std::uint64_t kReadingStreamDropout = 2;

/// Counts of a specific force on a channel: the inverse of NominalConversion::to_mps2,
/// counts = offset + (s + β·s²) / scale, rounded to the nearest code and clamped to the ADC's
/// range; `clamped` tells whether it was.
std::int32_t reading_counts(const ReadingChannel& ch, double s_mps2, bool& clamped) {
  const NominalConversion& k = ch.conversion;
  const double x = k.offset_counts + (s_mps2 + k.quadratic_per_mps2 * s_mps2 * s_mps2) / k.scale_mps2_per_count;
  const double lo = static_cast<double>(ch.min_code);
  const double hi = static_cast<double>(ch.max_code);
  const double r = std::isfinite(x) ? std::round(x) : (x > 0.0 ? hi : lo);
  clamped = r < lo || r > hi;
  return static_cast<std::int32_t>(std::clamp(r, lo, hi));
}

void require_same_count(std::size_t n, std::size_t channels, const char* what) {
  if (n != channels) {
    throw std::invalid_argument("software faults: " + std::to_string(n) + " " + what + " for " +
                                std::to_string(channels) + " channels; give one per channel");
  }
}

}  // namespace

std::vector<ReadingChannel> reading_channels(std::span<const NominalConversion> conversion,
                                             const estimators::ChannelNoise& noise) {
  require_same_count(static_cast<std::size_t>(noise.channel_count()), conversion.size(), "noise entries");
  std::vector<ReadingChannel> out(conversion.size());
  for (std::size_t i = 0; i < out.size(); ++i) {
    out[i].conversion = conversion[i];
    const auto c = static_cast<Eigen::Index>(i);
    out[i].noise_rms_mps2 = std::sqrt(noise.R()(c, c));
  }
  return out;
}

std::vector<ReadingChannel> reading_channels(const estimators::Block& block, std::span<const SensorModel> models,
                                             std::span<const NominalConversion> conversion,
                                             const estimators::ChannelNoise& noise,
                                             const SensorBoardConfig& config) {
  const auto n = static_cast<std::size_t>(block.channel_count());
  require_same_count(conversion.size(), n, "conversions");
  if (models.size() != static_cast<std::size_t>(block.sensor_count())) {
    throw std::invalid_argument("software faults: " + std::to_string(models.size()) + " sensor models for the " +
                                std::to_string(block.sensor_count()) + " sensors of block '" + block.name() +
                                "'; give one per sensor");
  }
  std::vector<ReadingChannel> out = reading_channels(conversion, noise);
  const AccelUnitSpec adxl_spec = adxl203_unit_spec(config.adxl203);
  const AccelUnitSpec kx_spec = kx67_unit_spec(config.kx67);
  const Adc adxl_adc(config.adxl203.adc);
  const Adc kx_adc(config.kx67.adc);
  const double supply_V = config.nominal_supply_V;
  for (int s = 0; s < block.sensor_count(); ++s) {
    const estimators::Sensor& sensor = block.sensor(s);
    const bool kx = models[static_cast<std::size_t>(s)] == SensorModel::kKx67;
    if (kx && sensor.channels.size() != 1) {
      throw std::invalid_argument("software faults: sensor " + sensor.name + " has " +
                                  std::to_string(sensor.channels.size()) + " axes but a KX67-041 has one");
    }
    const AccelUnitSpec& spec = kx ? kx_spec : adxl_spec;
    const Adc& adc = kx ? kx_adc : adxl_adc;
    for (const int c : sensor.channels) {
      // The simulated channel's own output stage, at the nominal supply: its rails are the ones
      // a dead-rail fault of the simulator reads.
      const AccelChannel model(nominal_channel(spec, block.axis_inB(c)), 0, 0);
      ReadingChannel& ch = out[static_cast<std::size_t>(c)];
      ch.zero_volts_counts = adc.convert(0.0, supply_V).counts;
      ch.high_rail_counts = adc.convert(model.rail_high_V(supply_V), supply_V).counts;
      ch.min_code = adc.min_code();
      ch.max_code = adc.max_code();
    }
  }
  return out;
}

const char* reading_fault_refusal(const Fault& fault, const ReadingChannel& channel) {
  if (fault.kind == FaultKind::kNoiseIncrease && std::isfinite(fault.value) && fault.value < 1.0) {
    return "a software fault adds noise to the board's readings and cannot take the board's own away: give a "
           "FACTOR >= 1";
  }
  if (fault.kind == FaultKind::kDead && fault.dead_level == DeadLevel::kHighRail && !channel.high_rail_counts) {
    return "dead-rail needs the channel's sensor model (its high rail is not known): use dead-zero";
  }
  return nullptr;
}

FaultStatus ReadingFaultPlan::inject(int channel, const Fault& fault, std::span<const ReadingChannel> board) {
  if (channel < 0 || channel >= channel_count || static_cast<std::size_t>(channel) >= board.size()) {
    return FaultStatus::kNoChannel;
  }
  const auto c = static_cast<std::size_t>(channel);
  if (!ChannelFaults::valid(fault) || reading_fault_refusal(fault, board[c]) != nullptr) {
    return FaultStatus::kBadValue;
  }
  const FaultStatus status = channels[c].inject(fault);
  if (status == FaultStatus::kOk) ++injections[c][static_cast<std::size_t>(fault.kind)];
  return status;
}

FaultStatus ReadingFaultPlan::clear(int channel) {
  if (channel < 0 || channel >= channel_count) return FaultStatus::kNoChannel;
  channels[static_cast<std::size_t>(channel)].clear_all();
  return FaultStatus::kOk;
}

void ReadingFaultPlan::clear_all() {
  for (ChannelFaults& f : channels) f.clear_all();
}

FaultStatus ReadingFaultPlan::set_noise_factor(double factor) {
  if (!(std::isfinite(factor) && factor >= 1.0)) return FaultStatus::kBadValue;
  noise_factor = factor;
  return FaultStatus::kOk;
}

bool ReadingFaultPlan::any_active() const {
  if (noise_factor != 1.0) return true;
  for (int c = 0; c < channel_count; ++c) {
    if (channels[static_cast<std::size_t>(c)].any_active()) return true;
  }
  return false;
}

ReadingFaults::ReadingFaults(std::vector<ReadingChannel> channels, std::uint64_t seed, double nominal_period_s)
    : channels_(std::move(channels)), nominal_period_s_(nominal_period_s) {
  if (channels_.empty() || channels_.size() > static_cast<std::size_t>(daq::kMaxBoardChannels)) {
    throw std::invalid_argument("software faults: " + std::to_string(channels_.size()) + " channels; a board has 1 … " +
                                std::to_string(daq::kMaxBoardChannels));
  }
  if (!(std::isfinite(nominal_period_s) && nominal_period_s > 0.0)) {
    throw std::invalid_argument("software faults: nominal period " + estimators::number_text(nominal_period_s) +
                                " s is not a positive time");
  }
  for (std::size_t i = 0; i < channels_.size(); ++i) {
    const ReadingChannel& ch = channels_[i];
    const std::string where = "software faults: channel " + std::to_string(i) + ": ";
    if (!(std::isfinite(ch.conversion.scale_mps2_per_count) && ch.conversion.scale_mps2_per_count != 0.0) ||
        !std::isfinite(ch.conversion.offset_counts) || !std::isfinite(ch.conversion.quadratic_per_mps2)) {
      throw std::invalid_argument(where + "conversion scale " + estimators::number_text(ch.conversion.scale_mps2_per_count) +
                                  " m/s² per count (offset " + estimators::number_text(ch.conversion.offset_counts) +
                                  ") is not a usable conversion");
    }
    if (!(std::isfinite(ch.noise_rms_mps2) && ch.noise_rms_mps2 >= 0.0)) {
      throw std::invalid_argument(where + "noise_rms_mps2 = " + estimators::number_text(ch.noise_rms_mps2) +
                                  " must be finite and >= 0");
    }
    if (ch.min_code > ch.max_code) {
      throw std::invalid_argument(where + "min_code " + std::to_string(ch.min_code) + " is above max_code " +
                                  std::to_string(ch.max_code));
    }
  }
  state_.reserve(channels_.size());
  for (std::size_t i = 0; i < channels_.size(); ++i) {
    state_.push_back(ChannelState{SimRng(derive_seed(seed, kReadingStreamNoise, i)),
                                  SimRng(derive_seed(seed, kReadingStreamDropout, i))});
  }
  plan_.channel_count = channel_count();
}

void ReadingFaults::follow(const ReadingFaultPlan& plan) noexcept {
  for (int c = 0; c < channel_count(); ++c) {
    const auto i = static_cast<std::size_t>(c);
    ChannelState& st = state_[i];
    const ChannelFaults& now = plan.channels[i];
    const ChannelFaults& before = plan_.channels[i];
    const auto stuck = static_cast<std::size_t>(FaultKind::kStuck);
    const auto ramp = static_cast<std::size_t>(FaultKind::kBiasRamp);
    if (now.active(FaultKind::kStuck) && (!before.active(FaultKind::kStuck) ||
                                          plan.injections[i][stuck] != plan_.injections[i][stuck])) {
      st.take_stuck = true;
    }
    if (!now.active(FaultKind::kBiasRamp) || plan.injections[i][ramp] != plan_.injections[i][ramp]) {
      st.ramp_elapsed_s = 0.0;
    }
  }
  plan_ = plan;
  plan_.channel_count = channel_count();
}

double ReadingFaults::step_s(const daq::RawSample& set) noexcept {
  double dt_s = nominal_period_s_;
  if (have_time_ && set.device_time_us > last_device_time_us_) {
    const double d = static_cast<double>(set.device_time_us - last_device_time_us_) * 1e-6;
    if (d <= 1.0) dt_s = d;
  }
  have_time_ = true;
  last_device_time_us_ = set.device_time_us;
  return dt_s;
}

void ReadingFaults::apply(daq::RawSample& set) noexcept {
  const double dt_s = step_s(set);
  const int n = std::min(channel_count(), static_cast<int>(set.channel_count));
  const bool any = plan_.any_active();
  bool saturated = false;
  for (int c = 0; c < n; ++c) {
    const auto i = static_cast<std::size_t>(c);
    const ReadingChannel& ch = channels_[i];
    const ChannelFaults& f = plan_.channels[i];
    ChannelState& st = state_[i];
    const double z = st.noise_rng.normal();  // drawn every set, whatever the faults
    std::int32_t counts = set.counts[i];

    // Faults that change the reading, in m/s², then back to counts.
    const double own = f.active(FaultKind::kNoiseIncrease) ? f.fault(FaultKind::kNoiseIncrease).value : -1.0;
    const double noise = combined_noise_factor(own, plan_.noise_factor);
    const bool ramp = f.active(FaultKind::kBiasRamp);
    if (f.active(FaultKind::kScaleChange) || f.active(FaultKind::kBiasStep) || ramp || noise > 1.0) {
      double s = ch.conversion.to_mps2(counts);
      if (f.active(FaultKind::kScaleChange)) s *= f.fault(FaultKind::kScaleChange).value;
      if (f.active(FaultKind::kBiasStep)) s += f.fault(FaultKind::kBiasStep).value;
      if (ramp) s += advance_ramp_mps2(f, st.ramp_elapsed_s, dt_s);
      if (noise > 1.0) s += ch.noise_rms_mps2 * std::sqrt(noise * noise - 1.0) * z;
      bool clamped = false;
      counts = reading_counts(ch, s, clamped);
      saturated = saturated || clamped;
    }

    // Faults that replace it (precedence and draws shared with the simulator).
    if (st.take_stuck) {
      st.stuck_counts = st.have_last ? st.last_counts : counts;
      st.take_stuck = false;
    }
    switch (draw_replacement(f, st.dropout_rng)) {
      case FaultReplacement::kDead:
        // A plan refuses dead-rail without a known rail (reading_fault_refusal); the ADC's top
        // code stands in for one that was not checked.
        counts = f.fault(FaultKind::kDead).dead_level == DeadLevel::kZeroVolts ? ch.zero_volts_counts
                                                                               : ch.high_rail_counts.value_or(ch.max_code);
        saturated = true;  // at 0 V or at the rail: beyond the output's swing, as the simulator reports it
        break;
      case FaultReplacement::kStuck:
        counts = st.stuck_counts;
        break;
      case FaultReplacement::kDropout:
        if (f.fault(FaultKind::kDropout).dropout_reading == DropoutReading::kZeroVolts || !st.have_last) {
          counts = ch.zero_volts_counts;
          saturated = true;
        } else {
          counts = st.last_counts;
        }
        break;
      case FaultReplacement::kNone:
        break;
    }
    set.counts[i] = counts;
    st.last_counts = counts;
    st.have_last = true;
  }
  if (any) set.status |= daq::status_bit::kFaultInjected;
  if (saturated) set.status |= daq::status_bit::kSaturated;
}

}  // namespace redlab::rig
