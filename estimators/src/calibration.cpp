#include "redlab/estimators/calibration.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <optional>
#include <sstream>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>

#include "calibration_checks.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/estimators/table_offsets.hpp"

namespace redlab::estimators {

using calibration_detail::channel_text;
using calibration_detail::check_forces;
using calibration_detail::check_noise;
using calibration_detail::check_prediction_inputs;
using calibration_detail::check_scales;
using calibration_detail::kMaxMisalignment_rad;
using calibration_detail::kMisfitAlpha;

namespace {

/// A direction along which the positions' specific forces spread (RMS) by less than this
/// fraction of their RMS magnitude counts as unvisited: the design's rank test.
constexpr double kMinSpreadFraction = 0.01;
/// Two positions whose residuals correlate beyond this cannot be told apart (outlier aliasing).
constexpr double kAliasCorrelation = 0.999;
/// Gauss–Newton of the quadratic model: step cap, and the convergence test on the change of the
/// weighted fitted values, squared, relative to the per-sample noise variance σ².
constexpr int kMaxGaussNewtonSteps = 50;
constexpr double kGaussNewtonTolerance = 1e-12;
/// Pair tolerance (cosine) of calibrated_block: fitted dual-axis pairs need not be orthogonal.
constexpr double kCalibratedPairCosine = 0.1;
/// Ridge of optimal_plan's greedy start and of its exchanges (the rows are O(1)).
constexpr double kGreedyRidge = 1e-6;
constexpr double kExchangeRidge = 1e-12;
/// Smallest gain of log det that counts as an improving exchange.
constexpr double kExchangeGain = 1e-10;
/// Exchange rounds per position at most (it stops far earlier: each round gains).
constexpr int kMaxExchangeRounds = 100;
/// optimal_plan's spread starts: first points tried, and how many of the best are exchanged.
constexpr int kSpreadFirstPoints = 64;
constexpr int kSpreadStartsExchanged = 4;
/// Noise degrees of freedom above which F(d, ν) is taken as χ²(d)/d.
constexpr double kNoiseDofAsKnown = 1e6;
/// Distributions: iteration caps and the smallest divisor of the continued fraction.
constexpr int kMaxFractionTerms = 100000;
constexpr int kBisectionSteps = 200;
constexpr double kTiny = 1e-300;
constexpr double kEps = std::numeric_limits<double>::epsilon();

std::string fixed_text(double x, int precision) {
  std::ostringstream os;
  os.precision(precision);
  os << x;
  return os.str();
}

/// "(0.577, 0.577, 0.577)": `precision` significant digits, components below 5e-4 of the
/// largest shown as 0 (an eigenvector's rounding noise is not a direction).
std::string vec_text(const Vec3& v, int precision = 3) {
  const double cut = 5e-4 * v.cwiseAbs().maxCoeff();
  const auto part = [&](double x) { return fixed_text(std::abs(x) < cut ? 0.0 : x, precision); };
  return "(" + part(v.x()) + ", " + part(v.y()) + ", " + part(v.z()) + ")";
}

/// A line's direction, signed so that its largest component is positive (an eigenvector's sign
/// is arbitrary).
std::string direction_text(const Vec3& v) {
  Eigen::Index largest = 0;
  v.cwiseAbs().maxCoeff(&largest);
  return vec_text(v(largest) < 0.0 ? Vec3(-v) : v);
}

}  // namespace

namespace calibration_detail {

std::string channel_text(const Block& block, int c) {
  return "channel " + std::to_string(c + 1) + " (" + block.channel_label(c) + ")";
}

}  // namespace calibration_detail

namespace {

int parameter_count(bool quadratic) { return quadratic ? 5 : 4; }

// ---------------------------------------------------------------------------------------------
// Distributions: the F point of the misfit test and the t point of the outlier test.

double log_beta(double a, double b) {
  int sign = 0;
  return ::lgamma_r(a, &sign) + ::lgamma_r(b, &sign) - ::lgamma_r(a + b, &sign);
}

/// Continued fraction of the incomplete beta function (modified Lentz); converges quickly for
/// x < (a + 1)/(a + b + 2).
double beta_fraction(double a, double b, double x) {
  const double qab = a + b;
  const double qap = a + 1.0;
  const double qam = a - 1.0;
  double c = 1.0;
  double d = 1.0 - qab * x / qap;
  if (std::abs(d) < kTiny) {
    d = kTiny;
  }
  d = 1.0 / d;
  double h = d;
  for (int m = 1; m < kMaxFractionTerms; ++m) {
    const double md = static_cast<double>(m);
    const double m2 = 2.0 * md;
    double aa = md * (b - md) * x / ((qam + m2) * (a + m2));
    d = 1.0 + aa * d;
    d = std::abs(d) < kTiny ? kTiny : d;
    c = 1.0 + aa / c;
    c = std::abs(c) < kTiny ? kTiny : c;
    d = 1.0 / d;
    h *= d * c;
    aa = -(a + md) * (qab + md) * x / ((a + m2) * (qap + m2));
    d = 1.0 + aa * d;
    d = std::abs(d) < kTiny ? kTiny : d;
    c = 1.0 + aa / c;
    c = std::abs(c) < kTiny ? kTiny : c;
    d = 1.0 / d;
    const double delta = d * c;
    h *= delta;
    if (std::abs(delta - 1.0) < kEps) {
      break;
    }
  }
  return h;
}

/// Regularised incomplete beta I_x(a, b).
double beta_regularised(double a, double b, double x) {
  if (x <= 0.0) {
    return 0.0;
  }
  if (x >= 1.0) {
    return 1.0;
  }
  const double front = std::exp(a * std::log(x) + b * std::log1p(-x) - log_beta(a, b));
  if (x < (a + 1.0) / (a + b + 2.0)) {
    return front * beta_fraction(a, b, x) / a;
  }
  return 1.0 - front * beta_fraction(b, a, 1.0 - x) / b;
}

/// Upper tail of F(d1, d2) at x ≥ 0, without cancellation: I_{d2/(d2 + d1·x)}(d2/2, d1/2).
double f_sf(double x, double d1, double d2) {
  return beta_regularised(0.5 * d2, 0.5 * d1, d2 / (d2 + d1 * x));
}

/// x with f_sf(x, d1, d2) = alpha, by bisection in log x (f_sf falls monotonically).
double f_threshold(double alpha, double d1, double d2) {
  double lo = 1e-12;
  double hi = 1.0;
  while (f_sf(hi, d1, d2) > alpha && hi < 1e300) {
    lo = hi;
    hi *= 16.0;
  }
  for (int i = 0; i < kBisectionSteps && hi / lo > 1.0 + 4.0 * kEps; ++i) {
    const double mid = std::sqrt(lo * hi);
    if (f_sf(mid, d1, d2) > alpha) {
      lo = mid;
    } else {
      hi = mid;
    }
  }
  return std::sqrt(lo * hi);
}

// ---------------------------------------------------------------------------------------------
// Observability.

/// The weighted spread of a plan's specific forces, shared by its channels' checks.
struct PlanSpread {
  double W{0.0};             ///< Σ weights
  Vec3 f_mean{Vec3::Zero()};  ///< weighted mean specific force (m/s²)
  double f2{0.0};            ///< weighted mean |f|² ((m/s²)²)
  Mat3 M{Mat3::Zero()};      ///< weighted spread Σ w (f − f̄)(f − f̄)ᵀ / W ((m/s²)²)
  double tau{0.0};           ///< eigenvalues of M at or below this count as unvisited
  Eigen::SelfAdjointEigenSolver<Mat3> eig;
  int rank{0};
};

PlanSpread spread_of(const std::vector<Vec3>& f, const std::vector<double>& w) {
  PlanSpread sp;
  for (std::size_t j = 0; j < f.size(); ++j) {
    sp.W += w[j];
    sp.f_mean += w[j] * f[j];
    sp.f2 += w[j] * f[j].squaredNorm();
  }
  if (!(sp.W > 0.0) || !(sp.f2 > 0.0)) {
    return sp;
  }
  sp.f_mean /= sp.W;
  sp.f2 /= sp.W;
  for (std::size_t j = 0; j < f.size(); ++j) {
    const Vec3 d = f[j] - sp.f_mean;
    sp.M.noalias() += (w[j] / sp.W) * d * d.transpose();
  }
  sp.tau = kMinSpreadFraction * kMinSpreadFraction * sp.f2;
  sp.eig.compute(sp.M);
  sp.rank = static_cast<int>((sp.eig.eigenvalues().array() > sp.tau).count());
  return sp;
}

/// Why channel c's parameters cannot be separated by positions `f` with weights `w` (0: the
/// position is not used) and their spread `sp`, or nothing when they can. See the header's
/// "Observability".
std::optional<CalibrationPlanError> channel_unobservable(const Block& nominal, int c, const std::vector<Vec3>& f,
                                                         const std::vector<double>& w, const PlanSpread& sp,
                                                         bool quadratic) {
  const auto who = [&] { return channel_text(nominal, c); };
  if (!(sp.W > 0.0) || !(sp.f2 > 0.0)) {
    return CalibrationPlanError(who() + ": the positions cannot determine the scale: every position has zero specific "
                                          "force; a still block on the table sees 1 g",
                                c, kScale);
  }
  const Vec3& f_mean = sp.f_mean;
  const double f2 = sp.f2;
  const Mat3& M = sp.M;
  const double tau = sp.tau;
  const auto& eig = sp.eig;
  const int rank = sp.rank;
  const double W = sp.W;
  const Vec3& n0 = nominal.axis_inB(c);
  const auto [u, wt] = tilt_basis(n0);

  if (rank < 3) {
    const double var_s = n0.dot(M * n0);
    if (var_s <= tau) {
      const double s_mean = n0.dot(f_mean);
      if (std::abs(s_mean) < kMinSpreadFraction * std::sqrt(f2)) {
        return CalibrationPlanError(who() + ": the positions cannot determine the scale: this axis sees no "
                                            "specific force at any position (it is horizontal at every one); add "
                                            "positions where it points up and down",
                                    c, kScale);
      }
      return CalibrationPlanError(who() + ": the positions cannot separate the bias from the scale: every "
                                          "position gives this axis the same specific force (" +
                                        fixed_text(s_mean, 4) + " m/s²); add positions where it points up and down",
                                  c, kBias);
    }
    const int null_dims = 3 - rank;
    const Eigen::Matrix<double, 3, Eigen::Dynamic> D = eig.eigenvectors().leftCols(null_dims);
    const bool toward_w = (D.transpose() * wt).norm() > (D.transpose() * u).norm();
    const Vec3 t = toward_w ? wt : u;
    std::string geometry;
    std::string remedy;
    if (rank == 1) {
      geometry = "the positions' specific forces differ only along one line, " +
                 direction_text(eig.eigenvectors().col(2)) + " in block axes";
      remedy = "add positions that tilt the block about another axis, so that the forces span all three block axes";
    } else {
      const Vec3 normal = eig.eigenvectors().col(0);
      geometry = "every position's specific force lies in one plane, normal to " + direction_text(normal) +
                 " in block axes";
      remedy = "add positions that turn " + direction_text(normal) + " up or down";
    }
    return CalibrationPlanError(who() + ": the positions cannot resolve the axis's tilt " + (toward_w ? "w" : "u") +
                                      " (toward " + vec_text(t) + " in block axes): " + geometry + "; " + remedy,
                                c, toward_w ? kTiltW : kTiltU);
  }

  if (quadratic) {
    std::vector<double> s;
    int used = 0;
    for (std::size_t j = 0; j < f.size(); ++j) {
      if (w[j] > 0.0) {
        s.push_back(n0.dot(f[j]));
        ++used;
      }
    }
    std::sort(s.begin(), s.end());
    std::vector<double> distinct{s.front()};
    for (const double v : s) {
      if (v - distinct.back() > kMinSpreadFraction * std::sqrt(f2)) {
        distinct.push_back(v);
      }
    }
    if (distinct.size() < 3) {
      std::string list;
      for (std::size_t k = 0; k < distinct.size(); ++k) {
        list += (k == 0 ? "" : " and ") + fixed_text(distinct[k], 4);
      }
      return CalibrationPlanError(who() + ": the positions cannot separate the quadratic term from the scale and bias: "
                                          "this axis sees only " +
                                        std::to_string(distinct.size()) + " distinct specific force" +
                                        (distinct.size() == 1 ? "" : "s") + " (" + list +
                                        " m/s²), and a quadratic needs three; add positions where it sees a third "
                                        "value (e.g. with the axis horizontal, or at 45°)",
                                  c, kQuadratic);
    }
    // s² must not be an affine function of f over the positions: its weighted residual on [f, 1].
    Eigen::MatrixXd A(used, 4);
    Eigen::VectorXd y(used);
    int row = 0;
    for (std::size_t j = 0; j < f.size(); ++j) {
      if (w[j] > 0.0) {
        const double sw = std::sqrt(w[j] / W);
        A.row(row) << sw * f[j].transpose(), sw;
        const double sj = n0.dot(f[j]);
        y(row) = sw * sj * sj;
        ++row;
      }
    }
    const Eigen::VectorXd x = A.householderQr().solve(y);
    const double rms = (y - A * x).norm();
    if (rms < kMinSpreadFraction * f2) {
      return CalibrationPlanError(who() + ": the positions cannot separate the quadratic term from the scale, bias "
                                          "and tilts: over these positions the square of this axis's specific force "
                                          "is an affine function of the specific force; add positions at other angles "
                                          "between the axis and the vertical",
                                  c, kQuadratic);
    }
  }
  return std::nullopt;
}

void check_plan_weighted(const Block& nominal, const std::vector<Vec3>& f, const std::vector<double>& w,
                         bool quadratic) {
  const PlanSpread sp = spread_of(f, w);
  for (int c = 0; c < nominal.channel_count(); ++c) {
    if (auto problem = channel_unobservable(nominal, c, f, w, sp, quadratic)) {
      throw *problem;
    }
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Input checks.

namespace calibration_detail {

void check_noise(const NoiseModel& noise, const Block& block, const char* who) {
  const int n = block.channel_count();
  if (noise.R.rows() != n || noise.R.cols() != n) {
    throw std::invalid_argument(std::string(who) + ": noise.R is " + std::to_string(noise.R.rows()) + "x" +
                                std::to_string(noise.R.cols()) + "; block '" + block.name() + "' has " +
                                std::to_string(n) + " channels");
  }
  if (noise.c.size() != n) {
    throw std::invalid_argument(std::string(who) + ": noise.c has " + std::to_string(noise.c.size()) +
                                " entries; block '" + block.name() + "' has " + std::to_string(n) + " channels");
  }
  for (int i = 0; i < n; ++i) {
    if (!(noise.R(i, i) > 0.0) || !std::isfinite(noise.R(i, i))) {
      throw std::invalid_argument(std::string(who) + ": noise.R of " + channel_text(block, i) + " is " +
                                  number_text(noise.R(i, i)) + " counts²; a variance must be positive and finite");
    }
    if (!(noise.c(i) > 0.0) || !std::isfinite(noise.c(i))) {
      throw std::invalid_argument(std::string(who) + ": noise.c of " + channel_text(block, i) + " is " +
                                  number_text(noise.c(i)) +
                                  "; the integrated autocorrelation must be positive and finite (1 for white noise)");
    }
  }
  if (!noise.R.allFinite() || noise.R.llt().info() != Eigen::Success) {
    throw std::invalid_argument(std::string(who) + ": noise.R is not a positive definite covariance");
  }
  if (!std::isfinite(noise.dof) || noise.dof < 0.0 || (noise.dof > 0.0 && noise.dof <= 2.0)) {
    throw std::invalid_argument(std::string(who) + ": noise.dof = " + number_text(noise.dof) +
                                " must be 0 (noise known) or above 2 (its degrees of freedom)");
  }
}

void check_forces(const std::vector<Vec3>& f, const char* who) {
  if (f.empty()) {
    throw std::invalid_argument(std::string(who) + ": the plan has no positions");
  }
  for (std::size_t j = 0; j < f.size(); ++j) {
    if (!f[j].allFinite()) {
      throw std::invalid_argument(std::string(who) + ": position " + std::to_string(j + 1) + " has specific force " +
                                  vec_text(f[j]) + ", not finite");
    }
  }
}

void check_scales(const VecN& scale, const Block& block, const char* who) {
  if (scale.size() != block.channel_count()) {
    throw std::invalid_argument(std::string(who) + ": " + std::to_string(scale.size()) + " nominal scales; block '" +
                                block.name() + "' has " + std::to_string(block.channel_count()) + " channels");
  }
  for (int c = 0; c < block.channel_count(); ++c) {
    if (!(scale(c) > 0.0) || !std::isfinite(scale(c))) {
      throw std::invalid_argument(std::string(who) + ": the nominal scale of " + channel_text(block, c) + " is " +
                                  number_text(scale(c)) + " counts per m/s²; it must be positive and finite");
    }
  }
}

void check_prediction_inputs(const Block& block, double seconds_each, const NoiseModel& noise, const VecN& scale,
                             const char* who) {
  check_noise(noise, block, who);
  check_scales(scale, block, who);
  if (!(seconds_each > 0.0) || !std::isfinite(seconds_each)) {
    throw std::invalid_argument(std::string(who) + ": seconds_each = " + number_text(seconds_each) +
                                " s must be positive and finite");
  }
  if (!(noise.sample_rate_Hz > 0.0) || !std::isfinite(noise.sample_rate_Hz)) {
    throw std::invalid_argument(std::string(who) + ": noise.sample_rate_Hz = " + number_text(noise.sample_rate_Hz) +
                                " Hz must be positive and finite");
  }
}

}  // namespace calibration_detail

namespace {

// ---------------------------------------------------------------------------------------------
// One channel's fit.

/// The model and its Jacobian row for θ = (a, b) or (a, b, q).
double model_output(const Eigen::VectorXd& theta, const Vec3& f, bool quadratic) {
  if (quadratic) {
    return quadratic_channel_output(theta.head<5>(), f);
  }
  return theta.head<3>().dot(f) + theta(3);
}

Eigen::RowVectorXd model_row(const Eigen::VectorXd& theta, const Vec3& f, bool quadratic) {
  Eigen::RowVectorXd row(parameter_count(quadratic));
  if (quadratic) {
    row = quadratic_channel_gradient(theta.head<5>(), f).transpose();
  } else {
    row << f.transpose(), 1.0;
  }
  return row;
}

/// The weighted least-squares solution of one channel on the kept positions.
struct ChannelSolution {
  Eigen::VectorXd theta;       ///< (a, b[, q])
  Eigen::MatrixXd R;           ///< p×p upper-triangular factor of the weighted Jacobian (√samples units)
  Eigen::MatrixXd B;           ///< R⁻ᵀ·Aᵀ over the kept positions (p × kept): leverages and hat matrix
  std::vector<int> kept;       ///< indices of the kept positions, ascending
  std::vector<double> residual;  ///< y − model at every position (counts)
};

struct ChannelData {
  const std::vector<Vec3>* f;
  std::vector<double> y;        ///< counts, per position
  std::vector<double> samples;  ///< N_j
  double sigma2;                ///< R_ii·c_i (counts²)
  bool quadratic;
  const Block* block;
  int channel;
  std::string who() const { return channel_text(*block, channel); }  ///< "channel 3 (S2.a)", for messages
};

/// QR of the weighted Jacobian at θ over the kept positions, and the Gauss–Newton/LS step.
struct Linearised {
  Eigen::MatrixXd A;
  Eigen::VectorXd r;
  Eigen::HouseholderQR<Eigen::MatrixXd> qr;
};

Linearised linearise(const ChannelData& d, const std::vector<int>& kept, const Eigen::VectorXd& theta) {
  const int p = parameter_count(d.quadratic);
  Linearised L{Eigen::MatrixXd(static_cast<Eigen::Index>(kept.size()), p),
               Eigen::VectorXd(static_cast<Eigen::Index>(kept.size())), {}};
  for (std::size_t k = 0; k < kept.size(); ++k) {
    const auto j = static_cast<std::size_t>(kept[k]);
    const double sw = std::sqrt(d.samples[j]);
    const auto row = static_cast<Eigen::Index>(k);
    if (d.quadratic) {
      L.A.row(row) = sw * quadratic_channel_gradient(theta.head<5>(), (*d.f)[j]).transpose();
    } else {
      L.A.row(row).head<3>() = sw * (*d.f)[j].transpose();
      L.A(row, 3) = sw;
    }
    L.r(row) = sw * (d.y[j] - model_output(theta, (*d.f)[j], d.quadratic));
  }
  L.qr.compute(L.A);
  return L;
}

/// Linear fit on [f, 1] or [f, 1, g] (g a per-position extra regressor), kept positions only.
Eigen::VectorXd linear_solve(const ChannelData& d, const std::vector<int>& kept, const std::vector<double>* extra) {
  const int p = extra != nullptr ? 5 : 4;
  Eigen::MatrixXd A(static_cast<Eigen::Index>(kept.size()), p);
  Eigen::VectorXd y(static_cast<Eigen::Index>(kept.size()));
  for (std::size_t k = 0; k < kept.size(); ++k) {
    const auto j = static_cast<std::size_t>(kept[k]);
    const double sw = std::sqrt(d.samples[j]);
    const auto row = static_cast<Eigen::Index>(k);
    A.row(row).head<3>() = sw * (*d.f)[j].transpose();
    A(row, 3) = sw;
    if (extra != nullptr) {
      A(row, 4) = sw * (*extra)[j];
    }
    y(row) = sw * d.y[j];
  }
  return A.householderQr().solve(y);
}

/// The solution at θ, with the QR of the weighted Jacobian there.
ChannelSolution finish_solution(const ChannelData& d, const std::vector<int>& kept, Eigen::VectorXd theta,
                                const Linearised& L) {
  const int p = parameter_count(d.quadratic);
  ChannelSolution out;
  out.R = L.qr.matrixQR().topLeftCorner(p, p).triangularView<Eigen::Upper>();
  out.B = out.R.transpose().triangularView<Eigen::Lower>().solve(L.A.transpose());
  out.kept = kept;
  out.residual.resize(d.y.size());
  for (std::size_t j = 0; j < d.y.size(); ++j) {
    out.residual[j] = d.y[j] - model_output(theta, (*d.f)[j], d.quadratic);
  }
  out.theta = std::move(theta);
  return out;
}

ChannelSolution solve_channel(const ChannelData& d, const std::vector<int>& kept) {
  const int p = parameter_count(d.quadratic);
  Eigen::VectorXd theta = Eigen::VectorXd::Zero(p);
  if (!d.quadratic) {
    // Linear: the design does not depend on θ, so one QR gives both θ and its covariance.
    Linearised L = linearise(d, kept, theta);
    theta = L.qr.solve(L.r);
    return finish_solution(d, kept, std::move(theta), L);
  }
  theta = linear_solve(d, kept, nullptr);
  {
    const double k = theta.head<3>().norm();
    if (!(k > 0.0) || !std::isfinite(k)) {
      throw std::invalid_argument(d.who() + ": the fitted scale is " + number_text(k) +
                                  "; the channel's output does not follow the specific force");
    }
    const Vec3 n = theta.head<3>() / k;
    std::vector<double> s2(d.y.size());
    for (std::size_t j = 0; j < s2.size(); ++j) {
      const double s = n.dot((*d.f)[j]);
      s2[j] = s * s;
    }
    theta = linear_solve(d, kept, &s2);
    bool converged = false;
    for (int step = 0; step < kMaxGaussNewtonSteps; ++step) {
      const Linearised L = linearise(d, kept, theta);
      const Eigen::VectorXd delta = L.qr.solve(L.r);
      theta += delta;
      if ((L.A * delta).squaredNorm() < kGaussNewtonTolerance * d.sigma2) {
        converged = true;
        break;
      }
    }
    if (!converged) {
      throw std::invalid_argument(d.who() + ": the quadratic fit did not converge in " +
                                  std::to_string(kMaxGaussNewtonSteps) +
                                  " Gauss-Newton steps; the data do not follow the model (check the positions' "
                                  "specific forces and the channel's wiring)");
    }
  }
  const Linearised L = linearise(d, kept, theta);
  return finish_solution(d, kept, std::move(theta), L);
}

/// ∂φ/∂θ, φ = (k, b, tilt_u, tilt_w[, q]), θ = (a, b[, q]).
Eigen::MatrixXd reparametrisation_jacobian(const Eigen::VectorXd& theta, const Vec3& n0, bool quadratic) {
  const int p = parameter_count(quadratic);
  const Mat3 J = axis_parameters_jacobian(theta.head<3>(), n0);
  Eigen::MatrixXd G = Eigen::MatrixXd::Zero(p, p);
  G.block<1, 3>(kScale, 0) = J.row(0);
  G(kBias, 3) = 1.0;
  G.block<1, 3>(kTiltU, 0) = J.row(1);
  G.block<1, 3>(kTiltW, 0) = J.row(2);
  if (quadratic) {
    G(kQuadratic, 4) = 1.0;
  }
  return G;
}

/// Standardised residuals (rule 4) of every position; 0 where the leverage is 1.
std::vector<double> standardised(const ChannelData& d, const ChannelSolution& s) {
  std::vector<double> z(d.y.size(), 0.0);
  std::vector<bool> is_kept(d.y.size(), false);
  const double sigma = std::sqrt(d.sigma2);
  for (std::size_t k = 0; k < s.kept.size(); ++k) {
    const auto j = static_cast<std::size_t>(s.kept[k]);
    is_kept[j] = true;
    const double one_minus_h = 1.0 - s.B.col(static_cast<Eigen::Index>(k)).squaredNorm();
    if (one_minus_h > 1e-12) {
      z[j] = s.residual[j] * std::sqrt(d.samples[j]) / (sigma * std::sqrt(one_minus_h));
    }
  }
  const Eigen::MatrixXd Rt = s.R.transpose();
  for (std::size_t j = 0; j < d.y.size(); ++j) {
    if (is_kept[j]) {
      continue;
    }
    // A removed position: its prediction error over sd = σ·sqrt(1/N_j + xᵀ(AᵀA)⁻¹x).
    const Eigen::VectorXd x = model_row(s.theta, (*d.f)[j], d.quadratic).transpose();
    const Eigen::VectorXd v = Rt.triangularView<Eigen::Lower>().solve(x);
    z[j] = s.residual[j] / (sigma * std::sqrt(1.0 / d.samples[j] + v.squaredNorm()));
  }
  return z;
}

struct ChannelOutcome {
  ChannelSolution solution;
  std::vector<int> outliers;
  std::vector<double> z;
};

/// Rule 4's loop: flag and remove the worst outlier while it is identifiable and the rest still
/// determines every parameter.
ChannelOutcome fit_with_outliers(const Block& nominal, int c, const ChannelData& d, double threshold) {
  const int p = parameter_count(d.quadratic);
  std::vector<int> kept(d.y.size());
  for (std::size_t j = 0; j < kept.size(); ++j) {
    kept[j] = static_cast<int>(j);
  }
  ChannelOutcome out{solve_channel(d, kept), {}, {}};
  const double sigma = std::sqrt(d.sigma2);
  for (;;) {
    out.z = standardised(d, out.solution);
    // χ² of the kept positions (unit weights σ²/N_j), for the scatter of the others.
    double chi2 = 0.0;
    for (const int j : kept) {
      const double e = out.solution.residual[static_cast<std::size_t>(j)] *
                       std::sqrt(d.samples[static_cast<std::size_t>(j)]) / sigma;
      chi2 += e * e;
    }
    const int dof = static_cast<int>(kept.size()) - p;
    int worst_k = -1;
    double worst_excess = 1.0;
    for (std::size_t k = 0; k < kept.size(); ++k) {
      const double z = out.z[static_cast<std::size_t>(kept[k])];
      // s_j²: χ² per degree of freedom without position j (SS₍ⱼ₎ = SS − z_j²), floored at 1.
      const double scatter2 = dof >= 2 ? std::max(1.0, (chi2 - z * z) / (dof - 1)) : 1.0;
      const double excess = std::abs(z) / (threshold * std::sqrt(scatter2));
      if (excess > worst_excess) {
        worst_excess = excess;
        worst_k = static_cast<int>(k);
      }
    }
    if (worst_k < 0) {
      break;
    }
    const int worst = kept[static_cast<std::size_t>(worst_k)];
    const Eigen::MatrixXd& B = out.solution.B;
    const double h_w = B.col(worst_k).squaredNorm();
    std::vector<int> aliases;
    for (std::size_t k = 0; k < kept.size() && 1.0 - h_w > 1e-12; ++k) {
      const double h_k = B.col(static_cast<Eigen::Index>(k)).squaredNorm();
      if (static_cast<int>(k) == worst_k || 1.0 - h_k <= 1e-12) {
        continue;
      }
      // Cov(residuals) ∝ I − H: corr_jk = −H_jk/√((1 − h_j)(1 − h_k)).
      const double corr =
          -B.col(worst_k).dot(B.col(static_cast<Eigen::Index>(k))) / std::sqrt((1.0 - h_w) * (1.0 - h_k));
      if (std::abs(corr) > kAliasCorrelation) {
        aliases.push_back(kept[k]);
      }
    }
    out.outliers.push_back(worst);
    if (!aliases.empty()) {
      // Indistinguishable: flag them all, keep them, stop.
      out.outliers.insert(out.outliers.end(), aliases.begin(), aliases.end());
      break;
    }
    std::vector<int> reduced;
    for (const int j : kept) {
      if (j != worst) {
        reduced.push_back(j);
      }
    }
    bool removable = static_cast<int>(reduced.size()) - p >= 1;
    if (removable) {
      std::vector<double> w(d.y.size(), 0.0);
      for (const int j : reduced) {
        w[static_cast<std::size_t>(j)] = d.samples[static_cast<std::size_t>(j)];
      }
      removable = !channel_unobservable(nominal, c, *d.f, w, spread_of(*d.f, w), d.quadratic).has_value();
    }
    if (!removable) {
      break;  // flagged and kept: the rest could not stand alone
    }
    kept = std::move(reduced);
    out.solution = solve_channel(d, kept);
  }
  std::sort(out.outliers.begin(), out.outliers.end());
  return out;
}

// ---------------------------------------------------------------------------------------------
// Plan rows (predict_plan, optimal_plan).

/// Row of the dimensionless Jacobian of channel c at position f, divided by k0·g:
/// (s/g, 1, u·f/g, w·f/g[, s²/g²]) for φ̃ = (k/k0, b/(k0·g), tilt_u, tilt_w[, q·g/k0]).
Eigen::VectorXd plan_row(const Vec3& n0, const Vec3& u, const Vec3& w, const Vec3& f, bool quadratic) {
  Eigen::VectorXd x(parameter_count(quadratic));
  const double s = n0.dot(f) / kGravity;
  x(0) = s;
  x(1) = 1.0;
  x(2) = u.dot(f) / kGravity;
  x(3) = w.dot(f) / kGravity;
  if (quadratic) {
    x(4) = s * s;
  }
  return x;
}

}  // namespace

const char* to_string(ChannelParameter p) {
  switch (p) {
    case kScale:
      return "scale";
    case kBias:
      return "bias";
    case kTiltU:
      return "tilt u";
    case kTiltW:
      return "tilt w";
    case kQuadratic:
      return "quadratic";
  }
  return "unknown";
}

std::pair<Vec3, Vec3> tilt_basis(const Vec3& n0) {
  const Vec3 reference = std::abs(n0.z()) > 0.9 ? Vec3::UnitX() : Vec3::UnitZ();
  const Vec3 u = reference.cross(n0).normalized();
  const Vec3 w = n0.cross(u);
  return {u, w};
}

AxisParameters axis_parameters(const Vec3& a, const Vec3& n0) {
  const auto [u, w] = tilt_basis(n0);
  const double along = a.dot(n0);
  return {a.norm(), a.dot(u) / along, a.dot(w) / along};
}

Mat3 axis_parameters_jacobian(const Vec3& a, const Vec3& n0) {
  const auto [u, w] = tilt_basis(n0);
  const double along = a.dot(n0);
  const double tu = a.dot(u) / along;
  const double tw = a.dot(w) / along;
  Mat3 J;
  J.row(0) = a.transpose() / a.norm();
  J.row(1) = (u - tu * n0).transpose() / along;
  J.row(2) = (w - tw * n0).transpose() / along;
  return J;
}

double quadratic_channel_output(const Vec<5>& theta, const Vec3& f_inB) {
  const Vec3 a = theta.head<3>();
  const double af = a.dot(f_inB);
  return af + theta(3) + theta(4) * af * af / a.squaredNorm();
}

Vec<5> quadratic_channel_gradient(const Vec<5>& theta, const Vec3& f_inB) {
  const Vec3 a = theta.head<3>();
  const double k = a.norm();
  const Vec3 n = a / k;
  const double s = n.dot(f_inB);
  Vec<5> g;
  g.head<3>() = f_inB + (2.0 * theta(4) * s / k) * (f_inB - s * n);
  g(3) = 1.0;
  g(4) = s * s;
  return g;
}

double misfit_threshold(int dof, double noise_dof, double alpha) {
  if (dof < 1) {
    throw std::invalid_argument("misfit_threshold: dof = " + std::to_string(dof) + " must be at least 1");
  }
  if (!(alpha > 0.0 && alpha < 1.0)) {
    throw std::invalid_argument("misfit_threshold: alpha = " + number_text(alpha) + " must lie in (0, 1)");
  }
  if (!std::isfinite(noise_dof) || noise_dof < 0.0) {
    throw std::invalid_argument("misfit_threshold: noise_dof = " + number_text(noise_dof) +
                                " must be 0 (known) or positive");
  }
  const double d = static_cast<double>(dof);
  if (noise_dof == 0.0 || noise_dof > kNoiseDofAsKnown) {
    return stats::chi2_threshold(alpha, d) / d;
  }
  return f_threshold(alpha, d, noise_dof);
}

double outlier_threshold(double z, double noise_dof) {
  if (!(z > 0.0) || !std::isfinite(z)) {
    throw std::invalid_argument("outlier_threshold: z = " + number_text(z) + " must be positive and finite");
  }
  if (!std::isfinite(noise_dof) || noise_dof < 0.0) {
    throw std::invalid_argument("outlier_threshold: noise_dof = " + number_text(noise_dof) +
                                " must be 0 (known) or positive");
  }
  if (noise_dof == 0.0 || noise_dof > kNoiseDofAsKnown) {
    return z;
  }
  const double two_sided = 2.0 * stats::normal_cdf(-z);
  return std::sqrt(f_threshold(two_sided, 1.0, noise_dof));
}

std::vector<Vec3> tumble_plan_f_inB(int positions) {
  std::vector<Vec3> f;
  const Mat3 I = Mat3::Identity();
  if (positions == 6) {
    for (int k = 0; k < 3; ++k) {
      f.push_back(kGravity * I.col(k));
      f.push_back(-kGravity * I.col(k));
    }
  } else if (positions == 12) {
    for (int i = 0; i < 3; ++i) {
      for (int j = i + 1; j < 3; ++j) {
        for (const double si : {1.0, -1.0}) {
          for (const double sj : {1.0, -1.0}) {
            f.push_back(kGravity * (si * I.col(i) + sj * I.col(j)).normalized());
          }
        }
      }
    }
  } else if (positions == 24) {
    const double big = 1.0 + std::sqrt(2.0);
    for (int k = 0; k < 3; ++k) {
      const int i = (k + 1) % 3;
      const int j = (k + 2) % 3;
      for (const double sk : {1.0, -1.0}) {
        for (const double si : {1.0, -1.0}) {
          for (const double sj : {1.0, -1.0}) {
            f.push_back(kGravity * (sk * big * I.col(k) + si * I.col(i) + sj * I.col(j)).normalized());
          }
        }
      }
    }
  } else {
    throw std::invalid_argument("tumble_plan_f_inB: " + std::to_string(positions) +
                                " positions; the table plans have 6, 12 or 24");
  }
  return f;
}

void check_plan(const Block& nominal, const std::vector<Vec3>& f_inB, bool quadratic) {
  check_forces(f_inB, "check_plan");
  check_plan_weighted(nominal, f_inB, std::vector<double>(f_inB.size(), 1.0), quadratic);
}

CalibrationFit fit_calibration(const Block& nominal, const std::vector<PositionMean>& positions,
                               const NoiseModel& noise, const CalibrationFitOptions& options) {
  if (options.table_offsets) {
    return fit_calibration_with_table_offsets(nominal, positions, noise, options);
  }
  const int n = nominal.channel_count();
  const bool quadratic = options.quadratic;
  const int p = parameter_count(quadratic);
  check_noise(noise, nominal, "fit_calibration");
  if (!(options.outlier_z > 0.0) || !std::isfinite(options.outlier_z)) {
    throw std::invalid_argument("fit_calibration: options.outlier_z = " + number_text(options.outlier_z) +
                                " must be positive and finite");
  }
  if (positions.empty()) {
    throw std::invalid_argument("fit_calibration: no positions");
  }
  std::vector<Vec3> f(positions.size());
  std::vector<double> samples(positions.size());
  for (std::size_t j = 0; j < positions.size(); ++j) {
    const PositionMean& pos = positions[j];
    const std::string where =
        "fit_calibration: position " + std::to_string(j + 1) + (pos.label.empty() ? "" : " (" + pos.label + ")");
    if (pos.mean.size() != n) {
      throw std::invalid_argument(where + ": mean has " + std::to_string(pos.mean.size()) + " entries; block '" +
                                  nominal.name() + "' has " + std::to_string(n) + " channels");
    }
    for (int c = 0; c < n; ++c) {
      if (!std::isfinite(pos.mean(c))) {
        throw std::invalid_argument(where + ": the mean of " + channel_text(nominal, c) + " is " +
                                    number_text(pos.mean(c)) + ", not finite");
      }
    }
    if (pos.samples <= 0) {
      throw std::invalid_argument(where + ": samples = " + std::to_string(pos.samples) + " must be positive");
    }
    if (!pos.f_inB.allFinite()) {
      throw std::invalid_argument(where + ": specific force " + vec_text(pos.f_inB) + " is not finite");
    }
    f[j] = pos.f_inB;
    samples[j] = static_cast<double>(pos.samples);
  }
  check_plan_weighted(nominal, f, samples, quadratic);

  const double z_threshold = outlier_threshold(options.outlier_z, noise.dof);
  CalibrationFit fit;
  fit.quadratic = quadratic;
  fit.positions = static_cast<int>(positions.size());
  fit.channels.resize(static_cast<std::size_t>(n));
  std::vector<std::vector<bool>> kept_at(positions.size(), std::vector<bool>(static_cast<std::size_t>(n), false));
  std::vector<double> sigma(static_cast<std::size_t>(n));
  std::vector<Eigen::MatrixXd> cov_unscaled(static_cast<std::size_t>(n));
  for (int c = 0; c < n; ++c) {
    ChannelData d{&f, std::vector<double>(positions.size()), samples, noise.R(c, c) * noise.c(c), quadratic,
                  &nominal, c};
    for (std::size_t j = 0; j < positions.size(); ++j) {
      d.y[j] = positions[j].mean(c);
    }
    sigma[static_cast<std::size_t>(c)] = std::sqrt(d.sigma2);
    const ChannelOutcome o = fit_with_outliers(nominal, c, d, z_threshold);
    const ChannelSolution& s = o.solution;
    const Vec3& n0 = nominal.axis_inB(c);
    const Vec3 a = s.theta.head<3>();
    const double k = a.norm();
    const double misalignment = std::atan2(a.cross(n0).norm(), a.dot(n0));
    if (!(misalignment <= kMaxMisalignment_rad)) {
      throw std::invalid_argument("fit_calibration: " + d.who() + ": the fitted axis " + vec_text(a / k) + " is " +
                                  fixed_text(misalignment * kRadToDeg, 4) + " deg from the nominal axis " +
                                  vec_text(n0) +
                                  "; tilts are defined within 45 deg: check this channel's axis in the block file, "
                                  "or its wiring (a reversed channel fits 180 deg away)");
    }
    const AxisParameters ax = axis_parameters(a, n0);
    ChannelFit& out = fit.channels[static_cast<std::size_t>(c)];
    out.scale_counts_per_mps2 = ax.scale_counts_per_mps2;
    out.bias_counts = s.theta(3);
    out.axis_inB = a / k;
    out.tilt_u_rad = ax.tilt_u_rad;
    out.tilt_w_rad = ax.tilt_w_rad;
    out.misalignment_rad = misalignment;
    out.quadratic_counts_per_mps2_2 = quadratic ? s.theta(4) : 0.0;
    // Rules 2–3: Cov(φ) = σ²·G(AᵀA)⁻¹Gᵀ = σ²·ZᵀZ with Rᵀ·Z = Gᵀ.
    const Eigen::MatrixXd G = reparametrisation_jacobian(s.theta, n0, quadratic);
    const Eigen::MatrixXd Z = s.R.transpose().triangularView<Eigen::Lower>().solve(G.transpose());
    cov_unscaled[static_cast<std::size_t>(c)] = d.sigma2 * (Z.transpose() * Z);
    double ss = 0.0;
    for (const int j : s.kept) {
      ss += s.residual[static_cast<std::size_t>(j)] * s.residual[static_cast<std::size_t>(j)];
      kept_at[static_cast<std::size_t>(j)][static_cast<std::size_t>(c)] = true;
    }
    out.residual_rms_counts = std::sqrt(ss / static_cast<double>(s.kept.size()));
    out.outliers = o.outliers;
    for (const int j : o.outliers) {
      if (!std::binary_search(s.kept.begin(), s.kept.end(), j)) {
        out.excluded.push_back(j);
      }
    }
    out.residuals_counts = s.residual;
    out.standardised_residuals = o.z;
    fit.dof += static_cast<int>(s.kept.size()) - p;
  }

  // Rule 5: whitened χ² over positions, with the correlation matrix of R.
  const VecN sd = noise.R.diagonal().cwiseSqrt();
  const MatNN P = noise.R.cwiseQuotient(sd * sd.transpose());
  const Eigen::LDLT<MatNN> P_all(P);
  for (std::size_t j = 0; j < positions.size(); ++j) {
    std::vector<int> idx;
    for (int c = 0; c < n; ++c) {
      if (kept_at[j][static_cast<std::size_t>(c)]) {
        idx.push_back(c);
      }
    }
    if (idx.empty()) {
      continue;
    }
    const auto m = static_cast<Eigen::Index>(idx.size());
    Eigen::MatrixXd Ps(m, m);
    Eigen::VectorXd e(m);
    for (Eigen::Index r = 0; r < m; ++r) {
      const int c = idx[static_cast<std::size_t>(r)];
      e(r) = fit.channels[static_cast<std::size_t>(c)].residuals_counts[j] * std::sqrt(samples[j]) /
             sigma[static_cast<std::size_t>(c)];
      for (Eigen::Index q = 0; q < m; ++q) {
        Ps(r, q) = P(c, idx[static_cast<std::size_t>(q)]);
      }
    }
    fit.chi2 += m == n ? e.dot(P_all.solve(e)) : e.dot(Ps.ldlt().solve(e));
  }
  if (fit.dof > 0) {
    fit.chi2_per_dof_threshold = misfit_threshold(fit.dof, noise.dof, kMisfitAlpha);
    const double per_dof = fit.chi2 / static_cast<double>(fit.dof);
    if (options.inflate_on_misfit && per_dof > fit.chi2_per_dof_threshold) {
      fit.se_inflation = std::sqrt(per_dof);
    }
  }
  if (noise.dof > 0.0) {
    fit.noise_dof_factor = std::sqrt(noise.dof / (noise.dof - 2.0));
  }
  const double factor = fit.se_inflation * fit.noise_dof_factor;
  for (int c = 0; c < n; ++c) {
    ChannelFit& out = fit.channels[static_cast<std::size_t>(c)];
    out.cov = (factor * factor) * cov_unscaled[static_cast<std::size_t>(c)];
    out.se.resize(static_cast<std::size_t>(p));
    for (int k = 0; k < p; ++k) {
      out.se[static_cast<std::size_t>(k)] = std::sqrt(out.cov(k, k));
    }
  }
  return fit;
}

Block CalibrationFit::calibrated_block(const Block& nominal) const {
  if (static_cast<int>(channels.size()) != nominal.channel_count()) {
    throw std::invalid_argument("calibrated_block: the fit has " + std::to_string(channels.size()) +
                                " channels; block '" + nominal.name() + "' has " +
                                std::to_string(nominal.channel_count()));
  }
  std::vector<Vec3> axes;
  axes.reserve(channels.size());
  for (const ChannelFit& ch : channels) {
    axes.push_back(ch.axis_inB);
  }
  BlockTolerances tol;
  tol.pair_cosine = kCalibratedPairCosine;
  return Block(nominal.name(), std::move(axes), nominal.sensors(), tol);
}

PlanPrediction predict_plan(const Block& nominal, const std::vector<Vec3>& f_inB, double seconds_each,
                            const NoiseModel& noise, const VecN& scale_counts_per_mps2, bool quadratic) {
  check_forces(f_inB, "predict_plan");
  check_prediction_inputs(nominal, seconds_each, noise, scale_counts_per_mps2, "predict_plan");
  check_plan_weighted(nominal, f_inB, std::vector<double>(f_inB.size(), 1.0), quadratic);
  const int p = parameter_count(quadratic);
  const double samples = seconds_each * noise.sample_rate_Hz;
  PlanPrediction out;
  out.se.resize(static_cast<std::size_t>(nominal.channel_count()));
  for (int c = 0; c < nominal.channel_count(); ++c) {
    const Vec3& n0 = nominal.axis_inB(c);
    const auto [u, w] = tilt_basis(n0);
    const double k0 = scale_counts_per_mps2(c);
    const double sigma2 = noise.R(c, c) * noise.c(c);
    // Weighted dimensionless Jacobian: rows k0·g·plan_row·sqrt(N/σ²); F̃ = AᵀA.
    const double row_scale = k0 * kGravity * std::sqrt(samples / sigma2);
    Eigen::MatrixXd A(static_cast<Eigen::Index>(f_inB.size()), p);
    for (std::size_t j = 0; j < f_inB.size(); ++j) {
      A.row(static_cast<Eigen::Index>(j)) = row_scale * plan_row(n0, u, w, f_inB[j], quadratic).transpose();
    }
    const Eigen::HouseholderQR<Eigen::MatrixXd> qr(A);
    const Eigen::MatrixXd R = qr.matrixQR().topLeftCorner(p, p).triangularView<Eigen::Upper>();
    for (int k = 0; k < p; ++k) {
      out.log_det_information += 2.0 * std::log(std::abs(R(k, k)));
    }
    // Cov(φ̃) = R⁻¹R⁻ᵀ = ZᵀZ with Rᵀ·Z = I.
    const Eigen::MatrixXd Z =
        R.transpose().triangularView<Eigen::Lower>().solve(Eigen::MatrixXd::Identity(p, p));
    out.trace_covariance += Z.squaredNorm();
    const Eigen::VectorXd var = Z.colwise().squaredNorm().transpose();
    // φ = S·φ̃, S = (k0, k0·g, 1, 1[, k0/g]).
    std::vector<double>& se = out.se[static_cast<std::size_t>(c)];
    se.resize(static_cast<std::size_t>(p));
    se[kScale] = k0 * std::sqrt(var(kScale));
    se[kBias] = k0 * kGravity * std::sqrt(var(kBias));
    se[kTiltU] = std::sqrt(var(kTiltU));
    se[kTiltW] = std::sqrt(var(kTiltW));
    if (quadratic) {
      se[kQuadratic] = k0 / kGravity * std::sqrt(var(kQuadratic));
    }
  }
  return out;
}

OptimalPlan optimal_plan(const Block& nominal, const std::vector<Vec3>& candidates_f_inB, int positions,
                         double seconds_each, const NoiseModel& noise, const VecN& scale_counts_per_mps2,
                         bool quadratic) {
  check_forces(candidates_f_inB, "optimal_plan");
  check_prediction_inputs(nominal, seconds_each, noise, scale_counts_per_mps2, "optimal_plan");
  const int p = parameter_count(quadratic);
  const int C = static_cast<int>(candidates_f_inB.size());
  if (positions < p) {
    throw std::invalid_argument("optimal_plan: " + std::to_string(positions) + " positions cannot determine the " +
                                std::to_string(p) + " parameters of each channel; ask for at least " +
                                std::to_string(p));
  }
  if (positions > C) {
    throw std::invalid_argument("optimal_plan: " + std::to_string(positions) + " positions asked from " +
                                std::to_string(C) + " candidates; each candidate is used at most once (list an "
                                "attitude twice to allow it twice)");
  }
  try {
    check_plan(nominal, candidates_f_inB, quadratic);
  } catch (const CalibrationPlanError& e) {
    throw CalibrationPlanError(std::string("no plan from these candidates can calibrate the block: ") + e.what(),
                               e.channel(), e.parameter());
  }
  const int n = nominal.channel_count();
  // X[c]: p × C normalised rows; the criterion Σ_c log det(Σ_chosen x·xᵀ) differs from
  // PlanPrediction::log_det_information by a constant of the noise and the dwell.
  std::vector<Eigen::MatrixXd> X(static_cast<std::size_t>(n), Eigen::MatrixXd(p, C));
  for (int c = 0; c < n; ++c) {
    const Vec3& n0 = nominal.axis_inB(c);
    const auto [u, w] = tilt_basis(n0);
    for (int j = 0; j < C; ++j) {
      X[static_cast<std::size_t>(c)].col(j) =
          plan_row(n0, u, w, candidates_f_inB[static_cast<std::size_t>(j)], quadratic);
    }
  }
  const auto information = [&](const std::vector<int>& chosen, double ridge) {
    std::vector<Eigen::MatrixXd> F(static_cast<std::size_t>(n), ridge * Eigen::MatrixXd::Identity(p, p));
    for (int c = 0; c < n; ++c) {
      for (const int j : chosen) {
        F[static_cast<std::size_t>(c)].noalias() +=
            X[static_cast<std::size_t>(c)].col(j) * X[static_cast<std::size_t>(c)].col(j).transpose();
      }
    }
    return F;
  };
  // V[c] = F_c⁻¹·X_c by solves.
  const auto solved = [&](const std::vector<Eigen::MatrixXd>& F) {
    std::vector<Eigen::MatrixXd> V(static_cast<std::size_t>(n));
    for (int c = 0; c < n; ++c) {
      V[static_cast<std::size_t>(c)] = F[static_cast<std::size_t>(c)].ldlt().solve(X[static_cast<std::size_t>(c)]);
    }
    return V;
  };

  // Σ_c log det(F_c) of a design (with the exchange ridge, so a singular start scores low but finite).
  const auto criterion = [&](const std::vector<int>& chosen) {
    double total = 0.0;
    for (const Eigen::MatrixXd& F : information(chosen, kExchangeRidge)) {
      total += F.ldlt().vectorD().array().log().sum();
    }
    return total;
  };
  // Fedorov exchange: det(F − xᵢxᵢᵀ + xⱼxⱼᵀ)/det F = (1 + dⱼ)(1 − dᵢ) + dᵢⱼ², dᵢⱼ = xᵢᵀF⁻¹xⱼ;
  // the best swap over all (chosen, unchosen) pairs, until none gains.
  const auto exchange = [&](std::vector<int> chosen) {
    std::vector<bool> used(static_cast<std::size_t>(C), false);
    for (const int j : chosen) {
      used[static_cast<std::size_t>(j)] = true;
    }
    const auto N = static_cast<Eigen::Index>(chosen.size());
    Eigen::ArrayXXd ratio(N, C);
    for (int round = 0; round < kMaxExchangeRounds * positions; ++round) {
      const std::vector<Eigen::MatrixXd> V = solved(information(chosen, kExchangeRidge));
      ratio.setOnes();
      for (int c = 0; c < n; ++c) {
        const Eigen::MatrixXd& Xc = X[static_cast<std::size_t>(c)];
        const Eigen::MatrixXd& Vc = V[static_cast<std::size_t>(c)];
        Eigen::MatrixXd Xs(p, N);
        for (Eigen::Index k = 0; k < N; ++k) {
          Xs.col(k) = Xc.col(chosen[static_cast<std::size_t>(k)]);
        }
        const Eigen::ArrayXXd D = (Xs.transpose() * Vc).array();                        // dᵢⱼ
        const Eigen::ArrayXd d_all = Xc.cwiseProduct(Vc).colwise().sum().transpose().array();  // dⱼ
        Eigen::ArrayXd d_chosen(N);
        for (Eigen::Index k = 0; k < N; ++k) {
          d_chosen(k) = d_all(chosen[static_cast<std::size_t>(k)]);
        }
        ratio *= ((1.0 - d_chosen).matrix() * (1.0 + d_all).matrix().transpose()).array() + D.square();
      }
      double best_gain = kExchangeGain;
      Eigen::Index best_out = -1;
      int best_in = -1;
      for (int j = 0; j < C; ++j) {
        if (used[static_cast<std::size_t>(j)]) {
          continue;
        }
        for (Eigen::Index k = 0; k < N; ++k) {
          const double r = ratio(k, j);
          if (r > 0.0 && std::log(r) > best_gain) {
            best_gain = std::log(r);
            best_out = k;
            best_in = j;
          }
        }
      }
      if (best_out < 0) {
        break;
      }
      used[static_cast<std::size_t>(chosen[static_cast<std::size_t>(best_out)])] = false;
      used[static_cast<std::size_t>(best_in)] = true;
      chosen[static_cast<std::size_t>(best_out)] = best_in;
    }
    return chosen;
  };

  // Start 1: greedy from a tiny ridge, the candidate with the largest Σ_c log(1 + xᵀF⁻¹x)
  // (determinant lemma) at each step, then exchange.
  std::vector<int> greedy;
  {
    std::vector<bool> used(static_cast<std::size_t>(C), false);
    while (static_cast<int>(greedy.size()) < positions) {
      const std::vector<Eigen::MatrixXd> V = solved(information(greedy, kGreedyRidge));
      int best = -1;
      double best_gain = -std::numeric_limits<double>::infinity();
      for (int j = 0; j < C; ++j) {
        if (used[static_cast<std::size_t>(j)]) {
          continue;
        }
        double gain = 0.0;
        for (int c = 0; c < n; ++c) {
          gain += std::log1p(X[static_cast<std::size_t>(c)].col(j).dot(V[static_cast<std::size_t>(c)].col(j)));
        }
        if (gain > best_gain) {
          best_gain = gain;
          best = j;
        }
      }
      greedy.push_back(best);
      used[static_cast<std::size_t>(best)] = true;
    }
  }
  std::vector<int> chosen = exchange(greedy);
  double best_value = criterion(chosen);

  // Further starts: the most spread subsets, by farthest-point sampling of the specific forces
  // from kSpreadFirstPoints first points evenly spaced in the candidate list (ties to the lower
  // index); the kSpreadStartsExchanged best of them are exchanged. On a sphere of attitudes
  // they land in the basins of the balanced designs (Σ f = 0, Σ f·fᵀ ∝ I) that exchange from
  // the greedy start can miss (e.g. ±x and four points of the y–z circle off its centre).
  {
    const int firsts = std::min(C, kSpreadFirstPoints);
    std::vector<std::pair<double, std::vector<int>>> spreads;
    std::vector<double> distance(static_cast<std::size_t>(C));
    for (int k = 0; k < firsts; ++k) {
      std::vector<int> spread{static_cast<int>(static_cast<long long>(k) * C / firsts)};
      const Vec3& f0 = candidates_f_inB[static_cast<std::size_t>(spread[0])];
      for (int j = 0; j < C; ++j) {
        distance[static_cast<std::size_t>(j)] = (candidates_f_inB[static_cast<std::size_t>(j)] - f0).norm();
      }
      while (static_cast<int>(spread.size()) < positions) {
        for (const int chosen_j : spread) {
          distance[static_cast<std::size_t>(chosen_j)] = -1.0;
        }
        const auto next = static_cast<int>(std::max_element(distance.begin(), distance.end()) - distance.begin());
        spread.push_back(next);
        const Vec3& f_next = candidates_f_inB[static_cast<std::size_t>(next)];
        for (int j = 0; j < C; ++j) {
          double& current = distance[static_cast<std::size_t>(j)];
          current = std::min(current, (candidates_f_inB[static_cast<std::size_t>(j)] - f_next).norm());
        }
      }
      spreads.emplace_back(criterion(spread), std::move(spread));
    }
    std::stable_sort(spreads.begin(), spreads.end(),
                     [](const auto& x, const auto& y) { return x.first > y.first; });
    for (int k = 0; k < std::min(kSpreadStartsExchanged, static_cast<int>(spreads.size())); ++k) {
      std::vector<int> candidate = exchange(std::move(spreads[static_cast<std::size_t>(k)].second));
      const double value = criterion(candidate);
      if (value > best_value + kExchangeGain) {
        best_value = value;
        chosen = std::move(candidate);
      }
    }
  }
  std::sort(chosen.begin(), chosen.end());
  std::vector<Vec3> f;
  f.reserve(chosen.size());
  for (const int j : chosen) {
    f.push_back(candidates_f_inB[static_cast<std::size_t>(j)]);
  }
  OptimalPlan out;
  out.chosen = std::move(chosen);
  out.prediction = predict_plan(nominal, f, seconds_each, noise, scale_counts_per_mps2, quadratic);
  return out;
}

}  // namespace redlab::estimators
