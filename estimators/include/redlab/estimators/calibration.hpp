#pragma once
/// Calibration of a block's channels from still positions: the per-channel model, the fit with
/// its uncertainties, what a plan of positions predicts before the table moves, and a plan
/// designed for the block (D-optimal).
///
/// ## The model
/// Per channel i (output y in counts, specific force f in block axes, m/s²):
///     y_i = k_i·s_i + q_i·s_i² + b_i + v_i,     s_i = n_i·f,   |n_i| = 1,
/// with k_i the scale factor (counts per m/s²), b_i the bias (counts), n_i the sensing axis and
/// q_i an optional nonlinearity (counts per (m/s²)², fitted only when asked). Without q it is
/// linear in θ = (a_i, b_i), a_i = k_i·n_i, and solved as weighted linear least squares (QR);
/// k_i = |a_i| and n_i = a_i/k_i. With q it is nonlinear in a_i, because s_i = a_i·f/|a_i|:
///     y_i = a_i·f + b_i + q_i·(a_i·f)²/|a_i|²,      θ = (a_i, b_i, q_i),
/// solved by Gauss–Newton started from the linear fit on [f, 1, (n̂·f)²] with n̂ the axis of the
/// fit on [f, 1] (it converges in a few steps: q·s² is a small term).
///
/// ## The reparametrisation and the tilts
/// The reported parameters are φ = (k, b, tilt_u, tilt_w[, q]) = h(θ). The axis is reported as
/// two tilts from the nominal axis n0_i, about the orthonormal pair (u_i, w_i) of tilt_basis(n0_i):
///     n_i ∝ n0_i + tilt_u·u_i + tilt_w·w_i,   i.e.  tilt_u = (a·u)/(a·n0), tilt_w = (a·w)/(a·n0),
/// the gnomonic coordinates of n_i in the tangent plane at n0_i (the tangent of the tilt toward
/// u or w; equal to the angle in radians to 1e-4 relative at 1°). They are the two degrees of
/// freedom a direction has, so each gets a standard error. misalignment_rad, the angle between
/// n_i and n0_i, does not depend on the basis; (u, w) is a convention, and another basis rotates
/// (tilt_u, tilt_w) and their covariance. The fit refuses an axis more than 45° from nominal
/// (the block file or the wiring is wrong, and tilts would mean nothing).
///
/// ## The gauge of the frame
/// f_inB comes from the table's attitude, so "block axes" are the axes the table defines: the
/// block as mounted. A small rotation of the block on its mount, or a zero offset of the table's
/// angle encoders, turns every true axis by the same rotation relative to the frame the
/// positions assume. The fit cannot tell that common rotation from the channels' own
/// misalignments: it is part of every channel's tilts. The calibrated axes are therefore the
/// axes in the frame the table defines, which is the frame the block is used in on the table.
/// Two offsets of the table are not a common rotation: the base's tilt and the roll encoder's
/// zero. The option table_offsets estimates them jointly with the channels when the plan moves
/// both axes (table_offsets.hpp).
///
/// ## Noise
/// The samples of one still position are a stationary process with channel covariance R
/// (counts²), and successive samples are correlated (the sensors' output filters): the mean of N
/// samples of channel i has variance σ_i²/N, σ_i² = R_ii·c_i, where c_i is the integrated
/// autocorrelation (1 for white noise). NoiseModel carries both; noise.hpp estimates them.
///
/// ## The uncertainty rules
/// 1. Each channel is fitted on its own with weights N_j/σ_i² (position j has N_j samples).
///    Without q this is the joint maximum-likelihood fit of all channels even when R has
///    cross-correlations: every channel has the same regressors [f, 1] and the same relative
///    weights, so generalised least squares over channels reduces to per-channel least squares.
/// 2. Cov(θ) = σ_i²·(AᵀA)⁻¹, A the weighted design (or, with q, the weighted Jacobian at the
///    solution): the inverse Fisher information. It is formed from the QR factor, never by
///    inverting AᵀA.
/// 3. Cov(φ) = G·Cov(θ)·Gᵀ with G = ∂h/∂θ the exact Jacobian at the estimate
///    (axis_parameters_jacobian). The standard errors are the square roots of its diagonal.
/// 4. Outliers. A position's standardised residual is z_j = r_j·√N_j/(σ_i·√(1 − h_jj)), h_jj its
///    leverage; it is N(0, 1) when the model holds (with σ known it is also the deletion
///    residual). Position j is an outlier on channel i when |z_j| exceeds the threshold times
///    max(1, s_j), s_j² the χ² per degree of freedom of the channel's other kept positions: a
///    residual must stand out from the noise and from the scatter of the rest, so a broad misfit
///    (rule 5) is not taken for many outliers. (On a good fit the false-flag rate is therefore a
///    little below the threshold's nominal 0.1 % per residual.) Per channel the worst outlier is
///    flagged and removed from that channel's fit, and the fit is repeated, as long as the rest
///    still determines every parameter and leaves ≥ 1 degree of freedom; otherwise it is
///    flagged and kept, and testing stops. An outlier whose residual is perfectly correlated with
///    another position's cannot be told from it (in the 6-position plan, +x up and −x up): both
///    are flagged and kept, and testing stops; the disturbance then shows in χ² (rule 5).
/// 5. Misfit. chi2 = Σ_positions eᵀ·P⁻¹·e, with e the channels' standardised residuals
///    r·√N_j/σ_i at a position (outliers' entries left out) and P the correlation matrix of R;
///    dof = Σ_channels (positions kept − parameters). It is a χ²(dof) variable when the model
///    holds. When chi2/dof exceeds its 99.9 % point, something besides the noise limits the fit
///    (the table, a drifting bias) and every standard error is multiplied by se_inflation =
///    sqrt(chi2/dof) (if options.inflate_on_misfit).
/// 6. Estimated noise. When σ_i² was estimated with ν = noise.dof degrees of freedom, the error
///    divided by the standard error of rules 2–3 is Student-t(ν), not normal: the standard errors
///    are multiplied by noise_dof_factor = sqrt(ν/(ν − 2)) so that error/SE has unit variance;
///    the outlier threshold becomes the t(ν) point of the same tail probability, and the misfit
///    point that of F(dof, ν) (misfit_threshold). ν must be 0 (R known) or > 2.
/// 7. The Cramér–Rao bound of a plan (predict_plan) is rule 2–3 at the nominal parameters
///    (scale given, tilts 0, q 0); without q the fit attains it, being the minimum-variance
///    unbiased estimator of θ in a linear Gaussian model, to first order in the reparametrisation
///    (the curvature of k = |a| biases k by (σ_u² + σ_w²)/(2k), σ_u and σ_w the errors of a
///    across the axis: 3e-5 of k's standard error in the tests' 6-position plan). With q, the
///    per-channel fit forgoes the small information the other channels' correlated noise
///    carries about a channel whose regressor s² differs from theirs; predict_plan gives the
///    per-channel bound, which that fit attains.
///
/// ## Observability (check_plan)
/// A plan is refused, before the table moves and again before a fit, when it cannot separate a
/// parameter of some channel, with a message naming the channel and the parameter:
/// - every position gives the axis the same specific force s: the bias and the scale cannot be
///   separated (or, if s = 0 throughout, the scale cannot be found at all);
/// - the positions' specific forces lie on one line or in one plane: the axis's tilt toward the
///   unvisited direction cannot be resolved;
/// - with q: the axis sees fewer than three distinct s, or s² is an affine function of the
///   positions' forces: the quadratic term cannot be separated from the scale and bias.
/// A direction counts as unvisited when the positions' RMS spread along it is below 1 % of
/// their RMS specific force (0.1 m/s² at 1 g); below that the design is too badly conditioned
/// to report anything but noise.
///
/// Pure: no I/O, no threads. Set-up code: allocates, throws std::invalid_argument naming the
/// position, channel or field that is wrong.

