#pragma once
/// The calibration wizard: a headless state machine that calibrates the block on the tilt table
/// through a Session (session.hpp). The terminal (`redlab calibrate`) drives it now, the window
/// later; it is one more client of the Session: it moves the table with Session commands, reads
/// the table in the session's snapshots, and takes every raw sample set from a SampleTap
/// (sample_tap.hpp) with the table's state at that sample's time (Session::truth_at).
///
/// Before the table moves (check_calibration_plan): every position must be within the table's
/// limits, and the plan must separate every parameter of every channel (estimators::predict_plan,
/// which names the unobservable parameter and channel); the predicted standard error of each
/// parameter for the plan, its collection time and the expected noise is shown.
///
/// Each position:
///   1. kMoving: the table is commanded there; the wizard waits until the table reports itself
///      in position at that target (table_profile.hpp table_holds).
///   2. kSettling: the block is still once the signal says so, not after a fixed delay. Samples
///      are cut into windows of settle_window_s; a window is still when, on every channel, its
///      mean differs from the previous window's by less than settle_z standard deviations of
///      that difference, sqrt(2·R_ii·c_i/W), and its variance is below noise_limit·R_ii (R, c:
///      the expected noise). settle_windows still windows in a row, every sample of them with the
///      table at rest at the commanded angles, make the block settled.
///   3. kCollecting: T = the position's dwell; N = round(T·rate) consecutive sample sets are
///      kept, each one only if truth_at() says the table was at rest at the commanded angles
///      (kPositionTolerance_rad) at its time. A sample taken while the table moves is never
///      used; samples before the position's settling started are dropped, so two positions are
///      never mixed.
///   4. Checks, each with its reason shown, and a retry (back to 1) when one fails:
///      - the table left the position or its truth is missing (left position); a sequence gap
///        or a full tap (samples lost);
///      - a sample set with the saturated status bit, or counts at a rail: saturated;
///      - the collection is cut into B blocks (drift_blocks, fewer when a block would hold under
///        16 samples). A channel whose median block variance exceeds noise_limit × expected is
///        too noisy; one whose worst block does (or the χ²_ν point of drift_alpha over every
///        block and channel, ν = (N_b − 1)/c, when that is higher) was disturbed (a burst, a
///        knock, a step inside a block);
///      - a step or drift between blocks: with R_ii pooled within the blocks (each block's own
///        mean removed) and c_i estimated within them too when each holds at least 64 samples
///        (estimators::estimate_noise; the expected c_i for shorter blocks), the blocks' means
///        must agree: Σ_j N_j (m_j − m̄)² / (R_ii·c_i) below the χ²(B − 1) point of
///        drift_alpha / n (Bonferroni over the n channels): disturbed otherwise.
///      After max_retries retries the user is asked (kAsking): retry once more, skip the
///      position (only when the rest of the plan still calibrates every parameter), or abort.
///   5. The position's mean, its samples (channels × N, counts) and their count are kept.
/// At the end (kFitting): the noise model from every position's samples
/// (estimators::estimate_noise, one segment per position), the fit (estimators::fit_calibration)
/// and the calibration file (rig::calibration_from_fit) with its provenance.
///
/// Faults: a tilt table or sensor-board component in error, a table link that is down, a
/// latched e-stop or table fault, a table that lost its homing: the wizard pauses (kFaulted)
/// with a message saying what to do, drops what it was collecting, and resumes by itself
/// when the cause is gone (it homes the table again when it must). A simulated rig that fails
/// ends the run (kFailed): it is not restarted by itself.
///
/// Threads: start() runs the wizard on a thread of its own, which alone touches the tap, the
/// collected data and the state machine. Front ends read progress() (a SnapshotChannel copy:
/// never torn, never waits) and log_since(), and send pause(), resume(), abort() and answer()
/// (atomics); they may call them from any thread. result() is read once finished() is true.
/// Nothing here sleeps on the caller's thread.

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/noise.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/calibration_plan.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/snapshot_channel.hpp"

