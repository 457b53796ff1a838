#pragma once
/// Parity-space fault detection, isolation and exclusion (FDI) for a redundant block.
///
/// Per sample the detector projects the readings onto the whitened parity space of the working
/// channels (see parity.hpp), p = T·y_w ~ N(0, I_d) without a fault, d = working − 3, and runs
/// two detection tests:
///   - instantaneous: ‖p‖² > χ²_d threshold at the per-sample false-alarm probability p_fa.
///     Without a fault this fires in exactly a fraction p_fa of the samples.
///   - CUSUM, for slow drifts: for every working channel c, two one-sided CUSUMs of
///     x_c = u_cᵀ·p (u_c the unit fault direction of c; x_c ~ N(0,1) without a fault),
///     g⁺ = max(0, g⁺ + x_c − κ), g⁻ = max(0, g⁻ − x_c − κ), alarm when max g > h. The threshold
///     h is set from Siegmund's approximation of the in-control average run length so that the
///     union over all 2·n_w CUSUMs raises at most `cusum_rate` alarms per fault-free sample; all
///     CUSUMs restart after a CUSUM alarm. This is the only addition to the fault-free alarm
///     rate beyond p_fa (one tenth of it with the default options).
///
/// Isolation is a generalised likelihood ratio over fault sensor s and onset time θ: with
/// S = Σ p_i over a window of samples ending now, less the window's largest sample (by ‖p‖²),
/// L the number of samples left, and B_s an orthonormal basis of the sensor's signature
/// subspace, G(s, θ) = ‖B_sᵀ·S‖² / L (at most χ² with rank(B_s) degrees of freedom without a
/// fault). Dropping the largest sample makes one outlier — the sample that raised a false
/// alarm, or a one-sample glitch of any size — unable to isolate anything. Windows are every
/// suffix of the last `window` samples plus, once the alarm has lasted longer than that, all
/// samples from the alarm sample on. Let G₁ (sensor s₁) be the largest G and G₂ the largest over the
/// other sensors. Sensor s₁ is isolated when G₁ ≥ χ²_{rank} threshold at `p_isolate` and
/// G₁ − G₂ ≥ `isolation_margin`; it is then excluded (all its channels), the parity space is
/// rebuilt for the reduced mask in place, and detection re-arms with fresh CUSUMs.
///
/// State machine (FdiState):
///   kMonitoring  no open alarm. Reports the test statistics. → kAlarm when either test fires.
///   kAlarm       a test fired; evidence is being collected every sample. Reports the current
///                best candidate sensor and G₁, G₂. → kIsolated when the isolation rule holds
///                (only in FdiMode::kDetectAndIsolate); → kMonitoring when the mean evidence
///                since the alarm, ‖Σp‖²/m over its samples but the largest, falls under the
///                χ²_d threshold at `p_clear` while neither test fires; → kConfirmed after `confirm_samples`
///                samples in alarm.
///   kConfirmed   as kAlarm (same exits), but the fault has persisted: the block has a fault the
///                detector cannot (or cannot yet) attribute; always the case in kDetectOnly.
///   kIsolated    reported for exactly the sample on which a sensor was isolated and excluded;
///                the result's mask is already the reduced one. The detector is back in
///                kMonitoring (or kBlind) for the next sample.
///   kBlind       the working channels leave no parity space (d = 0 or not observable): nothing
///                can be detected. Left only through set_mask().
///
/// Changing p_fa while running (set_false_alarm_probability): the operator's knob for the whole
/// fault-free alarm rate. The CUSUM rate keeps its ratio to p_fa (cusum_rate/p_fa as
/// constructed), so the detector still raises at most p_fa·(1 + cusum_rate/p_fa) fault-free
/// alarms per sample; every threshold is what a detector constructed with those options has, and
/// detection restarts as after reset().
///
/// Real-time rules: update() never allocates and never throws, including on the sample that
/// excludes a sensor (all storage is fixed-capacity). set_false_alarm_probability() never
/// allocates unless it throws (a refused value). The constructor, set_mask() and capability() may
/// allocate or throw. One thread at a time.
/// Units: readings in m/s², R in (m/s²)²; every statistic is dimensionless (noise sigma units).

#include <array>
#include <span>
#include <string_view>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/parity.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {

/// Longest onset window the isolation searches.
inline constexpr int kMaxFdiWindow = 32;

