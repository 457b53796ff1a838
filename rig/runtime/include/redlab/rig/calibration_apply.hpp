#pragma once
/// Applying a calibration file (rig/config calibration_file.hpp) to the block it was made for:
/// what LivePipeline::Config needs — the block with the calibrated axes, one count → m/s²
/// conversion per channel, the channel noise R in (m/s²)² — and the fault detector's noise
/// correlation. All or nothing: a file that does not fit the block, or whose fitted axes do not
/// make a valid block, is refused before anything is built. Set-up code: allocates and throws.

#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/rig/accel_channel.hpp"
#include "redlab/rig/calibration_file.hpp"

namespace redlab::rig {

/// |n_a·n_b| allowed between the two fitted axes of a dual-axis package. Cross-axis pick-up tilts
/// the two sensitive directions independently (the ADXL-203's is 2 % rms, ±5 % at most), so
/// measured axes are orthogonal only to within a few 0.01; the nominal check (1e-3) would refuse
/// every real package. Same figure and reason as sim_truth_calibration (rig/sim).
inline constexpr double kCalibratedPairCosine = 0.2;

struct AppliedCalibration {
  /// The nominal block's name and sensors with each channel's fitted axis n_i_inB.
  estimators::Block block;
  /// Per channel: offset_counts = b, scale_mps2_per_count = 1/k, quadratic_per_mps2 = q/k (0
  /// without q): the exact inverse of the file's model y = k·s + q·s² + b (accel_channel.hpp).
  std::vector<NominalConversion> conversion;
  /// R_ij / (k_i·k_j) ((m/s²)²): the file's counts² covariance through the linear scale (at 0 g
  /// for a channel with q; its slope changes by 2q·s/k, under 0.1 % for an ADXL-203 at 1 g).
  estimators::ChannelNoise noise;
  /// ρ for FdiOptions::noise_correlation: per channel the AR(1) coefficient with the file's
  /// integrated autocorrelation, c = (1 + ρ)/(1 − ρ) ⇒ ρ = (c − 1)/(c + 1), the largest over the
  /// channels, at least 0. It holds at the file's sample rate (provenance.sample_rate_Hz).
  double noise_correlation{0.0};
  /// Largest angle between a nominal and a calibrated axis (rad).
  double largest_axis_change_rad{0.0};
};

/// Checks the file against `nominal` (check_against: CalibrationMismatchError naming the block and
/// channel) and builds the calibrated pipeline inputs. Throws CalibrationFileError if the fitted
/// axes do not make a valid block (e.g. a dual package's axes further than kCalibratedPairCosine
/// from orthogonal) or R in (m/s²)² is not usable.
AppliedCalibration apply_calibration(const CalibrationFile& file, const estimators::Block& nominal);

}  // namespace redlab::rig
