// ShapingFilter::step() and reset_stationary() must never touch the heap (shaping_filter.hpp's
// real-time rule). This executable links redlab_test_alloc, which counts this thread's
// allocations.

#include <gtest/gtest.h>

#include <random>
#include <vector>

#include "alloc_counter.hpp"
#include "redlab/estimators/shaping_filter.hpp"

namespace redlab::estimators {
namespace {

TEST(ShapingFilterAllocations, StepAndStationaryResetAllocateNothingUpToMaxOrder) {
  // Orders 1 and kMaxShapingOrder (band-pass of Butterworth order 4).
  for (ShapingFilter f : {ShapingFilter::discretise(MarkovPsd(1.0, 0.01), 1e-3),
                          ShapingFilter::discretise(BandLimitedPsd(1.0, 30.0, 150.0, 4), 1e-3)}) {
    std::mt19937_64 rng(1);
    std::normal_distribution<double> normal(0.0, 1.0);
    std::vector<double> w(10000);
    for (double& v : w) v = normal(rng);
    double sum = 0.0;
    const test::AllocationScope scope;
    EXPECT_TRUE(f.reset_stationary(w));
    for (const double v : w) sum += f.step(v);
    f.reset();
    EXPECT_EQ(scope.count(), 0U) << "order " << f.order();
    EXPECT_TRUE(std::isfinite(sum));
  }
}

}  // namespace
}  // namespace redlab::estimators
