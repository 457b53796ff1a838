#include "redlab/estimators/shaping_filter.hpp"

#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>

#include "redlab/estimators/number_text.hpp"

namespace redlab::estimators {

namespace {

using Complex = std::complex<double>;
using MatX = Eigen::MatrixXd;
using VecX = Eigen::VectorXd;

/// A root of ω² is taken to lie on the real ω axis (u ≥ 0 real) when its imaginary part is below
/// this fraction of its modulus: a double root splits by ~√ε·|u| ≈ 1e-8·|u| under rounding.
constexpr double kAxisRelTol = 1e-6;
/// Riccati iteration: convergence tolerance (relative change of d plus that of ‖g‖) and cap.
constexpr double kRiccatiRelTol = 1e-13;
constexpr int kRiccatiMaxIterations = 200000;
/// Construction fails if the discrete model's variance is further than this from the target's.
constexpr double kModelVarianceRelTol = 1e-6;
/// The Van Loan block exponential is a Taylor series on steps whose block norm is below this.
constexpr double kExpStepNorm = 0.125;

[[noreturn]] void fail(const std::string& what) { throw std::invalid_argument(what); }

/// Coefficients without the highest-order exact zeros.
std::vector<double> trimmed(const std::vector<double>& c) {
  std::vector<double> t = c;
  while (!t.empty() && t.back() == 0.0) {
    t.pop_back();
  }
  return t;
}

Complex horner(const std::vector<double>& c, Complex x) {
  Complex y = 0.0;
  for (auto it = c.rbegin(); it != c.rend(); ++it) {
    y = y * x + *it;
  }
  return y;
}

double horner(const std::vector<double>& c, double x) {
  double y = 0.0;
  for (auto it = c.rbegin(); it != c.rend(); ++it) {
    y = y * x + *it;
  }
  return y;
}

/// Roots of Σ c_k x^k (c trimmed, degree ≥ 1, c[0] ≠ 0): eigenvalues of the companion matrix of
/// the polynomial rescaled so its roots are O(1), then Newton-polished. Complex roots come in
/// exact conjugate pairs, real roots with exactly zero imaginary part.
std::vector<Complex> polynomial_roots(const std::vector<double>& c) {
  const int q = static_cast<int>(c.size()) - 1;
  const double lead = c.back();
  // x = rho·v with rho the geometric mean of the root moduli, |c0/cq|^{1/q}.
  const double rho = std::pow(std::abs(c.front() / lead), 1.0 / q);
  std::vector<double> cv(c.size());
  for (int k = 0; k <= q; ++k) {
    cv[k] = c[k] / lead * std::pow(rho, k - q);
  }
  MatX companion = MatX::Zero(q, q);
  for (int i = 1; i < q; ++i) {
    companion(i, i - 1) = 1.0;
  }
  for (int i = 0; i < q; ++i) {
    companion(i, q - 1) = -cv[i];
  }
  const Eigen::EigenSolver<MatX> es(companion, false);
  if (es.info() != Eigen::Success) {
    fail("shaping filter: polynomial root finding did not converge");
  }
  std::vector<double> dcv(q);
  for (int k = 1; k <= q; ++k) {
    dcv[k - 1] = k * cv[k];
  }
  std::vector<Complex> roots;
  for (int i = 0; i < q; ++i) {
    Complex v = es.eigenvalues()(i);
    if (v.imag() < 0.0) {
      continue;  // added as the conjugate of its partner
    }
    const bool real = v.imag() == 0.0;
    for (int it = 0; it < 4; ++it) {
      const Complex p = horner(cv, v);
      const Complex dp = horner(dcv, v);
      if (std::abs(dp) == 0.0) {
        break;
      }
      Complex next = v - p / dp;
      if (real) {
        next = next.real();
      }
      if (!(std::abs(horner(cv, next)) < std::abs(p))) {
        break;
      }
      v = next;
    }
    roots.push_back(rho * v);
    if (!real) {
      roots.push_back(std::conj(rho * v));
    }
  }
  return roots;
}

bool on_real_omega_axis(Complex u) {
  return u.real() >= 0.0 && std::abs(u.imag()) <= kAxisRelTol * std::abs(u);
}

/// A real polynomial factor in s of degree 1 or 2, ascending coefficients, monic.
struct SFactor {
  std::vector<double> c;
};

/// Validated, trimmed PSD and its minimum-phase spectral factor: S(f)/2 = |H(jω)|²,
/// H(s) = gain·Π zero factors / Π pole factors.
struct Factorisation {
  std::vector<double> num;  // trimmed
  std::vector<double> den;  // trimmed
  std::vector<SFactor> pole_factors;
  std::vector<SFactor> zero_factors;
  std::vector<Complex> poles;  // rad/s
  double gain = 1.0;
};

Factorisation factorise(const RationalPsd& psd) {
  for (std::size_t k = 0; k < psd.numerator.size(); ++k) {
    if (!std::isfinite(psd.numerator[k])) {
      fail("RationalPsd: numerator[" + std::to_string(k) + "] = " + number_text(psd.numerator[k]) +
           " is not finite");
    }
  }
  for (std::size_t k = 0; k < psd.denominator.size(); ++k) {
    if (!std::isfinite(psd.denominator[k])) {
      fail("RationalPsd: denominator[" + std::to_string(k) + "] = " + number_text(psd.denominator[k]) +
           " is not finite");
    }
  }
  Factorisation f;
  f.num = trimmed(psd.numerator);
  f.den = trimmed(psd.denominator);
  if (f.num.empty()) {
    fail("RationalPsd: the numerator is identically zero; give at least one non-zero "
         "coefficient b_k of ω^{2k}");
  }
  if (f.den.empty()) {
    fail("RationalPsd: the denominator is identically zero");
  }
  const int p = static_cast<int>(f.num.size()) - 1;
  const int q = static_cast<int>(f.den.size()) - 1;
  if (q <= p) {
    fail("RationalPsd: deg(denominator) = " + std::to_string(q) +
         " must exceed deg(numerator) = " + std::to_string(p) +
         " (in ω²) for a finite variance; add a higher denominator[] coefficient");
  }
  if (q > kMaxShapingOrder) {
    fail("RationalPsd: deg(denominator) = " + std::to_string(q) +
         " gives a shaping filter of order " + std::to_string(q) + " > kMaxShapingOrder = " +
         std::to_string(kMaxShapingOrder));
  }
  if (f.den.front() == 0.0) {
    fail("RationalPsd: denominator[0] = 0 puts a pole at f = 0 Hz on the real axis (infinite "
         "PSD); make denominator[0] > 0");
  }
  if (!(f.num.back() / f.den.back() > 0.0)) {
    fail("RationalPsd: numerator[" + std::to_string(p) + "]/denominator[" + std::to_string(q) +
         "] = " + number_text(f.num.back() / f.den.back()) +
         " < 0 makes S(f) negative at high frequency; flip the sign of the numerator");
  }
  // Poles: u-roots of the denominator, none on u ≥ 0; s = −√(−u) (left half plane).
  for (const Complex u : polynomial_roots(f.den)) {
    if (on_real_omega_axis(u)) {
      fail("RationalPsd: the denominator has a root ω² = " + number_text(u.real()) +
           " ≥ 0, i.e. a pole of S on the real axis at f = " +
           number_text(std::sqrt(u.real()) / kTwoPi) + " Hz; every root of the denominator in ω² must "
           "be negative or complex");
    }
    f.poles.push_back(-std::sqrt(-u));
  }
  // Zeros: exact u = 0 roots give s; u < 0 give real s = −√(−u); complex pairs give a quadratic;
  // roots on u > 0 must pair up (even multiplicity, else S changes sign there) and give s² + u.
  std::vector<double> nz = f.num;
  int zeros_at_origin = 0;
  while (nz.front() == 0.0) {
    nz.erase(nz.begin());
    ++zeros_at_origin;
  }
  for (int i = 0; i < zeros_at_origin; ++i) {
    f.zero_factors.push_back({{0.0, 1.0}});
  }
  if (nz.size() > 1) {
    std::vector<double> axis;
    for (const Complex u : polynomial_roots(nz)) {
      if (on_real_omega_axis(u)) {
        axis.push_back(u.real());
        continue;
      }
      if (u.imag() < 0.0) {
        continue;
      }
      const Complex z = -std::sqrt(-u);
      if (u.imag() == 0.0) {
        f.zero_factors.push_back({{-z.real(), 1.0}});
      } else {
        f.zero_factors.push_back({{std::norm(z), -2.0 * z.real(), 1.0}});
      }
    }
    std::sort(axis.begin(), axis.end());
    for (std::size_t i = 0; i < axis.size(); i += 2) {
      if (i + 1 == axis.size() || std::abs(axis[i + 1] - axis[i]) > 1e-4 * axis[i]) {
        fail("RationalPsd: the numerator has a simple root ω² = " + number_text(axis[i]) +
             " > 0, so S(f) changes sign at f = " + number_text(std::sqrt(axis[i]) / kTwoPi) +
             " Hz; S must be ≥ 0 (real-axis zeros need even multiplicity)");
      }
      f.zero_factors.push_back({{0.5 * (axis[i] + axis[i + 1]), 0.0, 1.0}});
    }
  }
  // Pole factors: conjugate pairs, then real poles paired (most negative first), then one left.
  std::vector<double> real_poles;
  for (const Complex s : f.poles) {
    if (s.imag() > 0.0) {
      f.pole_factors.push_back({{std::norm(s), -2.0 * s.real(), 1.0}});
    } else if (s.imag() == 0.0) {
      real_poles.push_back(s.real());
    }
  }
  std::sort(real_poles.begin(), real_poles.end());
  for (std::size_t i = 0; i + 1 < real_poles.size(); i += 2) {
    const double a = real_poles[i];
    const double b = real_poles[i + 1];
    f.pole_factors.push_back({{a * b, -(a + b), 1.0}});
  }
  if (real_poles.size() % 2 == 1) {
    f.pole_factors.push_back({{-real_poles.back(), 1.0}});
  }
  f.gain = std::sqrt(f.num.back() / (2.0 * f.den.back()));
  return f;
}

/// Continuous realisation dx = A x dt + B dW, y = C x of the spectral factor.
struct ContinuousModel {
  MatX A;
  VecX B;
  Eigen::RowVectorXd C;
  MatX Sigma;  // stationary covariance
};

/// Solves A Σ + Σ Aᵀ + BBᵀ = 0 (A stable) through its Kronecker form.
MatX continuous_lyapunov(const MatX& A, const VecX& B) {
  const int n = static_cast<int>(A.rows());
  const MatX I = MatX::Identity(n, n);
  MatX K(n * n, n * n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) {
      K.block(i * n, j * n, n, n) = A(i, j) * I;  // A ⊗ I
    }
  }
  for (int i = 0; i < n; ++i) {
    K.block(i * n, i * n, n, n) += A;  // I ⊗ A
  }
  const MatX BBt = B * B.transpose();
  const VecX rhs = -Eigen::Map<const VecX>(BBt.data(), n * n);
  const VecX s = K.fullPivLu().solve(rhs);
  MatX Sigma = Eigen::Map<const MatX>(s.data(), n, n);
  return 0.5 * (Sigma + Sigma.transpose());
}

ContinuousModel realise(const Factorisation& f) {
  // Assign zero factors to pole sections: quadratics to empty second-order sections, then linear
  // factors wherever there is room. Σ zeros < Σ poles, so some section stays strictly proper.
  struct Section {
    std::vector<double> den;
    std::vector<double> num{1.0};
  };
  std::vector<Section> sections;
  for (const SFactor& pf : f.pole_factors) {
    sections.push_back({pf.c});
  }
  auto multiply = [](const std::vector<double>& a, const std::vector<double>& b) {
    std::vector<double> r(a.size() + b.size() - 1, 0.0);
    for (std::size_t i = 0; i < a.size(); ++i) {
      for (std::size_t j = 0; j < b.size(); ++j) {
        r[i + j] += a[i] * b[j];
      }
    }
    return r;
  };
  for (int pass = 0; pass < 2; ++pass) {
    const std::size_t want = pass == 0 ? 3 : 2;
    for (const SFactor& zf : f.zero_factors) {
      if (zf.c.size() != want) {
        continue;
      }
      bool placed = false;
      for (Section& s : sections) {
        const std::size_t room = s.den.size() - s.num.size();
        if (room + 1 >= zf.c.size()) {
          s.num = multiply(s.num, zf.c);
          placed = true;
          break;
        }
      }
      if (!placed) {
        fail("shaping filter: internal error assigning zeros to sections");
      }
    }
  }
  // Cascade: u_1 = w, u_{i+1} = y_i.
  MatX A(0, 0);
  VecX B(0);
  Eigen::RowVectorXd C(0);
  double D = 1.0;
  for (const Section& s : sections) {
    const int m = static_cast<int>(s.den.size()) - 1;
    std::vector<double> n = s.num;
    n.resize(s.den.size(), 0.0);
    const double d_i = n[m];
    MatX Ai = MatX::Zero(m, m);
    VecX Bi = VecX::Zero(m);
    Eigen::RowVectorXd Ci(m);
    if (m == 1) {
      Ai(0, 0) = -s.den[0];
      Bi(0) = 1.0;
      Ci(0) = n[0] - d_i * s.den[0];
    } else {
      Ai(0, 1) = 1.0;
      Ai(1, 0) = -s.den[0];
      Ai(1, 1) = -s.den[1];
      Bi(1) = 1.0;
      Ci(0) = n[0] - d_i * s.den[0];
      Ci(1) = n[1] - d_i * s.den[1];
    }
    {
      // Scale the section's states by their stationary std. under unit white input, so the
      // cascade is already roughly balanced before the global Lyapunov solve.
      const MatX Si = continuous_lyapunov(Ai, Bi);
      const VecX ti = Si.diagonal().cwiseSqrt();
      Ai = ti.cwiseInverse().asDiagonal() * Ai * ti.asDiagonal();
      Bi = ti.cwiseInverse().asDiagonal() * Bi;
      Ci = Ci * ti.asDiagonal();
    }
    const int k = static_cast<int>(A.rows());
    MatX An = MatX::Zero(k + m, k + m);
    An.topLeftCorner(k, k) = A;
    An.bottomLeftCorner(m, k) = Bi * C;
    An.bottomRightCorner(m, m) = Ai;
    VecX Bn(k + m);
    Bn << B, Bi * D;
    Eigen::RowVectorXd Cn(k + m);
    Cn << d_i * C, Ci;
    A = An;
    B = Bn;
    C = Cn;
    D *= d_i;
  }
  if (D != 0.0) {
    fail("shaping filter: internal error, spectral factor not strictly proper");
  }
  C *= f.gain;
  ContinuousModel model{A, B, C, continuous_lyapunov(A, B)};
  // Diagonal similarity x = T x̃, T = diag(√Σ_ii): every state gets unit stationary variance.
  const int n = static_cast<int>(A.rows());
  VecX t(n);
  for (int i = 0; i < n; ++i) {
    const double v = model.Sigma(i, i);
    if (!(v > 0.0) || !std::isfinite(v)) {
      fail("shaping filter: state " + std::to_string(i) +
           " of the realisation has stationary variance " + number_text(v) +
           " (uncontrollable or numerically singular spectral factor)");
    }
    t(i) = std::sqrt(v);
  }
  const VecX tinv = t.cwiseInverse();
  model.A = tinv.asDiagonal() * model.A * t.asDiagonal();
  model.B = tinv.asDiagonal() * model.B;
  model.C = model.C * t.asDiagonal();
  // Re-solve in the balanced coordinates, where the Kronecker system is far better scaled.
  model.Sigma = continuous_lyapunov(model.A, model.B);
  return model;
}

/// e^{M} by Taylor series, for ‖M‖ ≤ kExpStepNorm (error below 1e-30 after 16 terms).
MatX expm_small(const MatX& M) {
  const int n = static_cast<int>(M.rows());
  MatX result = MatX::Identity(n, n);
  MatX term = MatX::Identity(n, n);
  for (int k = 1; k <= 16; ++k) {
    term = term * M / static_cast<double>(k);
    result += term;
  }
  return result;
}

/// Φ = e^{A dt} and Q_d = ∫₀^dt e^{Aτ}BBᵀe^{Aᵀτ}dτ: Van Loan on h = dt/2^k, then k doublings.
void discretise_exact(const MatX& A, const VecX& B, double dt, MatX& Phi, MatX& Q) {
  const int n = static_cast<int>(A.rows());
  MatX M = MatX::Zero(2 * n, 2 * n);
  M.topLeftCorner(n, n) = -A;
  M.topRightCorner(n, n) = B * B.transpose();
  M.bottomRightCorner(n, n) = A.transpose();
  const double norm = M.cwiseAbs().rowwise().sum().maxCoeff() * dt;
  int k = 0;
  while (std::ldexp(norm, -k) > kExpStepNorm) {
    ++k;
  }
  const MatX E = expm_small(M * std::ldexp(dt, -k));
  Phi = E.bottomRightCorner(n, n).transpose();
  Q = Phi * E.topRightCorner(n, n);
  Q = 0.5 * (Q + Q.transpose());
  for (int i = 0; i < k; ++i) {
    Q = (Phi * Q * Phi.transpose() + Q).eval();
    Q = 0.5 * (Q + Q.transpose());
    Phi = (Phi * Phi).eval();
  }
}

}  // namespace