namespace redlab::rig {

/// What a calibration expects of the channels before it has data.
struct ExpectedChannels {
  /// R (counts²) and c of the channels, and the sample rate (Hz). dof = 0 (a nominal figure).
  estimators::NoiseModel noise;
  VecN scale_counts_per_mps2;  ///< nominal k (counts per m/s²)
  VecN bias_counts;            ///< nominal b (counts at 0 g)
};

/// From a session's configuration, before anything runs: its pipeline's conversion (k = 1/scale,
/// b = offset) and channel noise (R_ij/(scale_i·scale_j) in counts²), c = (1 + ρ)/(1 − ρ) from
/// the detector's noise correlation ρ (the first-order output filters' AR(1) coefficient), at
/// `rate_Hz` (> 0). Throws std::invalid_argument for a rate that is not positive.
ExpectedChannels expected_channels(const SessionConfig& config, double rate_Hz);

/// The check of a plan before the table moves.
struct PlanCheck {
  /// Positions outside the table's limits, one line each (plan_limit_problems()).
  std::vector<std::string> unreachable;
  /// Why the plan cannot separate a parameter (CalibrationPlanError's message), or empty.
  std::string unobservable;
  int channel{-1};  ///< the channel it names (−1: none)
  estimators::ChannelParameter parameter{estimators::kScale};
  /// The predicted standard errors (Cramér–Rao bound) when the plan is observable.
  std::optional<estimators::PlanPrediction> prediction;
  /// The collection time per position the prediction used (s): the mean of the dwells.
  double seconds_each{0.0};
  int samples_each{0};  ///< round(seconds_each · rate)

  [[nodiscard]] bool ok() const noexcept { return unreachable.empty() && unobservable.empty(); }
  /// Every problem, one line each ("" when ok()).
  [[nodiscard]] std::string refusal() const;
};

/// Checks `plan` for `block` against `limits` (nullopt: not known yet, no reachability check) and
/// predicts its standard errors with the expected noise. With `table_offsets`, the plan must also
/// separate the table's offsets (estimators::check_table_offsets, through plan.R_WtoB), and the
/// prediction is the joint one with their standard errors. Never throws for a bad plan (the check
/// says what is wrong); throws std::invalid_argument for inconsistent sizes.
PlanCheck check_calibration_plan(const CalibrationPlan& plan, const estimators::Block& block,
                                 const ExpectedChannels& expected, const std::optional<TableLimits>& limits,
                                 bool quadratic = false, bool table_offsets = false);

/// A plan the wizard refuses; what() is PlanCheck::refusal().
class CalibrationRefusedError : public std::runtime_error {
 public:
  explicit CalibrationRefusedError(PlanCheck check)
      : std::runtime_error(check.refusal()), check_(std::move(check)) {}
  [[nodiscard]] const PlanCheck& check() const noexcept { return check_; }

