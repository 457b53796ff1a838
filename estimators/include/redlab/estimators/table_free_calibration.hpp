#pragma once
/// Table-free calibration: a block turned by hand to many still orientations whose attitudes are
/// unknown (as imu_tk does for a triad). Two steps: find the still intervals in a continuous
/// recording, then fit every channel under the constraint that the specific force of each still
/// interval has magnitude g. The result is the same CalibrationFit as the table fit's
/// (calibration.hpp), so the calibration file and the CLI treat both modes alike.
///
/// ## The model
/// The linear part of the table fit's model, per channel i and still interval j (output in the
/// recording's units, "counts" below; counts or volts, only consistency matters):
///     ȳ_ij = k_i·(n_i·f_j) + b_i + ē_ij = a_i·f_j + b_i + ē_ij,   a_i = k_i·n_i,
///     f_j = g·u_j,  |u_j| = 1  (g = TableFreeOptions::gravity_mps2, kGravity by default),
/// ȳ_ij the interval's mean. The specific forces f_j are unknown; only their magnitude is known.
/// Noise: the means of interval j (N_j samples) have channel covariance Cov(ē_j) = D·R·D / N_j,
/// D = diag(√c_i) (NoiseModel R and c), independent across intervals. No quadratic term: with
/// hand-held orientations s_i = n_i·f spans ±g, and q_i would have to be told apart from k_i and
/// b_i by the spread of s_i² alone; use the table fit for nonlinearity.
///
/// ## The fit
/// Joint maximum likelihood over all channels' (a_i, b_i) and every interval's direction u_j:
/// minimise χ² = Σ_j N_j·r_jᵀ (D R D)⁻¹ r_j, r_j = ȳ_j − g·A·u_j − b, by Levenberg–Marquardt
/// (Marquardt's diagonal scaling). u_j is updated on its tangent plane: u ← (u + T_u·δ)/|u + T_u·δ|
/// with (T_u) an orthonormal pair ⊥ u, two parameters per interval. The directions are eliminated
/// from each step by their Schur complement (they are block-diagonal), and the channel block has
/// a Kronecker structure (every channel has the regressors (g·u_j, 1)), so a step costs
/// O(m·p² + p³), p = 4n − 3 channel parameters, m intervals: linear in the intervals.
///
/// ## The gauge (what the numbers mean)
/// Without a table the block's orientation is not observable: turning every f_j and every a_i by
/// one rotation Q (f_j → Q f_j, a_i → Q a_i) leaves every ȳ_ij unchanged. The fit fixes those three
/// degrees of freedom by construction (a reduced parametrisation, not a penalty):
///   - gauge channel 0 (channel 0): its axis is its nominal axis, n_0 = n0_0 exactly (1 parameter
///     k_0 plus b_0);
///   - gauge channel 1 (channel 1, or, if channel 1's nominal axis is within 10° of ±n0_0, the
///     first channel that is not): its axis lies in the plane of the nominal axes n0_0 and n0_1, on
///     the same side of n0_0 as n0_1 (2 parameters plus b_1);
///   - every other channel: a_i and b_i free (4 parameters).
/// The frame of the result is therefore the one that channel 0's axis and the plane of channels
/// 0 and 1 define, not the block's case. The reported tilts (tilt_u, tilt_w about
/// tilt_basis(n0_i), as in the table fit) are misalignments relative to that frame:
///   - channel 0's tilts are 0 by definition, with standard error 0;
///   - channel 1's tilt normal to the plane (n0_0, n0_1) is 0 by definition: its (tilt_u, tilt_w)
///     obey one linear constraint and their 2×2 covariance has rank 1 (the in-plane angle);
///   - the other channels' tilts are their misalignments from nominal in that frame. A real
///     misalignment of channel 0 or 1 appears as a common rotation of every other channel.
/// Scales, biases and all angles between channels are gauge-invariant. The estimated f_j are in
/// the same frame. Mirror images (a reflection of all a_i and f_j) also fit the data; the fit
/// takes the one nearest the nominal axes. Using the result: converting counts to m/s², the
/// estimators and the parity-space FDI need only this (the channels' scales, biases and relative
/// geometry); the specific force they estimate is then in the gauge frame, which differs from the
/// block's case by the small misalignment of channels 0 and 1 that no table-free data can see.
/// Where attitude relative to the case matters, calibrate on the table. The standard errors come from the Fisher information of
/// the reduced parametrisation, i.e. the gauge-constrained Cramér–Rao bound. To compare with a
/// known truth, turn the truth into this gauge first (table_free_gauge_rotation).
///
/// ## A plain triad and imu_tk
/// For 3 orthogonal channels (preset "triad") the reduced model has exactly imu_tk's 9
/// parameters: 3 scales k_i, 3 misalignments (channel 1's in-plane tilt and channel 2's two tilts)
/// and 3 biases. imu_tk writes f = T·K·(y − b), T unit upper triangular (mis_yz, mis_zy, mis_zx)
/// and K = diag(s_x, s_y, s_z) in m/s² per count. Ours is y = A·f + b, A's rows a_i. Hence
/// A⁻¹ = Qᵀ·(T·K) for a rotation Q: T·K is the R factor of the QR decomposition of A⁻¹ (with a
/// positive diagonal), whatever gauge A is in; imu_tk's biases are our b_i. to_imu_tk() maps.
///
/// ## Still intervals
/// detect_still_intervals() applies the rule documented at StillDetectorOptions.
///
/// Pure: no I/O, no threads. Set-up code: allocates, throws std::invalid_argument naming the
/// interval, channel or field that is wrong, and CalibrationPlanError when the intervals cannot
/// separate the parameters.

