// Welch PSD (spectrum.hpp): scaling on signals of known spectrum (a bin-centred sinusoid, white
// noise), the degrees of freedom it reports, the FFT against a direct DFT, and bad inputs.

#include <gtest/gtest.h>

#include <cmath>
#include <complex>
#include <cstdio>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "redlab/estimators/spectrum.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {
namespace {


std::vector<double> white(std::size_t n, double sigma, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.0, sigma);
  std::vector<double> x(n);
  for (double& v : x) {
    v = normal(rng);
  }
  return x;
}

TEST(WelchPsd, BinCentredSinusoidTotalsHalfAmplitudeSquaredInItsBin) {
  const double fs = 1000.0;   // Hz
  const int L = 1024;
  const int k0 = 100;
  const double A = 2.0;       // units
  const double f0 = k0 * fs / L;
  std::vector<double> x(20000);
  for (std::size_t n = 0; n < x.size(); ++n) {
    x[n] = A * std::sin(kTwoPi * f0 * static_cast<double>(n) / fs + 0.3);
  }
  const WelchPsd p = welch_psd(x, fs, L);
  ASSERT_EQ(p.psd.size(), static_cast<std::size_t>(L / 2 + 1));
  EXPECT_DOUBLE_EQ(p.frequency_hz[k0], f0);
  double total = 0.0;
  std::size_t peak = 0;
  for (std::size_t k = 0; k < p.psd.size(); ++k) {
    total += p.psd[k] * p.resolution_hz;
    peak = p.psd[k] > p.psd[peak] ? k : peak;
  }
  EXPECT_EQ(peak, static_cast<std::size_t>(k0));
  // Exact: integer periods per segment, so mean removal and the window's sin⁴ harmonics at
  // bins ±1, ±2 do not touch a tone at bin 100 (rounding only).
  EXPECT_NEAR(total, A * A / 2.0, 1e-9);
  // Hann's transform is (−¼, ½, −¼)·L: the tone's power splits 1/6, 2/3, 1/6 over k0−1..k0+1.
  const double tone = A * A / 2.0 / p.resolution_hz;
  EXPECT_NEAR(p.psd[k0] / tone, 2.0 / 3.0, 1e-9);
  EXPECT_NEAR(p.psd[k0 - 1] / tone, 1.0 / 6.0, 1e-9);
  EXPECT_NEAR(p.psd[k0 + 1] / tone, 1.0 / 6.0, 1e-9);
  EXPECT_LT(p.psd[k0 + 2] / tone, 1e-20);
}

TEST(WelchPsd, OffBinSinusoidStillTotalsHalfAmplitudeSquared) {
  const double fs = 1000.0;
  const double A = 0.5;
  const double f0 = 123.4;  // between bins
  std::vector<double> x(1 << 16);
  for (std::size_t n = 0; n < x.size(); ++n) {
    x[n] = A * std::cos(kTwoPi * f0 * static_cast<double>(n) / fs);
  }
  const WelchPsd p = welch_psd(x, fs, 512);
  double total = 0.0;
  for (const double v : p.psd) {
    total += v * p.resolution_hz;
  }
  // The window-weighted mean square of a non-integer number of periods differs from A²/2 by
  // O(1/(f0·L/fs)) per segment, averaging out over segments; 1e-3 is a loose bound.
  std::printf("[ figures  ] off-bin tone: total / (A²/2) = %.6f\n", total / (A * A / 2.0));
  EXPECT_NEAR(total / (A * A / 2.0), 1.0, 1e-3);
}

TEST(WelchPsd, WhiteNoiseIsFlatAtTwoSigmaSquaredOverFs) {
  const double fs = 200.0;    // Hz
  const double sigma = 0.5;   // units
  const int L = 512;
  const std::vector<double> x = white(1 << 18, sigma, 7);
  const WelchPsd p = welch_psd(x, fs, L);
  const double level = 2.0 * sigma * sigma / fs;  // units²/Hz
  const double nu = p.degrees_of_freedom[2];
  // Per bin P/level ≈ χ²_ν/ν: mean of ln over M bins within 5 sd of −1/ν, sd from ψ′(ν/2) ≈ 2/ν
  // and the Hann bin correlation 1 + 2((2/3)² + (1/6)²) (see test_shaping_filter.cpp).
  const double lo = stats::chi2_threshold(1.0 - 0.0005, nu) / nu;
  const double hi = stats::chi2_threshold(0.0005, nu) / nu;
  double sum_log = 0.0;
  double sum_log2 = 0.0;
  int outside = 0;
  int M = 0;
  for (std::size_t k = 2; k + 1 < p.psd.size(); ++k) {
    const double lr = std::log(p.psd[k] / level);
    sum_log += lr;
    sum_log2 += lr * lr;
    outside += (p.psd[k] / level < lo || p.psd[k] / level > hi) ? 1 : 0;
    ++M;
  }
  const double mean = sum_log / M;
  const double var = sum_log2 / M - mean * mean;
  const double corr = 1.0 + 2.0 * (4.0 / 9.0 + 1.0 / 36.0);
  std::printf("[ figures  ] white: K %d, nu %.1f, mean ln-ratio %+.5f, var ln-ratio %.5f (2/nu "
              "%.5f), outside 99.9%%: %d of %d\n",
              p.segments, nu, mean, var, 2.0 / nu, outside, M);
  EXPECT_NEAR(mean, -1.0 / nu, 5.0 * std::sqrt(2.0 * corr / (nu * M)));
  EXPECT_LE(outside, M / 100 + 1);
  // The scatter of ln P across bins checks ν itself: var ≈ 2/ν; the sample variance of M
  // correlated values has relative sd ≈ √(2·corr/M) ≈ 0.12 for M = 253; bound 4 sd = 50 %.
  EXPECT_NEAR(var / (2.0 / nu), 1.0, 4.0 * std::sqrt(2.0 * corr / M));
  // Total power: Σ P·Δf ≈ σ² with sd σ²√(2/N) for the sample variance; 5 sd.
  double total = 0.0;
  for (const double v : p.psd) {
    total += v * p.resolution_hz;
  }
  const double n = static_cast<double>(x.size());
  EXPECT_NEAR(total, sigma * sigma, 5.0 * sigma * sigma * std::sqrt(2.0 / n));
}

