// Per-sample updates must never touch the heap (estimator.hpp's real-time rule). This
// executable links redlab_test_alloc, which counts every operator new made by this thread.

#include <cstddef>
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "alloc_counter.hpp"
#include "redlab/estimators/bayesian.hpp"
#include "redlab/estimators/kalman.hpp"
#include "redlab/estimators/least_squares.hpp"
#include "redlab/estimators/no_redundancy.hpp"
#include "sim_support.hpp"

namespace redlab::estimators {
namespace {

constexpr int kUpdates = 1000;

/// Every estimator of this library in each of its configurations, for one block.
std::vector<std::unique_ptr<Estimator>> all_estimators(const Block& block, const MatNN& R) {
  const ChannelNoise noise = ChannelNoise::correlated(R);
  std::vector<std::unique_ptr<Estimator>> e;
  e.push_back(std::make_unique<NoRedundancy>(block, noise));
  e.push_back(std::make_unique<LeastSquares>(block, noise));
  e.push_back(std::make_unique<MaxLikelihood>(block, noise));
  e.push_back(std::make_unique<Bayesian>(block, noise));
  BayesianOptions external;
  external.prior = GaussianPrior{Vec3(0.0, 0.0, kGravity), Mat3::Identity() * 0.01};
  e.push_back(std::make_unique<Bayesian>(block, noise, external));
  e.push_back(std::make_unique<Kalman>(block, noise));
  KalmanOptions closure;
  closure.input_closure = true;
  e.push_back(std::make_unique<Kalman>(block, noise, closure));
  return e;
}

/// Allocations made by `kUpdates` updates on pre-generated readings.
std::size_t allocations_in_updates(Estimator& e, const std::vector<Measurement>& samples) {
  Estimate out;
  int ok = 0;
  const test::AllocationScope scope;
  for (int k = 0; k < kUpdates; ++k) {
    const Measurement& m = samples[static_cast<std::size_t>(k) % samples.size()];
    ok += e.update(m, 0.01, out) == Status::kOk ? 1 : 0;
  }
  const std::size_t count = scope.count();
  EXPECT_EQ(ok, kUpdates) << e.name();
  return count;
}

class EstimatorAllocations : public ::testing::TestWithParam<const char*> {};

TEST_P(EstimatorAllocations, UpdateNeverAllocatesBeforeOrAfterAMaskChange) {
  const Block block = make_preset(GetParam());
  const int n = block.channel_count();
  const MatNN R = test::spread_correlated_R(n);
  test::ChannelSimulator sim(block, R, 0x5eed0031);
  const int failed[] = {1};
  const ChannelMask degraded = block.without_sensors(failed);

  std::vector<Measurement> samples(64);
  for (Measurement& m : samples) {
    m.y = sim.readings(Vec3(0.3, -0.8, 9.7));
    m.mask = block.all_channels();
  }
  for (const std::unique_ptr<Estimator>& e : all_estimators(block, R)) {
    SCOPED_TRACE(std::string(e->name()));
    e->reset();
    EXPECT_EQ(allocations_in_updates(*e, samples), 0U);
    ASSERT_EQ(e->set_mask(degraded), Status::kOk);
    EXPECT_EQ(allocations_in_updates(*e, samples), 0U);
    ASSERT_EQ(e->set_mask(block.all_channels()), Status::kOk);
    e->reset();
    EXPECT_EQ(allocations_in_updates(*e, samples), 0U);
  }
}

TEST(EstimatorAllocations, CounterSeesAHeapAllocation) {
  // Guards the test above against a counter that is not linked in.
  const test::AllocationScope scope;
  auto p = std::make_unique<std::vector<double>>(100);
  EXPECT_GE(scope.count(), 2U);
  EXPECT_EQ(p->size(), 100U);
}

INSTANTIATE_TEST_SUITE_P(Presets, EstimatorAllocations, ::testing::Values("n6-cone", "n4-octa"),
                         [](const ::testing::TestParamInfo<const char*>& param_info) {
                           return std::string(param_info.param) == "n6-cone" ? "n6_cone" : "n4_octa";
                         });

}  // namespace
}  // namespace redlab::estimators
