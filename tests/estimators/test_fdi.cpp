// Fault detector: false-alarm rates, detection and isolation of steps and stuck channels, exclusion
// and re-arming, drift detection by the CUSUM, and the geometry-driven modes. All on seeded
// simulations (sim_support.hpp) with known truth.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/fdi.hpp"
#include "redlab/estimators/parity.hpp"
#include "redlab/estimators/stats.hpp"
#include "sim_support.hpp"
#include "estimator_test_values.hpp"

namespace redlab::estimators {
namespace {

/// Channel noise of 0.01 m/s² sd (the ADXL-203 order), independent and equal ((m/s²)²).
using test_values::equal_noise;
using test_values::kSigma_mps2;

/// A random true specific force: gravity in a random tilt plus a little motion (m/s²).
Vec3 random_truth(std::mt19937_64& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Vec3 g(u(rng), u(rng), u(rng) + 2.0);
  return g.normalized() * kGravity + Vec3(u(rng), u(rng), u(rng));
}

enum class FaultKind { kBiasStep, kStuck };

// ---- false alarms ----

struct RateCase {
  const char* preset;
  double p_fa;
};

class FdiFalseAlarms : public ::testing::TestWithParam<RateCase> {};

TEST_P(FdiFalseAlarms, InstantaneousRateMatchesPfaAndCusumStaysWithinItsBound) {
  const RateCase rc = GetParam();
  const Block block = make_preset(rc.preset);
  // Correlated, unequal noise: the rate is right only if the whitening is.
  const MatNN R = test::spread_correlated_R(block.channel_count());
  FdiOptions opt;
  opt.p_fa = rc.p_fa;
  FaultDetector det(block, R, opt);
  test::ChannelSimulator sim(block, R, 4242);
  std::mt19937_64 rng(7);
  const Vec3 f_inB = random_truth(rng);
  constexpr long kSamples = 200000;
  long instant = 0;
  long cusum = 0;
  long raised = 0;
  long isolations = 0;
  FdiState before = det.state();
  for (long k = 0; k < kSamples; ++k) {
    const FdiResult r = det.update(sim.readings(f_inB));
    instant += r.instant_alarm ? 1 : 0;
    cusum += r.cusum_alarm ? 1 : 0;
    raised += (before == FdiState::kMonitoring && r.state != FdiState::kMonitoring) ? 1 : 0;
    isolations += r.state == FdiState::kIsolated ? 1 : 0;
    before = det.state();
  }
  // Binomial count: sd √(N·p(1−p)) (14 for p_fa = 1e-3, 44 for 1e-2); 4.5 sd either way.
  const double expected = kSamples * rc.p_fa;
  const double sd = std::sqrt(kSamples * rc.p_fa * (1.0 - rc.p_fa));
  EXPECT_NEAR(static_cast<double>(instant), expected, 4.5 * sd);
  // The CUSUMs are set for at most cusum_rate alarms per sample (20 expected here at most): allow
  // 4 Poisson sd above the bound.
  const double cusum_bound = kSamples * opt.cusum_rate;
  EXPECT_LE(static_cast<double>(cusum), cusum_bound + 4.0 * std::sqrt(cusum_bound));
  // Alarms raised: at most one per firing sample of either test.
  EXPECT_LE(raised, instant + cusum);
  // No healthy sensor is ever excluded (measured: none in 8·10⁶ fault-free samples per preset).
  EXPECT_EQ(isolations, 0);
  EXPECT_EQ(det.mask(), block.all_channels());
}

INSTANTIATE_TEST_SUITE_P(ConeAndOcta, FdiFalseAlarms,
                         ::testing::Values(RateCase{"n6-cone", 1e-3}, RateCase{"n6-cone", 1e-2},
                                           RateCase{"n4-octa", 1e-3}, RateCase{"n4-octa", 1e-2}),
                         [](const ::testing::TestParamInfo<RateCase>& param_info) {
                           std::string s = param_info.param.preset;
                           std::replace(s.begin(), s.end(), '-', '_');
                           return s + (param_info.param.p_fa < 5e-3 ? "_pfa_1e_3" : "_pfa_1e_2");
                         });

// ---- noise correlated in time ----

/// Counts over a fault-free run whose channel noise is AR(1) in time with correlation `rho`
/// (marginal covariance R, as a first-order output filter sampled fast gives), run through a
/// detector told `rho_assumed`.
struct CorrelatedRun {
  long instant{0};
  long cusum{0};
  long isolations{0};
};
CorrelatedRun run_correlated(const Block& block, double rho, double rho_assumed, long samples) {
  const MatNN R = equal_noise(block.channel_count());
  FdiOptions opt;
  opt.noise_correlation = rho_assumed;
  FaultDetector det(block, R, opt);
  test::ChannelSimulator sim(block, R, 9001);
  std::mt19937_64 rng(11);
  const Vec3 f_inB = random_truth(rng);
  const VecN clean = block.N() * f_inB;
  VecN e = sim.noise();
  const double innovation = std::sqrt(1.0 - rho * rho);
  CorrelatedRun out;
  for (long k = 0; k < samples; ++k) {
    e = rho * e + innovation * sim.noise();
    const FdiResult r = det.update(clean + e);
    out.instant += r.instant_alarm ? 1 : 0;
    out.cusum += r.cusum_alarm ? 1 : 0;
    out.isolations += r.state == FdiState::kIsolated ? 1 : 0;
  }
  return out;
}

// The ADXL-203's 50 Hz output filter sampled at 2 kHz: ρ = e^(−2π·50/2000) = 0.855. Told ρ, the
// detector keeps its fault-free rates; not told, its window sums see 12.8 times the variance they
// assume, and it raises CUSUM alarms by the thousand and excludes healthy sensors.
TEST(FdiCorrelatedNoise, TheCorrectionKeepsTheFaultFreeRatesOfAFilteredSensor) {
  const Block block = make_preset("n4-octa");
  constexpr double kRho = 0.855;
  constexpr long kSamples = 100000;
  const FdiOptions defaults;

  const CorrelatedRun told = run_correlated(block, kRho, kRho, kSamples);
  // The χ² test sees one sample's marginal distribution, unchanged by the correlation: binomial
  // count with sd √(N·p) ≈ 10, 4.5 sd either way. (Its alarms come in correlated runs, which
  // widens the spread of the count but not its mean; measured within 1 sd of 100.)
  const double expected = kSamples * defaults.p_fa;
  EXPECT_NEAR(static_cast<double>(told.instant), expected, 4.5 * std::sqrt(expected) * 2.0);
  // CUSUM bound as in the white-noise test (10 alarms at most here), 4 Poisson sd above it.
  const double cusum_bound = kSamples * defaults.cusum_rate;
  EXPECT_LE(static_cast<double>(told.cusum), cusum_bound + 4.0 * std::sqrt(cusum_bound));
  EXPECT_EQ(told.isolations, 0);

  const CorrelatedRun not_told = run_correlated(block, kRho, 0.0, kSamples);
  EXPECT_GT(static_cast<double>(not_told.cusum), 20.0 * cusum_bound);
}

TEST(FdiCorrelatedNoise, ACorrelationOutsideZeroToOneIsRefused) {
  const Block block = make_preset("n4-octa");
  for (const double rho : {-0.1, 1.0, std::numeric_limits<double>::quiet_NaN()}) {
    FdiOptions opt;
    opt.noise_correlation = rho;
    EXPECT_THROW(FaultDetector(block, equal_noise(block.channel_count()), opt), std::invalid_argument);
  }
}

// ---- detection and isolation of abrupt faults ----

struct StepCase {
  const char* preset;
  FaultKind kind;
};

class FdiStepFaults : public ::testing::TestWithParam<StepCase> {};

/// Trials per channel. Measured success is ≈ 99.8% per channel (1 s-1.5 s of run time); with
/// 1000 trials its binomial sd is 0.14%, so the required 99% sits > 5 sd below it.
constexpr int kTrials = 1000;
constexpr int kRequiredSuccesses = 990;
constexpr int kWarmupSamples = 20;
constexpr int kSampleBudget = 10;
constexpr double kFaultSize_inSigma = 5.0;

TEST_P(FdiStepFaults, DetectsAndIsolatesEveryChannelWithinTenSamples) {
  const StepCase sc = GetParam();
  const Block block = make_preset(sc.preset);
  const int n = block.channel_count();
  const MatNN R = equal_noise(n);
  test::ChannelSimulator sim(block, R, sc.kind == FaultKind::kBiasStep ? 11 : 12);
  std::mt19937_64 rng(13);
  std::bernoulli_distribution coin(0.5);
  for (int c = 0; c < n; ++c) {
    int successes = 0;
    int wrong = 0;
    int premature = 0;
    for (int t = 0; t < kTrials; ++t) {
      FaultDetector det(block, R);
      const Vec3 f_inB = random_truth(rng);
      const double offset_mps2 = (coin(rng) ? 1.0 : -1.0) * kFaultSize_inSigma * kSigma_mps2;
      const double stuck_at_mps2 = block.axis_inB(c).dot(f_inB) + offset_mps2;
      for (int k = -kWarmupSamples + 1; k <= kSampleBudget; ++k) {
        VecN y = sim.readings(f_inB);
        if (k >= 1) {
          y(c) = sc.kind == FaultKind::kBiasStep ? y(c) + offset_mps2 : stuck_at_mps2;
        }
        const FdiResult r = det.update(y);
        if (r.state == FdiState::kIsolated) {
          if (k < 1) {
            ++premature;
          } else if (r.isolated_sensor == block.sensor_of(c)) {
            ++successes;
          } else {
            ++wrong;
          }
          break;
        }
      }
    }
    EXPECT_GE(successes, kRequiredSuccesses)
        << block.channel_label(c) << ": " << wrong << " wrong, " << premature
        << " before the fault, " << kTrials - successes - wrong - premature << " too late";
  }
}

INSTANTIATE_TEST_SUITE_P(ConeAndOcta, FdiStepFaults,
                         ::testing::Values(StepCase{"n6-cone", FaultKind::kBiasStep},
                                           StepCase{"n6-cone", FaultKind::kStuck},
                                           StepCase{"n4-octa", FaultKind::kBiasStep},
                                           StepCase{"n4-octa", FaultKind::kStuck}),
                         [](const ::testing::TestParamInfo<StepCase>& param_info) {
                           std::string s = param_info.param.preset;
                           std::replace(s.begin(), s.end(), '-', '_');
                           return s + (param_info.param.kind == FaultKind::kBiasStep ? "_bias_step" : "_stuck");
                         });

// ---- exclusion, re-arming and geometry ----

/// Feeds readings with `bias_mps2` added on `channel` until the detector isolates a sensor or
/// `max_samples` pass. Returns the last result and the number of samples used.
struct RunResult {
  FdiResult last;
  int samples{0};
  bool alarm_seen{false};
  bool isolated{false};
};
RunResult run_with_bias(FaultDetector& det, test::ChannelSimulator& sim, const Vec3& f_inB,
                        const std::vector<std::pair<int, double>>& biases, int max_samples) {
  RunResult rr;
  for (int k = 0; k < max_samples; ++k) {
    VecN y = sim.readings(f_inB);
    for (const auto& [channel, bias] : biases) {
      y(channel) += bias;
    }
    rr.last = det.update(y);
    rr.samples = k + 1;
    rr.alarm_seen = rr.alarm_seen || rr.last.state != FdiState::kMonitoring;
    if (rr.last.state == FdiState::kIsolated) {
      rr.isolated = true;
      break;
    }
  }
  return rr;
}

constexpr double kLargeFault_mps2 = 10.0 * kSigma_mps2;

TEST(FdiExclusion, ConeExcludesFailedSensorRearmsAndIsolatesSecondFault) {
  const Block block = make_preset("n6-cone");
  const MatNN R = equal_noise(6);
  FaultDetector det(block, R);
  test::ChannelSimulator sim(block, R, 31);
  const Vec3 f_inB(0.3, -0.2, kGravity);
  ASSERT_FALSE(run_with_bias(det, sim, f_inB, {}, 50).isolated);

  // First fault: S3 (channel 2).
  const RunResult first = run_with_bias(det, sim, f_inB, {{2, kLargeFault_mps2}}, 20);
  ASSERT_TRUE(first.isolated);
  EXPECT_EQ(first.last.isolated_sensor, 2);
  EXPECT_EQ(first.last.mask, block.all_channels().minus(block.channels_of(2)));
  EXPECT_EQ(det.mask(), first.last.mask);
  EXPECT_EQ(det.parity().dim(), 2);
  EXPECT_EQ(first.last.mode, FdiMode::kDetectAndIsolate);
  // Re-armed: S3 still reads wrong but is ignored; nothing further is flagged.
  const RunResult quiet = run_with_bias(det, sim, f_inB, {{2, kLargeFault_mps2}}, 100);
  EXPECT_FALSE(quiet.isolated);
  EXPECT_EQ(det.state(), FdiState::kMonitoring);

  // Second fault: S5 (channel 4) on the reduced geometry.
  const RunResult second = run_with_bias(det, sim, f_inB, {{2, kLargeFault_mps2}, {4, kLargeFault_mps2}}, 20);
  ASSERT_TRUE(second.isolated);
  EXPECT_EQ(second.last.isolated_sensor, 4);
  EXPECT_EQ(det.mask(), block.all_channels().minus(block.channels_of(2)).minus(block.channels_of(4)));
  ASSERT_EQ(det.excluded_sensors().size(), 2U);
  EXPECT_EQ(det.excluded_sensors()[0], 2);
  EXPECT_EQ(det.excluded_sensors()[1], 4);
  // Four sensors left: one parity dimension, every fault looks alike.
  EXPECT_EQ(det.mode(), FdiMode::kDetectOnly);

  // Third fault: detected and confirmed, never attributed.
  const RunResult third = run_with_bias(
      det, sim, f_inB, {{2, kLargeFault_mps2}, {4, kLargeFault_mps2}, {0, kLargeFault_mps2}}, 100);
  EXPECT_TRUE(third.alarm_seen);
  EXPECT_FALSE(third.isolated);
  EXPECT_EQ(third.last.state, FdiState::kConfirmed);
  EXPECT_EQ(det.mask().count(), 4);
}

TEST(FdiExclusion, OctaExcludesBothChannelsOfTheDualSensorThenDetectsOnly) {
  const Block block = make_preset("n4-octa");
  const MatNN R = equal_noise(8);
  FaultDetector det(block, R);
  test::ChannelSimulator sim(block, R, 32);
  const Vec3 f_inB(-1.0, 0.5, kGravity);
  ASSERT_FALSE(run_with_bias(det, sim, f_inB, {}, 50).isolated);

  // S2.b (channel 3) fails; the whole of S2 (channels 2 and 3) must go.
  const RunResult first = run_with_bias(det, sim, f_inB, {{3, kLargeFault_mps2}}, 20);
  ASSERT_TRUE(first.isolated);
  EXPECT_EQ(first.last.isolated_sensor, 1);
  EXPECT_FALSE(det.mask().test(2));
  EXPECT_FALSE(det.mask().test(3));
  EXPECT_EQ(det.mask().count(), 6);
  EXPECT_EQ(det.parity().dim(), 3);
  EXPECT_EQ(det.mode(), FdiMode::kDetectOnly);

  // A second fault (S4.a, channel 6) is detected and confirmed but not attributed.
  const RunResult second = run_with_bias(det, sim, f_inB, {{3, kLargeFault_mps2}, {6, kLargeFault_mps2}}, 100);
  EXPECT_TRUE(second.alarm_seen);
  EXPECT_FALSE(second.isolated);
  EXPECT_EQ(second.last.state, FdiState::kConfirmed);
  ASSERT_EQ(det.excluded_sensors().size(), 1U);

  // After two sensor exclusions (set by the operator here) the block can still only detect.
  const int failed[] = {1, 3};
  EXPECT_EQ(det.set_mask(block.without_sensors(failed)), FdiMode::kDetectOnly);
  EXPECT_EQ(det.parity().dim(), 1);
  EXPECT_EQ(det.state(), FdiState::kMonitoring);
  EXPECT_TRUE(det.excluded_sensors().empty());
}

TEST(FdiExclusion, TriadHasNoParityAndIsBlind) {
  const Block block = make_preset("triad");
  FaultDetector det(block, equal_noise(3));
  EXPECT_EQ(det.mode(), FdiMode::kNone);
  EXPECT_EQ(det.state(), FdiState::kBlind);
  VecN y = block.N() * Vec3(0.0, 0.0, kGravity);
  y(1) += 1000.0 * kSigma_mps2;
  const FdiResult r = det.update(y);
  EXPECT_EQ(r.state, FdiState::kBlind);
  EXPECT_EQ(r.mode, FdiMode::kNone);
  EXPECT_FALSE(r.instant_alarm);
  EXPECT_EQ(r.isolated_sensor, -1);
}

TEST(FdiExclusion, SingleSampleGlitchRaisesAlarmButNeverExcludes) {
  // Every isolation window leaves out its largest sample, so a one-sample spike, however large
  // and whether or not an alarm is already open, cannot exclude a sensor. The alarm clears when
  // the following samples are consistent with noise.
  const Block block = make_preset("n6-cone");
  const MatNN R = equal_noise(6);
  test::ChannelSimulator sim(block, R, 33);
  const Vec3 f_inB(0.0, 0.0, kGravity);
  constexpr int kGlitchTrials = 600;
  int raised = 0;
  int cleared_within_10 = 0;
  for (int t = 0; t < kGlitchTrials; ++t) {
    FaultDetector det(block, R);
    for (int k = 0; k < 10; ++k) {
      det.update(sim.readings(f_inB));
    }
    VecN y = sim.readings(f_inB);
    y(t % 6) += (t % 2 == 0 ? 30.0 : -30.0) * kSigma_mps2;
    raised += det.update(y).state == FdiState::kAlarm ? 1 : 0;
    int cleared_at = -1;
    for (int k = 1; k <= 30; ++k) {
      const FdiResult r = det.update(sim.readings(f_inB));
      ASSERT_NE(r.state, FdiState::kIsolated) << "trial " << t;
      if (cleared_at < 0 && r.state == FdiState::kMonitoring) {
        cleared_at = k;
      }
    }
    cleared_within_10 += (cleared_at > 0 && cleared_at <= 10) ? 1 : 0;
  }
  EXPECT_EQ(raised, kGlitchTrials);
  // Staying in alarm 10 samples needs the post-glitch mean to look significant throughout;
  // measured ≈ 0.3% of trials, so 2% fails only on a real regression.
  EXPECT_GE(cleared_within_10, kGlitchTrials * 98 / 100);
}

TEST(FdiExclusion, IgnoresBadReadingsAndMaskedOutChannels) {
  const Block block = make_preset("n6-cone");
  FaultDetector det(block, equal_noise(6));
  VecN y = block.N() * Vec3(0.0, 0.0, kGravity);
  y(1) = std::numeric_limits<double>::quiet_NaN();
  FdiResult r = det.update(y);
  EXPECT_FALSE(r.input_ok);
  EXPECT_EQ(r.state, FdiState::kMonitoring);
  VecN short_y(4);
  short_y.setZero();
  EXPECT_FALSE(det.update(short_y).input_ok);
  // With S2 masked out its NaN no longer matters.
  det.set_mask(block.all_channels().minus(block.channels_of(1)));
  r = det.update(y);
  EXPECT_TRUE(r.input_ok);
  EXPECT_FALSE(r.instant_alarm);
  EXPECT_THROW(det.set_mask(ChannelMask(1U << 7)), std::invalid_argument);
}

// ---- slow drift ----

TEST(FdiDrift, SlowRampIsCaughtByCusumLongBeforeTheInstantaneousTest) {
  // Ramp of 0.02 σ per sample on one channel. The instantaneous test on the same readings is
  // evaluated on its own (a ParitySpace of the full mask and the χ² threshold), so its detection
  // time is known even when the detector has already excluded the drifting sensor.
  const Block block = make_preset("n6-cone");
  const MatNN R = equal_noise(6);
  const FdiOptions opt;
  const ParitySpace full(block, block.all_channels(), R);
  const double threshold = stats::chi2_threshold(opt.p_fa, full.dim());
  test::ChannelSimulator sim(block, R, 34);
  std::mt19937_64 rng(35);
  constexpr double kRamp_inSigmaPerSample = 0.02;
  constexpr int kRampTrials = 200;
  constexpr int kMaxSamples = 2000;
  std::vector<int> cusum_at;
  std::vector<int> instant_at;
  int cusum_first = 0;
  int correctly_isolated = 0;
  VecN p;
  for (int t = 0; t < kRampTrials; ++t) {
    FaultDetector det(block, R, opt);
    const int c = t % 6;
    const Vec3 f_inB = random_truth(rng);
    int k_cusum = -1;
    int k_instant = -1;
    int isolated = -1;
    for (int k = 1; k <= kMaxSamples && (k_instant < 0 || isolated < 0); ++k) {
      VecN y = sim.readings(f_inB);
      y(c) += kRamp_inSigmaPerSample * k * kSigma_mps2;
      full.project(y, p);
      if (k_instant < 0 && p.squaredNorm() > threshold) {
        k_instant = k;
      }
      if (isolated < 0) {
        const FdiResult r = det.update(y);
        if (k_cusum < 0 && r.cusum_alarm) {
          k_cusum = k;
        }
        if (r.state == FdiState::kIsolated) {
          isolated = r.isolated_sensor;
        }
      }
    }
    ASSERT_GT(k_cusum, 0) << "trial " << t;
    ASSERT_GT(k_instant, 0) << "trial " << t;
    cusum_at.push_back(k_cusum);
    instant_at.push_back(k_instant);
    cusum_first += k_cusum < k_instant ? 1 : 0;
    correctly_isolated += isolated == block.sensor_of(c) ? 1 : 0;
  }
  const auto median = [](std::vector<int> v) {
    std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  const int cusum_median = median(cusum_at);
  const int instant_median = median(instant_at);
  // Measured: CUSUM median 65 samples (bias 1.3 σ), instantaneous test median 121 (2.4 σ); the
  // CUSUM fired first in 87% of trials. 65 samples is close to what any test can do at this
  // false-alarm level (the accumulated non-centrality Σ(0.014·k)² only reaches ~20 by k ≈ 65),
  // while the instantaneous test also fires early by pure chance (p_fa per sample), so "first" is
  // asked of 80% of trials, and the medians must differ by a third at least.
  EXPECT_LT(cusum_median * 3, instant_median * 2) << cusum_median << " vs " << instant_median;
  EXPECT_GE(cusum_first, kRampTrials * 80 / 100);
  EXPECT_GE(correctly_isolated, kRampTrials * 97 / 100);
}


// ---- changing p_fa while running ----

/// Instantaneous alarms over `samples` fault-free samples (at `f_inB`).
long count_instant_alarms(FaultDetector& det, test::ChannelSimulator& sim, const Vec3& f_inB, long samples) {
  long instant = 0;
  for (long k = 0; k < samples; ++k) {
    instant += det.update(sim.readings(f_inB)).instant_alarm ? 1 : 0;
  }
  return instant;
}

TEST(FdiSetFalseAlarm, TheInstantaneousRateFollowsEachNewPfa) {
  const Block block = make_preset("n6-cone");
  const MatNN R = test::spread_correlated_R(block.channel_count());
  FaultDetector det(block, R);  // p_fa = 1e-3
  test::ChannelSimulator sim(block, R, 4343);
  std::mt19937_64 rng(17);
  const Vec3 f_inB = random_truth(rng);
  (void)count_instant_alarms(det, sim, f_inB, 1000);
  // The χ² test looks at one sample at a time, whatever the detector's state, and fault-free
  // samples are independent: the count over N samples is binomial(N, p_fa), sd √(N·p(1−p)).
  // 4.5 sd either way (a chance of 7·10⁻⁶ per check on a correct detector). The old rate is 10
  // times off in both steps (50 vs 500, 1000 vs 200), far outside either band.
  for (const auto& [p_fa, samples] : {std::pair{1e-2, 50000L}, std::pair{2e-3, 100000L}}) {
    SCOPED_TRACE(p_fa);
    det.set_false_alarm_probability(p_fa);
    EXPECT_EQ(det.options().p_fa, p_fa);
    const long instant = count_instant_alarms(det, sim, f_inB, samples);
    const double n = static_cast<double>(samples);
    const double expected = n * p_fa;  // 500 (sd 22), then 200 (sd 14)
    EXPECT_NEAR(static_cast<double>(instant), expected, 4.5 * std::sqrt(n * p_fa * (1.0 - p_fa)));
    EXPECT_EQ(det.mask(), block.all_channels());
  }
}

TEST(FdiSetFalseAlarm, ThresholdsAreTheConstructorsForTheNewPfaAndTheCusumRatioIsKept) {
  const Block block = make_preset("n4-octa");
  const MatNN R = equal_noise(block.channel_count());
  const FdiOptions defaults;
  FaultDetector det(block, R, defaults);
  for (const double p_fa : {1e-2, 1e-4, 1e-6, 1e-7}) {
    SCOPED_TRACE(p_fa);
    det.set_false_alarm_probability(p_fa);
    FdiOptions opt;
    opt.p_fa = p_fa;
    opt.cusum_rate = defaults.cusum_rate / defaults.p_fa * p_fa;  // one tenth of p_fa
    const FaultDetector fresh(block, R, opt);
    EXPECT_EQ(det.chi2_threshold(), fresh.chi2_threshold());
    EXPECT_EQ(det.chi2_threshold(), stats::chi2_threshold(p_fa, det.parity().dim()));
    EXPECT_EQ(det.cusum_threshold(), fresh.cusum_threshold());
    EXPECT_EQ(det.options().cusum_rate, opt.cusum_rate);
    EXPECT_EQ(det.isolation_threshold(1), fresh.isolation_threshold(1));
    // The result reports the probability with its threshold.
    const FdiResult r = det.update(block.N() * Vec3(0.0, 0.0, kGravity));
    EXPECT_EQ(r.p_fa, p_fa);
    EXPECT_EQ(r.threshold, fresh.chi2_threshold());
  }
  // χ²_5 at 10⁻⁴ is 25.74 (tables): the figure the session reports for the octahedron.
  det.set_false_alarm_probability(1e-4);
  EXPECT_NEAR(det.chi2_threshold(), 25.745, 0.001);
}

TEST(FdiSetFalseAlarm, RestartsDetectionButKeepsTheMaskAndTheExcludedSensors) {
  const Block block = make_preset("n6-cone");
  const MatNN R = equal_noise(6);
  FaultDetector det(block, R);
  test::ChannelSimulator sim(block, R, 34);
  const Vec3 f_inB(0.3, -0.2, kGravity);
  const RunResult first = run_with_bias(det, sim, f_inB, {{2, kLargeFault_mps2}}, 20);
  ASSERT_TRUE(first.isolated);
  // An open alarm (a one-sample glitch on another channel) is dropped by the change.
  VecN y = sim.readings(f_inB);
  y(0) += 30.0 * kSigma_mps2;
  ASSERT_EQ(det.update(y).state, FdiState::kAlarm);
  det.set_false_alarm_probability(1e-5);
  EXPECT_EQ(det.state(), FdiState::kMonitoring);
  EXPECT_EQ(det.mask(), block.all_channels().minus(block.channels_of(2)));
  ASSERT_EQ(det.excluded_sensors().size(), 1U);
  EXPECT_EQ(det.excluded_sensors()[0], 2);
  FdiOptions opt;
  opt.p_fa = 1e-5;
  EXPECT_EQ(det.chi2_threshold(), FaultDetector(block, R, opt, det.mask()).chi2_threshold());
  // A fault that persists raises the alarm again under the new threshold and is isolated.
  const RunResult second = run_with_bias(det, sim, f_inB, {{2, kLargeFault_mps2}, {4, kLargeFault_mps2}}, 20);
  ASSERT_TRUE(second.isolated);
  EXPECT_EQ(second.last.isolated_sensor, 4);
}

TEST(FdiSetFalseAlarm, AValueOutsideZeroToOneIsRefusedByNameAndChangesNothing) {
  const Block block = make_preset("n6-cone");
  const MatNN R = equal_noise(6);
  FaultDetector det(block, R);
  const double before = det.chi2_threshold();
  for (const double p_fa : {0.0, 1.0, -1e-3, std::numeric_limits<double>::quiet_NaN()}) {
    try {
      det.set_false_alarm_probability(p_fa);
      ADD_FAILURE() << "p_fa " << p_fa << " was accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("p_fa"), std::string::npos) << e.what();
    }
    EXPECT_EQ(det.options().p_fa, 1e-3);
    EXPECT_EQ(det.chi2_threshold(), before);
  }
  // A CUSUM rate of 0.5 with p_fa = 1e-3 (500 times p_fa) cannot follow p_fa = 0.01: it would be 5.
  FdiOptions opt;
  opt.cusum_rate = 0.5;
  FaultDetector wide(block, R, opt);
  try {
    wide.set_false_alarm_probability(0.01);
    ADD_FAILURE() << "a cusum_rate of 5 was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("cusum_rate = 5"), std::string::npos) << e.what();
  }
  EXPECT_EQ(wide.options().p_fa, 1e-3);
  EXPECT_EQ(wide.options().cusum_rate, 0.5);
}

}  // namespace
}  // namespace redlab::estimators
