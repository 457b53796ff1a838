#pragma once
/// Noise characterisation of still captures (issue 9 §3): the channel covariance R with its
/// correlation matrix and sampling errors, the integrated autocorrelation c that the calibration
/// fit needs (calibration.hpp NoiseModel), the overlapping Allan deviation at octave-spaced τ
/// with the white-noise level and bias instability read off it, and the one-sided noise density
/// from the Allan curve and from a Welch PSD (spectrum.hpp).
///
/// Units. Every function works in the data's own units: ADC counts for a capture, so R is in
/// counts², an Allan deviation in counts and a density in counts/√Hz. Converting to µg takes the
/// channel's scale factor in counts per m/s², which the caller passes explicitly
/// (to_micro_g, characterise_noise); nothing here assumes one.
///
/// The process these estimators are built for. A still accelerometer channel is white noise
/// through the sensor's first-order output filter (ADXL-203: 50 Hz) plus the ADC's white
/// quantisation noise, sampled at 100–2000 Hz: an AR(1) process plus white noise (ARMA(1,1)),
///   ρ(k) = w·φ^|k| (k ≠ 0),  φ = e^{−Δt/τ_filter},  w = σ²_AR / (σ²_AR + σ²_q),
/// so that c = 1 + 2wφ/(1 − φ): 1.1 at 100 Hz, 3.3 at 500 Hz and 12.8 at 2000 Hz for 50 Hz.
///
/// PSD convention: ONE-SIDED everywhere (as spectrum.hpp and the datasheets: ADXL-203
/// 110 µg/√Hz), S₁ in units²/Hz with ∫₀^{fs/2} S₁ df = variance. For white noise of one-sided
/// PSD S₁, the Allan variance is AVAR(τ) = S₁/(2τ). Hence σ(τ = 1 s) = √(S₁/2), which is IEEE
/// Std 952's random-walk coefficient N (N² is the TWO-sided PSD, σ(τ) = N/√τ), and the
/// datasheet's one-sided density is √S₁ = √2·σ(1 s). For an accelerometer N is the velocity
/// random walk, in units·√s (m/s/√s when the data are in m/s²). A sampled low-pass channel
/// folds its noise above fs/2 back into the band (no anti-alias filter beyond the sensor's
/// own): its low-frequency density is √(Σ_k |H(f + k·fs)|²) times the analog one, +1.6 % for a
/// 50 Hz single pole sampled at 500 Hz. The Allan curve and the PSD both see the sampled one.
///
/// Pure: no I/O, no threads, no state. Set-up-time code: allocates (allan_deviation once per
/// call, never per τ), throws std::invalid_argument naming the field, segment, channel or
/// sample that is wrong.

#include <limits>
#include <span>
#include <vector>

#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/spectrum.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

// ---------------------------------------------------------------------------------------------
// R and c from still segments
// ---------------------------------------------------------------------------------------------

/// Options of estimate_noise.
struct NoiseEstimateOptions {
  /// Sokal's window constant C: the window of channel i is the smallest M ≥ 1 with
  /// M ≥ C·τ_int(M), τ_int(M) = ½ + Σ_{k=1}^{M} ρ_i(k). For an exponential autocorrelation the
  /// truncation biases c by about −e^{−C} (C = 6: −0.25 %); the variance grows as 2(2M+1)/N.
  double window_factor{6.0};
  /// Largest lag tried (samples); also capped at a quarter of the shortest segment. A channel
  /// whose window reaches the cap unconverged is listed in NoiseEstimate::unconverged_channels.
  int max_lag{2000};
};

