#pragma once
/// Shaping filters: a digital filter that, driven by unit white noise, produces a stationary
/// Gaussian random process of a prescribed power spectral density (the method's input generator,
/// section 5 of the brief: "white-noise generator and digital shaping filter").
///
/// PSD convention (everywhere in this header): ONE-SIDED, in units²/Hz, as a function of the
/// frequency f in Hz, so that ∫₀^∞ S(f) df is the variance (units²). ω = 2πf (rad/s).
///
/// Targets. A target is a value with `psd(f_hz)` (units²/Hz), `variance()` (units²) and
/// `rational()`: S(f) = Σ b_k ω^{2k} / Σ a_k ω^{2k}. The named targets are
///   MarkovPsd        first-order Gauss–Markov, autocovariance σ² e^{−|t|/τ};
///   OscillatorPsd    white noise through a second-order resonance (ω_n, ζ), variance σ²;
///   BandLimitedPsd   Butterworth low-pass (f_low = 0) or Butterworth band-pass (LP→BP
///                    transform of the low-pass prototype), variance σ²;
///   RationalTargetPsd  any validated RationalPsd; its variance is computed (Lyapunov equation of
///                    the spectral factor, see below), not assumed.
/// Each constructor checks its preconditions and throws std::invalid_argument naming the value.
///
/// Synthesis (ShapingFilter::discretise(target, dt_s)):
///  1. Spectral factorisation: S(f)/2 = |H(jω)|² with H(s) stable (poles in the open left half
///     plane) and minimum phase (zeros in the closed left half plane), strictly proper. Roots are
///     found in u = ω² (companion-matrix eigenvalues, Newton-polished), s = −√(−u).
///  2. Realisation: a cascade of first/second-order sections (handles repeated poles), each
///     section pre-scaled, then a diagonal similarity that gives every state unit stationary
///     variance (continuous Lyapunov equation, Kronecker form, re-solved in the scaled
///     coordinates) — a well scaled form for lightly damped and order ≤ kMaxShapingOrder filters.
///  3. Exact discretisation of dx = Ax dt + B dW, y = Cx (W unit-intensity Wiener process):
///     Φ = e^{A·dt}, Q_d = ∫₀^dt e^{Aτ}BBᵀe^{Aᵀτ}dτ by Van Loan's block exponential, evaluated on
///     dt/2^k and doubled (Φ(2h) = Φ(h)², Q(2h) = Φ(h)Q(h)Φ(h)ᵀ + Q(h)) so no e^{−A·dt} is
///     ever formed.
///  4. Scalar innovations form. Q_d has full rank, so the exact sampled process needs n noise
///     inputs per sample in the (Φ, chol(Q_d)) form. To keep one standard normal per sample, the
///     filter is the steady-state Kalman innovations model of the sampled process:
///        y_k = c x_k + d w_k,   x_{k+1} = Φ x_k + g w_k,   w_k ~ N(0,1) i.i.d.,
///     with P the stabilising solution of the filtering Riccati equation
///        P = ΦPΦᵀ + Q_d − ΦPcᵀ(cPcᵀ)⁻¹cPΦᵀ,  d = √(cPcᵀ),  g = ΦPcᵀ/d,
///     iterated from P = Σ (stationary covariance) in square-root (QR array) form, which stays
///     accurate when d² ≪ variance (smooth, oversampled processes).
///     This y is Gaussian with exactly the autocovariance of the continuous process at lags k·dt,
///     hence the same law as the sampled continuous process.
///  5. Check: construction throws if the model's variance c·Π·cᵀ + d² is further than 1e-6
///     (relative) from the target's — the symptom of an ill-conditioned coefficient set.
///
/// Known limit: PSDs are carried as expanded coefficients in ω², which cancel badly for a
/// Butterworth band-pass of order 4 spanning more than ~30:1 (e.g. 1–50 Hz); such targets are
/// rejected by the check above rather than synthesised wrongly. Orders ≤ 2 band-pass and all
/// low-pass orders to 8 are fine at any tested ratio (down to 0.1–50 Hz at 1 kHz).
///
/// The sampled process's PSD is the aliased one: S_d(f) = Σ_{m∈ℤ} S(|f + m/dt|), 0 ≤ f ≤ 1/(2dt)
/// (one-sided, units²/Hz; ∫₀^{1/(2dt)} S_d df = variance). discrete_psd() evaluates that sum from
/// the continuous target, independently of the discrete model; model_psd() evaluates the PSD of
/// what step() produces, 2dt·|c(e^{jωdt}I − Φ)⁻¹g + d|².
/// They agree to ≤ 2e-7 relative in the tests (1e-13 to 1e-8 for most targets).
///
/// Real-time rules: step() and reset*() never allocate and never throw; construction allocates
/// and may throw std::invalid_argument. A ShapingFilter is a value type with no internal RNG:
/// the caller supplies the standard normal draws. Not thread-safe (one instance per thread).

#include <complex>
#include <concepts>
#include <span>
#include <vector>

