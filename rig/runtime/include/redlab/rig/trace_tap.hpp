#pragma once
/// A compact trace of every processed set, for the window's live charts: at 2 kHz the views'
/// 30 Hz snapshots would alias, so the charts take each set's results from a TraceTap (the same
/// bounded lock-free queue as the raw sets' SampleTap, sample_tap.hpp) and decimate them
/// themselves. Session::open_trace_tap() opens one; the Session's processing-thread hook fills it.
///
/// Promises: as a SampleTap (never slows acquisition; a full tap counts dropped(); in order).
/// A point is filled from the set's PipelineSnapshot and the table's truth at that set's host
/// time (Session::truth_at, lock-free): on a live bench that truth is usually not known yet when
/// the set is processed (the poll after it has not arrived: up to one poll period, 50 ms), so
/// truth_known is often false; a consumer that wants the truth asks Session::truth_at(host_time_ns)
/// again a little later. Played back, the polls up to the set are fed before it and the truth is
/// known at once.
///
/// Threads: as SampleTap. TracePoint is trivially copyable and fixed size (about 400 bytes).

#include <array>
#include <cstddef>
#include <cstdint>

#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sample_tap.hpp"
#include "redlab/rig/table_link.hpp"

namespace redlab::rig {

/// One processed set's results, as the charts draw them.
struct TracePoint {
  /// Sets processed by this Session up to and including this one (1 for the first): consecutive
  /// in a tap unless it dropped some.
  std::uint64_t number{0};
  std::uint32_t seq{0};           ///< the board's sequence number of the set
  std::int64_t host_time_ns{0};   ///< the set's host receive time, CLOCK_MONOTONIC (ns)
  double t_s{0.0};                ///< the same on the session clock (s)
  /// Each estimator's specific force in block axes (m/s²), in BankEstimator order; meaningful
  /// where valid(e).
  std::array<std::array<double, 3>, estimators::kBankEstimatorCount> f_inB{};
  std::uint8_t valid_bits{0};     ///< bit slot(e): estimator e was valid on this set
  bool truth_known{false};        ///< the table's truth at host_time_ns was known when processed
  bool truth_at_rest{false};      ///< …and the table was at rest
  std::array<double, 3> truth_f_inB{};  ///< the specific force the table says (m/s²), when known
  double statistic{0.0};          ///< parity statistic ‖p‖² (0 when blind)
  double threshold{0.0};          ///< its instantaneous threshold (+inf when blind)
  bool instant_alarm{false};      ///< statistic > threshold on this set
  bool in_alarm{false};           ///< the detector is in alarm or confirmed after this set
  int isolated_sensor{-1};        ///< sensor isolated on this set (block index), else −1
  std::array<double, kMaxChannels> y_mps2{};  ///< calibrated readings (m/s²), channel_count valid
  int channel_count{0};
  estimators::ChannelMask mask{}; ///< working channels after this set

  [[nodiscard]] bool valid(estimators::BankEstimator e) const noexcept {
    return ((valid_bits >> estimators::slot(e)) & 1U) != 0U;
  }
};

/// The point of processed set `s` (the `number`th), at session time `t_s`, with `truth` (the
/// table's truth at its host time). Allocation-free.
TracePoint make_trace_point(const PipelineSnapshot& s, std::uint64_t number, double t_s,
                            const TableTruth& truth) noexcept;

/// 4 s of points at 2 kHz (3.3 MB): a window drawing at 30 Hz takes about 70 per frame.
using TraceTap = Tap<TracePoint, 8'192>;
using TraceTaps = Taps<TraceTap>;

extern template class Tap<TracePoint, 8'192>;
extern template class Taps<TraceTap>;

}  // namespace redlab::rig
