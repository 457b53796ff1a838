#pragma once
/// The signal chain of one simulated accelerometer channel, shared by every sensor model
/// (ADXL-203, KX67-041): specific force → sensitive axis (with misalignment and cross-axis) →
/// element range → offset, temperature drift, faults → first-order output filter with white
/// noise, discretised exactly → output voltage within the output swing.
/// The chain, its equations and every default are specified in rig/docs/sensor-models.md.
///
/// Units: specific force in m/s², internal accelerations in g (1 g = kGravity), voltages in V,
/// temperatures in °C, time in s. Frames: vectors are in block axes B.
/// Determinism: a channel's output sequence is fixed by its parameters, its noise and dropout
/// seeds and the inputs; faults never consume noise draws, so injecting and clearing a fault
/// leaves the noise sequence unchanged.
/// Real-time: step() never allocates or throws. Not thread-safe.

#include <cmath>
#include <cstdint>
#include <span>
#include <vector>

#include "redlab/estimators/types.hpp"
#include "redlab/rig/adc.hpp"
#include "redlab/rig/sensor_faults.hpp"
#include "redlab/rig/sim_rng.hpp"

namespace redlab::rig {

/// Equivalent noise bandwidth of a single-pole low-pass: (π/2)·f_−3dB (Hz).
double single_pole_enbw_Hz(double f3dB_Hz);
/// rms of white noise of one-sided density `density_per_rtHz` through a single pole at
/// `f3dB_Hz`: density · sqrt((π/2)·f_−3dB) (same unit as the density times √Hz).
double single_pole_noise_rms(double density_per_rtHz, double f3dB_Hz);

/// Nominal design values and unit-to-unit spread of one accelerometer type, in the form all
/// models share. Adxl203Config and Kx67Config translate themselves into it.
/// Spread fields named *_limit are ±3σ limits of a normal draw truncated at 3σ (a datasheet
/// min/max); fields named *_rms are the rms of the drawn quantity (a datasheet "typ").
struct AccelUnitSpec {
  // --- nominal behaviour ---
  double sensitivity_V_per_g{1.0};   ///< output sensitivity at reference_supply_V, 25 °C (V/g)
  double reference_supply_V{5.0};    ///< supply at which the figures are stated (V)
  bool ratiometric{true};            ///< sensitivity, 0 g level and high rail scale with supply
  bool noise_fixed_in_volts{true};   ///< noise density in volts is supply-independent
  double zero_g_V{2.5};              ///< output at 0 g and reference supply (V)
  double range_g{1.7};               ///< element range; the input clamps beyond ±range (g)
  double noise_density_g_rtHz{110e-6};  ///< white noise density at reference supply (g/√Hz)
  double f3dB_Hz{50.0};              ///< nominal output filter corner (Hz)
  double rail_low_V{0.05};           ///< output swing low limit (V), supply-independent
  double rail_high_V{4.8};           ///< output swing high limit at reference supply (V)
  double reference_temperature_degC{25.0};
  double offset_tc_mean_g_per_degC{0.0};     ///< mean 0 g offset drift (g/°C)
  double sensitivity_tc_mean_per_degC{0.0};  ///< mean relative sensitivity drift (1/°C)
  // --- unit-to-unit spread ---
  double sensitivity_limit_rel{0.0};    ///< ±3σ of the relative sensitivity error
  double offset_limit_g{0.0};           ///< ±3σ of the 0 g offset (g)
  double bandwidth_limit_rel{0.0};      ///< ±3σ of the filter resistor error δ; f = f_nom/(1+δ)
  double misalignment_rms_rad{0.0};     ///< rms tilt of each sensitive axis, one rotation per unit (rad)
  double cross_axis_rms{0.0};           ///< rms magnitude of the cross-axis sensitivity vector
  double offset_tc_rms_g_per_degC{0.0};     ///< rms of the per-unit offset drift about the mean
  double sensitivity_tc_rms_per_degC{0.0};  ///< rms of the per-unit sensitivity drift about the mean
};

/// One channel of one unit after its spread was drawn: the truth a simulation runs on.
struct AccelChannelParams {
  Vec3 axis_inB{Vec3::UnitX()};         ///< true sensitive axis (unit), misalignment included
  Vec3 cross_axis_inB{Vec3::Zero()};    ///< cross-axis sensitivity vector, ⟂ axis_inB
  double sensitivity_V_per_g{1.0};      ///< at reference supply and temperature (V/g)
  double reference_supply_V{5.0};       ///< (V)
  bool ratiometric{true};
  bool noise_fixed_in_volts{true};
  double zero_g_V{2.5};                 ///< ideal 0 g output at reference supply (V)
  double offset_g{0.0};                 ///< 0 g offset at reference temperature (g)
  double offset_tc_g_per_degC{0.0};     ///< (g/°C)
  double sensitivity_tc_per_degC{0.0};  ///< (1/°C)
  double reference_temperature_degC{25.0};
  double range_g{1.7};                  ///< (g)
  double noise_density_g_rtHz{110e-6};  ///< at reference supply (g/√Hz)
  double f3dB_Hz{50.0};                 ///< this unit's filter corner (Hz)
  double rail_low_V{0.05};              ///< (V)
  double rail_high_V{4.8};              ///< at reference supply (V)
};

/// The ideal channel of a spec on a given axis: no spread, mean drifts.
AccelChannelParams nominal_channel(const AccelUnitSpec& spec, const Vec3& axis_inB);

/// Draws one unit (a package with 1 or 2 axes) from `unit_seed`. The package misalignment is one
/// small rotation shared by all its axes; every other spread is drawn per channel. The order of
/// draws is fixed (see the spec page), so the same seed gives the same unit, and changing a
/// spread magnitude scales the same draws. Throws std::invalid_argument if `axes_inB` has
/// other than 1 or 2 entries.
std::vector<AccelChannelParams> draw_unit(const AccelUnitSpec& spec,
                                          std::span<const Vec3> axes_inB,
                                          std::uint64_t unit_seed);

/// Seeds of a channel's noise and dropout streams within a unit.
std::uint64_t channel_noise_seed(std::uint64_t unit_seed, int channel_in_unit);
std::uint64_t channel_dropout_seed(std::uint64_t unit_seed, int channel_in_unit);

/// The count → specific-force conversion of a channel. A "nominal calibration" (datasheet
/// sensitivity and 0 g level, nominal supply, no unit spread) is linear:
///   f_i (m/s²) = u = scale_mps2_per_count · (counts − offset_counts).
/// A calibration file's channel may add a nonlinearity, counts − b = k·s + q·s²
/// (rig/docs/calibration-file.md); with scale = 1/k and quadratic_per_mps2 = β = q/k that is
/// s + β·s² = u, and to_mps2() returns its root s = 2u / (1 + √(1 + 4βu)), the one through 0
/// (no cancellation for small β·u). Beyond the parabola's vertex (1 + 4βu < 0, far outside any
/// range the fit saw) it returns the vertex, −1/(2β). With β = 0 it is exactly the linear form.
/// Real-time: to_mps2() never allocates or throws.
struct NominalConversion {
  double offset_counts{0.0};         ///< counts at 0 g (counts)
  double scale_mps2_per_count{1.0};  ///< (m/s² per count)
  double quadratic_per_mps2{0.0};    ///< β = q/k (1/(m/s²)); 0: linear
  double to_mps2(std::int32_t counts) const {
    const double u = scale_mps2_per_count * (static_cast<double>(counts) - offset_counts);
    if (quadratic_per_mps2 == 0.0) return u;
    const double d = 1.0 + 4.0 * quadratic_per_mps2 * u;
    return 2.0 * u / (1.0 + std::sqrt(d > 0.0 ? d : 0.0));
  }
};
NominalConversion nominal_conversion(const AccelUnitSpec& spec, const Adc& adc,
                                     double nominal_supply_V);

/// Output of one step.
struct ChannelOutput {
  double output_V{0.0};  ///< analog output (V)
  bool saturated{false};  ///< element beyond range, or output at/over a swing limit
};

class AccelChannel {
 public:
  AccelChannel(const AccelChannelParams& params, std::uint64_t noise_seed,
               std::uint64_t dropout_seed);