void validate_rational_psd(const RationalPsd& psd) { (void)factorise(psd); }

double evaluate_psd(const RationalPsd& psd, double f_hz) {
  const double w = kTwoPi * f_hz;
  const double u = w * w;
  return horner(psd.numerator, u) / horner(psd.denominator, u);
}

double rational_psd_variance(const RationalPsd& psd) {
  const ContinuousModel m = realise(factorise(psd));
  return (m.C * m.Sigma * m.C.transpose())(0, 0);
}

// --- named targets ---

namespace {
void require_positive(double v, const char* what) {
  if (!(v > 0.0) || !std::isfinite(v)) {
    fail(std::string(what) + " = " + number_text(v) + " must be positive and finite");
  }
}
}  // namespace

MarkovPsd::MarkovPsd(double sigma, double tau_s) : sigma_(sigma), tau_s_(tau_s) {
  require_positive(sigma, "MarkovPsd: sigma (units)");
  require_positive(tau_s, "MarkovPsd: tau_s (correlation time, s)");
}

double MarkovPsd::psd(double f_hz) const {
  const double wt = kTwoPi * f_hz * tau_s_;
  return 4.0 * sigma_ * sigma_ * tau_s_ / (1.0 + wt * wt);
}

RationalPsd MarkovPsd::rational() const {
  return {{4.0 * sigma_ * sigma_ * tau_s_}, {1.0, tau_s_ * tau_s_}};
}