#include <array>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// The noise of the channels' outputs (counts), as the fit and the plan predictions use it.
struct NoiseModel {
  MatNN R;      ///< channel covariance of single samples (counts²)
  VecN c;       ///< integrated autocorrelation per channel: Var(mean of N) = R_ii·c_i/N (≥ 1 typically)
  double sample_rate_Hz{0.0};
  /// Degrees of freedom R_ii·c_i were estimated with (0: known, e.g. a simulator's truth).
  /// Must be 0 or > 2; see rule 6 above.
  double dof{0.0};
};

/// One still position: the specific force the block sees (from the table) and the channels'
/// mean output there.
struct PositionMean {
  Vec3 f_inB{Vec3::Zero()};  ///< m/s², from the table's attitude
  VecN mean;                 ///< counts, one per channel
  int samples{0};            ///< samples averaged (> 0)
  std::string label;         ///< e.g. "+x up" or "roll 30 pitch -45", for messages
  /// The rotation from the table base's frame to block axes at this position, R_BtoTᵀ·R_TtoWᵀ
  /// (f_inB = R_WtoB·(0, 0, g) on a level base). Needed only to fit the table's offsets.
  std::optional<Mat3> R_WtoB;
};

/// The table's offsets that a table calibration can see (table_offsets.hpp): the vertical in
/// the frame the outer axis turns in, as the attitude of a table whose vertical it would be.
struct TableOffsets {
  double roll_rad{0.0};   ///< β_x: the base's tilt about x plus the roll encoder's zero offset (rad)
  double pitch_rad{0.0};  ///< β_y: the base's tilt about y (rad)
};

