#pragma once
/// Estimator (4) of the method: no redundancy. Three working channels whose axes are closest to
/// an orthogonal triad are chosen, and the other channels are ignored: f_inB = L⁻¹·y₃, where L is
/// the 3×3 matrix of those channels' axes (rows n_i_inBᵀ) and y₃ their readings (m/s²).
///
/// Triad choice, made in set_mask():
/// - a configured triad is used while all three of its channels are working;
/// - otherwise (none configured, or one of them masked out) the working triad with the smallest
///   2-norm condition number of L; triads whose condition numbers agree to a relative 1e-9 count
///   as tied, and a tie goes to the lexicographically lowest channel indices.
/// triad_in_use() and uses_configured_triad() tell which happened.
///
/// Covariance reported: L⁻¹·R₃·L⁻ᵀ ((m/s²)²), R₃ the block of the channel noise covariance R for
/// the triad. L⁻¹ is formed once per mask from an LU factorisation; update() is a gather of three
/// readings and a 3×3 product. Not-observable masks (no working triad spans 3D) give
/// kNotObservable. Starts configured for all channels of the block.

#include <array>
#include <optional>

#include "redlab/estimators/estimator.hpp"
#include "redlab/estimators/linear_estimation.hpp"

namespace redlab::estimators {

/// Three channel indices; the estimators keep them in increasing order.
using ChannelTriad = std::array<int, 3>;

struct NoRedundancyOptions {
  /// Triad to use while all its channels work. Must be three distinct channels of the block whose
  /// axes span 3D; the constructor throws std::invalid_argument otherwise.
  std::optional<ChannelTriad> triad;
};

/// Triad the estimator would pick for `mask` under the rules above, given the block's N (n×3),
/// or nothing when no working triad spans 3D. Also used by the Bayesian prior.
std::optional<ChannelTriad> choose_triad(const MatN3& N, ChannelMask mask,
                                         const std::optional<ChannelTriad>& configured);

/// 2-norm condition number σ_max/σ_min of the 3×3 matrix of the triad's axes (∞ if singular).
double triad_condition_number(const MatN3& N, const ChannelTriad& triad);

/// Gain and covariance of the no-redundancy estimate over a triad: f_inB = G·y₃, G = L⁻¹ (3×3)
/// and P = L⁻¹R₃L⁻ᵀ ((m/s²)²).
struct TriadSolution {
  Mat3 G;
  Mat3 P_inB;
};
/// Requires the triad to span 3D (see choose_triad()).
TriadSolution solve_triad(const MatN3& N, const MatNN& R, const ChannelTriad& triad);

class NoRedundancy final : public Estimator {
 public:
  /// Throws std::invalid_argument if the noise model does not match the block or the configured
  /// triad is invalid. A configured triad is stored sorted.
  NoRedundancy(const Block& block, const ChannelNoise& noise, const NoRedundancyOptions& options = {});

  std::string_view name() const override { return "no-redundancy"; }
  Status set_mask(ChannelMask mask) override;
  void reset() override {}
  Status update(const Measurement& m, double dt_s, Estimate& out) override;

  /// Channels in use for the current mask (meaningful only when observable()).
  const ChannelTriad& triad_in_use() const { return triad_; }
  /// True when the configured triad is the one in use.
  bool uses_configured_triad() const { return uses_configured_; }
  bool observable() const { return readout_.observable(); }
  /// Gain (3×3) from the triad's readings, in triad_in_use() order, to f_inB.
  const Mat3N& gain() const { return readout_.gain(); }
  /// Covariance reported with every estimate ((m/s²)²).
  const Mat3& covariance() const { return readout_.covariance(); }

 private:
  MatN3 N_;
  MatNN R_;
  std::optional<ChannelTriad> configured_;
  ChannelTriad triad_{-1, -1, -1};
  bool uses_configured_{false};
  LinearReadout readout_;
};

}  // namespace redlab::estimators