OscillatorPsd::OscillatorPsd(double sigma, double natural_frequency_hz, double damping)
    : sigma_(sigma), f_n_hz_(natural_frequency_hz), zeta_(damping) {
  require_positive(sigma, "OscillatorPsd: sigma (units)");
  require_positive(natural_frequency_hz, "OscillatorPsd: natural_frequency_hz (Hz)");
  require_positive(damping, "OscillatorPsd: damping (zeta, dimensionless)");
  if (damping < 1e-6) {
    fail("OscillatorPsd: damping = " + number_text(damping) +
         " is below 1e-6; the resonance is too sharp to factorise reliably");
  }
}

double OscillatorPsd::psd(double f_hz) const {
  const double wn = kTwoPi * f_n_hz_;
  const double w = kTwoPi * f_hz;
  const double a = wn * wn - w * w;
  const double b = 2.0 * zeta_ * wn * w;
  return 8.0 * zeta_ * wn * wn * wn * sigma_ * sigma_ / (a * a + b * b);
}

RationalPsd OscillatorPsd::rational() const {
  const double wn = kTwoPi * f_n_hz_;
  const double wn2 = wn * wn;
  return {{8.0 * zeta_ * wn2 * wn * sigma_ * sigma_},
          {wn2 * wn2, 2.0 * wn2 * (2.0 * zeta_ * zeta_ - 1.0), 1.0}};
}

