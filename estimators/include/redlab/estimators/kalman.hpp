#pragma once
/// Estimators (8)–(9) of the method: a reduced-order discrete Kalman filter whose state is the
/// specific force itself, x = f_inB (m/s², block axes), 3 states whatever the channel count.
///
/// Model, per sample k (the matrices are per step; the filter assumes a uniform sample rate and
/// does not use dt_s):
///     x_k = A·x_{k−1} + B·U_k + w_k,   w ~ (0, D)        process, D in (m/s²)² per step
///     y_k = M_w·x_k + v_k,             v ~ (0, R_w)      working rows of M (default N) and of R
/// Step, in the printed (covariance) form:
///     predict   x⁻ = A·x̂ + B·Û,   P⁻ = A·P·Aᵀ + D
///     gain      K = P⁻·M_wᵀ·(M_w·P⁻·M_wᵀ + R_w)⁻¹
///     update    x̂ = x⁻ + K·(y_w − M_w·x⁻),   P = (I − K·M_w)·P⁻
/// computed in the equivalent information form, so that nothing per sample is larger than 3×3
/// except the products with the m readings:
///     H = M_wᵀR_w⁻¹M_w (3×3) and M_wᵀR_w⁻¹ (3×m) are formed once per mask (Cholesky of R_w);
///     P = (P⁻⁻¹ + H)⁻¹ = (I + P⁻·H)⁻¹·P⁻,   K = P·M_wᵀR_w⁻¹,   then symmetrised.
/// The two forms are the same matrices (matrix inversion lemma); I + P⁻·H has every eigenvalue
/// ≥ 1 (P⁻·H is similar to the semidefinite P⁻^½·H·P⁻^½), so its 3×3 solve is well conditioned,
/// and P = (P⁻⁻¹ + H)⁻¹ stays symmetric positive definite without the Joseph form.
///
/// Closure (9), optional: the unknown input is recovered from two successive corrected estimates,
///     Û_k = (BᵀB)⁻¹Bᵀ·(x̂_k − A·x̂_{k−1}),
/// and drives the next prediction, x⁻_{k+1} = A·x̂_k + B·Û_k (Û = 0 until two estimates made from
/// samples exist, so a configured x₀ never shows up as an input). The printed form
/// Û = (BᵀB)⁻¹Bᵀ(X̂⁻_{k+1} − A·X̂_k) returns the input that was just put into X̂⁻_{k+1} if read
/// literally; the reading above uses the newest corrected estimate in place of the prediction,
/// which is what lets the input be estimated without adding states. With A = B = I it is the
/// last increment, so a ramp is extrapolated and the plain filter's steady lag r·(1−k)/k (ramp
/// of r per step, scalar gain k) disappears. The price is noise: Û carries the noise of two
/// estimates, which P does not include (Û is treated as a known input), so with the closure on
/// P understates the error. Off by default, since the default model is a static block.
///
/// Defaults (a static or slowly tilting block): A = B = I, M = the block's N, and
/// D = 1e-6 (m/s²)²·I per step, the bottom of the 1e-6..8e-4 (m/s²)² range the method
/// recommends for ‖D‖: the smallest D lets the filter average longest (lowest variance) while
/// still following a slow tilt; raise it towards 8e-4 for faster motion. The initial state is taken from
/// the first sample by weighted least squares, x̂₀ = (M_wᵀR_w⁻¹M_w)⁻¹M_wᵀR_w⁻¹y_w with
/// P₀ = (M_wᵀR_w⁻¹M_w)⁻¹ (the limit of an infinitely wide prior); a configured x₀, P₀ may be
/// given instead, and then every sample, the first included, is a predict and an update.
///
/// Masks: set_mask() keeps the state (a lost channel does not restart the filter) and re-forms
/// M_w, R_w and the first-sample gain. Masks whose working rows of M do not span 3D give
/// kNotObservable and freeze the state. update() never allocates; a reading that is not finite
/// gives kBadInput and leaves the state untouched. Starts configured for all channels.

#include <optional>

