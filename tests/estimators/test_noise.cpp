// Noise characterisation (noise.hpp), against processes of known truth: the fast Allan deviation
// against the definition's double loop; the Allan curve of white noise (level, slope and the
// scatter its degrees of freedom predict); R against a known R within Wishart's sampling error;
// c of AR(1)+white data (the sensors' process) through the variance of segment means; the PSD
// density; the reading of the curve; the µg conversion; bad inputs.
//
// Truth process, as the simulated sensors (rig/docs/sensor-models.md): x_t = φx_{t−1} + σ_AR·
// √(1−φ²)·z_t (a first-order filter sampled exactly, started stationary) plus white noise of sd
// σ_w (the quantisation), φ = e^{−2π·50 Hz/fs}.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <vector>

#include "redlab/estimators/noise.hpp"
#include "redlab/estimators/random.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {
namespace {

constexpr double kFilterCorner_Hz = 50.0;  // ADXL-203 with 0.1 µF
constexpr double kAr1Sd_counts = 12.8;     // its noise in 16-bit counts at 5 V (≈ 0.98 mg)
const double kQuantisationSd_counts = std::sqrt(1.0 / 12.0);

/// AR(1) + white noise and its exact second-order properties.
struct Ar1PlusWhite {
  double phi{0.0};
  double sd_ar{1.0};
  double sd_white{0.0};

  static Ar1PlusWhite sensor_at(double fs_Hz) {
    return {std::exp(-2.0 * kPi * kFilterCorner_Hz / fs_Hz), kAr1Sd_counts, kQuantisationSd_counts};
  }
  double variance() const { return sd_ar * sd_ar + sd_white * sd_white; }
  double autocovariance(long long k) const {
    return k == 0 ? variance() : sd_ar * sd_ar * std::pow(phi, static_cast<double>(std::llabs(k)));
  }
  /// Σ_k ρ(k) over all lags.
  double c() const { return 1.0 + 2.0 * sd_ar * sd_ar / variance() * phi / (1.0 - phi); }
  /// Exact variance of the mean of n consecutive samples.
  double variance_of_mean(long long n) const {
    double v = variance();
    for (long long k = 1; k < n; ++k) {
      v += 2.0 * (1.0 - static_cast<double>(k) / static_cast<double>(n)) * autocovariance(k);
    }
    return v / static_cast<double>(n);
  }
  /// One-sided PSD of the sampled process (units²/Hz).
  double psd(double f_Hz, double fs_Hz) const {
    const double w = 2.0 * kPi * f_Hz / fs_Hz;
    return 2.0 / fs_Hz *
           (sd_ar * sd_ar * (1.0 - phi * phi) / (1.0 - 2.0 * phi * std::cos(w) + phi * phi) +
            sd_white * sd_white);
  }
  /// Exact Allan variance at factor m: (Var(W) − Cov(W₁, W₂))/m² for window sums W of m samples.
  double avar(long long m) const {
    double var_w = static_cast<double>(m) * variance();
    for (long long k = 1; k < m; ++k) {
      var_w += 2.0 * static_cast<double>(m - k) * autocovariance(k);
    }
    double cov = 0.0;
    for (long long d = 1; d < 2 * m; ++d) {
      cov += static_cast<double>(std::min(d, 2 * m - d)) * autocovariance(d);
    }
    return (var_w - cov) / (static_cast<double>(m) * static_cast<double>(m));
  }

