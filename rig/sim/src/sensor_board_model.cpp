#include "redlab/rig/sensor_board_model.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

namespace redlab::rig {
namespace {

/// derive_seed() stream of the board → unit seeds (part of the reproducibility contract).
constexpr std::uint64_t kStreamUnit = 16;

constexpr double kCentiPerUnit = 100.0;  // temperature_cC = °C · 100

std::int16_t centi_degrees(double temperature_degC) {
  const double c = std::round(temperature_degC * kCentiPerUnit);
  const double lo = static_cast<double>(std::numeric_limits<std::int16_t>::min());
  const double hi = static_cast<double>(std::numeric_limits<std::int16_t>::max());
  return static_cast<std::int16_t>(std::clamp(c, lo, hi));
}

}  // namespace

std::string_view to_string(SensorModel model) {
  switch (model) {
    case SensorModel::kAdxl203:
      return "ADXL-203";
    case SensorModel::kKx67:
      return "KX67-041";
  }
  return "unknown sensor model";
}

SensorBoardModel::SensorBoardModel(const estimators::Block& block, std::vector<SensorModel> models,
                                   const SensorBoardConfig& config)
    : config_(config), models_(std::move(models)), supply_V_(config.nominal_supply_V) {
  if (static_cast<int>(models_.size()) != block.sensor_count()) {
    throw std::invalid_argument("sensor board for block '" + block.name() + "': " +
                                std::to_string(models_.size()) + " sensor models given for " +
                                std::to_string(block.sensor_count()) +
                                " sensors; give one model per sensor");
  }
  if (!(std::isfinite(config.nominal_supply_V) && config.nominal_supply_V > 0.0)) {
    throw std::invalid_argument("sensor board: nominal_supply_V = " +
                                std::to_string(config.nominal_supply_V) + " V is not a positive voltage");
  }
  if (!(std::isfinite(config.supply_tolerance_rel) && config.supply_tolerance_rel >= 0.0)) {
    throw std::invalid_argument("sensor board: supply_tolerance_rel = " +
                                std::to_string(config.supply_tolerance_rel) + " must be ≥ 0");
  }
  const AccelUnitSpec adxl_spec = adxl203_unit_spec(config.adxl203);
  const AccelUnitSpec kx_spec = kx67_unit_spec(config.kx67);
  const Adc adxl_adc(config.adxl203.adc);
  const Adc kx_adc(config.kx67.adc);

  const int n = block.channel_count();
  std::vector<AccelChannelParams> params(static_cast<std::size_t>(n));
  std::vector<std::uint64_t> noise_seeds(static_cast<std::size_t>(n));
  std::vector<std::uint64_t> dropout_seeds(static_cast<std::size_t>(n));
  channel_sensor_.assign(static_cast<std::size_t>(n), -1);
  sensor_channels_.resize(models_.size());

  for (int s = 0; s < block.sensor_count(); ++s) {
    const estimators::Sensor& sensor = block.sensor(s);
    const SensorModel model = models_[static_cast<std::size_t>(s)];
    if (model == SensorModel::kKx67 && sensor.channels.size() != 1) {
      throw std::invalid_argument("sensor board for block '" + block.name() + "': sensor " +
                                  sensor.name + " has " + std::to_string(sensor.channels.size()) +
                                  " axes but a KX67-041 has one; use an ADXL-203 there");
    }
    std::vector<Vec3> axes;
    for (const int c : sensor.channels) {
      axes.push_back(block.axis_inB(c));
    }
    const std::uint64_t useed = unit_seed(s);
    const std::vector<AccelChannelParams> drawn =
        draw_unit(model == SensorModel::kAdxl203 ? adxl_spec : kx_spec, axes, useed);
    for (std::size_t k = 0; k < sensor.channels.size(); ++k) {
      const auto c = static_cast<std::size_t>(sensor.channels[k]);
      params[c] = drawn[k];
      noise_seeds[c] = channel_noise_seed(useed, static_cast<int>(k));
      dropout_seeds[c] = channel_dropout_seed(useed, static_cast<int>(k));
      channel_sensor_[c] = s;
    }
    sensor_channels_[static_cast<std::size_t>(s)] = sensor.channels;
  }

  channels_.reserve(static_cast<std::size_t>(n));
  adcs_.reserve(static_cast<std::size_t>(n));
  conversions_.reserve(static_cast<std::size_t>(n));
  for (int c = 0; c < n; ++c) {
    const auto i = static_cast<std::size_t>(c);
    channels_.emplace_back(params[i], noise_seeds[i], dropout_seeds[i]);
    const bool adxl = model_of_channel(c) == SensorModel::kAdxl203;
    adcs_.push_back(adxl ? adxl_adc : kx_adc);
    conversions_.push_back(rig::nominal_conversion(adxl ? adxl_spec : kx_spec, adcs_.back(),
                                                  config.nominal_supply_V));
  }
}

SensorModel SensorBoardModel::model_of_channel(int channel) const {
  return models_[static_cast<std::size_t>(channel_sensor_[static_cast<std::size_t>(channel)])];
}

std::uint64_t SensorBoardModel::unit_seed(int sensor) const {
  return derive_seed(config_.seed, kStreamUnit, static_cast<std::uint64_t>(sensor));
}

SampleStatus SensorBoardModel::set_supply_V(double supply_V) {
  if (!(std::isfinite(supply_V) && supply_V > 0.0)) {
    return SampleStatus::kBadInput;
  }
  supply_V_ = supply_V;
  return SampleStatus::kOk;
}

bool SensorBoardModel::supply_ok() const {
  return std::abs(supply_V_ - config_.nominal_supply_V) <=
         config_.supply_tolerance_rel * config_.nominal_supply_V;
}

SampleStatus SensorBoardModel::sample(const Vec3& f_inB_mps2, double temperature_degC,
                                      double dt_s, daq::RawSample& out) {
  if (!(dt_s > 0.0) || !std::isfinite(dt_s) || !f_inB_mps2.allFinite() ||
      !std::isfinite(temperature_degC)) {
    return SampleStatus::kBadInput;
  }
  std::uint16_t status = daq::status_bit::kTemperatureValid;
  if (supply_ok()) {
    status |= daq::status_bit::kSupplyOk;
  }
  bool saturated = false;
  bool faulted = false;
  const int n = channel_count();
  for (int c = 0; c < n; ++c) {
    const auto i = static_cast<std::size_t>(c);
    AccelChannel& ch = channels_[i];
    const ChannelOutput o = ch.step(f_inB_mps2, temperature_degC, supply_V_, dt_s);
    const AdcReading r = adcs_[i].convert(o.output_V, supply_V_);
    out.counts[i] = r.counts;
    saturated = saturated || o.saturated || r.clipped;
    faulted = faulted || ch.faults().any_active();
  }
  for (std::size_t i = static_cast<std::size_t>(n); i < out.counts.size(); ++i) {
    out.counts[i] = 0;
  }
  if (saturated) {
    status |= daq::status_bit::kSaturated;
  }
  if (faulted) {
    status |= daq::status_bit::kFaultInjected;
  }
  out.channel_count = static_cast<std::uint8_t>(n);
  out.status = status;
  out.temperature_cC = centi_degrees(temperature_degC);
  return SampleStatus::kOk;
}

FaultStatus SensorBoardModel::inject_fault(int channel, const Fault& fault) {
  if (!valid_channel(channel)) {
    return FaultStatus::kNoChannel;
  }
  return channels_[static_cast<std::size_t>(channel)].inject(fault);
}

FaultStatus SensorBoardModel::clear_fault(int channel, FaultKind kind) {
  if (!valid_channel(channel)) {
    return FaultStatus::kNoChannel;
  }
  channels_[static_cast<std::size_t>(channel)].clear_fault(kind);
  return FaultStatus::kOk;
}

FaultStatus SensorBoardModel::clear_faults(int channel) {
  if (!valid_channel(channel)) {
    return FaultStatus::kNoChannel;
  }
  channels_[static_cast<std::size_t>(channel)].clear_faults();
  return FaultStatus::kOk;
}

FaultStatus SensorBoardModel::inject_sensor_fault(int sensor, const Fault& fault) {
  if (sensor < 0 || sensor >= sensor_count()) {
    return FaultStatus::kNoChannel;
  }
  if (!ChannelFaults::valid(fault)) {
    return FaultStatus::kBadValue;
  }
  for (const int c : sensor_channels_[static_cast<std::size_t>(sensor)]) {
    channels_[static_cast<std::size_t>(c)].inject(fault);
  }
  return FaultStatus::kOk;
}

void SensorBoardModel::clear_all_faults() {
  for (AccelChannel& ch : channels_) {
    ch.clear_faults();
  }
}

bool SensorBoardModel::any_fault_active() const {
  return std::any_of(channels_.begin(), channels_.end(),
                     [](const AccelChannel& ch) { return ch.faults().any_active(); });
}

SensorBoardConfig without_unit_spread(SensorBoardConfig config) {
  Adxl203Config& a = config.adxl203;
  a.sensitivity_limit_rel = 0.0;
  a.zero_g_offset_limit_g = 0.0;
  a.filter_resistor_limit_rel = 0.0;
  a.misalignment_rms_rad = 0.0;
  a.cross_axis_rms = 0.0;
  a.offset_tc_mean_g_per_degC = 0.0;
  a.offset_tc_rms_g_per_degC = 0.0;
  a.sensitivity_tc_mean_per_degC = 0.0;
  a.sensitivity_tc_rms_per_degC = 0.0;
  Kx67Config& k = config.kx67;
  k.scale_factor_limit_rel = 0.0;
  k.bias_limit_g = 0.0;
  k.misalignment_rms_rad = 0.0;
  k.cross_axis_rms = 0.0;
  k.bias_tc_rms_g_per_degC = 0.0;
  k.scale_factor_tc_rms_per_degC = 0.0;
  return config;
}

}  // namespace redlab::rig
