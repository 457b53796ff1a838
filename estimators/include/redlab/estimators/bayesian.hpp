#pragma once
/// Estimator (7) of the method: the Bayesian (Kalman–Bucy form) estimate with prior ψ (m/s²,
/// block axes) and prior covariance C ((m/s²)²), over the working channels of the mask:
///
///     f_inB = ψ + K·(y_w − N_w·ψ),   K = (C⁻¹ + N_wᵀR_w⁻¹N_w)⁻¹·N_wᵀR_w⁻¹.
///
/// Two kinds of prior:
/// - External (BayesianOptions::prior): a fixed ψ, C known before the data, independent of the
///   sample's noise. The estimate is the affine map K·y_w + (I − K·N_w)·ψ and its error
///   covariance is P = (C⁻¹ + N_wᵀR_w⁻¹N_w)⁻¹ when the truth is distributed as N(ψ, C).
/// - Default: ψ is the no-redundancy estimate (4) of the same sample and C its covariance
///   L⁻¹R₃L⁻ᵀ. Then ψ's error is made of three of the very noises in y_w, so the formula's
///   (C⁻¹ + NᵀR⁻¹N)⁻¹, which assumes prior and data independent, understates the error. The
///   estimate is then the linear map G_B·y_w with G_B = K + (I − K·N_w)·E, E the no-redundancy
///   gain placed on the triad's columns, and the covariance reported is the honest G_B·R_w·G_Bᵀ.
///   G_B·N_w = I, so this estimate is unbiased for any truth.
/// formula_covariance() gives (C⁻¹ + N_wᵀR_w⁻¹N_w)⁻¹ in both cases, for comparison.
///
/// Numerics: with C = L_C·L_Cᵀ (Cholesky), (C⁻¹ + F)⁻¹ = L_C·(I + L_CᵀF·L_C)⁻¹·L_Cᵀ, so only the
/// well-conditioned I + L_CᵀF·L_C is factorised and neither C nor R is inverted explicitly.
/// Everything is formed in set_mask(); update() is a gather and one 3×m product and never
/// allocates. Not-observable masks give kNotObservable. Starts configured for all channels.

#include <optional>

#include "redlab/estimators/estimator.hpp"
#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/estimators/no_redundancy.hpp"

namespace redlab::estimators {

/// A Gaussian prior on the specific force in block axes.
struct GaussianPrior {
  Vec3 psi_inB = Vec3::Zero();      ///< prior mean (m/s²)
  Mat3 C_inB = Mat3::Identity();    ///< prior covariance ((m/s²)²), symmetric positive definite
};

struct BayesianOptions {
  /// Fixed external prior; when absent the no-redundancy estimate of each sample is the prior.
  std::optional<GaussianPrior> prior;
  /// Triad configured for the no-redundancy prior (see NoRedundancyOptions::triad).
  std::optional<ChannelTriad> prior_triad;
};

class Bayesian final : public Estimator {
 public:
  /// Throws std::invalid_argument if the noise model does not match the block, the prior is not
  /// finite, symmetric and positive definite, or the configured triad is invalid.
  Bayesian(const Block& block, const ChannelNoise& noise, const BayesianOptions& options = {});

  std::string_view name() const override { return "bayesian"; }
  Status set_mask(ChannelMask mask) override;
  void reset() override {}
  Status update(const Measurement& m, double dt_s, Estimate& out) override;

  bool observable() const { return readout_.observable(); }
  bool uses_external_prior() const { return external_.has_value(); }
  /// Triad of the no-redundancy prior for the current mask (only without an external prior).
  const ChannelTriad& prior_triad_in_use() const { return triad_; }
  const WorkingChannels& channels() const { return readout_.channels(); }
  /// Gain (3×m) from the working channels' readings to f_inB (K, or G_B with the data prior).
  const Mat3N& gain() const { return readout_.gain(); }
  /// Covariance reported with every estimate ((m/s²)²).
  const Mat3& covariance() const { return readout_.covariance(); }
  /// (C⁻¹ + N_wᵀR_w⁻¹N_w)⁻¹ ((m/s²)²) for the current mask.
  const Mat3& formula_covariance() const { return formula_P_inB_; }

 private:
  MatN3 N_;
  MatNN R_;
  std::optional<GaussianPrior> external_;
  std::optional<ChannelTriad> configured_triad_;
  ChannelTriad triad_{-1, -1, -1};
  Mat3 formula_P_inB_ = Mat3::Zero();
  LinearReadout readout_;
};

}  // namespace redlab::estimators