/// Options of the table fit.
struct CalibrationFitOptions {
  bool quadratic{false};  ///< fit q_i too
  /// A residual whose standardised size exceeds this is an outlier. The default is the
  /// two-sided 0.1 % point per residual, corrected for the residual's leverage (rule 4).
  double outlier_z{3.29};
  /// When the residuals' χ² per degree of freedom exceeds its 99.9 % point, the standard errors
  /// are inflated by sqrt(χ²/dof) (something besides the noise, e.g. the table, limits the fit).
  bool inflate_on_misfit{true};
  /// Fit the table's offsets β too (table_offsets.hpp); every position then needs R_WtoB.
  bool table_offsets{false};
};

/// Parameter order of a channel's covariance: kScale, kBias, kTiltU, kTiltW[, kQuadratic].
enum ChannelParameter : int { kScale = 0, kBias = 1, kTiltU = 2, kTiltW = 3, kQuadratic = 4 };
/// "scale", "bias", "tilt u", "tilt w", "quadratic".
const char* to_string(ChannelParameter p);

struct ChannelFit {
  double scale_counts_per_mps2{0.0};  ///< k
  double bias_counts{0.0};            ///< b
  Vec3 axis_inB{Vec3::UnitX()};       ///< n (unit)
  double tilt_u_rad{0.0};             ///< tilt of n from nominal toward u (rad, gnomonic; see above)
  double tilt_w_rad{0.0};             ///< … toward w (rad)
  double misalignment_rad{0.0};       ///< angle between n and the nominal axis (rad)
  double quadratic_counts_per_mps2_2{0.0};  ///< q (0 unless fitted)
  /// Standard errors, in the parameter order above (4 or 5 entries), with every factor of the
  /// rules applied (se_inflation, noise_dof_factor).
  std::vector<double> se;
  /// Covariance of (k, b, tilt_u, tilt_w[, q]), scaled like `se`.
  Eigen::MatrixXd cov;
  double residual_rms_counts{0.0};  ///< RMS of the kept positions' residuals (counts)
  std::vector<int> outliers;  ///< positions whose residual on this channel is an outlier (ascending)
  /// The outliers left out of this channel's fit (ascending; the others were flagged and kept).
  std::vector<int> excluded;
  /// Per position: y − model (counts), for every position (an outlier removed from the fit gets
  /// its prediction error).
  std::vector<double> residuals_counts;
  /// Per position: the standardised residual of rule 4 (for a removed outlier, its prediction
  /// error over the prediction's standard deviation; 0 where the leverage is 1).
  std::vector<double> standardised_residuals;
};

