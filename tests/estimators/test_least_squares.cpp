#include "redlab/estimators/least_squares.hpp"

#include <algorithm>
#include <limits>

#include <gtest/gtest.h>

#include "sim_support.hpp"
#include "estimator_test_values.hpp"

namespace redlab::estimators {
namespace {

using test::ChannelSimulator;

using test_values::kTiltedGravity_inB;
/// Channel noise variance D of the method's figures ((m/s²)²); the figures scale with it.
constexpr double kD_m2ps4 = 1e-4;

/// Independent reference: covariance of LS under R, from explicit dynamic-size inverses.
Eigen::Matrix3d reference_ls_covariance(const Eigen::MatrixXd& N, const Eigen::MatrixXd& R) {
  const Eigen::MatrixXd G = (N.transpose() * N).inverse() * N.transpose();
  return G * R * G.transpose();
}
/// Independent reference: (NᵀR⁻¹N)⁻¹.
Eigen::Matrix3d reference_ml_covariance(const Eigen::MatrixXd& N, const Eigen::MatrixXd& R) {
  return (N.transpose() * R.inverse() * N).inverse();
}

TEST(LeastSquares, ReproducesTheMethodsVarianceFiguresForTheSixCone) {
  // Brief §3 [checked]: trace 1.5D with all six working, 2.0D with any one failed, 2.5D–4.1D
  // (printed to two digits) with two failed.
  const Block block = make_preset("cone:6");
  LeastSquares ls(block, ChannelNoise::white(6, kD_m2ps4));
  EXPECT_NEAR(ls.covariance().trace() / kD_m2ps4, 1.5, 1e-12);
  for (int s = 0; s < 6; ++s) {
    const int failed[] = {s};
    ASSERT_EQ(ls.set_mask(block.without_sensors(failed)), Status::kOk);
    EXPECT_NEAR(ls.covariance().trace() / kD_m2ps4, 2.0, 1e-12);
  }
  double lo = std::numeric_limits<double>::infinity();
  double hi = 0.0;
  for (int a = 0; a < 6; ++a) {
    for (int b = a + 1; b < 6; ++b) {
      const int failed[] = {a, b};
      ASSERT_EQ(ls.set_mask(block.without_sensors(failed)), Status::kOk);
      lo = std::min(lo, ls.covariance().trace() / kD_m2ps4);
      hi = std::max(hi, ls.covariance().trace() / kD_m2ps4);
    }
  }
  EXPECT_NEAR(lo, 2.5, 0.05);
  EXPECT_NEAR(hi, 4.1, 0.05);
}

TEST(LeastSquares, ReproducesTheMethodsComponentVarianceForTheHalfOctahedron) {
  // Brief §3: α = 45°, all working: every component 0.375D.
  const Block block = make_preset("n4-octa");
  const LeastSquares ls(block, ChannelNoise::white(8, kD_m2ps4));
  for (int j = 0; j < 3; ++j) {
    EXPECT_NEAR(ls.covariance()(j, j) / kD_m2ps4, 0.375, 1e-12);
  }
}

TEST(LeastSquares, ReportsTheHonestCovarianceUnderCorrelatedNoise) {
  const Block block = make_preset("n6-cone");
  const MatNN R = test::spread_correlated_R(6);
  const LeastSquares ls(block, ChannelNoise::correlated(R));
  const Eigen::Matrix3d expected = reference_ls_covariance(block.N(), R);
  EXPECT_LT((ls.covariance() - expected).cwiseAbs().maxCoeff(), 1e-12 * expected.norm());
}

TEST(LeastSquares, RejectsUnobservableMasksAndBadInput) {
  LeastSquares ls(test::coplanar_triple_block(), ChannelNoise::white(4, kD_m2ps4));
  test::expect_rejects_unobservable_masks_and_bad_input(ls);
}

TEST(MaxLikelihood, RejectsUnobservableMasksAndBadInput) {
  const VecN variances = (VecN(4) << 1e-4, 4e-4, 2e-4, 1e-4).finished();
  MaxLikelihood ml(test::coplanar_triple_block(), ChannelNoise::independent(variances));
  test::expect_rejects_unobservable_masks_and_bad_input(ml);
}

TEST(MaxLikelihood, GivesTheSameEstimatesAsLeastSquaresForEqualUncorrelatedNoise) {
  for (const char* preset : {"n6-cone", "n4-octa"}) {
    SCOPED_TRACE(preset);
    const Block block = make_preset(preset);
    const int n = block.channel_count();
    const double sigma2 = 2.5e-4;
    LeastSquares ls(block, ChannelNoise::white(n, sigma2));
    MaxLikelihood ml(block, ChannelNoise::white(n, sigma2));
    for (ChannelMask mask : {block.all_channels(), block.without_sensors(std::array{0})}) {
      ASSERT_EQ(ls.set_mask(mask), Status::kOk);
      ASSERT_EQ(ml.set_mask(mask), Status::kOk);
      EXPECT_LT((ls.covariance() - ml.covariance()).cwiseAbs().maxCoeff(), 1e-12 * sigma2);
      ChannelSimulator sim(block, MatNN::Identity(n, n) * sigma2, 0x5eed0002);
      Measurement m;
      m.mask = mask;
      double worst = 0.0;
      for (int k = 0; k < 1000; ++k) {
        m.y = sim.readings(kTiltedGravity_inB);
        Estimate a;
        Estimate b;
        ASSERT_EQ(ls.update(m, 0.01, a), Status::kOk);
        ASSERT_EQ(ml.update(m, 0.01, b), Status::kOk);
        worst = std::max(worst, (a.f_inB - b.f_inB).cwiseAbs().maxCoeff());
      }
      // |f| ≈ 10 m/s²: 1e-12 m/s² is a few hundred ulps, the rounding of two different solves.
      EXPECT_LT(worst, 1e-12);
    }
  }
}

TEST(MaxLikelihood, BeatsLeastSquaresByTheTheoreticalMarginWhenChannelVariancesDiffer) {
  for (const char* preset : {"n6-cone", "n4-octa"}) {
    SCOPED_TRACE(preset);
    const Block block = make_preset(preset);
    const int n = block.channel_count();
    // Independent channels whose noise sd spans 1..4 × 0.01 m/s² (an old channel among new ones).
    VecN variances(n);
    for (int i = 0; i < n; ++i) {
      const double sd = 0.01 * (1.0 + 3.0 * ((i * 5) % n) / (n - 1.0));
      variances(i) = sd * sd;
    }
    const MatNN R = variances.asDiagonal();
    LeastSquares ls(block, ChannelNoise::correlated(R));
    MaxLikelihood ml(block, ChannelNoise::independent(variances));

    const Eigen::Matrix3d P_ls = reference_ls_covariance(block.N(), R);
    const Eigen::Matrix3d P_ml = reference_ml_covariance(block.N(), R);
    EXPECT_LT((ls.covariance() - P_ls).cwiseAbs().maxCoeff(), 1e-12 * P_ls.norm());
    EXPECT_LT((ml.covariance() - P_ml).cwiseAbs().maxCoeff(), 1e-12 * P_ml.norm());
    const double theory_ratio = P_ml.trace() / P_ls.trace();
    // The test only means something if the gap is well above the Monte Carlo resolution below.
    ASSERT_LT(theory_ratio, 0.85);

    // Same noise through both. The mean of eᵀe over N samples has relative sd
    // √(2·tr(P²))/tr(P)/√N ≤ √(2/N) = 1% at N = 20000; the ratio of two such means has relative
    // sd at most √2 × 1% = 1.4% (less, since they share the noise). 6% is > 4 sd, and the
    // theoretical gap being tested is > 15%.
    ChannelSimulator sim(block, R, 0x5eed0003);
    test::ErrorStats e_ls;
    test::ErrorStats e_ml;
    Measurement m;
    m.mask = block.all_channels();
    for (int k = 0; k < test::kConsistencySamples; ++k) {
      m.y = sim.readings(kTiltedGravity_inB);
      Estimate a;
      Estimate b;
      ASSERT_EQ(ls.update(m, 0.01, a), Status::kOk);
      ASSERT_EQ(ml.update(m, 0.01, b), Status::kOk);
      e_ls.add(a.f_inB - kTiltedGravity_inB);
      e_ml.add(b.f_inB - kTiltedGravity_inB);
    }
    const double mc_ratio = e_ml.second_moment().trace() / e_ls.second_moment().trace();
    EXPECT_NEAR(mc_ratio / theory_ratio, 1.0, 0.06)
        << "theory " << theory_ratio << ", Monte Carlo " << mc_ratio;
  }
}

class LinearMonteCarlo : public ::testing::TestWithParam<test::MaskCase> {};

TEST_P(LinearMonteCarlo, LeastSquaresIsUnbiasedWithTheCovarianceItReports) {
  const Block block = make_preset(GetParam().preset);
  const MatNN R = test::spread_correlated_R(block.channel_count());
  LeastSquares ls(block, ChannelNoise::correlated(R));
  const ChannelMask mask = test::mask_of(block, GetParam());
  ASSERT_EQ(ls.set_mask(mask), Status::kOk);
  ChannelSimulator sim(block, R, 0x5eed0004);
  test::expect_unbiased_and_consistent(
      test::run_static_monte_carlo(ls, sim, kTiltedGravity_inB, mask, test::kConsistencySamples));
}

TEST_P(LinearMonteCarlo, MaxLikelihoodIsUnbiasedWithTheCovarianceItReports) {
  const Block block = make_preset(GetParam().preset);
  const MatNN R = test::spread_correlated_R(block.channel_count());
  MaxLikelihood ml(block, ChannelNoise::correlated(R));
  const ChannelMask mask = test::mask_of(block, GetParam());
  ASSERT_EQ(ml.set_mask(mask), Status::kOk);
  ChannelSimulator sim(block, R, 0x5eed0005);
  test::expect_unbiased_and_consistent(
      test::run_static_monte_carlo(ml, sim, kTiltedGravity_inB, mask, test::kConsistencySamples));
}

INSTANTIATE_TEST_SUITE_P(Presets, LinearMonteCarlo, ::testing::ValuesIn(test::consistency_cases()),
                         test::mask_case_name);

TEST(ChannelNoise, RejectsCovariancesThatAreNotSymmetricPositiveDefinite) {
  MatNN asym = MatNN::Identity(3, 3);
  asym(0, 1) = 0.1;
  EXPECT_THROW(ChannelNoise::correlated(asym), std::invalid_argument);
  MatNN indefinite = MatNN::Identity(3, 3);
  indefinite(0, 1) = indefinite(1, 0) = 2.0;
  EXPECT_THROW(ChannelNoise::correlated(indefinite), std::invalid_argument);
  EXPECT_THROW(ChannelNoise::white(6, 0.0), std::invalid_argument);
  EXPECT_THROW(ChannelNoise::white(kMaxChannels + 1, 1.0), std::invalid_argument);
  const VecN with_nan = (VecN(2) << 1.0, std::numeric_limits<double>::quiet_NaN()).finished();
  EXPECT_THROW(ChannelNoise::independent(with_nan), std::invalid_argument);
}

}  // namespace
}  // namespace redlab::estimators
