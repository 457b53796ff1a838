#pragma once
/// The brief's qualitative conclusions (section 5), each as a test a study's numbers can pass or
/// fail. A study lists the claims it bears on; the report states each verdict with the numbers
/// behind it. The tests are fixed here, before any study is run, and a study is never tuned to
/// pass them: a claim that fails is reported as failing.
///
/// Every test allows for the Monte Carlo noise of the figures it compares: a difference counts
/// only when it exceeds `kSignificance` standard errors (bias) or the relative noise of a
/// variance estimate from the counted samples (variance; see the .cpp for the formula).

#include <string>
#include <string_view>
#include <vector>

#include "redlab/estimators/study.hpp"

namespace redlab::estimators {

enum class Verdict {
  kHolds,      ///< the numbers agree with the claim
  kFails,      ///< the numbers contradict it
  kUntestable, ///< this study cannot decide it (wrong sweep, too few points, no harmonic…)
};

std::string_view to_string(Verdict v);

struct ClaimVerdict {
  std::string id;
  std::string claim;     ///< the brief's conclusion, in one sentence
  std::string test;      ///< how the numbers decide it
  /// Which reading of the brief's words this claim tests, when they admit more than one (what
  /// "ML" meant, say), and what theory says of it; empty when there is one reading.
  std::string reading;
  Verdict verdict{Verdict::kUntestable};
  std::string evidence;  ///< the figures, one sentence or a short list
};

/// Standard errors a bias difference must exceed to count.
inline constexpr double kSignificance = 3.0;

/// The range of ‖D‖ the brief recommends for the Kalman filter ((m/s²)² per step), and the factor
/// by which a filter with a D in it may exceed the true-D filter's mean square error and still
/// count as good (claim kf-d-good-range).
inline constexpr double kGoodDMin_m2ps4 = 1e-6;
inline constexpr double kGoodDMax_m2ps4 = 8e-4;
inline constexpr double kGoodDFactor = 2.0;

/// Ratio mean(a)/mean(b) of two estimators' per-run figures (EstimatorStats::run_mse_m2ps4 of
/// the same runs) and its standard error from the spread of the per-run ratios a_r/b_r, which
/// keeps the runs' shared noise out of the comparison. NaN SE with fewer than 2 runs.
struct PairedRatio {
  double ratio{0.0};
  double se{0.0};
};
PairedRatio paired_ratio(const std::vector<double>& a, const std::vector<double>& b);

/// The claims known to the report, with their one-sentence statements.
struct ClaimInfo {
  std::string_view id;
  std::string_view claim;
};
std::vector<ClaimInfo> known_claims();

/// Decides claim `id` on `result`. An unknown id throws std::invalid_argument listing the known
/// ones (study files are checked with it when parsed).
ClaimVerdict evaluate_claim(std::string_view id, const StudyResult& result);

}  // namespace redlab::estimators
