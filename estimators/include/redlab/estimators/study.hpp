#pragma once
/// The Monte Carlo study: the method's simulated comparison of the six estimators and the fault
/// detector (section 5 of the brief), as pure computation.
///
/// A study is a base case (block, truth, noise, sensor errors, rate, run length) and a one-
/// parameter sweep. For every sweep point it simulates `runs` seeded runs, feeds every sample to
/// an EstimatorBank (the six estimators and FDI, as the live pipeline does), and reduces the
/// errors into statistics per estimator and block axis.
///
/// Per sample k (time t_k = k·dt):
///   truth      f_k = constant + Σ harmonics(t_k) + Σ shaped random(t_k) + piecewise(t_k) + w_k,
///              w_{k+1} = w_k + L_D·z (a random walk whose step covariance is D; w_0 = 0);
///   readings   y_k = N_true·f_k + b_true + L_R·v_k (+ an injected fault from its onset on),
///              v_k independent standard normal or uniform on [−√3, √3] (unit variance), so
///              Cov(y_k | f_k) = R exactly for either distribution;
///   estimates  the bank's six estimates of f_k from y_k, with the NOMINAL geometry N and the
///              true R; error e_k = f̂_k − f_k.
/// N_true and b_true are the sensor errors of one physical unit (scale factor, misalignment,
/// bias), drawn once per sweep point from the study seed, so every run sees the same unit and
/// its model error shows up as a bias, as it did on the thesis's rigs. The neural net is
/// trained on readings of that unit at known inputs, as a net trained on calibration data is;
/// the linear estimators use the nominal N. With no sensor errors the unit is the nominal one.
///
/// Statistics (per point, estimator and axis) are ensemble statistics over the runs, taken at
/// every time step after `warmup_samples` and averaged over the steps, as a Monte Carlo study of
/// a time-varying truth needs:
///   bias        the mean error (over runs and steps);
///   variance    the error variance across runs at a step, pooled over the steps: the random
///               part of the error, what noise (and a random input) cause;
///   systematic  √(mean over steps of the ensemble-mean error²), with its expected noise part
///               (variance/runs) removed: the error every run repeats, such as a unit's model
///               error along a table profile or a filter's lag behind a deterministic input;
///   rms         the total, √(mean error²) over all samples.
/// So a lag behind a sinusoid, which is the same in every run, is systematic and not variance.
/// The bias's standard error comes from the spread of the run means (runs are independent;
/// samples within a run are not); the variance's and the ratios' standard errors, approximately,
/// from the spread of the per-run variances. Ratios are to least squares at the same point.
/// Needs at least 2 runs.
/// For every harmonic input the estimate's response on its axis is fitted as c + p·sin + q·cos
/// at the harmonic's frequency: gain = |p + iq| / amplitude, lag = phase delay / ω (s); their
/// standard errors come from the spread of the same fit made run by run.
/// For every step of a held piecewise input inside the counted samples, the response time is
/// read off the ensemble-mean estimate on the step's axis (step_response_time() below).
/// Variants (EstimatorVariant) are further estimators run beside the bank on the same readings
/// and working mask, reduced into the same statistics: a Kalman filter with a D of its own, or
/// ML weighted by R's diagonal only. They do not feed the bank or the detector.
/// Every estimator also keeps its per-run mean square error, so that two estimators can be
/// compared run by run (their errors share the noise of every run).
///
/// Determinism: run r of point j draws only from seeds derived from (seed, j, r); runs are
/// reduced in run order. The numbers are therefore the same for any thread count and any
/// ParallelFor, and on every platform (redlab/estimators/random.hpp makes the same promise).
/// This library has no threads: the caller passes a ParallelFor (rig::thread_parallel_for runs
/// it on a pool).

#include <array>
#include <cstdint>
#include <functional>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/estimators/shaping_filter.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// How the unit-variance measurement noise is drawn before R's Cholesky factor correlates it.
enum class NoiseDistribution { kNormal, kUniform };

