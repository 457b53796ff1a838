#include "redlab/estimators/stats.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "redlab/estimators/types.hpp"

namespace redlab::estimators::stats {
namespace {

/// log Γ(a) without std::lgamma's write to the global `signgam`, which races when several study
/// threads compute thresholds at once (ThreadSanitizer found it); every argument here is > 0.
double log_gamma(double a) {
  int sign = 0;
  return ::lgamma_r(a, &sign);
}


constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kEps = std::numeric_limits<double>::epsilon();
/// Smallest magnitude the continued-fraction recurrences may divide by.
constexpr double kTiny = 1e-300;
constexpr double kSqrt2 = 1.41421356237309504880;
constexpr double kSqrt2Pi = 2.50662827463100050242;
constexpr double kLn2 = 0.69314718055994530942;
/// Iteration caps; the loops converge long before them for the arguments the library uses
/// (a ≤ a few thousand), they only guard against NaN-driven endless loops.
constexpr int kMaxSeriesTerms = 100000;
constexpr int kMaxRootIterations = 300;

/// log of x^a·e^(−x)/Γ(a+1), the common prefactor of the incomplete-gamma series.
double log_gamma_series_prefactor(double a, double x) {
  return a * std::log(x) - x - log_gamma(a + 1.0);
}

/// Σ_{n≥0} x^n / ((a+1)…(a+n)), the series part of P(a, x).
double gamma_p_series_sum(double a, double x) {
  double term = 1.0;
  double sum = 1.0;
  double ap = a;
  for (int n = 0; n < kMaxSeriesTerms; ++n) {
    ap += 1.0;
    term *= x / ap;
    sum += term;
    if (std::abs(term) < std::abs(sum) * kEps) {
      break;
    }
  }
  return sum;
}

/// P(a, x) by its power series; converges quickly for x < a + 1.
double gamma_p_series(double a, double x) {
  return gamma_p_series_sum(a, x) * std::exp(log_gamma_series_prefactor(a, x));
}

/// Q(a, x) by its continued fraction (modified Lentz); converges quickly for x ≥ a + 1.
double gamma_q_fraction(double a, double x) {
  double b = x + 1.0 - a;
  double c = 1.0 / kTiny;
  double d = 1.0 / b;
  double h = d;
  for (int i = 1; i < kMaxSeriesTerms; ++i) {
    const double an = -static_cast<double>(i) * (static_cast<double>(i) - a);
    b += 2.0;
    d = an * d + b;
    if (std::abs(d) < kTiny) {
      d = kTiny;
    }
    c = b + an / c;
    if (std::abs(c) < kTiny) {
      c = kTiny;
    }
    d = 1.0 / d;
    const double delta = d * c;
    h *= delta;
    if (std::abs(delta - 1.0) < kEps) {
      break;
    }
  }
  return std::exp(a * std::log(x) - x - log_gamma(a)) * h;
}

/// log P(a, x) for x > 0, accurate also where P underflows.
double log_gamma_p(double a, double x) {
  if (x < a + 1.0) {
    return std::log(gamma_p_series_sum(a, x)) + log_gamma_series_prefactor(a, x);
  }
  return std::log1p(-gamma_q_fraction(a, x));
}

/// log(e^u + e^v).
double log_add(double u, double v) {
  const double hi = std::max(u, v);
  const double lo = std::min(u, v);
  if (hi == -kInf) {
    return -kInf;
  }
  return hi + std::log1p(std::exp(lo - hi));
}

/// A sum of positive terms given by their logs, kept as mantissa × e^scale so that neither the
/// terms nor the sum underflow.
class LogSum {
 public:
  void add(double log_term) {
    if (log_term == -kInf) {
      return;
    }
    if (log_term > scale_) {
      mantissa_ = mantissa_ * std::exp(scale_ - log_term) + 1.0;
      scale_ = log_term;
    } else {
      mantissa_ += std::exp(log_term - scale_);
    }
  }
  double log_value() const { return scale_ + std::log(mantissa_); }