/// R, c and their sampling errors, from estimate_noise.
///
/// R = Σ_s (X_s − x̄_s)(X_s − x̄_s)ᵀ / dof, each segment's own mean removed, dof = N − S (N
/// samples in S segments): the pooled covariance, unbiased for white noise. With correlated
/// samples each segment's mean removes more than one degree of freedom, and R̂_ii is low by
/// about (c_i − 1)·S/N relative (0.6 % for c = 12.8 and 2000-sample segments; 0.05 % for one
/// 10 s segment at 500 Hz).
///
/// c_i = Σ_{|k|≤M_i} ρ̂_i(k) over Sokal's window (options above), from the pooled
/// autocovariances γ̂_i(k) = Σ_s Σ_t (x_t − x̄_s)(x_{t+k} − x̄_s) / Σ_s (n_s − k), then corrected
/// for the mean removal, which lowers every γ̂(k) by about γ(0)·c·S/N:
///   c_i = ĉ_i / (1 − (2M_i + 1 − ĉ_i)·S/N).
/// Var(mean of n samples of channel i) = R_ii·c_i/n then holds to O(M/n).
///
/// Sampling errors (Bartlett's formula for the variance of a sample covariance, with the
/// cross-autocorrelation of i and j taken as ρ_ij(k) ≈ (R_ij/√(R_ii R_jj))·√(ρ_i(k)ρ_j(k)) for
/// its second term; exact for independent channels, and for white noise it is Wishart's):
///   Var(R̂_ij) = (R_ij² + R_ii R_jj)·κ_ij / dof,   κ_ij = Σ_{|k|≤min(M_i,M_j)} ρ_i(k)ρ_j(k),
/// and SE(c_i) = c_i·√(2(2M_i+1)/N) (Madras & Sokal 1988, eq. 2.21).
struct NoiseEstimate {
  /// R (counts²), c, the sample rate and dof = N − S, as the calibration fit consumes them.
  NoiseModel model;
  MatNN correlation;   ///< R_ij / √(R_ii R_jj) (dimensionless, unit diagonal)
  MatNN R_se;          ///< standard error of each entry of R (counts²)
  VecN c_se;           ///< standard error of each c_i (dimensionless)
  /// dof/κ_ii: the white-noise-equivalent degrees of freedom of R_ii (the dof of R_ii·χ²/dof).
  VecN effective_dof;
  std::vector<int> window;                          ///< M_i, the lag window of channel i (samples)
  std::vector<std::vector<double>> autocorrelation;  ///< ρ̂_i(k), k = 0..M_i (ρ̂_i(0) = 1)
  std::vector<int> unconverged_channels;  ///< window capped before M ≥ C·τ_int(M): c is low
  int segments{0};
  long long samples{0};  ///< N, over all segments
};

/// R and c from still segments, each a channels × samples matrix in counts at `sample_rate_Hz`
/// (Hz), all with the same channels (1..kMaxChannels rows). Throws std::invalid_argument, naming
/// the segment, channel and sample, when there is no segment, the row counts differ, a segment
/// has fewer than 8 samples, a sample is not finite, the rate is not positive and finite, a
/// channel is constant over every segment (stuck, disconnected, or noise below one count), or a
/// channel's estimated c is not positive (anti-correlated data is not a still low-pass sensor).
NoiseEstimate estimate_noise(std::span<const Eigen::MatrixXd> segments_counts, double sample_rate_Hz,
                             const NoiseEstimateOptions& options = {});
/// One segment.
NoiseEstimate estimate_noise(const Eigen::MatrixXd& segment_counts, double sample_rate_Hz,
                             const NoiseEstimateOptions& options = {});

// ---------------------------------------------------------------------------------------------
// Overlapping Allan deviation
// ---------------------------------------------------------------------------------------------

/// Confidence level of the intervals reported with Allan points and densities (the ±1σ
/// equivalent of a normal variable).
inline constexpr double kNoiseConfidence = 0.683;
/// σ_min / B for flicker (bias-instability) noise: √(2 ln 2 / π) (IEEE Std 952, Annex C).
inline constexpr double kBiasInstabilityFactor = 0.664;

/// Overlapping Allan deviation of one channel at the averaging factors m (τ = m·τ₀, τ₀ = 1/fs).
///
/// Definition (NIST SP 1065 eq. 13, frequency form), for N samples y₀…y_{N−1}:
///   σ²(m) = 1/(2m²(N − 2m + 1)) · Σ_{j=0}^{N−2m} ( Σ_{i=j}^{j+m−1} (y_{i+m} − y_i) )²,
/// with N − 2m + 1 overlapping terms. The factors are octave-spaced, m = 1, 2, 4, …, up to the
/// largest power of two with 4m ≤ N (so every point has at least N/2 + 1 terms; 3.6 M samples
/// give 20 points, m ≤ 2¹⁹), or to a smaller `max_factor` when one is given.
///
/// Equivalent degrees of freedom: σ̂²(m) ≈ σ²(m)·χ²_ν/ν with ν from the white-frequency-noise
/// approximation of SP 1065 Table 5 (Howe, Allan & Barnes 1981), N_x = N + 1 phase points:
///   ν = (3(N_x − 1)/(2m) − 2(N_x − 2)/N_x) · 4m²/(4m² + 5).
/// That is the noise of these sensors at τ above the filter's time constant (at m = 1 for white
/// samples it gives 2N/3 − 8/9, the exact value being 2N/3 − 4/9 + O(1/N)). At τ within a few
/// filter time constants the samples are correlated and ν is optimistic; in a flicker or
/// random-walk region it is approximate.
/// The interval [adev_low, adev_high] is the kNoiseConfidence two-sided χ²_ν interval.
struct AllanCurve {
  double sample_rate_Hz{0.0};       ///< fs (Hz)
  long long samples{0};             ///< N
  std::vector<long long> factor;    ///< m
  std::vector<double> tau_s;        ///< τ = m/fs (s)
  std::vector<double> adev;         ///< σ(τ) (data units)
  std::vector<long long> terms;     ///< N − 2m + 1
  std::vector<double> edf;          ///< ν (see above)
  std::vector<double> adev_low;     ///< lower end of the kNoiseConfidence interval (data units)
  std::vector<double> adev_high;    ///< upper end (data units)
};

