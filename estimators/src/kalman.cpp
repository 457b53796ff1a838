#include "redlab/estimators/kalman.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "redlab/estimators/least_squares.hpp"

namespace redlab::estimators {
namespace {

/// Relative tolerance on asymmetry of D and P0, against their largest entry.
constexpr double kSymmetryTolerance = 1e-12;
/// Smallest eigenvalue of D allowed, relative to its largest (rounding below zero is accepted).
constexpr double kSemidefiniteTolerance = 1e-12;

void require_finite(const Mat3& X, const char* what) {
  if (!X.allFinite()) {
    throw std::invalid_argument(std::string("kalman filter: ") + what + " has a non-finite entry");
  }
}

/// Symmetrised copy of a covariance; throws unless symmetric and positive semidefinite
/// (`definite`: positive definite).
Mat3 checked_covariance(const Mat3& X, const char* what, bool definite) {
  require_finite(X, what);
  const double scale = X.cwiseAbs().maxCoeff();
  if ((X - X.transpose()).cwiseAbs().maxCoeff() > kSymmetryTolerance * scale) {
    throw std::invalid_argument(std::string("kalman filter: ") + what + " is not symmetric");
  }
  const Mat3 Xs = 0.5 * (X + X.transpose());
  const Eigen::SelfAdjointEigenSolver<Mat3> eig(Xs, Eigen::EigenvaluesOnly);
  const double lo = eig.eigenvalues()(0);
  const double hi = eig.eigenvalues()(2);
  const bool ok = definite ? lo > 0.0 : lo >= -kSemidefiniteTolerance * std::max(hi, 0.0);
  if (!ok) {
    throw std::invalid_argument(std::string("kalman filter: ") + what + " has eigenvalue " +
                                number_text(lo) + " (m/s²)²; it must be positive " +
                                (definite ? "definite" : "semidefinite"));
  }
  return Xs;
}

}  // namespace

Kalman::Kalman(const Block& block, const ChannelNoise& noise, const KalmanOptions& options)
    : options_(options), channel_count_(block.channel_count()), M_(block.N()), R_(noise.R()) {
  require_matching_noise(block, noise, "kalman filter");
  require_finite(options_.A, "A");
  require_finite(options_.B, "B");
  options_.D_inB = checked_covariance(options_.D_inB, "process noise D", false);
  if (options_.M) {
    if (options_.M->rows() != channel_count_ || !options_.M->allFinite()) {
      throw std::invalid_argument("kalman filter: M must be finite with one row per channel (" +
                                  std::to_string(channel_count_) + "); it has " +
                                  std::to_string(options_.M->rows()) + " rows");
    }
    M_ = *options_.M;
  }
  if (options_.initial) {
    if (!options_.initial->x0_inB.allFinite()) {
      throw std::invalid_argument("kalman filter: x0 has a non-finite entry");
    }
    options_.initial->P0_inB = checked_covariance(options_.initial->P0_inB, "P0", false);
  }
  if (options_.input_closure) {
    const Mat3 BtB = options_.B.transpose() * options_.B;
    const Eigen::LLT<Mat3> llt(BtB);
    const Eigen::SelfAdjointEigenSolver<Mat3> eig(BtB, Eigen::EigenvaluesOnly);
    if (llt.info() != Eigen::Success ||
        !(eig.eigenvalues()(0) > kObservabilityRcond * kObservabilityRcond * eig.eigenvalues()(2))) {
      throw std::invalid_argument("kalman filter: the input closure needs B of full column rank");
    }
    B_pinv_ = llt.solve(options_.B.transpose());
  }
  set_mask(block.all_channels());
  reset();
}

Status Kalman::set_mask(ChannelMask mask) {
  channels_ = WorkingChannels::of(mask, channel_count_);
  M_w_ = select_rows(M_, channels_);
  R_w_ = select_block(R_, channels_);
  const int m = channels_.count;
  y_w_.resize(m);
  innovation_.resize(m);
  K_.setZero(3, m);
  observable_ = spans_3d(M_w_);
  if (!observable_) {
    G0_.setZero(3, m);
    P0_w_.setZero();
    H_.setZero();
    MtRinv_.setZero(3, m);
    return Status::kNotObservable;
  }
  // R_w is positive definite (require_matching_noise checked R), so its Cholesky factor exists.
  const Eigen::LLT<MatNN> R_llt(R_w_);
  const MatN3 Rinv_M = R_llt.solve(M_w_);
  MtRinv_ = Rinv_M.transpose();
  H_.noalias() = M_w_.transpose() * Rinv_M;
  H_ = 0.5 * (H_ + H_.transpose());
  const LinearSolution first = solve_weighted_least_squares(M_w_, R_w_);
  G0_ = first.G;
  P0_w_ = first.P_inB;
  return Status::kOk;
}

void Kalman::reset() {
  U_hat_.setZero();
  has_sample_estimate_ = false;
  K_.setZero();
  if (options_.initial) {
    x_inB_ = options_.initial->x0_inB;
    P_inB_ = options_.initial->P0_inB;
    initialised_ = true;
  } else {
    x_inB_.setZero();
    P_inB_.setZero();
    initialised_ = false;
  }
}

Status Kalman::update(const Measurement& m, double /*dt_s*/, Estimate& out) {
  out.valid = false;
  out.has_covariance = false;
  if (m.y.size() != channel_count_) {
    return Status::kBadInput;
  }
  if (!observable_) {
    return Status::kNotObservable;
  }
  if (!gather_working(m.y, channels_, y_w_)) {
    return Status::kBadInput;
  }

  if (!initialised_) {
    x_inB_.noalias() = G0_ * y_w_;
    P_inB_ = P0_w_;
    initialised_ = true;
  } else {
    const Mat3& A = options_.A;
    const Vec3 x_prev = x_inB_;

    // Predict.
    Vec3 x_pred = A * x_inB_;
    if (options_.input_closure) {
      x_pred.noalias() += options_.B * U_hat_;
    }
    const Mat3 P_pred = A * P_inB_ * A.transpose() + options_.D_inB;

    // Covariance and gain, information form: P = (I + P⁻H)⁻¹P⁻, K = P·MᵀR⁻¹.
    const Mat3 I_PH = Mat3::Identity() + P_pred * H_;
    const Mat3 P = I_PH.partialPivLu().solve(P_pred);
    P_inB_ = 0.5 * (P + P.transpose());
    K_.noalias() = P_inB_ * MtRinv_;

    // Update.
    innovation_ = y_w_;
    innovation_.noalias() -= M_w_ * x_pred;
    x_inB_ = x_pred;
    x_inB_.noalias() += K_ * innovation_;

    if (options_.input_closure && has_sample_estimate_) {
      Vec3 change = x_inB_;
      change.noalias() -= A * x_prev;
      U_hat_.noalias() = B_pinv_ * change;
    }
  }

  has_sample_estimate_ = true;
  out.f_inB = x_inB_;
  out.P_inB = P_inB_;
  out.has_covariance = true;
  out.valid = true;
  return Status::kOk;
}

}  // namespace redlab::estimators
