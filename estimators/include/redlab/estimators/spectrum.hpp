#pragma once
/// Welch's averaged-periodogram estimate of a one-sided power spectral density.
///
/// The record x (units, sampled at fs_hz) is cut into K segments of L = segment_length samples
/// that start every S = L − round(overlap·L) samples, K = ⌊(N − L)/S⌋ + 1. Each segment has its
/// own mean removed, is multiplied by the periodic Hann window w_n = sin²(πn/L), and transformed
/// by a radix-2 FFT (written here; L must be a power of two). The estimate at f_k = k·fs/L,
/// k = 0..L/2, is
///   P_k = (c_k / (fs·U·K)) Σ_segments |X_k|²,   U = Σ w_n²,   c_k = 2 (0 < k < L/2), 1 otherwise,
/// ONE-SIDED in units²/Hz: Σ_k P_k·Δf = the window-weighted mean square (≈ variance), Δf = fs/L.
/// Unit white noise of variance σ² gives P_k ≈ 2σ²/fs; a sinusoid A·sin(2πf₀t) at a bin centre
/// puts A²/2 in total into bins k₀−1, k₀, k₀+1 (shares 1/6, 2/3, 1/6 for Hann).
/// The mean removal biases bins 0 and 1 (the window's spectrum spans ±1 bin): do not use them.
///
/// Equivalent degrees of freedom (Welch 1967; Percival & Walden 1993, eq. 292b), valid where the
/// spectrum is locally flat across a few bins: P_k ≈ S(f_k)·χ²_ν/ν with
///   ν = 2K / (1 + 2 Σ_{m=1}^{K−1} (1 − m/K)·ρ(m)²),   ρ(m) = Σ_n w_n w_{n+mS} / U,
/// computed from the actual window and step (Hann at 50 % overlap: ρ(1) = 1/6, ν ≈ 1.89·K).
/// For k = 0 and k = L/2 each segment contributes one real square, so ν is halved there.
///
/// Pure: no state, no I/O; allocates its result and one work buffer.

#include <complex>
#include <span>
#include <vector>

namespace redlab::estimators {

/// Result of welch_psd. All vectors have L/2 + 1 entries.
struct WelchPsd {
  std::vector<double> frequency_hz;        ///< f_k = k·fs/L (Hz)
  std::vector<double> psd;                 ///< P_k (units²/Hz), one-sided
  std::vector<double> degrees_of_freedom;  ///< ν of each P_k (dimensionless)
  int segments = 0;                        ///< K
  double resolution_hz = 0.0;              ///< Δf = fs/L (Hz)
};

/// Welch PSD of x sampled at fs_hz (Hz). Throws std::invalid_argument unless fs_hz > 0 and finite,
/// segment_length is a power of two ≥ 4 and ≤ x.size(), 0 ≤ overlap < 1 with a step of at least
/// one sample, and every sample is finite.
WelchPsd welch_psd(std::span<const double> x, double fs_hz, int segment_length,
                   double overlap = 0.5);

/// In-place radix-2 decimation-in-time FFT, X_k = Σ_n x_n e^{−2πjkn/L}. data.size() must be a
/// power of two (throws std::invalid_argument otherwise).
void fft_radix2(std::span<std::complex<double>> data);

}  // namespace redlab::estimators