/// A sinusoid on one block axis: amplitude·sin(2π·frequency·t + phase).
struct HarmonicInput {
  int axis{0};                  ///< 0, 1, 2: x, y, z of the block
  double amplitude_mps2{0.0};   ///< (m/s²)
  double frequency_hz{1.0};     ///< (Hz), > 0
  double phase_rad{0.0};        ///< (rad)
};

/// A random process on one block axis: white noise through a shaping filter synthesised from
/// `psd` (one-sided, (m/s²)²/Hz; the named targets of shaping_filter.hpp give theirs with
/// rational()), discretised at the study's sample period, started in its stationary distribution.
struct RandomInput {
  int axis{0};
  RationalPsd psd;
};

/// A piecewise input: values at given times, held (steps) or linearly interpolated (ramps and
/// table motion); before the first time the first value holds, after the last the last.
struct PiecewiseInput {
  std::vector<double> t_s;      ///< strictly increasing (s)
  std::vector<Vec3> f_inB;      ///< one value per time (m/s²)
  bool linear{false};           ///< false: hold each value until the next time
};

/// The true specific force, the sum of its parts (m/s², block axes).
struct StudyInput {
  Vec3 constant_inB{0.0, 0.0, kGravity};
  std::vector<HarmonicInput> harmonics;
  std::vector<RandomInput> random;
  std::optional<PiecewiseInput> piecewise;
};

/// Errors of the simulated physical unit (drawn once per point; zero means the nominal unit).
struct SensorErrors {
  double scale_rms{0.0};              ///< relative scale-factor error per channel (1)
  double misalignment_rms_rad{0.0};   ///< tilt of each sensing axis, per tangent direction (rad)
  double bias_rms_mps2{0.0};          ///< constant bias per channel (m/s²)
};

/// A fault injected on every run: a bias step on every channel of one sensor from `onset_s`.
struct StudyFault {
  int sensor{0};                      ///< block sensor index
  double step_sigma{10.0};            ///< step size in units of each channel's noise σ
  double onset_s{1.0};                ///< (s)
};

/// The channel noise covariance R, built for whatever block the point has:
///   σ_i² = σ²·s^(i/(n−1) − 1/2) (channel order; geometric mean σ², max/min = s),
///   R_ij = ρ·σ_iσ_j (i ≠ j), then, if r_norm is set, R scaled to that spectral norm.
/// An explicit R replaces all of that (and then fixes the channel count).
struct ChannelNoiseSpec {
  double sigma_mps2{0.01};            ///< per-channel standard deviation σ (m/s²)
  double diag_spread{1.0};            ///< s ≥ 1 (1)
  double correlation{0.0};            ///< ρ, −1/(n−1) < ρ < 1 (1)
  std::optional<double> r_norm_m2ps4; ///< ‖R‖₂ after scaling ((m/s²)²)
  std::optional<MatNN> R_m2ps4;       ///< explicit R ((m/s²)²)
};

/// R of `spec` for n channels. Throws std::invalid_argument naming the field when it is out of
/// range or R is not positive definite (an explicit R of the wrong size included).
MatNN channel_covariance(const ChannelNoiseSpec& spec, int channel_count);

/// What an estimator variant is.
enum class VariantKind {
  kKalman,      ///< the Kalman filter (8)-(9) with a process noise D of its own
  kDiagonalMl,  ///< ML (6) that weights the channels by R's diagonal only: W = diag(R)⁻¹
};

/// An estimator run beside the bank on the same readings and the same working mask (after the
/// detector's exclusions), reduced into the same statistics as the bank's six. The Kalman
/// variant is the bank's filter (same model, same start) with `kalman_D` in place of the
/// study's; the diagonal ML variant is what "ML" was in practice when only the channels'
/// variances were measured: weighted least squares with weights 1/R_ii, whose error covariance
/// under the true R is (NᵀWN)⁻¹NᵀWRWN(NᵀWN)⁻¹, W = diag(R)⁻¹.
struct EstimatorVariant {
  VariantKind kind{VariantKind::kKalman};
  /// Id in tables and plots, e.g. "kalman(d=1e-06)" (default_variant_name()); unique in the
  /// study and none of the bank's names.
  std::string name;
  Mat3 kalman_D = Mat3::Zero();  ///< kKalman: D ((m/s²)² per step), positive semidefinite
  bool kalman_closure{false};    ///< kKalman: the input closure (9)
};

