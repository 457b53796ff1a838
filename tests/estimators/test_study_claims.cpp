// The verdicts on the brief's conclusions, decided on hand-made results whose answer is known:
// each claim holds on numbers that agree, fails on numbers that contradict it, and is "not
// tested" on a study that cannot decide it.

#include <sstream>
#include <stdexcept>
#include <string>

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
  EXPECT_EQ(known_claims().size(), 7U);
}

}  // namespace
}  // namespace redlab::estimators
