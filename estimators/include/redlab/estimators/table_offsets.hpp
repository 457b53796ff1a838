#pragma once
/// The table's mounting offsets, estimated jointly with the channels (the table fit's option
/// CalibrationFitOptions::table_offsets).
///
/// ## Which offsets a table calibration can see
/// The table gives each position's specific force from its encoders: on a level base with true
/// encoder zeros, f_inB = R_WtoB·(0, 0, g), R_WtoB = R_BtoTᵀ·R_TtoWᵀ, R_TtoW = Rx(φ)·Ry(θ)
/// (rig/sim table_kinematics.hpp). A real table has offsets:
///   - the block sits on the table top rotated by a small ΔR_BtoT;
///   - the encoders' zeros are off by δφ (outer, roll) and δθ (inner, pitch);
///   - the base is not level: the true vertical, in the base's frame, is not its z axis.
/// Then f_inB = ΔR_BtoTᵀ·R_BtoTᵀ·Ry(θ + δθ)ᵀ·Rx(φ + δφ)ᵀ·g·v_inW, v_inW the true vertical in
/// the base's frame (unit). Rotations about one axis commute, so Ry(θ + δθ)ᵀ = Ry(δθ)ᵀ·Ry(θ)ᵀ
/// and Rx(φ + δφ)ᵀ = Rx(φ)ᵀ·Rx(δφ)ᵀ:
///     f_inB = Q·R_WtoB·g·v,    Q = ΔR_BtoTᵀ·R_BtoTᵀ·Ry(δθ)ᵀ·R_BtoT,    v = Rx(δφ)ᵀ·v_inW.
/// Q is one rotation common to every position: the fit cannot tell it from the channels' own
/// axes (it turns every axis by the same rotation), so the block's mounting rotation and the
/// pitch encoder's zero are a gauge, absorbed into the calibrated axes (calibration.hpp, "The
/// gauge of the frame"). What remains is v: where the vertical points in the frame the outer
/// axis turns in, two angles. It is written as the vertical of a table at attitude (β_x, β_y):
///     v(β) = Ry(β_y)ᵀ·Rx(β_x)ᵀ·(0, 0, 1) = (−sin β_y·cos β_x, sin β_x, cos β_y·cos β_x),
/// so β_x is the base's tilt about its x axis plus the roll encoder's zero offset (the two enter
/// the same way), and β_y the base's tilt about its y axis. A level base with true encoders has
/// β = 0.
///
/// β is observable only when the plan moves both axes: with the roll fixed at φ0 for every
/// position, Rx(φ0)ᵀ·Ry(β_y)ᵀ… reduces to a common rotation again, and likewise β_x when the
/// pitch is fixed. check_table_offsets() finds this before the table moves.
///
/// ## The joint fit
/// Parameters: every channel's θ_i = (a_i, b_i) and β. Model: y_ij = a_i·f_j(β) + b_i,
/// f_j(β) = g·R_WtoB_j·v(β). With β, the channels no longer share their regressors (∂y/∂β =
/// a_iᵀ·R_WtoB_j·g·∂v/∂β differs per channel), so the maximum-likelihood fit weighs the
/// residuals of a position with the full covariance of its channel means, S/N_j,
/// S = D·P·D, D = diag(√(R_ii·c_i)), P the correlation matrix of R (the rule 5 weighting of
/// calibration.hpp). Gauss–Newton over all parameters at once, from β = 0, converges in a few
/// steps (the model is linear in θ and β is small).
/// Given β, the θ_i that maximise the likelihood are each channel's own fit on f_j(β) (rule 1 of
/// calibration.hpp: the channels then share their regressors). So the fit is:
///   1. Gauss–Newton for (θ, β) on every position;
///   2. the table fit of calibration.hpp on the corrected forces f_j(β̂), with its outlier rules;
///   3. when that fit left outliers out, Gauss–Newton again without them, and step 2 again;
///   4. the covariance of every parameter from the joint Fisher information at the estimate
///      (QR of the whitened Jacobian of all parameters), so each channel's standard errors
///      include what β's uncertainty adds; dof counts β's two parameters; the misfit and
///      noise-dof factors of rules 5–6 apply to β as to the channels.
/// The quadratic term is not fitted together with the offsets (refused): its regressor would
/// also depend on β, and the per-channel step 2 would no longer be the joint fit.
///
/// Pure: no I/O, no threads. Set-up code: allocates, throws std::invalid_argument naming the
/// position or field that is wrong.

#include <vector>

#include <Eigen/Core>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// The vertical in the outer axis's frame for offsets β (unit): v(β) above.
Vec3 table_vertical(const TableOffsets& beta);
/// ∂v/∂(β_x, β_y), 3×2.
Mat<3, 2> table_vertical_jacobian(const TableOffsets& beta);

/// The resting specific force (m/s², block axes) at a position whose table attitude gives
/// R_WtoB, for offsets β: g·R_WtoB·v(β).
Vec3 offset_specific_force(const Mat3& R_WtoB, const TableOffsets& beta);

/// Throws CalibrationPlanError (channel −1, parameter kTiltU for β_x or kTiltW for β_y) when
/// positions with these attitudes (R_WtoB each, equal dwell) cannot separate the offsets from
/// the channels' axes: when the information on some combination of β, once what the channels'
/// parameters explain is taken out, is below 1e-4 of the most it could be (the 1 % spread rule
/// of calibration.hpp's observability, squared). Also throws what check_plan throws. Noise and
/// scales set the weighting (the test is relative, so it hardly depends on them).
void check_table_offsets(const Block& nominal, const std::vector<Mat3>& R_WtoB, const NoiseModel& noise,
                         const VecN& scale_counts_per_mps2);

/// predict_plan (calibration.hpp) with the offsets estimated too: the channels' standard
/// errors from the joint Fisher information (they grow a little, by what β takes), and
/// PlanPrediction::table_offsets_se. log_det_information and trace_covariance are those of the
/// joint information of every channel's dimensionless parameters and β (rad). Throws as
/// check_table_offsets and predict_plan do.
PlanPrediction predict_plan_with_table_offsets(const Block& nominal, const std::vector<Mat3>& R_WtoB,
                                               double seconds_each, const NoiseModel& noise,
                                               const VecN& scale_counts_per_mps2);

/// The joint fit above. Every position needs R_WtoB; its f_inB is ignored (replaced by
/// f_j(β̂) in the result's residuals). fit_calibration() calls it when options.table_offsets is
/// set. Throws std::invalid_argument for a position without R_WtoB or with options.quadratic,
/// CalibrationPlanError as check_table_offsets, and what fit_calibration throws.
CalibrationFit fit_calibration_with_table_offsets(const Block& nominal, const std::vector<PositionMean>& positions,
                                                  const NoiseModel& noise, const CalibrationFitOptions& options);

}  // namespace redlab::estimators
