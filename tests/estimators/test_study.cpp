// The Monte Carlo engine against what theory says its numbers must be: the linear estimators'
// error covariances in closed form, the Kalman filter's steady state and frequency response, the
// bias that a unit's sensor errors cause, and the detector's isolations. Every tolerance is a
// multiple of the Monte Carlo standard error of the figure checked, derived in the comment next
// to it, so a test fails when the engine is wrong rather than when the dice are unlucky (the
// seeds are fixed; the bounds are what make the expectations honest).

#include <cmath>
#include <complex>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/kalman.hpp"
#include "redlab/estimators/shaping_filter.hpp"
#include "redlab/estimators/study.hpp"
#include "redlab/estimators/study_theory.hpp"

namespace redlab::estimators {
namespace {

StudyDefinition base_study(const std::string& preset, double sigma) {
  StudyDefinition s{.name = "test", .title = "test", .description = "",
                    .base = StudyCase(make_preset(preset)), .sweep = {}, .runs = 20, .seed = 7,
                    .claims = {}};
  s.base.noise_spec.sigma_mps2 = sigma;
  s.base.rate_hz = 100.0;
  s.base.samples_per_run = 600;
  s.base.warmup_samples = 100;
  s.base.net_training.sample_count = 200;
  return s;
}

const EstimatorStats& stats(const StudyPoint& p, BankEstimator e) { return p.estimators[slot(e)]; }

/// Counted samples per axis: runs × (samples − warm-up).
double counted(const StudyDefinition& s) {
  return static_cast<double>(s.runs) * (s.base.samples_per_run - s.base.warmup_samples);
}

/// Mean over axes of the closed-form error variance of the gain G (3×n) under noise R.
double mean_variance(const Eigen::MatrixXd& G, const Eigen::MatrixXd& R) {
  return (G * R * G.transpose()).trace() / 3.0;
}

/// R as study.hpp and app/docs/study.md define it, written out here rather than taken from
/// channel_covariance() (the code under test): channel i of n (0-based) has variance
/// σ_i² = σ²·s^(i/(n−1) − ½), so the diagonal runs from σ²/√s to σ²·√s (max/min = s, geometric
/// mean σ²), and R_ij = ρ·σ_iσ_j off the diagonal. E.g. σ = 0.01, s = 16, n = 6: the variances
/// are 1e-4 × (¼, 16^−0.3, 16^−0.1, 16^0.1, 16^0.3, 4) = 1e-4 × (0.25, 0.435, 0.758, 1.320, 2.297, 4).
Eigen::MatrixXd study_test_documented_R(double sigma, double spread, double rho, int n) {
  Eigen::VectorXd sd(n);
  for (int i = 0; i < n; ++i) {
    sd(i) = sigma * std::pow(spread, 0.5 * (static_cast<double>(i) / (n - 1) - 0.5));
  }
  Eigen::MatrixXd R(n, n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) R(i, j) = (i == j ? 1.0 : rho) * sd(i) * sd(j);
  }
  return R;
}

TEST(Study, DocumentedRHasTheSpreadAndGeometricMeanItsDefinitionPromises) {
  // The written-out R against the properties the definition states, so that a slip in it
  // cannot make both sides of the tests below agree by accident.
  const Eigen::MatrixXd R = study_test_documented_R(0.01, 16.0, 0.0, 6);
  EXPECT_NEAR(R(0, 0), 0.25e-4, 1e-18);
  EXPECT_NEAR(R(5, 5), 4.0e-4, 1e-18);
  EXPECT_NEAR(R.diagonal().maxCoeff() / R.diagonal().minCoeff(), 16.0, 1e-12);
  EXPECT_NEAR(std::exp(R.diagonal().array().log().mean()), 1e-4, 1e-16);
  const Eigen::MatrixXd C = study_test_documented_R(0.02, 4.0, 0.3, 8);
  EXPECT_NEAR(C(2, 5) / std::sqrt(C(2, 2) * C(5, 5)), 0.3, 1e-15);
}

TEST(Study, LeastSquaresAndMlMatchTheirClosedFormCovariancesAsTheDiagonalSpreads) {
  StudyDefinition s = base_study("n6-cone", 0.01);
  s.sweep.parameter = SweepParameter::kRDiagSpread;
  s.sweep.values = {1.0, 16.0};
  const StudyResult r = run_study(s);
  ASSERT_EQ(r.points.size(), 2U);
  const Eigen::MatrixXd N = s.base.block.N();
  for (std::size_t j = 0; j < 2; ++j) {
    // The swept value is the point's s; ρ = 0, so R is diagonal and its inverse is W = diag(1/σ_i²).
    const Eigen::MatrixXd R = study_test_documented_R(0.01, s.sweep.values[j], 0.0, 6);
    const Eigen::MatrixXd G_ls = (N.transpose() * N).ldlt().solve(N.transpose());
    const Eigen::MatrixXd W = R.diagonal().cwiseInverse().asDiagonal();
    const Eigen::MatrixXd G_ml = (N.transpose() * W * N).ldlt().solve(N.transpose() * W);
    const double v_ls = mean_variance(G_ls, R);
    const double v_ml = mean_variance(G_ml, R);
    // Readings are independent in time, so each axis has `counted` independent errors and its
    // sample variance has relative SE √(2/n); the mean of three axes no more. 5 SE.
    const double tol = 5.0 * std::sqrt(2.0 / counted(s));
    const StudyPoint& p = r.points[j];
    EXPECT_NEAR(stats(p, BankEstimator::kLeastSquares).mean_variance_m2ps4 / v_ls, 1.0, tol) << p.label;
    EXPECT_NEAR(stats(p, BankEstimator::kMaxLikelihood).mean_variance_m2ps4 / v_ml, 1.0, tol) << p.label;
    // Unbiased: every axis's mean error within 5 of its own SE, and that SE is what the
    // variance says it should be (σ_axis / √n) within 25 % (SE of an SE from 20 runs ≈ 16 %).
    for (std::size_t a = 0; a < 3; ++a) {
      const AxisStats& ax = stats(p, BankEstimator::kLeastSquares).axis[a];
      EXPECT_LT(std::abs(ax.bias_mps2), 5.0 * ax.bias_se_mps2) << p.label << " axis " << a;
      EXPECT_NEAR(ax.bias_se_mps2 / std::sqrt(ax.variance_m2ps4 / counted(s)), 1.0, 0.4) << p.label;
    }
  }
  // Equal, uncorrelated noise: ML is LS, to rounding.
  EXPECT_NEAR(stats(r.points[0], BankEstimator::kMaxLikelihood).variance_ratio_to_ls, 1.0, 1e-9);
  EXPECT_LT(stats(r.points[1], BankEstimator::kMaxLikelihood).variance_ratio_to_ls, 0.9);
}

TEST(Study, UniformAndCorrelatedNoiseHaveTheCovarianceRAsked) {
  StudyDefinition s = base_study("n4-octa", 0.02);
  s.base.noise = NoiseDistribution::kUniform;
  s.base.noise_spec.correlation = 0.3;
  s.base.noise_spec.diag_spread = 4.0;
  const StudyResult r = run_study(s);
  const Eigen::MatrixXd N = s.base.block.N();
  const Eigen::MatrixXd R = study_test_documented_R(0.02, 4.0, 0.3, 8);
  const Eigen::MatrixXd G_ls = (N.transpose() * N).ldlt().solve(N.transpose());
  // Uniform draws have kurtosis 1.8, so a variance estimate's relative SE is √(0.8/n) rather than
  // √(2/n); the √(2/n) bound used here is the looser one. 5 SE.
  const double tol = 5.0 * std::sqrt(2.0 / counted(s));
  EXPECT_NEAR(stats(r.points[0], BankEstimator::kLeastSquares).mean_variance_m2ps4 / mean_variance(G_ls, R),
              1.0, tol);
}

TEST(Study, ExplicitRAndSpecErrorsNameTheField) {
  ChannelNoiseSpec spec;
  spec.correlation = -0.5;
  try {
    channel_covariance(spec, 6);
    ADD_FAILURE() << "ρ = −0.5 for 6 channels was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("noise.correlation"), std::string::npos) << e.what();
  }
  spec = {};
  spec.R_m2ps4 = MatNN::Identity(4, 4);
  EXPECT_THROW(channel_covariance(spec, 6), std::invalid_argument);
  spec = {};
  spec.r_norm_m2ps4 = 1e-4;
  spec.diag_spread = 9.0;
  const MatNN R = channel_covariance(spec, 6);
  EXPECT_NEAR(Eigen::SelfAdjointEigenSolver<MatNN>(R).eigenvalues().maxCoeff(), 1e-4, 1e-16);
  EXPECT_NEAR(R.diagonal().maxCoeff() / R.diagonal().minCoeff(), 9.0, 1e-9);
}

/// Steady-state posterior variance p and gain k of the scalar random-walk filter with step
/// variance d and measurement variance r: p⁻ = p + d, k = p⁻/(p⁻ + r), p = (1 − k)p⁻.
void scalar_steady_state(double d, double r, double& p, double& k) {
  const double pm = (d + std::sqrt(d * d + 4.0 * d * r)) / 2.0;  // p⁻ solves p⁻² − d·p⁻ − d·r = 0
  k = pm / (pm + r);
  p = (1.0 - k) * pm;
}

TEST(Study, KalmanVarianceOnARandomWalkIsItsSteadyStateCovariance) {
  // n4-octa has NᵀN = (8/3)·I, so with R = σ²I the filter decouples into three scalar filters
  // whose measurement variance is 3σ²/8.
  StudyDefinition s = base_study("n4-octa", 0.01);
  const double d = 1e-6;
  s.base.D = d * Mat3::Identity();
  s.base.samples_per_run = 1500;
  s.base.warmup_samples = 300;  // the gain settles within a few 1/k ≈ 10 samples
  const StudyResult r = run_study(s);
  const Eigen::MatrixXd N = s.base.block.N();
  ASSERT_TRUE((N.transpose() * N).isApprox(8.0 / 3.0 * Eigen::Matrix3d::Identity(), 1e-12));
  double p = 0.0;
  double k = 0.0;
  scalar_steady_state(d, 3.0 * 1e-4 / 8.0, p, k);
  // The filter's errors are an AR(1) sequence with coefficient 1 − k, so the effective count is
  // n·k/(2 − k); relative SE of the variance √(2/n_eff), 5 SE.
  const double n_eff = counted(s) * k / (2.0 - k);
  const double tol = 5.0 * std::sqrt(2.0 / n_eff);
  const EstimatorStats& kf = stats(r.points[0], BankEstimator::kKalman);
  EXPECT_NEAR(kf.mean_variance_m2ps4 / p, 1.0, tol) << "k = " << k;
  EXPECT_LT(kf.variance_ratio_to_ls, 0.5);
}

TEST(Study, HarmonicResponseMatchesTheFiltersTransferFunction) {
  StudyDefinition s = base_study("n4-octa", 0.01);
  s.base.rate_hz = 200.0;
  s.base.samples_per_run = 2000;
  s.base.warmup_samples = 200;
  const double d = 1e-5;
  s.base.kalman_D = d * Mat3::Identity();
  s.base.input.harmonics.push_back({.axis = 0, .amplitude_mps2 = 1.0, .frequency_hz = 5.0, .phase_rad = 0.3});
  s.sweep.parameter = SweepParameter::kInputFrequency;
  s.sweep.values = {2.0, 10.0};
  const StudyResult r = run_study(s);
  double p = 0.0;
  double k = 0.0;
  scalar_steady_state(d, 3.0 * 1e-4 / 8.0, p, k);
  for (std::size_t j = 0; j < 2; ++j) {
    const double f = s.sweep.values[j];
    const double w = 2.0 * kPi * f / s.base.rate_hz;
    // x_k = x_{k−1} + k(y_k − x_{k−1}): H(z) = k / (1 − (1 − k)z⁻¹).
    const std::complex<double> H = k / (1.0 - (1.0 - k) * std::exp(std::complex<double>(0.0, -w)));
    const double lag_s = -std::arg(H) / (2.0 * kPi * f);
    const HarmonicResponse& kf = stats(r.points[j], BankEstimator::kKalman).harmonics.at(0);
    const HarmonicResponse& ls = stats(r.points[j], BankEstimator::kLeastSquares).harmonics.at(0);
    // The fit's amplitude error is about σ_e·√(2/n) with σ_e ≈ 6 mm/s² and n = 36 000
    // samples: 5e-5 of a 1 m/s² amplitude; the bounds are 20 times that.
    EXPECT_NEAR(kf.gain, std::abs(H), 1e-3) << f << " Hz";
    EXPECT_NEAR(kf.lag_s, lag_s, 1e-3 / (2.0 * kPi * f)) << f << " Hz";
    EXPECT_NEAR(ls.gain, 1.0, 1e-3);
    EXPECT_NEAR(ls.lag_s, 0.0, 1e-3 / (2.0 * kPi * f));
  }
  EXPECT_GT(stats(r.points[1], BankEstimator::kKalman).harmonics[0].lag_s, 0.0);
}

TEST(Study, ALagBehindADeterministicInputIsSystematicErrorNotVariance) {
  StudyDefinition s = base_study("n4-octa", 0.01);
  s.base.kalman_D = 1e-6 * Mat3::Identity();
  s.base.input.harmonics.push_back({.axis = 0, .amplitude_mps2 = 1.0, .frequency_hz = 5.0, .phase_rad = 0.0});
  const StudyResult r = run_study(s);
  const EstimatorStats& kf = stats(r.points[0], BankEstimator::kKalman);
  const EstimatorStats& ls = stats(r.points[0], BankEstimator::kLeastSquares);
  double p = 0.0;
  double k = 0.0;
  scalar_steady_state(1e-6, 3.0 * 1e-4 / 8.0, p, k);
  // The same lag in every run: x's error is a sinusoid of amplitude |1 − H|, rms |1 − H|/√2.
  const double w = 2.0 * kPi * 5.0 / s.base.rate_hz;
  const std::complex<double> H = k / (1.0 - (1.0 - k) * std::exp(std::complex<double>(0.0, -w)));
  EXPECT_NEAR(kf.axis[0].systematic_rms_mps2, std::abs(1.0 - H) / std::sqrt(2.0), 0.02 * std::abs(1.0 - H));
  // Its variance is the measurement noise through the filter alone (the truth has no process
  // noise): x_k = (1 − k)x_{k−1} + k·v_k gives k·r/(2 − k). 5 SE as in the random-walk test.
  const double r_eff = 3.0 * 1e-4 / 8.0;
  EXPECT_NEAR(kf.axis[0].variance_m2ps4 / (k * r_eff / (2.0 - k)), 1.0,
              5.0 * std::sqrt(2.0 / (counted(s) * k / (2.0 - k))));
  // LS has no systematic error beyond noise: its floor is removed.
  EXPECT_LT(ls.systematic_rms_mps2, 3.0 * std::sqrt(ls.mean_variance_m2ps4 / s.runs));
}

TEST(Study, AShapedRandomInputLeavesTheLinearEstimatorsUntouchedButNotTheKalmanFilter) {
  StudyDefinition still = base_study("n4-octa", 0.01);
  StudyDefinition moving = still;
  moving.base.input.random.push_back({.axis = 1, .psd = MarkovPsd(0.5, 0.2).rational()});
  const StudyResult a = run_study(still);
  const StudyResult b = run_study(moving);
  // Same seeds, same measurement-noise stream: the LS error is the same noise mapped by the same
  // gain, whatever the truth does (the readings are linear in it).
  EXPECT_NEAR(stats(b.points[0], BankEstimator::kLeastSquares).mean_variance_m2ps4 /
                  stats(a.points[0], BankEstimator::kLeastSquares).mean_variance_m2ps4,
              1.0, 1e-9);
  EXPECT_GT(stats(b.points[0], BankEstimator::kKalman).mean_variance_m2ps4,
            10.0 * stats(a.points[0], BankEstimator::kKalman).mean_variance_m2ps4);
}

TEST(Study, AUnitsSensorErrorsBiasLeastSquaresAndTheNetTrainedOnTheUnitLearnsThem) {
  StudyDefinition s = base_study("n6-cone", 0.01);
  s.base.sensor_errors = {.scale_rms = 0.01, .misalignment_rms_rad = 0.01, .bias_rms_mps2 = 0.05};
  s.base.net_training.sample_count = 2000;
  // The detector would flag the uncalibrated unit's biases and exclude sensors; here the
  // estimators are compared on every channel.
  s.base.fdi_excludes = false;
  const StudyResult r = run_study(s);
  EXPECT_GT(r.points[0].fdi.alarms, 0) << "a 5σ bias per channel should alarm the detector";
  const EstimatorStats& ls = stats(r.points[0], BankEstimator::kLeastSquares);
  const EstimatorStats& nn = stats(r.points[0], BankEstimator::kNeuralNet);
  // LS sees bias ~ (NᵀN)⁻¹Nᵀ(δN·g + b): tens of mm/s², hundreds of SEs.
  EXPECT_GT(ls.bias_norm_mps2, 50.0 * ls.axis[2].bias_se_mps2);
  // The truth is constant, so the systematic error is the bias.
  EXPECT_NEAR(ls.systematic_rms_mps2 / ls.bias_norm_mps2, 1.0, 0.01);
  // The net's affine map fitted on 2000 samples leaves a residual bias ~ σ/√2000·|f|/σ_f ≈ 1e-3.
  EXPECT_LT(nn.bias_norm_mps2, 0.1 * ls.bias_norm_mps2);
  EXPECT_NEAR(nn.variance_ratio_to_ls, 1.0, 0.2);
}

TEST(Study, DetectorIsolatesAnInjectedFaultAndRaisesFewFalseAlarms) {
  StudyDefinition s = base_study("n6-cone", 0.01);
  s.base.fault = StudyFault{.sensor = 2, .step_sigma = 10.0, .onset_s = 3.0};
  s.base.samples_per_run = 500;
  const StudyResult r = run_study(s);
  const FdiStats& f = r.points[0].fdi;
  EXPECT_EQ(f.correct_isolations, s.runs);
  EXPECT_EQ(f.false_isolations, 0);
  // A 10σ step is isolated within a handful of samples (the FDI tests: ≤ 8 at 2 kHz).
  EXPECT_LT(f.mean_isolation_delay_s, 0.1);
  // 20 runs × 300 samples before onset at p_fa = 1e-3: expect 6 alarms, Poisson; 25 would be
  // beyond 5σ.
  EXPECT_LT(f.false_alarms, 25);
  // After exclusion the estimators recover: LS still has a sane variance overall.
  EXPECT_TRUE(std::isfinite(stats(r.points[0], BankEstimator::kLeastSquares).mean_variance_m2ps4));
}

TEST(Study, FailedSensorsSweepNarrowsTheMaskAndRaisesTheVariance) {
  StudyDefinition s = base_study("n6-cone", 0.01);
  s.sweep.parameter = SweepParameter::kFailedSensors;
  s.sweep.failed_sets = {{}, {0}, {0, 3}};
  const StudyResult r = run_study(s);
  ASSERT_EQ(r.points.size(), 3U);
  EXPECT_EQ(r.points[1].label, "S1");
  EXPECT_EQ(r.points[2].label, "S1+S4");
  const double v0 = stats(r.points[0], BankEstimator::kLeastSquares).mean_variance_m2ps4;
  const double v2 = stats(r.points[2], BankEstimator::kLeastSquares).mean_variance_m2ps4;
  EXPECT_GT(v2, 1.3 * v0);
  StudyDefinition bad = base_study("n4-octa", 0.01);
  bad.base.failed_sensors = {0, 1, 2};  // one dual-axis sensor left: two axes
  try {
    validate(bad);
    ADD_FAILURE() << "an unobservable failure set was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("do not span 3 axes"), std::string::npos) << e.what();
  }
}

TEST(Study, TheNumbersDoNotDependOnHowTheRunsAreScheduled) {
  StudyDefinition s = base_study("n4-octa", 0.01);
  s.runs = 6;
  s.sweep.parameter = SweepParameter::kRNorm;
  s.sweep.values = {1e-5, 1e-3};
  s.base.input.random.push_back({.axis = 0, .psd = MarkovPsd(0.2, 0.5).rational()});
  const StudyResult a = run_study(s);
  // Backwards, as a pool might hand them out.
  const StudyResult b = run_study(s, [](int count, const std::function<void(int)>& task) {
    for (int i = count - 1; i >= 0; --i) task(i);
  });
  ASSERT_EQ(a.points.size(), b.points.size());
  for (std::size_t j = 0; j < a.points.size(); ++j) {
    for (std::size_t e = 0; e < kBankEstimatorCount; ++e) {
      for (std::size_t ax = 0; ax < 3; ++ax) {
        EXPECT_EQ(a.points[j].estimators[e].axis[ax].bias_mps2, b.points[j].estimators[e].axis[ax].bias_mps2);
        EXPECT_EQ(a.points[j].estimators[e].axis[ax].variance_m2ps4,
                  b.points[j].estimators[e].axis[ax].variance_m2ps4);
      }
    }
  }
}

TEST(Study, DiagonalOnlyMlHasTheCovarianceOfLeastSquaresWithTheWrongWeights) {
  StudyDefinition s = base_study("n6-cone", 0.01);
  s.base.noise_spec.diag_spread = 16.0;
  s.base.noise_spec.correlation = 0.6;
  EstimatorVariant diag{.kind = VariantKind::kDiagonalMl, .name = "", .kalman_D = Mat3::Zero(), .kalman_closure = false};
  diag.name = default_variant_name(diag);
  s.base.variants = {diag};
  const StudyResult r = run_study(s);
  ASSERT_EQ(r.points[0].variants.size(), 1U);
  EXPECT_EQ(r.points[0].variants[0].name, "max-likelihood(diagonal)");
  const Eigen::MatrixXd N = s.base.block.N();
  const Eigen::MatrixXd R = channel_covariance(s.base.noise_spec, 6);
  // f̂ = (NᵀWN)⁻¹NᵀW·y has covariance (NᵀWN)⁻¹NᵀW·R·WN(NᵀWN)⁻¹: W = I is LS, W = R⁻¹ the full
  // ML, W = diag(R)⁻¹ the ML that ignores the correlation.
  const auto sandwich = [&](const Eigen::MatrixXd& W) {
    const Eigen::MatrixXd G = (N.transpose() * W * N).ldlt().solve(N.transpose() * W);
    return mean_variance(G, R);
  };
  const double v_ls = sandwich(Eigen::MatrixXd::Identity(6, 6));
  const double v_ml = sandwich(R.inverse());
  const Eigen::MatrixXd W_diag = R.diagonal().cwiseInverse().asDiagonal();
  const double v_diag = sandwich(W_diag);
  // The three differ by far more than the tolerance below, so the check tells them apart.
  ASSERT_GT(std::abs(v_diag / v_ls - 1.0), 0.2);
  ASSERT_GT(std::abs(v_diag / v_ml - 1.0), 0.2);
  // Independent readings: each axis's sample variance from `counted` errors has relative SE
  // √(2/n), as in the LS/ML test above; 5 SE.
  const double tol = 5.0 * std::sqrt(2.0 / counted(s));
  const StudyPoint& p = r.points[0];
  EXPECT_NEAR(p.variants[0].mean_variance_m2ps4 / v_diag, 1.0, tol);
  EXPECT_NEAR(stats(p, BankEstimator::kLeastSquares).mean_variance_m2ps4 / v_ls, 1.0, tol);
  EXPECT_NEAR(stats(p, BankEstimator::kMaxLikelihood).mean_variance_m2ps4 / v_ml, 1.0, tol);
  // The ratio to LS shares each run's noise; its SE (from the per-run ratios) is what the
  // comparison with the closed-form ratio must respect, 5 of them.
  EXPECT_NEAR(p.variants[0].variance_ratio_to_ls, v_diag / v_ls, 5.0 * p.variants[0].variance_ratio_se);
  EXPECT_GT(p.variants[0].variance_ratio_se, 0.0);
}

/// Scalar steady state of the random-walk filter (see scalar_steady_state) and its predicted
/// gain p⁻ (before the update).
double scalar_prior(double d, double r) { return (d + std::sqrt(d * d + 4.0 * d * r)) / 2.0; }

/// x̂ₖ = x̂ₖ₋₁ + k(yₖ − x̂ₖ₋₁) at ω rad per sample: H = k / (1 − (1 − k)e^(−iω)).
std::complex<double> scalar_response(double k, double w) {
  return k / (1.0 - (1.0 - k) * std::exp(std::complex<double>(0.0, -w)));
}

/// Response time of the scalar filter to a step: the rule on (1 − k)^(j+1), computed here
/// from the rule's own statement.
double scalar_step_time(double k, double dt) {
  double before = 1.0;
  for (int j = 0; j < 100000; ++j) {
    const double now = std::pow(1.0 - k, j + 1);
    if (now <= 0.1) return j == 0 ? 0.0 : (j - 1 + (before - 0.1) / (before - now)) * dt;
    before = now;
  }
  return std::nan("");
}

TEST(StudyTheory, StepResponseTimeInterpolatesTheTenPercentCrossing) {
  const std::vector<double> halving{0.5, 0.25, 0.125, 0.0625};
  int j = -2;
  // Crossing between the 3rd and 4th samples: 2 + (0.125 − 0.1)/(0.125 − 0.0625) samples.
  EXPECT_NEAR(step_response_time(halving, 0.01, &j), (2.0 + 0.4) * 0.01, 1e-15);
  EXPECT_EQ(j, 3);
  EXPECT_EQ(step_response_time(std::vector<double>{0.05, 0.0}, 0.01, &j), 0.0);
  EXPECT_EQ(j, 0);
  EXPECT_TRUE(std::isnan(step_response_time(std::vector<double>{0.5, 0.3}, 0.01, &j)));
  EXPECT_EQ(j, -1);
}

TEST(StudyTheory, KalmanSteadyStateIsTheScalarRiccatiSolutionOnADecoupledBlock) {
  const Block block = make_preset("n4-octa");
  const MatN3 N = block.N();
  const double dt = 0.01;
  for (const double sigma : {0.001, 0.01, 0.1}) {
    for (const double d : {1e-8, 2.8e-5, 1e-2}) {
      const MatNN R = MatNN::Identity(8, 8) * sigma * sigma;
      const KalmanSteadyState ss = kalman_steady_state(N, R, d * Mat3::Identity());
      // NᵀR⁻¹N = (8/(3σ²))·I: three scalar filters of measurement variance r = 3σ²/8.
      const double r = 3.0 * sigma * sigma / 8.0;
      const double pm = scalar_prior(d, r);
      const double k = pm / (pm + r);
      const std::string at = "σ = " + std::to_string(sigma) + ", d = " + std::to_string(d);
      EXPECT_LT((ss.P_prior_inB - pm * Mat3::Identity()).norm(), 1e-9 * pm) << at;
      EXPECT_LT((ss.P_inB - (1.0 - k) * pm * Mat3::Identity()).norm(), 1e-9 * pm) << at;
      EXPECT_LT((ss.KM - k * Mat3::Identity()).norm(), 1e-9) << at;
      EXPECT_LT(ss.iterations, 64) << at;
      EXPECT_NEAR(steady_state_low_frequency_lag(ss, dt)(1), (1.0 - k) / k * dt, 1e-9 * (1.0 - k) / k * dt) << at;
      for (const double f : {0.5, 5.0, 40.0}) {
        const std::complex<double> H = scalar_response(k, 2.0 * kPi * f * dt);
        const HarmonicResponse h = steady_state_harmonic(ss, 0, f, dt);
        EXPECT_NEAR(h.gain, std::abs(H), 1e-9) << at << ", " << f << " Hz";
        EXPECT_NEAR(h.lag_s, -std::arg(H) / (2.0 * kPi * f), 1e-9 / f) << at << ", " << f << " Hz";
      }
      EXPECT_NEAR(steady_state_step_response_time(ss, 2, dt, 100000), scalar_step_time(k, dt), 1e-9) << at;
    }
  }
  EXPECT_THROW(kalman_steady_state(N, MatNN::Identity(8, 8), Mat3::Zero()), std::invalid_argument);
}

TEST(StudyTheory, KalmanSteadyStateIsWhereTheFilterItselfSettlesOnACoupledBlock) {
  // Unequal, correlated channels and an anisotropic D: nothing decouples, so the check is the
  // filter of kalman.hpp run until its covariance stops changing (P ← (I + (P + D)H)⁻¹(P + D)
  // contracts by (1 − k)² a step; 20 000 steps at k ≥ 0.05 leave nothing of the start).
  const Block block = make_preset("n6-cone");
  ChannelNoiseSpec spec;
  spec.diag_spread = 4.0;
  spec.correlation = 0.3;
  const MatNN R = channel_covariance(spec, 6);
  Mat3 D = Mat3::Zero();
  D.diagonal() << 1e-6, 1e-5, 1e-4;
  D(0, 1) = D(1, 0) = 2e-7;
  const KalmanSteadyState ss = kalman_steady_state(block.N(), R, D);
  const Mat3 H = block.N().transpose() * R.llt().solve(block.N());
  const Mat3 P_next = (Mat3::Identity() + ss.P_prior_inB * H).partialPivLu().solve(ss.P_prior_inB) + D;
  EXPECT_LT((P_next - ss.P_prior_inB).norm(), 1e-12 * ss.P_prior_inB.norm());

  KalmanOptions options;
  options.D_inB = D;
  Kalman kf(block, ChannelNoise::correlated(R), options);
  const Measurement m{block.N() * Vec3(0.0, 0.0, kGravity), block.all_channels()};
  Estimate out;
  for (int k = 0; k < 20000; ++k) ASSERT_EQ(kf.update(m, 0.01, out), Status::kOk);
  EXPECT_LT((kf.P_inB() - ss.P_inB).norm(), 1e-9 * ss.P_inB.norm());
  EXPECT_LT((kf.gain() - ss.K).norm(), 1e-9 * ss.K.norm());
}

TEST(Study, KalmanLagAndStepResponseOverRNormMatchTheScalarSteadyState) {
  StudyDefinition s = base_study("n4-octa", 0.01);
  s.base.samples_per_run = 800;
  s.base.warmup_samples = 100;
  const double d = 2.8e-5;
  s.base.kalman_D = d * Mat3::Identity();
  s.base.input.harmonics.push_back({.axis = 0, .amplitude_mps2 = 1.0, .frequency_hz = 1.0, .phase_rad = 0.0});
  s.base.input.piecewise = PiecewiseInput{.t_s = {0.0, 4.0}, .f_inB = {Vec3::Zero(), Vec3(0.0, 1.0, 0.0)}, .linear = false};
  s.sweep.parameter = SweepParameter::kRNorm;
  s.sweep.values = {1e-4, 1e-2};
  const StudyResult r = run_study(s);
  const double dt = 1.0 / s.base.rate_hz;
  const double n = counted(s);
  for (std::size_t j = 0; j < 2; ++j) {
    const StudyPoint& p = r.points[j];
    const double rr = 3.0 * s.sweep.values[j] / 8.0;  // R = ‖R‖·I on n4-octa
    const double pm = scalar_prior(d, rr);
    const double k = pm / (pm + rr);
    const double w = 2.0 * kPi * 1.0 * dt;
    const std::complex<double> H = scalar_response(k, w);
    const EstimatorStats& kf = stats(p, BankEstimator::kKalman);
    const EstimatorStats& ls = stats(p, BankEstimator::kLeastSquares);

    // The closed form the report quotes is the scalar one.
    ASSERT_TRUE(p.kalman_prediction.has_value());
    EXPECT_NEAR(p.kalman_prediction->steady_gain(0), k, 1e-9);
    EXPECT_NEAR(p.kalman_prediction->harmonics.at(0).lag_s, -std::arg(H) / w * dt, 1e-9);
    EXPECT_NEAR(p.kalman_prediction->steps.at(0).response_time_s, scalar_step_time(k, dt), 1e-9);

    // The fitted phase: the filter's error is AR(1), innovation k²r, with spectral density
    // S(ω) = k²r/|1 − (1 − k)e^(−iω)|² per sample at the fit's frequency; a sinusoid fitted to n
    // samples then has amplitude SE √(2S/n), phase SE that over |H|·amplitude. 5 SE.
    const double S = k * k * rr / std::norm(1.0 - (1.0 - k) * std::exp(std::complex<double>(0.0, -w)));
    const double lag_se = std::sqrt(2.0 * S / n) / std::abs(H) / (2.0 * kPi * 1.0);
    const HarmonicResponse& h = kf.harmonics.at(0);
    EXPECT_NEAR(h.lag_s, -std::arg(H) / w * dt, 5.0 * lag_se) << p.label;
    EXPECT_NEAR(h.gain, std::abs(H), 5.0 * lag_se * 2.0 * kPi) << p.label;
    // The engine's SE, from the run-by-run fits, is that SE within the scatter of an SE from 20
    // runs (±16 % at 1 SE) and the approximation of the formula: a factor 2 either way.
    EXPECT_GT(h.lag_se_s, 0.5 * lag_se) << p.label;
    EXPECT_LT(h.lag_se_s, 2.0 * lag_se) << p.label;
    EXPECT_NEAR(ls.harmonics.at(0).lag_s, 0.0, 5.0 * std::sqrt(2.0 * rr / n) / (2.0 * kPi));

    // The step on y at 4 s: the ensemble mean of 20 runs has noise σ_e/√runs, σ_e² = kr/(2 − k);
    // at the crossing it moves by remaining[j−1] − remaining[j] ≈ k·0.1 of the step a sample,
    // so the time's SE is about dt·(σ_e/√runs)/(step·k·0.1). 5 SE, plus 1e-9 s where it is ~0.
    ASSERT_EQ(kf.steps.size(), 1U);
    const StepResponse& st = kf.steps[0];
    EXPECT_EQ(st.axis, 1);
    EXPECT_EQ(st.t_step_s, 4.0);
    EXPECT_EQ(st.step_mps2, 1.0);
    const double t_se = dt * std::sqrt(k * rr / (2.0 - k) / s.runs) / (k * 0.1);
    EXPECT_NEAR(st.response_time_s, scalar_step_time(k, dt), 5.0 * t_se + 1e-9) << p.label;
    EXPECT_EQ(ls.steps.at(0).response_time_s, 0.0) << "least squares sees the step at once";
  }
  // The inertia: k falls as ‖R‖ grows, so the lag and the response time grow.
  EXPECT_GT(stats(r.points[1], BankEstimator::kKalman).harmonics[0].lag_s,
            5.0 * stats(r.points[0], BankEstimator::kKalman).harmonics[0].lag_s);
}

TEST(Study, KalmanVariantsWithAFixedDHaveTheMismatchedFiltersError) {
  StudyDefinition s = base_study("n4-octa", 0.01);
  s.runs = 30;
  s.base.samples_per_run = 1500;
  s.base.warmup_samples = 200;
  const double d_true = 1e-5;
  s.base.D = d_true * Mat3::Identity();  // the bank's filter gets the truth's D
  for (const double d : {1e-6, 1e-4}) {
    EstimatorVariant v{.kind = VariantKind::kKalman, .name = "", .kalman_D = d * Mat3::Identity(), .kalman_closure = false};
    v.name = default_variant_name(v);
    s.base.variants.push_back(v);
  }
  const StudyResult r = run_study(s);
  const StudyPoint& p = r.points[0];
  ASSERT_EQ(p.variants.size(), 2U);
  EXPECT_EQ(p.variants[0].name, "kalman(d=1e-06)");
  EXPECT_EQ(p.kalman_d_norm_m2ps4, d_true);
  const double rr = 3.0 * 1e-4 / 8.0;
  const auto check = [&](const EstimatorStats& e, double d_filter) {
    const double pm = scalar_prior(d_filter, rr);
    const double k = pm / (pm + rr);
    // e_k = (1 − k)(e_{k−1} − w_k) + k·v_k: V = ((1 − k)²d_true + k²r)/(k(2 − k)); it is p
    // when the filter's d is the truth's.
    const double V = ((1.0 - k) * (1.0 - k) * d_true + k * k * rr) / (k * (2.0 - k));
    // An AR(1) error of coefficient a = 1 − k: its sample variance has the SE of
    // n(1 − a²)/(1 + a²) independent values. 5 SE.
    const double a = 1.0 - k;
    const double n_eff = counted(s) * (1.0 - a * a) / (1.0 + a * a);
    EXPECT_NEAR(e.mean_variance_m2ps4 / V, 1.0, 5.0 * std::sqrt(2.0 / n_eff)) << e.name;
    // A random walk is no deterministic input: nothing systematic beyond noise, so the mean
    // square error is the variance, and the runs' mean square errors average to it (they differ
    // only by the clamp of the systematic part at 0: at most variance/runs).
    EXPECT_NEAR(e.mse_m2ps4 / e.mean_variance_m2ps4, 1.0, 3.0 / s.runs) << e.name;
    ASSERT_EQ(e.run_mse_m2ps4.size(), static_cast<std::size_t>(s.runs));
    double mean = 0.0;
    for (const double x : e.run_mse_m2ps4) mean += x / s.runs;
    EXPECT_NEAR(mean / e.mse_m2ps4, 1.0, 1.0 / s.runs) << e.name;
  };
  check(stats(p, BankEstimator::kKalman), d_true);
  check(p.variants[0], 1e-6);
  check(p.variants[1], 1e-4);
}

TEST(Study, VariantsAreValidatedByName) {
  StudyDefinition s = base_study("n4-octa", 0.01);
  s.base.variants = {{.kind = VariantKind::kDiagonalMl, .name = "least-squares", .kalman_D = Mat3::Zero(), .kalman_closure = false}};
  try {
    validate(s);
    ADD_FAILURE() << "a variant named like a bank estimator was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("variant[0] name = least-squares"), std::string::npos) << e.what();
  }
  s.base.variants = {{.kind = VariantKind::kKalman, .name = "k", .kalman_D = Mat3::Identity(), .kalman_closure = false},
                     {.kind = VariantKind::kKalman, .name = "k", .kalman_D = Mat3::Identity(), .kalman_closure = false}};
  EXPECT_THROW(validate(s), std::invalid_argument);
  s.base.variants = {{.kind = VariantKind::kKalman, .name = "k", .kalman_D = -Mat3::Identity(), .kalman_closure = false}};
  try {
    validate(s);
    ADD_FAILURE() << "a negative D was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("positive semidefinite"), std::string::npos) << e.what();
  }
}

TEST(Study, ValidationNamesTheStudyAndTheField) {
  StudyDefinition s = base_study("n4-octa", 0.01);
  s.base.warmup_samples = s.base.samples_per_run;
  try {
    validate(s);
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("study \"test\": warmup_samples"), std::string::npos) << e.what();
  }
  s = base_study("n4-octa", 0.01);
  s.base.input.harmonics.push_back({.axis = 0, .amplitude_mps2 = 1.0, .frequency_hz = 60.0, .phase_rad = 0.0});
  try {
    validate(s);
    ADD_FAILURE();
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("rate/2 = 50"), std::string::npos) << e.what();
  }
  s = base_study("n4-octa", 0.01);
  s.sweep.parameter = SweepParameter::kInputFrequency;
  s.sweep.values = {1.0};
  EXPECT_THROW(validate(s), std::invalid_argument);  // no harmonic to move
}

}  // namespace
}  // namespace redlab::estimators