struct CalibrationFit {
  std::vector<ChannelFit> channels;
  bool quadratic{false};
  int positions{0};
  double chi2{0.0};             ///< rule 5: whitened standardised residuals² over channels and positions
  int dof{0};                   ///< its degrees of freedom
  double chi2_per_dof_threshold{0.0};  ///< the 99.9 % point of chi2/dof (0 when dof = 0)
  double se_inflation{1.0};     ///< misfit factor applied to every standard error (1: none)
  double noise_dof_factor{1.0};  ///< rule 6: sqrt(ν/(ν − 2)), applied to every standard error (1: R known)
  /// With options.table_offsets: the offsets, their standard errors and covariance (rad, rad²),
  /// scaled like the channels' (se_inflation, noise_dof_factor).
  struct Offsets {
    TableOffsets value;
    std::array<double, 2> se{0.0, 0.0};  ///< (roll, pitch)
    Eigen::Matrix2d cov{Eigen::Matrix2d::Zero()};
  };
  std::optional<Offsets> table_offsets;
  /// The block with the fitted axes (same name and sensors). The two fitted axes of a dual-axis
  /// sensor need not be orthogonal, so the block is validated with a pair tolerance of cosine
  /// 0.1 (5.7°); throws BlockError beyond it, or std::invalid_argument if `nominal` has another
  /// channel count.
  Block calibrated_block(const Block& nominal) const;
};

/// Orthonormal (u, w) completing the unit vector n0 to a right-handed frame (u, w, n0):
/// u = normalise(z × n0), horizontal, and w = n0 × u, pointing up the slope toward +z; when n0
/// is within 25.8° of ±z (|n0_z| > 0.9), x takes z's place.
std::pair<Vec3, Vec3> tilt_basis(const Vec3& n0);

/// The axis part of h: a = k·n (counts per m/s², block axes) → (k, tilt_u, tilt_w) about the
/// nominal unit axis n0. Requires a·n0 > 0.
struct AxisParameters {
  double scale_counts_per_mps2{0.0};
  double tilt_u_rad{0.0};
  double tilt_w_rad{0.0};
};
AxisParameters axis_parameters(const Vec3& a, const Vec3& n0);
/// ∂(k, tilt_u, tilt_w)/∂a (rows in that order, 3×3): ∂k/∂a = aᵀ/|a|,
/// ∂tilt_u/∂a = (u − tilt_u·n0)ᵀ/(a·n0), ∂tilt_w/∂a = (w − tilt_w·n0)ᵀ/(a·n0).
Mat3 axis_parameters_jacobian(const Vec3& a, const Vec3& n0);

/// The quadratic model's output (counts) for θ = (a (3), b, q) at f_inB (m/s²):
/// a·f + b + q·(a·f)²/|a|².
double quadratic_channel_output(const Vec<5>& theta, const Vec3& f_inB);
/// Its gradient with respect to θ: (f + 2q·s·(f − s·n)/k, 1, s²), s = n·f, n = a/k, k = |a|.
Vec<5> quadratic_channel_gradient(const Vec<5>& theta, const Vec3& f_inB);

/// The χ²/dof value above which a fit with `dof` residual degrees of freedom counts as a misfit
/// at false-alarm probability `alpha`: the χ²(dof) point over dof when the noise is known
/// (noise_dof = 0), else the F(dof, noise_dof) point (rule 6). dof ≥ 1, alpha in (0, 1).
double misfit_threshold(int dof, double noise_dof, double alpha);
/// The outlier threshold on a standardised residual for a normal point `z`: z itself when the
/// noise is known, else the Student-t(noise_dof) point of the same two-sided tail probability.
double outlier_threshold(double z, double noise_dof);

/// The specific forces (m/s², block axes) of the table plans, each of magnitude kGravity:
///   6   each block axis up and down: ±g·e_x, ±g·e_y, ±g·e_z ("+x up" is +g·e_x);
///   12  each pair of block axes 45° up: g·(±1, ±1, 0)/√2 and permutations (the cube's edges);
///   24  each face up, tipped 30.4° toward each of its 4 corners: g·(±1, ±1, ±(1+√2))/|·| and
///       permutations (the rhombicuboctahedron).
/// Each set is symmetric under the cube's rotations, so Σ f = 0 and Σ f·fᵀ ∝ I. rig/ maps
/// them to table attitudes. Throws std::invalid_argument for another count.
std::vector<Vec3> tumble_plan_f_inB(int positions);

/// Fits every channel of `nominal` to the positions. Throws CalibrationPlanError (below) when
/// the positions cannot separate a parameter, and std::invalid_argument for inconsistent input
/// (sizes, non-positive samples or noise, an axis more than 45° from nominal).
CalibrationFit fit_calibration(const Block& nominal, const std::vector<PositionMean>& positions,
                               const NoiseModel& noise, const CalibrationFitOptions& options = {});