 private:
  double scale_{-kInf};
  double mantissa_{0.0};
};

/// Brent's method for a root of f in [lo, hi] where f(lo) and f(hi) have opposite signs.
template <typename F>
double brent_root(F&& f, double lo, double hi, double f_lo, double f_hi, double rel_tol) {
  double a = lo;
  double b = hi;
  double fa = f_lo;
  double fb = f_hi;
  double c = a;
  double fc = fa;
  double d = b - a;
  double e = d;
  for (int it = 0; it < kMaxRootIterations; ++it) {
    if ((fb > 0.0) == (fc > 0.0)) {
      c = a;
      fc = fa;
      d = b - a;
      e = d;
    }
    if (std::abs(fc) < std::abs(fb)) {
      a = b;
      b = c;
      c = a;
      fa = fb;
      fb = fc;
      fc = fa;
    }
    const double tol = 2.0 * kEps * std::abs(b) + 0.5 * rel_tol * std::abs(b) + kTiny;
    const double m = 0.5 * (c - b);
    if (std::abs(m) <= tol || fb == 0.0) {
      return b;
    }
    if (std::abs(e) >= tol && std::abs(fa) > std::abs(fb)) {
      double p = 0.0;
      double q = 0.0;
      const double s = fb / fa;
      if (a == c) {
        p = 2.0 * m * s;
        q = 1.0 - s;
      } else {
        const double qa = fa / fc;
        const double r = fb / fc;
        p = s * (2.0 * m * qa * (qa - r) - (b - a) * (r - 1.0));
        q = (qa - 1.0) * (r - 1.0) * (s - 1.0);
      }
      if (p > 0.0) {
        q = -q;
      } else {
        p = -p;
      }
      if (2.0 * p < std::min(3.0 * m * q - std::abs(tol * q), std::abs(e * q))) {
        e = d;
        d = p / q;
      } else {
        d = m;
        e = m;
      }
    } else {
      d = m;
      e = m;
    }
    a = b;
    fa = fb;
    b += (std::abs(d) > tol) ? d : (m > 0.0 ? tol : -tol);
    fb = f(b);
  }
  return b;
}

}  // namespace

double normal_cdf(double x) { return 0.5 * std::erfc(-x / kSqrt2); }

double normal_quantile(double p) {
  if (!(p > 0.0 && p < 1.0)) {
    if (p == 0.0) {
      return -kInf;
    }
    if (p == 1.0) {
      return kInf;
    }
    return kNaN;
  }
  if (p > 0.5) {
    return -normal_quantile(1.0 - p);
  }
  // Acklam's rational approximation (relative error ≤ 1.2e-9) for the lower half …
  constexpr double a[] = {-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02,
                          1.383577518672690e+02,  -3.066479806614716e+01, 2.506628277459239e+00};
  constexpr double b[] = {-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02,
                          6.680131188771972e+01, -1.328068155288572e+01};
  constexpr double c[] = {-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00,
                          -2.549732539343734e+00, 4.374664141464968e+00,  2.938163982698783e+00};
  constexpr double d[] = {7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00,
                          3.754408661907416e+00};
  constexpr double kLowTail = 0.02425;
  double x = 0.0;
  if (p < kLowTail) {
    const double q = std::sqrt(-2.0 * std::log(p));
    x = (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) /
        ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0);
  } else {
    const double q = p - 0.5;
    const double r = q * q;
    x = (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q /
        (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0);
  }
  // … polished by Halley steps on Φ(x) − p; Φ is evaluated through erfc, which is accurate in
  // the lower tail, so the result carries full precision.
  for (int i = 0; i < 2; ++i) {
    const double e = normal_cdf(x) - p;
    const double u = e * kSqrt2Pi * std::exp(0.5 * x * x);
    x -= u / (1.0 + 0.5 * x * u);
  }
  return x;
}

double gamma_p(double a, double x) {
  if (!(a > 0.0) || !(x >= 0.0)) {
    return kNaN;
  }
  if (x == 0.0) {
    return 0.0;
  }
  if (std::isinf(x)) {
    return 1.0;
  }
  if (x < a + 1.0) {
    return gamma_p_series(a, x);
  }
  return 1.0 - gamma_q_fraction(a, x);
}

double gamma_q(double a, double x) {
  if (!(a > 0.0) || !(x >= 0.0)) {
    return kNaN;
  }
  if (x == 0.0) {
    return 1.0;
  }
  if (std::isinf(x)) {
    return 0.0;
  }
  if (x < a + 1.0) {
    return 1.0 - gamma_p_series(a, x);
  }
  return gamma_q_fraction(a, x);
}

double chi2_cdf(double x, double k) {
  if (std::isnan(x)) {
    return kNaN;
  }
  return x <= 0.0 ? 0.0 : gamma_p(0.5 * k, 0.5 * x);
}

double chi2_sf(double x, double k) {
  if (std::isnan(x)) {
    return kNaN;
  }
  return x <= 0.0 ? 1.0 : gamma_q(0.5 * k, 0.5 * x);
}

double chi2_pdf(double x, double k) {
  if (!(k > 0.0) || std::isnan(x)) {
    return kNaN;
  }
  const double a = 0.5 * k;
  if (x < 0.0) {
    return 0.0;
  }
  if (x == 0.0) {
    return k < 2.0 ? kInf : (k == 2.0 ? 0.5 : 0.0);
  }
  return std::exp((a - 1.0) * std::log(x) - 0.5 * x - a * kLn2 - log_gamma(a));
}

double chi2_threshold(double alpha, double k) {
  if (!(alpha > 0.0 && alpha < 1.0) || !(k > 0.0)) {
    return kNaN;
  }
  // G(x) is decreasing with its root at the threshold. Logs keep Newton well-scaled far in the
  // tails; the upper tail is used for alpha ≤ ½ and the lower tail otherwise.
  const bool upper = alpha <= 0.5;
  const double log_target = upper ? std::log(alpha) : std::log1p(-alpha);
  const auto G = [&](double x) {
    return upper ? std::log(chi2_sf(x, k)) - log_target
                 : -(std::log(chi2_cdf(x, k)) - log_target);
  };
  const auto dG = [&](double x) {
    return -chi2_pdf(x, k) / (upper ? chi2_sf(x, k) : chi2_cdf(x, k));
  };
  // Wilson–Hilferty start.
  const double z = -normal_quantile(alpha);
  const double h = 2.0 / (9.0 * k);
  double x = k * std::pow(std::max(1.0 - h + z * std::sqrt(h), 0.1), 3.0);
  double lo = 0.0;
  double hi = kInf;
  for (int it = 0; it < kMaxRootIterations; ++it) {
    const double g = G(x);
    if (g == 0.0) {
      return x;
    }
    if (g > 0.0) {
      lo = x;
    } else {
      hi = x;
    }
    double next = x - g / dG(x);
    if (!std::isfinite(next) || next <= lo || next >= hi) {
      next = std::isinf(hi) ? 2.0 * x : 0.5 * (lo + hi);
    }
    if (std::abs(next - x) <= 4.0 * kEps * x || (std::isfinite(hi) && hi - lo <= 4.0 * kEps * hi)) {
      return next;
    }
    x = next;
  }
  return x;
}

double ncchi2_cdf(double x, double k, double lambda) {
  if (!(k > 0.0) || !(lambda >= 0.0) || std::isnan(x)) {
    return kNaN;
  }
  if (x <= 0.0) {
    return 0.0;
  }
  if (std::isinf(x)) {
    return 1.0;
  }
  if (lambda == 0.0) {
    return chi2_cdf(x, k);
  }
  // F = Σ_j Pois(j; μ)·P(a + j, y), μ = λ/2, a = k/2, y = x/2. The sum starts at the Poisson
  // mode (the largest weight) and walks outward in both directions. Weights are updated by
  // ratios and the gamma terms by P(a+j+1, y) = P(a+j, y) − t_j, t_j = y^(a+j)e^(−y)/Γ(a+j+1),
  // so only the mode needs a full incomplete-gamma evaluation. Everything is carried in logs:
  // far in the tails the individual factors underflow long before the sum does.
  const double mu = 0.5 * lambda;
  const double a = 0.5 * k;
  const double y = 0.5 * x;
  const double log_mu = std::log(mu);
  const double log_y = std::log(y);
  const double j0 = std::floor(mu);
  const double log_w0 = -mu + j0 * log_mu - log_gamma(j0 + 1.0);
  const double log_P0 = log_gamma_p(a + j0, y);
  const double log_t0 = log_gamma_series_prefactor(a + j0, y);

  LogSum sum;
  sum.add(log_w0 + log_P0);
  const double log_negligible = std::log(0.5 * kEps);
  // Downward: j = j0−1, …, 0. P grows as j falls (P(a+j−1) = P(a+j) + t_{j−1}), so every update
  // is an addition. The terms are unimodal in j, so once one is negligible the rest are.
  {
    double log_w = log_w0;
    double log_P = log_P0;
    double log_t = log_t0;
    for (double j = j0; j > 0.0; j -= 1.0) {
      log_w += std::log(j) - log_mu;
      log_t += std::log(a + j) - log_y;  // t_{j−1} = t_j·(a+j)/y
      log_P = log_add(log_P, log_t);
      const double log_term = log_w + log_P;
      sum.add(log_term);
      if (log_term - sum.log_value() < log_negligible) {
        break;
      }
    }
  }
  // Upward: j = j0+1, …. Weights and P both fall, so the terms fall monotonically.
  {
    double log_w = log_w0;
    double log_P = log_P0;
    double log_t = log_t0;
    for (int n = 0; n < kMaxSeriesTerms; ++n) {
      const double j = j0 + static_cast<double>(n);
      const double ratio = std::exp(log_t - log_P);  // t_j / P_j ≤ 1
      if (!(ratio < 1.0)) {
        break;  // P(a+j+1, y) is zero to working precision
      }
      log_P += std::log1p(-ratio);
      log_t += log_y - std::log(a + j + 1.0);
      log_w += log_mu - std::log(j + 1.0);
      const double log_term = log_w + log_P;
      sum.add(log_term);
      if (log_term - sum.log_value() < log_negligible) {
        break;
      }
    }
  }
  return std::min(std::exp(sum.log_value()), 1.0);
}

double detectable_noncentrality(double p_fa, double p_md, double k) {
  if (!(p_fa > 0.0 && p_fa < 1.0) || !(p_md > 0.0 && p_md < 1.0) || !(k > 0.0)) {
    return kNaN;
  }
  const double threshold = chi2_threshold(p_fa, k);
  const auto f = [&](double lambda) { return ncchi2_cdf(threshold, k, lambda) - p_md; };
  const double f0 = 1.0 - p_fa - p_md;
  if (f0 <= 0.0) {
    return 0.0;  // the test alarms often enough even on zero signal
  }
  // The miss probability falls monotonically in λ; grow the bracket until it is below p_md.
  double lo = 0.0;
  double f_lo = f0;
  double hi = 1.0;
  double f_hi = f(hi);
  while (f_hi > 0.0) {
    lo = hi;
    f_lo = f_hi;
    hi *= 2.0;
    f_hi = f(hi);
    if (hi > 1e12) {
      return kNaN;
    }
  }
  constexpr double kRelTol = 1e-13;
  return brent_root(f, lo, hi, f_lo, f_hi, kRelTol);
}

}  // namespace redlab::estimators::stats
