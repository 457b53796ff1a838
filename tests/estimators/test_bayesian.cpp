#include "redlab/estimators/bayesian.hpp"

#include <stdexcept>

#include <gtest/gtest.h>

#include "redlab/estimators/least_squares.hpp"
#include "redlab/estimators/no_redundancy.hpp"
#include "sim_support.hpp"
#include "estimator_test_values.hpp"

namespace redlab::estimators {
namespace {

using test::ChannelSimulator;

using test_values::kTiltedGravity_inB;

TEST(Bayesian, WithTheDataPriorMapsAnyTruthToItselfWithoutNoise) {
  // G_B·N_w = I: the estimate is unbiased whatever f is, unlike a fixed-prior estimate.
  const Block block = make_preset("n4-octa");
  const MatNN R = test::spread_correlated_R(8);
  Bayesian bayes(block, ChannelNoise::correlated(R));
  for (ChannelMask mask : {block.all_channels(), block.without_sensors(std::array{1})}) {
    ASSERT_EQ(bayes.set_mask(mask), Status::kOk);
    const MatN3 N_w = select_rows(block.N(), bayes.channels());
    const Mat3 GN = bayes.gain() * N_w;
    EXPECT_LT((GN - Mat3::Identity()).cwiseAbs().maxCoeff(), 1e-12);
  }
}

TEST(Bayesian, WithTheDataPriorLiesBetweenNoRedundancyAndMaxLikelihood) {
  // Both it and NR are linear unbiased estimators, so ML (the best such) bounds it from below;
  // the prior's update with the data can only improve on NR alone.
  for (const char* preset : {"n6-cone", "n4-octa"}) {
    SCOPED_TRACE(preset);
    const Block block = make_preset(preset);
    const MatNN R = test::spread_correlated_R(block.channel_count());
    const ChannelNoise noise = ChannelNoise::correlated(R);
    const Bayesian bayes(block, noise);
    const NoRedundancy nr(block, noise);
    const MaxLikelihood ml(block, noise);
    EXPECT_EQ(bayes.prior_triad_in_use(), nr.triad_in_use());
    const double t_b = bayes.covariance().trace();
    EXPECT_GE(t_b, ml.covariance().trace() * (1.0 - 1e-12));
    EXPECT_LT(t_b, nr.covariance().trace());
  }
}

TEST(Bayesian, FormulaCovarianceUnderstatesTheErrorOfTheDataPriorEstimate) {
  // (C⁻¹ + NᵀR⁻¹N)⁻¹ treats the NR prior as independent of the data; it is not, so the Monte
  // Carlo NEES under that covariance must exceed 3 by far more than its sd √(6/N) = 0.017,
  // while the covariance reported stays consistent (checked in the Monte Carlo suite below).
  const Block block = make_preset("n6-cone");
  const MatNN R = test::spread_correlated_R(6);
  Bayesian bayes(block, ChannelNoise::correlated(R));
  const double understated = bayes.covariance().trace() / bayes.formula_covariance().trace();
  ASSERT_GT(understated, 1.1);
  ChannelSimulator sim(block, R, 0x5eed0011);
  test::ErrorStats naive;
  Measurement m;
  m.mask = block.all_channels();
  for (int k = 0; k < test::kConsistencySamples; ++k) {
    m.y = sim.readings(kTiltedGravity_inB);
    Estimate out;
    ASSERT_EQ(bayes.update(m, 0.01, out), Status::kOk);
    naive.add(out.f_inB - kTiltedGravity_inB, bayes.formula_covariance());
  }
  EXPECT_GT(naive.mean_nees(), 3.0 + 0.2);
}

TEST(Bayesian, WithAnExternalPriorIsConsistentWhenTheTruthFollowsThePrior) {
  // With a fixed prior N(ψ, C) the estimate is conditionally biased towards ψ, but over truths
  // drawn from the prior its error has mean 0 and covariance (C⁻¹ + NᵀR⁻¹N)⁻¹. A prior as tight
  // as the data (sd 0.005 m/s²) makes the prior's share of the estimate large.
  for (const char* preset : {"n6-cone", "n4-octa"}) {
    SCOPED_TRACE(preset);
    const Block block = make_preset(preset);
    const int n = block.channel_count();
    const MatNN R = test::spread_correlated_R(n);
    BayesianOptions opts;
    opts.prior = GaussianPrior{kTiltedGravity_inB,
                               (Mat3() << 2.5e-5, 5e-6, 0.0, 5e-6, 4e-5, -3e-6, 0.0, -3e-6, 2e-5)
                                   .finished()};
    Bayesian bayes(block, ChannelNoise::correlated(R), opts);
    EXPECT_TRUE(bayes.uses_external_prior());
    EXPECT_LT((bayes.covariance() - bayes.formula_covariance()).cwiseAbs().maxCoeff(), 1e-18);
    for (ChannelMask mask : {block.all_channels(), block.without_sensors(std::array{0})}) {
      ASSERT_EQ(bayes.set_mask(mask), Status::kOk);
      ChannelSimulator sim(block, R, 0x5eed0012);
      test::MonteCarloResult r;
      Measurement m;
      m.mask = mask;
      for (int k = 0; k < test::kConsistencySamples; ++k) {
        const Vec3 truth = sim.gaussian3(opts.prior->psi_inB, opts.prior->C_inB);
        m.y = sim.readings(truth);
        Estimate out;
        ASSERT_EQ(bayes.update(m, 0.01, out), Status::kOk);
        r.errors.add(out.f_inB - truth, out.P_inB);
        r.last_P_inB = out.P_inB;
      }
      test::expect_unbiased_and_consistent(r);
    }
  }
}

TEST(Bayesian, WithAVagueExternalPriorApproachesMaxLikelihood) {
  const Block block = make_preset("n4-octa");
  const MatNN R = test::spread_correlated_R(8);
  BayesianOptions opts;
  // C = (1e4 m/s²)²·I against data variances ~1e-4 (m/s²)²: the prior's weight is ~1e-12.
  opts.prior = GaussianPrior{Vec3::Zero(), Mat3::Identity() * 1e8};
  Bayesian bayes(block, ChannelNoise::correlated(R), opts);
  MaxLikelihood ml(block, ChannelNoise::correlated(R));
  ChannelSimulator sim(block, R, 0x5eed0013);
  Measurement m;
  m.mask = block.all_channels();
  m.y = sim.readings(kTiltedGravity_inB);
  Estimate a;
  Estimate b;
  ASSERT_EQ(bayes.update(m, 0.01, a), Status::kOk);
  ASSERT_EQ(ml.update(m, 0.01, b), Status::kOk);
  EXPECT_LT((a.f_inB - b.f_inB).norm(), 1e-9);
  EXPECT_LT((a.P_inB - b.P_inB).cwiseAbs().maxCoeff(), 1e-9 * b.P_inB.norm());
}

TEST(Bayesian, RejectsAPriorThatIsNotAValidCovariance) {
  const Block block = make_preset("n6-cone");
  const ChannelNoise noise = ChannelNoise::white(6, 1e-4);
  BayesianOptions indefinite;
  indefinite.prior = GaussianPrior{Vec3::Zero(), Mat3::Identity() * -1.0};
  EXPECT_THROW(Bayesian(block, noise, indefinite), std::invalid_argument);
  BayesianOptions asym;
  asym.prior = GaussianPrior{Vec3::Zero(), Mat3::Identity()};
  asym.prior->C_inB(0, 2) = 0.5;
  EXPECT_THROW(Bayesian(block, noise, asym), std::invalid_argument);
}

TEST(Bayesian, RejectsUnobservableMasksAndBadInput) {
  Bayesian data_prior(test::coplanar_triple_block(), ChannelNoise::white(4, 1e-4));
  test::expect_rejects_unobservable_masks_and_bad_input(data_prior);
  BayesianOptions opts;
  opts.prior = GaussianPrior{Vec3(0.5, -1.0, 9.8), Mat3::Identity()};
  Bayesian external(test::coplanar_triple_block(), ChannelNoise::white(4, 1e-4), opts);
  test::expect_rejects_unobservable_masks_and_bad_input(external);
}

class BayesianMonteCarlo : public ::testing::TestWithParam<test::MaskCase> {};

TEST_P(BayesianMonteCarlo, WithTheDataPriorIsUnbiasedWithTheCovarianceItReports) {
  const Block block = make_preset(GetParam().preset);
  const MatNN R = test::spread_correlated_R(block.channel_count());
  Bayesian bayes(block, ChannelNoise::correlated(R));
  const ChannelMask mask = test::mask_of(block, GetParam());
  ASSERT_EQ(bayes.set_mask(mask), Status::kOk);
  ChannelSimulator sim(block, R, 0x5eed0014);
  test::expect_unbiased_and_consistent(test::run_static_monte_carlo(
      bayes, sim, kTiltedGravity_inB, mask, test::kConsistencySamples));
}

INSTANTIATE_TEST_SUITE_P(Presets, BayesianMonteCarlo,
                         ::testing::ValuesIn(test::consistency_cases()), test::mask_case_name);

}  // namespace
}  // namespace redlab::estimators
