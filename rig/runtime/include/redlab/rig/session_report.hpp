#pragma once
/// The statistics of a recorded session against the table's truth: what `redlab report FILE
/// --out DIR` writes up (app/docs/report.md). The file is replayed as recorded and as fast as
/// possible through the same Session and pipeline (SessionReplay, run_replay), so the estimates
/// are bit for bit the live ones; every processed set is reduced as it goes by, on the pipeline's
/// processing thread (SessionConfig::on_processed), into fixed, preallocated accumulators, so a
/// one-hour session costs no more memory than a one-minute one.
///
/// Truth and positions. The truth is the table's, as the live run statistics take it
/// (TableTrack::truth_at over the recorded polls, the same mounting and table offsets): a set has
/// a truth when the table was at rest on both sides of it, f_true_inB the specific force a
/// resting block measures at the polled attitude. A position is a maximal span of consecutive
/// poll intervals at rest (found before the replay, by asking a TableTrack fed with the polls
/// about the middle of each interval): the table at rest at one attitude, from the first poll of
/// the span to its last. A table that moves, or a link gap, ends a position; coming back to the
/// same attitude later is another position.
///
/// Statistics per position, estimator and block axis, of the error e = f̂ − f_true (m/s²):
///   bias      the mean error over the position's sets with a valid estimate;
///   variance  the sample variance of the error about that mean;
///   SEs       from kReportBatches batches of equal duration, as the study takes them from its
///             runs (study.hpp): the bias's from the spread of the batch means, the variance's
///             from the spread of the batch variances (running_moments.hpp, the study's own
///             reductions). Successive sets are correlated (the sensors' output filters, the
///             Kalman filter's memory), so the spread of single sets would understate the SE;
///             a batch lasts a twentieth of the position, long against those correlation times
///             for positions of a second or more. A filter whose memory is not short against a
///             batch (a Kalman filter with a small D on a short position) gets an SE that is
///             too small; NaN when fewer than two batches hold two sets.
///
/// The fault detector is counted per position too (ReportFdiStats), as the study counts it per
/// point: the sets it tested, the alarms raised, the instantaneous alarms and the isolations.
///
/// The time series for plots are downsampled into kReportPlotBins bins of equal duration over
/// the recording: per bin the mean estimate of each estimator and the mean truth (when known),
/// the rms error norm over the bin's sets at rest, and the parity statistic's largest value (so
/// that a one-set alarm is never averaged away), its mean, and the largest threshold in force.
///
/// Set-up code: allocates, throws SessionFileError for a file that is not a readable session
/// (SessionFileReader) and std::runtime_error when the replay cannot start. The reduction on the
/// processing thread allocates nothing, locks nothing, and never throws.

#include <array>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_replay.hpp"
#include "redlab/rig/table_kinematics.hpp"

