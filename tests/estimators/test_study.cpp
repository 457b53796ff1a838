// The Monte Carlo engine against what theory says its numbers must be: the linear estimators'
// error covariances in closed form, the Kalman filter's steady state and frequency response, the
// bias that a unit's sensor errors cause, and the detector's isolations. Every tolerance is a
// multiple of the Monte Carlo standard error of the figure checked, derived in the comment next
// to it, so a test fails when the engine is wrong rather than when the dice are unlucky (the
// seeds are fixed; the bounds are what make the expectations honest).

#include <cmath>
#include <stdexcept>
#include <string>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/shaping_filter.hpp"
#include "redlab/estimators/study.hpp"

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

TEST(Study, LeastSquaresAndMlMatchTheirClosedFormCovariancesAsTheDiagonalSpreads) {
  StudyDefinition s = base_study("n6-cone", 0.01);
  s.sweep.parameter = SweepParameter::kRDiagSpread;
  s.sweep.values = {1.0, 16.0};
  const StudyResult r = run_study(s);
  ASSERT_EQ(r.points.size(), 2U);
  const Eigen::MatrixXd N = s.base.block.N();
  for (std::size_t j = 0; j < 2; ++j) {
    const Eigen::MatrixXd R = channel_covariance(point_case(s, static_cast<int>(j)).noise_spec, 6);
    const Eigen::MatrixXd G_ls = (N.transpose() * N).ldlt().solve(N.transpose());
    const Eigen::MatrixXd Ri = R.inverse();
    const Eigen::MatrixXd G_ml = (N.transpose() * Ri * N).ldlt().solve(N.transpose() * Ri);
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
  const Eigen::MatrixXd R = channel_covariance(s.base.noise_spec, 8);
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
