// Software faults on a real board's readings (rig/reading_faults.hpp, rig/faulted_source.hpp):
// each kind's effect on counts whose truth the test made, the shared precedence and draws, the
// seeded dropout rate within its binomial spread, the plan's refusals, and the SampleSource
// wrapper taking commands on one thread while another reads sets (ThreadSanitizer judges it).
#include <atomic>
#include <chrono>
#include <cmath>
#include <memory>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/adc.hpp"
#include "redlab/rig/faulted_source.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/reading_faults.hpp"

namespace redlab::rig {
namespace {

/// The half-octahedron of four dual-axis ADXL-203s with their datasheet conversion and noise.
struct ReadingBoard {
  estimators::Block block = estimators::make_preset("n4-octa");
  std::vector<SensorModel> models = std::vector<SensorModel>(4, SensorModel::kAdxl203);
  std::vector<NominalConversion> conversion = nominal_conversions(block, models);
  estimators::ChannelNoise noise = nominal_channel_noise(block, models);
  std::vector<ReadingChannel> channels = reading_channels(block, models, conversion, noise);
};

/// A set of 8 channels, every one at `counts`, at the board time `t_us`.
daq::RawSample set_at(std::int32_t counts, std::uint64_t t_us, std::uint32_t seq = 0) {
  daq::RawSample s;
  s.seq = seq;
  s.device_time_us = t_us;
  s.channel_count = 8;
  for (int c = 0; c < 8; ++c) s.counts[static_cast<std::size_t>(c)] = counts;
  return s;
}

constexpr double kPeriod_s = 0.01;      // 100 Hz
constexpr std::uint64_t kPeriod_us = 10'000;
constexpr std::int32_t kMid = 40'000;   // a reading well inside the 16-bit range (≈ +1.7 m/s²)

TEST(ReadingFaults, NominalChannelsTakeTheAdcsCodesAtZeroVoltsAndAtTheSensorsHighRail) {
  const ReadingBoard b;
  ASSERT_EQ(b.channels.size(), 8U);
  // ADXL-203 on a 16-bit ratiometric ADC at 5 V: LSB = 5 V / 65536; its output swing ends at
  // 4.8 V (sensor-models.md), so the rail reads round(4.8 / 5 · 65536) = round(62914.56).
  for (const ReadingChannel& ch : b.channels) {
    EXPECT_EQ(ch.zero_volts_counts, 0);
    ASSERT_TRUE(ch.high_rail_counts.has_value());
    EXPECT_EQ(*ch.high_rail_counts, 62915);
    EXPECT_EQ(ch.min_code, 0);
    EXPECT_EQ(ch.max_code, 65535);
    // σ = 110 µg/√Hz · √(π/2 · 50 Hz) = 0.00975 mg… in m/s²: 0.0096, plus LSB²/12.
    EXPECT_NEAR(ch.noise_rms_mps2, 0.0096, 0.0003);
  }
}

TEST(ReadingFaults, BiasStepAddsItsSizeThroughTheChannelsConversionAndLeavesTheOthersExact) {
  const ReadingBoard b;
  ReadingFaults f(b.channels, 1, kPeriod_s);
  ReadingFaultPlan plan = f.plan();
  ASSERT_EQ(plan.inject(2, Fault::bias_step(1.0), b.channels), FaultStatus::kOk);
  f.follow(plan);
  const NominalConversion& k = b.channels[2].conversion;
  for (std::uint64_t i = 0; i < 50; ++i) {
    daq::RawSample s = set_at(kMid, i * kPeriod_us);
    f.apply(s);
    // 1 m/s² is 1 / 7.48e-4 = 1336.9 counts; after rounding the reading is within half a count.
    EXPECT_NEAR(k.to_mps2(s.counts[2]) - k.to_mps2(kMid), 1.0, 0.5 * k.scale_mps2_per_count);
    for (int c : {0, 1, 3, 4, 5, 6, 7}) EXPECT_EQ(s.counts[static_cast<std::size_t>(c)], kMid) << c;
    EXPECT_NE(s.status & daq::status_bit::kFaultInjected, 0);
  }
  // Cleared: the counts pass exactly again, unmarked.
  ASSERT_EQ(plan.clear(2), FaultStatus::kOk);
  f.follow(plan);
  daq::RawSample s = set_at(kMid, 60 * kPeriod_us);
  f.apply(s);
  EXPECT_EQ(s.counts[2], kMid);
  EXPECT_EQ(s.status & daq::status_bit::kFaultInjected, 0);
}

TEST(ReadingFaults, ABiasThroughANonlinearCalibrationInvertsItsQuadratic) {
  ReadingBoard b;
  // A calibration with β = 0.01 per m/s²: at 2 m/s² the quadratic term is 4 % of the reading, so a
  // linear inverse would be off by 0.04 m/s² (50 counts).
  b.channels[0].conversion.quadratic_per_mps2 = 0.01;
  ReadingFaults f(b.channels, 1, kPeriod_s);
  ReadingFaultPlan plan = f.plan();
  ASSERT_EQ(plan.inject(0, Fault::bias_step(-0.75), b.channels), FaultStatus::kOk);
  f.follow(plan);
  const NominalConversion& k = b.channels[0].conversion;
  daq::RawSample s = set_at(kMid + 1000, 0);
  f.apply(s);
  // Half a count of the local slope (≤ 1.1 × the linear scale here).
  EXPECT_NEAR(k.to_mps2(s.counts[0]) - k.to_mps2(kMid + 1000), -0.75, 0.55 * k.scale_mps2_per_count);
}

TEST(ReadingFaults, BiasRampGrowsAtItsRateOnTheBoardsClockAndRestartsWhenInjectedAgain) {
  const ReadingBoard b;
  ReadingFaults f(b.channels, 1, kPeriod_s);
  ReadingFaultPlan plan = f.plan();
  ASSERT_EQ(plan.inject(5, Fault::bias_ramp(0.5), b.channels), FaultStatus::kOk);
  f.follow(plan);
  const NominalConversion& k = b.channels[5].conversion;
  // The board's clock steps 20 ms (it runs at 50 Hz, not the nominal 100 Hz): the ramp follows it.
  for (std::uint64_t i = 0; i < 100; ++i) {
    daq::RawSample s = set_at(kMid, i * 2 * kPeriod_us);
    f.apply(s);
    // The first set has no step of the board's clock before it: it counts one nominal period.
    const double t_s = 0.01 + 0.02 * static_cast<double>(i);
    EXPECT_NEAR(k.to_mps2(s.counts[5]) - k.to_mps2(kMid), 0.5 * t_s, 0.5 * k.scale_mps2_per_count) << i;
  }
  // Injected again: from 0, as the simulator's ramp.
  ASSERT_EQ(plan.inject(5, Fault::bias_ramp(0.5), b.channels), FaultStatus::kOk);
  f.follow(plan);
  daq::RawSample s = set_at(kMid, 200 * kPeriod_us);
  f.apply(s);
  EXPECT_NEAR(k.to_mps2(s.counts[5]) - k.to_mps2(kMid), 0.5 * 0.02, 0.5 * k.scale_mps2_per_count);
}

TEST(ReadingFaults, ScaleMultipliesTheReadingInMetresPerSecondSquared) {
  const ReadingBoard b;
  ReadingFaults f(b.channels, 1, kPeriod_s);
  ReadingFaultPlan plan = f.plan();
  ASSERT_EQ(plan.inject(1, Fault::scale_change(1.2), b.channels), FaultStatus::kOk);
  f.follow(plan);
  const NominalConversion& k = b.channels[1].conversion;
  for (const std::int32_t c : {20'000, 32'768, 45'000}) {
    daq::RawSample s = set_at(c, 0);
    f.apply(s);
    EXPECT_NEAR(k.to_mps2(s.counts[1]), 1.2 * k.to_mps2(c), 0.5 * k.scale_mps2_per_count) << c;
  }
}

TEST(ReadingFaults, AReadingDrivenBeyondTheAdcIsClampedToItsCodesAndMarkedSaturated) {
  const ReadingBoard b;
  ReadingFaults f(b.channels, 1, kPeriod_s);
  ReadingFaultPlan plan = f.plan();
  ASSERT_EQ(plan.inject(0, Fault::bias_step(100.0), b.channels), FaultStatus::kOk);  // 134 000 counts
  f.follow(plan);
  daq::RawSample s = set_at(kMid, 0);
  f.apply(s);
  EXPECT_EQ(s.counts[0], 65535);
  EXPECT_NE(s.status & daq::status_bit::kSaturated, 0);
}

TEST(ReadingFaults, StuckHoldsTheCountsDeliveredLastBeforeTheInjection) {
  const ReadingBoard b;
  ReadingFaults f(b.channels, 1, kPeriod_s);
  ReadingFaultPlan plan = f.plan();
  std::int32_t last = 0;
  for (std::uint64_t i = 0; i < 5; ++i) {
    daq::RawSample s = set_at(kMid + static_cast<std::int32_t>(7 * i), i * kPeriod_us);
    f.apply(s);
    last = s.counts[3];
  }
  ASSERT_EQ(plan.inject(3, Fault::stuck(), b.channels), FaultStatus::kOk);
  f.follow(plan);
  for (std::uint64_t i = 5; i < 20; ++i) {
    daq::RawSample s = set_at(kMid + static_cast<std::int32_t>(7 * i), i * kPeriod_us);
    f.apply(s);
    EXPECT_EQ(s.counts[3], last) << i;
    EXPECT_EQ(s.counts[4], kMid + static_cast<std::int32_t>(7 * i)) << "the other channels go on";
  }
  ASSERT_EQ(plan.clear(3), FaultStatus::kOk);
  f.follow(plan);
  daq::RawSample s = set_at(kMid + 1, 21 * kPeriod_us);
  f.apply(s);
  EXPECT_EQ(s.counts[3], kMid + 1);
}

TEST(ReadingFaults, DeadReadsTheCodeAtZeroVoltsOrAtTheRailAndOutranksStuck) {
  const ReadingBoard b;
  ReadingFaults f(b.channels, 1, kPeriod_s);
  ReadingFaultPlan plan = f.plan();
  ASSERT_EQ(plan.inject(0, Fault::dead(DeadLevel::kZeroVolts), b.channels), FaultStatus::kOk);
  ASSERT_EQ(plan.inject(1, Fault::dead(DeadLevel::kHighRail), b.channels), FaultStatus::kOk);
  ASSERT_EQ(plan.inject(1, Fault::stuck(), b.channels), FaultStatus::kOk);  // dead wins (fault_effects.hpp)
  f.follow(plan);
  daq::RawSample s = set_at(kMid, 0);
  f.apply(s);
  EXPECT_EQ(s.counts[0], 0);
  EXPECT_EQ(s.counts[1], 62915);
  EXPECT_NE(s.status & daq::status_bit::kSaturated, 0);
}

/// Sample standard deviation of channel `c`'s readings in m/s² over `sets`.
double reading_sd(const std::vector<daq::RawSample>& sets, const NominalConversion& k, int c) {
  double sum = 0.0;
  double sum2 = 0.0;
  for (const daq::RawSample& s : sets) {
    const double y = k.to_mps2(s.counts[static_cast<std::size_t>(c)]);
    sum += y;
    sum2 += y * y;
  }
  const double n = static_cast<double>(sets.size());
  return std::sqrt((sum2 - sum * sum / n) / (n - 1.0));
}

TEST(ReadingFaults, NoiseMakesTheTotalNoiseItsFactorTimesTheBoardsOwnAndCombinesWithTheBoardWideFactor) {
  const ReadingBoard b;
  ReadingFaults f(b.channels, 3, kPeriod_s);
  ReadingFaultPlan plan = f.plan();
  // S1's two channels (the plan is per channel; SoftwareFaults maps a sensor to its channels).
  ASSERT_EQ(plan.inject(0, Fault::noise_increase(3.0), b.channels), FaultStatus::kOk);
  ASSERT_EQ(plan.inject(1, Fault::noise_increase(3.0), b.channels), FaultStatus::kOk);
  f.follow(plan);
  // The "board": every channel at kMid plus its own white noise of the nominal σ, drawn by the test.
  SimRng board_noise(99);
  constexpr int kSets = 2000;
  std::vector<daq::RawSample> sets;
  for (int i = 0; i < kSets; ++i) {
    daq::RawSample s = set_at(kMid, static_cast<std::uint64_t>(i) * kPeriod_us);
    for (int c = 0; c < 8; ++c) {
      const double sigma_counts = b.channels[static_cast<std::size_t>(c)].noise_rms_mps2 /
                                  b.channels[static_cast<std::size_t>(c)].conversion.scale_mps2_per_count;
      s.counts[static_cast<std::size_t>(c)] = kMid + static_cast<std::int32_t>(std::lround(sigma_counts * board_noise.normal()));
    }
    f.apply(s);
    sets.push_back(s);
  }
  // The sample sd of 2000 normal draws has a relative standard error of 1/√(2·2000) = 1.6 %;
  // 6 % is almost 4 of them. The board's own σ holds the rounding's LSB²/12 already.
  const double sigma = b.channels[0].noise_rms_mps2;
  EXPECT_NEAR(reading_sd(sets, b.channels[0].conversion, 0) / sigma, 3.0, 3.0 * 0.06);
  EXPECT_NEAR(reading_sd(sets, b.channels[1].conversion, 1) / sigma, 3.0, 3.0 * 0.06);
  EXPECT_NEAR(reading_sd(sets, b.channels[2].conversion, 2) / sigma, 1.0, 0.06) << "S2 has no fault";

  // Board-wide `noise 2` times S1's own 3: 6 on S1, 2 on the others.
  ASSERT_EQ(plan.set_noise_factor(2.0), FaultStatus::kOk);
  f.follow(plan);
  sets.clear();
  for (int i = 0; i < kSets; ++i) {
    daq::RawSample s = set_at(kMid, static_cast<std::uint64_t>(kSets + i) * kPeriod_us);
    f.apply(s);
    sets.push_back(s);
  }
  // Constant input now: what is left is the added σ·√(F² − 1), with F = 6 and F = 2.
  EXPECT_NEAR(reading_sd(sets, b.channels[0].conversion, 0) / sigma, std::sqrt(35.0), std::sqrt(35.0) * 0.06);
  EXPECT_NEAR(reading_sd(sets, b.channels[4].conversion, 4) / sigma, std::sqrt(3.0), std::sqrt(3.0) * 0.06);
  EXPECT_NE(sets.back().status & daq::status_bit::kFaultInjected, 0);
}

TEST(ReadingFaults, SeededDropoutsHappenAtTheirRateWithinTheBinomialSpreadAndRepeatWithTheSeed) {
  const ReadingBoard b;
  constexpr int kSets = 4000;
  constexpr double kP = 0.05;
  auto run = [&](std::uint64_t seed) {
    ReadingFaults f(b.channels, seed, kPeriod_s);
    ReadingFaultPlan plan = f.plan();
    for (int c = 0; c < 8; ++c) EXPECT_EQ(plan.inject(c, Fault::dropouts(kP), b.channels), FaultStatus::kOk);
    f.follow(plan);
    std::vector<daq::RawSample> sets;
    for (int i = 0; i < kSets; ++i) {
      daq::RawSample s = set_at(kMid, static_cast<std::uint64_t>(i) * kPeriod_us);
      f.apply(s);
      sets.push_back(s);
    }
    return sets;
  };
  const std::vector<daq::RawSample> a = run(5);
  // Each channel's losses are Binomial(4000, 0.05): mean 200, sd √(4000·0.05·0.95) = 13.8. Four
  // sd (55) fails a correct draw with probability 6e-5 per channel.
  for (int c = 0; c < 8; ++c) {
    int lost = 0;
    for (const daq::RawSample& s : a) {
      const std::int32_t v = s.counts[static_cast<std::size_t>(c)];
      ASSERT_TRUE(v == kMid || v == 0) << "a lost sample reads 0 V (code 0), a kept one is untouched";
      lost += v == 0 ? 1 : 0;
    }
    EXPECT_NEAR(lost, kSets * kP, 4.0 * std::sqrt(kSets * kP * (1.0 - kP))) << "channel " << c;
  }
  const std::vector<daq::RawSample> again = run(5);
  const std::vector<daq::RawSample> other = run(6);
  bool same = true;
  bool differs = false;
  for (int i = 0; i < kSets; ++i) {
    same = same && again[static_cast<std::size_t>(i)].counts == a[static_cast<std::size_t>(i)].counts;
    differs = differs || other[static_cast<std::size_t>(i)].counts != a[static_cast<std::size_t>(i)].counts;
  }
  EXPECT_TRUE(same) << "the same seed gives the same losses";
  EXPECT_TRUE(differs) << "another seed gives others";
}

TEST(ReadingFaults, ThePlanRefusesWhatSoftwareCannotDoAndChangesNothing) {
  ReadingBoard b;
  ReadingFaultPlan plan;
  plan.channel_count = 8;
  EXPECT_EQ(plan.inject(0, Fault::noise_increase(0.5), b.channels), FaultStatus::kBadValue);
  EXPECT_NE(reading_fault_refusal(Fault::noise_increase(0.5), b.channels[0]), nullptr);
  EXPECT_EQ(plan.inject(0, Fault::dropouts(1.5), b.channels), FaultStatus::kBadValue);
  EXPECT_EQ(plan.inject(8, Fault::stuck(), b.channels), FaultStatus::kNoChannel);
  EXPECT_EQ(plan.set_noise_factor(0.9), FaultStatus::kBadValue);
  // Without the sensor models the rail is unknown: dead-rail is refused, dead-zero is not.
  const std::vector<ReadingChannel> bare = reading_channels(b.conversion, b.noise);
  EXPECT_EQ(plan.inject(0, Fault::dead(DeadLevel::kHighRail), bare), FaultStatus::kBadValue);
  EXPECT_EQ(plan.inject(0, Fault::dead(DeadLevel::kZeroVolts), bare), FaultStatus::kOk);
  plan.clear_all();
  EXPECT_FALSE(plan.any_active());
  // A KX67 on a dual-axis sensor, or counts that do not fit, are named.
  EXPECT_THROW((void)reading_channels(b.block, std::vector<SensorModel>(4, SensorModel::kKx67), b.conversion, b.noise),
               std::invalid_argument);
  EXPECT_THROW((void)reading_channels(b.block, b.models, std::span(b.conversion).first(7), b.noise),
               std::invalid_argument);
  b.channels[3].conversion.scale_mps2_per_count = 0.0;
  try {
    ReadingFaults bad(b.channels, 1, kPeriod_s);
    ADD_FAILURE() << "a zero scale was taken";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("channel 3"), std::string::npos) << e.what();
  }
}

/// A board in memory: every read() delivers four sets, channel c at kMid + c, one period apart.
class MemoryBoard final : public SampleSource {
 public:
  [[nodiscard]] daq::Error open() override { state_ = daq::TransportState::kOpen; return {}; }
  [[nodiscard]] daq::Error start() override { state_ = daq::TransportState::kRunning; return {}; }
  void stop() noexcept override { state_ = daq::TransportState::kOpen; }
  void close() noexcept override { state_ = daq::TransportState::kClosed; }
  [[nodiscard]] SourceStatus read(std::chrono::milliseconds, daq::SampleSink sink,
                                  std::size_t* delivered = nullptr) noexcept override {
    for (int i = 0; i < 4; ++i) {
      daq::RawSample s = set_at(kMid, seq_ * kPeriod_us, seq_);
      for (int c = 0; c < 8; ++c) s.counts[static_cast<std::size_t>(c)] = kMid + c;
      ++seq_;
      sink(s);
    }
    if (delivered != nullptr) *delivered = 4;
    return SourceStatus::kOk;
  }
  [[nodiscard]] SourceCounters counters() const noexcept override { return {}; }
  [[nodiscard]] daq::TransportState state() const noexcept override { return state_; }
  [[nodiscard]] const std::string& device() const noexcept override { return name_; }
  [[nodiscard]] const daq::Error& last_error() const noexcept override { return error_; }

