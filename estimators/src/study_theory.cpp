#include "redlab/estimators/study_theory.hpp"

#include <cmath>
#include <complex>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>

#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/estimators/number_text.hpp"

namespace redlab::estimators {
namespace {

// Doubling steps at most: each squares the contraction, so 64 cover any gain a double can hold.
constexpr int kMaxDoublingSteps = 64;
// Converged when a step changes P⁻ by less than this, relative to its norm.
constexpr double kDoublingRelTol = 1e-15;

using Mat3c = Eigen::Matrix<std::complex<double>, 3, 3>;

void check_axis(int axis, const char* who) {
  if (axis < 0 || axis > 2) {
    throw std::invalid_argument(std::string(who) + ": axis = " + std::to_string(axis) +
                                "; give 0, 1 or 2 (x, y, z of the block)");
  }
}

}  // namespace

KalmanSteadyState kalman_steady_state(const MatN3& M_w, const MatNN& R_w, const Mat3& D) {
  if (R_w.rows() != M_w.rows() || R_w.cols() != M_w.rows()) {
    throw std::invalid_argument("kalman_steady_state: R_w is " + std::to_string(R_w.rows()) + "×" +
                                std::to_string(R_w.cols()) + " but M_w has " +
                                std::to_string(M_w.rows()) + " rows");
  }
  if (!spans_3d(M_w)) {
    throw std::invalid_argument("kalman_steady_state: the working rows of M do not span 3 axes");
  }
  const Eigen::LLT<MatNN> R_llt(R_w);
  if (R_llt.info() != Eigen::Success) {
    throw std::invalid_argument("kalman_steady_state: R_w is not positive definite");
  }
  if (!D.allFinite() || !D.isApprox(D.transpose()) ||
      Eigen::SelfAdjointEigenSolver<Mat3>(D, Eigen::EigenvaluesOnly).eigenvalues().minCoeff() <= 0.0) {
    throw std::invalid_argument("kalman_steady_state: D must be symmetric positive definite (‖D‖ = " +
                                number_text(D.norm()) + " (m/s²)²); with D = 0 the gain decays to 0");
  }
  const Mat3N MtRinv = R_llt.solve(M_w).transpose();  // M_wᵀR_w⁻¹ (R_w symmetric)
  const Mat3 H = MtRinv * M_w;

  // Structure-preserving doubling for X = AᵀX(I + GX)⁻¹A + Q with A = I, G = H, Q = D:
  //   W = I + GₖQₖ,  Aₖ₊₁ = AₖW⁻¹Aₖ,  Gₖ₊₁ = Gₖ + AₖW⁻¹GₖAₖᵀ,  Qₖ₊₁ = Qₖ + AₖᵀQₖW⁻¹Aₖ → X.
  Mat3 A = Mat3::Identity();
  Mat3 G = H;
  Mat3 Q = D;
  KalmanSteadyState ss;
  bool converged = false;
  for (int it = 1; it <= kMaxDoublingSteps && !converged; ++it) {
    const Eigen::PartialPivLU<Mat3> W((Mat3::Identity() + G * Q).eval());
    const Mat3 WiA = W.solve(A);
    const Mat3 WiG = W.solve(G);
    const Mat3 Q_next = Q + A.transpose() * Q * WiA;
    G = G + A * WiG * A.transpose();
    A = A * WiA;
    G = 0.5 * (G + G.transpose()).eval();
    const double change = (Q_next - Q).norm();
    Q = 0.5 * (Q_next + Q_next.transpose());
    ss.iterations = it;
    converged = change <= kDoublingRelTol * Q.norm();
  }
  if (!converged) {
    throw std::invalid_argument("kalman_steady_state: the doubling iteration did not converge in " +
                                std::to_string(kMaxDoublingSteps) + " steps (‖D‖ = " +
                                number_text(D.norm()) + " (m/s²)²)");
  }
  ss.P_prior_inB = Q;
  const Mat3 P = (Mat3::Identity() + Q * H).partialPivLu().solve(Q);
  ss.P_inB = 0.5 * (P + P.transpose());
  ss.K = ss.P_inB * MtRinv;
  ss.KM = ss.K * M_w;
  return ss;
}

HarmonicResponse steady_state_harmonic(const KalmanSteadyState& ss, int axis, double frequency_hz,
                                       double dt_s) {
  check_axis(axis, "steady_state_harmonic");
  if (!(std::isfinite(dt_s) && dt_s > 0.0 && frequency_hz > 0.0 && frequency_hz < 0.5 / dt_s)) {
    throw std::invalid_argument("steady_state_harmonic: frequency = " + number_text(frequency_hz) +
                                " Hz; needs 0 < f < 1/(2·dt) = " + number_text(0.5 / dt_s) + " Hz");
  }
  const double w = 2.0 * kPi * frequency_hz * dt_s;  // rad per sample
  const Mat3c A = (Mat3::Identity() - ss.KM).cast<std::complex<double>>();
  const Mat3c KM = ss.KM.cast<std::complex<double>>();
  const Mat3c lhs = Mat3c::Identity() - A * std::exp(std::complex<double>(0.0, -w));
  const Mat3c Hw = lhs.partialPivLu().solve(KM);
  const std::complex<double> h = Hw(axis, axis);
  HarmonicResponse r;
  r.axis = axis;
  r.frequency_hz = frequency_hz;
  r.gain = std::abs(h);
  r.lag_s = -std::arg(h) / (2.0 * kPi * frequency_hz);
  return r;
}

Vec3 steady_state_low_frequency_lag(const KalmanSteadyState& ss, double dt_s) {
  const Mat3 X = ss.KM.partialPivLu().solve(Mat3(Mat3::Identity() - ss.KM));
  return X.diagonal() * dt_s;
}

double steady_state_step_response_time(const KalmanSteadyState& ss, int axis, double dt_s,
                                       int max_samples) {
  check_axis(axis, "steady_state_step_response_time");
  const Mat3 A = Mat3::Identity() - ss.KM;
  std::vector<double> remaining;
  Mat3 power = A;  // (I − KM)^(j+1)
  for (int j = 0; j < max_samples; ++j) {
    remaining.push_back(power(axis, axis));
    if (power(axis, axis) <= kStepSettledFraction) break;
    power = (A * power).eval();
  }
  return step_response_time(remaining, dt_s);
}

}  // namespace redlab::estimators
