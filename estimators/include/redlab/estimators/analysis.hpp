#pragma once
/// Configuration analysis of a redundant block: what the least-squares estimate is worth, and
/// what the parity test can still do, when some sensors have failed; how the balance of the three
/// components depends on turning the block about z; how the half-octahedron's trace depends on α;
/// and the probability that the block still works after some hours.
///
/// Noise model throughout: every channel has independent noise of the same variance D, so the
/// LS error covariance of the working channels w is P = (N_wᵀN_w)⁻¹·D. Every variance, trace and
/// eigenvalue here is therefore a pure number "in units of D"; the equalisation functional I is
/// in units of D². Sensors are 0-based indices into Block::sensors(); a failed sensor loses all of
/// its channels (both, for a dual-axis sensor).
///
/// Promise: a set of working channels that does not span three axes is reported as not observable
/// and carries no covariance at all (the optional fields are empty); no number is ever taken from
/// a singular matrix. Rank is decided from the singular values of N_w with a relative tolerance.
///
/// Functions are pure and deterministic; they allocate (results are vectors) and are meant for
/// set-up and study code, not for per-sample paths.

#include <optional>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators::analysis {

/// A singular value of N_w at or below this fraction of the largest one counts as zero.
inline constexpr double kDefaultRankTolerance = 1e-9;

/// LS error covariance of a set of working channels, in units of D.
struct Covariance {
  Mat3 P_D = Mat3::Zero();        ///< (N_wᵀN_w)⁻¹ (units of D)
  Vec3 variance_D = Vec3::Zero();  ///< diagonal of P_D: x, y, z component variances (D)
  double trace_D{0.0};             ///< trace of P_D, the vector variance (D)
  double max_eigenvalue_D{0.0};    ///< largest eigenvalue of P_D, worst direction (D)
};

/// What the working channels resolve.
struct LsAccuracy {
  int working_channels{0};
  int rank{0};               ///< numerical rank of N_w (0..3)
  bool observable{false};    ///< rank == 3
  std::optional<Covariance> covariance;  ///< present exactly when observable
};

/// Rank and LS covariance of the channels in `working`. `rank_tolerance` is relative to the
/// largest singular value of N_w. An empty mask gives rank 0.
LsAccuracy ls_accuracy(const Block& block, ChannelMask working,
                       double rank_tolerance = kDefaultRankTolerance);

/// Component-equalisation functional I = Σ_c (D̄ − D_c)², D̄ the mean of the three component
/// variances D_c (units of D²).
double equalisation_functional(const Vec3& variance_D);

struct AnalysisOptions {
  int max_failures{2};       ///< analyse every set of 0..max_failures failed sensors
  double p_fa{1e-3};         ///< false-alarm probability of the parity chi-square test
  double p_md{1e-2};         ///< missed-detection probability for the minimum detectable bias
  double rank_tolerance{kDefaultRankTolerance};
};

/// One set of failed sensors and what remains.
struct FailureCase {
  std::vector<int> failed_sensors;  ///< 0-based, ascending
  ChannelMask working;
  LsAccuracy accuracy;
  /// Working channels − 3 when observable, else −1.
  int parity_dim{-1};
  /// One further failure of any remaining sensor would move the parity vector.
  bool detectable{false};
  /// ... and its signature differs from every other remaining sensor's.
  bool isolable{false};
  /// Largest minimum detectable bias over the working channels, in units of one channel's
  /// noise sigma √D; present exactly when detectable.
  std::optional<double> worst_mdb_inSigma;
};

/// Closed interval of a quantity over several cases.
struct Range {
  double min{0.0};
  double max{0.0};
};

/// Figures over all cases with the same number of failed sensors. Ranges are taken over the
/// observable cases only and are empty when there is none.
struct FailureSummary {
  int failures{0};
  int cases{0};
  int observable_cases{0};
  int detectable_cases{0};
  int isolable_cases{0};
  std::optional<Range> component_variance_D;  ///< over all three components (D)
  std::optional<Range> x_variance_D;
  std::optional<Range> y_variance_D;
  std::optional<Range> z_variance_D;
  std::optional<Range> trace_D;
  std::optional<Range> max_eigenvalue_D;
};

struct FailureAnalysis {
  AnalysisOptions options;
  /// Every set of 0..max_failures failed sensors: by number of failures, then lexicographically.
  std::vector<FailureCase> cases;
  /// summary[k] covers the cases with k failed sensors, k = 0..max_failures.
  std::vector<FailureSummary> summary;
};

/// Evaluates one set of failed sensors (0-based indices, any order, no repeats).
/// Throws std::invalid_argument naming a sensor index out of range or repeated.
FailureCase analyze_failure_set(const Block& block, std::vector<int> failed_sensors,
                                const AnalysisOptions& options = {});

/// Every combination of up to options.max_failures failed sensors.
/// Throws std::invalid_argument if max_failures is outside 0..sensor_count or a probability is
/// outside (0, 1).
FailureAnalysis analyze_failures(const Block& block, const AnalysisOptions& options = {});

/// Inclusive limits of sweep steps (deg): a finer grid than kMinSweepStep_deg adds nothing to
/// a lab study and only costs time.
inline constexpr double kMinSweepStep_deg = 0.01;
inline constexpr double kMaxSweepStep_deg = 360.0;