TEST(WelchPsd, DegreesOfFreedomFollowWelchsFormula) {
  const std::vector<double> x = white(4096 + 1, 1.0, 3);
  // 50 % overlap, L = 256: K = (4097 − 256)/128 + 1 = 31; Hann ρ(1) = 1/6, ρ(m ≥ 2) = 0.
  const WelchPsd p = welch_psd(x, 1.0, 256, 0.5);
  EXPECT_EQ(p.segments, 31);
  const double K = 31.0;
  const double nu = 2.0 * K / (1.0 + 2.0 * (1.0 - 1.0 / K) / 36.0);
  EXPECT_NEAR(p.degrees_of_freedom[10], nu, 1e-9);
  EXPECT_NEAR(p.degrees_of_freedom[0], nu / 2.0, 1e-9);
  EXPECT_NEAR(p.degrees_of_freedom[128], nu / 2.0, 1e-9);
  // No overlap: independent segments, ν = 2K exactly.
  const WelchPsd q = welch_psd(x, 1.0, 256, 0.0);
  EXPECT_EQ(q.segments, 16);
  EXPECT_NEAR(q.degrees_of_freedom[10], 32.0, 1e-12);
}

TEST(WelchPsd, TotalEqualsWindowWeightedMeanSquare) {
  // Parseval, exactly: with no overlap Σ_k P_k·Δf = (1/K)Σ_seg Σ_n (w_n(x_n − x̄))² / Σ w_n².
  const std::vector<double> x = white(8 * 64, 1.3, 5);
  const WelchPsd p = welch_psd(x, 50.0, 64, 0.0);
  double expect = 0.0;
  double U = 0.0;
  for (int n = 0; n < 64; ++n) {
    const double s = std::sin(kPi * n / 64.0);
    U += s * s * s * s;
  }
  for (int seg = 0; seg < 8; ++seg) {
    double mean = 0.0;
    for (int n = 0; n < 64; ++n) mean += x[seg * 64 + n] / 64.0;
    for (int n = 0; n < 64; ++n) {
      const double s = std::sin(kPi * n / 64.0);
      const double v = s * s * (x[seg * 64 + n] - mean);
      expect += v * v / (8.0 * U);
    }
  }
  double total = 0.0;
  for (const double v : p.psd) total += v * p.resolution_hz;
  EXPECT_NEAR(total, expect, 1e-12 * expect);
}

TEST(Fft, MatchesDirectDft) {
  const std::vector<double> re = white(64, 1.0, 9);
  const std::vector<double> im = white(64, 1.0, 10);
  std::vector<std::complex<double>> a(64);
  for (int i = 0; i < 64; ++i) a[i] = {re[i], im[i]};
  std::vector<std::complex<double>> b = a;
  fft_radix2(b);
  for (int k = 0; k < 64; ++k) {
    std::complex<double> s = 0.0;
    for (int n = 0; n < 64; ++n) s += a[n] * std::polar(1.0, -kTwoPi * k * n / 64.0);
    EXPECT_LT(std::abs(s - b[k]), 1e-12) << k;
  }
  std::vector<std::complex<double>> bad(48);
  EXPECT_THROW(fft_radix2(bad), std::invalid_argument);
}

TEST(WelchPsd, RejectsBadInputsNamingThem) {
  const std::vector<double> x = white(2048, 1.0, 1);
  auto expect_names = [&](auto&& call, const std::string& name) {
    try {
      call();
      ADD_FAILURE() << "no exception; expected one naming " << name;
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find(name), std::string::npos) << e.what();
    }
  };
  expect_names([&] { welch_psd(x, 100.0, 1000); }, "segment_length");
  expect_names([&] { welch_psd(x, 100.0, 2); }, "segment_length");
  expect_names([&] { welch_psd(x, 100.0, 4096); }, "segment_length");
  expect_names([&] { welch_psd(x, 0.0, 256); }, "fs_hz");
  expect_names([&] { welch_psd(x, 100.0, 256, 1.0); }, "overlap");
  expect_names([&] { welch_psd(x, 100.0, 256, -0.1); }, "overlap");
  std::vector<double> y = x;
  y[17] = std::nan("");
  expect_names([&] { welch_psd(y, 100.0, 256); }, "x[17]");
}

}  // namespace
}  // namespace redlab::estimators
