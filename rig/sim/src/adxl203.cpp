#include "redlab/rig/adxl203.hpp"

#include <stdexcept>
#include <string>

#include "config_checks.hpp"

namespace redlab::rig {
namespace {
constexpr std::string_view kModel = "ADXL-203";
}  // namespace

double adxl203_bandwidth_Hz(double filter_capacitor_F) {
  return kAdxl203FilterConstant_HzF / filter_capacitor_F;
}

AccelUnitSpec adxl203_unit_spec(const Adxl203Config& c) {
  using detail::require_finite;
  using detail::require_non_negative;
  using detail::require_positive;
  require_positive(kModel, "sensitivity_V_per_g_at_5V", c.sensitivity_V_per_g_at_5V);
  require_non_negative(kModel, "sensitivity_limit_rel", c.sensitivity_limit_rel);
  require_non_negative(kModel, "zero_g_offset_limit_g", c.zero_g_offset_limit_g);
  require_positive(kModel, "range_g", c.range_g);
  require_non_negative(kModel, "noise_density_g_rtHz", c.noise_density_g_rtHz);
  require_positive(kModel, "filter_capacitor_F", c.filter_capacitor_F);
  if (c.filter_capacitor_F < kAdxl203MinFilterCapacitor_F) {
    throw std::invalid_argument(
        "ADXL-203 configuration: filter_capacitor_F = " + std::to_string(c.filter_capacitor_F * 1e12) +
        " pF is below the 2000 pF the part requires (bandwidth at most 2.5 kHz)");
  }
  require_non_negative(kModel, "filter_resistor_limit_rel", c.filter_resistor_limit_rel);
  if (c.filter_resistor_limit_rel >= 1.0) {
    throw std::invalid_argument("ADXL-203 configuration: filter_resistor_limit_rel = " +
                                std::to_string(c.filter_resistor_limit_rel) + " must be below 1");
  }
  require_non_negative(kModel, "misalignment_rms_rad", c.misalignment_rms_rad);
  require_non_negative(kModel, "cross_axis_rms", c.cross_axis_rms);
  require_finite(kModel, "offset_tc_mean_g_per_degC", c.offset_tc_mean_g_per_degC);
  require_non_negative(kModel, "offset_tc_rms_g_per_degC", c.offset_tc_rms_g_per_degC);
  require_finite(kModel, "sensitivity_tc_mean_per_degC", c.sensitivity_tc_mean_per_degC);
  require_non_negative(kModel, "sensitivity_tc_rms_per_degC", c.sensitivity_tc_rms_per_degC);
  require_non_negative(kModel, "output_swing_low_V", c.output_swing_low_V);
  require_non_negative(kModel, "output_swing_headroom_V", c.output_swing_headroom_V);
  require_finite(kModel, "reference_temperature_degC", c.reference_temperature_degC);

  AccelUnitSpec s;
  s.sensitivity_V_per_g = c.sensitivity_V_per_g_at_5V;
  s.reference_supply_V = kAdxl203ReferenceSupply_V;
  s.ratiometric = true;
  s.noise_fixed_in_volts = true;
  s.zero_g_V = 0.5 * kAdxl203ReferenceSupply_V;
  s.range_g = c.range_g;
  s.noise_density_g_rtHz = c.noise_density_g_rtHz;
  s.f3dB_Hz = adxl203_bandwidth_Hz(c.filter_capacitor_F);
  s.rail_low_V = c.output_swing_low_V;
  s.rail_high_V = kAdxl203ReferenceSupply_V - c.output_swing_headroom_V;
  s.reference_temperature_degC = c.reference_temperature_degC;
  s.offset_tc_mean_g_per_degC = c.offset_tc_mean_g_per_degC;
  s.sensitivity_tc_mean_per_degC = c.sensitivity_tc_mean_per_degC;
  s.sensitivity_limit_rel = c.sensitivity_limit_rel;
  s.offset_limit_g = c.zero_g_offset_limit_g;
  s.bandwidth_limit_rel = c.filter_resistor_limit_rel;
  s.misalignment_rms_rad = c.misalignment_rms_rad;
  s.cross_axis_rms = c.cross_axis_rms;
  s.offset_tc_rms_g_per_degC = c.offset_tc_rms_g_per_degC;
  s.sensitivity_tc_rms_per_degC = c.sensitivity_tc_rms_per_degC;
  return s;
}

std::vector<AccelChannelParams> draw_adxl203(const Adxl203Config& config,
                                             std::span<const Vec3> axes_inB,
                                             std::uint64_t unit_seed) {
  return draw_unit(adxl203_unit_spec(config), axes_inB, unit_seed);
}

}  // namespace redlab::rig