/// The octave factors allan_deviation uses for N samples: 1, 2, 4, … ≤ N/4, and ≤ max_factor
/// when max_factor > 0. Empty when N < 4.
std::vector<long long> allan_octave_factors(long long samples, long long max_factor = 0);

/// ν of the overlapping Allan variance at factor m over N samples (white FM approximation above).
double allan_edf_white(long long samples, long long m);

/// Fast overlapping Allan deviation of one channel (contiguous samples, data units, at
/// sample_rate_Hz). One pass per τ over the running sums of the offset-removed samples, kept in
/// one buffer allocated per call: S_k = Σ_{i<k}(y_i − o) with compensated (TwoSum) addition, o
/// the mean of the first 65536 samples, then
/// Σ_{i=j}^{j+m−1}(y_{i+m} − y_i) = (S_{j+2m} − S_{j+m}) − (S_{j+m} − S_j). Removing o keeps |S|
/// near σ·(√N + N/140) for a still capture instead of ȳ·N, so the difference loses about 4 digits,
/// not log₁₀(ȳN/σ) ≈ 11: agreement with allan_deviation_direct is ≤ 1e-12 relative on 16-bit
/// counts (a drift or step of D over the record adds ~D·N/4 to |S|).
/// Throws std::invalid_argument unless N ≥ 4, the rate is positive and finite and every sample
/// is finite.
AllanCurve allan_deviation(std::span<const double> y, double sample_rate_Hz, long long max_factor = 0);
/// The same for every row of a channels × samples matrix (1..kMaxChannels rows), in one pass for
/// all channels: the running sums are kept interleaved like the input, and each τ's terms are
/// accumulated for all channels at once, in blocks that stay in cache.
std::vector<AllanCurve> allan_deviation(const Eigen::Ref<const Eigen::MatrixXd>& samples,
                                        double sample_rate_Hz, long long max_factor = 0);

/// Reference implementation: the definition's double loop, O(N·m) per τ, no running sums and
/// no mean removal (only differences y_{i+m} − y_i). Same factors, ν and intervals as
/// allan_deviation; for tests and the benchmark's baseline.
AllanCurve allan_deviation_direct(std::span<const double> y, double sample_rate_Hz,
                                  long long max_factor = 0);

// ---------------------------------------------------------------------------------------------
// Reading the Allan curve
// ---------------------------------------------------------------------------------------------