namespace redlab::rig {

/// Batches a position is split into for the standard errors (see the header comment).
inline constexpr int kReportBatches = 20;
/// Bins of the downsampled time series.
inline constexpr std::size_t kReportPlotBins = 1000;

/// One estimator's error on one block axis at one position.
struct ReportAxisStats {
  double bias_mps2{0.0};          ///< mean error (m/s²)
  double bias_se_mps2{0.0};       ///< its standard error, from the batch means (m/s²); NaN: too few
  double variance_m2ps4{0.0};     ///< error variance ((m/s²)²); NaN with fewer than two sets
  double variance_se_m2ps4{0.0};  ///< its standard error, from the batch variances ((m/s²)²)
};

/// One estimator at one position.
struct ReportEstimatorStats {
  std::string_view name;                ///< kBankEstimatorNames
  std::array<ReportAxisStats, 3> axis{};  ///< x, y, z of the block
  std::uint64_t sets{0};                ///< sets with a valid estimate
  std::uint64_t invalid_sets{0};        ///< sets of the position without one (not observable, not ready)
  double rms_mps2{0.0};                 ///< √(mean ‖e‖²) over those sets (m/s²)
  int batches{0};                       ///< batches with two sets or more: the SEs' sample size
  /// Per batch, the mean over the three axes of the batch's error variance ((m/s²)²); NaN for a
  /// batch of fewer than two sets. Two estimators' errors share each batch's noise, so their
  /// ratio batch by batch has a far smaller spread than the ratio of two independent figures:
  /// what a ratio's standard error is taken from (rig/session_study.hpp), as the study takes it
  /// from its runs.
  std::array<double, kReportBatches> batch_variance_m2ps4{};
};

/// The fault detector at one position (its sets with a parity space, FdiResult::input_ok).
struct ReportFdiStats {
  std::uint64_t samples{0};         ///< sets of the position the detector tested
  std::uint64_t alarms{0};          ///< alarms raised there (monitoring → alarm, confirmed or isolated)
  std::uint64_t instant_alarms{0};  ///< sets with ‖p‖² above the threshold
  std::uint64_t isolations{0};      ///< sensors isolated there
  double threshold_max{0.0};        ///< largest χ² threshold in force (1); 0 when none was tested
  /// The working channels on the position's first set (after it); all channels before any
  /// isolation.
  estimators::ChannelMask working_at_start{};
};

/// One table position (see the header comment).
struct ReportPosition {
  int number{0};                 ///< 1, 2, … in time order
  double start_s{0.0};           ///< session time of its first poll (s)
  double end_s{0.0};             ///< of its last poll (s)
  TableAngles actual{};          ///< the polled attitude (rad)
  /// The attitude the table was commanded to (its target in the recorded table state nearest
  /// the position's middle, rad); none when the file holds no table state with a status there.
  std::optional<TableAngles> commanded;
  Vec3 f_true_inB{Vec3::Zero()};  ///< the truth at the middle of the position (m/s²)
  std::uint64_t sets{0};          ///< sets with a truth at this position
  std::array<ReportEstimatorStats, estimators::kBankEstimatorCount> estimators{};
  ReportFdiStats fdi{};
};

/// The downsampled time series (one entry per non-empty bin, in time order).
struct ReportTrace {
  double bin_s{0.0};                 ///< bin duration (s)
  std::vector<double> t_s;           ///< session time of the bin's middle (s)
  std::vector<std::uint32_t> sets;   ///< sets in the bin
  /// Mean estimate per estimator (m/s²); NaN where the estimator had no valid estimate in the bin.
  std::array<std::vector<Vec3>, estimators::kBankEstimatorCount> estimate_inB;
  std::vector<Vec3> truth_inB;       ///< mean truth (m/s²), at rest or moving; NaN where unknown
  /// Rms of ‖f̂ − f_true‖ over the bin's sets at rest (m/s²); NaN where none was at rest.
  std::array<std::vector<double>, estimators::kBankEstimatorCount> error_rms_mps2;
  std::vector<double> parity_max;    ///< largest ‖p‖² in the bin ((m/s²)²-normalised, 1); NaN when blind
  std::vector<double> parity_mean;   ///< mean ‖p‖² over the bin's sets with a parity space
  std::vector<double> threshold;     ///< largest χ² threshold in force in the bin; NaN when blind
};

/// Losses of the live link between two rows of the recorded link statistics.
struct ReportLinkLoss {
  double from_s{0.0};  ///< session time of the row before (s)
  double to_s{0.0};    ///< of the row that counted them (s)
  LinkStats delta{};   ///< the counters' increase between the two rows
  std::uint64_t recorder_dropped{0};  ///< sets the recorder's tap dropped (holes in the file)
};

/// Everything `redlab report` writes up.
struct SessionReport {
  std::filesystem::path file;
  SessionMetadata metadata;
  std::vector<SessionCalibration> calibrations;
  SessionCounts counts{};
  SetSpan span{};
  bool closed{false};
  double duration_s{0.0};                  ///< recorded seconds of sets (first to last host time)
  std::vector<std::string> caveats;        ///< SessionReplay::caveats(): why a replay may not be exact
  std::vector<std::string> notes;          ///< SessionReplay::notes()
  /// SessionReplay::changes(): the what-if the statistics were made with, one line per change;
  /// empty when the file was replayed as recorded.
  std::vector<std::string> changes;
  std::vector<std::string> sensor_names;   ///< the block's sensors, by index ("S1", …)
  /// The pipeline the file was replayed with (as recorded, or the what-if's): its block's axes,
  /// the channel noise R the estimators were given ((m/s²)²), the detector's options and the
  /// nominal sample period (s). What a closed-form error covariance of the replay needs.
  std::vector<Vec3> axes_inB;
  MatNN noise_R_m2ps4;
  estimators::FdiOptions fdi_options{};
  double sample_period_s{0.0};

  ReplayRun run;                           ///< the replay's statistics, FDI events and link
  std::vector<ReportPosition> positions;
  std::uint64_t sets_at_rest{0};           ///< sets with a truth (table at rest)
  std::uint64_t sets_moving{0};            ///< sets whose truth is known but the table was not at rest
  std::uint64_t sets_without_truth{0};     ///< sets whose truth is not known (no poll, a link gap)
  /// The detector on the sets in no position (the table moving, no truth): what ReportFdiStats
  /// counts at a position (working_at_start unset).
  ReportFdiStats fdi_outside_positions{};
  ReportTrace trace;

  /// The recorded FDI events of the live session (they equal run.fdi_events when the replay
  /// is exact).
  std::vector<FdiEvent> recorded_fdi_events;
  /// Component, table and recorder events: link faults, recoveries, sets the recorder dropped.
  std::vector<RecordedEvent> link_events;
  std::vector<RecordedLinkStats> link_stats;   ///< the live link's counters over time, as recorded
  std::vector<ReportLinkLoss> link_losses;     ///< the rows of link_stats whose loss counters rose
  /// The live link's counters at the end of the recording (its last link_stats row).
  std::optional<RecordedLinkStats> link_final;
};

/// Replays `file` as recorded, as fast as possible, and reduces it (see the header comment).
/// `keep_going` is called about every 20 ms while the replay runs (return false to stop early:
/// run.finished is then false and the statistics cover the sets replayed so far). Throws
/// SessionFileError for a file that is not a readable session, std::runtime_error when the
/// replay cannot start.
SessionReport make_session_report(const std::filesystem::path& file, const std::function<bool()>& keep_going = {});

/// The same with a what-if (ReplayOptions: --cal, --p-fa, --block; the pacing is ignored, the
/// replay runs as fast as possible): the statistics, the positions and the truth's mounting come
/// from the what-if's pipeline, and `changes` lists it. Throws ReplayError naming the option for
/// a what-if that cannot be made, as SessionReplay does.
SessionReport make_session_report(const std::filesystem::path& file, const ReplayOptions& options,
                                  const std::function<bool()>& keep_going = {});

/// The positions of a track of table polls (in time order) as make_session_report() finds them:
/// spans of consecutive poll intervals at rest, with the attitude and the truth of TableTrack
/// (mounting `R_BtoT`, `offsets`). Only number, start_s, end_s, actual and f_true_inB are set;
/// `zero_ns` is the recording's session_clock_zero_ns.
std::vector<ReportPosition> table_positions(const std::vector<TablePoll>& polls, const Mat3& R_BtoT,
                                            const estimators::TableOffsets& offsets, std::int64_t zero_ns);

}  // namespace redlab::rig
