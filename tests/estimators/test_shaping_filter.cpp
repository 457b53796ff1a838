// Shaping filters (shaping_filter.hpp): the targets' spectra and variances, the exact
// discretisation (autocovariance at lags k·dt, discrete poles e^{s·dt}, model PSD = aliased
// PSD), and seeded simulations whose Welch PSD and sample variance are held to the target within
// tolerances derived from the estimators' own sampling distributions.

#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>

#include <algorithm>
#include <cmath>
#include <complex>
#include <cstdio>
#include <functional>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "redlab/estimators/shaping_filter.hpp"
#include "redlab/estimators/spectrum.hpp"
#include "redlab/estimators/stats.hpp"

namespace redlab::estimators {
namespace {

constexpr double kDt = 1e-3;                // s: 1 kHz sampling in every simulation
constexpr std::size_t kSamples = 1u << 18;  // samples per simulated record
constexpr int kSegment = 1024;              // Welch segment length (Δf ≈ 0.98 Hz)

/// Power correlation of Hann-windowed periodogram bins one and two bins apart, (2/3)² and
/// (1/6)² (the DFT of sin⁴ has coefficients 3/8, 1/4, 1/16). The variance of a mean over M bins
/// of a locally flat spectrum is therefore (var per bin)·kBinCorrelation/M.
constexpr double kBinCorrelation = 1.0 + 2.0 * (4.0 / 9.0 + 1.0 / 36.0);

/// One record from `filter`, started stationary, driven by seeded N(0,1) draws.
std::vector<double> simulate(ShapingFilter& filter, std::size_t n, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<double> z(static_cast<std::size_t>(filter.order()));
  for (double& v : z) {
    v = normal(rng);
  }
  EXPECT_TRUE(filter.reset_stationary(z));
  std::vector<double> y(n);
  for (double& v : y) {
    v = filter.step(normal(rng));
  }
  return y;
}

/// Welch estimate vs the aliased target spectrum, bin by bin (P_k/S_d(f_k) ≈ χ²_ν/ν).
struct RatioStats {
  int bins = 0;
  double nu = 0.0;
  double mean_log = 0.0;        ///< mean of ln(P_k/S_d(f_k))
  double var_log = 0.0;         ///< scatter of ln(P_k/S_d(f_k)) over bins (≈ 2/ν)
  double outside = 0.0;         ///< fraction of bins outside the two-sided 99.9 % χ²_ν/ν interval
  double worst_low = 1.0;       ///< smallest ratio
  double worst_high = 1.0;      ///< largest ratio
};

/// Bins 2..L/2−1 (0 and 1 are biased by the per-segment mean removal, L/2 has ν/2) where the
/// target is within 60 dB of its peak: further down, Hann leakage from the peak (sidelobes
/// ≈ −31 dB falling 18 dB/octave) would be a bias, not the χ² scatter being tested.
RatioStats compare(const WelchPsd& est, const std::function<double(double)>& target) {
  double peak = 0.0;
  for (const double f : est.frequency_hz) {
    peak = std::max(peak, target(f));
  }
  RatioStats s;
  s.nu = est.degrees_of_freedom[2];
  const double lo = stats::chi2_threshold(1.0 - 0.0005, s.nu) / s.nu;
  const double hi = stats::chi2_threshold(0.0005, s.nu) / s.nu;
  int out = 0;
  double sum_log = 0.0;
  double sum_log2 = 0.0;
  for (std::size_t k = 2; k + 1 < est.psd.size(); ++k) {
    const double t = target(est.frequency_hz[k]);
    if (t < 1e-6 * peak) {
      continue;
    }
    const double r = est.psd[k] / t;
    sum_log += std::log(r);
    sum_log2 += std::log(r) * std::log(r);
    out += (r < lo || r > hi) ? 1 : 0;
    s.worst_low = std::min(s.worst_low, r);
    s.worst_high = std::max(s.worst_high, r);
    ++s.bins;
  }
  s.mean_log = sum_log / s.bins;
  s.var_log = sum_log2 / s.bins - s.mean_log * s.mean_log;
  s.outside = static_cast<double>(out) / s.bins;
  return s;
}

/// The statistical assertions shared by every target.
///  - mean log-ratio: E ln(χ²_ν/ν) = ψ(ν/2) − ln(ν/2) ≈ −1/ν, var ln(χ²_ν/ν) = ψ′(ν/2) ≈ 2/ν;
///    over M bins with Hann bin correlation the mean has sd √(2·kBinCorrelation/(ν·M)).
///    Bound: 5 sd around −1/ν (two-sided false-failure probability 6e-7).
///  - fraction outside the 99.9 % interval: expectation 0.1 %; allowed 1 %, i.e. ~5 of ~500
///    bins: with outliers arriving in pairs of correlated bins, P(≥ 3 pairs | mean 0.25) ≈ 2e-3.
void expect_matches(const WelchPsd& est, const ShapingFilter& filter, const char* what) {
  const RatioStats s = compare(est, [&](double f) { return filter.discrete_psd(f); });
  const double sd_mean = std::sqrt(2.0 * kBinCorrelation / (s.nu * s.bins));
  std::printf("[ figures  ] %s: bins %d, nu %.1f, mean ln-ratio %+.5f (bound %.5f), outside "
              "99.9%%: %.4f, worst ratios %.3f / %.3f, var ln-ratio·nu/2 %.3f\n",
              what, s.bins, s.nu, s.mean_log, 5.0 * sd_mean, s.outside, s.worst_low,
              s.worst_high, s.var_log * s.nu / 2.0);
  EXPECT_GE(s.bins, 300) << what;
  EXPECT_NEAR(s.mean_log, -1.0 / s.nu, 5.0 * sd_mean) << what;
  EXPECT_LE(s.outside, 0.01) << what;
}

/// Σ_k r_k² over all lags (units⁴) from the discrete model, until the terms are negligible.
double sum_squared_autocovariance(const ShapingFilter& f) {
  const double r0 = f.model_variance();
  double total = r0 * r0;
  ShapingVec v = f.transition() * f.stationary_covariance() * f.output().transpose() +
                 f.input() * f.feedthrough();
  for (int k = 1; k < 1000000; ++k) {
    const double r = f.output().dot(v);
    total += 2.0 * r * r;
    if (k > 10 && std::abs(r) < 1e-9 * r0 && v.norm() < 1e-9 * std::sqrt(r0)) {
      break;
    }
    v = (f.transition() * v).eval();
  }
  return total;
}

/// Sample variance vs variance(). For a Gaussian process Var(s²) ≈ (2/N)·Σ_k r_k² (Bartlett),
/// i.e. 2σ⁴/N_eff with N_eff the effective number of independent samples. Bound: 5 sd.
void expect_sample_variance(const std::vector<double>& y, const ShapingFilter& f,
                            const char* what) {
  double mean = 0.0;
  for (const double v : y) {
    mean += v;
  }
  mean /= static_cast<double>(y.size());
  double var = 0.0;
  for (const double v : y) {
    var += (v - mean) * (v - mean);
  }
  var /= static_cast<double>(y.size() - 1);
  const double sd = std::sqrt(2.0 * sum_squared_autocovariance(f) / static_cast<double>(y.size()));
  const double n_eff = 2.0 * f.variance() * f.variance() / (sd * sd);
  std::printf("[ figures  ] %s: sample variance / variance() = %.5f (5 sd = %.5f, N_eff %.0f)\n",
              what, var / f.variance(), 5.0 * sd / f.variance(), n_eff);
  EXPECT_NEAR(var, f.variance(), 5.0 * sd) << what;
}

void run_statistical_check(ShapingFilter filter, std::uint64_t seed, const char* what) {
  const std::vector<double> y = simulate(filter, kSamples, seed);
  expect_matches(welch_psd(y, 1.0 / kDt, kSegment), filter, what);
  expect_sample_variance(y, filter, what);
}

/// max over f in (0, fs/2] of |model_psd/discrete_psd − 1|: the discrete model (Van Loan,
/// Riccati, innovations form) against the aliased sum of the continuous target.
/// Where the spectrum is more than 60 dB below its peak (a band-pass notch at f → 0) the error is
/// measured relative to 1e-6 of the peak instead: there both sides are differences of O(peak)
/// terms and rounding (~1e-13 of the peak, measured) is all that is left.
double worst_model_vs_aliased(const ShapingFilter& f) {
  const double nyquist = 0.5 / f.dt_s();
  std::vector<double> freq;
  std::vector<double> aliased;
  double peak = 0.0;
  for (int i = 1; i <= 400; ++i) {
    freq.push_back(nyquist * i / 400.0);
    aliased.push_back(f.discrete_psd(freq.back()));
    peak = std::max(peak, aliased.back());
  }
  double worst = 0.0;
  for (std::size_t i = 0; i < freq.size(); ++i) {
    const double err = std::abs(f.model_psd(freq[i]) - aliased[i]);
    worst = std::max(worst, err / std::max(aliased[i], 1e-6 * peak));
  }
  return worst;
}

RationalPsd multiply(const RationalPsd& a, const RationalPsd& b) {
  auto mul = [](const std::vector<double>& x, const std::vector<double>& y) {
    std::vector<double> r(x.size() + y.size() - 1, 0.0);
    for (std::size_t i = 0; i < x.size(); ++i) {
      for (std::size_t j = 0; j < y.size(); ++j) {
        r[i + j] += x[i] * y[j];
      }
    }
    return r;
  };
  return {mul(a.numerator, b.numerator), mul(a.denominator, b.denominator)};
}

/// A 4th-order PSD given by its coefficients: two resonances (30 Hz, ζ 0.2; 120 Hz, ζ 0.05) and
/// a zero pair at 60 Hz in ω² (numerator 1 + ω²/ω_z², units²/Hz scale 1e-3).
RationalPsd fourth_order_rational() {
  const double wz = kTwoPi * 60.0;
  const RationalPsd zero{{1e-3, 1e-3 / (wz * wz)}, {1.0}};
  const RationalPsd r1 = OscillatorPsd(1.0, 30.0, 0.2).rational();
  const RationalPsd r2 = OscillatorPsd(1.0, 120.0, 0.05).rational();
  RationalPsd p = multiply(multiply(zero, RationalPsd{{1.0}, r1.denominator}),
                           RationalPsd{{1.0}, r2.denominator});
  // Normalise the denominator to a_0 = 1, so S(0) = 1e-3 units²/Hz.
  const double a0 = p.denominator[0];
  for (double& c : p.denominator) c /= a0;
  return p;
}

/// ∫₀^∞ S df by the trapezoid rule on a log grid of 400 000 points from 1e-4 to 1e6 Hz plus the
/// analytic ends (S flat below, ∝ f^{−2r} above): an independent check of the Lyapunov variance.
double quadrature_variance(const RationalPsd& p) {
  const double f0 = 1e-4;
  const double f1 = 1e6;
  const int n = 400000;
  double sum = evaluate_psd(p, 0.0) * f0;
  double prev_f = f0;
  double prev_s = evaluate_psd(p, f0);
  for (int i = 1; i <= n; ++i) {
    const double f = f0 * std::pow(f1 / f0, static_cast<double>(i) / n);
    const double s = evaluate_psd(p, f);
    sum += 0.5 * (s + prev_s) * (f - prev_f);
    prev_f = f;
    prev_s = s;
  }
  const int r = static_cast<int>(p.denominator.size() - p.numerator.size());
  sum += prev_s * f1 / (2.0 * r - 1.0);
  return sum;
}

template <class F>
void expect_invalid(F&& make, const std::string& names) {
  try {
    make();
    ADD_FAILURE() << "no exception; expected one naming " << names;
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find(names), std::string::npos)
        << "message \"" << e.what() << "\" does not name " << names;
  }
}

// --- targets ---

TEST(ShapingTargets, RationalFormsReproduceTheAnalyticPsdAndVariance) {
  const MarkovPsd markov(0.3, 0.02);
  const OscillatorPsd osc(2.0, 40.0, 0.05);
  const BandLimitedPsd lowpass(1.5, 0.0, 80.0, 4);
  const BandLimitedPsd bandpass(0.7, 20.0, 100.0, 2);
  auto check = [](const auto& t, const char* what) {
    for (const double f : {0.0, 0.5, 7.0, 20.0, 39.0, 44.7, 100.0, 480.0}) {
      EXPECT_NEAR(evaluate_psd(t.rational(), f) / t.psd(f), 1.0, 1e-10) << what << " f " << f;
    }
    // Lyapunov variance of the spectral factor vs the analytic σ².
    EXPECT_NEAR(rational_psd_variance(t.rational()) / t.variance(), 1.0, 1e-9) << what;
  };
  // The band-pass PSD is zero at f = 0; compare there by difference.
  EXPECT_EQ(bandpass.psd(0.0), 0.0);
  check(markov, "markov");
  check(osc, "oscillator");
  check(lowpass, "low-pass");
  for (const double f : {0.5, 7.0, 20.0, 44.7, 100.0, 480.0}) {
    EXPECT_NEAR(evaluate_psd(bandpass.rational(), f) / bandpass.psd(f), 1.0, 1e-9) << f;
  }
  EXPECT_NEAR(rational_psd_variance(bandpass.rational()) / bandpass.variance(), 1.0, 1e-9);
}

TEST(ShapingTargets, RationalTargetVarianceMatchesQuadrature) {
  const RationalTargetPsd target(fourth_order_rational());
  const double quad = quadrature_variance(target.rational());
  std::printf("[ figures  ] 4th-order rational: Lyapunov variance %.9g, quadrature %.9g\n",
              target.variance(), quad);
  // Trapezoid on 4e5 log-spaced points: relative error ~ (h²/12)·|S''/S| ≲ 1e-7 here.
  EXPECT_NEAR(target.variance() / quad, 1.0, 1e-6);
}

TEST(ShapingTargets, RejectsBadParametersNamingThem) {
  expect_invalid([] { MarkovPsd(0.0, 1.0); }, "sigma");
  expect_invalid([] { MarkovPsd(-1.0, 1.0); }, "sigma");
  expect_invalid([] { MarkovPsd(1.0, 0.0); }, "tau_s");
  expect_invalid([] { MarkovPsd(1.0, std::nan("")); }, "tau_s");
  expect_invalid([] { OscillatorPsd(1.0, 0.0, 0.1); }, "natural_frequency_hz");
  expect_invalid([] { OscillatorPsd(1.0, 10.0, 0.0); }, "damping");
  expect_invalid([] { OscillatorPsd(-2.0, 10.0, 0.1); }, "sigma");
  expect_invalid([] { BandLimitedPsd(1.0, 50.0, 50.0, 2); }, "f_low_hz");
  expect_invalid([] { BandLimitedPsd(1.0, 60.0, 50.0, 2); }, "f_low_hz");
  expect_invalid([] { BandLimitedPsd(1.0, -1.0, 50.0, 2); }, "f_low_hz");
  expect_invalid([] { BandLimitedPsd(0.0, 0.0, 50.0, 2); }, "sigma");
  expect_invalid([] { BandLimitedPsd(1.0, 0.0, 50.0, 0); }, "order");
  expect_invalid([] { BandLimitedPsd(1.0, 0.0, 50.0, 9); }, "kMaxShapingOrder");
  expect_invalid([] { BandLimitedPsd(1.0, 10.0, 50.0, 5); }, "band-pass");
}

TEST(ShapingTargets, RejectsInvalidRationalPsdNamingTheProblem) {
  // Pole on the real axis: 1/(ω² − 1).
  expect_invalid([] { validate_rational_psd({{1.0}, {-1.0, 1.0}}); }, "pole");
  expect_invalid([] { validate_rational_psd({{1.0}, {0.0, 1.0}}); }, "denominator[0]");
  // Resonance with zero damping: (ω² − 4)² has a double real-axis root.
  expect_invalid([] { validate_rational_psd({{1.0}, {16.0, -8.0, 1.0}}); }, "pole");
  // Degrees: numerator as high as the denominator (infinite variance).
  expect_invalid([] { validate_rational_psd({{1.0, 1.0}, {1.0, 1.0}}); }, "deg(denominator)");
  expect_invalid([] { validate_rational_psd({{1.0}, {1.0}}); }, "deg(denominator)");
  // Order above the maximum.
  expect_invalid([] { validate_rational_psd({{1.0}, std::vector<double>(10, 1.0)}); },
                 "kMaxShapingOrder");
  // Sign: (ω² − 1)/(1 + ω⁶) is negative below 1 rad/s; −1/(1 + ω²) everywhere.
  expect_invalid([] { validate_rational_psd({{-1.0, 1.0}, {1.0, 0.0, 0.0, 1.0}}); },
                 "changes sign");
  expect_invalid([] { validate_rational_psd({{-1.0}, {1.0, 1.0}}); }, "numerator[0]");
  expect_invalid([] { validate_rational_psd({{0.0, 0.0}, {1.0, 1.0}}); }, "numerator");
  expect_invalid([] { validate_rational_psd({{1.0}, {1.0, std::nan("")}}); }, "denominator[1]");
  expect_invalid([] { RationalTargetPsd({{1.0}, {-1.0, 1.0}}); }, "pole");
  expect_invalid([] { ShapingFilter({{1.0}, {1.0, 1.0}}, 0.0); }, "dt_s");
  // A double real-axis zero is fine: S ≥ 0 with S(1/2π Hz) = 0.
  EXPECT_NO_THROW(validate_rational_psd({{1.0, -2.0, 1.0}, {1.0, 1.0, 1.0, 1.0}}));
}

// --- exact discretisation ---

TEST(ShapingFilterExact, MarkovIsAnAr1WithCoefficientExpMinusDtOverTau) {
  const double tau = 0.01;
  const MarkovPsd target(0.5, tau);
  const ShapingFilter f = ShapingFilter::discretise(target, kDt);
  ASSERT_EQ(f.order(), 1);
  EXPECT_NEAR(f.transition()(0, 0), std::exp(-kDt / tau), 1e-13);
  EXPECT_NEAR(f.autocovariance(1) / f.autocovariance(0), std::exp(-kDt / tau), 1e-12);
  EXPECT_NEAR(f.autocovariance(10) / f.autocovariance(0), std::exp(-10 * kDt / tau), 1e-12);
  EXPECT_NEAR(f.model_variance(), target.variance(), 1e-12);
  EXPECT_NEAR(f.poles()[0].real(), -1.0 / tau, 1e-9);
}

TEST(ShapingFilterExact, OscillatorReproducesTheContinuousAutocovarianceAtLagsOfDt) {
  const double sigma = 2.0;
  const double fn = 40.0;
  const double zeta = 0.05;
  const ShapingFilter f = ShapingFilter::discretise(OscillatorPsd(sigma, fn, zeta), kDt);
  const double wn = kTwoPi * fn;
  const double wd = wn * std::sqrt(1.0 - zeta * zeta);
  for (const int k : {0, 1, 3, 17, 100, 400}) {
    const double t = k * kDt;
    const double r = sigma * sigma * std::exp(-zeta * wn * t) *
                     (std::cos(wd * t) + zeta / std::sqrt(1.0 - zeta * zeta) * std::sin(wd * t));
    EXPECT_NEAR(f.autocovariance(k), r, 1e-10 * sigma * sigma) << "lag " << k;
  }
  // Discrete poles are e^{s·dt} of the continuous ones.
  const Eigen::EigenSolver<Eigen::MatrixXd> es(Eigen::MatrixXd(f.transition()));
  for (const std::complex<double> s : f.poles()) {
    const std::complex<double> z = std::exp(s * kDt);
    double nearest = 1e9;
    for (int i = 0; i < f.order(); ++i) {
      nearest = std::min(nearest, std::abs(es.eigenvalues()(i) - z));
    }
    EXPECT_LT(nearest, 1e-12);
  }
}

TEST(ShapingFilterExact, ModelPsdEqualsAliasedPsdForLightlyDampedAndEighthOrderFilters) {
  struct Case {
    const char* name;
    ShapingFilter filter;
  };
  const Case cases[] = {
      {"markov", ShapingFilter::discretise(MarkovPsd(0.5, 0.01), kDt)},
      {"oscillator zeta 0.05", ShapingFilter::discretise(OscillatorPsd(2.0, 40.0, 0.05), kDt)},
      {"oscillator zeta 0.002",
       ShapingFilter::discretise(OscillatorPsd(1.0, 123.0, 0.002), kDt)},
      {"oscillator near nyquist", ShapingFilter::discretise(OscillatorPsd(1.0, 450.0, 0.01), kDt)},
      {"low-pass N=8", ShapingFilter::discretise(BandLimitedPsd(1.0, 0.0, 100.0, 8), kDt)},
      {"band-pass N=2", ShapingFilter::discretise(BandLimitedPsd(0.7, 20.0, 100.0, 2), kDt)},
      // Oversampled: innovations variance d² ≈ 3e-5 of the state variance, where a plain
      // (non square-root) Riccati iteration stalls at ~1e-9.
      {"band-pass N=4, 10-50 Hz",
       ShapingFilter::discretise(BandLimitedPsd(1.0, 10.0, 50.0, 4), kDt)},
      {"band-pass N=2, 0.1-50 Hz",
       ShapingFilter::discretise(BandLimitedPsd(1.0, 0.1, 50.0, 2), kDt)},
      {"band-pass N=4 (order 8)",
       ShapingFilter::discretise(BandLimitedPsd(1.0, 30.0, 150.0, 4), kDt)},
      {"rational 4th order", ShapingFilter::discretise(RationalTargetPsd(fourth_order_rational()),
                                                       kDt)},
      {"rational 8th order, two zeta 0.003 resonances",
       ShapingFilter(multiply(multiply(OscillatorPsd(1.0, 50.0, 0.003).rational(),
                                       OscillatorPsd(1.0, 52.0, 0.003).rational()),
                              multiply(OscillatorPsd(1.0, 200.0, 0.3).rational(),
                                       OscillatorPsd(1.0, 350.0, 0.7).rational())),
                     kDt)},
  };
  for (const Case& c : cases) {
    const double worst = worst_model_vs_aliased(c.filter);
    const double var_err = std::abs(c.filter.model_variance() / c.filter.variance() - 1.0);
    std::printf("[ figures  ] %s: order %d, max |model/aliased - 1| = %.2e, |model var/var - 1| "
                "= %.2e\n",
                c.name, c.filter.order(), worst, var_err);
    // Both are exact up to rounding: the aliased sum is good to ~1e-9, the model to the
    // conditioning of the Lyapunov solve (∝ 1/ζ).
    EXPECT_LT(worst, 1e-6) << c.name;
    EXPECT_LT(var_err, 1e-7) << c.name;
  }
}

TEST(ShapingFilterExact, IllConditionedCoefficientSetsAreRejectedNotSynthesisedWrongly) {
  // Order-8 Butterworth band-pass over 0.3–50 Hz: its expanded ω² coefficients lose the poles.
  expect_invalid([] { ShapingFilter::discretise(BandLimitedPsd(1.0, 0.3, 50.0, 4), kDt); },
                 "ShapingFilter");
}

// --- statistics of simulated records ---

TEST(ShapingFilterSimulation, MarkovWelchPsdSampleVarianceAndLagOneCorrelation) {
  const double tau = 0.01;
  ShapingFilter f = ShapingFilter::discretise(MarkovPsd(0.5, tau), kDt);
  const std::vector<double> y = simulate(f, kSamples, 11);
  expect_matches(welch_psd(y, 1.0 / kDt, kSegment), f, "markov");
  expect_sample_variance(y, f, "markov");
  // Lag-1 sample correlation of an AR(1): sd ≈ √((1 − ρ²)/N) (Bartlett). Bound: 5 sd.
  double c0 = 0.0;
  double c1 = 0.0;
  for (std::size_t i = 0; i + 1 < y.size(); ++i) {
    c0 += y[i] * y[i];
    c1 += y[i] * y[i + 1];
  }
  const double rho = std::exp(-kDt / tau);
  EXPECT_NEAR(c1 / c0, rho, 5.0 * std::sqrt((1.0 - rho * rho) / static_cast<double>(y.size())));
}

TEST(ShapingFilterSimulation, OscillatorWelchPsdAndVarianceMatchTarget) {
  run_statistical_check(ShapingFilter::discretise(OscillatorPsd(2.0, 40.0, 0.1), kDt), 12,
                        "oscillator");
}

TEST(ShapingFilterSimulation, LowPassWelchPsdAndVarianceMatchTarget) {
  run_statistical_check(ShapingFilter::discretise(BandLimitedPsd(1.5, 0.0, 120.0, 4), kDt), 13,
                        "low-pass N=4");
}

TEST(ShapingFilterSimulation, BandPassWelchPsdAndVarianceMatchTarget) {
  run_statistical_check(ShapingFilter::discretise(BandLimitedPsd(0.7, 20.0, 100.0, 2), kDt), 14,
                        "band-pass N=2");
}

TEST(ShapingFilterSimulation, FourthOrderRationalWelchPsdAndVarianceMatchTarget) {
  run_statistical_check(ShapingFilter::discretise(RationalTargetPsd(fourth_order_rational()), kDt),
                        15, "rational 4th order");
}

TEST(ShapingFilterSimulation, StatisticsDetectAWrongFilter) {
  // The same record checked against a target 10 % off in σ: the mean log-ratio must leave its
  // bound (it moves by ln 1.21 ≈ 0.19, the bound is ≈ 0.014), so the checks above can fail.
  ShapingFilter f = ShapingFilter::discretise(OscillatorPsd(2.0, 40.0, 0.1), kDt);
  const ShapingFilter wrong = ShapingFilter::discretise(OscillatorPsd(2.2, 40.0, 0.1), kDt);
  const std::vector<double> y = simulate(f, kSamples, 12);
  const RatioStats s =
      compare(welch_psd(y, 1.0 / kDt, kSegment), [&](double fr) { return wrong.discrete_psd(fr); });
  EXPECT_GT(std::abs(s.mean_log + 1.0 / s.nu),
            5.0 * std::sqrt(2.0 * kBinCorrelation / (s.nu * s.bins)));
}

TEST(ShapingFilterState, ResetToZeroStartsAtZeroAndStationaryResetNeedsOrderDraws) {
  ShapingFilter f = ShapingFilter::discretise(BandLimitedPsd(1.0, 0.0, 50.0, 3), kDt);
  EXPECT_EQ(f.order(), 3);
  const std::vector<double> few{0.1, 0.2};
  EXPECT_FALSE(f.reset_stationary(few));
  f.reset();
  // With zero state, the first output is d·w.
  EXPECT_DOUBLE_EQ(f.step(1.0), f.feedthrough());
  f.reset();
  EXPECT_DOUBLE_EQ(f.step(0.0), 0.0);
  // The stationary covariance of the innovations state satisfies Π = ΦΠΦᵀ + ggᵀ.
  const ShapingMat& Phi = f.transition();
  const ShapingMat residual = Phi * f.stationary_covariance() * Phi.transpose() +
                              f.input() * f.input().transpose() - f.stationary_covariance();
  EXPECT_LT(residual.cwiseAbs().maxCoeff(), 1e-10);
}

}  // namespace
}  // namespace redlab::estimators