 private:
  PlanCheck check_;
};

struct CalibrationWizardOptions {
  /// Retries of a position before the user is asked.
  int max_retries{2};
  /// Settling test: window length (s; at least 8 samples), still windows in a row, and the bound
  /// on a window-to-window change of a channel's mean, in standard deviations of that change.
  double settle_window_s{0.25};
  int settle_windows{2};
  double settle_z{4.5};
  /// Longest wait for the block to settle in position before the position is retried (s).
  double settle_timeout_s{20.0};
  /// Longest wait for the table to be in position, beyond the travel at the move's speed (s).
  double move_margin_s{15.0};
  /// A channel whose variance exceeds this × the expected R_ii is too noisy (the settling test
  /// uses it too). 3: a 1.7 × larger rms, beyond the unit-to-unit spread of the output filter.
  double noise_limit{3.0};
  /// False-alarm probability per position of the step/drift test, and its number of blocks
  /// (fewer when a block would hold under 16 samples; at least 2).
  double drift_alpha{1e-4};
  int drift_blocks{10};
  /// Speed of the table's moves to positions that give none of their own (rad/s); nullopt: the
  /// table link's default speed.
  std::optional<double> speed_rad_s;
  /// Per channel, the counts at or beyond which the output sits at a rail (min, max); empty: only
  /// the saturated status bit is checked.
  std::vector<std::pair<std::int32_t, std::int32_t>> rail_counts;
  /// What the calibration expects of the channels; nullopt: expected_channels(session config).
  std::optional<ExpectedChannels> expected;
  /// The table's limits besides the device's own (the rig file's); the device's published
  /// limits are applied once the table is connected.
  std::optional<TableLimits> limits;
  estimators::CalibrationFitOptions fit{};
  /// Provenance: the rig's name (default: the session's table rig name).
  std::string rig_name;
};

enum class WizardState : std::uint8_t {
  kReady,       ///< constructed, plan checked, not started
  kStarting,    ///< waiting for the table to be connected and homed, and measuring the rate
  kMoving,      ///< the table was commanded to the position; waiting until it is there
  kSettling,    ///< in position; waiting until the signal says the block is still
  kCollecting,  ///< collecting the position's samples
  kAsking,      ///< a position failed max_retries retries: waiting for answer()
  kPaused,      ///< paused by the user
  kFaulted,     ///< the table or the link faulted: waits until it is back, then resumes
  kFitting,     ///< every position done: noise model, fit, file
  kDone,        ///< result() is ready
  kAborted,     ///< aborted by the user: no result
  kFailed,      ///< could not finish: progress().message says why
};
/// "ready", "starting", "moving", …
const char* to_string(WizardState state) noexcept;

/// Why a position was retried.
enum class PositionProblem : std::uint8_t {
  kNone,
  kMoveRefused,   ///< the table refused or failed the move, or did not get there in time
  kNotSettling,   ///< the block did not settle within settle_timeout_s
  kLeftPosition,  ///< the table moved, or its truth was missing, while collecting
  kSamplesLost,   ///< a sequence gap or a full tap while collecting
  kSaturated,     ///< a saturated sample set, or counts at a rail
  kNoisy,         ///< a channel's variance above noise_limit × expected
  kDisturbed,     ///< a step or drift between the blocks of the collection
};
/// "move refused", "not settling", "left position", "samples lost", "saturated", "too noisy",
/// "disturbed".
const char* to_string(PositionProblem problem) noexcept;

enum class WizardDecision : std::uint8_t { kRetry, kSkip, kAbort };

/// What a front end shows, at one instant.
struct WizardProgress {
  WizardState state{WizardState::kReady};
  int position{0};          ///< 0-based current position (== positions when all are done)
  int positions{0};
  std::string label;        ///< the current position's name
  TableAngles target{};     ///< its table angles (rad)
  int attempt{1};           ///< 1-based attempt at the current position
  double collected_s{0.0};  ///< collected at the current position (s)
  double collect_s{0.0};    ///< to collect there (s)
  double time_left_s{0.0};  ///< estimate for the rest of the plan (s)
  double fraction{0.0};     ///< 0 … 1 of the plan's estimated time
  int done{0};              ///< positions accepted
  int skipped{0};           ///< positions skipped
  int retries{0};           ///< retries so far, all positions
  PositionProblem last_problem{PositionProblem::kNone};
  std::string message;      ///< what it is doing, or why it waits or failed
  /// kAsking: the question; skip_possible says whether skipping keeps the plan observable.
  std::string question;
  bool skip_possible{false};
  double rate_Hz{0.0};      ///< the sample rate in use (Hz)
  std::uint64_t log_entries{0};
};

/// One line of the wizard's log (retries with their reasons, faults, decisions, results).
struct WizardLogEntry {
  std::uint64_t seq{0};  ///< from 1
  double t_s{0.0};       ///< session clock
  int position{-1};      ///< 0-based, −1 when about no position
  PositionProblem problem{PositionProblem::kNone};
  std::string text;
};

/// One accepted position.
struct PositionRecord {
  int index{0};            ///< in the plan
  std::string label;
  TableAngles angles{};    ///< commanded (rad)
  TableAngles measured{};  ///< mean of the truth's angles over the samples used (rad): what the encoders read
  Vec3 f_inB{Vec3::Zero()};  ///< mean of the truth's specific force over the samples used (m/s²)
  VecN mean;               ///< counts
  Eigen::MatrixXd samples;  ///< channels × N (counts), in time order
  int attempts{1};
  double first_host_s{0.0};  ///< session time of the first and last sample used (s)
  double last_host_s{0.0};
};

struct CalibrationResult {
  std::vector<PositionRecord> positions;  ///< accepted, in the order visited
  std::vector<int> skipped;               ///< plan indices skipped by the user
  estimators::NoiseEstimate noise;        ///< from all positions' samples
  estimators::CalibrationFit fit;
  CalibrationFile file;
};

class CalibrationWizard {
 public:
  /// Checks the plan against the limits known now (options.limits, if any; the table's published
  /// ones are checked once it is connected) and predicts it with the expected noise. Throws CalibrationRefusedError when the plan is refused, and
  /// std::invalid_argument for options that cannot work (e.g. fewer than 16 samples per position).
  CalibrationWizard(Session& session, CalibrationPlan plan, CalibrationWizardOptions options = {});
  /// Aborts a run still going and joins its thread.
  ~CalibrationWizard();
  CalibrationWizard(const CalibrationWizard&) = delete;
  CalibrationWizard& operator=(const CalibrationWizard&) = delete;

