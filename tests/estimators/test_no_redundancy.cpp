#include "redlab/estimators/no_redundancy.hpp"

#include <limits>
#include <stdexcept>

#include <gtest/gtest.h>

#include "sim_support.hpp"
#include "estimator_test_values.hpp"

namespace redlab::estimators {
namespace {

using test::ChannelSimulator;

using test_values::kTiltedGravity_inB;

TEST(NoRedundancy, PicksAnOrthogonalTriadOfTheSixConeWithTiesToLowestIndices) {
  // On the 54.74° cone, axes 120° apart in azimuth are mutually orthogonal: {0,2,4} and {1,3,5}
  // both have condition number 1, and the tie goes to the lower indices.
  const Block block = make_preset("cone:6");
  const NoRedundancy nr(block, ChannelNoise::white(6, 1e-4));
  EXPECT_EQ(nr.triad_in_use(), (ChannelTriad{0, 2, 4}));
  EXPECT_NEAR(triad_condition_number(block.N(), nr.triad_in_use()), 1.0, 1e-12);
  EXPECT_FALSE(nr.uses_configured_triad());
}

TEST(NoRedundancy, FallsBackToTheOtherOrthogonalTriadWhenAChannelFails) {
  const Block block = make_preset("cone:6");
  NoRedundancy nr(block, ChannelNoise::white(6, 1e-4));
  ChannelMask mask = block.all_channels();
  mask.set(2, false);
  ASSERT_EQ(nr.set_mask(mask), Status::kOk);
  EXPECT_EQ(nr.triad_in_use(), (ChannelTriad{1, 3, 5}));
}

TEST(NoRedundancy, ChoosesTheMinimumConditionTriadOfEachPreset) {
  for (const char* preset : {"n6-cone", "n4-octa", "n4-thesis", "dodeca6"}) {
    SCOPED_TRACE(preset);
    const Block block = make_preset(preset);
    const int n = block.channel_count();
    const NoRedundancy nr(block, ChannelNoise::white(n, 1e-4));
    const double chosen = triad_condition_number(block.N(), nr.triad_in_use());
    ASSERT_TRUE(std::isfinite(chosen));
    for (int a = 0; a < n; ++a) {
      for (int b = a + 1; b < n; ++b) {
        for (int c = b + 1; c < n; ++c) {
          EXPECT_GE(triad_condition_number(block.N(), {a, b, c}), chosen * (1.0 - 1e-9));
        }
      }
    }
  }
}

TEST(NoRedundancy, UsesTheConfiguredTriadWhileItsChannelsWork) {
  const Block block = make_preset("n6-cone");
  NoRedundancyOptions opts;
  opts.triad = ChannelTriad{3, 0, 1};  // stored sorted
  NoRedundancy nr(block, ChannelNoise::white(6, 1e-4), opts);
  EXPECT_EQ(nr.triad_in_use(), (ChannelTriad{0, 1, 3}));
  EXPECT_TRUE(nr.uses_configured_triad());

  ChannelMask mask = block.all_channels();
  mask.set(5, false);  // not in the triad
  ASSERT_EQ(nr.set_mask(mask), Status::kOk);
  EXPECT_TRUE(nr.uses_configured_triad());
}

TEST(NoRedundancy, FallsBackToTheBestWorkingTriadWhenAConfiguredChannelFails) {
  const Block block = make_preset("n6-cone");
  NoRedundancyOptions opts;
  opts.triad = ChannelTriad{0, 1, 3};
  NoRedundancy nr(block, ChannelNoise::white(6, 1e-4), opts);
  ChannelMask mask = block.all_channels();
  mask.set(1, false);
  ASSERT_EQ(nr.set_mask(mask), Status::kOk);
  EXPECT_FALSE(nr.uses_configured_triad());
  const std::optional<ChannelTriad> best = choose_triad(block.N(), mask, std::nullopt);
  ASSERT_TRUE(best.has_value());
  EXPECT_EQ(nr.triad_in_use(), *best);
  for (int c : nr.triad_in_use()) {
    EXPECT_TRUE(mask.test(c));
  }
  // Channel 1 back: the configured triad is used again.
  ASSERT_EQ(nr.set_mask(block.all_channels()), Status::kOk);
  EXPECT_TRUE(nr.uses_configured_triad());
}

TEST(NoRedundancy, RejectsAConfiguredTriadThatCannotResolveThreeAxes) {
  const Block block = test::coplanar_triple_block();
  const ChannelNoise noise = ChannelNoise::white(4, 1e-4);
  NoRedundancyOptions coplanar;
  coplanar.triad = ChannelTriad{0, 1, 2};
  EXPECT_THROW(NoRedundancy(block, noise, coplanar), std::invalid_argument);
  NoRedundancyOptions repeated;
  repeated.triad = ChannelTriad{0, 1, 1};
  EXPECT_THROW(NoRedundancy(block, noise, repeated), std::invalid_argument);
  NoRedundancyOptions outside;
  outside.triad = ChannelTriad{0, 1, 4};
  EXPECT_THROW(NoRedundancy(block, noise, outside), std::invalid_argument);
  EXPECT_THROW(NoRedundancy(block, ChannelNoise::white(5, 1e-4)), std::invalid_argument);
}

TEST(NoRedundancy, RejectsUnobservableMasksAndBadInput) {
  const Block block = test::coplanar_triple_block();
  NoRedundancy nr(block, ChannelNoise::white(4, 1e-4));
  test::expect_rejects_unobservable_masks_and_bad_input(nr);
}

TEST(NoRedundancy, ReportsTheCovarianceOfTheTriadSolve) {
  // L⁻¹R₃L⁻ᵀ against an independent inverse.
  const Block block = make_preset("n4-octa");
  const MatNN R = test::spread_correlated_R(8);
  const NoRedundancy nr(block, ChannelNoise::correlated(R));
  const ChannelTriad t = nr.triad_in_use();
  Mat3 L;
  Mat3 R3;
  for (int a = 0; a < 3; ++a) {
    L.row(a) = block.axis_inB(t[static_cast<std::size_t>(a)]).transpose();
    for (int b = 0; b < 3; ++b) {
      R3(a, b) = R(t[static_cast<std::size_t>(a)], t[static_cast<std::size_t>(b)]);
    }
  }
  const Mat3 Linv = L.inverse();
  const Mat3 expected = Linv * R3 * Linv.transpose();
  EXPECT_LT((nr.covariance() - expected).cwiseAbs().maxCoeff(), 1e-15);
}

class NoRedundancyMonteCarlo : public ::testing::TestWithParam<test::MaskCase> {};

TEST_P(NoRedundancyMonteCarlo, IsUnbiasedWithTheCovarianceItReports) {
  const Block block = make_preset(GetParam().preset);
  const int n = block.channel_count();
  const MatNN R = test::spread_correlated_R(n);
  NoRedundancy nr(block, ChannelNoise::correlated(R));
  const ChannelMask mask = test::mask_of(block, GetParam());
  ASSERT_EQ(nr.set_mask(mask), Status::kOk);
  ChannelSimulator sim(block, R, 0x5eed0001);
  const test::MonteCarloResult r =
      test::run_static_monte_carlo(nr, sim, kTiltedGravity_inB, mask, test::kConsistencySamples);
  test::expect_unbiased_and_consistent(r);
}

INSTANTIATE_TEST_SUITE_P(Presets, NoRedundancyMonteCarlo,
                         ::testing::ValuesIn(test::consistency_cases()), test::mask_case_name);

}  // namespace
}  // namespace redlab::estimators
