// Table-free calibration: still-interval detection, the gauge-fixed model, its joint maximum-
// likelihood fit by Levenberg–Marquardt with the directions eliminated by their Schur complement,
// and imu_tk's triad parametrisation. The model, the gauge and the detection rule are documented
// in the header.
#include "redlab/estimators/table_free_calibration.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>
#include <utility>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <Eigen/SVD>

#include "calibration_checks.hpp"
#include "redlab/estimators/number_text.hpp"

namespace redlab::estimators {
using calibration_detail::channel_text;

namespace {

using Mat2 = Mat<2, 2>;
using Vec2 = Vec<2>;
using Vec4 = Vec<4>;
using MatX2 = Eigen::Matrix<double, Eigen::Dynamic, 2>;

/// Gauge channel 1 must be at least this far from ±channel 0's nominal axis (rad).
constexpr double kGaugePairMinAngle_rad = 10.0 * kDegToRad;
/// The channel parameters' information with the directions eliminated, scaled by their
/// information with the directions known, is singular when its smallest eigenvalue is below this
/// fraction of its largest: some combination of parameters would then have a standard error over
/// 1e5 times the one it has when the directions are known.
constexpr double kSingularInformation = 1e-10;
/// Levenberg–Marquardt damping (dimensionless, Marquardt's diagonal scaling).
constexpr double kMuInitial = 1e-4;
constexpr double kMuMin = 1e-15;
constexpr double kMuMax = 1e12;
/// The linear (ellipsoid) initial guess needs this many intervals: 9 coefficients of a quadric.
constexpr int kEllipsoidMinIntervals = 9;

/// A value with `digits` significant digits, for messages.
std::string rounded(double x, int digits = 3) {
  if (x == 0.0 || !std::isfinite(x)) {
    return number_text(x);
  }
  const double scale = std::pow(10.0, digits - 1 - static_cast<int>(std::floor(std::log10(std::abs(x)))));
  return number_text(std::round(x * scale) / scale);
}

std::string interval_text(const StillInterval& s, std::size_t j) {
  return "interval " + std::to_string(j) + " (samples " + std::to_string(s.begin) + "–" + std::to_string(s.end) + ")";
}

/// Smallest over largest eigenvalue of the centred scatter of `points` (0: coplanar; ≈ 1 for
/// points spread evenly over a sphere).
double spread(const std::vector<Vec3>& points) {
  Vec3 mean = Vec3::Zero();
  for (const Vec3& p : points) {
    mean += p;
  }
  mean /= static_cast<double>(points.size());
  Mat3 scatter = Mat3::Zero();
  for (const Vec3& p : points) {
    scatter.noalias() += (p - mean) * (p - mean).transpose();
  }
  const Eigen::SelfAdjointEigenSolver<Mat3> eig(scatter, Eigen::EigenvaluesOnly);
  const Vec3 ev = eig.eigenvalues();
  return ev(2) > 0.0 ? std::max(ev(0), 0.0) / ev(2) : 0.0;
}

/// Coordinates of the means in their 3-D principal subspace, each channel's deviation from its
/// average first multiplied by `weight` (e.g. 1/scale, so that the affine image of the directions
/// is nearly isometric): their spread is the directions' spread, whatever the channels' signs.
std::vector<Vec3> principal_coordinates(const std::vector<StillInterval>& intervals, const VecN& weight) {
  const Eigen::Index n = weight.size();
  const auto m = static_cast<Eigen::Index>(intervals.size());
  Eigen::MatrixXd X(n, m);
  for (Eigen::Index j = 0; j < m; ++j) {
    X.col(j) = weight.cwiseProduct(intervals[static_cast<std::size_t>(j)].mean);
  }
  X.colwise() -= Eigen::VectorXd(X.rowwise().mean());
  Eigen::MatrixXd P = Eigen::MatrixXd::Identity(n, 3);
  if (n > 3) {
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(X, Eigen::ComputeThinU);
    P = svd.matrixU().leftCols(3);
  }
  std::vector<Vec3> z(static_cast<std::size_t>(m));
  for (Eigen::Index j = 0; j < m; ++j) {
    z[static_cast<std::size_t>(j)] = P.transpose() * X.col(j);
  }
  return z;
}

/// Window variance of x[t, t+w) (units²), accumulated about the window's first sample so that a
/// large offset does not cancel.
double window_variance(const Eigen::Ref<const Eigen::MatrixXd>& x, Eigen::Index channel, Eigen::Index t, int w) {
  const double origin = x(channel, t);
  double s1 = 0.0;
  double s2 = 0.0;
  for (Eigen::Index k = t; k < t + w; ++k) {
    const double d = x(channel, k) - origin;
    s1 += d;
    s2 += d * d;
  }
  const double wd = static_cast<double>(w);
  return std::max(0.0, (s2 - s1 * s1 / wd) / (wd - 1.0));
}

/// The q-quantile (0 ≤ q ≤ 1, lower order statistic) of `v` (copied).
double quantile(std::vector<double> v, double q) {
  const auto k = static_cast<std::ptrdiff_t>(std::floor(q * static_cast<double>(v.size() - 1)));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[static_cast<std::size_t>(k)];
}

/// A noise level that can divide: a channel whose quiet windows are exactly constant (noise below
/// one quantisation step) takes its smallest positive window variance; a channel constant
/// everywhere gets 0 and is left out of the window statistic.
double usable_level(double level, const Eigen::MatrixXd& var, Eigen::Index channel) {
  if (level > 0.0) {
    return level;
  }
  double smallest = 0.0;
  for (Eigen::Index k = 0; k < var.cols(); ++k) {
    const double v = var(channel, k);
    if (v > 0.0 && (smallest == 0.0 || v < smallest)) {
      smallest = v;
    }
  }
  return smallest;
}

/// ρ of every window for the noise levels `level` (0 entries ignored).
std::vector<double> window_statistic(const Eigen::MatrixXd& var, const VecN& level) {
  std::vector<double> rho(static_cast<std::size_t>(var.cols()), 0.0);
  int used = 0;
  for (Eigen::Index i = 0; i < var.rows(); ++i) {
    used += level(i) > 0.0 ? 1 : 0;
  }
  for (Eigen::Index k = 0; k < var.cols(); ++k) {
    double sum = 0.0;
    for (Eigen::Index i = 0; i < var.rows(); ++i) {
      if (level(i) > 0.0) {
        sum += var(i, k) / level(i);
      }
    }
    rho[static_cast<std::size_t>(k)] = used > 0 ? sum / used : 0.0;
  }
  return rho;
}

/// Solves L·X = B in place (L lower triangular, the whitening factor).
template <typename Derived>
void whiten(const MatNN& L, Eigen::MatrixBase<Derived>& B) {
  L.triangularView<Eigen::Lower>().solveInPlace(B);
}

/// The normal equations of one state (weights N_j·S⁻¹): channel block U (p × p), direction
/// blocks V_j (2 × 2), couplings W = [W_0 … W_{m−1}] (p × 2m, interval j in columns 2j, 2j+1),
/// gradients g = Jᵀ·W·r (r = observed − predicted; g_d stacked like W's columns) and χ².
struct NormalEquations {
  Eigen::MatrixXd U;
  Eigen::VectorXd gc;
  std::vector<Mat2> V;
  Eigen::MatrixXd W;
  Eigen::VectorXd gd;
  double chi2{0.0};
};

/// What the fit works on, fixed over the iterations.
struct TableFreeProblem {
  const TableFreeModel& model;
  const std::vector<StillInterval>& intervals;
  Eigen::LLT<MatNN> llt;       ///< of S = D·R·D (counts²)
  MatNN L;                     ///< its lower Cholesky factor
  /// S⁻¹, the weight matrix itself: it enters U = S⁻¹ ⊗ H as a matrix and weighs every
  /// interval's residual and direction Jacobian, so it is formed once (by a solve).
  MatNN S_inv;
  Eigen::MatrixXd Pi;          ///< full_from_reduced()
  std::vector<double> sqrt_n;  ///< √N_j
};

VecN whitened_residual(const TableFreeProblem& pr, const MatN3& A, const VecN& b, const Vec3& u, std::size_t j) {
  VecN e = pr.intervals[j].mean - (pr.model.gravity_mps2() * (A * u) + b);
  whiten(pr.L, e);
  return pr.sqrt_n[j] * e;
}

double chi2_of(const TableFreeProblem& pr, const MatN3& A, const VecN& b, const std::vector<Vec3>& u) {
  double chi2 = 0.0;
  for (std::size_t j = 0; j < u.size(); ++j) {
    chi2 += whitened_residual(pr, A, b, u[j], j).squaredNorm();
  }
  return chi2;
}

/// The normal equations, using their structure. In the full parameters φ (a_i, b_i per channel)
/// the Jacobian of interval j's means is I_n ⊗ h_jᵀ, h_j = (g·u_j, 1): every channel has the same
/// regressors. Hence, with s_j = N_j·S⁻¹·r_j and D_j = N_j·S⁻¹·J_dj (J_dj = g·A·T_j, n × 2):
///   U_φ = S⁻¹ ⊗ Σ_j N_j h_j h_jᵀ,    g_φ (channel i) = Σ_j s_ji·h_j,
///   W_φj (channel i) = h_j·D_j.row(i),  V_j = J_djᵀ D_j,  g_dj = J_djᵀ s_j,  χ² = Σ_j r_jᵀ s_j,
/// and the reduced blocks are Πᵀ U_φ Π, Πᵀ g_φ and Πᵀ W_φj. The same as whitening the dense
/// Jacobian of TableFreeModel::jacobian (the tests check the information against an independent
/// numerical one), in O(n²) per interval instead of O(n²·p).
NormalEquations normal_equations(const TableFreeProblem& pr, const MatN3& A, const VecN& b, const std::vector<Vec3>& u) {
  const int n = pr.model.channel_count();
  const std::size_t m = u.size();
  const double g = pr.model.gravity_mps2();
  NormalEquations ne;
  ne.V.resize(m);
  ne.gd.resize(2 * static_cast<Eigen::Index>(m));
  Mat<4, 4> H = Mat<4, 4>::Zero();
  Eigen::Matrix<double, 4, Eigen::Dynamic> G4 = Eigen::Matrix<double, 4, Eigen::Dynamic>::Zero(4, n);
  Eigen::MatrixXd W_full(4 * n, 2 * static_cast<Eigen::Index>(m));
  for (std::size_t j = 0; j < m; ++j) {
    const double nj = pr.sqrt_n[j] * pr.sqrt_n[j];
    const VecN r = pr.intervals[j].mean - (g * (A * u[j]) + b);
    const VecN s = nj * (pr.S_inv * r);
    const MatX2 Jd = g * A.lazyProduct(TableFreeModel::tangent_basis(u[j]));
    const MatX2 D = nj * pr.S_inv.lazyProduct(Jd);
    Vec4 h;
    h << g * u[j], 1.0;
    H.noalias() += nj * h * h.transpose();
    G4.noalias() += h * s.transpose();
    const Mat2 V = Jd.transpose() * D;
    ne.V[j] = 0.5 * (V + V.transpose());
    const auto col = 2 * static_cast<Eigen::Index>(j);
    ne.gd.segment<2>(col).noalias() = Jd.transpose() * s;
    ne.chi2 += r.dot(s);
    for (int i = 0; i < n; ++i) {
      W_full.block<4, 2>(4 * i, col).noalias() = h * D.row(i);
    }
  }
  ne.W.noalias() = pr.Pi.transpose() * W_full;
  Eigen::MatrixXd U_full(4 * n, 4 * n);
  Eigen::VectorXd g_full(4 * n);
  for (int i = 0; i < n; ++i) {
    g_full.segment<4>(4 * i) = G4.col(i);
    for (int k = 0; k < n; ++k) {
      U_full.block<4, 4>(4 * i, 4 * k) = pr.S_inv(i, k) * H;
    }
  }
  ne.U.noalias() = pr.Pi.transpose() * U_full * pr.Pi;
  ne.gc.noalias() = pr.Pi.transpose() * g_full;
  return ne;
}

/// The directions eliminated: S = U_μ − Σ W_j V_μj⁻¹ W_jᵀ = U_μ − W·Y with Y = blockdiag(V_μj⁻¹)·Wᵀ
/// (2m × p), and z = blockdiag(V_μj⁻¹)·g_d, kept for back-substitution: δ_j = z_j − Y_j·Δθ.
/// μ = 0 gives the Fisher information's Schur complement, the inverse of the channel parameters'
/// covariance.
struct Reduced {
  Eigen::MatrixXd S;
  Eigen::VectorXd rhs;
  Eigen::MatrixXd Y;
  Eigen::VectorXd z;
  bool ok{true};
};

/// X solving V·X = B for a symmetric positive definite 2 × 2 V, by Cramer's rule (V's adjugate
/// over its determinant); false if V is not positive definite.
template <typename Derived, typename Result>
bool solve_2x2(const Mat2& V, const Eigen::MatrixBase<Derived>& B, Result&& X) {
  const double det = V(0, 0) * V(1, 1) - V(0, 1) * V(1, 0);
  if (!(V(0, 0) > 0.0 && det > 0.0)) {
    return false;
  }
  Mat2 adjugate;
  adjugate << V(1, 1), -V(0, 1), -V(1, 0), V(0, 0);
  X.noalias() = (adjugate / det) * B;
  return true;
}

Reduced reduce(const NormalEquations& ne, double mu) {
  Reduced r;
  const auto m2 = static_cast<Eigen::Index>(2 * ne.V.size());
  r.Y.resize(m2, ne.U.rows());
  r.z.resize(m2);
  for (std::size_t j = 0; j < ne.V.size(); ++j) {
    Mat2 V = ne.V[j];
    V.diagonal() += mu * ne.V[j].diagonal();
    const auto row = 2 * static_cast<Eigen::Index>(j);
    if (!solve_2x2(V, ne.W.middleCols<2>(row).transpose(), r.Y.middleRows<2>(row)) ||
        !solve_2x2(V, ne.gd.segment<2>(row), r.z.segment<2>(row))) {
      r.ok = false;
      return r;
    }
  }
  r.S = ne.U;
  r.S.diagonal() += mu * ne.U.diagonal();
  r.S.noalias() -= ne.W * r.Y;
  r.rhs = ne.gc;
  r.rhs.noalias() -= ne.W * r.z;
  return r;
}

/// Whether the channel information S (the Schur complement: directions unknown) is singular. It
/// is scaled by the information the parameters would have with the directions known (U's
/// diagonal, never rounding noise), so the test reads: some combination of parameters has a
/// variance above 1/kSingularInformation times the one it would have with known directions. If
/// so, `direction` is that eigenvector in θ units.
bool singular_direction(const Eigen::MatrixXd& S, const Eigen::VectorXd& known_information,
                        Eigen::VectorXd& direction) {
  Eigen::Index none = 0;
  if (!(known_information.minCoeff(&none) > 0.0)) {
    direction = Eigen::VectorXd::Unit(S.rows(), none);  // no interval informs this parameter at all
    return true;
  }
  const Eigen::VectorXd scale = known_information.cwiseSqrt().cwiseInverse();
  const Eigen::MatrixXd K = scale.asDiagonal() * S * scale.asDiagonal();
  const Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(K);
  const Eigen::VectorXd ev = eig.eigenvalues();
  if (ev(0) > kSingularInformation * ev(ev.size() - 1)) {
    return false;
  }
  direction = scale.asDiagonal() * eig.eigenvectors().col(0);
  return true;
}

[[noreturn]] void refuse_singular(const Block& nominal, const TableFreeModel& model, const Eigen::VectorXd& theta,
                                  const Eigen::VectorXd& direction, std::size_t m) {
  // Name the channel and parameter that move most along the null direction, each in its natural
  // scale: k and b relative to k·g, the tilts in radians.
  int worst_channel = 0;
  ChannelParameter worst = kScale;
  double largest = -1.0;
  Eigen::MatrixXd G;
  for (int i = 0; i < model.channel_count(); ++i) {
    Vec4 q;
    try {
      q = model.channel_parameters(theta, i, &G);
    } catch (const std::invalid_argument&) {
      continue;
    }
    const Vec4 dq = G * direction;
    const double k = std::max(std::abs(q(kScale)), std::numeric_limits<double>::min());
    const std::array<double, 4> size{std::abs(dq(kScale)) / k, std::abs(dq(kBias)) / (k * model.gravity_mps2()),
                                     std::abs(dq(kTiltU)), std::abs(dq(kTiltW))};
    for (int c = 0; c < 4; ++c) {
      if (size[static_cast<std::size_t>(c)] > largest) {
        largest = size[static_cast<std::size_t>(c)];
        worst_channel = i;
        worst = static_cast<ChannelParameter>(c);
      }
    }
  }
  throw CalibrationPlanError("table-free calibration of block '" + nominal.name() + "': the " + std::to_string(m) +
                                 " still intervals cannot separate " + channel_text(nominal, worst_channel) + "'s " +
                                 to_string(worst) +
                                 " from the other parameters (the Fisher information is singular along it, as when "
                                 "the block is turned about only one or two axes); add still orientations turned "
                                 "about a third axis, e.g. each face of the block up in turn",
                             worst_channel, worst);
}

[[noreturn]] void refuse_spread(const Block& nominal, std::size_t m, double s, double needed) {
  throw CalibrationPlanError("table-free calibration of block '" + nominal.name() + "': the " + std::to_string(m) +
                                 " still orientations lie close to one plane (direction spread " + rounded(s) +
                                 ", needs at least " + rounded(needed) +
                                 "), so each bias cannot be told apart from its axis' component normal to that "
                                 "plane; add orientations out of that plane (each axis up and down, and between)",
                             -1, kBias);
}

/// Directions of the intervals for given A, b: whitened least squares f_j, then normalised.
void directions_from(const TableFreeProblem& pr, const MatN3& A, const VecN& b, std::vector<Vec3>& u) {
  MatN3 Aw = A;
  whiten(pr.L, Aw);
  const Eigen::LDLT<Mat3> ldlt(Mat3(Aw.transpose() * Aw));
  for (std::size_t j = 0; j < pr.intervals.size(); ++j) {
    VecN y = pr.intervals[j].mean - b;
    whiten(pr.L, y);
    const Vec3 f = ldlt.solve(Aw.transpose() * y);
    const double norm = f.norm();
    u[j] = norm > 0.0 ? Vec3(f / norm) : Vec3(Vec3::UnitZ());
  }
}

/// Per-channel least squares of (a_i, b_i) for given directions (weights N_j; the channels'
/// correlation is left to the joint fit).
void channels_from(const TableFreeProblem& pr, const std::vector<Vec3>& u, MatN3& A, VecN& b) {
  const double g = pr.model.gravity_mps2();
  Mat<4, 4> H = Mat<4, 4>::Zero();
  std::vector<Vec4> h(u.size());
  for (std::size_t j = 0; j < u.size(); ++j) {
    h[j] << g * u[j], 1.0;
    const double nj = pr.sqrt_n[j] * pr.sqrt_n[j];
    H.noalias() += nj * h[j] * h[j].transpose();
  }
  const Eigen::LDLT<Mat<4, 4>> ldlt(H);
  for (int i = 0; i < pr.model.channel_count(); ++i) {
    Vec4 rhs = Vec4::Zero();
    for (std::size_t j = 0; j < u.size(); ++j) {
      rhs += pr.sqrt_n[j] * pr.sqrt_n[j] * pr.intervals[j].mean(i) * h[j];
    }
    const Vec4 x = ldlt.solve(rhs);
    A.row(i) = x.head<3>().transpose();
    b(i) = x(3);
  }
}

/// Initial guess from nominal scale and bias: alternate directions and per-channel fits, and keep
/// the pass with the lowest χ² (the alternation need not converge: a channel wired reversed
/// distorts the first directions).
void nominal_guess(const TableFreeProblem& pr, const Block& nominal, const TableFreeOptions& o, MatN3& A, VecN& b,
                   std::vector<Vec3>& u) {
  const int n = nominal.channel_count();
  MatN3 A_pass = nominal.N();
  for (int i = 0; i < n; ++i) {
    A_pass.row(i) *= o.nominal_scale_counts_per_mps2(i);
  }
  VecN b_pass = o.nominal_bias_counts;
  std::vector<Vec3> u_pass(u.size());
  double best = std::numeric_limits<double>::infinity();
  constexpr int kPasses = 4;
  for (int pass = 0; pass < kPasses; ++pass) {
    if (pass > 0) {
      channels_from(pr, u_pass, A_pass, b_pass);
    }
    directions_from(pr, A_pass, b_pass, u_pass);
    const double chi2 = chi2_of(pr, A_pass, b_pass, u_pass);
    if (chi2 < best) {
      best = chi2;
      A = A_pass;
      b = b_pass;
      u = u_pass;
    }
  }
}

/// Linear initial guess from the data alone. Whitened means w_j = L⁻¹ȳ_j lie on an ellipsoid in
/// a 3-D affine subspace: project on it (the 3 leading principal directions), fit the quadric
/// zᵀMz + vᵀz = 1 by linear least squares, read off centre and shape (A up to an orthogonal
/// factor), and take the orthogonal factor (proper or not) that best aligns the axes with nominal.
void linear_guess(const TableFreeProblem& pr, const Block& nominal, MatN3& A, VecN& b, std::vector<Vec3>& u) {
  const int n = nominal.channel_count();
  const std::size_t m = pr.intervals.size();
  const auto mi = static_cast<Eigen::Index>(m);
  Eigen::MatrixXd Wm(n, mi);
  for (std::size_t j = 0; j < m; ++j) {
    VecN w = pr.intervals[j].mean;
    whiten(pr.L, w);
    Wm.col(static_cast<Eigen::Index>(j)) = w;
  }
  const Eigen::VectorXd centre = Wm.rowwise().mean();
  const Eigen::MatrixXd X = Wm.colwise() - centre;
  Eigen::MatrixXd P(n, 3);
  if (n == 3) {
    P.setIdentity();
  } else {
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(X, Eigen::ComputeThinU);
    P = svd.matrixU().leftCols(3);
  }
  std::vector<Vec3> z(m);
  double radius2 = 0.0;
  for (std::size_t j = 0; j < m; ++j) {
    z[j] = P.transpose() * X.col(static_cast<Eigen::Index>(j));
    radius2 += z[j].squaredNorm();
  }
  const double r0 = std::sqrt(radius2 / static_cast<double>(m));
  Eigen::MatrixXd D(mi, 9);
  for (std::size_t j = 0; j < m; ++j) {
    const Vec3 q = z[j] / r0;
    D.row(static_cast<Eigen::Index>(j)) << q(0) * q(0), q(1) * q(1), q(2) * q(2), 2 * q(0) * q(1), 2 * q(0) * q(2),
        2 * q(1) * q(2), q(0), q(1), q(2);
  }
  const Eigen::VectorXd coef = D.colPivHouseholderQr().solve(Eigen::VectorXd::Ones(mi));
  Mat3 M;
  M << coef(0), coef(3), coef(4), coef(3), coef(1), coef(5), coef(4), coef(5), coef(2);
  const Vec3 v = coef.tail<3>();
  const Eigen::LLT<Mat3> m_llt(M);
  if (m_llt.info() != Eigen::Success) {
    throw std::invalid_argument("table-free calibration of block '" + nominal.name() +
                                "': the still intervals' means do not lie on an ellipsoid, so there is no guess from "
                                "the data alone; give the nominal scale and bias of every channel (TableFreeOptions)");
  }
  const Vec3 c_scaled = -0.5 * m_llt.solve(v);
  const double rho = 1.0 + c_scaled.dot(M * c_scaled);
  const Vec3 c = r0 * c_scaled;
  const Mat3 Mz = M / (rho * r0 * r0);  // (z − c)ᵀ Mz (z − c) = 1
  const Mat3 LM = Eigen::LLT<Mat3>(Mz).matrixL();
  const double g = pr.model.gravity_mps2();
  // z − c = B·g·u with Bᵀ Mz B = I/g²: B = L_M⁻ᵀ/g, and u = L_Mᵀ (z − c).
  Mat3 B = Mat3::Identity() / g;
  LM.transpose().triangularView<Eigen::Upper>().solveInPlace(B);
  std::vector<Vec3> u_fit(m);
  for (std::size_t j = 0; j < m; ++j) {
    const Vec3 uj = LM.transpose() * (z[j] - c);
    u_fit[j] = uj.normalized();
  }
  Eigen::MatrixXd Aw = P * B;  // whitened scaled axes
  Eigen::VectorXd bw = centre + P * c;
  const MatNN& L = pr.L;
  const Eigen::MatrixXd A_hat = L.triangularView<Eigen::Lower>() * Aw;
  b = L.triangularView<Eigen::Lower>() * bw;
  // Orthogonal Procrustes: Q minimising Σ |n̂_iᵀ Q − n0_iᵀ|².
  Eigen::MatrixXd N_hat = A_hat;
  for (int i = 0; i < n; ++i) {
    N_hat.row(i).normalize();
  }
  const Mat3 H = N_hat.transpose() * nominal.N();
  const Eigen::JacobiSVD<Mat3> svd(H, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Mat3 Q = svd.matrixU() * svd.matrixV().transpose();
  A = A_hat * Q;
  for (std::size_t j = 0; j < m; ++j) {
    u[j] = Q.transpose() * u_fit[j];
  }
}

void check_inputs(const Block& nominal, const std::vector<StillInterval>& intervals, const NoiseModel& noise,
                  const TableFreeOptions& o) {
  const int n = nominal.channel_count();
  const std::string who = "table-free calibration of block '" + nominal.name() + "': ";
  if (noise.R.rows() != n || noise.R.cols() != n) {
    throw std::invalid_argument(who + "noise R is " + std::to_string(noise.R.rows()) + "×" +
                                std::to_string(noise.R.cols()) + ", expected " + std::to_string(n) + "×" +
                                std::to_string(n) + " (one row per channel)");
  }
  if (!noise.R.allFinite()) {
    throw std::invalid_argument(who + "noise R has a non-finite entry");
  }
  if (noise.c.size() != n) {
    throw std::invalid_argument(who + "noise c has " + std::to_string(noise.c.size()) + " entries, expected " +
                                std::to_string(n) + " (one per channel)");
  }
  for (int i = 0; i < n; ++i) {
    if (!(noise.c(i) > 0.0) || !std::isfinite(noise.c(i))) {
      throw std::invalid_argument(who + "noise c of " + channel_text(nominal, i) + " is " + number_text(noise.c(i)) +
                                  "; the integrated autocorrelation must be positive and finite (1 for white noise)");
    }
  }
  if (!std::isfinite(noise.dof) || !(noise.dof == 0.0 || noise.dof > 2.0)) {
    throw std::invalid_argument(who + "noise dof = " + number_text(noise.dof) +
                                " must be 0 (R known) or above 2 (degrees of freedom R was estimated with)");
  }
  if (!(o.gravity_mps2 > 0.0) || !std::isfinite(o.gravity_mps2)) {
    throw std::invalid_argument(who + "gravity_mps2 = " + number_text(o.gravity_mps2) + " must be positive (m/s²)");
  }
  if (o.max_iterations < 1) {
    throw std::invalid_argument(who + "max_iterations = " + std::to_string(o.max_iterations) + " must be ≥ 1");
  }
  if (!(o.chi2_tolerance > 0.0)) {
    throw std::invalid_argument(who + "chi2_tolerance = " + number_text(o.chi2_tolerance) + " must be positive");
  }
  if (!(o.min_direction_spread >= 0.0 && o.min_direction_spread < 1.0)) {
    throw std::invalid_argument(who + "min_direction_spread = " + number_text(o.min_direction_spread) +
                                " must be in [0, 1)");
  }
  if (!(o.outlier_z > 0.0)) {
    throw std::invalid_argument(who + "outlier_z = " + number_text(o.outlier_z) + " must be positive");
  }
  const bool has_scale = o.nominal_scale_counts_per_mps2.size() != 0;
  const bool has_bias = o.nominal_bias_counts.size() != 0;
  if (has_scale != has_bias) {
    throw std::invalid_argument(who + "give both nominal_scale_counts_per_mps2 and nominal_bias_counts, or neither "
                                      "(neither: a guess from the data alone)");
  }
  if (has_scale) {
    if (o.nominal_scale_counts_per_mps2.size() != n || o.nominal_bias_counts.size() != n) {
      throw std::invalid_argument(who + "nominal scale and bias have " +
                                  std::to_string(o.nominal_scale_counts_per_mps2.size()) + " and " +
                                  std::to_string(o.nominal_bias_counts.size()) + " entries, expected " +
                                  std::to_string(n) + " (one per channel)");
    }
    for (int i = 0; i < n; ++i) {
      if (!(o.nominal_scale_counts_per_mps2(i) > 0.0) || !std::isfinite(o.nominal_scale_counts_per_mps2(i))) {
        throw std::invalid_argument(who + "nominal scale of " + channel_text(nominal, i) + " is " +
                                    number_text(o.nominal_scale_counts_per_mps2(i)) +
                                    " counts per m/s²; it must be positive (a reversed channel is a block-file axis "
                                    "pointing the other way)");
      }
      if (!std::isfinite(o.nominal_bias_counts(i))) {
        throw std::invalid_argument(who + "nominal bias of " + channel_text(nominal, i) + " is not finite");
      }
    }
  }
  for (std::size_t j = 0; j < intervals.size(); ++j) {
    const StillInterval& s = intervals[j];
    if (s.mean.size() != n) {
      throw std::invalid_argument(who + interval_text(s, j) + " has " + std::to_string(s.mean.size()) +
                                  " channel means, expected " + std::to_string(n));
    }
    if (s.samples() <= 0) {
      throw std::invalid_argument(who + interval_text(s, j) + " has no samples (end must be after begin)");
    }
    for (int i = 0; i < n; ++i) {
      if (!std::isfinite(s.mean(i))) {
        throw std::invalid_argument(who + interval_text(s, j) + ": the mean of " + channel_text(nominal, i) +
                                    " is not finite");
      }
    }
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Still-interval detection

StillInterval still_interval(const Eigen::Ref<const Eigen::MatrixXd>& samples, int begin, int end) {
  if (begin < 0 || end <= begin || end > samples.cols()) {
    throw std::invalid_argument("still_interval: [" + std::to_string(begin) + ", " + std::to_string(end) +
                                ") is not a non-empty range of the recording's " + std::to_string(samples.cols()) +
                                " samples");
  }
  StillInterval s;
  s.begin = begin;
  s.end = end;
  s.mean.resize(samples.rows());
  for (Eigen::Index i = 0; i < samples.rows(); ++i) {
    const double origin = samples(i, begin);
    double sum = 0.0;
    for (Eigen::Index t = begin; t < end; ++t) {
      sum += samples(i, t) - origin;
    }
    s.mean(i) = origin + sum / static_cast<double>(end - begin);
  }
  return s;
}

StillDetection detect_still_intervals(const Eigen::Ref<const Eigen::MatrixXd>& samples, double sample_rate_Hz,
                                      const StillDetectorOptions& o) {
  const std::string who = "still-interval detection: ";
  if (!(sample_rate_Hz > 0.0) || !std::isfinite(sample_rate_Hz)) {
    throw std::invalid_argument(who + "sample rate " + number_text(sample_rate_Hz) + " Hz must be positive");
  }
  if (samples.rows() < 1 || samples.rows() > kMaxChannels) {
    throw std::invalid_argument(who + "the recording has " + std::to_string(samples.rows()) +
                                " channels (rows); expected 1…" + std::to_string(kMaxChannels));
  }
  if (!(o.variance_ratio > 1.0)) {
    throw std::invalid_argument(who + "variance_ratio = " + number_text(o.variance_ratio) +
                                " must exceed 1 (still windows have a ratio near 1)");
  }
  if (!(o.quiet_fraction > 0.0 && o.quiet_fraction < 1.0)) {
    throw std::invalid_argument(who + "quiet_fraction = " + number_text(o.quiet_fraction) + " must be in (0, 1)");
  }
  if (!(o.edge_trim_s >= 0.0) || !std::isfinite(o.edge_trim_s)) {
    throw std::invalid_argument(who + "edge_trim_s = " + number_text(o.edge_trim_s) + " s must be ≥ 0");
  }
  if (!(o.min_duration_s > 0.0) || !std::isfinite(o.min_duration_s)) {
    throw std::invalid_argument(who + "min_duration_s = " + number_text(o.min_duration_s) + " s must be positive");
  }
  const double w_real = std::round(o.window_s * sample_rate_Hz);
  if (!(w_real >= 2.0) || !std::isfinite(w_real)) {
    throw std::invalid_argument(who + "window_s = " + number_text(o.window_s) + " s at " +
                                number_text(sample_rate_Hz) + " Hz is fewer than 2 samples; lengthen the window");
  }
  if (w_real > static_cast<double>(samples.cols()) / 2.0) {
    throw std::invalid_argument(who + "the recording has " + std::to_string(samples.cols()) +
                                " samples, fewer than two windows of " + number_text(w_real) + " (window_s = " +
                                number_text(o.window_s) + " s); record longer or shorten the window");
  }
  const int w = static_cast<int>(w_real);
  for (Eigen::Index t = 0; t < samples.cols(); ++t) {
    for (Eigen::Index i = 0; i < samples.rows(); ++i) {
      if (!std::isfinite(samples(i, t))) {
        throw std::invalid_argument(who + "sample " + std::to_string(t) + " of channel " + std::to_string(i) +
                                    " is not finite");
      }
    }
  }

  StillDetection out;
  const int h = std::max(1, w / 8);
  const Eigen::Index n = samples.rows();
  // Window starts every h samples, and one more ending at the last sample.
  std::vector<Eigen::Index> start;
  for (Eigen::Index t = 0; t + w <= samples.cols(); t += h) {
    start.push_back(t);
  }
  if (start.back() + w < samples.cols()) {
    start.push_back(samples.cols() - w);
  }
  const auto windows = static_cast<Eigen::Index>(start.size());
  out.window_samples = w;
  out.window_step = h;
  out.windows = static_cast<int>(windows);

  Eigen::MatrixXd var(n, windows);
  for (Eigen::Index k = 0; k < windows; ++k) {
    for (Eigen::Index i = 0; i < n; ++i) {
      var(i, k) = window_variance(samples, i, start[static_cast<std::size_t>(k)], w);
    }
  }
  // Pass 1: noise from the quietest windows; pass 2: from the windows pass 1 calls still.
  VecN level(n);
  for (Eigen::Index i = 0; i < n; ++i) {
    const Eigen::VectorXd row = var.row(i).transpose();
    level(i) = usable_level(quantile(std::vector<double>(row.data(), row.data() + row.size()), o.quiet_fraction),
                            var, i);
  }
  std::vector<double> rho = window_statistic(var, level);
  std::vector<double> still_var;
  for (Eigen::Index i = 0; i < n; ++i) {
    still_var.clear();
    for (Eigen::Index k = 0; k < windows; ++k) {
      if (rho[static_cast<std::size_t>(k)] < o.variance_ratio) {
        still_var.push_back(var(i, k));
      }
    }
    if (!still_var.empty()) {
      level(i) = usable_level(quantile(still_var, 0.5), var, i);
    }
  }
  rho = window_statistic(var, level);
  out.noise_variance = level;

  const auto trim = static_cast<Eigen::Index>(std::round(o.edge_trim_s * sample_rate_Hz));
  const auto min_samples = std::max<Eigen::Index>(1, static_cast<Eigen::Index>(std::round(o.min_duration_s * sample_rate_Hz)));
  Eigen::Index k = 0;
  while (k < windows) {
    if (!(rho[static_cast<std::size_t>(k)] < o.variance_ratio)) {
      ++k;
      continue;
    }
    const Eigen::Index first = k;
    while (k < windows && rho[static_cast<std::size_t>(k)] < o.variance_ratio) {
      ++k;
    }
    const Eigen::Index last = k - 1;
    out.still_windows += static_cast<int>(last - first + 1);
    const Eigen::Index begin = start[static_cast<std::size_t>(first)] + trim;
    const Eigen::Index end = start[static_cast<std::size_t>(last)] + w - trim;
    if (end - begin < min_samples) {
      continue;
    }
    StillInterval s = still_interval(samples, static_cast<int>(begin), static_cast<int>(end));
    double inside = 0.0;
    double run = 0.0;
    for (Eigen::Index q = first; q <= last; ++q) {
      const double r = rho[static_cast<std::size_t>(q)];
      run = std::max(run, r);
      const Eigen::Index t = start[static_cast<std::size_t>(q)];
      if (t >= begin && t + w <= end) {
        inside = std::max(inside, r);
      }
    }
    s.variance_ratio = inside > 0.0 ? inside : run;
    out.intervals.push_back(std::move(s));
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// The model

TableFreeModel::TableFreeModel(const Block& nominal, double gravity_mps2) : g_(gravity_mps2) {
  if (!(gravity_mps2 > 0.0) || !std::isfinite(gravity_mps2)) {
    throw std::invalid_argument("TableFreeModel: gravity_mps2 = " + number_text(gravity_mps2) +
                                " must be positive (m/s²)");
  }
  const int n = nominal.channel_count();
  for (int i = 0; i < n; ++i) {
    n0_.push_back(nominal.axis_inB(i).normalized());
  }
  gauge_[0] = 0;
  gauge_[1] = -1;
  for (int i = 1; i < n; ++i) {
    if (std::abs(n0_[0].dot(n0_[static_cast<std::size_t>(i)])) < std::cos(kGaugePairMinAngle_rad)) {
      gauge_[1] = i;
      break;
    }
  }
  if (n < 3 || gauge_[1] < 0) {
    throw std::invalid_argument("TableFreeModel: block '" + nominal.name() +
                                "' needs 3 or more channels whose axes span 3-D");
  }
  const Vec3& x = n0_[0];
  e1_ = n0_[static_cast<std::size_t>(gauge_[1])];
  e2_ = (x - x.dot(e1_) * e1_).normalized();
  const Vec3 y = (e1_ - e1_.dot(x) * x).normalized();
  gauge_frame_.col(0) = x;
  gauge_frame_.col(1) = y;
  gauge_frame_.col(2) = x.cross(y);
  int next = 0;
  for (int i = 0; i < n; ++i) {
    offset_.push_back(next);
    next += i == gauge_[0] ? 2 : (i == gauge_[1] ? 3 : 4);
  }
  parameter_count_ = next;
}

int TableFreeModel::count(int channel) const {
  return channel == gauge_[0] ? 2 : (channel == gauge_[1] ? 3 : 4);
}

Mat3 TableFreeModel::gauge_rotation(const MatN3& A) const {
  if (A.rows() != channel_count()) {
    throw std::invalid_argument("TableFreeModel::gauge_rotation: A has " + std::to_string(A.rows()) +
                                " rows, expected " + std::to_string(channel_count()));
  }
  const Vec3 a0 = A.row(gauge_[0]).transpose();
  const Vec3 a1 = A.row(gauge_[1]).transpose();
  if (!(a0.norm() > 0.0)) {
    throw std::invalid_argument("TableFreeModel::gauge_rotation: channel " + std::to_string(gauge_[0]) +
                                "'s scaled axis is zero");
  }
  const Vec3 x = a0.normalized();
  const Vec3 a1p = a1 - a1.dot(x) * x;
  if (!(a1p.norm() > 1e-9 * a1.norm())) {
    throw std::invalid_argument("TableFreeModel::gauge_rotation: channels " + std::to_string(gauge_[0]) + " and " +
                                std::to_string(gauge_[1]) + " have parallel axes (or channel " +
                                std::to_string(gauge_[1]) + "'s is zero)");
  }
  Mat3 F;
  F.col(0) = x;
  F.col(1) = a1p.normalized();
  F.col(2) = x.cross(Vec3(F.col(1)));
  return gauge_frame_ * F.transpose();
}

Eigen::VectorXd TableFreeModel::pack(const MatN3& A, const VecN& b) const {
  const int n = channel_count();
  if (A.rows() != n || b.size() != n) {
    throw std::invalid_argument("TableFreeModel::pack: A has " + std::to_string(A.rows()) + " rows and b " +
                                std::to_string(b.size()) + " entries, expected " + std::to_string(n));
  }
  Eigen::VectorXd theta(parameter_count_);
  for (int i = 0; i < n; ++i) {
    const int o = offset(i);
    const Vec3 a = A.row(i).transpose();
    if (i == gauge_[0]) {
      theta(o) = a.dot(n0_[0]);
      theta(o + 1) = b(i);
    } else if (i == gauge_[1]) {
      theta(o) = a.dot(e1_);
      theta(o + 1) = a.dot(e2_);
      theta(o + 2) = b(i);
    } else {
      theta.segment<3>(o) = a;
      theta(o + 3) = b(i);
    }
  }
  return theta;
}

void TableFreeModel::unpack(const Eigen::VectorXd& theta, MatN3& A, VecN& b) const {
  const int n = channel_count();
  if (theta.size() != parameter_count_) {
    throw std::invalid_argument("TableFreeModel::unpack: θ has " + std::to_string(theta.size()) +
                                " entries, expected " + std::to_string(parameter_count_));
  }
  A.resize(n, 3);
  b.resize(n);
  for (int i = 0; i < n; ++i) {
    const int o = offset(i);
    if (i == gauge_[0]) {
      A.row(i) = theta(o) * n0_[0].transpose();
      b(i) = theta(o + 1);
    } else if (i == gauge_[1]) {
      A.row(i) = (theta(o) * e1_ + theta(o + 1) * e2_).transpose();
      b(i) = theta(o + 2);
    } else {
      A.row(i) = theta.segment<3>(o).transpose();
      b(i) = theta(o + 3);
    }
  }
}

Eigen::MatrixXd TableFreeModel::full_from_reduced() const {
  const int n = channel_count();
  Eigen::MatrixXd Pi = Eigen::MatrixXd::Zero(4 * n, parameter_count_);
  for (int i = 0; i < n; ++i) {
    const int o = offset(i);
    if (i == gauge_[0]) {
      Pi.block<3, 1>(4 * i, o) = n0_[0];
      Pi(4 * i + 3, o + 1) = 1.0;
    } else if (i == gauge_[1]) {
      Pi.block<3, 1>(4 * i, o) = e1_;
      Pi.block<3, 1>(4 * i, o + 1) = e2_;
      Pi(4 * i + 3, o + 2) = 1.0;
    } else {
      Pi.block<4, 4>(4 * i, o).setIdentity();
    }
  }
  return Pi;
}

VecN TableFreeModel::predict(const Eigen::VectorXd& theta, const Vec3& u_inB) const {
  MatN3 A;
  VecN b;
  unpack(theta, A, b);
  return g_ * (A * u_inB) + b;
}

void TableFreeModel::jacobian(const Eigen::VectorXd& theta, const Vec3& u_inB, Eigen::MatrixXd& d_theta,
                              Eigen::Matrix<double, Eigen::Dynamic, 2>& d_direction) const {
  MatN3 A;
  VecN b;
  unpack(theta, A, b);
  jacobian_from_axes(A, u_inB, d_theta, d_direction);
}

void TableFreeModel::jacobian_from_axes(const MatN3& A, const Vec3& u_inB, Eigen::MatrixXd& d_theta,
                                        Eigen::Matrix<double, Eigen::Dynamic, 2>& d_direction) const {
  const int n = channel_count();
  d_theta.setZero(n, parameter_count_);
  for (int i = 0; i < n; ++i) {
    const int o = offset(i);
    if (i == gauge_[0]) {
      d_theta(i, o) = g_ * n0_[0].dot(u_inB);
      d_theta(i, o + 1) = 1.0;
    } else if (i == gauge_[1]) {
      d_theta(i, o) = g_ * e1_.dot(u_inB);
      d_theta(i, o + 1) = g_ * e2_.dot(u_inB);
      d_theta(i, o + 2) = 1.0;
    } else {
      d_theta.block<1, 3>(i, o) = g_ * u_inB.transpose();
      d_theta(i, o + 3) = 1.0;
    }
  }
  d_direction.noalias() = g_ * (A * tangent_basis(u_inB));
}

Mat<3, 2> TableFreeModel::tangent_basis(const Vec3& u) {
  // The coordinate axis least aligned with u, crossed with u: well conditioned everywhere.
  Eigen::Index k = 0;
  u.cwiseAbs().minCoeff(&k);
  const Vec3 t1 = u.cross(Vec3::Unit(k)).normalized();
  Mat<3, 2> T;
  T.col(0) = t1;
  T.col(1) = u.cross(t1).normalized();
  return T;
}

Vec3 TableFreeModel::retract(const Vec3& u, const Vec<2>& delta) {
  return (u + tangent_basis(u) * delta).normalized();
}

Vec<4> TableFreeModel::channel_parameters(const Eigen::VectorXd& theta, int channel, Eigen::MatrixXd* jacobian) const {
  if (channel < 0 || channel >= channel_count()) {
    throw std::invalid_argument("TableFreeModel::channel_parameters: channel " + std::to_string(channel) +
                                " is not in 0…" + std::to_string(channel_count() - 1));
  }
  MatN3 A;
  VecN b;
  unpack(theta, A, b);
  const Vec3 a = A.row(channel).transpose();
  const Vec3& n0 = n0_[static_cast<std::size_t>(channel)];
  const double along = a.dot(n0);
  if (!(along > 0.0)) {
    const double angle = std::atan2(a.cross(n0).norm(), along);
    throw std::invalid_argument("channel " + std::to_string(channel) + "'s fitted axis is " +
                                rounded(angle * kRadToDeg) +
                                "° from its nominal axis (tilts are defined within 90°): the recording's channels "
                                "do not match the block (check their order and signs)");
  }
  const AxisParameters ax = axis_parameters(a, n0);
  Vec4 q;
  q(kScale) = ax.scale_counts_per_mps2;
  q(kBias) = b(channel);
  q(kTiltU) = ax.tilt_u_rad;
  q(kTiltW) = ax.tilt_w_rad;
  if (jacobian != nullptr) {
    // ∂(k, tu, tw)/∂a, then ∂a/∂θ of this channel's kind.
    const Mat3 dq_da = axis_parameters_jacobian(a, n0);
    jacobian->setZero(4, parameter_count_);
    const int o = offset(channel);
    const int bias_index = o + count(channel) - 1;
    (*jacobian)(kBias, bias_index) = 1.0;
    Eigen::Matrix<double, 3, Eigen::Dynamic> da_dtheta(3, count(channel) - 1);
    if (channel == gauge_[0]) {
      da_dtheta.col(0) = n0_[0];
    } else if (channel == gauge_[1]) {
      da_dtheta.col(0) = e1_;
      da_dtheta.col(1) = e2_;
    } else {
      da_dtheta.setIdentity();
    }
    const Eigen::Matrix<double, 3, Eigen::Dynamic> dq = dq_da * da_dtheta;
    for (Eigen::Index c = 0; c < dq.cols(); ++c) {
      (*jacobian)(kScale, o + c) = dq(0, c);
      (*jacobian)(kTiltU, o + c) = dq(1, c);
      (*jacobian)(kTiltW, o + c) = dq(2, c);
    }
  }
  return q;
}

// ---------------------------------------------------------------------------------------------
// The fit

int table_free_minimum_intervals(int channels) {
  if (channels < 3) {
    throw std::invalid_argument("table_free_minimum_intervals: " + std::to_string(channels) +
                                " channels cannot resolve a 3-D specific force; need 3 or more");
  }
  return (4 * channels - 3) / (channels - 2) + 1;
}

Mat3 table_free_gauge_rotation(const Block& nominal, const MatN3& A) {
  return TableFreeModel(nominal).gauge_rotation(A);
}

TableFreeFit fit_table_free(const Block& nominal, const std::vector<StillInterval>& intervals,
                            const NoiseModel& noise, const TableFreeOptions& options) {
  check_inputs(nominal, intervals, noise, options);
  const int n = nominal.channel_count();
  const std::size_t m = intervals.size();
  const int needed = table_free_minimum_intervals(n);
  if (m < static_cast<std::size_t>(needed)) {
    throw CalibrationPlanError(
        "table-free calibration of block '" + nominal.name() + "' (" + std::to_string(n) + " channels): found " +
            std::to_string(m) + " still intervals, needs at least " + std::to_string(needed) + " (" +
            std::to_string(4 * n - 3) + " channel parameters and 2 per interval must leave a degree of freedom); "
            "20–50 still orientations spread over all directions give useful standard errors",
        -1, kScale);
  }
  const TableFreeModel model(nominal, options.gravity_mps2);
  const int p = model.parameter_count();

  // Whitening: Cov(mean_j) = D R D / N_j = L Lᵀ / N_j.
  const VecN sqrt_c = noise.c.cwiseSqrt();
  const MatNN S = sqrt_c.asDiagonal() * noise.R * sqrt_c.asDiagonal();
  const Eigen::LLT<MatNN> s_llt(S);
  if (s_llt.info() != Eigen::Success) {
    throw std::invalid_argument("table-free calibration of block '" + nominal.name() +
                                "': the noise covariance D·R·D (R with c) is not positive definite");
  }
  TableFreeProblem pr{model, intervals, s_llt, MatNN(s_llt.matrixL()), s_llt.solve(MatNN::Identity(n, n)),
             model.full_from_reduced(), {}};
  for (const StillInterval& s : intervals) {
    pr.sqrt_n.push_back(std::sqrt(static_cast<double>(s.samples())));
  }

  // The orientations must not lie near one plane: the spread of the means, each channel scaled by
  // 1/nominal scale (or, without one, by 1/its noise), in their principal 3-D subspace.
  const bool has_nominal = options.nominal_scale_counts_per_mps2.size() != 0;
  const VecN weight = has_nominal ? VecN(options.nominal_scale_counts_per_mps2.cwiseInverse())
                                  : VecN(S.diagonal().cwiseSqrt().cwiseInverse());
  const double spread_found = spread(principal_coordinates(intervals, weight));
  if (spread_found < options.min_direction_spread) {
    refuse_spread(nominal, m, spread_found, options.min_direction_spread);
  }

  // Initial guess: from the nominal scale and bias, and from the data alone (the ellipsoid, with
  // enough intervals); the one with the lower χ², then into the gauge.
  MatN3 A(n, 3);
  VecN b(n);
  std::vector<Vec3> u(m);
  double guess_chi2 = std::numeric_limits<double>::infinity();
  if (has_nominal) {
    nominal_guess(pr, nominal, options, A, b, u);
    guess_chi2 = chi2_of(pr, A, b, u);
  }
  if (m >= static_cast<std::size_t>(kEllipsoidMinIntervals)) {
    MatN3 A_lin(n, 3);
    VecN b_lin(n);
    std::vector<Vec3> u_lin(m);
    try {
      linear_guess(pr, nominal, A_lin, b_lin, u_lin);
      if (!has_nominal || chi2_of(pr, A_lin, b_lin, u_lin) < guess_chi2) {
        A = A_lin;
        b = b_lin;
        u = u_lin;
      }
    } catch (const std::invalid_argument&) {
      if (!has_nominal) {
        throw;
      }
    }
  } else if (!has_nominal) {
    throw std::invalid_argument("table-free calibration of block '" + nominal.name() + "': with " +
                                std::to_string(m) + " still intervals the initial guess needs the nominal scale and "
                                "bias of every channel (TableFreeOptions); a guess from the data alone needs at "
                                "least " + std::to_string(kEllipsoidMinIntervals));
  }
  const Mat3 Q = model.gauge_rotation(A);
  A = A * Q.transpose();
  for (Vec3& uj : u) {
    uj = Q * uj;
  }
  Eigen::VectorXd theta = model.pack(A, b);
  model.unpack(theta, A, b);

  NormalEquations ne = normal_equations(pr, A, b, u);
  {
    const Reduced r0 = reduce(ne, 0.0);
    Eigen::VectorXd null_direction;
    if (!r0.ok || singular_direction(r0.S, ne.U.diagonal(), null_direction)) {
      if (!r0.ok) {
        null_direction = Eigen::VectorXd::Unit(p, 0);
      }
      refuse_singular(nominal, model, theta, null_direction, m);
    }
  }

  TableFreeFit fit;
  fit.gauge_channels = model.gauge_channels();
  fit.initial_chi2 = ne.chi2;
  double mu = kMuInitial;
  MatN3 A_try(n, 3);
  VecN b_try(n);
  std::vector<Vec3> u_try(m);
  for (int step = 0; step < options.max_iterations; ++step) {
    const Reduced r = reduce(ne, mu);
    Eigen::LDLT<Eigen::MatrixXd> ldlt;
    bool solved = r.ok;
    if (solved) {
      ldlt.compute(r.S);
      solved = ldlt.info() == Eigen::Success && ldlt.vectorD().minCoeff() > 0.0;
    }
    if (!solved) {
      mu *= 10.0;
      if (mu > kMuMax) {
        break;
      }
      continue;
    }
    const Eigen::VectorXd d_theta = ldlt.solve(r.rhs);
    const Eigen::VectorXd theta_try = theta + d_theta;
    model.unpack(theta_try, A_try, b_try);
    const Eigen::VectorXd d_direction = r.z - r.Y * d_theta;
    for (std::size_t j = 0; j < m; ++j) {
      u_try[j] = TableFreeModel::retract(u[j], d_direction.segment<2>(2 * static_cast<Eigen::Index>(j)));
    }
    const double chi2_try = chi2_of(pr, A_try, b_try, u_try);
    if (chi2_try <= ne.chi2) {
      const double decrease = ne.chi2 - chi2_try;
      theta = theta_try;
      A = A_try;
      b = b_try;
      u = u_try;
      ne = normal_equations(pr, A, b, u);
      ++fit.iterations;
      mu = std::max(mu * 0.1, kMuMin);
      if (decrease < options.chi2_tolerance) {
        fit.converged = true;
        break;
      }
    } else {
      if (chi2_try - ne.chi2 < options.chi2_tolerance) {
        fit.converged = true;  // at the minimum to rounding
        break;
      }
      mu *= 10.0;
      if (mu > kMuMax) {
        break;
      }
    }
  }

  // Covariance at the solution: C_cc = S₀⁻¹, C_cj = −C_cc Y_jᵀ, C_jj = V_j⁻¹ + Y_j C_cc Y_jᵀ.
  const Reduced r0 = reduce(ne, 0.0);
  Eigen::VectorXd null_direction;
  if (!r0.ok || singular_direction(r0.S, ne.U.diagonal(), null_direction)) {
    if (!r0.ok) {
      null_direction = Eigen::VectorXd::Unit(p, 0);
    }
    refuse_singular(nominal, model, theta, null_direction, m);
  }
  const Eigen::MatrixXd C_cc = r0.S.ldlt().solve(Eigen::MatrixXd::Identity(p, p));

  CalibrationFit& cal = fit.calibration;
  cal.quadratic = false;
  cal.positions = static_cast<int>(m);
  cal.chi2 = ne.chi2;
  cal.dof = n * static_cast<int>(m) - p - 2 * static_cast<int>(m);
  cal.se_inflation = 1.0;
  cal.chi2_per_dof_threshold = misfit_threshold(cal.dof, noise.dof, calibration_detail::kMisfitAlpha);
  const double chi2_per_dof = cal.chi2 / static_cast<double>(cal.dof);
  if (options.inflate_on_misfit && chi2_per_dof > cal.chi2_per_dof_threshold) {
    cal.se_inflation = std::sqrt(chi2_per_dof);
  }
  cal.noise_dof_factor = noise.dof > 0.0 ? std::sqrt(noise.dof / (noise.dof - 2.0)) : 1.0;
  const double factor = cal.se_inflation * cal.noise_dof_factor;
  const double inflation2 = factor * factor;

  // Reported parameters and their covariance.
  Eigen::MatrixXd G(4 * n, p);
  Eigen::MatrixXd Gi;
  cal.channels.resize(static_cast<std::size_t>(n));
  for (int i = 0; i < n; ++i) {
    ChannelFit& ch = cal.channels[static_cast<std::size_t>(i)];
    ch.axis_inB = A.row(i).transpose().normalized();
    const Vec3& n0 = nominal.axis_inB(i);
    ch.misalignment_rad = std::atan2(ch.axis_inB.cross(n0).norm(), ch.axis_inB.dot(n0));
    if (!(ch.misalignment_rad <= calibration_detail::kMaxMisalignment_rad)) {
      throw std::invalid_argument("table-free calibration of block '" + nominal.name() + "': " +
                                  channel_text(nominal, i) + "'s fitted axis is " +
                                  rounded(ch.misalignment_rad * kRadToDeg) +
                                  "° from its nominal axis in the gauge frame; tilts are defined within 45°: check "
                                  "the block file's axes and the recording's channel order and signs (a reversed "
                                  "channel fits 180° away)");
    }
    Vec4 q = model.channel_parameters(theta, i, &Gi);
    if (i == model.gauge_channels()[0]) {
      // Fixed by the gauge: exactly 0, not the rounding of n0·u.
      q(kTiltU) = 0.0;
      q(kTiltW) = 0.0;
      Gi.row(kTiltU).setZero();
      Gi.row(kTiltW).setZero();
      ch.misalignment_rad = 0.0;
    }
    G.middleRows(4 * i, 4) = Gi;
    ch.scale_counts_per_mps2 = q(kScale);
    ch.bias_counts = q(kBias);
    ch.tilt_u_rad = q(kTiltU);
    ch.tilt_w_rad = q(kTiltW);
    ch.quadratic_counts_per_mps2_2 = 0.0;
  }
  fit.parameter_covariance = inflation2 * (G * C_cc * G.transpose());
  for (int i = 0; i < n; ++i) {
    ChannelFit& ch = cal.channels[static_cast<std::size_t>(i)];
    ch.cov = fit.parameter_covariance.block(4 * i, 4 * i, 4, 4);
    ch.se.resize(4);
    for (int c = 0; c < 4; ++c) {
      ch.se[static_cast<std::size_t>(c)] = std::sqrt(std::max(0.0, ch.cov(c, c)));
    }
  }

  // Directions, residuals, outliers. Var(r_j) = D R D / N_j − J_j C J_jᵀ (the fit absorbs part
  // of the noise: the leverage), from the noise model, not inflated. Outliers are flagged, not
  // removed: in a joint fit a bad interval is best dropped whole by the caller and the fit rerun.
  const double z_threshold = outlier_threshold(options.outlier_z, noise.dof);
  for (ChannelFit& ch : cal.channels) {
    ch.residuals_counts.assign(m, 0.0);
    ch.standardised_residuals.assign(m, 0.0);
  }
  // In the full parameters (Jacobian row i of interval j: h_jᵀ on channel i's block), the fitted
  // part of channel i's residual variance is h_jᵀ C_φ,ii h_j + 2 h_jᵀ C_φd,i J_dj,iᵀ +
  // J_dj,i C_jj J_dj,iᵀ, with C_φ = Π C_cc Πᵀ and C_φd = Π C_cj.
  const double g = model.gravity_mps2();
  fit.f_inB.resize(m);
  fit.f_cov.resize(m);
  const Eigen::MatrixXd C_full = pr.Pi * C_cc * pr.Pi.transpose();
  const Eigen::MatrixXd CY = C_cc * r0.Y.transpose();         // −C_cj for all j (p × 2m)
  const Eigen::MatrixXd CY_full = pr.Pi * CY;                 // the same in φ (4n × 2m)
  VecN sum_r2 = VecN::Zero(n);
  for (std::size_t j = 0; j < m; ++j) {
    const auto col = 2 * static_cast<Eigen::Index>(j);
    const Mat<3, 2> T = TableFreeModel::tangent_basis(u[j]);
    const MatX2 C_cj_full = -CY_full.middleCols<2>(col);
    const Mat2 C_jj = ne.V[j].ldlt().solve(Mat2::Identity()) + r0.Y.middleRows<2>(col) * CY.middleCols<2>(col);
    fit.f_inB[j] = g * u[j];
    fit.f_cov[j] = inflation2 * g * g * (T * C_jj * T.transpose());

    const VecN r = intervals[j].mean - (g * (A * u[j]) + b);
    sum_r2 += r.cwiseAbs2();
    const MatX2 Jd = g * (A * T);
    Vec4 h;
    h << g * u[j], 1.0;
    const double nj = static_cast<double>(intervals[j].samples());
    for (int i = 0; i < n; ++i) {
      ChannelFit& ch = cal.channels[static_cast<std::size_t>(i)];
      const Vec2 jd = Jd.row(i).transpose();
      const double fitted = h.dot(C_full.block<4, 4>(4 * i, 4 * i) * h) +
                            2.0 * h.dot(C_cj_full.middleRows<4>(4 * i) * jd) + jd.dot(C_jj * jd);
      const double var = S(i, i) / nj - fitted;
      const double z = var > 0.0 ? r(i) / std::sqrt(var) : 0.0;
      ch.residuals_counts[j] = r(i);
      ch.standardised_residuals[j] = z;
      if (std::abs(z) > z_threshold) {
        ch.outliers.push_back(static_cast<int>(j));
      }
    }
  }
  for (int i = 0; i < n; ++i) {
    cal.channels[static_cast<std::size_t>(i)].residual_rms_counts = std::sqrt(sum_r2(i) / static_cast<double>(m));
  }
  return fit;
}

// ---------------------------------------------------------------------------------------------
// imu_tk

ImuTkTriad to_imu_tk(const CalibrationFit& fit) {
  if (fit.channels.size() != 3) {
    throw std::invalid_argument("to_imu_tk: imu_tk's model is a triad; the fit has " +
                                std::to_string(fit.channels.size()) + " channels");
  }
  Mat3 A;
  Vec3 b;
  for (int i = 0; i < 3; ++i) {
    const ChannelFit& ch = fit.channels[static_cast<std::size_t>(i)];
    A.row(i) = ch.scale_counts_per_mps2 * ch.axis_inB.normalized().transpose();
    b(i) = ch.bias_counts;
  }
  const Eigen::FullPivLU<Mat3> lu(A);
  if (!lu.isInvertible()) {
    throw std::invalid_argument("to_imu_tk: the three fitted axes are not independent");
  }
  // A⁻¹ = Qᵀ·(T·K): the R factor of A⁻¹'s QR decomposition, rows signed for a positive diagonal.
  const Mat3 M = lu.solve(Mat3::Identity());
  const Eigen::HouseholderQR<Mat3> qr(M);
  Mat3 R = qr.matrixQR().triangularView<Eigen::Upper>();
  for (int i = 0; i < 3; ++i) {
    if (R(i, i) < 0.0) {
      R.row(i) *= -1.0;
    }
  }
  ImuTkTriad t;
  t.scale_mps2_per_count = R.diagonal();
  t.mis_yz = -R(0, 1) / R(1, 1);
  t.mis_zy = R(0, 2) / R(2, 2);
  t.mis_zx = -R(1, 2) / R(2, 2);
  t.bias_counts = b;
  return t;
}

}  // namespace redlab::estimators