  /// The check made at construction (predicted standard errors, collection time, noise).
  [[nodiscard]] const PlanCheck& check() const noexcept { return check_; }
  [[nodiscard]] const CalibrationPlan& plan() const noexcept { return plan_; }
  [[nodiscard]] const ExpectedChannels& expected() const noexcept { return expected_; }

  /// Starts the wizard's thread (the session must be started). Once only.
  void start();
  void pause() noexcept { pause_.store(true, std::memory_order_release); }
  void resume() noexcept { pause_.store(false, std::memory_order_release); }
  void abort() noexcept { abort_.store(true, std::memory_order_release); }
  /// The answer to the question of kAsking (ignored in other states).
  void answer(WizardDecision decision) noexcept;

  /// The newest progress (any thread).
  [[nodiscard]] WizardProgress progress() const;
  /// Appends the log entries with seq > after; returns the newest seq.
  std::uint64_t log_since(std::uint64_t after, std::vector<WizardLogEntry>& out) const;
  /// True once the wizard is done, aborted or failed (its thread has nothing more to do).
  [[nodiscard]] bool finished() const noexcept { return finished_.load(std::memory_order_acquire); }
  /// Waits for the thread to end (after finished() or abort()).
  void join();
  /// The result, once finished() in kDone; null otherwise.
  [[nodiscard]] const CalibrationResult* result() const noexcept;

 private:
  struct Machine;
  void run() noexcept;

  Session& session_;
  CalibrationPlan plan_;
  CalibrationWizardOptions options_;
  ExpectedChannels expected_;
  PlanCheck check_;

  std::atomic<bool> pause_{false};
  std::atomic<bool> abort_{false};
  std::atomic<int> decision_{-1};  ///< WizardDecision, −1 for none
  std::atomic<bool> finished_{false};
  std::atomic<bool> started_{false};

  SnapshotChannel<WizardProgress> progress_;
  mutable std::mutex log_mutex_;
  std::vector<WizardLogEntry> log_;
  std::unique_ptr<CalibrationResult> result_;  ///< written by the thread before finished_
  std::thread thread_;
};

}  // namespace redlab::rig