BandLimitedPsd::BandLimitedPsd(double sigma, double f_low_hz, double f_high_hz, int order)
    : sigma_(sigma), f_low_hz_(f_low_hz), f_high_hz_(f_high_hz), order_(order) {
  require_positive(sigma, "BandLimitedPsd: sigma (units)");
  if (!(f_low_hz >= 0.0) || !std::isfinite(f_low_hz)) {
    fail("BandLimitedPsd: f_low_hz = " + number_text(f_low_hz) +
         " must be finite and ≥ 0 (0 gives a low-pass)");
  }
  require_positive(f_high_hz, "BandLimitedPsd: f_high_hz (Hz)");
  if (!(f_low_hz < f_high_hz)) {
    fail("BandLimitedPsd: f_low_hz = " + number_text(f_low_hz) + " must be below f_high_hz = " +
         number_text(f_high_hz));
  }
  if (order < 1) {
    fail("BandLimitedPsd: order = " + std::to_string(order) + " must be ≥ 1");
  }
  const int filter_order = f_low_hz > 0.0 ? 2 * order : order;
  if (filter_order > kMaxShapingOrder) {
    fail("BandLimitedPsd: order = " + std::to_string(order) + " gives a shaping filter of order " +
         std::to_string(filter_order) + " > kMaxShapingOrder = " +
         std::to_string(kMaxShapingOrder) + (f_low_hz > 0.0 ? " (band-pass doubles it)" : ""));
  }
  const double x = kPi / (2.0 * order);
  level_ = sigma * sigma / ((f_high_hz - f_low_hz) * x / std::sin(x));
}

