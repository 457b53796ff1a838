// Distribution functions: checked against published reference values, closed forms of special
// cases, an independent quadrature of the non-central chi-square, and round trips.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

#include "redlab/estimators/stats.hpp"

namespace redlab::estimators::stats {
namespace {

/// Relative accuracy promised in stats.hpp for CDFs; reference values are checked a little
/// tighter where they are given to 16 digits.
constexpr double kRelTol = 1e-10;

double rel_err(double got, double want) { return std::abs(got - want) / std::abs(want); }

TEST(Stats, NormalQuantileMatchesReferenceValues) {
  EXPECT_NEAR(normal_quantile(0.975), 1.959963984540054, 1e-14);
  EXPECT_NEAR(normal_quantile(0.025), -1.959963984540054, 1e-14);
  EXPECT_NEAR(normal_quantile(0.5), 0.0, 1e-15);
  // Φ⁻¹(0.999) and Φ⁻¹(1e-10), the latter in the far tail where the rational start is poorest.
  EXPECT_NEAR(normal_quantile(0.999), 3.090232306167813, 1e-13);
  EXPECT_LT(rel_err(normal_quantile(1e-10), -6.361340902404056), 1e-13);
  EXPECT_EQ(normal_quantile(0.0), -std::numeric_limits<double>::infinity());
  EXPECT_TRUE(std::isnan(normal_quantile(1.5)));
}

TEST(Stats, NormalCdfAndQuantileRoundTrip) {
  // p = Φ(Φ⁻¹(p)) from 1e-300 (deep lower tail) to 0.5, relative.
  for (double p = 1e-300; p < 0.5; p *= 7.3) {
    EXPECT_LT(rel_err(normal_cdf(normal_quantile(p)), p), 1e-12) << "p = " << p;
  }
  // x = Φ⁻¹(Φ(x)) where Φ(x) is representable without rounding to 1.
  for (double x = -37.0; x <= 5.0; x += 0.37) {
    EXPECT_NEAR(normal_quantile(normal_cdf(x)), x, 1e-9 * std::max(1.0, std::abs(x))) << "x = " << x;
  }
}

TEST(Stats, RegularisedGammaMatchesClosedForms) {
  // Both regimes: the series (x < a + 1) and the continued fraction (x ≥ a + 1).
  for (double x : {1e-6, 0.1, 0.9, 1.5, 3.0, 10.0, 40.0}) {
    EXPECT_LT(rel_err(gamma_p(1.0, x), -std::expm1(-x)), kRelTol) << "a = 1, x = " << x;
    EXPECT_LT(rel_err(gamma_p(0.5, x), std::erf(std::sqrt(x))), kRelTol) << "a = 0.5, x = " << x;
    EXPECT_LT(rel_err(gamma_q(0.5, x), std::erfc(std::sqrt(x))), kRelTol) << "a = 0.5, x = " << x;
    // Q(n, x) = e^{−x} Σ_{k<n} x^k/k! for whole n.
    for (int n : {2, 5, 12}) {
      double term = 1.0;
      double sum = 1.0;
      for (int k = 1; k < n; ++k) {
        term *= x / k;
        sum += term;
      }
      EXPECT_LT(rel_err(gamma_q(n, x), std::exp(-x) * sum), kRelTol) << "a = " << n << ", x = " << x;
      EXPECT_NEAR(gamma_p(n, x) + gamma_q(n, x), 1.0, 1e-15);
    }
  }
  EXPECT_EQ(gamma_p(2.0, 0.0), 0.0);
  EXPECT_TRUE(std::isnan(gamma_p(-1.0, 1.0)));
}

TEST(Stats, ChiSquareMatchesClosedFormsIntoTheFarTail) {
  for (double x : {0.01, 1.0, 5.0, 30.0, 200.0, 900.0}) {
    // k = 2: exponential; k = 1: erf. chi2_sf keeps full relative accuracy down to ~1e-196.
    EXPECT_LT(rel_err(chi2_sf(x, 2.0), std::exp(-0.5 * x)), kRelTol) << "x = " << x;
    EXPECT_LT(rel_err(chi2_sf(x, 1.0), std::erfc(std::sqrt(0.5 * x))), kRelTol) << "x = " << x;
    EXPECT_LT(rel_err(chi2_cdf(x, 2.0), -std::expm1(-0.5 * x)), kRelTol) << "x = " << x;
  }
  EXPECT_EQ(chi2_cdf(-1.0, 3.0), 0.0);
  EXPECT_EQ(chi2_sf(0.0, 3.0), 1.0);
  EXPECT_NEAR(chi2_pdf(2.0, 2.0), 0.5 * std::exp(-1.0), 1e-16);
}

TEST(Stats, ChiSquareThresholdMatchesReferenceValues) {
  EXPECT_LT(rel_err(chi2_threshold(0.05, 1.0), 3.841458820694124), 1e-13);
  EXPECT_LT(rel_err(chi2_threshold(0.001, 3.0), 16.26623619623813), 1e-13);
  // χ²₂ has the closed-form quantile −2 ln α.
  EXPECT_LT(rel_err(chi2_threshold(1e-9, 2.0), -2.0 * std::log(1e-9)), 1e-13);
}

TEST(Stats, ChiSquareThresholdRoundTripsThroughTheTail) {
  for (double k = 1.0; k <= 16.0; k += 1.0) {
    for (double alpha : {0.9, 0.5, 0.1, 1e-2, 1e-6, 1e-12, 1e-30}) {
      const double x = chi2_threshold(alpha, k);
      EXPECT_LT(rel_err(chi2_sf(x, k), alpha), 1e-11) << "k = " << k << ", alpha = " << alpha;
    }
  }
  EXPECT_TRUE(std::isnan(chi2_threshold(0.0, 3.0)));
}

/// Independent check of the non-central CDF: with ‖Z + μ‖² = (Z₁ + √λ)² + χ²_{k−1},
/// F(x; k, λ) = ∫_{−√x}^{√x} φ(z − √λ) · F_{χ²(k−1)}(x − z²) dz, by composite Simpson. For odd k
/// the inner CDF has even degrees of freedom, so the integrand is analytic and Simpson with 4000
/// panels is accurate to far below the tolerance.
double ncchi2_cdf_by_quadrature(double x, double k, double lambda) {
  const int panels = 4000;
  const double a = -std::sqrt(x);
  const double h = 2.0 * std::sqrt(x) / panels;
  const double shift = std::sqrt(lambda);
  const auto f = [&](double z) {
    const double phi = std::exp(-0.5 * (z - shift) * (z - shift)) / std::sqrt(2.0 * 3.141592653589793);
    return phi * chi2_cdf(std::max(x - z * z, 0.0), k - 1.0);
  };
  double sum = f(a) + f(-a);
  for (int i = 1; i < panels; ++i) {
    sum += (i % 2 == 1 ? 4.0 : 2.0) * f(a + i * h);
  }
  return sum * h / 3.0;
}

TEST(Stats, NoncentralChiSquareMatchesClosedFormForOneDegree) {
  // k = 1: ‖Z + √λ‖² ≤ x ⇔ −√x ≤ Z + √λ ≤ √x. Points reach down to F ≈ 8e-186, where the
  // Poisson weights and gamma terms at the mode underflow on their own. 1e-11 leaves room for
  // the ~500 log-domain steps of the λ = 1000 sums (measured error ≤ 1.2e-12).
  for (double x : {0.5, 6.634896601021214, 30.0}) {
    for (double lambda : {0.3, 4.0, 20.0, 100.0, 1000.0}) {
      const double r = std::sqrt(x);
      const double m = std::sqrt(lambda);
      const double want = normal_cdf(r - m) - normal_cdf(-r - m);
      EXPECT_LT(rel_err(ncchi2_cdf(x, 1.0, lambda), want), 1e-11)
          << "x = " << x << ", lambda = " << lambda;
    }
  }
}

TEST(Stats, NoncentralChiSquareMatchesQuadrature) {
  for (double k : {3.0, 5.0}) {
    for (double x : {1.0, 7.8, 25.0}) {
      for (double lambda : {0.5, 5.0, 30.0}) {
        EXPECT_LT(rel_err(ncchi2_cdf(x, k, lambda), ncchi2_cdf_by_quadrature(x, k, lambda)), 1e-9)
            << "k = " << k << ", x = " << x << ", lambda = " << lambda;
      }
    }
  }
  // λ = 0 is the central distribution.
  EXPECT_EQ(ncchi2_cdf(4.0, 3.0, 0.0), chi2_cdf(4.0, 3.0));
  EXPECT_LT(rel_err(ncchi2_cdf(4.0, 3.0, 1e-12), chi2_cdf(4.0, 3.0)), 1e-11);
}

TEST(Stats, DetectableNoncentralitySolvesTheMissEquation) {
  for (double k : {1.0, 2.0, 3.0, 5.0, 13.0}) {
    for (double p_fa : {1e-2, 1e-3, 1e-6}) {
      for (double p_md : {0.5, 0.1, 1e-3}) {
        const double lambda = detectable_noncentrality(p_fa, p_md, k);
        const double miss = ncchi2_cdf(chi2_threshold(p_fa, k), k, lambda);
        EXPECT_LT(rel_err(miss, p_md), 1e-9) << "k = " << k << ", p_fa = " << p_fa << ", p_md = " << p_md;
      }
    }
  }
  // k = 1: the miss probability Φ(z − √λ) − Φ(−z − √λ) has a negligible second term here (1e-12),
  // so √λ = z_{1−p_fa/2} + z_{1−p_md}.
  const double z_sum = -normal_quantile(0.0005) - normal_quantile(0.01);
  EXPECT_LT(rel_err(detectable_noncentrality(1e-3, 0.01, 1.0), z_sum * z_sum), 1e-10);
  // A test that already alarms with probability ≥ 1 − p_md on zero signal needs no signal.
  EXPECT_EQ(detectable_noncentrality(0.6, 0.5, 3.0), 0.0);
}

}  // namespace
}  // namespace redlab::estimators::stats