#include <array>
#include <vector>

#include <Eigen/Core>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

// ---------------------------------------------------------------------------------------------
// Still-interval detection

/// The rule, on a recording x_i(t) of n channels at sample rate fs:
///  1. Windows of w = round(window_s·fs) samples start every h = max(1, w/8) samples (plus one
///     ending at the last sample); each has the per-channel sample variance s²_i (units²).
///  2. Noise level, from the data: σ̂²_i is first the `quiet_fraction` quantile of channel i's
///     window variances (the quietest windows), then the median of s²_i over the windows the
///     first pass calls still. So at least `quiet_fraction` of the recording must be still.
///  3. A window is still when ρ = (1/n)·Σ_i s²_i/σ̂²_i < variance_ratio: on still data ρ ≈ 1 with
///     spread ≈ √(2/(n·ν)), ν the window's effective degrees of freedom; a hand motion makes it
///     thousands.
///  4. A run of consecutive still windows covers its samples; the run loses edge_trim_s at each
///     end (a window straddling the end of a motion can pass the test), and what is left is an
///     interval if it lasts at least min_duration_s.
struct StillDetectorOptions {
  double window_s{0.5};        ///< sliding window length (s)
  double variance_ratio{3.0};  ///< still when the mean normalised window variance is below this (> 1)
  double quiet_fraction{0.1};  ///< fraction of windows that seeds the noise level (0, 1)
  double edge_trim_s{0.25};    ///< trimmed off both ends of each still run (s, ≥ 0)
  double min_duration_s{1.0};  ///< shorter intervals (after trimming) are dropped (s, > 0)
};

/// One still interval of a recording, and its channel means.
struct StillInterval {
  int begin{0};  ///< first sample (index into the recording)
  int end{0};    ///< one past the last sample
  VecN mean;     ///< channel means over [begin, end) (the recording's units)
  /// Largest window statistic ρ of the windows inside the interval (dimensionless, < the
  /// threshold for a detected interval; 0 when the interval was not detected).
  double variance_ratio{0.0};
  int samples() const { return end - begin; }
};

struct StillDetection {
  std::vector<StillInterval> intervals;  ///< in time order, disjoint
  VecN noise_variance;                   ///< σ̂²_i per channel (the recording's units²)
  int window_samples{0};                 ///< w
  int window_step{0};                    ///< h
  int still_windows{0};                  ///< windows with ρ below the threshold
  int windows{0};                        ///< windows tested
};

/// Finds the still intervals of `samples` (channels × samples: row i is channel i, column t the
/// sample at time t/fs) at `sample_rate_Hz`. Throws std::invalid_argument for a bad option, a
/// non-finite sample (naming sample and channel) or a recording shorter than two windows.
StillDetection detect_still_intervals(const Eigen::Ref<const Eigen::MatrixXd>& samples, double sample_rate_Hz,
                                      const StillDetectorOptions& options = {});

/// Channel means of `samples` over [begin, end), for intervals found by other means.
StillInterval still_interval(const Eigen::Ref<const Eigen::MatrixXd>& samples, int begin, int end);

// ---------------------------------------------------------------------------------------------
// The model in its gauge-fixed parametrisation

/// The table-free model of a block, in the reduced (gauge-fixed) parametrisation above. The fit
/// uses it; it is public so that its Jacobians can be checked numerically and a design's
/// Cramér–Rao bound computed at given parameters.
///
/// Channel parameters θ (p = 4n − 3 of them), channel by channel in channel order:
///   gauge channel 0: (k, b)          a = k·n0
///   gauge channel 1: (α, β, b)       a = α·e1 + β·e2, e1 = n0 of that channel, e2 the unit
///                                    vector of the plane ⊥ e1, on channel 0's side
///   other channels:  (a_x, a_y, a_z, b)
/// Units: k, α, β, a in counts per m/s²; b in counts.
class TableFreeModel {
 public:
  /// Throws std::invalid_argument if gravity_mps2 is not positive and finite.
  explicit TableFreeModel(const Block& nominal, double gravity_mps2 = kGravity);