/// The white-noise level and the bias instability read off an Allan curve.
///
/// The white-noise model. For white noise plus any short-memory noise (the sensor's output
/// filter), beyond the memory the Allan variance is exactly
///   σ²(m) = A/m − 3B/m²,   A = Σ_{all k} γ(k) = R·c,   B = Σ_{k≥1} k·γ(k),
/// (γ the autocovariance; terms that decay like the memory, e.g. φ^m, are dropped), that is
///   σ²(τ)·τ = N² − β/τ,    N² = A/fs = S₁(0)/2,   β = 3B/fs².
/// So the curve has the fixed slope −1/2 at level N, bent down at short τ by the relative amount
/// bend/τ, bend = β/N² (s): 3τ_filter/2 = 4.8 ms for a 50 Hz single pole. The fit is this
/// two-parameter line, ν-weighted least squares of y_k = σ̂_k²τ_k on (1, 1/τ_k): a fixed −1/2
/// slope whose level is not dragged down by the bend. (Fitting N alone with the −1/2 slope, the
/// most precise points, those nearest the bend, pull the level low: by 1 % on an hour at 500 Hz,
/// three of its standard errors.)
///
/// The range. Every run of ≥ 4 consecutive points is fitted; a run is accepted when (a) every
/// point lies inside the two-sided (1 − white_alpha) χ²_ν interval about the fitted line,
/// σ̂_k²τ_k/(N̂² − β̂/τ_k) ∈ [χ²_ν(α/2)/ν, χ²_ν(1 − α/2)/ν], and (b) its points are precise
/// enough to tell −1/2 from 0: the standard error of a slope fitted to them is ≤ 0.1 (a few
/// noisy long-τ points would otherwise fit any line), and (c) the bend stays a small correction:
/// |β̂|/(N̂²τ_k) ≤ 1/4 at every point, i.e. τ ≥ 4·bend = 6 filter time constants, where the
/// dropped terms (∝ e^{−τ/τ_filter}) are below 0.1 % of σ². (Where they are not, they lift
/// the short end and the fit, following its most precise points, pulls the level down.) The
/// longest accepted run is the range (ties: the larger Σν). It starts past the filter and ends
/// where bias instability or drift lifts the curve.
///
/// N̂ is reported at τ = 1 s (σ(1 s) = N of the −1/2 asymptote), with the one-sided density
/// √2·N. Its standard error is an upper bound: N̂² = Σ g_k y_k is linear in the points, each y_k
/// has relative sd √(2/ν_k), and whatever their correlation (overlapping estimates at
/// neighbouring τ are correlated) sd(N̂²) ≤ Σ|g_k|·y_k·√(2/ν_k).
///
/// Bias instability: B = σ_min/kBiasInstabilityFactor at the curve's minimum. With white noise
/// only (the simulator), the minimum is at or near the last point, the curve has not turned up,
/// and B is only an upper bound: bias_instability_is_bound says so when it is the last point.
struct AllanReadout {
  bool white_found{false};  ///< an accepted −1/2 range exists
  int white_first{-1};      ///< index of its first point in the curve
  int white_last{-1};       ///< index of its last point
  double white_sigma_1s{std::numeric_limits<double>::quiet_NaN()};     ///< N (units·√s)
  double white_sigma_1s_se{std::numeric_limits<double>::quiet_NaN()};  ///< upper bound, see above
  /// √2·N: the one-sided white-noise density (units/√Hz).
  double white_density{std::numeric_limits<double>::quiet_NaN()};
  /// β̂/N̂² (s): the τ scale of the filter's bend (relative deficit bend/τ below the line).
  double white_bend_s{std::numeric_limits<double>::quiet_NaN()};
  /// Free slope of ln σ on ln τ over the range after dividing out the fitted bend
  /// (√(1 − bend/τ)), ν-weighted least squares, and its standard error counting the points as
  /// independent (they are not: read it as ≈ √2 too small). −1/2 for white noise plus the
  /// filter; a flicker floor or drift inside the range makes it shallower.
  double white_slope{std::numeric_limits<double>::quiet_NaN()};
  double white_slope_se{std::numeric_limits<double>::quiet_NaN()};
  /// N/√τ at every τ of the curve (units): the fitted −1/2 line, for the plot (NaN if none).
  std::vector<double> white_line;
  /// √((N̂² − β̂/τ)/τ) at every τ (units): the line with the filter's bend (NaN where ≤ 0).
  std::vector<double> white_model_line;
  /// d ln σ / d ln τ between points k and k + 1 (K − 1 values), for the plot and for reading
  /// the regions (−1/2 white, 0 flicker, +1/2 random walk, +1 ramp).
  std::vector<double> local_slope;
  double bias_instability{std::numeric_limits<double>::quiet_NaN()};  ///< σ_min/0.664 (units)
  double bias_instability_tau_s{std::numeric_limits<double>::quiet_NaN()};  ///< τ of σ_min (s)
  int bias_instability_index{-1};
  bool bias_instability_is_bound{false};  ///< σ_min is the last point: B ≤ bias_instability
};

/// Reads `curve` (see AllanReadout). white_alpha in (0, 1): the two-sided level of the per-point
/// check of the −1/2 range (default 0.1 %). Throws std::invalid_argument for an inconsistent
/// curve (vector sizes differ) or white_alpha outside (0, 1).
AllanReadout read_allan(const AllanCurve& curve, double white_alpha = 1e-3);

// ---------------------------------------------------------------------------------------------
// Density from a Welch PSD
// ---------------------------------------------------------------------------------------------