/// "kalman(d=1e-06)" for D = d·I ("kalman(D)" for another D, "+closure" when on);
/// "max-likelihood(diagonal)".
std::string default_variant_name(const EstimatorVariant& v);

/// One fully specified point of a study.
struct StudyCase {
  Block block;
  std::vector<int> failed_sensors;    ///< removed from the start (their channels read nothing)
  ChannelNoiseSpec noise_spec;        ///< the true channel noise, also what ML, Bayes, KF use
  NoiseDistribution noise{NoiseDistribution::kNormal};
  Mat3 D = Mat3::Zero();              ///< process-noise step covariance of the truth ((m/s²)²)
  /// The Kalman filter's own D ((m/s²)² per step); absent: the truth's D, floored at
  /// kMinKalmanProcessNoise_m2ps4 so that a constant truth still leaves the filter a gain.
  std::optional<Mat3> kalman_D;
  bool kalman_closure{false};
  StudyInput input;
  SensorErrors sensor_errors;
  std::optional<StudyFault> fault;
  double rate_hz{100.0};              ///< sample rate (Hz)
  int samples_per_run{1000};
  int warmup_samples{100};            ///< not counted in the statistics
  FdiOptions fdi{};
  /// The detector's isolations exclude sensors from the estimators (BankOptions::fdi_excludes).
  bool fdi_excludes{true};
  BankNetTraining net_training{};
  /// Estimators run beside the bank (none by default).
  std::vector<EstimatorVariant> variants;

  explicit StudyCase(Block b) : block(std::move(b)) {}
};

/// Smallest Kalman process noise the study gives the filter by default ((m/s²)² per step).
inline constexpr double kMinKalmanProcessNoise_m2ps4 = 1e-8;

/// The D the bank's Kalman filter runs with in case `c`: kalman_D, or the truth's D floored at
/// kMinKalmanProcessNoise_m2ps4·I ((m/s²)² per step).
Mat3 bank_kalman_D(const StudyCase& c);

/// What a sweep varies.
enum class SweepParameter {
  kNone,            ///< one point, the base case
  kRDiagSpread,     ///< max/min ratio s of R's diagonal, geometric around the base variance
  kRNorm,           ///< R scaled to this spectral norm ((m/s²)²)
  kCorrelation,     ///< correlation ρ between every pair of channels
  kDNorm,           ///< D = value·I ((m/s²)² per step), also the Kalman filter's unless set
  kInputFrequency,  ///< frequency of every harmonic input (Hz)
  kBlock,           ///< a list of blocks
  kFailedSensors,   ///< a list of failed-sensor sets
};

/// Stable name of a parameter ("r-diag-spread", "r-norm", "correlation", "d-norm",
/// "input-frequency", "block", "failed-sensors", "none").
std::string_view to_string(SweepParameter p);
/// The parameter with that name, or nullopt.
std::optional<SweepParameter> sweep_parameter_from_string(std::string_view name);
/// Axis label with units for plots and tables, e.g. "spread of diag R (max/min)".
std::string_view axis_label(SweepParameter p);

/// The sweep: numbers for the numeric parameters; blocks or failed sets for the list ones.
struct Sweep {
  SweepParameter parameter{SweepParameter::kNone};
  std::vector<double> values;
  std::vector<Block> blocks;
  std::vector<std::vector<int>> failed_sets;
  int point_count() const;
};

struct StudyDefinition {
  std::string name;         ///< short id, e.g. "ml-vs-ls"
  std::string title;        ///< one line for the report
  std::string description;  ///< what it shows, a paragraph
  StudyCase base;
  Sweep sweep;
  int runs{20};
  std::uint64_t seed{1};
  /// Which of the brief's conclusions the report checks against these numbers (claim ids,
  /// see study_claims.hpp).
  std::vector<std::string> claims;
};

/// Throws std::invalid_argument naming the field and the value (study "name": field = value)
/// when the definition cannot run: sizes, ranges, a failed set that leaves the block
/// unobservable, a fault on a failed sensor, sweep values out of range, a variant without a
/// name or with a name already taken, a variant's D that is not positive semidefinite, and so on.
void validate(const StudyDefinition& study);