#include "redlab/estimators/estimator.hpp"
#include "redlab/estimators/linear_estimation.hpp"

namespace redlab::estimators {

/// Default process-noise covariance per step, as a multiple of I ((m/s²)²).
inline constexpr double kDefaultKalmanProcessNoise_m2ps4 = 1e-6;

/// A configured initial state for the filter.
struct KalmanInitialState {
  Vec3 x0_inB = Vec3::Zero();  ///< initial f_inB (m/s²)
  /// Initial covariance ((m/s²)²); the default (10 m/s²)²·I is uninformative on the bench.
  Mat3 P0_inB = Mat3::Identity() * 100.0;
};

struct KalmanOptions {
  Mat3 A = Mat3::Identity();  ///< state transition per step (dimensionless)
  Mat3 B = Mat3::Identity();  ///< input matrix (dimensionless); full column rank if closure is on
  /// Process-noise covariance per step ((m/s²)²), symmetric positive semidefinite.
  Mat3 D_inB = Mat3::Identity() * kDefaultKalmanProcessNoise_m2ps4;
  /// Measurement matrix, one row per channel of the block (n×3); absent means the block's N.
  std::optional<MatN3> M;
  /// Initial state; absent means "from the first sample by weighted least squares".
  std::optional<KalmanInitialState> initial;
  /// Closure (9): estimate the unknown input from successive estimates.
  bool input_closure{false};
};

class Kalman final : public Estimator {
 public:
  /// Throws std::invalid_argument if the noise model or M does not match the block, a matrix is
  /// not finite, D or P0 is not symmetric positive (semi)definite, or the closure is on with a B
  /// that is not of full column rank.
  Kalman(const Block& block, const ChannelNoise& noise, const KalmanOptions& options = {});

  std::string_view name() const override { return "kalman"; }
  Status set_mask(ChannelMask mask) override;
  /// Back to the initial state: the configured x₀, P₀, or "waiting for the first sample".
  void reset() override;
  Status update(const Measurement& m, double dt_s, Estimate& out) override;

  bool observable() const { return observable_; }
  /// True once the state holds an estimate (after the first accepted sample, or from x₀).
  bool initialised() const { return initialised_; }
  /// Current state estimate f_inB (m/s²).
  const Vec3& x_inB() const { return x_inB_; }
  /// Current error covariance of x_inB() ((m/s²)²).
  const Mat3& P_inB() const { return P_inB_; }
  /// Last gain K (3×m), from working-channel readings to the state correction.
  const Mat3N& gain() const { return K_; }
  /// Input estimate Û (m/s² per step) that will drive the next prediction (zero without closure).
  const Vec3& input_estimate() const { return U_hat_; }
  const WorkingChannels& channels() const { return channels_; }

 private:
  KalmanOptions options_;
  int channel_count_{0};
  MatN3 M_;
  MatNN R_;
  Mat3 B_pinv_ = Mat3::Zero();  ///< (BᵀB)⁻¹Bᵀ

  // Per mask.
  WorkingChannels channels_;
  bool observable_{false};
  MatN3 M_w_;
  MatNN R_w_;
  Mat3N G0_;       ///< first-sample weighted least-squares gain
  Mat3 P0_w_;      ///< its covariance

  // State.
  bool initialised_{false};
  bool has_sample_estimate_{false};  ///< x_inB_ came from a measurement (closure may use it)
  Vec3 x_inB_ = Vec3::Zero();
  Mat3 P_inB_ = Mat3::Zero();
  Vec3 U_hat_ = Vec3::Zero();

  // Per mask: information-form terms.
  Mat3 H_ = Mat3::Zero();  ///< M_wᵀR_w⁻¹M_w ((m/s²)⁻²)
  Mat3N MtRinv_;           ///< M_wᵀR_w⁻¹ (3×m, (m/s²)⁻²)

  // Per-sample workspace, sized at set_mask() within fixed capacities.
  VecN y_w_;
  VecN innovation_;
  Mat3N K_;
};

}  // namespace redlab::estimators
