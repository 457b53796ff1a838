#include "redlab/rig/kx67.hpp"

#include <span>

#include "config_checks.hpp"

namespace redlab::rig {
namespace {
constexpr std::string_view kKx67Model = "KX67-041";
}  // namespace

AccelUnitSpec kx67_unit_spec(const Kx67Config& c) {
  using detail::require_finite;
  using detail::require_non_negative;
  using detail::require_positive;
  require_positive(kKx67Model, "scale_factor_A_per_g", c.scale_factor_A_per_g);
  require_positive(kKx67Model, "sense_resistor_ohm", c.sense_resistor_ohm);
  require_non_negative(kKx67Model, "scale_factor_limit_rel", c.scale_factor_limit_rel);
  require_non_negative(kKx67Model, "bias_limit_g", c.bias_limit_g);
  require_positive(kKx67Model, "range_g", c.range_g);
  require_non_negative(kKx67Model, "noise_density_g_rtHz", c.noise_density_g_rtHz);
  require_positive(kKx67Model, "bandwidth_Hz", c.bandwidth_Hz);
  require_non_negative(kKx67Model, "misalignment_rms_rad", c.misalignment_rms_rad);
  require_non_negative(kKx67Model, "cross_axis_rms", c.cross_axis_rms);
  require_finite(kKx67Model, "bias_tc_mean_g_per_degC", c.bias_tc_mean_g_per_degC);
  require_non_negative(kKx67Model, "bias_tc_rms_g_per_degC", c.bias_tc_rms_g_per_degC);
  require_finite(kKx67Model, "scale_factor_tc_mean_per_degC", c.scale_factor_tc_mean_per_degC);
  require_non_negative(kKx67Model, "scale_factor_tc_rms_per_degC", c.scale_factor_tc_rms_per_degC);
  require_positive(kKx67Model, "output_swing_V", c.output_swing_V);
  require_finite(kKx67Model, "reference_temperature_degC", c.reference_temperature_degC);

  AccelUnitSpec s;
  s.sensitivity_V_per_g = c.scale_factor_A_per_g * c.sense_resistor_ohm;
  s.reference_supply_V = 1.0;  // unused: the servo electronics have their own regulated supply
  s.ratiometric = false;
  s.noise_fixed_in_volts = false;
  s.zero_g_V = 0.0;
  s.range_g = c.range_g;
  s.noise_density_g_rtHz = c.noise_density_g_rtHz;
  s.f3dB_Hz = c.bandwidth_Hz;
  s.rail_low_V = -c.output_swing_V;
  s.rail_high_V = c.output_swing_V;
  s.reference_temperature_degC = c.reference_temperature_degC;
  s.offset_tc_mean_g_per_degC = c.bias_tc_mean_g_per_degC;
  s.sensitivity_tc_mean_per_degC = c.scale_factor_tc_mean_per_degC;
  s.sensitivity_limit_rel = c.scale_factor_limit_rel;
  s.offset_limit_g = c.bias_limit_g;
  s.bandwidth_limit_rel = 0.0;
  s.misalignment_rms_rad = c.misalignment_rms_rad;
  s.cross_axis_rms = c.cross_axis_rms;
  s.offset_tc_rms_g_per_degC = c.bias_tc_rms_g_per_degC;
  s.sensitivity_tc_rms_per_degC = c.scale_factor_tc_rms_per_degC;
  return s;
}

AccelChannelParams draw_kx67(const Kx67Config& config, const Vec3& axis_inB,
                             std::uint64_t unit_seed) {
  return draw_unit(kx67_unit_spec(config), std::span<const Vec3>(&axis_inB, 1), unit_seed).front();
}

}  // namespace redlab::rig
