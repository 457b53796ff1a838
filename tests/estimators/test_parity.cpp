// Parity space: the algebraic promises of V and T for full and reduced masks, whiteness of the
// parity vector on seeded simulations, and the capability figures (modes and MDB).
#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/parity.hpp"
#include "redlab/estimators/stats.hpp"
#include "sim_support.hpp"
#include "estimator_test_values.hpp"

namespace redlab::estimators {
namespace {

/// Channel noise of 0.01 m/s² sd, independent and equal across channels ((m/s²)²).
using test_values::equal_noise;
using test_values::kSigma_mps2;

struct MaskSpec {
  const char* preset;
  std::vector<int> failed_sensors;
};

std::string describe(const MaskSpec& m) {
  std::string s = m.preset;
  for (int f : m.failed_sensors) {
    s += " -S" + std::to_string(f + 1);
  }
  return s;
}

TEST(ParitySpace, AnnihilatesWhitenedGeometryAndHasOrthonormalRowsForReducedMasks) {
  const std::vector<MaskSpec> specs{{"n6-cone", {}},      {"n6-cone", {1}},    {"n6-cone", {0, 3}},
                                    {"n4-octa", {}},      {"n4-octa", {2}},    {"n4-octa", {0, 1}},
                                    {"n4-thesis", {3}},   {"dodeca6", {4}}};
  for (const MaskSpec& spec : specs) {
    SCOPED_TRACE(describe(spec));
    const Block block = make_preset(spec.preset);
    const ChannelMask mask = block.without_sensors(spec.failed_sensors);
    // Correlated, unequal noise, so that the whitening matters.
    const MatNN R = test::spread_correlated_R(block.channel_count());
    const ParitySpace ps(block, mask, R);
    ASSERT_TRUE(ps.observable());
    ASSERT_EQ(ps.working_count(), mask.count());
    ASSERT_EQ(ps.dim(), mask.count() - 3);
    // Every channel of a failed (dual-axis) sensor is gone, every other one is there.
    for (int c = 0; c < block.channel_count(); ++c) {
      EXPECT_EQ(ps.slot_of(c) >= 0, mask.test(c)) << "channel " << c;
    }
    const MatNN VVt = ps.V() * ps.V().transpose();
    EXPECT_LT((VVt - MatNN::Identity(ps.dim(), ps.dim())).cwiseAbs().maxCoeff(), 1e-12);
    EXPECT_LT((ps.V() * ps.N_white()).cwiseAbs().maxCoeff(), 1e-12);
    // T = V·L⁻¹ must annihilate the raw geometry: no specific force reaches p.
    MatN3 N_w(ps.working_count(), 3);
    for (int i = 0; i < ps.working_count(); ++i) {
      N_w.row(i) = block.axis_inB(ps.channels()[static_cast<std::size_t>(i)]).transpose();
    }
    EXPECT_LT((ps.T() * N_w).cwiseAbs().maxCoeff(), 1e-9);
    // T·R_w·Tᵀ = I: p is white (the raw-unit check of the whitening).
    MatNN R_w(ps.working_count(), ps.working_count());
    for (int i = 0; i < ps.working_count(); ++i) {
      for (int j = 0; j < ps.working_count(); ++j) {
        R_w(i, j) = R(ps.channels()[static_cast<std::size_t>(i)], ps.channels()[static_cast<std::size_t>(j)]);
      }
    }
    const MatNN C = ps.T() * R_w * ps.T().transpose();
    EXPECT_LT((C - MatNN::Identity(ps.dim(), ps.dim())).cwiseAbs().maxCoeff(), 1e-9);
  }
}

TEST(ParitySpace, ParityVectorIsWhiteAndBlindToSpecificForce) {
  const Block block = make_preset("n4-octa");
  const MatNN R = test::spread_correlated_R(block.channel_count());
  const ParitySpace ps(block, block.all_channels(), R);
  test::ChannelSimulator sim(block, R, 20240611);
  const Vec3 f_inB(3.0, -4.0, 9.0);
  constexpr int kSamples = 20000;
  const int d = ps.dim();
  VecN mean = VecN::Zero(d);
  MatNN second = MatNN::Zero(d, d);
  VecN p;
  VecN p_noise_only;
  for (int k = 0; k < kSamples; ++k) {
    const VecN e = sim.noise();
    ps.project(block.N() * f_inB + e, p);
    ps.project(e, p_noise_only);
    // Linear map with T·N = 0: the force contributes nothing (rounding only; y ≈ 10 m/s²).
    ASSERT_LT((p - p_noise_only).cwiseAbs().maxCoeff(), 1e-9);
    mean += p;
    second += p * p.transpose();
  }
  mean /= kSamples;
  second /= kSamples;
  // Mean entries have sd 1/√N = 0.007: 0.03 is > 4 sd. Second-moment entries have sd √(2/N) = 0.010
  // on the diagonal and √(1/N) = 0.007 off it: 0.05 is ≥ 5 sd, while a whitening that ignored the
  // correlation 0.3 or the spread of sd (×1 … ×2.75) would be off by ≥ 0.3.
  EXPECT_LT(mean.cwiseAbs().maxCoeff(), 0.03);
  EXPECT_LT((second - MatNN::Identity(d, d)).cwiseAbs().maxCoeff(), 0.05) << second;
}

TEST(ParitySpace, RejectsCovarianceThatIsNotPositiveDefiniteOrMisSized) {
  const Block block = make_preset("n6-cone");
  EXPECT_THROW(ParitySpace(block, block.all_channels(), equal_noise(5)), std::invalid_argument);
  MatNN R = equal_noise(6);
  R(2, 2) = -1e-4;
  EXPECT_THROW(ParitySpace(block, block.all_channels(), R), std::invalid_argument);
  // The bad channel masked out: the working part is positive definite again.
  const int failed[] = {2};
  EXPECT_NO_THROW(ParitySpace(block, block.without_sensors(failed), R));
  R = equal_noise(6);
  R(0, 1) = 1e-5;  // not mirrored
  EXPECT_THROW(ParitySpace(block, block.all_channels(), R), std::invalid_argument);
  EXPECT_THROW(fdi_capability(block, block.all_channels(), equal_noise(6), 0.0, 0.1),
               std::invalid_argument);
}

TEST(FdiCapability, ConeWithAllSixWorkingDetectsAndIsolates) {
  // Symmetric cone, equal noise: every channel's parity gain is √(1 − 3/6), so all MDBs equal
  // √(λ/0.5) with λ the detectable non-centrality for 3 degrees of freedom. The constructed
  // cone:6 has this to rounding; the printed N6 is rounded to a few digits, hence 1e-5 there.
  const double expected = std::sqrt(stats::detectable_noncentrality(1e-3, 0.01, 3.0) / 0.5);
  for (const auto& [preset, tol] : {std::pair{"cone:6", 1e-12}, std::pair{"n6-cone", 1e-5}}) {
    SCOPED_TRACE(preset);
    const Block block = make_preset(preset);
    const FdiCapability cap = fdi_capability(block, block.all_channels(), equal_noise(6), 1e-3, 0.01);
    EXPECT_EQ(cap.parity_dim, 3);
    EXPECT_TRUE(cap.observable);
    EXPECT_TRUE(cap.detectable);
    EXPECT_TRUE(cap.isolable);
    EXPECT_EQ(fdi_mode(cap), FdiMode::kDetectAndIsolate);
    ASSERT_EQ(cap.mdb_inSigma.size(), 6U);
    for (double mdb : cap.mdb_inSigma) {
      EXPECT_NEAR(mdb, expected, tol * expected);
    }
    EXPECT_NEAR(cap.worst_mdb_inSigma, expected, tol * expected);
  }
}

TEST(FdiCapability, FourSensorConeIsDetectOnlyWithOneParityDimension) {
  for (const MaskSpec& spec : {MaskSpec{"cone:4", {}}, MaskSpec{"n6-cone", {0, 3}}}) {
    SCOPED_TRACE(describe(spec));
    const Block block = make_preset(spec.preset);
    const FdiCapability cap = fdi_capability(block, block.without_sensors(spec.failed_sensors),
                                             equal_noise(block.channel_count()), 1e-3, 0.01);
    EXPECT_EQ(cap.parity_dim, 1);
    EXPECT_TRUE(cap.detectable);
    EXPECT_FALSE(cap.isolable);
    EXPECT_NEAR(cap.max_signature_cosine, 1.0, 1e-9);
    EXPECT_EQ(fdi_mode(cap), FdiMode::kDetectOnly);
    for (int f : spec.failed_sensors) {
      EXPECT_TRUE(std::isnan(cap.mdb_inSigma[static_cast<std::size_t>(f)]));
    }
  }
}

TEST(FdiCapability, ModesFollowTheGeometryAsSensorsFail) {
  struct Case {
    MaskSpec spec;
    int parity_dim;
    FdiMode mode;
  };
  const std::vector<Case> cases{
      // One cone sensor lost: 5 lines in a 2-D parity space, no two parallel.
      {{"n6-cone", {2}}, 2, FdiMode::kDetectAndIsolate},
      {{"n6-cone", {0, 1, 2}}, 0, FdiMode::kNone},
      {{"n4-octa", {}}, 5, FdiMode::kDetectAndIsolate},
      // One dual-axis sensor lost: three 2-D signature planes in a 3-D space always meet.
      {{"n4-octa", {1}}, 3, FdiMode::kDetectOnly},
      {{"n4-octa", {1, 3}}, 1, FdiMode::kDetectOnly},
      {{"triad", {}}, 0, FdiMode::kNone},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(describe(c.spec));
    const Block block = make_preset(c.spec.preset);
    const FdiCapability cap = fdi_capability(block, block.without_sensors(c.spec.failed_sensors),
                                             equal_noise(block.channel_count()), 1e-3, 0.01);
    EXPECT_EQ(cap.parity_dim, c.parity_dim);
    EXPECT_EQ(fdi_mode(cap), c.mode);
    if (c.parity_dim == 0) {
      EXPECT_FALSE(cap.detectable);
      EXPECT_TRUE(std::isnan(cap.worst_mdb_inSigma));
    }
  }
}

TEST(FdiCapability, UnobservableMaskReportsMinusOneParityDimension) {
  const Block block = test::coplanar_triple_block();
  const FdiCapability cap = fdi_capability(block, ChannelMask(0b0111U), equal_noise(4), 1e-3, 0.01);
  EXPECT_FALSE(cap.observable);
  EXPECT_EQ(cap.parity_dim, -1);
  EXPECT_EQ(fdi_mode(cap), FdiMode::kNone);
}

TEST(FdiCapability, MinimumDetectableBiasMatchesMonteCarlo) {
  // A bias of exactly the MDB on one channel must be detected by the per-sample χ² test with
  // probability 1 − p_md. Correlated, unequal noise and a reduced octa mask, so the whitening and
  // the mask handling both enter. 40000 samples: the detection fraction has sd
  // √(0.1·0.9/40000) = 0.0015, so 0.0075 is 5 sd; an MDB 5% too small or large moves it by ≥ 0.02.
  const Block block = make_preset("n4-octa");
  const MatNN R = test::spread_correlated_R(block.channel_count());
  const int failed[] = {3};
  const ChannelMask mask = block.without_sensors(failed);
  constexpr double kPfa = 1e-3;
  constexpr double kPmd = 0.1;
  const ParitySpace ps(block, mask, R);
  const FdiCapability cap = ps.capability(kPfa, kPmd);
  const double threshold = stats::chi2_threshold(kPfa, ps.dim());
  test::ChannelSimulator sim(block, R, 99);
  constexpr int kChannel = 2;
  const double bias_mps2 = cap.mdb_inSigma[kChannel] * std::sqrt(R(kChannel, kChannel));
  constexpr int kSamples = 40000;
  int detected = 0;
  VecN p;
  for (int k = 0; k < kSamples; ++k) {
    VecN y = sim.readings(Vec3(0.0, 0.0, kGravity));
    y(kChannel) += bias_mps2;
    ps.project(y, p);
    detected += p.squaredNorm() > threshold ? 1 : 0;
  }
  EXPECT_NEAR(static_cast<double>(detected) / kSamples, 1.0 - kPmd, 0.0075);
}

}  // namespace
}  // namespace redlab::estimators