/// The white-noise density over a flat band of a Welch PSD (spectrum.hpp welch_psd).
/// The band's bins are f_k ∈ [band_low_Hz, band_high_Hz] with 2 ≤ k < L/2 (bins 0 and 1 carry
/// the segments' mean removal, L/2 is Nyquist). Choose the band well below the filter corner:
/// a single pole is 1 % low at f_−3dB/10 and 4 % at f_−3dB/5 in power.
///   mean_psd = mean of P_k over the M bins (units²/Hz, one-sided),  density = √mean_psd.
/// Degrees of freedom: each P_k has ν (welch_psd); neighbouring Hann bins correlate with
/// squared coefficients 4/9 (lag 1) and 1/36 (lag 2), so
///   ν_band = ν·M² / (M + 2(M−1)·4/9 + 2(M−2)/36)   (M ≥ 2; ν for M = 1).
struct PsdDensity {
  WelchPsd psd;                ///< the whole estimate, for the plot (f in Hz, P in units²/Hz)
  double band_low_Hz{0.0};     ///< first bin centre averaged (Hz)
  double band_high_Hz{0.0};    ///< last bin centre averaged (Hz)
  int bins{0};                 ///< M
  double mean_psd{0.0};        ///< units²/Hz, one-sided
  double density{0.0};         ///< √mean_psd (units/√Hz), one-sided
  double dof{0.0};             ///< ν_band
  double density_low{0.0};     ///< kNoiseConfidence interval of the density (units/√Hz)
  double density_high{0.0};
};

/// Welch PSD of y (segment_length a power of two, overlap as welch_psd) and its density over
/// [band_low_Hz, band_high_Hz]. Throws std::invalid_argument as welch_psd does, and when the
/// band is not 0 ≤ low < high ≤ fs/2 or holds no usable bin (the message gives the resolution).
PsdDensity psd_density(std::span<const double> y, double sample_rate_Hz, int segment_length,
                       double band_low_Hz, double band_high_Hz, double overlap = 0.5);

// ---------------------------------------------------------------------------------------------
// Everything `redlab noise` reports, per channel, with the conversion to µg made explicit
// ---------------------------------------------------------------------------------------------

/// A value in counts (or counts/√Hz, counts·√s) → µg (µg/√Hz, µg·√s), for a channel of scale
/// factor `scale_counts_per_mps2` (counts per m/s², > 0): value / scale / kGravity · 10⁶.
double to_micro_g(double value_counts, double scale_counts_per_mps2);

struct NoiseCharacterisationOptions {
  NoiseEstimateOptions noise{};
  /// Welch segment length (power of two); 0: the largest power of two ≤ N/8 and ≤ 65536.
  int psd_segment_length{0};
  double psd_overlap{0.5};
  double band_low_Hz{0.0};   ///< flat band for the PSD density (Hz); bins 0 and 1 always excluded
  /// Upper edge of the flat band (Hz), required > 0: well below the sensors' filter corner,
  /// e.g. f_−3dB/10 = 5 Hz for the ADXL-203 with 0.1 µF.
  double band_high_Hz{0.0};
  double white_alpha{1e-3};  ///< read_allan's per-point level
};

/// One channel's figures. Allan and PSD results are in counts; the *_ug fields are converted
/// with the channel's scale factor. The Allan-based ones are NaN when read_allan found no −1/2
/// range (allan_readout.white_found), which the caller reports rather than prints as a number.
struct ChannelNoiseFigures {
  AllanCurve allan;
  AllanReadout allan_readout;
  PsdDensity psd;
  double scale_counts_per_mps2{0.0};   ///< the factor the conversions used (counts per m/s²)
  double density_allan_ug_rtHz{std::numeric_limits<double>::quiet_NaN()};  ///< one-sided
  double density_psd_ug_rtHz{0.0};     ///< one-sided
  double white_sigma_1s_ug{std::numeric_limits<double>::quiet_NaN()};      ///< N (µg·√s)
  double bias_instability_ug{std::numeric_limits<double>::quiet_NaN()};    ///< (µg)
  double noise_rms_ug{0.0};            ///< √R_ii (µg)
};

struct NoiseCharacterisation {
  NoiseEstimate noise;                       ///< R (counts²), correlation, c
  std::vector<ChannelNoiseFigures> channels;  ///< one per row of the capture
};

/// R, c, Allan curve and readout, and PSD density of every channel of one still capture
/// (channels × samples, counts, at sample_rate_Hz). `scale_counts_per_mps2` has one entry per
/// channel (counts per m/s², > 0: a calibration's k_i or the nominal one). Throws
/// std::invalid_argument naming the channel or option that is wrong, and whatever the
/// functions above throw.
NoiseCharacterisation characterise_noise(const Eigen::MatrixXd& capture_counts, double sample_rate_Hz,
                                         const VecN& scale_counts_per_mps2,
                                         const NoiseCharacterisationOptions& options);

}  // namespace redlab::estimators