/// The case of sweep point `index` (the base case with the parameter applied).
StudyCase point_case(const StudyDefinition& study, int index);
/// The x value of sweep point `index` (its index for list sweeps) and its label (the value as
/// text, the block's name, or the failed sensors' names, "none" for an empty set).
double point_x(const StudyDefinition& study, int index);
std::string point_label(const StudyDefinition& study, int index);

/// Error statistics of one estimator on one block axis (m/s², (m/s²)²).
struct AxisStats {
  double bias_mps2{0.0};
  double bias_se_mps2{0.0};   ///< standard error of bias_mps2, from the run means
  double variance_m2ps4{0.0};
  double variance_se_m2ps4{0.0};  ///< standard error of variance_m2ps4, from the runs' variances
  double systematic_rms_mps2{0.0};  ///< the error every run repeats (m/s²), see above
  double rms_mps2{0.0};       ///< √(mean error²) over all counted samples
};

/// Fitted response to one harmonic input, on its axis.
struct HarmonicResponse {
  int axis{0};
  double frequency_hz{0.0};
  double gain{0.0};           ///< estimate amplitude / true amplitude (1)
  double lag_s{0.0};          ///< phase delay / ω (s); positive: the estimate lags
  /// Standard errors of gain and lag_s, from the spread of the run-by-run fits (NaN when a
  /// figure is a closed form, or with one run).
  double gain_se{std::numeric_limits<double>::quiet_NaN()};
  double lag_se_s{std::numeric_limits<double>::quiet_NaN()};
};

/// Response to one step of a held piecewise input, on the axis whose value jumps most.
struct StepResponse {
  int axis{0};
  double t_step_s{0.0};       ///< time of the step (s)
  double step_mps2{0.0};      ///< the jump on `axis` (m/s²)
  /// Time from the first sample that carries the new value until the estimate is within 10 %
  /// of the step of it (step_response_time(); s). NaN: not within 10 % before the next step or
  /// the end of the run.
  double response_time_s{0.0};
  /// Its standard error (s): the ensemble mean's noise at the crossing over the slope there.
  double response_time_se_s{std::numeric_limits<double>::quiet_NaN()};
};

/// The remaining fraction of a step below which a response counts as settled (1).
inline constexpr double kStepSettledFraction = 0.1;

/// The response-time rule shared by the runs and the closed form. `remaining[j]` is the part of
/// the step still missing at the j-th sample carrying the new value (1 before the step, 0 when
/// the estimate has it all): the time is 0 if remaining[0] ≤ kStepSettledFraction, otherwise
/// (j − 1 + (remaining[j−1] − 0.1)/(remaining[j−1] − remaining[j]))·dt_s for the first j with
/// remaining[j] ≤ 0.1 (linear interpolation between samples); NaN if there is none. For the
/// scalar filter x̂ₖ = x̂ₖ₋₁ + k(yₖ − x̂ₖ₋₁), remaining[j] = (1 − k)^(j+1). Sets `crossing` to
/// that j (−1 if none) when given.
double step_response_time(std::span<const double> remaining, double dt_s, int* crossing = nullptr);

struct EstimatorStats {
  std::string name;                         ///< Estimator::name(), or the variant's name
  std::array<AxisStats, 3> axis{};
  double mean_variance_m2ps4{0.0};          ///< mean over the three axes
  double bias_norm_mps2{0.0};               ///< ‖bias‖ over the axes
  double systematic_rms_mps2{0.0};          ///< √(Σ over axes of systematic²) (m/s²)
  double variance_ratio_to_ls{0.0};         ///< mean_variance / least squares' (1)
  /// Standard error of variance_ratio_to_ls, from the spread of the per-run ratios (1).
  double variance_ratio_se{0.0};
  double bias_ratio_to_ls{0.0};             ///< bias_norm / least squares' (1; ∞ if LS's is 0)
  std::vector<HarmonicResponse> harmonics;  ///< one per harmonic input
  std::vector<StepResponse> steps;          ///< one per counted step of a held piecewise input
  /// Mean square error, mean over the axes of variance + systematic² ((m/s²)²): the random and
  /// the repeated part of the error together.
  double mse_m2ps4{0.0};
  /// Per run r, the mean over the axes of that run's mean square error ((m/s²)²), in run order:
  /// for comparing two estimators run by run (paired_ratio() in study_claims.cpp).
  std::vector<double> run_mse_m2ps4;
  std::int64_t samples{0};                  ///< counted samples with a valid estimate
  std::int64_t invalid_samples{0};          ///< counted samples without one (not observable…)
};