  /// Fills `row` with offset + process, stationary from the first sample.
  template <typename Row>
  void fill(Row&& row, double offset, SimRng& rng) const {
    const double drive = sd_ar * std::sqrt(1.0 - phi * phi);
    double x = sd_ar * rng.normal();
    for (Eigen::Index t = 0; t < row.size(); ++t) {
      if (t > 0) {
        x = phi * x + drive * rng.normal();
      }
      row(t) = offset + x + sd_white * rng.normal();
    }
  }
};

std::vector<double> to_vector(const Eigen::RowVectorXd& r) { return std::vector<double>(r.data(), r.data() + r.size()); }

double max_relative_difference(const AllanCurve& a, const AllanCurve& b) {
  EXPECT_EQ(a.factor, b.factor);
  double worst = 0.0;
  for (std::size_t k = 0; k < a.adev.size() && k < b.adev.size(); ++k) {
    worst = std::max(worst, std::abs(a.adev[k] / b.adev[k] - 1.0));
  }
  return worst;
}

// ---- fast against direct -------------------------------------------------------------------

TEST(AllanDeviation, FastMatchesTheDefinitionsDoubleLoopTo1e9OnDriftingCounts) {
  // 16-bit counts around mid-scale with the sensor's noise, a slow drift (24 counts over the
  // record, twice the noise) and a step: the raw running sum would reach 4e8 counts and lose 8
  // digits to cancellation at m = 1; the offset-removed, compensated one keeps ~13.
  const long long n = 12001;  // odd, so every lane width leaves a tail
  const Ar1PlusWhite p = Ar1PlusWhite::sensor_at(500.0);
  Eigen::MatrixXd X(3, n);
  SimRng rng(91);
  for (int c = 0; c < 3; ++c) {
    p.fill(X.row(c), 32768.0 + 1000.0 * c, rng);
    for (long long t = 0; t < n; ++t) {
      X(c, t) = std::round(X(c, t) + 0.002 * static_cast<double>(t) + (t > n / 2 ? 5.0 : 0.0));
    }
  }
  const std::vector<AllanCurve> fast = allan_deviation(X, 500.0);
  ASSERT_EQ(fast.size(), 3U);
  double worst = 0.0;
  for (int c = 0; c < 3; ++c) {
    const std::vector<double> y = to_vector(X.row(c));
    const AllanCurve direct = allan_deviation_direct(y, 500.0);
    const AllanCurve single = allan_deviation(y, 500.0);
    ASSERT_EQ(direct.factor.size(), 12U);  // m = 1 … 2048: 4·2048 ≤ 12001 < 4·4096
    EXPECT_EQ(direct.factor.back(), 2048);
    EXPECT_EQ(direct.terms.back(), n - 2 * 2048 + 1);
    worst = std::max({worst, max_relative_difference(fast[static_cast<std::size_t>(c)], direct),
                      max_relative_difference(single, direct)});
  }
  std::printf("[ figures  ] fast vs direct, 3 × 12001 drifting counts: max relative difference %.2e\n", worst);
  EXPECT_LT(worst, 1e-9);
}

TEST(AllanDeviation, FastMatchesDirectForEveryChannelCountAndLargeOffsets) {
  // Every lane layout of the kernel (1, 2, 3, 5, 8, 16 channels), an odd length so the tails are
  // used, and non-integer data at an offset of 1e7 with a ramp.
  const long long n = 3001;
  const Ar1PlusWhite p = Ar1PlusWhite::sensor_at(2000.0);
  SimRng rng(5);
  double worst = 0.0;
  for (const int C : {1, 2, 3, 5, 8, 16}) {
    Eigen::MatrixXd X(C, n);
    for (int c = 0; c < C; ++c) {
      p.fill(X.row(c), 1e7 * (c + 1), rng);
      for (long long t = 0; t < n; ++t) {
        X(c, t) += 0.01 * static_cast<double>(t);
      }
    }
    const std::vector<AllanCurve> fast = allan_deviation(X, 2000.0);
    ASSERT_EQ(static_cast<int>(fast.size()), C);
    for (int c = 0; c < C; ++c) {
      const AllanCurve direct = allan_deviation_direct(to_vector(X.row(c)), 2000.0);
      worst = std::max(worst, max_relative_difference(fast[static_cast<std::size_t>(c)], direct));
    }
  }
  std::printf("[ figures  ] fast vs direct, 1–16 channels at 1e7 offset: max relative difference %.2e\n", worst);
  EXPECT_LT(worst, 1e-9);
}

TEST(AllanDeviation, OctaveFactorsStopAtAQuarterOfTheRecord) {
  EXPECT_TRUE(allan_octave_factors(3).empty());
  EXPECT_EQ(allan_octave_factors(4), (std::vector<long long>{1}));
  EXPECT_EQ(allan_octave_factors(3'600'000).size(), 20U);  // m ≤ 2^19 = 524288 ≤ 900000
  EXPECT_EQ(allan_octave_factors(3'600'000).back(), 524288);
  EXPECT_EQ(allan_octave_factors(1000, 16), (std::vector<long long>{1, 2, 4, 8, 16}));
  // At m = 1 for white samples the n = N − 1 differences are MA(1) with ρ(1) = −1/2, so
  // Var(Σt²)/(EΣt²)² = (3n − 1)/n², i.e. ν = 2n²/(3n − 1) exactly; the approximation is 2N/3 − 8/9.
  const double n = 999.0;
  EXPECT_NEAR(allan_edf_white(1000, 1), 2.0 * n * n / (3.0 * n - 1.0), 1e-3 * 666.0);
}

// ---- white noise: level, slope, degrees of freedom -------------------------------------------

TEST(AllanDeviation, WhiteNoiseIsUnbiasedAndScattersAsItsDegreesOfFreedomSay) {
  // σ̂²(m)/σ²(m) over 300 records of 4096 white samples: mean 1 within 4 sd of a mean of 300
  // (sd √(2/(ν·300))), and variance 2/ν within 4 sd of a sample variance of 300 values of
  // χ²_ν/ν (relative sd √((2 + 12/ν)/300): the excess kurtosis of χ²_ν is 12/ν).
  constexpr int kRecords = 300;
  constexpr long long kN = 4096;
  constexpr double kSd = 2.0;
  const Ar1PlusWhite white{0.0, kSd, 0.0};
  const std::vector<long long> factors = allan_octave_factors(kN);
  std::vector<double> sum(factors.size(), 0.0);
  std::vector<double> sum2(factors.size(), 0.0);
  SimRng rng(2024);
  Eigen::RowVectorXd y(kN);
  for (int r = 0; r < kRecords; ++r) {
    white.fill(y, 0.0, rng);
    const AllanCurve a = allan_deviation(to_vector(y), 100.0);
    for (std::size_t k = 0; k < factors.size(); ++k) {
      const double ratio = a.adev[k] * a.adev[k] / (kSd * kSd / static_cast<double>(factors[k]));
      sum[k] += ratio;
      sum2[k] += ratio * ratio;
    }
  }
  for (std::size_t k = 0; k < factors.size(); ++k) {
    const double nu = allan_edf_white(kN, factors[k]);
    const double mean = sum[k] / kRecords;
    const double var = (sum2[k] - kRecords * mean * mean) / (kRecords - 1);
    std::printf("[ figures  ] white m %5lld: nu %7.1f  mean ratio %.4f  var·nu/2 %.3f\n", factors[k], nu, mean,
                var * nu / 2.0);
    EXPECT_NEAR(mean, 1.0, 4.0 * std::sqrt(2.0 / (nu * kRecords))) << "m = " << factors[k];
    EXPECT_NEAR(var * nu / 2.0, 1.0, 4.0 * std::sqrt((2.0 + 12.0 / nu) / kRecords)) << "m = " << factors[k];
  }
}

TEST(AllanReadout, WhiteNoiseGivesSlopeMinusHalfAtItsDensity) {
  // One long white record: one-sided density √(2σ²/fs) = 0.2828 units/√Hz at σ = 2, fs = 100 Hz.
  constexpr long long kN = 1 << 18;
  constexpr double kFs = 100.0;
  constexpr double kSd = 2.0;
  const Ar1PlusWhite white{0.0, kSd, 0.0};
  SimRng rng(77);
  Eigen::RowVectorXd y(kN);
  white.fill(y, 100.0, rng);
  const AllanCurve a = allan_deviation(to_vector(y), kFs);
  const AllanReadout r = read_allan(a);
  ASSERT_TRUE(r.white_found);
  const double density = std::sqrt(2.0 * kSd * kSd / kFs);
  std::printf("[ figures  ] white: range %d..%d of %zu, slope %.4f ± %.4f, density %.5f (truth %.5f, se bound "
              "%.5f)\n",
              r.white_first, r.white_last, a.adev.size(), r.white_slope, r.white_slope_se, r.white_density, density,
              std::sqrt(2.0) * r.white_sigma_1s_se);
  // Every point is white: the range should be (nearly) the whole curve; at the 0.1 % level per
  // point a few of the 16 may fall out at the ends.
  EXPECT_LE(r.white_first, 1);
  EXPECT_GE(r.white_last, static_cast<int>(a.adev.size()) - 3);
  // Slope: the independence SE is ≈ √2 too small for overlapping octaves; 4 × √2 × SE.
  EXPECT_NEAR(r.white_slope, -0.5, 4.0 * std::sqrt(2.0) * r.white_slope_se);
  // Level: the SE is an upper bound; 4 of it.
  EXPECT_NEAR(r.white_density, density, 4.0 * std::sqrt(2.0) * r.white_sigma_1s_se);
  EXPECT_NEAR(r.white_sigma_1s * std::sqrt(2.0), r.white_density, 1e-15);
  ASSERT_EQ(r.white_line.size(), a.tau_s.size());
  EXPECT_NEAR(r.white_line[3], r.white_sigma_1s / std::sqrt(a.tau_s[3]), 1e-15);
  EXPECT_EQ(r.local_slope.size(), a.tau_s.size() - 1);
}

TEST(AllanReadout, WhiteLevelOfTheSensorProcessIsUnbiasedAndItsErrorBoundHolds) {
  // 150 records of 20 000 samples of the 500 Hz sensor process (40 s). z_N = (N̂ − N)/SE: the
  // SE is an upper bound, so sd(z_N) ≤ 1 (within the sampling of a 150-value sd, +4·1/√300), and
  // N̂ unbiased: mean z_N within 4·sd/√150. The slope's z uses the independence SE, ≈ √2 small:
  // its mean within 4 sd/√150, its sd below 2.
  constexpr int kRecords = 150;
  const double fs = 500.0;
  const Ar1PlusWhite p = Ar1PlusWhite::sensor_at(fs);
  const double N = std::sqrt(p.variance() * p.c() / fs);
  SimRng rng(515);
  Eigen::RowVectorXd y(20000);
  std::vector<double> zn;
  std::vector<double> zs;
  for (int r = 0; r < kRecords; ++r) {
    p.fill(y, 32768.0, rng);
    const AllanReadout a = read_allan(allan_deviation(to_vector(y), fs));
    ASSERT_TRUE(a.white_found);
    zn.push_back((a.white_sigma_1s - N) / a.white_sigma_1s_se);
    zs.push_back((a.white_slope + 0.5) / a.white_slope_se);
  }
  const auto mean_sd = [](const std::vector<double>& v) {
    double m = 0.0;
    for (const double x : v) m += x;
    m /= static_cast<double>(v.size());
    double s = 0.0;
    for (const double x : v) s += (x - m) * (x - m);
    return std::pair<double, double>{m, std::sqrt(s / static_cast<double>(v.size() - 1))};
  };
  const auto [mn, sn] = mean_sd(zn);
  const auto [ms, ss] = mean_sd(zs);
  std::printf("[ figures  ] sensor 500 Hz, %d records: z(N) mean %+.3f sd %.3f; z(slope) mean %+.3f sd %.3f\n",
              kRecords, mn, sn, ms, ss);
  EXPECT_LT(sn, 1.0 + 4.0 / std::sqrt(2.0 * kRecords));
  EXPECT_NEAR(mn, 0.0, 4.0 * sn / std::sqrt(kRecords));
  EXPECT_NEAR(ms, 0.0, 4.0 * ss / std::sqrt(kRecords));
  EXPECT_LT(ss, 2.0);
}

TEST(AllanReadout, RangeStopsAtTheFilterBendAndTheRandomWalkRise) {
  // Exact curve (no estimation noise) of the 500 Hz sensor process plus a rate random walk
  // K²τ/3 that crosses the white level at τ = 200 s, with the ν of a 1-hour record. The range
  // must start where the filter's φ^m terms have died out (φ = 0.53: a few samples), end before
  // the crossing, and give the white level and the bend β/N² = 3Σkγ(k)/(fs·Σγ(k)) (4.5 ms).
  const double fs = 500.0;
  const long long n = 1'800'000;
  const Ar1PlusWhite p = Ar1PlusWhite::sensor_at(fs);
  const double white_level = 2.0 * p.variance() * p.c() / fs / 2.0;  // N² = S₁/2 = R·c/fs
  const double rw = 3.0 * white_level / (200.0 * 200.0);             // K² with K²τ/3 = N²/τ at 200 s
  AllanCurve a;
  a.sample_rate_Hz = fs;
  a.samples = n;
  a.factor = allan_octave_factors(n);
  for (const long long m : a.factor) {
    const double tau = static_cast<double>(m) / fs;
    a.tau_s.push_back(tau);
    a.adev.push_back(std::sqrt(p.avar(m) + rw * tau / 3.0));
    a.edf.push_back(allan_edf_white(n, m));
    a.terms.push_back(n - 2 * m + 1);
  }
  const AllanReadout r = read_allan(a);
  ASSERT_TRUE(r.white_found);
  const double tau_first = a.tau_s[static_cast<std::size_t>(r.white_first)];
  const double tau_last = a.tau_s[static_cast<std::size_t>(r.white_last)];
  std::printf("[ figures  ] exact curve: range τ %.4f s .. %.1f s, N %.6f (truth %.6f)\n", tau_first, tau_last,
              r.white_sigma_1s, std::sqrt(white_level));
  // m = 1, 2 (φ^m ≥ 0.28) must be out; m ≥ 16 (φ^m ≤ 4e-5) must be in.
  EXPECT_GE(r.white_first, 2);
  EXPECT_LE(r.white_first, 4);
  EXPECT_LT(tau_last, 200.0);
  EXPECT_GT(tau_last, 10.0);
  // The exact curve leaves only the dropped φ^m terms and the random walk's share: 1e-3.
  EXPECT_NEAR(r.white_sigma_1s / std::sqrt(white_level), 1.0, 1e-3);
  const double B = p.sd_ar * p.sd_ar * p.phi / ((1.0 - p.phi) * (1.0 - p.phi));  // Σ k·γ(k)
  const double bend = 3.0 * B / (fs * p.variance() * p.c());
  std::printf("[ figures  ] exact curve: bend %.3f ms (truth %.3f ms)\n", 1e3 * r.white_bend_s, 1e3 * bend);
  EXPECT_NEAR(r.white_bend_s / bend, 1.0, 0.02);
  // The random walk lifts the end: the minimum is inside the curve, not a bound.
  EXPECT_FALSE(r.bias_instability_is_bound);
  const std::size_t kmin = static_cast<std::size_t>(r.bias_instability_index);
  EXPECT_DOUBLE_EQ(r.bias_instability, a.adev[kmin] / 0.664);
  EXPECT_DOUBLE_EQ(r.bias_instability_tau_s, a.tau_s[kmin]);
  EXPECT_EQ(*std::min_element(a.adev.begin(), a.adev.end()), a.adev[kmin]);
  // Local slopes: −1/2 in the middle, rising past 0 at the end.
  EXPECT_NEAR(r.local_slope[10], -0.5, 0.01);
  EXPECT_GT(r.local_slope.back(), 0.0);
}

TEST(AllanReadout, WhiteOnlyCurveFallsToItsLastPointSoBiasInstabilityIsABound) {
  AllanCurve a;
  a.sample_rate_Hz = 100.0;
  a.samples = 1 << 16;
  a.factor = allan_octave_factors(a.samples);
  for (const long long m : a.factor) {
    a.tau_s.push_back(static_cast<double>(m) / 100.0);
    a.adev.push_back(0.3 / std::sqrt(a.tau_s.back()));
    a.edf.push_back(allan_edf_white(a.samples, m));
  }
  const AllanReadout r = read_allan(a);
  EXPECT_TRUE(r.white_found);
  EXPECT_EQ(r.white_first, 0);
  EXPECT_EQ(r.white_last, static_cast<int>(a.adev.size()) - 1);
  EXPECT_NEAR(r.white_sigma_1s, 0.3, 1e-12);
  // Exact points carry no ln-bias, so the slope's correction for it shows: a third of its SE.
  EXPECT_NEAR(r.white_slope, -0.5, 0.5 * r.white_slope_se);
  EXPECT_TRUE(r.bias_instability_is_bound);
  EXPECT_EQ(r.bias_instability_index, static_cast<int>(a.adev.size()) - 1);
  // No −1/2 region: a flat curve (pure flicker floor) of high precision.
  for (double& s : a.adev) {
    s = 0.01;
  }
  const AllanReadout flat = read_allan(a);
  EXPECT_FALSE(flat.white_found);
  EXPECT_TRUE(std::isnan(flat.white_density));
  EXPECT_TRUE(std::isnan(flat.white_line.front()));
}

// ---- R against a known R -------------------------------------------------------------------------

TEST(NoiseEstimate, RMatchesAKnownRWithinItsWishartError) {
  // 4 correlated white channels, 3 segments of 500, 800 and 1200 samples at different offsets,
  // 200 seeds. z = (R̂_ij − R_ij)/SE_ij for the 10 distinct entries: mean 0 within 4/√200 and
  // sd 1 within 4 × 1/√(2·199) per entry; the reported SE matches Wishart's
  // √((R_ij² + R_ii R_jj)/dof) at the true R within 5 % on average (κ ≈ 1 + O(M/N) for white).
  constexpr int kSeeds = 200;
  constexpr int C = 4;
  Eigen::Matrix4d L;
  L << 3.0, 0.0, 0.0, 0.0,  //
      1.0, 2.0, 0.0, 0.0,   //
      -0.5, 0.7, 1.5, 0.0,  //
      0.2, 0.0, 0.9, 4.0;
  const Eigen::Matrix4d R = L * L.transpose();
  const std::vector<Eigen::Index> lengths{500, 800, 1200};
  std::vector<std::vector<double>> z(C * C);
  double se_ratio_sum = 0.0;
  int se_ratio_count = 0;
  SimRng rng(404);
  for (int s = 0; s < kSeeds; ++s) {
    std::vector<Eigen::MatrixXd> segs;
    for (std::size_t g = 0; g < lengths.size(); ++g) {
      Eigen::MatrixXd X(C, lengths[g]);
      for (Eigen::Index t = 0; t < X.cols(); ++t) {
        Eigen::Vector4d w;
        for (int c = 0; c < C; ++c) {
          w(c) = rng.normal();
        }
        X.col(t) = L * w + Eigen::Vector4d::Constant(1000.0 * static_cast<double>(g + 1));
      }
      segs.push_back(std::move(X));
    }
    const NoiseEstimate e = estimate_noise(segs, 200.0);
    ASSERT_EQ(e.samples, 2500);
    ASSERT_EQ(e.model.dof, 2497.0);
    EXPECT_TRUE(e.unconverged_channels.empty());
    for (int i = 0; i < C; ++i) {
      EXPECT_DOUBLE_EQ(e.correlation(i, i), 1.0);
      for (int j = i; j < C; ++j) {
        z[static_cast<std::size_t>(i * C + j)].push_back((e.model.R(i, j) - R(i, j)) / e.R_se(i, j));
        se_ratio_sum += e.R_se(i, j) / std::sqrt((R(i, j) * R(i, j) + R(i, i) * R(j, j)) / e.model.dof);
        ++se_ratio_count;
      }
    }
  }
  for (int i = 0; i < C; ++i) {
    for (int j = i; j < C; ++j) {
      const std::vector<double>& v = z[static_cast<std::size_t>(i * C + j)];
      double m = 0.0;
      for (const double x : v) m += x;
      m /= static_cast<double>(v.size());
      double sd = 0.0;
      for (const double x : v) sd += (x - m) * (x - m);
      sd = std::sqrt(sd / static_cast<double>(v.size() - 1));
      std::printf("[ figures  ] R(%d,%d): z mean %+.3f sd %.3f\n", i, j, m, sd);
      EXPECT_NEAR(m, 0.0, 4.0 / std::sqrt(kSeeds));
      EXPECT_NEAR(sd, 1.0, 4.0 / std::sqrt(2.0 * (kSeeds - 1)));
    }
  }
  const double se_ratio = se_ratio_sum / se_ratio_count;
  std::printf("[ figures  ] reported SE / Wishart SE at the true R: %.4f\n", se_ratio);
  EXPECT_NEAR(se_ratio, 1.0, 0.05);
}

// ---- c of the sensors' process ---------------------------------------------------------------------

struct CCase {
  double fs_Hz;
  int segments;
  Eigen::Index segment_length;
};

void check_c(const CCase& k, int seeds, std::uint64_t seed) {
  const Ar1PlusWhite p = Ar1PlusWhite::sensor_at(k.fs_Hz);
  const double c_true = p.c();
  const double var_mean_true = p.variance_of_mean(k.segment_length);
  double c_sum = 0.0;
  double c_sum2 = 0.0;
  double se_sum = 0.0;
  double predicted_sum = 0.0;   // Σ R̂·ĉ/n
  double means_sum2 = 0.0;      // Σ (x̄ − μ)² over segments and seeds
  int means = 0;
  SimRng rng(seed);
  for (int s = 0; s < seeds; ++s) {
    std::vector<Eigen::MatrixXd> segs;
    for (int g = 0; g < k.segments; ++g) {
      Eigen::MatrixXd X(1, k.segment_length);
      p.fill(X.row(0), 500.0 * g, rng);
      means_sum2 += std::pow(X.row(0).mean() - 500.0 * g, 2);
      ++means;
      segs.push_back(std::move(X));
    }
    const NoiseEstimate e = estimate_noise(segs, k.fs_Hz);
    EXPECT_TRUE(e.unconverged_channels.empty());
    c_sum += e.model.c(0);
    c_sum2 += e.model.c(0) * e.model.c(0);
    se_sum += e.c_se(0);
    predicted_sum += e.model.R(0, 0) * e.model.c(0) / static_cast<double>(k.segment_length);
  }
  const double c_mean = c_sum / seeds;
  const double c_sd = std::sqrt((c_sum2 - seeds * c_mean * c_mean) / (seeds - 1));
  const double se_mean = se_sum / seeds;
  const double predicted = predicted_sum / seeds;
  const double empirical = means_sum2 / means;
  std::printf("[ figures  ] c at %.0f Hz, %d × %ld: truth %.4f, mean %.4f (%+.2f %%), sd %.4f, reported se %.4f; "
              "Var(mean): exact %.5f, predicted R̂ĉ/n %.5f, empirical %.5f over %d means\n",
              k.fs_Hz, k.segments, static_cast<long>(k.segment_length), c_true, c_mean, 100.0 * (c_mean / c_true - 1.0),
              c_sd, se_mean, var_mean_true, predicted, empirical, means);
  // Bias: Sokal's truncation costs ≈ e^{−6} = 0.25 % of c and the mean-removal correction
  // leaves O(M/n)²; allow 1.5 % plus 4 sd of the mean of `seeds` estimates.
  EXPECT_NEAR(c_mean / c_true, 1.0, 0.015 + 4.0 * c_sd / c_true / std::sqrt(seeds));
  // The reported SE is the asymptotic Madras–Sokal one; it must describe the spread to 25 %
  // (the sample sd of 200–300 values is itself good to ±5 % at 1 sd).
  EXPECT_NEAR(se_mean / c_sd, 1.0, 0.25);
  // R̂ĉ/n is what the calibration fit uses for Var(mean): within 2 % of the exact finite-n value
  // (its own scatter over the seeds is ≤ 1 %).
  EXPECT_NEAR(predicted / var_mean_true, 1.0, 0.02);
  // The empirical variance of the means: χ²_{means}/means around the exact value, 4 sd.
  EXPECT_NEAR(empirical / var_mean_true, 1.0, 4.0 * std::sqrt(2.0 / means));
}

TEST(NoiseEstimate, IntegratedAutocorrelationOfTheSensorAt500HzGivesTheVarianceOfMeans) {
  check_c({500.0, 2, 5000}, 250, 11);  // c = 3.29
}

TEST(NoiseEstimate, IntegratedAutocorrelationAt2000HzInShortSegmentsIsCorrectedForTheirMeans) {
  // c = 12.8, window ≈ 40 lags in 400-sample segments: the uncorrected estimate would be low by
  // (2M + 1 − c)/n ≈ 17 %.
  check_c({2000.0, 10, 400}, 200, 12);
}

TEST(NoiseEstimate, WhiteNoiseHasUnitC) {
  const Ar1PlusWhite white{0.0, 1.0, 0.0};
  SimRng rng(8);
  Eigen::MatrixXd X(2, 20000);
  white.fill(X.row(0), 0.0, rng);
  white.fill(X.row(1), 0.0, rng);
  const NoiseEstimate e = estimate_noise(X, 100.0);
  for (int c = 0; c < 2; ++c) {
    EXPECT_NEAR(e.model.c(c), 1.0, 4.0 * e.c_se(c));
    EXPECT_LE(e.window[static_cast<std::size_t>(c)], 10);  // M ≥ 6·τ_int ≈ 3 at once
    EXPECT_NEAR(e.effective_dof(c), e.model.dof, 0.01 * e.model.dof);
  }
}

// ---- PSD density -----------------------------------------------------------------------------------

TEST(PsdDensity, WhiteNoiseDensityIsCoveredByItsIntervalAsOftenAsItsConfidence) {
  // 200 records of 2^14 white samples (σ = 3, fs = 500 Hz, density √(2σ²/fs) = 0.19 /√Hz),
  // L = 1024, band 0–50 Hz (101 bins): the truth inside the 68.3 % interval in 68.3 % ±
  // 4 × √(0.683·0.317/200) = ±13 % of the records, and the mean density within 4 sd.
  constexpr int kRecords = 200;
  const Ar1PlusWhite white{0.0, 3.0, 0.0};
  const double truth = std::sqrt(2.0 * 9.0 / 500.0);
  SimRng rng(33);
  Eigen::RowVectorXd y(1 << 14);
  int covered = 0;
  double sum = 0.0;
  double sd_rel = 0.0;
  int bins = 0;
  for (int r = 0; r < kRecords; ++r) {
    white.fill(y, 7.0, rng);
    const PsdDensity d = psd_density(to_vector(y), 500.0, 1024, 0.0, 50.0);
    covered += d.density_low <= truth && truth <= d.density_high ? 1 : 0;
    sum += d.density;
    sd_rel = 0.5 * std::sqrt(2.0 / d.dof);
    bins = d.bins;
  }
  const double coverage = static_cast<double>(covered) / kRecords;
  std::printf("[ figures  ] PSD white: %d bins, coverage %.3f, mean density / truth %.4f (sd of one %.4f)\n", bins,
              coverage, sum / kRecords / truth, sd_rel);
  EXPECT_EQ(bins, 101);  // Δf = 500/1024 = 0.488 Hz: k = 2..102 lie within [0, 50] Hz
  EXPECT_NEAR(coverage, kNoiseConfidence, 4.0 * std::sqrt(0.683 * 0.317 / kRecords));
  EXPECT_NEAR(sum / kRecords / truth, 1.0, 4.0 * sd_rel / std::sqrt(kRecords) + 1e-3);
}

TEST(PsdDensity, SensorProcessBelowTheCornerAgreesWithTheAllanWhiteLevel) {
  // 500 Hz sensor process, 200 s: PSD over 0–5 Hz against the exact band mean of the sampled
  // process's PSD, and the Allan −1/2 level against √(S₁(0)) = √(2·R·c/fs); both 4 sd.
  const double fs = 500.0;
  const Ar1PlusWhite p = Ar1PlusWhite::sensor_at(fs);
  SimRng rng(123);
  Eigen::RowVectorXd y(100000);
  p.fill(y, 32768.0, rng);
  const std::vector<double> v = to_vector(y);
  const PsdDensity d = psd_density(v, fs, 4096, 0.0, 5.0);
  double band = 0.0;
  for (std::size_t k = 2; k < d.psd.psd.size(); ++k) {
    const double f = d.psd.frequency_hz[k];
    if (f >= d.band_low_Hz && f <= d.band_high_Hz) band += p.psd(f, fs);
  }
  band /= d.bins;
  const AllanReadout r = read_allan(allan_deviation(v, fs));
  const double s0 = std::sqrt(p.psd(0.0, fs));
  std::printf("[ figures  ] sensor 500 Hz: PSD density %.4f (truth %.4f, %d bins, dof %.0f), Allan density %.4f "
              "(truth %.4f, range %d..%d), √(2Rc/fs) %.4f\n",
              d.density, std::sqrt(band), d.bins, d.dof, r.white_density, s0, r.white_first, r.white_last,
              std::sqrt(2.0 * p.variance() * p.c() / fs));
  EXPECT_NEAR(std::sqrt(2.0 * p.variance() * p.c() / fs), s0, 1e-12 * s0);  // S₁(0) = 2Rc/fs
  EXPECT_NEAR(d.density / std::sqrt(band), 1.0, 4.0 * 0.5 * std::sqrt(2.0 / d.dof));
  ASSERT_TRUE(r.white_found);
  EXPECT_NEAR(r.white_density / s0, 1.0, 4.0 * r.white_sigma_1s_se / r.white_sigma_1s);
}

// ---- everything per channel, units ---------------------------------------------------------------

TEST(NoiseCharacterisation, ConvertsEveryFigureWithTheScaleFactorItIsGiven) {
  // ADXL-203 at 5 V on a 16-bit ratiometric ADC: 1 count = 5 V/65536 = 76.29 µV = 76.29 µg, so
  // the scale is (1 V/g)/(76.29 µV)/g = 1336.4 counts per m/s².
  const double lsb_V = 5.0 / 65536.0;
  const double k = 1.0 / (lsb_V * kGravity);
  EXPECT_NEAR(to_micro_g(1.0, k), lsb_V * 1e6, 1e-9);
  const double fs = 500.0;
  const Ar1PlusWhite p = Ar1PlusWhite::sensor_at(fs);
  SimRng rng(6);
  Eigen::MatrixXd X(2, 30000);
  p.fill(X.row(0), 32768.0, rng);
  p.fill(X.row(1), 30000.0, rng);
  VecN scale(2);
  scale << k, 2.0 * k;
  NoiseCharacterisationOptions o;
  o.band_high_Hz = 5.0;
  const NoiseCharacterisation n = characterise_noise(X, fs, scale, o);
  ASSERT_EQ(n.channels.size(), 2U);
  for (int c = 0; c < 2; ++c) {
    const ChannelNoiseFigures& f = n.channels[static_cast<std::size_t>(c)];
    EXPECT_EQ(f.scale_counts_per_mps2, scale(c));
    EXPECT_DOUBLE_EQ(f.density_psd_ug_rtHz, f.psd.density / scale(c) / kGravity * 1e6);
    EXPECT_DOUBLE_EQ(f.density_allan_ug_rtHz, f.allan_readout.white_density / scale(c) / kGravity * 1e6);
    EXPECT_DOUBLE_EQ(f.noise_rms_ug, std::sqrt(n.noise.model.R(c, c)) / scale(c) / kGravity * 1e6);
    EXPECT_EQ(f.psd.psd.frequency_hz.size(), 1024U + 1U);  // L = 2048 ≤ 30000/8 = 3750 < 4096
    EXPECT_EQ(f.allan.factor, allan_octave_factors(30000));
  }
  // The same noise read through twice the scale is half as many µg.
  EXPECT_NEAR(n.channels[1].density_psd_ug_rtHz / n.channels[0].density_psd_ug_rtHz, 0.5, 0.1);
  // At this scale one count is one LSB = 76.29 µg, so a density in counts/√Hz is that many
  // LSB-sized µg per √Hz.
  EXPECT_NEAR(n.channels[0].density_psd_ug_rtHz, n.channels[0].psd.density * lsb_V * 1e6, 1e-9);
}

// ---- bad inputs ------------------------------------------------------------------------------------

template <typename F>
std::string message_of(F&& f) {
  try {
    f();
  } catch (const std::invalid_argument& e) {
    return e.what();
  }
  return "(no exception)";
}

TEST(NoiseEstimate, BadInputsAreRefusedNamingSegmentChannelAndSample) {
  Eigen::MatrixXd a = Eigen::MatrixXd::Random(3, 100);
  Eigen::MatrixXd b = Eigen::MatrixXd::Random(2, 100);
  const std::vector<Eigen::MatrixXd> mixed{a, b};
  EXPECT_NE(message_of([&] { estimate_noise(mixed, 100.0); }).find("segment 1 has 2 rows"), std::string::npos);
  Eigen::MatrixXd nan = a;
  nan(2, 5) = std::nan("");
  EXPECT_NE(message_of([&] { estimate_noise(nan, 100.0); }).find("segment 0, channel 2, sample 5 is nan"),
            std::string::npos);
  Eigen::MatrixXd stuck = a;
  stuck.row(1).setConstant(32768.0);
  EXPECT_NE(message_of([&] { estimate_noise(stuck, 100.0); }).find("channel 1 is constant"), std::string::npos);
  EXPECT_NE(message_of([&] { estimate_noise(a, 0.0); }).find("sample_rate_Hz = 0"), std::string::npos);
  EXPECT_NE(message_of([&] { estimate_noise(std::vector<Eigen::MatrixXd>{}, 100.0); }).find("no segment"),
            std::string::npos);
  EXPECT_NE(message_of([&] { estimate_noise(Eigen::MatrixXd::Random(2, 5), 100.0); }).find("5 samples"),
            std::string::npos);
  // A ±5-count square wave at Nyquist over unit noise: ρ(k) = (−1)^k·25/26, so the window
  // closes at M = 1 with c = 1 − 2·25/26 < 0 → refused.
  Eigen::MatrixXd nyquist(1, 2000);
  SimRng rng(1);
  for (Eigen::Index t = 0; t < nyquist.cols(); ++t) {
    nyquist(0, t) = (t % 2 == 0 ? 5.0 : -5.0) + rng.normal();
  }
  EXPECT_NE(message_of([&] { estimate_noise(nyquist, 100.0); }).find("anti-correlated"), std::string::npos);
}

TEST(AllanDeviation, BadInputsAreRefusedNamingChannelAndSample) {
  Eigen::MatrixXd X = Eigen::MatrixXd::Random(4, 64);
  X(3, 17) = INFINITY;
  EXPECT_NE(message_of([&] { allan_deviation(X, 100.0); }).find("channel 3, sample 17 is inf"), std::string::npos);
  const std::vector<double> three{1.0, 2.0, 3.0};
  EXPECT_NE(message_of([&] { allan_deviation(three, 100.0); }).find("3 samples"), std::string::npos);
  EXPECT_NE(message_of([&] { allan_deviation_direct(three, 100.0); }).find("3 samples"), std::string::npos);
  const std::vector<double> y(64, 1.0);
  EXPECT_NE(message_of([&] { allan_deviation(y, -1.0); }).find("sample_rate_Hz = -1"), std::string::npos);
  EXPECT_NE(message_of([&] { allan_deviation(Eigen::MatrixXd::Random(17, 64), 100.0); }).find("17 rows"),
            std::string::npos);
  EXPECT_NE(message_of([&] { psd_density(y, 100.0, 16, 10.0, 5.0); }).find("band [10, 5]"), std::string::npos);
  EXPECT_NE(message_of([&] { psd_density(y, 100.0, 16, 0.0, 10.0); }).find("no usable bin"), std::string::npos);
  VecN scale(4);
  scale << 1.0, 1.0, -2.0, 1.0;
  NoiseCharacterisationOptions o;
  o.band_high_Hz = 5.0;
  EXPECT_NE(message_of([&] { characterise_noise(Eigen::MatrixXd::Random(4, 64), 100.0, scale, o); })
                .find("scale_counts_per_mps2[2] = -2"),
            std::string::npos);
  scale(2) = 1.0;
  o.band_high_Hz = 0.0;
  EXPECT_NE(message_of([&] { characterise_noise(Eigen::MatrixXd::Random(4, 64), 100.0, scale, o); })
                .find("band_high_Hz = 0 must be set"),
            std::string::npos);
}

}  // namespace
}  // namespace redlab::estimators
