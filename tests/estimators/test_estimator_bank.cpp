// The estimator bank: six estimators and the parity FDI on one block, against seeded simulations
// with known truth (sim_support.hpp). Statistics, not single numbers, are asserted; every
// tolerance says which statistic it bounds and by how many standard errors.

#include <cmath>
#include <iostream>
#include <stdexcept>
#include <string>

#include <gtest/gtest.h>

#include "alloc_counter.hpp"
#include "redlab/estimators/estimator_bank.hpp"
#include "sim_support.hpp"

namespace redlab::estimators {
namespace {

/// Channel noise sd of the simulated readings (m/s²), about the ADXL-203's 1 mg.
constexpr double kSigma_mps2 = 0.01;

/// A block at rest tilted on the table: about 1 g, off every axis.
const Vec3 kTruth_inB(1.2, -0.8, 9.70);

ChannelNoise white_noise(const Block& block) {
  return ChannelNoise::white(block.channel_count(), kSigma_mps2 * kSigma_mps2);
}

Measurement measurement(const VecN& y, const Block& block) {
  Measurement m;
  m.y = y;
  m.mask = block.all_channels();
  return m;
}

/// Per-component running mean and variance of estimate errors.
struct ErrorStats {
  Vec3 sum = Vec3::Zero();
  Vec3 sum_sq = Vec3::Zero();
  int count{0};
  void add(const Vec3& e) {
    sum += e;
    sum_sq += e.cwiseProduct(e);
    ++count;
  }
  Vec3 mean() const { return sum / count; }
  Vec3 mean_square() const { return sum_sq / count; }
};

class EstimatorBankMonteCarlo : public ::testing::TestWithParam<const char*> {};

TEST_P(EstimatorBankMonteCarlo, AllSixEstimatesAreUnbiasedAndAsPreciseAsTheirModelSays) {
  const Block block = make_preset(GetParam());
  const ChannelNoise noise = white_noise(block);
  EstimatorBank bank(block, noise);
  ASSERT_TRUE(bank.net_training_report().has_value());
  std::cout << "[ report   ] " << GetParam() << " bank net: " << bank.net_training_report()->epochs
            << " epochs, MSE " << bank.net_training_report()->final_mse << " (m/s^2)^2, stop: "
            << to_string(bank.net_training_report()->stop_reason) << "\n";

  test::ChannelSimulator sim(block, noise.R(), 4242);
  constexpr int kSamples = 4000;
  constexpr int kKalmanSettle = 200;  // samples for the Kalman filter to reach steady state
  std::array<ErrorStats, kBankEstimatorCount> stats{};
  BankResult out;
  for (int k = 0; k < kSamples; ++k) {
    bank.update(measurement(sim.readings(kTruth_inB), block), 0.01, out);
    ASSERT_EQ(out.mask, block.all_channels()) << "sample " << k << ": nothing failed, nothing may be excluded";
    for (int e = 0; e < kBankEstimatorCount; ++e) {
      const BankEstimate& be = out.estimators[static_cast<std::size_t>(e)];
      ASSERT_EQ(be.status, Status::kOk) << be.name << " at sample " << k;
      ASSERT_TRUE(be.estimate.valid) << be.name;
      if (e == static_cast<int>(BankEstimator::kKalman) && k < kKalmanSettle) continue;
      stats[static_cast<std::size_t>(e)].add(be.estimate.f_inB - kTruth_inB);
    }
  }
  EXPECT_EQ(out[BankEstimator::kNoRedundancy].name, "no-redundancy");
  EXPECT_EQ(out[BankEstimator::kNeuralNet].name, "neural-net");

  // The linear estimators report their exact error covariance P under the simulated R.
  for (const BankEstimator id : {BankEstimator::kNoRedundancy, BankEstimator::kLeastSquares,
                                 BankEstimator::kMaxLikelihood, BankEstimator::kBayesian}) {
    const ErrorStats& s = stats[slot(id)];
    const Mat3& P = out[id].estimate.P_inB;
    for (int c = 0; c < 3; ++c) {
      const double sd = std::sqrt(P(c, c));
      // Mean of 4000 errors of sd `sd`: standard error sd/√4000; 4 standard errors.
      EXPECT_LE(std::abs(s.mean()(c)), 4.0 * sd / std::sqrt(double{kSamples}))
          << out[id].name << " component " << c;
      // Mean square over 4000 Gaussian errors has relative sd √(2/4000) = 2.2%; ±10% is 4.5 sd.
      EXPECT_NEAR(s.mean_square()(c) / P(c, c), 1.0, 0.10) << out[id].name << " component " << c;
    }
  }

  const ErrorStats& ls = stats[slot(BankEstimator::kLeastSquares)];
  // Kalman on a static block: steady-state variance ≈ √(D·r) with D = 1e-6 (m/s²)² per step and
  // r ≈ the LS variance (~4e-5), i.e. ≈ 0.15·r, and the static truth makes the actual error
  // smaller still; half the LS mean square leaves a margin of over 3×.
  const ErrorStats& kf = stats[slot(BankEstimator::kKalman)];
  for (int c = 0; c < 3; ++c) {
    EXPECT_LT(kf.mean_square()(c), 0.5 * ls.mean_square()(c)) << "kalman component " << c;
  }
  // The linear net is a regression fitted on 400 samples: its prediction at a point carries the
  // fit's error, sd ≈ σ_LS·√(p/N_train) with p = n + 1 coefficients per output, so its bias is
  // bounded by 4·σ_LS·√(1/N_test + p/N_train); its mean square by LS's plus that bias squared
  // at 4 sd, (4·σ_LS)²·p/N_train, plus the 4.5-sd sampling margin of 10%.
  const ErrorStats& nn = stats[slot(BankEstimator::kNeuralNet)];
  const double p = block.channel_count() + 1.0;
  for (int c = 0; c < 3; ++c) {
    const double sd_ls = std::sqrt(ls.mean_square()(c));
    EXPECT_LE(std::abs(nn.mean()(c)), 4.0 * sd_ls * std::sqrt(1.0 / kSamples + p / 400.0))
        << "neural-net component " << c;
    EXPECT_LE(nn.mean_square()(c), ls.mean_square()(c) * (1.0 + 16.0 * p / 400.0 + 0.10))
        << "neural-net component " << c;
  }
}

INSTANTIATE_TEST_SUITE_P(Blocks, EstimatorBankMonteCarlo, ::testing::Values("n4-octa", "n6-cone"),
                         [](const auto& param_info) {
                           const std::string spec(param_info.param);
                           return spec.substr(0, 2) + "_" + spec.substr(3);
                         });

TEST(EstimatorBank, BiasStepOnOneSensorIsIsolatedAndEveryEstimatorContinuesOnTheReducedMask) {
  const Block block = make_preset("n4-octa");
  const ChannelNoise noise = white_noise(block);
  EstimatorBank bank(block, noise);
  test::ChannelSimulator sim(block, noise.R(), 77);
  BankResult out;
  for (int k = 0; k < 200; ++k) {
    bank.update(measurement(sim.readings(kTruth_inB), block), 0.01, out);
    ASSERT_EQ(out.mask, block.all_channels());
  }

  // A 20σ bias step on channel 2 (sensor S2, channels 2 and 3). The FDI tests isolate a 10σ step
  // within 20 samples; 20σ must not take longer.
  constexpr int kFaultChannel = 2;
  constexpr double kBias_mps2 = 20.0 * kSigma_mps2;
  const int faulty_sensor = block.sensor_of(kFaultChannel);
  const ChannelMask reduced = block.all_channels().minus(block.channels_of(faulty_sensor));
  int isolated_at = -1;
  for (int k = 0; k < 20 && isolated_at < 0; ++k) {
    VecN y = sim.readings(kTruth_inB);
    y(kFaultChannel) += kBias_mps2;
    bank.update(measurement(y, block), 0.01, out);
    if (out.mask_changed) isolated_at = k;
  }
  ASSERT_GE(isolated_at, 0) << "a 20-sigma bias step was not isolated within 20 samples";
  EXPECT_EQ(out.fdi.state, FdiState::kIsolated);
  EXPECT_EQ(out.fdi.isolated_sensor, faulty_sensor);
  EXPECT_EQ(out.mask, reduced);
  EXPECT_EQ(bank.mask(), reduced);
  // The isolating sample itself was estimated on the reduced mask already.
  for (const BankEstimate& e : out.estimators) {
    EXPECT_EQ(e.status, Status::kOk) << e.name;
  }
  const auto& ls = dynamic_cast<const LeastSquares&>(bank.estimator(BankEstimator::kLeastSquares));
  EXPECT_EQ(ls.channels().mask(), reduced);
  const auto& nr = dynamic_cast<const NoRedundancy&>(bank.estimator(BankEstimator::kNoRedundancy));
  for (const int c : nr.triad_in_use()) {
    EXPECT_TRUE(reduced.test(c)) << "no-redundancy still uses excluded channel " << c;
  }
  EXPECT_EQ(bank.kalman().channels().mask(), reduced);
  EXPECT_EQ(bank.neural_net().substitution()(kFaultChannel, kFaultChannel), 0.0)
      << "the net must reconstruct the excluded channel, not read it";

  // The bias stays on; the estimates stay unbiased on the 6 remaining channels.
  constexpr int kAfter = 2000;
  std::array<ErrorStats, kBankEstimatorCount> stats{};
  for (int k = 0; k < kAfter; ++k) {
    VecN y = sim.readings(kTruth_inB);
    y(kFaultChannel) += kBias_mps2;
    bank.update(measurement(y, block), 0.01, out);
    ASSERT_FALSE(out.mask_changed) << "sample " << k << " after isolation: nothing else failed";
    for (int e = 0; e < kBankEstimatorCount; ++e) {
      ASSERT_EQ(out.estimators[static_cast<std::size_t>(e)].status, Status::kOk);
      stats[static_cast<std::size_t>(e)].add(out.estimators[static_cast<std::size_t>(e)].estimate.f_inB -
                                             kTruth_inB);
    }
  }
  const Mat3& P_ls = out[BankEstimator::kLeastSquares].estimate.P_inB;
  for (int e = 0; e < kBankEstimatorCount; ++e) {
    const BankEstimate& be = out.estimators[static_cast<std::size_t>(e)];
    const bool own_covariance = be.estimate.has_covariance && e != static_cast<int>(BankEstimator::kKalman);
    for (int c = 0; c < 3; ++c) {
      // Left in, the 20σ bias would shift the estimates by 0.2 m/s² times a gain of order 0.3.
      // Excluded, the mean of 2000 errors is within 4 standard errors: sd from the estimator's
      // own covariance for the four closed-form ones; for the Kalman filter (whose errors are
      // correlated, but whose mean is that of the same readings) and the net, LS's sd. The net
      // adds its fit error at the truth point, 4·σ_LS·√(p/N_train) with p = 9, N_train = 400.
      const double sd_ls = std::sqrt(P_ls(c, c));
      const double sd = own_covariance ? std::sqrt(be.estimate.P_inB(c, c)) : sd_ls;
      double bound = 4.0 * sd / std::sqrt(double{kAfter});
      if (e == static_cast<int>(BankEstimator::kNeuralNet)) bound += 4.0 * sd_ls * std::sqrt(9.0 / 400.0);
      EXPECT_LE(std::abs(stats[static_cast<std::size_t>(e)].mean()(c)), bound) << be.name << " component " << c;
    }
  }
}

TEST(EstimatorBank, MonitorOnlyReportsTheIsolationButKeepsEveryChannel) {
  const Block block = make_preset("n4-octa");
  const ChannelNoise noise = white_noise(block);
  BankOptions options;
  options.fdi_excludes = false;
  EstimatorBank bank(block, noise, options);
  test::ChannelSimulator sim(block, noise.R(), 78);
  BankResult out;
  constexpr int kFaultChannel = 2;
  int isolations = 0;
  int first = -1;
  for (int k = 0; k < 200; ++k) {
    VecN y = sim.readings(kTruth_inB);
    y(kFaultChannel) += 20.0 * kSigma_mps2;
    bank.update(measurement(y, block), 0.01, out);
    if (out.fdi.isolated_sensor >= 0) {
      ++isolations;
      if (first < 0) first = k;
      EXPECT_EQ(out.fdi.isolated_sensor, block.sensor_of(kFaultChannel));
    }
    ASSERT_EQ(out.mask, block.all_channels()) << "sample " << k;
    ASSERT_FALSE(out.mask_changed);
  }
  // Isolated as fast as with exclusion (within 20 samples), then re-armed and isolated again:
  // the fault stays, so the detector keeps reporting it.
  EXPECT_GE(first, 0);
  EXPECT_LT(first, 20);
  EXPECT_GE(isolations, 2);
  EXPECT_EQ(bank.mask(), block.all_channels());
  EXPECT_EQ(bank.detector().mask(), block.all_channels());
}

TEST(EstimatorBank, AChannelMissingFromTheMeasurementNarrowsTheMaskForEveryone) {
  const Block block = make_preset("n6-cone");
  EstimatorBank bank(block, white_noise(block));
  test::ChannelSimulator sim(block, white_noise(block).R(), 5);
  Measurement m = measurement(sim.readings(kTruth_inB), block);
  m.mask.set(4, false);
  m.y(4) = std::nan("");  // an absent channel may hold anything
  BankResult out;
  bank.update(m, 0.01, out);
  EXPECT_TRUE(out.mask_changed);
  ChannelMask expected = block.all_channels();
  expected.set(4, false);
  EXPECT_EQ(out.mask, expected);
  EXPECT_EQ(bank.detector().mask(), expected);
  for (const BankEstimate& e : out.estimators) {
    EXPECT_EQ(e.status, Status::kOk) << e.name;
    EXPECT_TRUE(e.estimate.f_inB.allFinite()) << e.name;
  }
  // Operator re-enables the channel.
  EXPECT_EQ(bank.set_mask(block.all_channels()), Status::kOk);
  EXPECT_EQ(bank.mask(), block.all_channels());
  EXPECT_EQ(bank.detector().mask(), block.all_channels());
}

TEST(EstimatorBank, TooFewChannelsReportNotObservableWithoutThrowing) {
  const Block block = make_preset("n6-cone");
  EstimatorBank bank(block, white_noise(block));
  EXPECT_EQ(bank.set_mask(ChannelMask(0b11)), Status::kNotObservable);
  BankResult out;
  bank.update(measurement(block.N() * kTruth_inB, block), 0.01, out);
  for (const BankEstimate& e : out.estimators) {
    EXPECT_EQ(e.status, Status::kNotObservable) << e.name;
    EXPECT_FALSE(e.estimate.valid) << e.name;
  }
  EXPECT_EQ(out.fdi.state, FdiState::kBlind);
}

TEST(EstimatorBank, UsesAGivenNetInsteadOfTraining) {
  const Block block = make_preset("n4-octa");
  const ChannelNoise noise = white_noise(block);
  const TrainedNet trained = train_bank_net(block, noise);
  BankOptions options;
  options.net = trained.net;
  EstimatorBank bank(block, noise, options);
  EXPECT_FALSE(bank.net_training_report().has_value());
  EXPECT_EQ(bank.neural_net().net(), trained.net);
}

TEST(EstimatorBank, BadConfigurationIsRejectedNamingWhatIsWrong) {
  const Block block = make_preset("n4-octa");
  const auto message_of = [](auto&& build) -> std::string {
    try {
      build();
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "(no exception)";
  };
  // Noise for 6 channels on an 8-channel block.
  EXPECT_NE(message_of([&] { EstimatorBank b(block, ChannelNoise::white(6, 1e-4)); }).find("8"),
            std::string::npos);
  BankOptions wrong_net;
  wrong_net.net_training.layer_sizes = {4};
  EXPECT_NE(message_of([&] { EstimatorBank b(block, white_noise(block), wrong_net); }).find("layer_sizes"),
            std::string::npos);
  BankOptions no_samples;
  no_samples.net_training.sample_count = 0;
  EXPECT_NE(message_of([&] { EstimatorBank b(block, white_noise(block), no_samples); }).find("sample_count"),
            std::string::npos);
  EstimatorBank bank(block, white_noise(block));
  const std::string mask_message = message_of([&] { bank.set_mask(ChannelMask(1U << 9)); });
  EXPECT_NE(mask_message.find("channel(s) 9"), std::string::npos) << mask_message;
  EXPECT_NE(mask_message.find("n4-octa"), std::string::npos) << mask_message;
}

TEST(EstimatorBankAllocations, UpdateAllocatesNothingExceptOnTheSampleThatChangesTheMask) {
  const Block block = make_preset("n4-octa");
  const ChannelNoise noise = white_noise(block);
  EstimatorBank bank(block, noise);
  test::ChannelSimulator sim(block, noise.R(), 99);
  // Pre-generate readings so the simulator's own allocations stay out of the scope.
  std::vector<Measurement> clean;
  std::vector<Measurement> faulty;
  for (int k = 0; k < 200; ++k) {
    clean.push_back(measurement(sim.readings(kTruth_inB), block));
    Measurement f = measurement(sim.readings(kTruth_inB), block);
    f.y(5) += 20.0 * kSigma_mps2;
    faulty.push_back(f);
  }
  BankResult out;
  {
    const test::AllocationScope scope;
    for (const Measurement& m : clean) bank.update(m, 0.01, out);
    EXPECT_EQ(scope.count(), 0U) << "fault-free updates allocated";
  }
  std::size_t k = 0;
  for (; k < faulty.size() && !out.mask_changed; ++k) bank.update(faulty[k], 0.01, out);
  ASSERT_TRUE(out.mask_changed) << "the 20-sigma step on channel 5 was not isolated";
  {
    const test::AllocationScope scope;
    for (; k < faulty.size(); ++k) bank.update(faulty[k], 0.01, out);
    EXPECT_EQ(scope.count(), 0U) << "updates on the reduced mask allocated";
  }
  EXPECT_FALSE(bank.mask().test(5));
}

}  // namespace
}  // namespace redlab::estimators