#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// Largest shaping-filter order (number of poles of H(s), i.e. degree of the PSD denominator in
/// ω²). A band-pass BandLimitedPsd of Butterworth order N has order 2N.
inline constexpr int kMaxShapingOrder = 8;

/// State vector of a shaping filter (≤ kMaxShapingOrder), heap-free.
using ShapingVec = Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxShapingOrder, 1>;
/// Row vector (output map) of a shaping filter, heap-free.
using ShapingRow =
    Eigen::Matrix<double, 1, Eigen::Dynamic, Eigen::RowMajor, 1, kMaxShapingOrder>;
/// State matrix of a shaping filter, heap-free.
using ShapingMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor,
                                 kMaxShapingOrder, kMaxShapingOrder>;

/// A one-sided PSD as a ratio of polynomials in ω² (ω = 2πf rad/s):
///   S(f) = Σ_k numerator[k]·ω^{2k} / Σ_k denominator[k]·ω^{2k}   (units²/Hz),
/// coefficients ascending in ω². Valid when: all coefficients finite; numerator not all zero;
/// deg(denominator) > deg(numerator) (finite variance); no pole on the real ω axis (denominator
/// has no root ω² ≥ 0); S(f) ≥ 0 for all real f; deg(denominator) ≤ kMaxShapingOrder.
/// Leading (highest) zero coefficients are ignored when the degrees are counted.
struct RationalPsd {
  std::vector<double> numerator;    ///< b_k, units²/Hz·(rad/s)^{−2k} times the denominator's unit
  std::vector<double> denominator;  ///< a_k, ascending in ω²
};

/// Throws std::invalid_argument naming the offending coefficient or property if `psd` is not
/// valid (see RationalPsd).
void validate_rational_psd(const RationalPsd& psd);
/// S(f) of a rational PSD (units²/Hz); |f| is used. No validation.
double evaluate_psd(const RationalPsd& psd, double f_hz);

/// A target spectrum the shaping filter can be synthesised from.
template <class T>
concept PsdTarget = requires(const T& t, double f_hz) {
  { t.psd(f_hz) } -> std::convertible_to<double>;
  { t.variance() } -> std::convertible_to<double>;
  { t.rational() } -> std::convertible_to<RationalPsd>;
};

/// First-order Gauss–Markov process: autocovariance σ²·e^{−|t|/τ},
/// S(f) = 4σ²τ / (1 + (ωτ)²)   (units²/Hz).
class MarkovPsd {
 public:
  /// sigma: standard deviation (units), > 0; tau_s: correlation time (s), > 0. Finite.
  MarkovPsd(double sigma, double tau_s);
  double psd(double f_hz) const;
  /// σ² (units²), analytic.
  double variance() const { return sigma_ * sigma_; }
  RationalPsd rational() const;
  double sigma() const { return sigma_; }
  double tau_s() const { return tau_s_; }

 private:
  double sigma_;
  double tau_s_;
};

/// White noise through H(s) = k/(s² + 2ζω_n s + ω_n²), scaled to variance σ²:
/// S(f) = 8ζω_n³σ² / ((ω_n² − ω²)² + (2ζω_nω)²)   (units²/Hz). Autocovariance
/// σ²e^{−ζω_n|t|}(cos ω_d t + ζ/√(1−ζ²)·sin ω_d|t|), ω_d = ω_n√(1−ζ²), for ζ < 1.
class OscillatorPsd {
 public:
  /// sigma (units) > 0; natural_frequency_hz = ω_n/2π (Hz) > 0; damping ζ > 0 (ζ ≪ 1: a lightly
  /// damped resonance peaking near f_n√(1−2ζ²)). Finite.
  OscillatorPsd(double sigma, double natural_frequency_hz, double damping);
  double psd(double f_hz) const;
  /// σ² (units²), analytic.
  double variance() const { return sigma_ * sigma_; }
  RationalPsd rational() const;
  double sigma() const { return sigma_; }
  double natural_frequency_hz() const { return f_n_hz_; }
  double damping() const { return zeta_; }

 private:
  double sigma_;
  double f_n_hz_;
  double zeta_;
};

/// Butterworth-shaped band-limited noise of variance σ². With x = ω/ω_h (low-pass, f_low = 0) or
/// x = (ω² − ω_lω_h)/((ω_h − ω_l)ω) (band-pass), S(f) = K / (1 + x^{2N}), and
/// K = σ² / ((f_high − f_low)·(π/2N)/sin(π/2N)) so that the variance is exactly σ².
/// Filter order: N (low-pass) or 2N (band-pass); it must not exceed kMaxShapingOrder.
class BandLimitedPsd {
 public:
  /// sigma (units) > 0; 0 ≤ f_low_hz < f_high_hz (Hz), finite; order N ≥ 1 (Butterworth order).
  BandLimitedPsd(double sigma, double f_low_hz, double f_high_hz, int order);
  double psd(double f_hz) const;
  /// σ² (units²), analytic.
  double variance() const { return sigma_ * sigma_; }
  RationalPsd rational() const;
  double sigma() const { return sigma_; }
  double f_low_hz() const { return f_low_hz_; }
  double f_high_hz() const { return f_high_hz_; }
  int order() const { return order_; }