  int channel_count() const { return static_cast<int>(n0_.size()); }
  /// p = 4n − 3.
  int parameter_count() const { return parameter_count_; }
  /// The two channels that fix the gauge (0, and 1 unless channel 1 is parallel to channel 0).
  const std::array<int, 2>& gauge_channels() const { return gauge_; }
  double gravity_mps2() const { return g_; }
  /// First index of channel i's parameters in θ, and how many it has (2, 3 or 4).
  int offset(int channel) const { return offset_[static_cast<std::size_t>(channel)]; }
  int count(int channel) const;

  /// The proper rotation Q that brings scaled axes A (rows a_i, any frame) into the gauge:
  /// Q·a_0 ∥ +n0_0 and Q·a_1 in the plane (n0_0, n0_1) on n0_1's side of n0_0 (0 and 1 meaning
  /// the gauge channels). Apply it to the
  /// rows of A and to the specific forces (f → Q f). Throws std::invalid_argument when a_0 or a_1
  /// is zero or they are parallel.
  Mat3 gauge_rotation(const MatN3& A) const;
  /// θ from A (rows a_i = k_i·n_i, counts per m/s²) and b (counts). A must be in the gauge
  /// (the out-of-gauge components are dropped).
  Eigen::VectorXd pack(const MatN3& A, const VecN& b) const;
  /// A and b from θ.
  void unpack(const Eigen::VectorXd& theta, MatN3& A, VecN& b) const;
  /// Π (4n × p): the full parameters φ = (a_0, b_0, a_1, b_1, …) as the linear function Π·θ of
  /// the reduced ones (unpack, as a matrix). Jacobians in φ become Jacobians in θ by ·Π.
  Eigen::MatrixXd full_from_reduced() const;

  /// Channel means predicted for one interval of direction u (unit, block axes): g·A·u + b.
  VecN predict(const Eigen::VectorXd& theta, const Vec3& u_inB) const;
  /// ∂predict/∂θ (n × p) and ∂predict/∂δ (n × 2) at δ = 0, δ the tangent update of u
  /// (retract(u, δ)).
  void jacobian(const Eigen::VectorXd& theta, const Vec3& u_inB, Eigen::MatrixXd& d_theta,
                Eigen::Matrix<double, Eigen::Dynamic, 2>& d_direction) const;
  /// The same from A = unpack(θ): ∂/∂θ depends on u only, ∂/∂δ = g·A·T_u.
  void jacobian_from_axes(const MatN3& A, const Vec3& u_inB, Eigen::MatrixXd& d_theta,
                          Eigen::Matrix<double, Eigen::Dynamic, 2>& d_direction) const;

  /// Orthonormal tangent pair (columns) ⊥ u used by retract(), a fixed function of u.
  static Mat<3, 2> tangent_basis(const Vec3& u);
  /// (u + T·δ)/|u + T·δ|, T = tangent_basis(u).
  static Vec3 retract(const Vec3& u, const Vec<2>& delta);

  /// Channel i's reported parameters (k, b, tilt_u, tilt_w), in ChannelParameter order, from θ
  /// (tilts about tilt_basis(n0_i), rad), and optionally their Jacobian ∂/∂θ (4 × p).
  /// Throws std::invalid_argument if the axis is 90° or more from nominal (tilts undefined).
  Vec<4> channel_parameters(const Eigen::VectorXd& theta, int channel, Eigen::MatrixXd* jacobian = nullptr) const;

 private:
  std::vector<Vec3> n0_;
  std::vector<int> offset_;
  std::array<int, 2> gauge_{0, 1};
  Vec3 e1_{Vec3::Zero()};  ///< in-plane basis of gauge channel 1
  Vec3 e2_{Vec3::Zero()};
  Mat3 gauge_frame_{Mat3::Identity()};  ///< columns x = n0_0, y, z of the nominal gauge frame
  int parameter_count_{0};
  double g_{kGravity};
};

// ---------------------------------------------------------------------------------------------
// The fit

