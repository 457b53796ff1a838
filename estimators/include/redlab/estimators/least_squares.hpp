#pragma once
/// Estimators (5) and (6) of the method, over the working channels of the current mask
/// (N_w: their rows of N, y_w: their readings in m/s², R_w: their block of the channel noise
/// covariance R in (m/s²)²).
///
/// LeastSquares (5):   f_inB = G·y_w,  G = (N_wᵀN_w)⁻¹N_wᵀ.
///   Reports the covariance G·R_w·Gᵀ of that estimate under the configured R, which is the true
///   error covariance whatever R is; it reduces to D·(N_wᵀN_w)⁻¹ only when R = D·I.
/// MaxLikelihood (6):  f_inB = G·y_w,  G = (N_wᵀR_w⁻¹N_w)⁻¹N_wᵀR_w⁻¹  (weighted least squares
///   with the full R; the original prints it without the outer inverse, which is a misprint).
///   Reports P = (N_wᵀR_w⁻¹N_w)⁻¹, the smallest covariance any linear unbiased estimate reaches.
///   With R = σ²·I it gives the same estimates as LeastSquares.
///
/// Both form G and P in set_mask() by Cholesky solves (no matrix is inverted explicitly); update()
/// is a gather and one 3×m product and never allocates. Masks whose working axes do not span 3D
/// give kNotObservable. Both start configured for all channels of the block.

#include "redlab/estimators/estimator.hpp"
#include "redlab/estimators/linear_estimation.hpp"

namespace redlab::estimators {

/// Gain and covariance of an unbiased linear estimate f_inB = G·y_w.
struct LinearSolution {
  Mat3N G;      ///< 3×m gain ((m/s²) per (m/s²), dimensionless)
  Mat3 P_inB;   ///< error covariance ((m/s²)²)
};

/// Ordinary least squares over N_w, with covariance G·R_w·Gᵀ. Requires spans_3d(N_w).
LinearSolution solve_least_squares(const MatN3& N_w, const MatNN& R_w);
/// Weighted least squares (maximum likelihood under Gaussian noise), P = (N_wᵀR_w⁻¹N_w)⁻¹.
/// Requires spans_3d(N_w).
LinearSolution solve_weighted_least_squares(const MatN3& N_w, const MatNN& R_w);

class LeastSquares final : public Estimator {
 public:
  /// `noise` sets the covariance reported (e.g. ChannelNoise::white(n, D) for the method's D·I);
  /// the estimate itself does not depend on it. Throws std::invalid_argument if it does not match
  /// the block.
  LeastSquares(const Block& block, const ChannelNoise& noise);

  std::string_view name() const override { return "least-squares"; }
  Status set_mask(ChannelMask mask) override;
  void reset() override {}
  Status update(const Measurement& m, double dt_s, Estimate& out) override;

  bool observable() const { return readout_.observable(); }
  const WorkingChannels& channels() const { return readout_.channels(); }
  /// Gain (3×m) from the working channels' readings to f_inB.
  const Mat3N& gain() const { return readout_.gain(); }
  /// Covariance reported with every estimate ((m/s²)²).
  const Mat3& covariance() const { return readout_.covariance(); }

 private:
  MatN3 N_;
  MatNN R_;
  LinearReadout readout_;
};

class MaxLikelihood final : public Estimator {
 public:
  /// Throws std::invalid_argument if the noise model does not match the block.
  MaxLikelihood(const Block& block, const ChannelNoise& noise);

  std::string_view name() const override { return "max-likelihood"; }
  Status set_mask(ChannelMask mask) override;
  void reset() override {}
  Status update(const Measurement& m, double dt_s, Estimate& out) override;

  bool observable() const { return readout_.observable(); }
  const WorkingChannels& channels() const { return readout_.channels(); }
  /// Gain (3×m) from the working channels' readings to f_inB.
  const Mat3N& gain() const { return readout_.gain(); }
  /// Covariance reported with every estimate ((m/s²)²).
  const Mat3& covariance() const { return readout_.covariance(); }

 private:
  MatN3 N_;
  MatNN R_;
  LinearReadout readout_;
};

}  // namespace redlab::estimators
