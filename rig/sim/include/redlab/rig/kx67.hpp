#pragma once
/// Model of a precision single-axis quartz pendulous (servo) accelerometer of the KX67-041 kind:
/// current output proportional to acceleration, read as the voltage across a sense resistor by a
/// 24-bit bipolar ADC. No KX67-041 datasheet was available: every default is an assumption of the
/// order of Q-Flex QA-class parts, labelled so in rig/docs/sensor-models.md. All figures are
/// configurable. The spread figures are residuals against the unit's own test-sheet values,
/// which the nominal calibration is taken to use.
///
/// Units as in accel_channel.hpp. Set-up code: may allocate, throws std::invalid_argument.

#include <cstdint>

#include "redlab/estimators/types.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/adc.hpp"

namespace redlab::rig {

struct Kx67Config {
  double scale_factor_A_per_g = 1.3e-3;      ///< K1, output current per g (A/g)
  double sense_resistor_ohm = 1000.0;        ///< board sense resistor (Ω): 1.3 V/g
  double scale_factor_limit_rel = 300e-6;    ///< ±3σ of the scale-factor error (σ = 100 ppm)
  double bias_limit_g = 150e-6;              ///< ±3σ of the bias (σ = 50 µg) (g)
  double range_g = 15.0;                     ///< servo capacity (g)
  double noise_density_g_rtHz = 3e-6;        ///< (g/√Hz)
  double bandwidth_Hz = 300.0;               ///< first-order output bandwidth (Hz)
  double misalignment_rms_rad = 1e-3;        ///< input-axis misalignment, mounted (rad)
  double cross_axis_rms = 0.0;               ///< covered by the misalignment
  double bias_tc_mean_g_per_degC = 0.0;
  double bias_tc_rms_g_per_degC = 10e-6;     ///< (g/°C)
  double scale_factor_tc_mean_per_degC = 0.0;
  double scale_factor_tc_rms_per_degC = 50e-6;  ///< (1/°C)
  double output_swing_V = 12.0;              ///< servo output compliance, ± (V)
  double reference_temperature_degC = 25.0;
  /// 24-bit bipolar ADC with a fixed ±2.5 V reference: ±1.92 g with the defaults.
  AdcConfig adc{24, AdcInputRange::kBipolar, AdcReference::kFixed, 2.5};
};

/// The configuration in the shared form; throws std::invalid_argument naming the field.
AccelUnitSpec kx67_unit_spec(const Kx67Config& config);

/// Draws one unit on the nominal axis `axis_inB`.
AccelChannelParams draw_kx67(const Kx67Config& config, const Vec3& axis_inB,
                             std::uint64_t unit_seed);

}  // namespace redlab::rig
