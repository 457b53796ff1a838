// The charts' decimation (gui/window/chart_decimator.hpp): a one-sample spike survives; the
// points a series becomes are bounded by 2 × columns whatever the input rate; buckets follow the
// time, not the sample count (an uneven rate, a gap); the window moves on and forgets.
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

#include <gtest/gtest.h>

#include "window/chart_decimator.hpp"

namespace redlab::gui {
namespace {

struct Points {
  std::vector<double> t;
  std::vector<double> v;
};

Points points_of(const ChartDecimator& d, int series) {
  Points p;
  p.t.resize(d.max_points());
  p.v.resize(d.max_points());
  const std::size_t n = d.write(series, p.t, p.v);
  p.t.resize(n);
  p.v.resize(n);
  return p;
}

TEST(ChartDecimator, AOneSampleSpikeSurvivesAt2kHzIn200Columns) {
  ChartDecimator d(1, 200, 10.0);  // 50 ms buckets: 100 samples each at 2 kHz
  const double rate_Hz = 2000.0;
  const int spike_at = 7'777;
  for (int i = 0; i < 20'000; ++i) {
    const double t = static_cast<double>(i) / rate_Hz;
    d.add(0, t, i == spike_at ? 50.0 : std::sin(t));
  }
  const Points p = points_of(d, 0);
  const auto top = std::max_element(p.v.begin(), p.v.end());
  ASSERT_NE(top, p.v.end());
  EXPECT_EQ(*top, 50.0);
  // At its own time: the spike is drawn where it happened.
  EXPECT_DOUBLE_EQ(p.t[static_cast<std::size_t>(top - p.v.begin())], spike_at / rate_Hz);
  // A downward spike too.
  d.add(0, 9.9991, -50.0);
  const Points q = points_of(d, 0);
  EXPECT_EQ(*std::min_element(q.v.begin(), q.v.end()), -50.0);
}

TEST(ChartDecimator, PointsAreBoundedByTwiceTheColumnsWhateverTheRate) {
  for (const double rate_Hz : {10.0, 100.0, 2000.0, 50'000.0}) {
    ChartDecimator d(2, 300, 10.0);
    const int n = static_cast<int>(20.0 * rate_Hz);  // twice the window
    for (int i = 0; i < n; ++i) {
      const double t = static_cast<double>(i) / rate_Hz;
      d.add(0, t, std::sin(37.0 * t) + 0.1 * std::cos(1234.5 * t));
      d.add(1, t, static_cast<double>(i % 17));
    }
    for (int s = 0; s < 2; ++s) {
      const Points p = points_of(d, s);
      EXPECT_LE(p.t.size(), 600U) << rate_Hz << " Hz, series " << s;
      // In time order, inside the visible window.
      EXPECT_TRUE(std::is_sorted(p.t.begin(), p.t.end())) << rate_Hz << " Hz";
      ASSERT_FALSE(p.t.empty());
      EXPECT_GE(p.t.front(), d.window_end() - d.window_s() - 1e-9);
      EXPECT_LE(p.t.back(), d.window_end());
    }
    // A slow series keeps every sample (fewer than one per bucket); a fast one fills the bound.
    const Points fast = points_of(d, 0);
    if (rate_Hz == 10.0) {
      EXPECT_EQ(fast.t.size(), 100U);
    }
    if (rate_Hz >= 2000.0) {
      EXPECT_GE(fast.t.size(), 590U);
    }
  }
}

TEST(ChartDecimator, BucketsFollowTimeNotSampleCounts) {
  // 1 s buckets. 1000 samples in [0, 1) then one sample per second: the dense second is still
  // one bucket (2 points), the sparse ones one point each, and a 3 s gap leaves no points.
  ChartDecimator d(1, 10, 10.0);
  for (int i = 0; i < 1000; ++i) d.add(0, static_cast<double>(i) * 1e-3, static_cast<double>(i));
  for (const double t : {1.5, 2.5, 6.5, 7.5}) d.add(0, t, -t);
  const Points p = points_of(d, 0);
  ASSERT_EQ(p.t.size(), 6U);
  EXPECT_DOUBLE_EQ(p.t[0], 0.0);      // the dense bucket's minimum, first
  EXPECT_DOUBLE_EQ(p.v[1], 999.0);    // then its maximum
  EXPECT_DOUBLE_EQ(p.t[2], 1.5);
  EXPECT_DOUBLE_EQ(p.t[3], 2.5);
  EXPECT_DOUBLE_EQ(p.t[4], 6.5);      // nothing drawn in the gap 3 … 6 s
  EXPECT_DOUBLE_EQ(p.t[5], 7.5);
  // Where a max precedes the min in time, they are written in time order.
  ChartDecimator e(1, 10, 10.0);
  e.add(0, 0.2, 5.0);
  e.add(0, 0.7, -5.0);
  const Points q = points_of(e, 0);
  ASSERT_EQ(q.t.size(), 2U);
  EXPECT_EQ(q.v[0], 5.0);
  EXPECT_EQ(q.v[1], -5.0);
}

TEST(ChartDecimator, TheWindowMovesOnAndForgetsOldBuckets) {
  ChartDecimator d(1, 10, 10.0);
  d.add(0, 0.5, 1.0);
  d.add(0, 12.5, 2.0);  // 12 buckets later: the first one is out of the window
  const Points p = points_of(d, 0);
  ASSERT_EQ(p.t.size(), 1U);
  EXPECT_EQ(p.v[0], 2.0);
  EXPECT_DOUBLE_EQ(d.window_end(), 13.0);
  // Too old now: skipped, not drawn over a newer bucket sharing its ring slot.
  d.add(0, 2.6, 3.0);
  EXPECT_EQ(d.skipped(), 1U);
  EXPECT_EQ(points_of(d, 0).t.size(), 1U);
  // Non-finite values are gaps.
  d.add(0, 12.7, std::numeric_limits<double>::quiet_NaN());
  d.add(0, std::numeric_limits<double>::infinity(), 1.0);
  EXPECT_EQ(d.skipped(), 3U);
  d.clear();
  EXPECT_EQ(points_of(d, 0).t.size(), 0U);
}

TEST(ChartDecimator, RefusesALayoutItCannotHold) {
  EXPECT_THROW(ChartDecimator(0, 10, 1.0), std::invalid_argument);
  EXPECT_THROW(ChartDecimator(1, 0, 1.0), std::invalid_argument);
  EXPECT_THROW(ChartDecimator(1, 10, 0.0), std::invalid_argument);
  EXPECT_THROW(ChartDecimator(1, 10, std::numeric_limits<double>::infinity()), std::invalid_argument);
}

}  // namespace
}  // namespace redlab::gui
