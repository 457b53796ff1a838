#include "redlab/estimators/spectrum.hpp"

#include <cmath>
#include <utility>
#include <stdexcept>
#include <string>

#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

namespace {

bool is_power_of_two(std::size_t n) { return n != 0 && (n & (n - 1)) == 0; }

}  // namespace

void fft_radix2(std::span<std::complex<double>> data) {
  const std::size_t n = data.size();
  if (!is_power_of_two(n)) {
    throw std::invalid_argument("fft_radix2: length " + std::to_string(n) +
                                " is not a power of two");
  }
  // Bit-reversal permutation.
  for (std::size_t i = 1, j = 0; i < n; ++i) {
    std::size_t bit = n >> 1;
    for (; (j & bit) != 0; bit >>= 1) {
      j ^= bit;
    }
    j ^= bit;
    if (i < j) {
      std::swap(data[i], data[j]);
    }
  }
  // Butterflies; twiddles computed directly (no recurrence), so the error stays O(ε·log n).
  for (std::size_t len = 2; len <= n; len <<= 1) {
    const std::size_t half = len / 2;
    const double step = -2.0 * kPi / static_cast<double>(len);
    for (std::size_t k = 0; k < half; ++k) {
      const std::complex<double> w = std::polar(1.0, step * static_cast<double>(k));
      for (std::size_t start = 0; start < n; start += len) {
        const std::complex<double> u = data[start + k];
        const std::complex<double> v = data[start + k + half] * w;
        data[start + k] = u + v;
        data[start + k + half] = u - v;
      }
    }
  }
}

WelchPsd welch_psd(std::span<const double> x, double fs_hz, int segment_length, double overlap) {
  if (!(fs_hz > 0.0) || !std::isfinite(fs_hz)) {
    throw std::invalid_argument("welch_psd: fs_hz = " + number_text(fs_hz) +
                                " (sample rate, Hz) must be positive and finite");
  }
  if (segment_length < 4 || !is_power_of_two(static_cast<std::size_t>(segment_length))) {
    throw std::invalid_argument("welch_psd: segment_length = " + std::to_string(segment_length) +
                                " must be a power of two ≥ 4");
  }
  const std::size_t L = static_cast<std::size_t>(segment_length);
  if (x.size() < L) {
    throw std::invalid_argument("welch_psd: the record has " + std::to_string(x.size()) +
                                " samples, fewer than segment_length = " +
                                std::to_string(segment_length));
  }
  if (!(overlap >= 0.0 && overlap < 1.0)) {
    throw std::invalid_argument("welch_psd: overlap = " + number_text(overlap) +
                                " must be in [0, 1)");
  }
  const long overlap_samples = std::lround(overlap * static_cast<double>(segment_length));
  const std::size_t S = static_cast<std::size_t>(segment_length - overlap_samples);
  if (S < 1) {
    throw std::invalid_argument("welch_psd: overlap = " + number_text(overlap) +
                                " leaves a step of less than one sample");
  }
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (!std::isfinite(x[i])) {
      throw std::invalid_argument("welch_psd: sample x[" + std::to_string(i) + "] is not finite");
    }
  }
  const std::size_t K = (x.size() - L) / S + 1;

  std::vector<double> w(L);
  double U = 0.0;
  for (std::size_t n = 0; n < L; ++n) {
    const double s = std::sin(kPi * static_cast<double>(n) / static_cast<double>(L));
    w[n] = s * s;
    U += w[n] * w[n];
  }

  const std::size_t bins = L / 2 + 1;
  WelchPsd out;
  out.segments = static_cast<int>(K);
  out.resolution_hz = fs_hz / static_cast<double>(L);
  out.frequency_hz.resize(bins);
  out.psd.assign(bins, 0.0);
  out.degrees_of_freedom.resize(bins);

  std::vector<std::complex<double>> buf(L);
  for (std::size_t seg = 0; seg < K; ++seg) {
    const double* xs = x.data() + seg * S;
    double mean = 0.0;
    for (std::size_t n = 0; n < L; ++n) {
      mean += xs[n];
    }
    mean /= static_cast<double>(L);
    for (std::size_t n = 0; n < L; ++n) {
      buf[n] = (xs[n] - mean) * w[n];
    }
    fft_radix2(buf);
    for (std::size_t k = 0; k < bins; ++k) {
      out.psd[k] += std::norm(buf[k]);
    }
  }

  // ν from the window overlap correlation ρ(m) (Welch 1967).
  const double Kd = static_cast<double>(K);
  double denom = 1.0;
  for (std::size_t m = 1; m < K && m * S < L; ++m) {
    double r = 0.0;
    for (std::size_t n = 0; n + m * S < L; ++n) {
      r += w[n] * w[n + m * S];
    }
    r /= U;
    denom += 2.0 * (1.0 - static_cast<double>(m) / Kd) * r * r;
  }
  const double nu = 2.0 * Kd / denom;

  for (std::size_t k = 0; k < bins; ++k) {
    const bool edge = k == 0 || k == L / 2;
    out.frequency_hz[k] = static_cast<double>(k) * out.resolution_hz;
    out.psd[k] *= (edge ? 1.0 : 2.0) / (fs_hz * U * Kd);
    out.degrees_of_freedom[k] = edge ? 0.5 * nu : nu;
  }
  return out;
}

}  // namespace redlab::estimators
