// FaultDetector::update() must never touch the heap (fdi.hpp's real-time rule), including on
// the samples that raise an alarm, evaluate isolation, and exclude a sensor and rebuild the
// parity space. This executable links redlab_test_alloc, which counts this thread's allocations.

#include <gtest/gtest.h>

#include <vector>

#include "alloc_counter.hpp"
#include "redlab/estimators/fdi.hpp"
#include "sim_support.hpp"

namespace redlab::estimators {
namespace {

constexpr int kUpdates = 1000;

TEST(FdiAllocations, ThousandUpdatesThroughAlarmIsolationAndExclusionAllocateNothing) {
  for (const char* preset : {"n6-cone", "n4-octa"}) {
    SCOPED_TRACE(preset);
    const Block block = make_preset(preset);
    const MatNN R = test::spread_correlated_R(block.channel_count());
    FaultDetector det(block, R);
    test::ChannelSimulator sim(block, R, 5);
    // Readings made beforehand: a 20σ bias on channel 0 from sample 300, and on the last channel
    // from sample 600, so that both exclusions happen inside the measured loop.
    std::vector<VecN> readings;
    readings.reserve(kUpdates);
    const int last = block.channel_count() - 1;
    for (int k = 0; k < kUpdates; ++k) {
      VecN y = sim.readings(Vec3(0.2, -0.1, kGravity));
      if (k >= 300) {
        y(0) += 20.0 * std::sqrt(R(0, 0));
      }
      if (k >= 600) {
        y(last) += 20.0 * std::sqrt(R(last, last));
      }
      readings.push_back(y);
    }
    int isolations = 0;
    int alarm_samples = 0;
    const test::AllocationScope scope;
    for (const VecN& y : readings) {
      const FdiResult r = det.update(y);
      isolations += r.state == FdiState::kIsolated ? 1 : 0;
      alarm_samples += r.state == FdiState::kAlarm || r.state == FdiState::kConfirmed ? 1 : 0;
    }
    EXPECT_EQ(scope.count(), 0U);
    // The paths that matter were taken.
    EXPECT_GE(isolations, 1);
    EXPECT_GE(alarm_samples, 1);
  }
}


// The operator's p_fa change (fdi.hpp) is applied on the live pipeline's processing thread
// between two sample sets: the setter, and the updates after it, must not allocate either.
TEST(FdiAllocations, ChangingTheFalseAlarmProbabilityAllocatesNothing) {
  const Block block = make_preset("n4-octa");
  const MatNN R = test::spread_correlated_R(block.channel_count());
  FaultDetector det(block, R);
  test::ChannelSimulator sim(block, R, 6);
  std::vector<VecN> readings;
  readings.reserve(kUpdates);
  for (int k = 0; k < kUpdates; ++k) {
    readings.push_back(sim.readings(Vec3(0.2, -0.1, kGravity)));
  }
  const double before = det.chi2_threshold();
  int alarms = 0;
  const test::AllocationScope scope;
  for (int k = 0; k < kUpdates; ++k) {
    if (k % 100 == 0) {
      det.set_false_alarm_probability(k % 200 == 0 ? 0.05 : 1e-6);  // 0.05: alarms do happen
    }
    alarms += det.update(readings[static_cast<std::size_t>(k)]).instant_alarm ? 1 : 0;
  }
  EXPECT_EQ(scope.count(), 0U);
  EXPECT_NE(det.chi2_threshold(), before);
  EXPECT_GE(alarms, 1);
}

}  // namespace
}  // namespace redlab::estimators
