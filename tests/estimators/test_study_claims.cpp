// The verdicts on the brief's conclusions, decided on hand-made results whose answer is known:
// each claim holds on numbers that agree, fails on numbers that contradict it, and is "not
// tested" on a study that cannot decide it.

#include <cmath>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "redlab/estimators/study_claims.hpp"

namespace redlab::estimators {
namespace {

/// A result with `values.size()` points of `parameter`; every estimator has variance 1, ratio 1.
StudyResult result(SweepParameter parameter, const std::vector<double>& values) {
  StudyResult r;
  r.parameter = parameter;
  r.runs = 10;
  for (const double v : values) {
    StudyPoint p;
    p.x = v;
    std::ostringstream label;
    label << v;
    p.label = label.str();
    p.diag_spread = parameter == SweepParameter::kRDiagSpread ? v : 1.0;
    const char* names[] = {"no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net"};
    for (std::size_t e = 0; e < kBankEstimatorCount; ++e) {
      EstimatorStats& s = p.estimators[e];
      s.name = names[e];
      s.mean_variance_m2ps4 = 1.0;
      s.variance_ratio_to_ls = 1.0;
      s.variance_ratio_se = 0.001;
      for (AxisStats& a : s.axis) {
        a.variance_m2ps4 = 1.0;
        a.variance_se_m2ps4 = 0.001;
        a.bias_se_mps2 = 0.001;
      }
    }
    r.points.push_back(p);
  }
  return r;
}

EstimatorStats& at(StudyResult& r, std::size_t j, BankEstimator e) { return r.points[j].estimators[slot(e)]; }

TEST(StudyClaims, MlGapHoldsWhenItGrowsAndFailsWhenItFalls) {
  StudyResult r = result(SweepParameter::kRDiagSpread, {1, 4, 16});
  const double ml[] = {1.0, 0.9, 0.7};
  for (std::size_t j = 0; j < 3; ++j) at(r, j, BankEstimator::kMaxLikelihood).variance_ratio_to_ls = ml[j];
  EXPECT_EQ(evaluate_claim("ml-gap-grows-with-r-spread", r).verdict, Verdict::kHolds);
  EXPECT_EQ(evaluate_claim("ml-equals-ls-when-r-equal", r).verdict, Verdict::kHolds);
  at(r, 2, BankEstimator::kMaxLikelihood).variance_ratio_to_ls = 0.95;  // the gap shrinks again
  const ClaimVerdict v = evaluate_claim("ml-gap-grows-with-r-spread", r);
  EXPECT_EQ(v.verdict, Verdict::kFails);
  EXPECT_NE(v.evidence.find("falls"), std::string::npos) << v.evidence;
  // A difference within the noise is not a fall.
  at(r, 2, BankEstimator::kMaxLikelihood).variance_ratio_to_ls = 0.902;
  EXPECT_EQ(evaluate_claim("ml-gap-grows-with-r-spread", r).verdict, Verdict::kHolds);
}

TEST(StudyClaims, MlEqualsLsFailsWhenTheyDifferAtEqualNoise) {
  StudyResult r = result(SweepParameter::kRDiagSpread, {1, 8});
  at(r, 0, BankEstimator::kMaxLikelihood).variance_ratio_to_ls = 0.9;
  at(r, 1, BankEstimator::kMaxLikelihood).variance_ratio_to_ls = 0.8;
  EXPECT_EQ(evaluate_claim("ml-equals-ls-when-r-equal", r).verdict, Verdict::kFails);
}

TEST(StudyClaims, KalmanLowestVarianceNeedsASignificantMarginAtEveryPoint) {
  StudyResult r = result(SweepParameter::kDNorm, {1e-8, 1e-6, 1e-4});
  for (std::size_t j = 0; j < 3; ++j) at(r, j, BankEstimator::kKalman).mean_variance_m2ps4 = 0.05;
  ClaimVerdict v = evaluate_claim("kf-lowest-variance", r);
  EXPECT_EQ(v.verdict, Verdict::kHolds);
  EXPECT_NE(v.evidence.find("≥ 10 at 3 of 3"), std::string::npos) << v.evidence;
  at(r, 2, BankEstimator::kKalman).mean_variance_m2ps4 = 0.9995;  // within the SEs of LS's 1.0
  v = evaluate_claim("kf-lowest-variance", r);
  EXPECT_EQ(v.verdict, Verdict::kFails);
  EXPECT_NE(v.evidence.find("least-squares"), std::string::npos) << v.evidence;
}

TEST(StudyClaims, KalmanLagOnsetMustBeNearTenHertz) {
  StudyResult r = result(SweepParameter::kInputFrequency, {1, 5, 10, 20, 50});
  auto set_lag = [&](std::size_t j, double gain, double phase_deg) {
    for (EstimatorStats& s : r.points[j].estimators) {
      s.harmonics = {HarmonicResponse{.axis = 0, .frequency_hz = r.points[j].x, .gain = 1.0, .lag_s = 0.0}};
    }
    HarmonicResponse& h = at(r, j, BankEstimator::kKalman).harmonics[0];
    h.gain = gain;
    h.lag_s = phase_deg / 360.0 / h.frequency_hz;
  };
  set_lag(0, 1.0, 0.5);
  set_lag(1, 0.99, 2.0);
  set_lag(2, 0.97, 6.0);
  set_lag(3, 0.9, 15.0);
  set_lag(4, 0.6, 40.0);
  ClaimVerdict v = evaluate_claim("kf-lags-above-10hz", r);
  EXPECT_EQ(v.verdict, Verdict::kHolds) << v.evidence;
  EXPECT_NE(v.evidence.find("first noticeable at 10 Hz"), std::string::npos) << v.evidence;
  set_lag(0, 0.9, 20.0);  // already lagging at 1 Hz: the delay is not a >10 Hz effect
  EXPECT_EQ(evaluate_claim("kf-lags-above-10hz", r).verdict, Verdict::kFails);
  EXPECT_EQ(evaluate_claim("kf-lags-above-10hz", result(SweepParameter::kRNorm, {1, 2, 3})).verdict,
            Verdict::kUntestable);
}

TEST(StudyClaims, NetBiasIsUntestableWithoutAnLsBiasAndJudgedWithOne) {
  StudyResult r = result(SweepParameter::kBlock, {0, 1});
  EXPECT_EQ(evaluate_claim("nn-less-bias-than-ls", r).verdict, Verdict::kUntestable);
  for (std::size_t j = 0; j < 2; ++j) {
    at(r, j, BankEstimator::kLeastSquares).systematic_rms_mps2 = 5.0;  // floor √(3/10) ≈ 0.55
    at(r, j, BankEstimator::kNeuralNet).systematic_rms_mps2 = 0.2;
  }
  EXPECT_EQ(evaluate_claim("nn-less-bias-than-ls", r).verdict, Verdict::kHolds);
  at(r, 1, BankEstimator::kNeuralNet).systematic_rms_mps2 = 1.5;
  EXPECT_EQ(evaluate_claim("nn-less-bias-than-ls", r).verdict, Verdict::kFails);
}

TEST(StudyClaims, RNormGrowthKalmanMustGrowSlowest) {
  StudyResult r = result(SweepParameter::kRNorm, {1e-6, 1e-4, 1e-2});
  for (std::size_t e = 0; e < kBankEstimatorCount; ++e) {
    r.points[2].estimators[e].mean_variance_m2ps4 = 1e4;
  }
  at(r, 2, BankEstimator::kKalman).mean_variance_m2ps4 = 100.0;
  EXPECT_EQ(evaluate_claim("errors-grow-with-r-norm-kf-slowest", r).verdict, Verdict::kHolds);
  at(r, 2, BankEstimator::kKalman).mean_variance_m2ps4 = 1e5;
  EXPECT_EQ(evaluate_claim("errors-grow-with-r-norm-kf-slowest", r).verdict, Verdict::kFails);
}

TEST(StudyClaims, UnknownClaimListsTheKnownOnes) {
  try {
    evaluate_claim("kf-is-magic", result(SweepParameter::kNone, {0}));
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("ml-gap-grows-with-r-spread"), std::string::npos);
  }
  EXPECT_EQ(known_claims().size(), 11U);
}

/// Per-run figures of `runs` runs around `mean`, alternating ±spread (their SE is spread/√runs
/// for paired ratios against a constant).
std::vector<double> runs_around(double mean, double spread, int runs) {
  std::vector<double> out;
  for (int i = 0; i < runs; ++i) out.push_back(mean + (i % 2 == 0 ? spread : -spread));
  return out;
}

/// A d-norm sweep whose bank filter has the truth's D, every estimator's runs at MSE 1, and
/// Kalman variants at the given fixed D's.
StudyResult d_range_result(const std::vector<double>& d_true, const std::vector<double>& d_fixed) {
  StudyResult r = result(SweepParameter::kDNorm, d_true);
  for (const double d : d_fixed) {
    EstimatorVariant v{.kind = VariantKind::kKalman, .name = "", .kalman_D = d * Mat3::Identity(), .kalman_closure = false};
    v.name = default_variant_name(v);
    r.variants.push_back(v);
  }
  for (StudyPoint& p : r.points) {
    p.d_norm_m2ps4 = p.x;
    p.kalman_d_norm_m2ps4 = std::max(p.x, kMinKalmanProcessNoise_m2ps4);
    p.estimators[slot(BankEstimator::kKalman)].run_mse_m2ps4 = runs_around(1.0, 0.0, r.runs);
    for (const EstimatorVariant& v : r.variants) {
      EstimatorStats s;
      s.name = v.name;
      s.run_mse_m2ps4 = runs_around(1.5, 0.01, r.runs);
      p.variants.push_back(s);
    }
  }
  return r;
}

TEST(StudyClaims, DRangeHoldsWhenABoundedDIsWithinTwiceTheTrueFiltersError) {
  StudyResult r = d_range_result({1e-8, 1e-6, 1e-4, 1e-2}, {1e-6, 1e-4, 1e-2});
  ClaimVerdict v = evaluate_claim("kf-d-good-range", r);
  EXPECT_EQ(v.verdict, Verdict::kHolds) << v.evidence;
  EXPECT_NE(v.evidence.find("inside the range: 1e-06: 1.5"), std::string::npos) << v.evidence;
  // Below the range every bounded filter is 3 times worse; the filter at 1e-2 (outside the
  // range) would do, but it does not count.
  for (std::size_t i = 0; i < 2; ++i) r.points[0].variants[i].run_mse_m2ps4 = runs_around(3.0, 0.01, r.runs);
  r.points[0].variants[2].run_mse_m2ps4 = runs_around(1.0, 0.01, r.runs);
  v = evaluate_claim("kf-d-good-range", r);
  EXPECT_EQ(v.verdict, Verdict::kFails) << v.evidence;
  EXPECT_NE(v.evidence.find("Above a factor of 2 at: 1e-08"), std::string::npos) << v.evidence;
  // 2.05 with a standard error of 0.1 is not significantly above 2.
  for (std::size_t i = 0; i < 2; ++i) r.points[0].variants[i].run_mse_m2ps4 = runs_around(2.05, 0.1 * std::sqrt(10.0), r.runs);
  EXPECT_EQ(evaluate_claim("kf-d-good-range", r).verdict, Verdict::kHolds);
}

TEST(StudyClaims, DRangeNeedsTwoBoundedFiltersAndTheTrueDFilter) {
  EXPECT_EQ(evaluate_claim("kf-d-good-range", d_range_result({1e-8, 1e-6, 1e-4}, {1e-6, 1e-2})).verdict,
            Verdict::kUntestable);
  StudyResult r = d_range_result({1e-8, 1e-6, 1e-4}, {1e-6, 8e-4});
  EXPECT_EQ(evaluate_claim("kf-d-good-range", r).verdict, Verdict::kHolds);
  r.points[1].kalman_d_norm_m2ps4 = 2.8e-5;  // a fixed D for the bank's filter: no truth to compare
  const ClaimVerdict v = evaluate_claim("kf-d-good-range", r);
  EXPECT_EQ(v.verdict, Verdict::kUntestable);
  EXPECT_NE(v.evidence.find("kalman.d = \"truth\""), std::string::npos) << v.evidence;
}

TEST(StudyClaims, PairedRatioTakesItsErrorFromTheRunByRunRatios) {
  // Both estimators share each run's noise: the ratio is exactly 2 in every run, so its SE is 0
  // however much the runs differ.
  const PairedRatio q = paired_ratio({2.0, 4.0, 6.0, 8.0}, {1.0, 2.0, 3.0, 4.0});
  EXPECT_DOUBLE_EQ(q.ratio, 2.0);
  EXPECT_DOUBLE_EQ(q.se, 0.0);
  // Ratios 1 and 3: mean 2, sample SD √2, SE √2/√2 = 1.
  const PairedRatio w = paired_ratio({1.0, 3.0}, {1.0, 1.0});
  EXPECT_DOUBLE_EQ(w.se, 1.0);
  EXPECT_TRUE(std::isnan(paired_ratio({1.0}, {1.0}).se));
}

/// A correlation sweep at spread 16, with the full-R ML's and the diagonal ML's ratios to LS.
StudyResult correlation_result(const std::vector<double>& full, const std::vector<double>& diagonal) {
  std::vector<double> rho;
  for (std::size_t j = 0; j < full.size(); ++j) rho.push_back(0.2 * static_cast<double>(j));
  StudyResult r = result(SweepParameter::kCorrelation, rho);
  EstimatorVariant diag{.kind = VariantKind::kDiagonalMl, .name = "max-likelihood(diagonal)", .kalman_D = Mat3::Zero(), .kalman_closure = false};
  if (!diagonal.empty()) r.variants.push_back(diag);
  for (std::size_t j = 0; j < full.size(); ++j) {
    StudyPoint& p = r.points[j];
    p.diag_spread = 16.0;
    p.correlation = rho[j];
    p.estimators[slot(BankEstimator::kMaxLikelihood)].variance_ratio_to_ls = full[j];
    if (!diagonal.empty()) {
      EstimatorStats s;
      s.name = diag.name;
      s.variance_ratio_to_ls = diagonal[j];
      s.variance_ratio_se = 0.005;
      p.variants.push_back(s);
    }
  }
  return r;
}

TEST(StudyClaims, MlGapClaimsHoldOnlyWhenTheGapShrinksWithTheCorrelation) {
  // Full R: the gap grows (1 − ratio: 0.4, 0.5, 0.7); diagonal: it shrinks to nothing.
  StudyResult r = correlation_result({0.6, 0.5, 0.3}, {0.7, 0.85, 1.0});
  ClaimVerdict full = evaluate_claim("ml-gap-shrinks-with-correlation", r);
  ClaimVerdict diag = evaluate_claim("diagonal-ml-gap-shrinks-with-correlation", r);
  EXPECT_EQ(full.verdict, Verdict::kFails) << full.evidence;
  EXPECT_NE(full.evidence.find("do not support this reading"), std::string::npos) << full.evidence;
  EXPECT_FALSE(full.reading.empty());
  EXPECT_EQ(diag.verdict, Verdict::kHolds) << diag.evidence;
  EXPECT_NE(diag.evidence.find("At the largest correlation ML is level with LS"), std::string::npos) << diag.evidence;
  // A gap that shrinks, then rises significantly again, does not shrink "as the correlation grows".
  r = correlation_result({0.6, 0.5, 0.3}, {0.7, 0.6, 0.9});
  diag = evaluate_claim("diagonal-ml-gap-shrinks-with-correlation", r);
  EXPECT_EQ(diag.verdict, Verdict::kFails) << diag.evidence;
  EXPECT_NE(diag.evidence.find("rises at 0.2"), std::string::npos) << diag.evidence;
  // ML must beat LS to begin with.
  EXPECT_EQ(evaluate_claim("diagonal-ml-gap-shrinks-with-correlation", correlation_result({1, 1, 1}, {1.0, 1.1, 1.2})).verdict,
            Verdict::kFails);
  // No diagonal-only ML, or equal variances: not tested.
  EXPECT_EQ(evaluate_claim("diagonal-ml-gap-shrinks-with-correlation", correlation_result({0.6, 0.5, 0.3}, {})).verdict,
            Verdict::kUntestable);
  r = correlation_result({0.6, 0.5, 0.3}, {0.7, 0.85, 1.0});
  for (StudyPoint& p : r.points) p.diag_spread = 1.0;
  EXPECT_EQ(evaluate_claim("ml-gap-shrinks-with-correlation", r).verdict, Verdict::kUntestable);
}

TEST(StudyClaims, KalmanLagOverRNormMustGrowInLagAndStepResponse) {
  StudyResult r = result(SweepParameter::kRNorm, {1e-6, 1e-4, 1e-2});
  EXPECT_EQ(evaluate_claim("kf-lag-grows-with-r-norm", r).verdict, Verdict::kUntestable);  // no harmonic
  const double lags[] = {0.001, 0.01, 0.1};
  const double times[] = {0.0, 0.03, 0.25};
  for (std::size_t j = 0; j < 3; ++j) {
    for (EstimatorStats& s : r.points[j].estimators) {
      s.harmonics = {HarmonicResponse{.axis = 0, .frequency_hz = 1.0, .gain = 1.0, .lag_s = 0.0, .gain_se = 1e-4, .lag_se_s = 1e-4}};
      s.steps = {StepResponse{.axis = 1, .t_step_s = 5.0, .step_mps2 = 1.0, .response_time_s = 0.0, .response_time_se_s = 0.0}};
    }
    at(r, j, BankEstimator::kKalman).harmonics[0].lag_s = lags[j];
    at(r, j, BankEstimator::kKalman).steps[0].response_time_s = times[j];
    at(r, j, BankEstimator::kKalman).steps[0].response_time_se_s = 0.002;
  }
  ClaimVerdict v = evaluate_claim("kf-lag-grows-with-r-norm", r);
  EXPECT_EQ(v.verdict, Verdict::kHolds) << v.evidence;
  EXPECT_NE(v.evidence.find("step response 250 ± 2 ms"), std::string::npos) << v.evidence;
  // The step response falls at the largest ‖R‖: inertia does not grow throughout.
  at(r, 2, BankEstimator::kKalman).steps[0].response_time_s = 0.01;
  v = evaluate_claim("kf-lag-grows-with-r-norm", r);
  EXPECT_EQ(v.verdict, Verdict::kFails) << v.evidence;
  EXPECT_NE(v.evidence.find("step response time falls at 0.01"), std::string::npos) << v.evidence;
  // Never settled within the run: not measurable, so not tested.
  at(r, 2, BankEstimator::kKalman).steps[0].response_time_s = std::nan("");
  EXPECT_EQ(evaluate_claim("kf-lag-grows-with-r-norm", r).verdict, Verdict::kUntestable);
}

}  // namespace
}  // namespace redlab::estimators
