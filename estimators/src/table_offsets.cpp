#include "redlab/estimators/table_offsets.hpp"

#include <algorithm>
#include <cmath>
#include <string>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>

#include "calibration_checks.hpp"
#include "redlab/estimators/number_text.hpp"

namespace redlab::estimators {

using calibration_detail::check_noise;
using calibration_detail::check_prediction_inputs;

namespace {

/// The offsets count as unobservable when the information left on some combination of them,
/// once the channels' parameters have explained what they can, is below this fraction of the
/// largest information the offsets have on their own: the 1 % spread rule of check_plan,
/// squared (an information is a squared spread).
constexpr double kMinOffsetInformation = 1e-4;
/// Gauss–Newton: step cap, and convergence once the step changes the whitened fitted values by
/// less than this, squared (the whitened residuals have unit variance).
constexpr int kMaxSteps = 30;
constexpr double kTolerance = 1e-12;
/// Passes of Gauss–Newton and the outlier rules at most (they stop once the left-out positions
/// repeat; two passes in practice).
constexpr int kMaxPasses = 4;
/// R_WtoB must be a rotation to this (orthonormality and determinant).
constexpr double kRotationTolerance = 1e-6;
/// Parameters per channel: a (3) and b.
constexpr int kPerChannel = 4;

/// The weighted problem: positions' attitudes, sample counts, the channel means and which
/// channels each position keeps.
struct Problem {
  int n{0};
  std::vector<Mat3> M;                  ///< R_WtoB per position
  std::vector<double> N;                ///< samples per position
  std::vector<VecN> y;                  ///< channel means (counts); empty for a prediction
  std::vector<std::vector<int>> kept;   ///< per position, the channels it keeps (ascending)
  VecN sigma;                           ///< √(R_ii·c_i), counts
  MatNN P;                              ///< correlation matrix of R
  [[nodiscard]] int parameters() const { return kPerChannel * n + 2; }
  [[nodiscard]] int rows() const {
    int r = 0;
    for (const auto& k : kept) r += static_cast<int>(k.size());
    return r;
  }
};

Problem make_problem(const Block& nominal, const NoiseModel& noise, std::vector<Mat3> M, std::vector<double> N) {
  Problem pr;
  pr.n = nominal.channel_count();
  pr.M = std::move(M);
  pr.N = std::move(N);
  pr.sigma = (noise.R.diagonal().array() * noise.c.array()).sqrt().matrix();
  const VecN sd = noise.R.diagonal().cwiseSqrt();
  pr.P = noise.R.cwiseQuotient(sd * sd.transpose());
  std::vector<int> all(static_cast<std::size_t>(pr.n));
  for (int c = 0; c < pr.n; ++c) all[static_cast<std::size_t>(c)] = c;
  pr.kept.assign(pr.M.size(), all);
  return pr;
}

/// The whitened Jacobian of all parameters, (a_0, b_0, …, a_{n−1}, b_{n−1}, β_x, β_y), and the
/// whitened residual (when the problem has means), at channels (A, b) and offsets β.
struct OffsetsLinearised {
  Eigen::MatrixXd J;
  Eigen::VectorXd r;
};

OffsetsLinearised linearise(const Problem& pr, const MatN3& A, const VecN& b, const TableOffsets& beta) {
  const Vec3 v = table_vertical(beta);
  const Mat<3, 2> V = kGravity * table_vertical_jacobian(beta);
  OffsetsLinearised L{Eigen::MatrixXd::Zero(pr.rows(), pr.parameters()), Eigen::VectorXd::Zero(pr.rows())};
  const Eigen::Index beta_col = kPerChannel * pr.n;
  Eigen::Index row0 = 0;
  for (std::size_t j = 0; j < pr.M.size(); ++j) {
    const std::vector<int>& K = pr.kept[j];
    const auto m = static_cast<Eigen::Index>(K.size());
    if (m == 0) continue;
    const Vec3 f = kGravity * (pr.M[j] * v);
    const Mat<3, 2> df = pr.M[j] * V;
    Eigen::MatrixXd S(m, m);
    for (Eigen::Index r = 0; r < m; ++r) {
      const int c = K[static_cast<std::size_t>(r)];
      const auto row = row0 + r;
      L.J.block<1, 3>(row, kPerChannel * c) = f.transpose();
      L.J(row, kPerChannel * c + 3) = 1.0;
      L.J.block<1, 2>(row, beta_col) = A.row(c) * df;
      if (!pr.y.empty()) L.r(row) = pr.y[j](c) - A.row(c).dot(f) - b(c);
      for (Eigen::Index q = 0; q < m; ++q) {
        const int e = K[static_cast<std::size_t>(q)];
        S(r, q) = pr.sigma(c) * pr.P(c, e) * pr.sigma(e) / pr.N[j];
      }
    }
    // Whitening: rows ← L⁻¹·rows, L·Lᵀ = S (the covariance of the position's kept means).
    const Eigen::LLT<Eigen::MatrixXd> llt(S);
    auto rows = L.J.middleRows(row0, m);
    llt.matrixL().solveInPlace(rows);
    auto res = L.r.segment(row0, m);
    llt.matrixL().solveInPlace(res);
    row0 += m;
  }
  return L;
}

/// The upper-triangular factor R of the whitened Jacobian (RᵀR = the Fisher information).
Eigen::MatrixXd information_factor(const Eigen::MatrixXd& J) {
  const Eigen::HouseholderQR<Eigen::MatrixXd> qr(J);
  const Eigen::Index p = J.cols();
  return qr.matrixQR().topLeftCorner(p, p).triangularView<Eigen::Upper>();
}

/// Cov(T·p) = ZᵀZ with Rᵀ·Z = Tᵀ: the covariance of linear functions T (rows) of the parameters.
Eigen::MatrixXd covariance_of(const Eigen::MatrixXd& R, const Eigen::MatrixXd& T) {
  const Eigen::MatrixXd Z = R.transpose().triangularView<Eigen::Lower>().solve(T.transpose());
  return Z.transpose() * Z;
}

/// The test of check_table_offsets on a linearisation at nominal; throws when it fails.
void require_offsets_observable(const OffsetsLinearised& L, int n) {
  const Eigen::Index beta_col = kPerChannel * n;
  const Eigen::MatrixXd R = information_factor(L.J);
  const Eigen::Matrix2d Rb = R.bottomRightCorner(2, 2);
  const Eigen::Matrix2d schur = Rb.transpose() * Rb;
  const Eigen::Matrix2d own = L.J.middleCols(beta_col, 2).transpose() * L.J.middleCols(beta_col, 2);
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(schur);
  const double largest = Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(own).eigenvalues()(1);
  if (eig.eigenvalues()(0) >= kMinOffsetInformation * largest) return;
  const Eigen::Vector2d d = eig.eigenvectors().col(0);
  const bool roll = std::abs(d(0)) >= std::abs(d(1));
  const std::string which = roll ? "offset about x (the base's tilt about x and the roll encoder's zero)"
                                 : "offset about y (the base's tilt about y)";
  const std::string remedy = roll ? "turn the inner (pitch) axis to different angles between positions"
                                  : "turn the outer (roll) axis to different angles between positions";
  throw CalibrationPlanError("the positions cannot separate the table's " + which +
                                 " from the channels' parameters: at these attitudes its effect on every position's "
                                 "specific force is one the channels' scales, axes and biases take up; " +
                                 remedy + " (the 24-position plan and optimal:N do), or calibrate without the offsets",
                             -1, roll ? kTiltU : kTiltW);
}

/// The nominal channels (a = k0·n0, b = 0) as (A, b).
void nominal_channels(const Block& nominal, const VecN& scale, MatN3& A, VecN& b) {
  const int n = nominal.channel_count();
  A.resize(n, 3);
  b = VecN::Zero(n);
  for (int c = 0; c < n; ++c) A.row(c) = scale(c) * nominal.axis_inB(c).transpose();
}

void check_attitudes(const std::vector<Mat3>& R_WtoB, const char* who) {
  if (R_WtoB.empty()) {
    throw std::invalid_argument(std::string(who) + ": the plan has no positions");
  }
  for (std::size_t j = 0; j < R_WtoB.size(); ++j) {
    const Mat3& R = R_WtoB[j];
    if (!R.allFinite() || (R.transpose() * R - Mat3::Identity()).cwiseAbs().maxCoeff() > kRotationTolerance ||
        std::abs(R.determinant() - 1.0) > kRotationTolerance) {
      throw std::invalid_argument(std::string(who) + ": position " + std::to_string(j + 1) +
                                  ": R_WtoB is not a rotation (orthonormal with determinant +1)");
    }
  }
}

std::vector<Vec3> forces_at(const std::vector<Mat3>& M, const TableOffsets& beta) {
  std::vector<Vec3> f;
  f.reserve(M.size());
  for (const Mat3& R : M) f.push_back(offset_specific_force(R, beta));
  return f;
}

/// The fit's per-channel φ = (k, b, tilt_u, tilt_w) as linear functions of all parameters at
/// the estimate: G_c in channel c's columns (rows 4c … 4c + 3), and β's two rows last.
Eigen::MatrixXd reported_jacobian(const Block& nominal, const MatN3& A) {
  const int n = nominal.channel_count();
  const int P = kPerChannel * n + 2;
  Eigen::MatrixXd T = Eigen::MatrixXd::Zero(P, P);
  for (int c = 0; c < n; ++c) {
    const Mat3 G = axis_parameters_jacobian(A.row(c).transpose(), nominal.axis_inB(c));
    const int r = kPerChannel * c;
    T.block<1, 3>(r + kScale, r) = G.row(0);
    T(r + kBias, r + 3) = 1.0;
    T.block<1, 3>(r + kTiltU, r) = G.row(1);
    T.block<1, 3>(r + kTiltW, r) = G.row(2);
  }
  T(P - 2, P - 2) = 1.0;
  T(P - 1, P - 1) = 1.0;
  return T;
}

/// Gauss–Newton for (A, b, β) from the given values. Throws when it does not converge.
void gauss_newton(const Problem& pr, MatN3& A, VecN& b, TableOffsets& beta) {
  for (int step = 0; step < kMaxSteps; ++step) {
    const OffsetsLinearised L = linearise(pr, A, b, beta);
    const Eigen::VectorXd delta = L.J.householderQr().solve(L.r);
    for (int c = 0; c < pr.n; ++c) {
      A.row(c) += delta.segment<3>(kPerChannel * c).transpose();
      b(c) += delta(kPerChannel * c + 3);
    }
    beta.roll_rad += delta(kPerChannel * pr.n);
    beta.pitch_rad += delta(kPerChannel * pr.n + 1);
    if ((L.J * delta).squaredNorm() < kTolerance * static_cast<double>(L.J.rows())) return;
  }
  throw std::invalid_argument("fit_calibration: the fit of the table's offsets did not converge in " +
                              std::to_string(kMaxSteps) +
                              " Gauss-Newton steps; the data do not follow the model (check the table's angles and "
                              "the channels' wiring)");
}

}  // namespace

Vec3 table_vertical(const TableOffsets& beta) {
  const double cx = std::cos(beta.roll_rad);
  const double sx = std::sin(beta.roll_rad);
  const double cy = std::cos(beta.pitch_rad);
  const double sy = std::sin(beta.pitch_rad);
  return {-sy * cx, sx, cy * cx};
}

Mat<3, 2> table_vertical_jacobian(const TableOffsets& beta) {
  const double cx = std::cos(beta.roll_rad);
  const double sx = std::sin(beta.roll_rad);
  const double cy = std::cos(beta.pitch_rad);
  const double sy = std::sin(beta.pitch_rad);
  Mat<3, 2> J;
  J << sy * sx, -cy * cx,  //
      cx, 0.0,             //
      -cy * sx, -sy * cx;
  return J;
}

Vec3 offset_specific_force(const Mat3& R_WtoB, const TableOffsets& beta) {
  return kGravity * (R_WtoB * table_vertical(beta));
}

void check_table_offsets(const Block& nominal, const std::vector<Mat3>& R_WtoB, const NoiseModel& noise,
                         const VecN& scale_counts_per_mps2) {
  check_attitudes(R_WtoB, "check_table_offsets");
  calibration_detail::check_scales(scale_counts_per_mps2, nominal, "check_table_offsets");
  check_noise(noise, nominal, "check_table_offsets");
  check_plan(nominal, forces_at(R_WtoB, {}));
  const Problem pr = make_problem(nominal, noise, R_WtoB, std::vector<double>(R_WtoB.size(), 1.0));
  MatN3 A;
  VecN b;
  nominal_channels(nominal, scale_counts_per_mps2, A, b);
  require_offsets_observable(linearise(pr, A, b, {}), pr.n);
}

PlanPrediction predict_plan_with_table_offsets(const Block& nominal, const std::vector<Mat3>& R_WtoB,
                                               double seconds_each, const NoiseModel& noise,
                                               const VecN& scale_counts_per_mps2) {
  check_attitudes(R_WtoB, "predict_plan_with_table_offsets");
  check_prediction_inputs(nominal, seconds_each, noise, scale_counts_per_mps2, "predict_plan_with_table_offsets");
  check_plan(nominal, forces_at(R_WtoB, {}));
  const double samples = seconds_each * noise.sample_rate_Hz;
  const Problem pr = make_problem(nominal, noise, R_WtoB, std::vector<double>(R_WtoB.size(), samples));
  MatN3 A;
  VecN b;
  nominal_channels(nominal, scale_counts_per_mps2, A, b);
  const OffsetsLinearised L = linearise(pr, A, b, {});
  require_offsets_observable(L, pr.n);
  const Eigen::MatrixXd R = information_factor(L.J);
  const Eigen::MatrixXd T = reported_jacobian(nominal, A);
  const int n = pr.n;
  const int P = pr.parameters();
  // The dimensionless parameters of PlanPrediction: (k/k0, b/(k0·g), tilt_u, tilt_w) and β.
  Eigen::VectorXd unit = Eigen::VectorXd::Ones(P);
  for (int c = 0; c < n; ++c) {
    unit(kPerChannel * c + kScale) = scale_counts_per_mps2(c);
    unit(kPerChannel * c + kBias) = scale_counts_per_mps2(c) * kGravity;
  }
  const Eigen::MatrixXd cov = covariance_of(R, T);
  const Eigen::MatrixXd cov_dimensionless = unit.cwiseInverse().asDiagonal() * cov * unit.cwiseInverse().asDiagonal();
  PlanPrediction out;
  out.se.resize(static_cast<std::size_t>(n));
  for (int c = 0; c < n; ++c) {
    std::vector<double>& se = out.se[static_cast<std::size_t>(c)];
    se.resize(kPerChannel);
    for (int k = 0; k < kPerChannel; ++k) se[static_cast<std::size_t>(k)] = std::sqrt(cov(kPerChannel * c + k, kPerChannel * c + k));
  }
  out.table_offsets_se = std::array<double, 2>{std::sqrt(cov(P - 2, P - 2)), std::sqrt(cov(P - 1, P - 1))};
  out.trace_covariance = cov_dimensionless.trace();
  out.log_det_information = -cov_dimensionless.ldlt().vectorD().array().log().sum();
  return out;
}

CalibrationFit fit_calibration_with_table_offsets(const Block& nominal, const std::vector<PositionMean>& positions,
                                                  const NoiseModel& noise, const CalibrationFitOptions& options) {
  if (options.quadratic) {
    throw std::invalid_argument(
        "fit_calibration: the quadratic term and the table's offsets cannot be fitted together; fit one of them");
  }
  check_noise(noise, nominal, "fit_calibration");
  if (positions.empty()) {
    throw std::invalid_argument("fit_calibration: no positions");
  }
  std::vector<Mat3> M;
  std::vector<double> N;
  for (std::size_t j = 0; j < positions.size(); ++j) {
    const PositionMean& pos = positions[j];
    if (!pos.R_WtoB) {
      throw std::invalid_argument("fit_calibration: position " + std::to_string(j + 1) +
                                  (pos.label.empty() ? "" : " (" + pos.label + ")") +
                                  " has no table attitude (R_WtoB); the table's offsets need every position's");
    }
    M.push_back(*pos.R_WtoB);
    N.push_back(static_cast<double>(std::max(pos.samples, 0)));
  }
  check_attitudes(M, "fit_calibration");
  CalibrationFitOptions per_channel = options;
  per_channel.table_offsets = false;

  // The start: each channel's own fit on the forces of a level table.
  std::vector<PositionMean> corrected = positions;
  for (std::size_t j = 0; j < positions.size(); ++j) corrected[j].f_inB = offset_specific_force(M[j], {});
  CalibrationFit fit = fit_calibration(nominal, corrected, noise, per_channel);
  Problem pr = make_problem(nominal, noise, M, N);
  {
    // The observability test on the actual weights and channels.
    MatN3 A0;
    VecN b0;
    VecN scale(pr.n);
    for (int c = 0; c < pr.n; ++c) scale(c) = fit.channels[static_cast<std::size_t>(c)].scale_counts_per_mps2;
    nominal_channels(nominal, scale, A0, b0);
    require_offsets_observable(linearise(pr, A0, b0, {}), pr.n);
  }
  pr.y.reserve(positions.size());
  for (const PositionMean& pos : positions) pr.y.push_back(pos.mean);

  MatN3 A(pr.n, 3);
  VecN b(pr.n);
  const auto take_channels = [&] {
    for (int c = 0; c < pr.n; ++c) {
      const ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
      A.row(c) = ch.scale_counts_per_mps2 * ch.axis_inB.transpose();
      b(c) = ch.bias_counts;
    }
  };
  take_channels();
  TableOffsets beta;
  for (int pass = 0; pass < kMaxPasses; ++pass) {
    gauss_newton(pr, A, b, beta);
    for (std::size_t j = 0; j < positions.size(); ++j) corrected[j].f_inB = offset_specific_force(M[j], beta);
    fit = fit_calibration(nominal, corrected, noise, per_channel);
    take_channels();
    std::vector<std::vector<int>> kept(positions.size());
    for (std::size_t j = 0; j < positions.size(); ++j) {
      for (int c = 0; c < pr.n; ++c) {
        const std::vector<int>& ex = fit.channels[static_cast<std::size_t>(c)].excluded;
        if (!std::binary_search(ex.begin(), ex.end(), static_cast<int>(j))) kept[j].push_back(c);
      }
    }
    if (kept == pr.kept) break;
    pr.kept = std::move(kept);
  }

  // Rule 4 of table_offsets.hpp: the joint covariance, with the misfit and noise factors.
  const OffsetsLinearised L = linearise(pr, A, b, beta);
  const Eigen::MatrixXd cov = covariance_of(information_factor(L.J), reported_jacobian(nominal, A));
  fit.dof -= 2;
  fit.se_inflation = 1.0;
  fit.chi2_per_dof_threshold = 0.0;
  if (fit.dof > 0) {
    fit.chi2_per_dof_threshold = misfit_threshold(fit.dof, noise.dof, calibration_detail::kMisfitAlpha);
    const double per_dof = fit.chi2 / static_cast<double>(fit.dof);
    if (options.inflate_on_misfit && per_dof > fit.chi2_per_dof_threshold) fit.se_inflation = std::sqrt(per_dof);
  }
  const double factor = fit.se_inflation * fit.noise_dof_factor;
  const double factor2 = factor * factor;
  for (int c = 0; c < pr.n; ++c) {
    ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
    ch.cov = factor2 * cov.block<kPerChannel, kPerChannel>(kPerChannel * c, kPerChannel * c);
    for (int k = 0; k < kPerChannel; ++k) ch.se[static_cast<std::size_t>(k)] = std::sqrt(ch.cov(k, k));
  }
  CalibrationFit::Offsets o;
  o.value = beta;
  o.cov = factor2 * cov.bottomRightCorner(2, 2);
  o.se = {std::sqrt(o.cov(0, 0)), std::sqrt(o.cov(1, 1))};
  fit.table_offsets = o;
  return fit;
}

}  // namespace redlab::estimators
