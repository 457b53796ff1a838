#include "redlab/rig/sim_calibration.hpp"

#include <algorithm>
#include <cmath>

namespace redlab::rig {

SimTruthCalibration sim_truth_calibration(const estimators::Block& block, const std::vector<SensorModel>& models,
                                          std::uint64_t seed, double temperature_degC) {
  SensorBoardConfig config;
  config.seed = seed;
  const SensorBoardModel twin(block, models, config);
  const double supply_V = config.nominal_supply_V;

  std::vector<Vec3> axes;
  std::vector<NominalConversion> conversion;
  VecN variances(block.channel_count());
  double largest = 0.0;
  for (int c = 0; c < block.channel_count(); ++c) {
    const rig::AccelChannel& ch = twin.channel(c);
    const rig::Adc& adc = twin.adc(c);
    // The element sees (axis + cross-axis)·f; its direction is the calibrated axis and its
    // length folds into the scale.
    const Vec3 m = ch.params().axis_inB + ch.params().cross_axis_inB;
    const double k = m.norm();
    const double lsb_V = adc.lsb_V(supply_V);
    const double sens_V_per_g = ch.sensitivity_V_per_g(supply_V, temperature_degC);
    NominalConversion conv;
    conv.offset_counts = ch.zero_g_output_V(supply_V, temperature_degC) / lsb_V;
    conv.scale_mps2_per_count = kGravity * lsb_V / (sens_V_per_g * k);
    axes.push_back(m / k);
    conversion.push_back(conv);
    const double noise_mps2 = ch.noise_rms_g(supply_V) * kGravity / k;
    // Quantisation: one count is uniform noise of LSB²/12.
    variances(c) = noise_mps2 * noise_mps2 + conv.scale_mps2_per_count * conv.scale_mps2_per_count / 12.0;
    largest = std::max(largest, std::acos(std::clamp(axes.back().dot(block.axis_inB(c)), -1.0, 1.0)));
  }
  // Cross-axis pick-up tilts the two directions of a dual package independently, so they are
  // orthogonal only to within the cross-axis spread (2 % rms): relax the pair check accordingly.
  estimators::BlockTolerances tol;
  tol.pair_cosine = 0.2;
  estimators::Block calibrated(block.name(), std::move(axes), block.sensors(), tol);
  return SimTruthCalibration{std::move(calibrated), std::move(conversion), estimators::ChannelNoise::independent(variances),
                             largest};
}

}  // namespace redlab::rig