/// The closed-form steady state of the bank's Kalman filter at a point (study_theory.hpp), for
/// the nominal unit on the point's starting mask: what the runs' lag, gain and step response
/// should come out as once the gain has settled. Absent with the input closure on, or when the
/// filter's D is not positive definite (no steady state to speak of).
struct KalmanPrediction {
  /// Diagonal of K·M_w at steady state (1): per axis the scalar gain k when the axes decouple
  /// (NᵀR⁻¹N and D diagonal, as for n4-octa with R = σ²I and D = d·I).
  Vec3 steady_gain = Vec3::Zero();
  /// Low-frequency lag per axis, (1 − k)/k·dt for a decoupled axis (s): the time by which the
  /// filter trails a slow input (−d arg H/dω at ω = 0 in general).
  Vec3 low_frequency_lag_s = Vec3::Zero();
  std::vector<HarmonicResponse> harmonics;  ///< one per harmonic input, as in EstimatorStats
  std::vector<StepResponse> steps;          ///< one per counted step, as in EstimatorStats
};

/// The detector over all runs of a point.
struct FdiStats {
  std::int64_t samples{0};
  std::int64_t alarms{0};                 ///< alarms raised (monitoring → alarm transitions)
  std::int64_t false_alarms{0};           ///< raised before a fault's onset (or with no fault)
  std::int64_t runs_with_isolation{0};
  std::int64_t correct_isolations{0};     ///< runs whose first isolation was the faulty sensor
  std::int64_t false_isolations{0};       ///< runs that isolated a healthy sensor first
  double mean_isolation_delay_s{0.0};     ///< mean onset-to-isolation time of correct isolations
  /// false_alarms per counted sample before onset (1).
  double false_alarm_rate{0.0};
};

struct StudyPoint {
  double x{0.0};
  std::string label;
  /// The point's noise and process noise, for the claims that need them.
  double diag_spread{1.0};
  double correlation{0.0};
  double r_norm_m2ps4{0.0};    ///< ‖R‖₂ of the point's R ((m/s²)²)
  double d_norm_m2ps4{0.0};    ///< ‖D‖₂ of the truth ((m/s²)² per step)
  double kalman_d_norm_m2ps4{0.0};  ///< ‖D‖₂ the bank's Kalman filter runs with
  std::array<EstimatorStats, kBankEstimatorCount> estimators{};
  std::vector<EstimatorStats> variants;  ///< one per StudyCase::variants entry, in its order
  std::optional<KalmanPrediction> kalman_prediction;
  FdiStats fdi{};
};

struct StudyResult {
  std::string name;
  SweepParameter parameter{SweepParameter::kNone};
  int runs{0};
  std::uint64_t seed{0};
  std::int64_t sample_updates{0};  ///< samples through the bank, all points and runs
  std::vector<EstimatorVariant> variants;  ///< the study's variants (StudyPoint::variants)
  std::vector<StudyPoint> points;
};

/// Runs task(i) for every i in [0, count), each exactly once, in any order and on any threads,
/// and returns when all have returned. Tasks do not throw (they catch and record).
using ParallelFor = std::function<void(int count, const std::function<void(int)>& task)>;
/// The ParallelFor of this library: i = 0, 1, … on the calling thread.
void serial_for(int count, const std::function<void(int)>& task);

/// Runs the study. Throws std::invalid_argument (validate()) before any run, or
/// std::runtime_error naming the point and run if a run failed (e.g. the net would not train).
StudyResult run_study(const StudyDefinition& study, const ParallelFor& parallel_for = serial_for);

}  // namespace redlab::estimators