/// A plan that cannot calibrate the block. what() names the parameter and channel.
class CalibrationPlanError : public std::invalid_argument {
 public:
  CalibrationPlanError(const std::string& what, int channel, ChannelParameter parameter)
      : std::invalid_argument(what), channel_(channel), parameter_(parameter) {}
  int channel() const noexcept { return channel_; }
  ChannelParameter parameter() const noexcept { return parameter_; }

 private:
  int channel_;
  ChannelParameter parameter_;
};

/// Throws CalibrationPlanError for the first channel (lowest index) whose parameters the
/// positions' specific forces (m/s², block axes; equal dwell) cannot separate; see
/// "Observability" above. Returns normally for a plan that calibrates every channel.
void check_plan(const Block& nominal, const std::vector<Vec3>& f_inB, bool quadratic = false);

/// What a plan predicts, before it runs: per channel, the standard errors of (k, b, tilt_u,
/// tilt_w[, q]) at the nominal parameters, from the positions' specific forces, `seconds_each`
/// of data per position and the noise: the Cramér–Rao bound of the model (the fit attains it).
struct PlanPrediction {
  std::vector<std::vector<double>> se;  ///< [channel][parameter]
  /// Σ over channels of log det of the Fisher information of the dimensionless parameters
  /// (k/k0, b/(k0·g), tilt_u, tilt_w[, q·g/k0]): each parameter as the relative error it makes
  /// in a reading of 1 g. The D-criterion; larger is better.
  double log_det_information{0.0};
  /// Σ over channels of the trace of the covariance of the same dimensionless parameters: the
  /// A-criterion; smaller is better.
  double trace_covariance{0.0};
  /// With the offsets estimated (predict_plan_with_table_offsets): their standard errors (rad).
  std::optional<std::array<double, 2>> table_offsets_se;
};
/// `scale_counts_per_mps2` are the nominal scales per channel (the scale sets the size of a's
/// errors; tilts are taken as 0 and q as 0). Every position gets seconds_each·sample_rate_Hz
/// samples. Throws CalibrationPlanError naming an unobservable parameter, std::invalid_argument
/// for bad sizes or values.
PlanPrediction predict_plan(const Block& nominal, const std::vector<Vec3>& f_inB, double seconds_each,
                            const NoiseModel& noise, const VecN& scale_counts_per_mps2, bool quadratic = false);

/// A plan chosen from candidates, and what it predicts.
struct OptimalPlan {
  std::vector<int> chosen;  ///< indices into the candidates, ascending, each at most once
  PlanPrediction prediction;
};
/// The D-optimal plan of `positions` distinct candidates (specific forces in m/s², block axes,
/// e.g. from the table's reachable attitudes; rig/ makes them): it maximises
/// PlanPrediction::log_det_information. Fedorov exchange (the best swap of a chosen and an
/// unchosen candidate, by the exact determinant update, until no swap gains) runs from a greedy
/// start (from a tiny ridge, so the first picks are defined) and from the 4 best of 64
/// farthest-point spreads of the candidates; the best result is returned. A single exchange
/// stops in local optima (e.g. ±x and four points of the y–z circle off its centre); the spread
/// starts land in the basins of the balanced designs. The result is a good local optimum, not a
/// proven global one (it matches the 6-position plan on a 15° grid of attitudes, and reaches
/// ≥ 99.9 % of the 12- and 24-position plans' D-efficiency), found deterministically: ties go to
/// the earlier start and the lower index. To allow a repeated attitude (a longer dwell), list it
/// twice.
/// Throws CalibrationPlanError when no plan from these candidates can calibrate
/// the block (then the message starts "no plan from these candidates can calibrate the block:"),
/// std::invalid_argument when `positions` is below the parameter count (4, or 5 with q) or
/// above the number of candidates.
OptimalPlan optimal_plan(const Block& nominal, const std::vector<Vec3>& candidates_f_inB, int positions,
                         double seconds_each, const NoiseModel& noise, const VecN& scale_counts_per_mps2,
                         bool quadratic = false);

}  // namespace redlab::estimators