 private:
  daq::TransportState state_{daq::TransportState::kClosed};
  std::uint32_t seq_{0};
  std::string name_{"memory board"};
  daq::Error error_{};
};

TEST(FaultedSampleSource, CommandsOnOneThreadReachTheReaderWholeAndTheOutcomesAreMarked) {
  const ReadingBoard b;
  auto faults = std::make_shared<SoftwareFaults>(b.block, b.channels, 1);
  FaultedSampleSource source(std::make_unique<MemoryBoard>(), faults, kPeriod_s);
  ASSERT_TRUE(source.open().ok());
  ASSERT_TRUE(source.start().ok());
  EXPECT_EQ(source.device(), "memory board");

  // The reader: counts every set, and checks that the two channels of S2 (2 and 3) are faulted
  // together or not at all (a plan is never seen half applied).
  std::atomic<bool> stop{false};
  std::atomic<std::uint64_t> faulted{0};
  std::atomic<std::uint64_t> torn{0};
  std::atomic<std::uint64_t> clean{0};
  std::thread reader([&] {
    while (!stop.load()) {
      (void)source.read(std::chrono::milliseconds(1), [&](const daq::RawSample& s) {
        const bool a = s.counts[2] != kMid + 2;
        const bool c = s.counts[3] != kMid + 3;
        if (a != c) torn.fetch_add(1);
        (a ? faulted : clean).fetch_add(1);
      });
    }
  });
  SimCommand fault;
  fault.kind = SimCommand::Kind::kFault;
  fault.sensor = 1;
  fault.fault = Fault::bias_step(1.0);
  SimCommand clear;
  clear.kind = SimCommand::Kind::kClear;
  clear.sensor = 1;
  for (int round = 0; round < 50; ++round) {
    // No ASSERT while the reader runs: it must be joined below.
    const SimOutcome on = faults->apply(fault);
    EXPECT_EQ(on.text, "software fault on the board's readings: S2 bias-step 1, from the next sample set");
    const std::uint64_t before = faulted.load();
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(20);
    while (faulted.load() == before && std::chrono::steady_clock::now() < end) std::this_thread::yield();
    const bool seen = faulted.load() > before;
    EXPECT_TRUE(seen) << "the reader never saw the fault of round " << round;
    EXPECT_TRUE(faults->apply(clear).ok);
    if (!on.ok || !seen) break;
  }
  // Cleared last: clean sets again.
  const std::uint64_t clean_before = clean.load();
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (clean.load() == clean_before && std::chrono::steady_clock::now() < end) std::this_thread::yield();
  EXPECT_GT(clean.load(), clean_before) << "the last clear never reached the reader";
  stop = true;
  reader.join();
  EXPECT_EQ(torn.load(), 0U);

  SimCommand quiet;
  quiet.kind = SimCommand::Kind::kNoise;
  quiet.factor = 0.5;
  const SimOutcome refused = faults->apply(quiet);
  EXPECT_FALSE(refused.ok);
  EXPECT_TRUE(refused.refused);
  EXPECT_EQ(refused.text.rfind("software fault on the board's readings: noise 0.5: ", 0), 0U) << refused.text;
  fault.sensor = 4;
  EXPECT_TRUE(faults->apply(fault).refused) << "n4-octa has four sensors";
}

}  // namespace
}  // namespace redlab::rig