double BandLimitedPsd::psd(double f_hz) const {
  const double w = kTwoPi * std::abs(f_hz);
  const double wl = kTwoPi * f_low_hz_;
  const double wh = kTwoPi * f_high_hz_;
  double x = 0.0;
  if (f_low_hz_ == 0.0) {
    x = w / wh;
  } else {
    if (w == 0.0) {
      return 0.0;
    }
    x = (w * w - wl * wh) / ((wh - wl) * w);
  }
  return level_ / (1.0 + std::pow(x * x, order_));
}

RationalPsd BandLimitedPsd::rational() const {
  const double wl = kTwoPi * f_low_hz_;
  const double wh = kTwoPi * f_high_hz_;
  const int N = order_;
  RationalPsd r;
  if (f_low_hz_ == 0.0) {
    // K / (1 + (u/ωh²)^N)
    r.numerator = {level_};
    r.denominator.assign(N + 1, 0.0);
    r.denominator[0] = 1.0;
    r.denominator[N] = std::pow(wh * wh, -N);
    return r;
  }
  // K·(B²u)^N / ((B²u)^N + (u − ω0²)^{2N}), B = ωh − ωl, ω0² = ωl·ωh; both sides times B^{−2N}.
  const double B2 = (wh - wl) * (wh - wl);
  const double w02 = wl * wh;
  r.numerator.assign(N + 1, 0.0);
  r.numerator[N] = level_;
  r.denominator.assign(2 * N + 1, 0.0);
  double binom = 1.0;  // C(2N, k)
  for (int k = 0; k <= 2 * N; ++k) {
    r.denominator[k] = binom * std::pow(-w02, 2 * N - k) / std::pow(B2, N);
    binom = binom * (2 * N - k) / (k + 1);
  }
  r.denominator[N] += 1.0;
  return r;
}