struct FdiOptions {
  /// Per-sample false-alarm probability of the instantaneous χ² test.
  double p_fa = 1e-3;
  /// CUSUM reference value κ (sigma units of a channel's parity component); tuned for shifts of
  /// about 2κ.
  double cusum_drift = 0.5;
  /// Upper bound on fault-free CUSUM alarms per sample (union over all channel CUSUMs).
  double cusum_rate = 1e-4;
  /// Onset search window (samples), 2..kMaxFdiWindow.
  int window = 16;
  /// Per-hypothesis false-isolation probability that sets the isolation evidence threshold.
  double p_isolate = 1e-7;
  /// Required lead of the best sensor's GLR over the runner-up (χ² units).
  double isolation_margin = 8.0;
  /// Alarm clears when the evidence since the alarm is under the χ²_d threshold at this tail
  /// probability.
  double p_clear = 0.05;
  /// Samples in alarm after which an unattributed fault is reported as kConfirmed.
  int confirm_samples = 20;
  /// Correlation ρ of each channel's noise between successive samples, 0 ≤ ρ < 1, under a
  /// first-order (AR(1)) model: e^(−Δt/τ) for a sensor whose output filter has time constant τ
  /// sampled every Δt. The CUSUMs, the isolation GLR and the alarm-clearing test sum the parity
  /// vector over many samples; with correlated noise such a sum has (1 + ρ)/(1 − ρ) times the
  /// variance of a sum of independent samples, so all three are scaled by that factor (the
  /// CUSUM increments by its square root). The instantaneous χ² test needs no correction.
  /// 0 (default): independent samples.
  double noise_correlation = 0.0;
};

enum class FdiState {
  kMonitoring,
  kAlarm,
  kConfirmed,
  kIsolated,
  kBlind,
};

/// Text for a state, for logs and dashboards.
std::string_view to_string(FdiState s);
/// Text for a mode.
std::string_view to_string(FdiMode m);

/// What one update found.
struct FdiResult {
  FdiState state{FdiState::kBlind};
  /// ‖p‖² this sample (0 when blind).
  double statistic{0.0};
  /// Instantaneous test threshold χ²_d(1 − p_fa) (+inf when blind).
  double threshold{0.0};
  /// The per-sample false-alarm probability p_fa that threshold is for (options().p_fa).
  double p_fa{0.0};
  /// statistic > threshold on this sample.
  bool instant_alarm{false};
  /// Largest channel CUSUM this sample (before any restart), and its threshold h.
  double cusum{0.0};
  double cusum_threshold{0.0};
  /// cusum > cusum_threshold on this sample.
  bool cusum_alarm{false};
  /// While in alarm: best candidate sensor (block index) and the GLRs G₁, G₂; else −1 and 0.
  int candidate_sensor{-1};
  double glr_best{0.0};
  double glr_second{0.0};
  /// Samples since the alarm was raised (0 when monitoring).
  int samples_in_alarm{0};
  /// Block index of the sensor isolated and excluded on this sample, else −1.
  int isolated_sensor{-1};
  /// Working channels after this sample.
  ChannelMask mask{};
  /// Capability of the geometry after this sample.
  FdiMode mode{FdiMode::kNone};
  /// False if the reading vector was too short or had a non-finite working entry; the sample
  /// was then ignored (nothing else in the result is updated but state, mask and mode).
  bool input_ok{true};
};

class FaultDetector {
 public:
  /// Detector for `block` with channel noise covariance R (full n×n, (m/s²)²), starting with the
  /// `working` channels (default: all). Throws std::invalid_argument naming the bad option or
  /// the R problem (see ParitySpace).
  FaultDetector(const Block& block, const MatNN& R, const FdiOptions& options = {});
  FaultDetector(const Block& block, const MatNN& R, const FdiOptions& options, ChannelMask working);

