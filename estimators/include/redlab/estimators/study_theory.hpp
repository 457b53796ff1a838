#pragma once
/// Closed forms for the Monte Carlo study: the steady state of the study's Kalman filter on its
/// random-walk model, and that steady state's frequency and step response. The study puts them
/// beside what the runs measured (StudyPoint::kalman_prediction), and the tests check the runs
/// against them.
///
/// The filter (kalman.hpp) with A = B = I and no closure, on working rows M_w (m×3) of the
/// measurement matrix, their noise R_w ((m/s²)²) and the process noise D ((m/s²)² per step):
///     P⁻ₖ₊₁ = Pₖ + D,   Pₖ = (P⁻ₖ⁻¹ + H)⁻¹ = (I + P⁻ₖH)⁻¹P⁻ₖ,   H = M_wᵀR_w⁻¹M_w.
/// Its fixed point P⁻ solves the discrete algebraic Riccati equation P⁻ = P⁻(I + HP⁻)⁻¹ + D; the
/// gain K = P·M_wᵀR_w⁻¹ then makes the estimate the linear time-invariant filter
///     x̂ₖ = (I − KM_w)·x̂ₖ₋₁ + K·yₖ,   so for yₖ = M_w·fₖ:   H(ω) = (I − (I − KM_w)e^(−iωΔt))⁻¹KM_w.
/// For one axis of a decoupled block (n4-octa with R = σ²I, D = d·I: H = (8/3σ²)·I) this is the
/// scalar filter of measurement variance r = 3σ²/8, with p⁻ = (d + √(d² + 4dr))/2 and
/// k = p⁻/(p⁻ + r): a first-order low-pass that trails a slow input by (1 − k)/k samples.
///
/// Pure functions of their arguments; they allocate only small Eigen objects and throw
/// std::invalid_argument naming the argument at fault.

#include "redlab/estimators/study.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// The filter's steady state (see the header comment).
struct KalmanSteadyState {
  Mat3 P_prior_inB = Mat3::Zero();  ///< P⁻ ((m/s²)²), the predicted covariance
  Mat3 P_inB = Mat3::Zero();        ///< P ((m/s²)²), the covariance after an update
  Mat3N K;                          ///< gain K = P·M_wᵀR_w⁻¹ (3×m, 1)
  Mat3 KM = Mat3::Zero();           ///< K·M_w (1); diagonal k per axis when the axes decouple
  int iterations{0};                ///< doubling steps taken
};

/// Solves the Riccati equation by the structure-preserving doubling algorithm (quadratic
/// convergence: a few tens of steps even when k is 1e-4). Throws std::invalid_argument if the
/// sizes of M_w and R_w differ, R_w is not positive definite, M_w does not span 3 axes, or D is
/// not symmetric positive definite (with D = 0 the gain decays to 0 and there is no steady state).
KalmanSteadyState kalman_steady_state(const MatN3& M_w, const MatNN& R_w, const Mat3& D);

/// The steady-state filter's response on `axis` to a sinusoid of `frequency_hz` on the same axis,
/// sampled every dt_s: gain |H_aa(ω)| and lag −arg H_aa(ω)/ω (s). Standard errors are NaN (a
/// closed form). Throws std::invalid_argument for an axis outside 0…2 or a frequency outside
/// (0, 1/(2·dt_s)).
HarmonicResponse steady_state_harmonic(const KalmanSteadyState& ss, int axis, double frequency_hz,
                                       double dt_s);

/// Low-frequency lag on each axis (s): −d arg H_aa/dω at ω = 0 = [(KM)⁻¹(I − KM)]_aa·dt_s,
/// (1 − k)/k·dt_s for a decoupled axis.
Vec3 steady_state_low_frequency_lag(const KalmanSteadyState& ss, double dt_s);

/// Response time to a step on `axis` (s), by step_response_time() on the remaining fraction
/// [(I − KM)^(j+1)]_aa, j = 0, 1, … (at most `max_samples` samples; NaN if it has not settled by
/// then).
double steady_state_step_response_time(const KalmanSteadyState& ss, int axis, double dt_s,
                                       int max_samples);

}  // namespace redlab::estimators
