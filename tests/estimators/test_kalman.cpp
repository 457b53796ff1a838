#include "redlab/estimators/kalman.hpp"

#include <cmath>
#include <stdexcept>
#include <vector>

#include <Eigen/Eigenvalues>
#include <gtest/gtest.h>

#include "redlab/estimators/least_squares.hpp"
#include "sim_support.hpp"
#include "estimator_test_values.hpp"

namespace redlab::estimators {
namespace {

using test::ChannelSimulator;

using test_values::kTiltedGravity_inB;
constexpr double kQ = kDefaultKalmanProcessNoise_m2ps4;

/// Steady state of the default filter (A = B = I, D = q·I), from the closed-form scalar Riccati
/// solution along each eigenvector of F = NᵀR⁻¹N (with A = I and an isotropic D every matrix of
/// the recursion is a function of F, so the directions decouple). Along eigenvalue λ, with
/// r = 1/λ the least-squares variance in that direction:
///   posterior p solves p = (p+q)·r/(p+q+r), i.e. p = (−q + √(q² + 4qr))/2;
///   gain k = (p+q)/(p+q+r) = p/r;
///   static truth (the filter assumes a random walk that is not there): e' = (1−k)e − k·v, so
///   Var e = k²r/(1 − (1−k)²) = k·r/(2−k);
///   ramp of rate ρ per step: steady lag ρ·(1−k)/k.
struct SteadyState {
  Mat3 P_inB;               ///< filter covariance ((m/s²)²), exact for a random-walk truth
  Mat3 static_error_inB;    ///< error covariance for a constant truth ((m/s²)²)
  Mat3 lag_per_rate;        ///< steady lag = lag_per_rate · ramp rate (dimensionless, steps)
};
SteadyState steady_state(const Block& block, const MatNN& R, double q) {
  const Eigen::MatrixXd N = block.N();
  const Eigen::MatrixXd Rd = R;
  const Eigen::Matrix3d F = N.transpose() * Rd.inverse() * N;
  const Eigen::SelfAdjointEigenSolver<Mat3> eig(F);
  Vec3 p;
  Vec3 s;
  Vec3 lag;
  for (int i = 0; i < 3; ++i) {
    const double r = 1.0 / eig.eigenvalues()(i);
    p(i) = 0.5 * (-q + std::sqrt(q * q + 4.0 * q * r));
    const double k = p(i) / r;
    s(i) = k * r / (2.0 - k);
    lag(i) = (1.0 - k) / k;
  }
  const Mat3& V = eig.eigenvectors();
  return {V * p.asDiagonal() * V.transpose(), V * s.asDiagonal() * V.transpose(),
          V * lag.asDiagonal() * V.transpose()};
}

/// Whitened covariance L⁻¹ΣL⁻ᵀ for P = LLᵀ; I when Σ = P.
Mat3 whiten(const Mat3& Sigma, const Mat3& P) {
  const Eigen::LLT<Mat3> llt(P);
  const Mat3 Linv = llt.matrixL().solve(Mat3::Identity());
  return Linv * Sigma * Linv.transpose();
}

/// Monte Carlo of the default filter: `runs` independent runs of `steps` samples each; returns
/// the errors at the last step (one per run, so they are independent) with the filter's P.
/// `increment` maps the step index to the truth's change over that step (m/s²).
template <typename Increment>
test::ErrorStats final_errors(const Block& block, const MatNN& R, const Vec3& f0_inB, int runs,
                              int steps, std::uint64_t seed, Increment increment,
                              Mat3* final_P = nullptr) {
  Kalman kf(block, ChannelNoise::correlated(R));
  ChannelSimulator sim(block, R, seed);
  test::ErrorStats stats;
  Measurement m;
  m.mask = block.all_channels();
  Estimate out;
  for (int run = 0; run < runs; ++run) {
    kf.reset();
    Vec3 truth = f0_inB;
    for (int k = 0; k < steps; ++k) {
      if (k > 0) {
        truth += increment(sim, k);
      }
      m.y = sim.readings(truth);
      EXPECT_EQ(kf.update(m, 0.01, out), Status::kOk);
    }
    stats.add(out.f_inB - truth, out.P_inB);
  }
  if (final_P != nullptr) {
    *final_P = out.P_inB;
  }
  return stats;
}

/// Runs and steps of the covariance tests. After 60 steps P is within 0.1% of its fixed point
/// (the distance contracts by about (1−k)² ≈ 0.88 per step, k ≈ 0.06 with this noise), far
/// inside the Monte Carlo tolerances. 3000 independent final errors: whitened-covariance entries have sd √(2/3000) = 0.026 on the
/// diagonal and √(1/3000) = 0.018 off it, so 0.12 is > 4.5 sd; the mean NEES has sd
/// √(6/3000) = 0.045, so 0.2 is > 4 sd.
constexpr int kRuns = 3000;
constexpr int kSteps = 60;

class KalmanMonteCarlo : public ::testing::TestWithParam<const char*> {};

TEST_P(KalmanMonteCarlo, ErrorCovarianceMatchesItsOwnPAndTheRiccatiSolutionOnARandomWalk) {
  // When the truth is the random walk the filter models (increments ~ N(0, D)), the filter is
  // optimal and P is the error covariance at every step.
  const Block block = make_preset(GetParam());
  const MatNN R = test::spread_correlated_R(block.channel_count());
  const Mat3 D = Mat3::Identity() * kQ;
  Mat3 P_final;
  const test::ErrorStats e = final_errors(
      block, R, kTiltedGravity_inB, kRuns, kSteps, 0x5eed0021,
      [&](ChannelSimulator& sim, int) { return sim.gaussian3(Vec3::Zero(), D); }, &P_final);
  EXPECT_NEAR(e.mean_nees(), 3.0, 0.2);
  EXPECT_LT((whiten(e.second_moment(), P_final) - Mat3::Identity()).cwiseAbs().maxCoeff(), 0.12);
}

TEST_P(KalmanMonteCarlo, CovarianceConvergesToTheSteadyStateRiccatiSolution) {
  // P does not depend on the readings. Its distance to the fixed point contracts by about
  // (1−k)² per step, k ≥ 0.05 for these blocks and noise, so after 1000 steps only rounding
  // (~1e-16 relative per step, accumulated) remains; 1e-9 leaves ample room for that.
  const Block block = make_preset(GetParam());
  const MatNN R = test::spread_correlated_R(block.channel_count());
  Kalman kf(block, ChannelNoise::correlated(R));
  Measurement m;
  m.mask = block.all_channels();
  m.y = block.N() * kTiltedGravity_inB;
  Estimate out;
  for (int k = 0; k < 1000; ++k) {
    ASSERT_EQ(kf.update(m, 0.01, out), Status::kOk);
  }
  const SteadyState ss = steady_state(block, R, kQ);
  EXPECT_LT((kf.P_inB() - ss.P_inB).cwiseAbs().maxCoeff(), 1e-9 * ss.P_inB.norm());
}

TEST_P(KalmanMonteCarlo, StaticInputVarianceFallsBelowLeastSquaresAsTheoryPredicts) {
  const Block block = make_preset(GetParam());
  const MatNN R = test::spread_correlated_R(block.channel_count());
  Mat3 P_final;
  const test::ErrorStats e =
      final_errors(block, R, kTiltedGravity_inB, kRuns, kSteps, 0x5eed0022,
                   [](ChannelSimulator&, int) { return Vec3::Zero(); }, &P_final);
  const SteadyState ss = steady_state(block, R, kQ);
  // The Monte Carlo error covariance is the static-truth theory, not the filter's P...
  EXPECT_LT((whiten(e.second_moment(), ss.static_error_inB) - Mat3::Identity()).cwiseAbs().maxCoeff(),
            0.12);
  // ...which is conservative for a constant input by the factor 2 − k per direction (≈ 1.87).
  EXPECT_LT(e.second_moment().trace(), P_final.trace() / 1.5);

  // Against least squares on the same noise model: theory and Monte Carlo ratio of the traces.
  // The trace of 3000 samples has relative sd ≤ √(2/3000) = 2.6%; 12% is > 4 sd.
  const LeastSquares ls(block, ChannelNoise::correlated(R));
  const double theory_ratio = ss.static_error_inB.trace() / ls.covariance().trace();
  const double mc_ratio = e.second_moment().trace() / ls.covariance().trace();
  EXPECT_NEAR(mc_ratio / theory_ratio, 1.0, 0.12)
      << "theory " << theory_ratio << ", Monte Carlo " << mc_ratio;
  // The method's finding: about an order of magnitude below LS at the default D.
  EXPECT_LT(mc_ratio, 0.2);
}

INSTANTIATE_TEST_SUITE_P(Presets, KalmanMonteCarlo, ::testing::Values("n6-cone", "n4-octa"),
                         [](const ::testing::TestParamInfo<const char*>& param_info) {
                           return std::string(param_info.param) == "n6-cone" ? "n6_cone" : "n4_octa";
                         });

/// Mean error over the second half of `steps` samples of a ramp, over `runs` runs (m/s²).
Vec3 mean_ramp_error(const Block& block, const MatNN& R, const Vec3& rate_per_step, bool closure,
                     int runs, int steps, std::uint64_t seed) {
  KalmanOptions opts;
  opts.input_closure = closure;
  Kalman kf(block, ChannelNoise::correlated(R), opts);
  ChannelSimulator sim(block, R, seed);
  Measurement m;
  m.mask = block.all_channels();
  Estimate out;
  Vec3 sum = Vec3::Zero();
  long count = 0;
  for (int run = 0; run < runs; ++run) {
    kf.reset();
    for (int k = 0; k < steps; ++k) {
      const Vec3 truth = kTiltedGravity_inB + rate_per_step * static_cast<double>(k);
      m.y = sim.readings(truth);
      EXPECT_EQ(kf.update(m, 0.01, out), Status::kOk);
      if (k >= steps / 2) {
        sum += out.f_inB - truth;
        ++count;
      }
    }
  }
  return sum / static_cast<double>(count);
}

TEST(Kalman, InputClosureRemovesTheSteadyLagOfARamp) {
  // Ramp of 1e-3..2e-3 m/s² per step (a slow tilt). Theory for the plain filter: steady lag
  // ρ·(1−k)/k per direction, ≈ 6.6·ρ here (k ≈ 0.13), 6.6e-3..1.3e-2 m/s². With the closure the
  // steady mean error is 0. Mean errors over 50 runs × 200 steps have a noise sd of about
  // 1e-4 m/s² per component for the plain filter and 1.4e-4 with the closure (measured over
  // 200 runs: the closure's residual shrinks as 1/√runs, so it is noise, not a bias). The 20%
  // band on the plain lag (≥ 1.3e-3 m/s²) and the bound of 10% of the lag's norm on the
  // closure's residual (1.6e-3 m/s²) are both > 6 sd away from the expected values.
  const Block block = make_preset("n6-cone");
  const MatNN R = MatNN::Identity(6, 6) * 1e-4;
  const Vec3 rate(1e-3, -1e-3, 2e-3);
  const SteadyState ss = steady_state(block, R, kQ);
  const Vec3 expected_lag = ss.lag_per_rate * rate;

  const Vec3 plain = mean_ramp_error(block, R, rate, false, 50, 400, 0x5eed0023);
  const Vec3 closed = mean_ramp_error(block, R, rate, true, 50, 400, 0x5eed0024);
  for (int j = 0; j < 3; ++j) {
    EXPECT_NEAR(-plain(j), expected_lag(j), 0.2 * std::abs(expected_lag(j))) << "component " << j;
  }
  EXPECT_LT(closed.norm(), 0.1 * expected_lag.norm())
      << "closure residual " << closed.transpose() << " vs plain lag " << plain.transpose();
}

TEST(Kalman, StartsFromTheFirstSampleByWeightedLeastSquares) {
  const Block block = make_preset("n4-octa");
  const MatNN R = test::spread_correlated_R(8);
  Kalman kf(block, ChannelNoise::correlated(R));
  MaxLikelihood ml(block, ChannelNoise::correlated(R));
  EXPECT_FALSE(kf.initialised());
  ChannelSimulator sim(block, R, 0x5eed0025);
  Measurement m;
  m.mask = block.all_channels();
  m.y = sim.readings(kTiltedGravity_inB);
  Estimate a;
  Estimate b;
  ASSERT_EQ(kf.update(m, 0.01, a), Status::kOk);
  ASSERT_EQ(ml.update(m, 0.01, b), Status::kOk);
  EXPECT_TRUE(kf.initialised());
  EXPECT_LT((a.f_inB - b.f_inB).norm(), 1e-12);
  EXPECT_LT((a.P_inB - b.P_inB).cwiseAbs().maxCoeff(), 1e-12 * b.P_inB.norm());
  EXPECT_EQ(a.P_inB, kf.P_inB());
}

TEST(Kalman, ResetReturnsToTheConfiguredInitialState) {
  const Block block = make_preset("n6-cone");
  const MatNN R = MatNN::Identity(6, 6) * 1e-4;
  KalmanOptions opts;
  opts.initial = KalmanInitialState{};  // x0 = 0, P0 = (10 m/s²)²·I
  Kalman kf(block, ChannelNoise::correlated(R), opts);
  EXPECT_TRUE(kf.initialised());
  ChannelSimulator sim(block, R, 0x5eed0026);
  Measurement m;
  m.mask = block.all_channels();
  m.y = sim.readings(kTiltedGravity_inB);
  Estimate out;
  ASSERT_EQ(kf.update(m, 0.01, out), Status::kOk);
  // One update from a prior 1e6 times wider than the data lands on the data (to ~1e-6 relative).
  MaxLikelihood ml(block, ChannelNoise::correlated(R));
  Estimate ref;
  ASSERT_EQ(ml.update(m, 0.01, ref), Status::kOk);
  EXPECT_LT((out.f_inB - ref.f_inB).norm(), 1e-4);
  kf.reset();
  EXPECT_EQ(kf.x_inB(), Vec3::Zero());
  EXPECT_EQ(kf.P_inB(), Mat3::Identity() * 100.0);
}

TEST(Kalman, KeepsItsStateAcrossAMaskChange) {
  const Block block = make_preset("n4-octa");
  const MatNN R = test::spread_correlated_R(8);
  Kalman kf(block, ChannelNoise::correlated(R));
  ChannelSimulator sim(block, R, 0x5eed0027);
  Measurement m;
  m.mask = block.all_channels();
  Estimate out;
  for (int k = 0; k < 50; ++k) {
    m.y = sim.readings(kTiltedGravity_inB);
    ASSERT_EQ(kf.update(m, 0.01, out), Status::kOk);
  }
  const Vec3 x = kf.x_inB();
  const Mat3 P = kf.P_inB();
  m.mask = block.without_sensors(std::array{3});
  ASSERT_EQ(kf.set_mask(m.mask), Status::kOk);
  EXPECT_EQ(kf.x_inB(), x);
  EXPECT_EQ(kf.P_inB(), P);
  EXPECT_EQ(kf.channels().count, 6);
  m.y = sim.readings(kTiltedGravity_inB);
  ASSERT_EQ(kf.update(m, 0.01, out), Status::kOk);
  // One more sample moves the state by a fraction of its spread, not a restart's jump.
  EXPECT_LT((out.f_inB - x).norm(), 5.0 * std::sqrt(P.trace() + R.trace()));
}

TEST(Kalman, BadInputLeavesTheStateUntouched) {
  const Block block = make_preset("n6-cone");
  const MatNN R = MatNN::Identity(6, 6) * 1e-4;
  KalmanOptions opts;
  opts.input_closure = true;
  Kalman kf(block, ChannelNoise::correlated(R), opts);
  ChannelSimulator sim(block, R, 0x5eed0028);
  Measurement m;
  m.mask = block.all_channels();
  Estimate out;
  for (int k = 0; k < 10; ++k) {
    m.y = sim.readings(kTiltedGravity_inB);
    ASSERT_EQ(kf.update(m, 0.01, out), Status::kOk);
  }
  const Vec3 x = kf.x_inB();
  const Mat3 P = kf.P_inB();
  const Vec3 u = kf.input_estimate();
  m.y(4) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(kf.update(m, 0.01, out), Status::kBadInput);
  EXPECT_EQ(kf.x_inB(), x);
  EXPECT_EQ(kf.P_inB(), P);
  EXPECT_EQ(kf.input_estimate(), u);
}

TEST(Kalman, RejectsUnobservableMasksAndBadInput) {
  for (bool closure : {false, true}) {
    SCOPED_TRACE(closure ? "closure" : "plain");
    KalmanOptions opts;
    opts.input_closure = closure;
    Kalman kf(test::coplanar_triple_block(), ChannelNoise::white(4, 1e-4), opts);
    test::expect_rejects_unobservable_masks_and_bad_input(kf);
  }
}

TEST(Kalman, RejectsInvalidOptions) {
  const Block block = make_preset("n6-cone");
  const ChannelNoise noise = ChannelNoise::white(6, 1e-4);
  KalmanOptions singular_B;
  singular_B.input_closure = true;
  singular_B.B(2, 2) = 0.0;
  EXPECT_THROW(Kalman(block, noise, singular_B), std::invalid_argument);
  KalmanOptions asym_D;
  asym_D.D_inB(0, 1) = 1e-7;
  EXPECT_THROW(Kalman(block, noise, asym_D), std::invalid_argument);
  KalmanOptions negative_D;
  negative_D.D_inB(1, 1) = -1e-6;
  EXPECT_THROW(Kalman(block, noise, negative_D), std::invalid_argument);
  KalmanOptions wrong_M;
  wrong_M.M = MatN3::Zero(5, 3);
  EXPECT_THROW(Kalman(block, noise, wrong_M), std::invalid_argument);
  KalmanOptions nan_A;
  nan_A.A(0, 0) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(Kalman(block, noise, nan_A), std::invalid_argument);
}

}  // namespace
}  // namespace redlab::estimators
