#pragma once
/// Running mean and variance of a stream of numbers, and the standard error of that mean: the
/// reductions the Monte Carlo study (study.hpp) makes of its runs, and the session report
/// (rig/session_report.hpp) of its batches of recorded sample sets. One implementation, so that a
/// study's "bias ± SE" and a recording's mean the same thing.
///
/// Welford's update for one value, Chan et al.'s pairwise combination for two partial results.
/// Pure functions on a small value type: no allocation, no exceptions.

#include <cmath>
#include <cstdint>
#include <limits>

namespace redlab::estimators {

/// Count, mean and sum of squared deviations from the mean (M2) of the values added so far.
struct RunningMoments {
  std::int64_t n{0};
  double mean{0.0};  ///< in the values' units
  double m2{0.0};    ///< Σ (x − mean)², in the values' units squared
};

/// Adds `x` to `a` (Welford).
inline void welford_add(RunningMoments& a, double x) noexcept {
  ++a.n;
  const double d = x - a.mean;
  a.mean += d / static_cast<double>(a.n);
  a.m2 += d * (x - a.mean);
}

/// `into` ← into ∪ b (Chan et al.'s pairwise combination).
inline void welford_combine(RunningMoments& into, const RunningMoments& b) noexcept {
  if (b.n == 0) return;
  if (into.n == 0) {
    into = b;
    return;
  }
  const auto n = static_cast<double>(into.n + b.n);
  const double d = b.mean - into.mean;
  into.mean += d * static_cast<double>(b.n) / n;
  into.m2 += b.m2 + d * d * static_cast<double>(into.n) * static_cast<double>(b.n) / n;
  into.n += b.n;
}

/// The sample variance M2 / (n − 1) (NaN with fewer than two values).
inline double sample_variance(const RunningMoments& a) noexcept {
  if (a.n < 2) return std::numeric_limits<double>::quiet_NaN();
  return a.m2 / static_cast<double>(a.n - 1);
}

/// Standard error of the mean of what `a` accumulated, √(M2 / (n − 1) / n), for independent
/// values (NaN with fewer than two values).
inline double standard_error(const RunningMoments& a) noexcept {
  if (a.n < 2) return std::numeric_limits<double>::quiet_NaN();
  return std::sqrt(a.m2 / static_cast<double>(a.n - 1) / static_cast<double>(a.n));
}

}  // namespace redlab::estimators