  /// Replaces the working mask (e.g. an operator re-enables a sensor), rebuilds the parity
  /// space and re-arms. Throws std::invalid_argument if the mask names channels the block does
  /// not have. Returns the new mode.
  FdiMode set_mask(ChannelMask working);
  /// Drops any open alarm and restarts the CUSUMs; keeps the mask.
  void reset();
  /// Makes `p_fa` the instantaneous test's per-sample false-alarm probability, e.g. an operator
  /// trading false alarms for detection delay while the bench runs. options().cusum_rate becomes
  /// p_fa times its ratio to p_fa at construction (one tenth with the default options): kept
  /// fixed instead, a small p_fa would leave the CUSUMs' alarms in charge of the fault-free rate
  /// and the knob would not do what it says. Every threshold is then the one a detector
  /// constructed with the new options has (chi2_threshold() exactly), and detection restarts as
  /// after reset(): an open alarm was raised under a rule no longer in force, and fresh CUSUMs
  /// make the fault-free rate the new one from the next sample on; a persisting fault raises the
  /// alarm again at once. The mask and excluded_sensors() are kept. Throws std::invalid_argument
  /// naming the value (detector unchanged) if p_fa or the resulting cusum_rate is outside (0, 1).
  /// Allocates only when it throws.
  void set_false_alarm_probability(double p_fa);

  /// Processes one sample: y holds every block channel's reading (m/s²); entries outside the
  /// working mask are ignored. Never allocates, never throws.
  FdiResult update(const VecN& y) noexcept;

  ChannelMask mask() const { return parity_.mask(); }
  FdiMode mode() const { return parity_.mode(); }
  FdiState state() const { return state_; }
  const ParitySpace& parity() const { return parity_; }
  const FdiOptions& options() const { return options_; }
  /// Sensors excluded by this detector since construction or the last set_mask(), in order.
  std::span<const int> excluded_sensors() const {
    return {excluded_.data(), static_cast<std::size_t>(excluded_count_)};
  }
  /// Capability of the current geometry for missed-detection probability p_md. Allocates.
  FdiCapability capability(double p_md) const { return parity_.capability(options_.p_fa, p_md); }
  /// Thresholds in force: instantaneous χ², CUSUM h, isolation for a 1- and a 2-dim signature.
  double chi2_threshold() const { return chi2_threshold_; }
  double cusum_threshold() const { return cusum_h_; }
  double isolation_threshold(int signature_rank) const {
    return isolation_threshold_[static_cast<std::size_t>(signature_rank)];
  }

 private:
  using Ring = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::ColMajor, kMaxChannels,
                             kMaxFdiWindow>;

  void configure() noexcept;
  void restart_detection() noexcept;
  /// Evaluates the GLR over the windows; fills best/second and returns the best sensor's slot
  /// among parity_.sensor(i), or −1.
  int evaluate_isolation(double& best, double& second) noexcept;
  void exclude(int sensor) noexcept;

  Block block_;
  MatNN R_;
  FdiOptions options_;
  ParitySpace parity_;
  FdiState state_{FdiState::kBlind};

  double chi2_threshold_{0.0};
  double clear_threshold_{0.0};
  double cusum_h_{0.0};
  double sum_variance_factor_{1.0};  ///< (1 + ρ)/(1 − ρ), variance of window sums over white
  double cusum_scale_{1.0};          ///< 1/√sum_variance_factor_
  double cusum_rate_per_p_fa_{0.1};  ///< options.cusum_rate / options.p_fa at construction
  std::array<double, 3> isolation_threshold_{};

  VecN p_;
  VecN x_;
  std::array<double, kMaxChannels> g_pos_{};
  std::array<double, kMaxChannels> g_neg_{};
  Ring ring_;
  int ring_head_{0};   ///< column of the newest entry
  int ring_count_{0};  ///< filled entries
  std::array<double, kMaxFdiWindow> ring_norm2_{};  ///< ‖p‖² of each ring entry
  /// Each ring entry projected onto every sensor's signature basis (signature_bases()ᵀ·p), so
  /// that the onset search sums projections instead of projecting every window's sum.
  Ring ring_q_;
  VecN q_sum_;
  VecN q_residual_;
  VecN since_alarm_;          ///< Σ p from the alarm sample on
  VecN since_alarm_largest_;  ///< the largest (by ‖p‖²) p since the alarm
  double since_alarm_largest_norm2_{-1.0};
  int samples_in_alarm_{0};
  VecN residual_sum_;
  Eigen::Matrix<double, Eigen::Dynamic, 1, Eigen::ColMajor, kMaxChannels, 1> projection_;

  std::array<int, kMaxChannels> excluded_{};
  int excluded_count_{0};
};

}  // namespace redlab::estimators