RationalTargetPsd::RationalTargetPsd(RationalPsd psd)
    : psd_(std::move(psd)), variance_(rational_psd_variance(psd_)) {}

// --- ShapingFilter ---

ShapingFilter::ShapingFilter(const RationalPsd& psd, double dt_s, double variance)
    : psd_(psd), dt_s_(dt_s) {
  if (!(dt_s > 0.0) || !std::isfinite(dt_s)) {
    fail("ShapingFilter: dt_s = " + number_text(dt_s) + " (sample period, s) must be positive and finite");
  }
  const Factorisation f = factorise(psd);
  psd_.numerator = f.num;
  psd_.denominator = f.den;
  poles_ = f.poles;
  for (const Complex s : poles_) {
    max_pole_hz_ = std::max(max_pole_hz_, std::abs(s) / kTwoPi);
  }
  relative_degree_ = static_cast<int>(f.den.size() - f.num.size());
  tail_coefficient_ = f.num.back() / f.den.back();

  const ContinuousModel m = realise(f);
  const int n = static_cast<int>(m.A.rows());
  MatX Phi;
  MatX Q;
  discretise_exact(m.A, m.B, dt_s, Phi, Q);
  const MatX& Sigma = m.Sigma;  // = ΦΣΦᵀ + Q exactly: the sampled state is stationary
  const VecX c = m.C.transpose();

  // Filtering Riccati equation P = ΦPΦᵀ + Q − ΦPcᵀ(cPcᵀ)⁻¹cPΦᵀ, iterated from the stationary
  // prior in square-root (array) form: with P = SSᵀ and Q = G_qG_qᵀ, an orthogonal Θ (QR) gives
  //   [cS 0; ΦS G_q]·Θ = [d 0 0; g S⁺ 0],
  // so P stays positive semi-definite and the iteration does not stall on rounding when the
  // innovations variance d² is far below the state variance (a smooth, oversampled process).
  // P decreases monotonically to the stabilising solution.
  const auto psd_sqrt = [](const MatX& X) {
    const Eigen::SelfAdjointEigenSolver<MatX> es(0.5 * (X + X.transpose()));
    return MatX(es.eigenvectors() * es.eigenvalues().cwiseMax(0.0).cwiseSqrt().asDiagonal());
  };
  const MatX Gq = psd_sqrt(Q);
  MatX S = psd_sqrt(Sigma);
  MatX pre = MatX::Zero(n + 1, 2 * n);
  VecX g = VecX::Zero(n);
  d_ = 0.0;
  bool converged = false;
  for (int it = 0; it < kRiccatiMaxIterations; ++it) {
    pre.topLeftCorner(1, n) = c.transpose() * S;
    pre.bottomLeftCorner(n, n) = Phi * S;
    pre.bottomRightCorner(n, n) = Gq;
    const Eigen::HouseholderQR<MatX> qr(pre.transpose());
    const MatX R = qr.matrixQR().topRows(n + 1).triangularView<Eigen::Upper>();
    const MatX post = R.transpose();
    const double sign = post(0, 0) < 0.0 ? -1.0 : 1.0;
    const double d_new = sign * post(0, 0);
    const VecX g_new = sign * post.block(1, 0, n, 1);
    S = post.bottomRightCorner(n, n);
    const double change = std::abs(d_new - d_) / d_new + (g_new - g).norm() / g_new.norm();
    d_ = d_new;
    g = g_new;
    if (change <= kRiccatiRelTol) {
      converged = true;
      break;
    }
  }
  if (!converged) {
    fail("ShapingFilter: the innovations Riccati iteration did not converge in " +
         std::to_string(kRiccatiMaxIterations) + " steps at dt_s = " + number_text(dt_s) +
         ": the sampled spectrum nearly vanishes somewhere (e.g. a band-pass f_low far below "
         "the sample rate); raise f_low or dt_s");
  }
  const MatX P = S * S.transpose();
  MatX Pi = Sigma - P;
  Pi = 0.5 * (Pi + Pi.transpose());
  const Eigen::SelfAdjointEigenSolver<MatX> es(Pi);
  const MatX L = es.eigenvectors() * es.eigenvalues().cwiseMax(0.0).cwiseSqrt().asDiagonal();

  Phi_ = Phi;
  g_ = g;
  c_ = c.transpose();
  Pi_ = Pi;
  L_ = L;
  x_ = ShapingVec::Zero(n);
  x_next_ = ShapingVec::Zero(n);
  variance_ = variance >= 0.0 ? variance : (m.C * Sigma * m.C.transpose())(0, 0);
  // Safety net for ill-conditioned coefficient sets (e.g. a Butterworth band-pass of order 4
  // spanning more than ~50:1 in frequency, whose expanded ω² coefficients cancel badly).
  const double mv = model_variance();
  if (!(std::abs(mv / variance_ - 1.0) <= kModelVarianceRelTol)) {
    fail("ShapingFilter: numerical accuracy lost: the discrete model's variance " + number_text(mv) +
         " differs from the target's " + number_text(variance_) + " by more than " +
         number_text(kModelVarianceRelTol) + " (relative); lower the order or narrow the band ratio");
  }
}

