#pragma once
/// A recorded session as a study: what `redlab study --session FILE` writes up with the Monte
/// Carlo study's own report (app/study/report.hpp, app/docs/study.md "On a recorded session"), so
/// that a study of simulated data and one of recorded data are the same kind of page. Each table
/// position of the recording (make_session_report(), session_report.hpp) is one point of the
/// study; the swept variable is the table's attitude. Nothing is computed a second way: the
/// numbers are the session report's, moved into estimators::StudyResult's shapes, and where a
/// study figure has no recorded counterpart that is said here and in the report.
///
/// Per position (point), estimator and block axis (m/s², (m/s²)²):
///   bias, bias SE,        the position's (ReportAxisStats): mean error over its sets, variance
///   variance, its SE      about it, SEs from its kReportBatches batches of equal duration. The
///                         batches take the place of the study's runs (StudyResult::runs is
///                         kReportBatches).
///   systematic            √max(0, bias² − bias SE²): the error the position repeats, with the
///                         noise's share of the mean taken off, as the study takes variance/runs
///                         off its ensemble means. One recording cannot tell a constant error from
///                         a slowly wandering one, so at a position this is the bias's size.
///   rms                   √(bias² + variance), as the study's.
///   mse                   mean over the axes of variance + systematic².
///   ratio to LS           mean variance over least squares' at the same position; its SE from
///                         the spread of the per-batch ratios (ReportEstimatorStats::
///                         batch_variance_m2ps4), as the study's from its per-run ratios.
///   samples, invalid      the position's sets with and without a valid estimate.
///   run_mse_m2ps4         empty: it serves the claims' run-by-run comparisons, which a
///                         recording does not make.
/// The fault detector per position (FdiStats): samples and alarms are the position's
/// (ReportFdiStats); runs_with_isolation is 1 when the detector isolated a sensor there. A
/// recording does not know which sensor, if any, was faulty, so false_alarms, correct_isolations
/// and false_isolations are 0, false_alarm_rate and mean_isolation_delay_s NaN, and
/// `fdi_truth_known` is false: the report leaves those cells empty and says why.
///
/// The closed forms of the recording's pipeline (its R and block, the position's working
/// channels at its start): least squares' error covariance G·R·Gᵀ, G = (NᵀN)⁻¹Nᵀ, and maximum
/// likelihood's (NᵀR⁻¹N)⁻¹ (least_squares.hpp). For a resting table these are what the measured
/// variances should come out as when R is the channels' true noise and successive sets are
/// independent.

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "redlab/estimators/study.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/session_report.hpp"

namespace redlab::rig {

/// The closed-form error covariances at one position (block axes, (m/s²)²).
struct SessionTheory {
  bool observable{false};        ///< the working channels span 3D (else the covariances are NaN)
  int working_channels{0};
  Mat3 ls_P_inB{Mat3::Zero()};   ///< least squares: G·R_w·Gᵀ
  Mat3 ml_P_inB{Mat3::Zero()};   ///< maximum likelihood: (N_wᵀR_w⁻¹N_w)⁻¹
};

/// A session report in the study's shapes (see the header comment).
struct SessionStudy {
  estimators::StudyResult result;     ///< one point per position, in time order
  std::vector<SessionTheory> theory;  ///< one per point
  /// False: the FDI figures that need to know the injected fault (false alarms, correct and false
  /// isolations, their delay) do not exist for this recording.
  bool fdi_truth_known{false};
};

/// The label of a position as a study point: "roll 40.0° pitch -10.0°" (the polled attitude).
std::string session_point_label(const ReportPosition& position);

/// The closed forms for `mask` of the report's pipeline (axes_inB, noise_R_m2ps4).
SessionTheory session_theory(const SessionReport& report, estimators::ChannelMask mask);

/// Moves `report`'s statistics into a study result (see the header comment). `name` becomes
/// StudyResult::name (e.g. the file's stem).
SessionStudy session_study(const SessionReport& report, const std::string& name);

}  // namespace redlab::rig
