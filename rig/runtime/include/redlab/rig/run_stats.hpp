#pragma once
/// What a Session accumulates from every sample set on the pipeline's processing thread: each
/// estimator's error against the table's truth, the parity statistic, and the fault detector's
/// alarms (counted) and events (fault confirmed, sensor isolated, blind).
///
/// Truth at the sample's time: a sample's errors are taken once the table has been polled after
/// it, with the attitude interpolated to the sample's host time and counted only when the table
/// was at rest on both sides (TableTrack::truth_at). Until then the sample waits in a
/// preallocated queue (kPendingCapacity sets, 2 s at 2 kHz); a sample whose truth never comes
/// (the table link is down) leaves the queue uncounted, as samples_without_truth.
///
/// Threads: record() and finish() belong to the processing thread; they never allocate, lock or
/// throw. Consumers read the counters with latest() (a never-torn copy, SnapshotChannel, refreshed
/// every kPublishEvery sets: 4 ms at 2 kHz) and take
/// the events with next_event() (one consumer: the Session's control thread).

#include <array>
#include <cstdint>
#include <vector>

#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/estimators/fdi.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/snapshot_channel.hpp"
#include "redlab/rig/table_link.hpp"

namespace redlab::rig {

/// One event of the fault detector, at the host time of the sample set that raised it.
struct FdiEvent {
  enum class Kind : std::uint8_t { kConfirmed, kIsolated, kBlind };
  Kind kind{Kind::kIsolated};
  std::int64_t time_ns{0};   ///< the sample set's host time (CLOCK_MONOTONIC)
  int sensor{-1};            ///< isolated sensor, or the candidate when confirmed (0-based), or −1
  int samples_in_alarm{0};   ///< samples from the alarm to this event
  double statistic{0.0};     ///< ‖p‖² on that sample
  double threshold{0.0};     ///< χ² threshold in force on that sample
  double glr_best{0.0};
  double glr_second{0.0};
  estimators::ChannelMask mask{};  ///< working channels after that sample
};
/// "confirmed", "isolated", "blind".
const char* to_string(FdiEvent::Kind kind) noexcept;

/// Error statistics of one estimator against the truth (m/s²).
struct ErrorStats {
  double sum_sq{0.0};
  std::uint64_t n{0};
  double max{0.0};
  void add(double e) noexcept {
    sum_sq += e * e;
    ++n;
    max = e > max ? e : max;
  }
  [[nodiscard]] double rms() const noexcept;
};

/// The counters, as consumers see them.
struct RunStatsView {
  std::array<ErrorStats, estimators::kBankEstimatorCount> error_all{};            ///< whole run
  std::array<ErrorStats, estimators::kBankEstimatorCount> error_since_isolation{};  ///< since the last isolation
  double statistic_sum{0.0};        ///< ‖p‖² over samples with a parity space and no open alarm
  std::uint64_t statistic_n{0};
  double statistic_max{0.0};        ///< over every sample with a parity space
  std::uint64_t instant_alarms{0};  ///< samples with ‖p‖² above the threshold
  double last_threshold{0.0};
  int last_dof{0};                  ///< parity dimension d of the last sample
  std::uint64_t samples{0};
  std::uint64_t samples_with_truth{0};     ///< samples whose errors were taken (table at rest)
  std::uint64_t samples_without_truth{0};  ///< samples whose truth never came (table link down)
  std::uint64_t alarms{0};          ///< alarms raised (monitoring → alarm)
  std::uint64_t alarms_cleared{0};  ///< alarms that cleared without an isolation
  std::uint64_t isolations{0};
  std::uint64_t events_dropped{0};  ///< FDI events the event queue had no room for
  [[nodiscard]] double mean_statistic() const noexcept {
    return statistic_n > 0 ? statistic_sum / static_cast<double>(statistic_n) : 0.0;
  }
};

class RunStats {
 public:
  static constexpr std::size_t kPendingCapacity = 4096;
  static constexpr std::size_t kEventCapacity = 1024;
  /// latest() is refreshed every this many sets (and by finish()).
  static constexpr std::uint64_t kPublishEvery = 8;

  /// `track`: the table's polled states (nullptr: no truth, errors are never taken).
  explicit RunStats(const TableTrack* track);

  /// Processing thread: one call per processed sample set.
  void record(const PipelineSnapshot& s) noexcept;
  /// Processing thread (or any thread once processing stopped): takes the errors of the samples
  /// whose truth is known by now, and counts the rest as without truth.
  void finish() noexcept;

  /// Control thread: the next FDI event, in order.
  bool next_event(FdiEvent& out) noexcept { return events_.try_pop(out); }
  /// Any thread: the newest counters.
  bool latest(RunStatsView& out) const noexcept { return view_.latest(out); }

 private:
  struct Pending {
    std::int64_t time_ns{0};
    std::uint64_t isolations{0};  ///< isolations before this sample's errors count
    std::array<Vec3, estimators::kBankEstimatorCount> f_inB{};
    std::array<bool, estimators::kBankEstimatorCount> valid{};
  };
  void resolve(bool all) noexcept;
  void push_event(const FdiEvent& e) noexcept;

  const TableTrack* track_;
  RunStatsView stats_{};
  std::vector<Pending> pending_;
  std::size_t pending_head_{0};
  std::size_t pending_size_{0};
  std::uint64_t resolved_isolations_{0};
  estimators::FdiState previous_{estimators::FdiState::kBlind};
  bool first_{true};
  SpscQueue<FdiEvent, kEventCapacity> events_;
  SnapshotChannel<RunStatsView> view_;
};

}  // namespace redlab::rig
