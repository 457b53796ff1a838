// The trace tap (rig/trace_tap.hpp) on a Session of the in-process simulated rig at 2 kHz: every
// processed set reaches a tap opened before start() once, in order, with nothing skipped; its
// numbers, sequence numbers and times follow the sets; its values are the set's (estimates that
// agree with the table's truth, the readings of every channel); a closed tap is no longer fed.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/trace_tap.hpp"

namespace redlab::rig {
namespace {

using namespace std::chrono_literals;
namespace est = redlab::estimators;

SessionConfig trace_session(double rate_Hz) {
  SimBenchOptions o;
  o.rate_Hz = rate_Hz;
  o.seed = 11;
  return simulated_session_config(o);  // n4-octa, in process
}

TEST(TraceTap, GetsEverySetInOrderWithNoGapAndTheSetsOwnValues) {
  SessionConfig config = trace_session(2000.0);
  std::atomic<std::uint64_t> observed{0};
  config.on_processed = [&observed](const PipelineSnapshot&) { observed.fetch_add(1, std::memory_order_relaxed); };
  Session s(std::move(config));
  const std::shared_ptr<TraceTap> tap = s.open_trace_tap();  // before start: from the first set
  ASSERT_NE(tap, nullptr);
  ASSERT_TRUE(s.start().ok());

  std::vector<TracePoint> got;
  got.reserve(8000);
  TracePoint p;
  const auto end = std::chrono::steady_clock::now() + 2s;
  while (std::chrono::steady_clock::now() < end) {
    while (tap->pop(p)) got.push_back(p);
    std::this_thread::sleep_for(30ms);  // about a window's frame period
  }
  s.stop();
  while (tap->pop(p)) got.push_back(p);
  SessionSnapshot snap;
  s.snapshot(snap);

  // Every processed set was offered to the tap exactly once: taken or counted as dropped.
  EXPECT_EQ(tap->delivered() + tap->dropped(), observed.load());
  EXPECT_EQ(observed.load(), snap.link.sets_processed);
  EXPECT_EQ(tap->dropped(), 0U) << "a 30 ms poll cannot fill 4 s of room";
  ASSERT_EQ(got.size(), tap->delivered());
  ASSERT_GT(got.size(), 2000U);

  EXPECT_EQ(got.front().number, 1U);
  const double period_s = 1.0 / 2000.0;
  for (std::size_t i = 1; i < got.size(); ++i) {
    ASSERT_EQ(got[i].number, got[i - 1].number + 1) << "a gap or a repeat at point " << i;
    ASSERT_GT(static_cast<std::uint32_t>(got[i].seq - got[i - 1].seq), 0U) << "seq went backwards at " << i;
    // Sets decoded from one read share its host time: times never go back, and never stall for
    // long (the simulated board sends every 0.5 ms; 0.5 s without a new time would be a hole).
    ASSERT_GE(got[i].host_time_ns, got[i - 1].host_time_ns);
    ASSERT_GE(got[i].t_s, got[i - 1].t_s);
    ASSERT_LT(got[i].t_s - got[i - 1].t_s, 1000 * period_s);
  }
  EXPECT_GT(got.front().t_s, 0.0);
  EXPECT_NEAR(got.front().t_s, s.to_session_s(got.front().host_time_ns), 1e-9);

  // The values are the set's: all channels read and working, every estimator valid, the parity
  // statistic finite with a finite threshold once the detector monitors.
  std::vector<double> ls_error;
  int monitored = 0;
  for (const TracePoint& q : got) {
    ASSERT_EQ(q.channel_count, 8);
    EXPECT_EQ(q.mask.count(), 8);
    EXPECT_TRUE(q.valid(est::BankEstimator::kLeastSquares));
    if (std::isfinite(q.threshold) && q.threshold > 0.0) ++monitored;
    // The truth is usually not known yet when a live set is processed; it is later.
    const TableTruth truth = q.truth_known ? TableTruth{} : s.truth_at(q.host_time_ns);
    const bool known = q.truth_known || truth.known;
    if (!known) continue;
    const Vec3 f_true = q.truth_known ? Vec3(q.truth_f_inB[0], q.truth_f_inB[1], q.truth_f_inB[2]) : truth.f_inB;
    const auto& f = q.f_inB[est::slot(est::BankEstimator::kLeastSquares)];
    ls_error.push_back((Vec3(f[0], f[1], f[2]) - f_true).norm());
  }
  EXPECT_GT(monitored, static_cast<int>(got.size()) / 2);
  // The table's polls cover most of the run (the first poll and the last 50 ms have no bracket).
  ASSERT_GT(ls_error.size(), got.size() / 2);
  std::nth_element(ls_error.begin(), ls_error.begin() + static_cast<std::ptrdiff_t>(ls_error.size() / 2),
                   ls_error.end());
  // ADXL-203 noise through its 50 Hz filter is σ ≈ 0.01 m/s² per channel; least squares on
  // n4-octa has 0.375σ² per component, so ‖error‖ has a median near 0.6·σ·√3·0.61 ≈ 0.007 m/s².
  // 0.05 m/s² is 7 times that and still 200 times below a wrong set's error (g = 9.8 m/s²).
  EXPECT_LT(ls_error[ls_error.size() / 2], 0.05);
}

TEST(TraceTap, AClosedTapIsNoLongerFedAndAllSlotsCanBeOpen) {
  Session s(trace_session(2000.0));
  ASSERT_TRUE(s.start().ok());
  for (int i = 0; i < 30; ++i) {
    std::shared_ptr<TraceTap> t = s.open_trace_tap();
    ASSERT_NE(t, nullptr);
    std::this_thread::sleep_for(3ms);
    s.close_trace_tap(t);
    const std::uint64_t after_close = t->delivered();
    std::this_thread::sleep_for(3ms);
    EXPECT_EQ(t->delivered(), after_close) << "a closed tap was still fed";
  }
  std::vector<std::shared_ptr<TraceTap>> many;
  for (int i = 0; i < TraceTaps::kSlots; ++i) many.push_back(s.open_trace_tap());
  for (const auto& t : many) EXPECT_NE(t, nullptr);
  EXPECT_EQ(s.open_trace_tap(), nullptr);
  // The raw sets' taps are their own slots.
  const std::shared_ptr<SampleTap> raw = s.open_tap();
  EXPECT_NE(raw, nullptr);
  s.close_tap(raw);
  s.stop();
}

}  // namespace
}  // namespace redlab::rig