struct TableFreeOptions {
  /// Initial guess. Nominal scale (counts per m/s²) and bias (counts) per channel, refined by a
  /// few alternations of per-interval directions and per-channel fits. With 9 or more intervals
  /// the fit also makes a linear solution from the data alone (an ellipsoid fit to the whitened
  /// means, projected on their 3-D subspace, turned to align with the nominal axes) and starts
  /// from whichever of the two has the lower χ² (so a wrong nominal scale or a channel wired
  /// reversed does not mislead it). Both empty: the linear solution only (≥ 9 intervals).
  VecN nominal_scale_counts_per_mps2;
  VecN nominal_bias_counts;
  /// Magnitude of the specific force at rest: the local gravity (m/s²). It scales every k.
  double gravity_mps2{kGravity};
  int max_iterations{100};  ///< accepted plus rejected Levenberg–Marquardt steps
  /// Converged when a step changes χ² by less than this (dimensionless: χ² is in units of the
  /// noise, so 1e-9 moves the parameters by ~3e-5 of their standard errors).
  double chi2_tolerance{1e-9};
  /// Refuse when the smallest over the largest eigenvalue of the centred scatter of the means,
  /// in their 3-D principal subspace, is below this: the orientations lie near one plane (all
  /// within ~10° of it for 0.02; ≈ 1 for orientations spread over the sphere). Each channel's
  /// means are scaled by 1/its nominal scale (or, without one, by 1/its noise SD), so that this
  /// is the directions' own spread up to the block's geometry (isotropic for the presets).
  double min_direction_spread{0.02};
  /// Residual outlier threshold and misfit inflation, as in CalibrationFitOptions.
  double outlier_z{3.29};
  bool inflate_on_misfit{true};
};

struct TableFreeFit {
  /// Per channel k, b, axis, tilts, se, cov (4×4), residuals (counts, standardised) per interval,
  /// residual RMS and outliers (interval indices); positions = intervals. The rules of
  /// calibration.hpp hold with these changes: χ² and dof are the joint fit's (rule 5's χ² is the
  /// whitened χ² minimised here; dof = n·m − (4n − 3) − 2m); a standardised residual is
  /// r_ij/√(Var r_ij), Var r_j = D R D/N_j − J_j·Cov·J_jᵀ (the joint leverage); outliers are
  /// flagged but not removed (drop a disturbed interval and fit again); se and cov carry
  /// se_inflation and noise_dof_factor (rules 5 and 6).
  CalibrationFit calibration;
  /// Estimated specific force of each interval, in the gauge frame (m/s², |f| = g).
  std::vector<Vec3> f_inB;
  /// Its covariance ((m/s²)², rank 2: tangent to the sphere), inflation included.
  std::vector<Mat3> f_cov;
  /// Covariance of all channels' (k, b, tilt_u, tilt_w), channel-major (4n × 4n), inflated.
  Eigen::MatrixXd parameter_covariance;
  std::array<int, 2> gauge_channels{0, 1};
  int iterations{0};        ///< accepted steps
  bool converged{false};    ///< χ² settled within chi2_tolerance before max_iterations
  double initial_chi2{0.0};  ///< χ² of the initial guess
};

/// Fits every channel of `nominal` to the still intervals' means (each interval's samples()
/// weighs its mean). Throws CalibrationPlanError when there are too few intervals (channel −1,
/// kScale), they lie near one plane (channel −1, kBias), or the Fisher information is singular
/// (naming the channel and parameter); std::invalid_argument for inconsistent input.
TableFreeFit fit_table_free(const Block& nominal, const std::vector<StillInterval>& intervals,
                            const NoiseModel& noise, const TableFreeOptions& options = {});

/// Fewest intervals the fit accepts for n channels: the smallest m with n·m > 4n − 3 + 2m
/// (at least one degree of freedom left for χ²). 10 for a triad, 5 for 8 channels.
int table_free_minimum_intervals(int channels);

/// The proper rotation taking scaled axes A (rows a_i, counts per m/s²) into the fit's gauge for
/// `nominal` (TableFreeModel::gauge_rotation): apply it to a truth's axes and specific forces
/// before comparing them with a fit.
Mat3 table_free_gauge_rotation(const Block& nominal, const MatN3& A);

// ---------------------------------------------------------------------------------------------
// imu_tk's parametrisation of a triad

/// imu_tk's accelerometer model f = T·K·(y − b) with T = [[1, −mis_yz, mis_zy], [0, 1, −mis_zx],
/// [0, 0, 1]] and K = diag(scale).
struct ImuTkTriad {
  Vec3 scale_mps2_per_count{Vec3::Ones()};  ///< (s_x, s_y, s_z) (m/s² per count)
  double mis_yz{0.0};                       ///< (rad, small-angle)
  double mis_zy{0.0};
  double mis_zx{0.0};
  Vec3 bias_counts{Vec3::Zero()};           ///< (b_x, b_y, b_z) (counts)
};

/// imu_tk's 9 parameters of a 3-channel fit (channels 0, 1, 2 = x, y, z), from the R factor of
/// A⁻¹ (gauge-invariant). Throws std::invalid_argument unless the fit has 3 channels with
/// independent axes.
ImuTkTriad to_imu_tk(const CalibrationFit& fit);

}  // namespace redlab::estimators
