#include "redlab/rig/accel_channel.hpp"

#include "redlab/rig/fault_effects.hpp"

#include "redlab/estimators/number_text.hpp"

#include <Eigen/Geometry>
#include <cmath>
#include <stdexcept>
#include <string>

namespace redlab::rig {
namespace {

/// Spread draws are normal, truncated at this many standard deviations.
constexpr double kTruncation_sd = 3.0;

/// Stream identifiers of derive_seed() within a unit (part of the reproducibility contract).
constexpr std::uint64_t kStreamSpread = 1;
constexpr std::uint64_t kStreamNoise = 2;
constexpr std::uint64_t kStreamDropout = 3;

const double kSqrtHalf = std::sqrt(0.5);

}  // namespace

double single_pole_enbw_Hz(double f3dB_Hz) { return 0.5 * kPi * f3dB_Hz; }

double single_pole_noise_rms(double density_per_rtHz, double f3dB_Hz) {
  return density_per_rtHz * std::sqrt(single_pole_enbw_Hz(f3dB_Hz));
}

AccelChannelParams nominal_channel(const AccelUnitSpec& spec, const Vec3& axis_inB) {
  AccelChannelParams p;
  p.axis_inB = axis_inB.normalized();
  p.cross_axis_inB = Vec3::Zero();
  p.sensitivity_V_per_g = spec.sensitivity_V_per_g;
  p.reference_supply_V = spec.reference_supply_V;
  p.ratiometric = spec.ratiometric;
  p.noise_fixed_in_volts = spec.noise_fixed_in_volts;
  p.zero_g_V = spec.zero_g_V;
  p.offset_g = 0.0;
  p.offset_tc_g_per_degC = spec.offset_tc_mean_g_per_degC;
  p.sensitivity_tc_per_degC = spec.sensitivity_tc_mean_per_degC;
  p.reference_temperature_degC = spec.reference_temperature_degC;
  p.range_g = spec.range_g;
  p.noise_density_g_rtHz = spec.noise_density_g_rtHz;
  p.f3dB_Hz = spec.f3dB_Hz;
  p.rail_low_V = spec.rail_low_V;
  p.rail_high_V = spec.rail_high_V;
  return p;
}

std::vector<AccelChannelParams> draw_unit(const AccelUnitSpec& spec,
                                          std::span<const Vec3> axes_inB,
                                          std::uint64_t unit_seed) {
  if (axes_inB.empty() || axes_inB.size() > 2) {
    throw std::invalid_argument("a sensor unit has 1 or 2 axes, not " +
                                std::to_string(axes_inB.size()));
  }
  estimators::SimRng rng(derive_seed(unit_seed, kStreamSpread));
  auto draw = [&rng](double sd) { return sd * rng.truncated_normal(kTruncation_sd); };
  auto limit_draw = [&draw](double limit) { return draw(limit / kTruncation_sd); };

  // Package misalignment: one rotation per unit. Each component has sd rms/√2, so the tilt of
  // any one axis (the two components perpendicular to it) has rms `misalignment_rms_rad`.
  const double rot_sd = spec.misalignment_rms_rad * kSqrtHalf;
  Vec3 theta;
  theta.x() = draw(rot_sd);
  theta.y() = draw(rot_sd);
  theta.z() = draw(rot_sd);
  Mat3 R_nominal_to_true = Mat3::Identity();
  if (theta.norm() > 0.0) {
    R_nominal_to_true = Eigen::AngleAxisd(theta.norm(), theta.normalized()).toRotationMatrix();
  }

  std::vector<AccelChannelParams> channels;
  channels.reserve(axes_inB.size());
  for (const Vec3& n_nominal_inB : axes_inB) {
    AccelChannelParams p = nominal_channel(spec, n_nominal_inB);
    p.axis_inB = (R_nominal_to_true * p.axis_inB).normalized();
    p.sensitivity_V_per_g = spec.sensitivity_V_per_g * (1.0 + limit_draw(spec.sensitivity_limit_rel));
    p.offset_g = limit_draw(spec.offset_limit_g);
    const double resistor_error = limit_draw(spec.bandwidth_limit_rel);
    p.f3dB_Hz = spec.f3dB_Hz / (1.0 + resistor_error);
    p.offset_tc_g_per_degC = spec.offset_tc_mean_g_per_degC + draw(spec.offset_tc_rms_g_per_degC);
    p.sensitivity_tc_per_degC =
        spec.sensitivity_tc_mean_per_degC + draw(spec.sensitivity_tc_rms_per_degC);
    const Vec3 u1 = p.axis_inB.unitOrthogonal();
    const Vec3 u2 = p.axis_inB.cross(u1);
    const double cross_sd = spec.cross_axis_rms * kSqrtHalf;
    const double c1 = draw(cross_sd);
    const double c2 = draw(cross_sd);
    p.cross_axis_inB = c1 * u1 + c2 * u2;
    channels.push_back(p);
  }
  return channels;
}

std::uint64_t channel_noise_seed(std::uint64_t unit_seed, int channel_in_unit) {
  return derive_seed(unit_seed, kStreamNoise, static_cast<std::uint64_t>(channel_in_unit));
}

std::uint64_t channel_dropout_seed(std::uint64_t unit_seed, int channel_in_unit) {
  return derive_seed(unit_seed, kStreamDropout, static_cast<std::uint64_t>(channel_in_unit));
}

NominalConversion nominal_conversion(const AccelUnitSpec& spec, const Adc& adc,
                                     double nominal_supply_V) {
  const double lsb_V = adc.lsb_V(nominal_supply_V);
  const double ratio = spec.ratiometric ? nominal_supply_V / spec.reference_supply_V : 1.0;
  NominalConversion c;
  c.offset_counts = spec.zero_g_V * ratio / lsb_V;
  c.scale_mps2_per_count = kGravity * lsb_V / (spec.sensitivity_V_per_g * ratio);
  return c;
}

AccelChannel::AccelChannel(const AccelChannelParams& params, std::uint64_t noise_seed,
                           std::uint64_t dropout_seed)
    : params_(params),
      tau_s_(1.0 / (2.0 * kPi * params.f3dB_Hz)),
      noise_rng_(noise_seed),
      dropout_rng_(dropout_seed),
      last_output_V_(zero_g_output_V(params.reference_supply_V, params.reference_temperature_degC)) {
  if (!(params.f3dB_Hz > 0.0) || !std::isfinite(params.f3dB_Hz)) {
    throw std::invalid_argument("output filter corner " + estimators::number_text(params.f3dB_Hz) +
                                " Hz is not a positive frequency");
  }
}

double AccelChannel::supply_ratio(double supply_V) const {
  return params_.ratiometric ? supply_V / params_.reference_supply_V : 1.0;
}

double AccelChannel::sensitivity_V_per_g(double supply_V, double temperature_degC) const {
  const double dT = temperature_degC - params_.reference_temperature_degC;
  return params_.sensitivity_V_per_g * supply_ratio(supply_V) *
         (1.0 + params_.sensitivity_tc_per_degC * dT);
}

double AccelChannel::zero_g_output_V(double supply_V, double temperature_degC) const {
  const double dT = temperature_degC - params_.reference_temperature_degC;
  return params_.zero_g_V * supply_ratio(supply_V) +
         sensitivity_V_per_g(supply_V, temperature_degC) *
             (params_.offset_g + params_.offset_tc_g_per_degC * dT);
}

double AccelChannel::rail_high_V(double supply_V) const {
  // A ratiometric part keeps its headroom below the supply.
  return params_.ratiometric ? params_.rail_high_V + (supply_V - params_.reference_supply_V)
                             : params_.rail_high_V;
}

double AccelChannel::noise_rms_g(double supply_V) const {
  const double density_g =
      params_.noise_fixed_in_volts ? params_.noise_density_g_rtHz / supply_ratio(supply_V)
                                   : params_.noise_density_g_rtHz;
  return single_pole_noise_rms(density_g, params_.f3dB_Hz);
}

FaultStatus AccelChannel::inject(const Fault& fault) {
  const FaultStatus status = faults_.inject(fault);
  if (status != FaultStatus::kOk) {
    return status;
  }
  if (fault.kind == FaultKind::kStuck) {
    stuck_V_ = last_output_V_;
  } else if (fault.kind == FaultKind::kBiasRamp) {
    ramp_elapsed_s_ = 0.0;
  }
  return status;
}

void AccelChannel::clear_fault(FaultKind kind) {
  faults_.clear(kind);
  if (kind == FaultKind::kBiasRamp) {
    ramp_elapsed_s_ = 0.0;
  }
}

void AccelChannel::clear_faults() {
  faults_.clear_all();
  ramp_elapsed_s_ = 0.0;
}

ChannelOutput AccelChannel::step(const Vec3& f_inB_mps2, double temperature_degC,
                                 double supply_V, double dt_s) {
  const double dT = temperature_degC - params_.reference_temperature_degC;

  // Element: projection on the sensitive axis plus cross-axis pick-up, then its range.
  double a_g = (params_.axis_inB + params_.cross_axis_inB).dot(f_inB_mps2) / kGravity;
  if (faults_.active(FaultKind::kScaleChange)) {
    a_g *= faults_.fault(FaultKind::kScaleChange).value;
  }
  bool element_saturated = false;
  if (a_g > params_.range_g) {
    a_g = params_.range_g;
    element_saturated = true;
  } else if (a_g < -params_.range_g) {
    a_g = -params_.range_g;
    element_saturated = true;
  }

  // Offsets ahead of the output filter (g).
  double u_g = a_g + params_.offset_g + params_.offset_tc_g_per_degC * dT;
  if (faults_.active(FaultKind::kBiasStep)) {
    u_g += faults_.fault(FaultKind::kBiasStep).value / kGravity;
  }
  if (faults_.active(FaultKind::kBiasRamp)) {
    u_g += advance_ramp_mps2(faults_, ramp_elapsed_s_, dt_s) / kGravity;
  }

  // Output filter: x' = (u − x)/τ + white noise, integrated exactly over dt with u held.
  double sigma_g = noise_rms_g(supply_V);
  if (faults_.active(FaultKind::kNoiseIncrease)) {
    sigma_g *= faults_.fault(FaultKind::kNoiseIncrease).value;
  }
  const double z = noise_rng_.normal();  // drawn every step, whatever the faults
  if (!started_) {
    state_g_ = u_g + sigma_g * z;
    started_ = true;
  } else {
    if (dt_s != cached_dt_s_) {
      cached_dt_s_ = dt_s;
      cached_decay_ = std::exp(-dt_s / tau_s_);
    }
    const double a = cached_decay_;
    state_g_ = a * state_g_ + (1.0 - a) * u_g + sigma_g * std::sqrt(1.0 - a * a) * z;
  }

  // Output stage.
  const double low = params_.rail_low_V;
  const double high = rail_high_V(supply_V);
  double v = params_.zero_g_V * supply_ratio(supply_V) +
             sensitivity_V_per_g(supply_V, temperature_degC) * state_g_;
  bool saturated = element_saturated;
  if (v >= high) {
    v = high;
    saturated = true;
  } else if (v <= low) {
    v = low;
    saturated = true;
  }

  // Faults that replace the delivered value (precedence: dead, stuck, dropout; fault_effects.hpp).
  const FaultReplacement replacement = draw_replacement(faults_, dropout_rng_);
  switch (replacement) {
    case FaultReplacement::kDead:
      v = faults_.fault(FaultKind::kDead).dead_level == DeadLevel::kZeroVolts ? 0.0 : high;
      break;
    case FaultReplacement::kStuck:
      v = stuck_V_;
      break;
    case FaultReplacement::kDropout:
      v = faults_.fault(FaultKind::kDropout).dropout_reading == DropoutReading::kZeroVolts ? 0.0 : last_output_V_;
      break;
    case FaultReplacement::kNone:
      break;
  }
  if (replacement != FaultReplacement::kNone) {
    saturated = v <= low || v >= high;
  }
  last_output_V_ = v;
  return {v, saturated};
}

}  // namespace redlab::rig