double ShapingFilter::step(double w) {
  const double y = c_.dot(x_) + d_ * w;
  x_next_.noalias() = Phi_ * x_;
  x_next_ += g_ * w;
  x_.swap(x_next_);
  return y;
}

void ShapingFilter::reset() { x_.setZero(); }

bool ShapingFilter::reset_stationary(std::span<const double> standard_normals) {
  const int n = order();
  if (standard_normals.size() < static_cast<std::size_t>(n)) {
    return false;
  }
  for (int i = 0; i < n; ++i) {
    x_next_(i) = standard_normals[static_cast<std::size_t>(i)];
  }
  x_.noalias() = L_ * x_next_;
  return true;
}

double ShapingFilter::model_variance() const { return c_.dot(Pi_ * c_.transpose()) + d_ * d_; }

double ShapingFilter::autocovariance(int lag) const {
  const int k = std::abs(lag);
  if (k == 0) {
    return model_variance();
  }
  ShapingVec v = Phi_ * Pi_ * c_.transpose() + g_ * d_;
  for (int i = 1; i < k; ++i) {
    v = (Phi_ * v).eval();
  }
  return c_.dot(v);
}

double ShapingFilter::discrete_psd(double f_hz) const {
  const double fs = 1.0 / dt_s_;
  const double f = std::abs(f_hz);
  const double m_needed = std::ceil(1e4 * max_pole_hz_ / fs);
  const long M = static_cast<long>(std::clamp(m_needed, 512.0, 1e6));
  double sum = evaluate_psd(psd_, f);
  for (long m = 1; m <= M; ++m) {
    const double md = static_cast<double>(m);
    sum += evaluate_psd(psd_, f + md * fs) + evaluate_psd(psd_, md * fs - f);
  }
  // Tails Σ_{m>M} c·(2π(m·fs ± f))^{−2r} ≈ c(2πfs)^{−2r}(M + ½ ± f/fs)^{1−2r}/(2r − 1).
  const double r2 = 2.0 * relative_degree_;
  const double base = tail_coefficient_ * std::pow(kTwoPi * fs, -r2) / (r2 - 1.0);
  const double Md = static_cast<double>(M) + 0.5;
  sum += base * (std::pow(Md + f / fs, 1.0 - r2) + std::pow(Md - f / fs, 1.0 - r2));
  return sum;
}

double ShapingFilter::model_psd(double f_hz) const {
  const int n = order();
  const Complex z = std::polar(1.0, kTwoPi * f_hz * dt_s_);
  Eigen::MatrixXcd M = -Phi_.cast<Complex>();
  M.diagonal().array() += z;
  const Eigen::VectorXcd h = M.partialPivLu().solve(g_.cast<Complex>());
  Complex H = d_;
  for (int i = 0; i < n; ++i) {
    H += c_(i) * h(i);
  }
  return 2.0 * dt_s_ * std::norm(H);
}

}  // namespace redlab::estimators
