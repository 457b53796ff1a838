#pragma once
/// Model of the Analog Devices ADXL-203 (dual-axis, ±1.7 g, ratiometric analog outputs) and of
/// its single-axis sibling ADXL-103 (same figures, X axis only). Defaults follow the datasheet
/// where the figure is known and are labelled assumptions otherwise; the table with sources is in
/// rig/docs/sensor-models.md. All figures are configurable.
///
/// Units as in accel_channel.hpp. Pure set-up code: may allocate, throws std::invalid_argument
/// on a configuration outside the part's limits.

#include <cstdint>
#include <span>
#include <vector>

#include "redlab/estimators/types.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/adc.hpp"

namespace redlab::rig {

/// f_−3dB · C_X of the ADXL-203 output filter (internal R_FILT = 32 kΩ): f = 5 µF / C_X (Hz·F).
inline constexpr double kAdxl203FilterConstant_HzF = 5.0e-6;
/// Smallest allowed filter capacitor (F): 2000 pF, hence f_−3dB ≤ 2.5 kHz.
inline constexpr double kAdxl203MinFilterCapacitor_F = 2000e-12;

struct Adxl203Config {
  double sensitivity_V_per_g_at_5V = 1.000;  ///< datasheet typ (V/g)
  double sensitivity_limit_rel = 0.04;       ///< datasheet 960…1040 mV/g → ±4 % (3σ)
  double zero_g_offset_limit_g = 0.10;       ///< datasheet 2.4…2.6 V at 5 V → ±0.1 g (3σ)
  double range_g = 1.7;                      ///< datasheet measurement range (g)
  double noise_density_g_rtHz = 110e-6;      ///< datasheet at 5 V; absolute in volts (g/√Hz)
  double filter_capacitor_F = 0.1e-6;        ///< C_X = C_Y (F); 0.1 µF → 50 Hz
  double filter_resistor_limit_rel = 0.25;   ///< datasheet R_FILT "typically as much as ±25 %" (3σ)
  double misalignment_rms_rad = 1.0 * kDegToRad;  ///< package alignment error ±1° typ (rms)
  double cross_axis_rms = 0.02;                   ///< cross-axis sensitivity ±2 % typ (rms)
  double offset_tc_mean_g_per_degC = 0.0;         ///< mean 0 g drift (g/°C)
  double offset_tc_rms_g_per_degC = 0.1e-3;       ///< 0 g offset vs temperature ±0.1 mg/°C typ
  double sensitivity_tc_mean_per_degC = 0.0;      ///< mean sensitivity drift (1/°C)
  double sensitivity_tc_rms_per_degC = 0.003 / 100.0;  ///< ±0.3 % from 25 °C to a range end
  double output_swing_low_V = 0.05;               ///< assumption (V)
  double output_swing_headroom_V = 0.2;           ///< high swing = Vs − this; assumption (V)
  double reference_temperature_degC = 25.0;
  /// Board ADC for these channels: 16-bit, unipolar, ratiometric (assumption: board design).
  AdcConfig adc{16, AdcInputRange::kUnipolar, AdcReference::kRatiometric, 5.0};
};

/// Datasheet supply at which the figures are stated (V).
inline constexpr double kAdxl203ReferenceSupply_V = 5.0;
/// Operating supply range of the part (V).
inline constexpr double kAdxl203MinSupply_V = 3.0;
inline constexpr double kAdxl203MaxSupply_V = 6.0;

/// Output filter corner for a capacitor: 5 µF / C (Hz).
double adxl203_bandwidth_Hz(double filter_capacitor_F);

/// The configuration in the shared form; throws std::invalid_argument (naming the field and
/// value) if C_X < 2000 pF or a figure is negative or not finite.
AccelUnitSpec adxl203_unit_spec(const Adxl203Config& config);

/// Draws one package: `axes_inB` holds the nominal X axis (and Y axis for the dual part).
std::vector<AccelChannelParams> draw_adxl203(const Adxl203Config& config,
                                             std::span<const Vec3> axes_inB,
                                             std::uint64_t unit_seed);

}  // namespace redlab::rig