  const AccelChannelParams& params() const { return params_; }

  /// Advances the channel by `dt_s` (> 0) with the specific force `f_inB_mps2` held over the
  /// step and returns the output at the end of it. The first call starts the filter settled on
  /// its first input (the sensor has been powered long before). Preconditions (finite inputs,
  /// dt > 0) are the caller's: the board model checks them.
  ChannelOutput step(const Vec3& f_inB_mps2, double temperature_degC, double supply_V,
                     double dt_s);

  FaultStatus inject(const Fault& fault);
  void clear_fault(FaultKind kind);
  void clear_faults();
  const ChannelFaults& faults() const { return faults_; }

  /// True sensitivity at a supply and temperature, without faults (V/g).
  double sensitivity_V_per_g(double supply_V, double temperature_degC) const;
  /// True output at 0 g at a supply and temperature, without faults or noise (V).
  double zero_g_output_V(double supply_V, double temperature_degC) const;
  /// Output swing limits at a supply (V).
  double rail_low_V() const { return params_.rail_low_V; }
  double rail_high_V(double supply_V) const;
  /// rms of the output noise in g at a supply, without a noise fault: density·sqrt(π/2·f_−3dB).
  double noise_rms_g(double supply_V) const;
  /// Output filter time constant τ = 1 / (2π f_−3dB) (s).
  double time_constant_s() const { return tau_s_; }
  /// Output of the last step (V); the 0 g output before the first step.
  double last_output_V() const { return last_output_V_; }

 private:
  double supply_ratio(double supply_V) const;

  AccelChannelParams params_;
  double tau_s_;
  estimators::SimRng noise_rng_;
  estimators::SimRng dropout_rng_;
  ChannelFaults faults_;
  double state_g_{0.0};  ///< filter state, acceleration-equivalent (g)
  bool started_{false};
  double last_output_V_;
  double stuck_V_{0.0};
  double ramp_elapsed_s_{0.0};
  double cached_dt_s_{-1.0};
  double cached_decay_{0.0};  ///< exp(−dt/τ) for cached_dt_s_
};

}  // namespace redlab::rig
