#pragma once
// Calibration files for tests, built without a fit: the simulated rig's truth
// (rig::sim_truth_calibration: true axes, 0 g levels, sensitivities and noise of the units a
// given seed draws) written as a calibration file, with stated standard errors of a plausible
// size. A file from it converts the simulated board's counts exactly as the truth does.
#include <cmath>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sim_calibration.hpp"
#include "redlab/rig/sim_rig.hpp"

namespace redlab::test {

/// Stated standard errors of the fixture (the size a 24-position plan of 10 s per position gives
/// an ADXL-203 channel: scale to 1e-4 relative, bias to a twentieth of a count, axis to 0.01°).
inline constexpr double kFixtureScaleSeRel = 1e-4;
inline constexpr double kFixtureBiasSe_counts = 0.05;
inline constexpr double kFixtureTiltSe_rad = 2e-4;

/// An orthonormal (u, w) completing unit n0 to a right-handed (u, w, n0).
inline std::pair<Vec3, Vec3> fixture_tilt_basis(const Vec3& n0) {
  Eigen::Index k = 0;
  n0.cwiseAbs().minCoeff(&k);
  const Vec3 e = Vec3::Unit(k);
  const Vec3 u = (e - e.dot(n0) * n0).normalized();
  return {u, n0.cross(u)};
}

/// The truth of the simulated rig `redlab run` builds for `block` (every sensor an ADXL-203) with
/// board seed `seed`, as a calibration file at `rate_Hz`. c is the output filter's AR(1) figure.
inline rig::CalibrationFile truth_calibration_file(const estimators::Block& block, std::uint64_t seed,
                                                   double rate_Hz = 100.0) {
  const std::vector<rig::SensorModel> models(static_cast<std::size_t>(block.sensor_count()),
                                             rig::SensorModel::kAdxl203);
  const rig::SimTruthCalibration truth =
      rig::sim_truth_calibration(block, models, seed, rig::SimRigConfig{}.temperature_degC);
  const double rho = rig::nominal_noise_correlation(block, models, rate_Hz);
  const int n = block.channel_count();

  rig::CalibrationFile f;
  f.mode = rig::CalibrationMode::kTable;
  f.provenance.rig = "simulated rig";
  f.provenance.block = block.name();
  f.provenance.date_utc = "2025-03-01T14:05:09Z";
  f.provenance.plan = "24";
  f.provenance.positions = 24;
  f.provenance.seconds_per_position = 10.0;
  f.provenance.samples_per_position.assign(24, static_cast<int>(10.0 * rate_Hz));
  f.provenance.sample_rate_Hz = rate_Hz;
  f.provenance.software = rig::software_version();
  VecN k(n);
  for (int c = 0; c < n; ++c) {
    const rig::NominalConversion& conv = truth.conversion[static_cast<std::size_t>(c)];
    rig::CalibrationChannel ch;
    ch.label = block.channel_label(c);
    ch.nominal_axis_inB = block.axis_inB(c);
    ch.scale_counts_per_mps2 = 1.0 / conv.scale_mps2_per_count;
    ch.bias_counts = conv.offset_counts;
    ch.axis_inB = truth.block.axis_inB(c);
    const auto [u, w] = fixture_tilt_basis(ch.nominal_axis_inB);
    const Vec3 t = ch.axis_inB / ch.axis_inB.dot(ch.nominal_axis_inB) - ch.nominal_axis_inB;
    ch.tilt_u_rad = t.dot(u);
    ch.tilt_w_rad = t.dot(w);
    ch.misalignment_rad = std::atan2(ch.axis_inB.cross(ch.nominal_axis_inB).norm(), ch.axis_inB.dot(ch.nominal_axis_inB));
    ch.se = {kFixtureScaleSeRel * ch.scale_counts_per_mps2, kFixtureBiasSe_counts, kFixtureTiltSe_rad,
             kFixtureTiltSe_rad};
    ch.cov = Eigen::MatrixXd::Zero(4, 4);
    for (int p = 0; p < 4; ++p) ch.cov(p, p) = ch.se[static_cast<std::size_t>(p)] * ch.se[static_cast<std::size_t>(p)];
    ch.residual_rms_counts = 0.6;
    k(c) = ch.scale_counts_per_mps2;
    f.channels.push_back(std::move(ch));
  }
  f.R_counts2 = MatNN(n, n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) f.R_counts2(i, j) = truth.noise.R()(i, j) * k(i) * k(j);
  }
  f.R_dof = 0.0;
  f.c = VecN::Constant(n, (1.0 + rho) / (1.0 - rho));
  return f;
}

}  // namespace redlab::test