 private:
  double sigma_;
  double f_low_hz_;
  double f_high_hz_;
  int order_;
  double level_;  ///< K (units²/Hz)
};

/// A target given by its coefficients. Validated on construction; variance() is C·Σ·Cᵀ with Σ
/// the continuous Lyapunov solution of the spectral factor's realisation (exact up to rounding,
/// robust for lightly damped poles, unlike quadrature of a sharp peak).
class RationalTargetPsd {
 public:
  explicit RationalTargetPsd(RationalPsd psd);
  double psd(double f_hz) const { return evaluate_psd(psd_, f_hz); }
  double variance() const { return variance_; }
  RationalPsd rational() const { return psd_; }

 private:
  RationalPsd psd_;
  double variance_;
};

/// Variance (units²) of a valid rational PSD, ∫₀^∞ S(f) df, via the spectral factor's Lyapunov
/// equation. Throws std::invalid_argument if `psd` is not valid.
double rational_psd_variance(const RationalPsd& psd);

/// The exact discrete shaping filter of a target at sample period dt (see the header comment).
class ShapingFilter {
 public:
  /// Builds the filter for `psd` at sample period dt_s (s, > 0, finite). `variance` (units²) is
  /// what variance() reports; pass a negative value to have it computed. Throws
  /// std::invalid_argument for an invalid PSD, an order above kMaxShapingOrder, a bad dt_s, a
  /// sampled spectrum too close to zero on the unit circle for the Riccati iteration to converge
  /// (a band-pass f_low far below the sample rate; raise dt_s or f_low), or lost accuracy (see
  /// the header comment, step 5).
  ShapingFilter(const RationalPsd& psd, double dt_s, double variance = -1.0);

  /// The filter of a named or rational target, reporting the target's variance().
  template <PsdTarget T>
  static ShapingFilter discretise(const T& target, double dt_s) {
    return ShapingFilter(target.rational(), dt_s, target.variance());
  }

  /// One sample: returns y_k (units) and advances the state. w: a standard normal draw.
  /// Never allocates, never throws.
  double step(double w);
  /// State to zero: the output then starts with a transient (about the longest correlation time).
  void reset();
  /// State drawn from its stationary distribution x = L·z (LLᵀ the stationary covariance of the
  /// innovations state), so the output is stationary from the first sample.
  /// `standard_normals` must hold at least order() values; only the first order() are used.
  /// Never allocates. Returns false (state untouched) if the span is too short.
  bool reset_stationary(std::span<const double> standard_normals);

  /// Number of states (poles of H(s)), 1..kMaxShapingOrder.
  int order() const { return static_cast<int>(x_.size()); }
  /// Sample period (s).
  double dt_s() const { return dt_s_; }
  /// Variance of the process (units²): the target's.
  double variance() const { return variance_; }
  /// Variance of the discrete model's output (units²), c·Π·cᵀ + d²; equals variance() to rounding.
  double model_variance() const;
  /// Autocovariance of the discrete model's output at lag k·dt (units²), k ≥ 0 (|k| is used).
  double autocovariance(int lag) const;

  /// Aliased PSD of the sampled process, Σ_m S(|f + m/dt|), 0 ≤ f ≤ 1/(2dt) (units²/Hz), from the
  /// continuous target. Terms |m| ≤ M are summed directly, with M·(1/dt) ≥ 10⁴ × the largest
  /// |pole| (Hz) and M ≥ 512; the two tails use the leading asymptote c·ω^{−2r} integrated with
  /// the midpoint rule (Euler–Maclaurin). Relative error below 1e-9 for the targets here.
  double discrete_psd(double f_hz) const;
  /// PSD of the output of step() (units²/Hz), 2dt·|c(e^{jωdt}I − Φ)⁻¹g + d|², one-sided.
  double model_psd(double f_hz) const;

  /// Continuous poles of H(s) (rad/s), left half plane.
  const std::vector<std::complex<double>>& poles() const { return poles_; }
  /// Discrete innovations model: x_{k+1} = Φx_k + g w_k, y_k = c x_k + d w_k.
  const ShapingMat& transition() const { return Phi_; }
  const ShapingVec& input() const { return g_; }
  const ShapingRow& output() const { return c_; }
  double feedthrough() const { return d_; }
  /// Stationary covariance Π of the innovations state.
  const ShapingMat& stationary_covariance() const { return Pi_; }

 private:
  RationalPsd psd_;
  std::vector<std::complex<double>> poles_;
  double dt_s_ = 0.0;
  double variance_ = 0.0;
  double max_pole_hz_ = 0.0;
  int relative_degree_ = 1;
  double tail_coefficient_ = 0.0;  ///< S(ω) ≈ tail_coefficient_·ω^{−2r} for large ω
  ShapingMat Phi_;
  ShapingVec g_;
  ShapingRow c_;
  double d_ = 0.0;
  ShapingMat Pi_;
  ShapingMat L_;  ///< Π = L·Lᵀ
  ShapingVec x_;
  ShapingVec x_next_;
};

}  // namespace redlab::estimators
