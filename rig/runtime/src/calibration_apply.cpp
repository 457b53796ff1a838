#include "redlab/rig/calibration_apply.hpp"

#include <algorithm>
#include <cmath>
#include <optional>
#include <stdexcept>
#include <string>

namespace redlab::rig {

AppliedCalibration apply_calibration(const CalibrationFile& file, const estimators::Block& nominal) {
  check_against(file, nominal);
  const std::string who = file.path.empty() ? std::string("the calibration") : file.path.string();
  const int n = nominal.channel_count();

  std::vector<Vec3> axes;
  std::vector<NominalConversion> conversion;
  VecN k(n);
  double largest = 0.0;
  double rho = 0.0;
  for (int c = 0; c < n; ++c) {
    const CalibrationChannel& ch = file.channels[static_cast<std::size_t>(c)];
    k(c) = ch.scale_counts_per_mps2;
    NominalConversion conv;
    conv.offset_counts = ch.bias_counts;
    conv.scale_mps2_per_count = 1.0 / ch.scale_counts_per_mps2;
    conv.quadratic_per_mps2 = ch.quadratic_counts_per_mps2_2.value_or(0.0) / ch.scale_counts_per_mps2;
    conversion.push_back(conv);
    axes.push_back(ch.axis_inB);
    const Vec3& n0 = nominal.axis_inB(c);
    largest = std::max(largest, std::atan2(ch.axis_inB.cross(n0).norm(), ch.axis_inB.dot(n0)));
    const double ci = file.c(c);
    rho = std::max(rho, (ci - 1.0) / (ci + 1.0));
  }

  estimators::BlockTolerances tol;
  tol.pair_cosine = kCalibratedPairCosine;
  std::optional<estimators::Block> block;
  try {
    block.emplace(nominal.name(), std::move(axes), nominal.sensors(), tol);
  } catch (const estimators::BlockError& e) {
    throw CalibrationFileError(who + ": the calibrated axes do not make a valid block '" + nominal.name() +
                               "': " + e.what() + "; recalibrate (redlab calibrate) and check the sensors' mounting");
  }

  // R_ij/(k_i k_j) of the symmetric part (the file's R is symmetric to 1e-12 of its largest entry).
  const MatNN R_counts2 = 0.5 * (file.R_counts2 + file.R_counts2.transpose());
  MatNN R_mps2(n, n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) R_mps2(i, j) = R_counts2(i, j) / (k(i) * k(j));
  }
  std::optional<estimators::ChannelNoise> noise;
  try {
    noise.emplace(estimators::ChannelNoise::correlated(R_mps2));
  } catch (const std::invalid_argument& e) {
    throw CalibrationFileError(who + ": noise.R_counts2 in (m/s²)² is not usable: " + e.what() +
                               "; measure the noise again (redlab noise) or recalibrate");
  }
  return AppliedCalibration{std::move(*block), std::move(conversion), std::move(*noise), rho, largest};
}

}  // namespace redlab::rig