/// One rotation of the block about z.
struct RotationPoint {
  double angle_deg{0.0};  ///< rotation of the block about +z, counter-clockwise seen from +z (deg)
  /// Component variances with the chosen sensor failed (D); empty if not observable.
  std::optional<Vec3> variance_D;
  /// I for the chosen failed sensor (D²); empty if not observable.
  std::optional<double> I_D2;
  /// Σ_j I_j over every single failed sensor j (D²); empty if some single failure leaves the
  /// block unobservable.
  std::optional<double> sum_I_D2;
};

struct RotationSweep {
  int failed_sensor{0};  ///< 0-based
  double step_deg{1.0};
  /// Angles k·step for k = 0, 1, ... while below 360° (the sweep is periodic).
  std::vector<RotationPoint> points;
  /// Smallest I over the points (D²) and the first angle that attains it within
  /// kOptimumTieTolerance; empty when no point is observable.
  std::optional<double> minimum_I_D2;
  std::optional<double> optimum_deg;
  /// Extremes of Σ_j I_j over the sweep (D²); empty when some point has no sum. Equal extremes
  /// mean the sum does not depend on the rotation.
  std::optional<Range> sum_I_D2;
};

/// Absolute tolerance, in the unit of the quantity minimised (D² for I, D for a trace), within
/// which a later point counts as a tie with the minimum. Sweeps report the FIRST point within
/// it, so that rounding does not move an optimum to a later, equivalent angle.
inline constexpr double kOptimumTieTolerance = 1e-12;

/// Turns the block about z over [0°, 360°) in steps of `step_deg` with sensor `failed_sensor`
/// (0-based) failed, using Block::rotated_about_z. Throws std::invalid_argument naming a sensor
/// out of range or a step outside [kMinSweepStep_deg, kMaxSweepStep_deg].
RotationSweep sweep_rotation(const Block& block, int failed_sensor, double step_deg,
                             double rank_tolerance = kDefaultRankTolerance);

/// Range of the α sweep (deg). Turning a sensor by 180° only flips its second axis, and α and
/// 180° − α are mirror images of each other, so [0°, 90°] covers every distinct geometry.
inline constexpr double kAlphaSweepEnd_deg = 90.0;

/// One turn angle of the half-octahedron's sensors.
struct AlphaPoint {
  double alpha_deg{0.0};
  /// Trace of the covariance with all sensors working (D); empty if not observable.
  std::optional<double> trace_D;
  /// Largest trace over the single sensor failures (D); empty if some single failure is
  /// not observable.
  std::optional<double> worst_single_failure_trace_D;
};

struct AlphaSweep {
  double step_deg{1.0};
  /// α = k·step for k = 0, 1, ... up to kAlphaSweepEnd_deg; the end point is always included.
  std::vector<AlphaPoint> points;
  /// Smallest all-working trace (D) and the first α that attains it within
  /// kOptimumTieTolerance; empty if no point is observable.
  std::optional<double> minimum_trace_D;
  std::optional<double> optimum_deg;
};

/// Builds the n4-octa preset at each α of [0°, 90°] (make_preset("n4-octa:α")) and evaluates it.
/// Throws std::invalid_argument for a step outside [kMinSweepStep_deg, kMaxSweepStep_deg].
AlphaSweep sweep_octa_alpha(double step_deg, double rank_tolerance = kDefaultRankTolerance);

/// What remains after a given number of sensor failures, counted over all such sets.
struct FailureCounts {
  int failures{0};
  long long subsets{0};      ///< C(sensors, failures)
  long long working{0};      ///< remaining channels have rank 3
  long long detectable{0};   ///< working, and one further failure would be detected
  long long isolable{0};     ///< ... and isolated
};

/// Probabilities at one time.
struct ReliabilityPoint {
  double t_h{0.0};        ///< time since all sensors were good (h)
  double p_works{0.0};    ///< the remaining channels have rank 3
  double p_detect{0.0};   ///< works, and one further failure would be detected
  double p_isolate{0.0};  ///< works, and one further failure would be detected and isolated
};

struct Reliability {
  double lambda_per_h{0.0};
  double hours{0.0};
  std::vector<FailureCounts> counts;     ///< counts[k] for k = 0..sensor_count
  std::vector<ReliabilityPoint> grid;    ///< t = hours·i/(grid_points−1), i = 0..grid_points−1
  ReliabilityPoint at_end;               ///< t = hours (equal to grid.back())
};

/// Default number of time points of the reliability grid, both ends included.
inline constexpr int kDefaultReliabilityGridPoints = 11;

/// Every sensor fails independently with constant rate λ (per hour), so it survives to t with
/// probability e^(−λt). Each of the 2^sensors sets of failed sensors is classified exactly (rank,
/// detect, isolate) and the probabilities are P = Σ_k count_k · e^(−λt(S−k)) · (1 − e^(−λt))^k.
/// Throws std::invalid_argument for λ < 0, hours ≤ 0, non-finite values, grid_points < 2, or a
/// probability outside (0, 1).
Reliability reliability(const Block& block, double lambda_per_h, double hours,
                        int grid_points = kDefaultReliabilityGridPoints,
                        const AnalysisOptions& options = {});

}  // namespace redlab::estimators::analysis
