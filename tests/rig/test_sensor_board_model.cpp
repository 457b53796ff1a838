#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <vector>

#include "alloc_counter.hpp"
#include "redlab/daq/raw_sample.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/rig/sensor_board_model.hpp"
#include "sensor_test_support.hpp"

namespace redlab::rig {
namespace {

constexpr double kRoom_degC = 25.0;
constexpr double kDt_s = 1e-3;
const Vec3 kLevel_f_inB = kGravity * Vec3::UnitZ();  // specific force of a level block at rest

std::vector<SensorModel> all(int n, SensorModel m) { return std::vector<SensorModel>(static_cast<std::size_t>(n), m); }

SensorBoardModel adxl_board(const SensorBoardConfig& config = {}) {
  const estimators::Block block = estimators::make_preset("n4-octa");
  return SensorBoardModel(block, all(block.sensor_count(), SensorModel::kAdxl203), config);
}

/// Mean nominal reading of every channel over `n` samples (m/s²).
std::vector<double> mean_readings(SensorBoardModel& board, const Vec3& f_inB, int n) {
  std::vector<test::RunningStats> s(static_cast<std::size_t>(board.channel_count()));
  daq::RawSample raw;
  for (int k = 0; k < n; ++k) {
    EXPECT_EQ(board.sample(f_inB, kRoom_degC, kDt_s, raw), SampleStatus::kOk);
    for (int c = 0; c < board.channel_count(); ++c) {
      s[static_cast<std::size_t>(c)].add(board.nominal_conversion(c).to_mps2(raw.counts[static_cast<std::size_t>(c)]));
    }
  }
  std::vector<double> means;
  for (const auto& st : s) {
    means.push_back(st.mean());
  }
  return means;
}

TEST(SensorBoardModel, DualAxisSensorChannelsAreXAndYOfOneMisalignedPackage) {
  const estimators::Block block = estimators::make_preset("n4-octa");
  const SensorBoardModel board = adxl_board();
  ASSERT_EQ(board.channel_count(), 8);
  // Package rotation components are truncated at 3·1°/√2, so no axis tilts by more than
  // √3·3/√2 ≈ 3.7°.
  const double max_tilt_rad = std::sqrt(1.5) * 3.0 * kDegToRad;
  for (int s = 0; s < 4; ++s) {
    const int a = 2 * s;
    const int b = 2 * s + 1;
    EXPECT_EQ(board.model_of_channel(a), SensorModel::kAdxl203);
    const Vec3& ta = board.channel(a).params().axis_inB;
    const Vec3& tb = board.channel(b).params().axis_inB;
    EXPECT_NEAR(ta.dot(tb), block.axis_inB(a).dot(block.axis_inB(b)), 1e-12);
    EXPECT_LE(std::acos(std::min(1.0, ta.dot(block.axis_inB(a)))), max_tilt_rad);
    EXPECT_GT(std::acos(std::min(1.0, ta.dot(block.axis_inB(a)))), 0.0);  // it is perturbed
  }
}

TEST(SensorBoardModel, NominalConversionRecoversProjectedGravityOnALevelBlock) {
  // Ideal parts: only quantisation (16 bit: 0.5 LSB = 0.37 mg) and the mean of 1 mg rms noise
  // over 2000 correlated samples (≈ 0.05 mg) remain; 2 mg is ample and far below any spread.
  {
    SensorBoardConfig config;
    config.adxl203 = test::ideal_adxl203();
    SensorBoardModel board = adxl_board(config);
    const estimators::Block block = estimators::make_preset("n4-octa");
    const std::vector<double> y = mean_readings(board, kLevel_f_inB, 2000);
    for (int c = 0; c < 8; ++c) {
      EXPECT_NEAR(y[static_cast<std::size_t>(c)], block.axis_inB(c).dot(kLevel_f_inB), 2e-3 * kGravity)
          << block.channel_label(c);
    }
  }
  // Datasheet spreads: the worst case of offset (0.1 g) + sensitivity (4 % of 0.58 g)
  // + tilt (sin 3.7° of 1 g) + cross-axis (3·2 % of 1 g) is 0.25 g.
  {
    SensorBoardModel board = adxl_board();
    const estimators::Block block = estimators::make_preset("n4-octa");
    const std::vector<double> y = mean_readings(board, kLevel_f_inB, 500);
    double worst = 0.0;
    for (int c = 0; c < 8; ++c) {
      const double err = y[static_cast<std::size_t>(c)] - block.axis_inB(c).dot(kLevel_f_inB);
      EXPECT_LE(std::abs(err), 0.25 * kGravity) << block.channel_label(c);
      worst = std::max(worst, std::abs(err));
    }
    EXPECT_GT(worst, 2e-3 * kGravity);  // the spread is there
  }
}

TEST(SensorBoardModel, QuartzBoardReadsGravityToMilligConsistentWithItsSpread) {
  const estimators::Block block = estimators::make_preset("n6-cone");
  SensorBoardModel board(block, all(6, SensorModel::kKx67));
  const std::vector<double> y = mean_readings(board, kLevel_f_inB, 500);
  // Bias ≤ 150 µg + scale ≤ 300 ppm + tilt ≤ 3.7 mrad of 1 g → ≤ 4.2 mg; noise mean ≪ 0.01 mg.
  for (int c = 0; c < 6; ++c) {
    EXPECT_NEAR(y[static_cast<std::size_t>(c)], block.axis_inB(c).dot(kLevel_f_inB), 4.2e-3 * kGravity)
        << block.channel_label(c);
  }
}

TEST(SensorBoardModel, SameSeedGivesIdenticalCountsAndAnotherSeedOtherUnits) {
  SensorBoardConfig config;
  config.seed = 7;
  SensorBoardModel a = adxl_board(config);
  SensorBoardModel b = adxl_board(config);
  config.seed = 8;
  SensorBoardModel other = adxl_board(config);
  daq::RawSample ra, rb, ro;
  int differing = 0;
  for (int k = 0; k < 1000; ++k) {
    const Vec3 f_inB = kGravity * Vec3(0.1 * std::sin(0.01 * k), 0.0, 1.0);
    a.sample(f_inB, kRoom_degC, kDt_s, ra);
    b.sample(f_inB, kRoom_degC, kDt_s, rb);
    other.sample(f_inB, kRoom_degC, kDt_s, ro);
    ASSERT_EQ(ra.counts, rb.counts) << "sample " << k;
    differing += ra.counts == ro.counts ? 0 : 1;
  }
  EXPECT_EQ(differing, 1000);
  for (int c = 0; c < 8; ++c) {
    EXPECT_EQ(a.channel(c).params().sensitivity_V_per_g, b.channel(c).params().sensitivity_V_per_g);
    EXPECT_NE(a.channel(c).params().sensitivity_V_per_g, other.channel(c).params().sensitivity_V_per_g);
    EXPECT_NE(a.channel(c).params().offset_g, other.channel(c).params().offset_g);
  }
  EXPECT_NE(a.unit_seed(0), a.unit_seed(1));
}

TEST(SensorBoardModel, ChannelNoiseStreamsAreUncorrelated) {
  SensorBoardConfig config;
  config.adxl203 = test::ideal_adxl203();
  SensorBoardModel board = adxl_board(config);
  // Correlation of two independent AR(1) series (a = 0.73) over N samples has sd
  // sqrt((1+a²)/((1−a²)N)) = sqrt(3.28/20000) = 0.013; 0.065 is 5 sd.
  constexpr int kN = 20000;
  std::vector<double> x0, x1, x2;
  daq::RawSample raw;
  for (int k = 0; k < kN; ++k) {
    board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
    x0.push_back(raw.counts[0]);
    x1.push_back(raw.counts[1]);  // same package
    x2.push_back(raw.counts[2]);  // next package
  }
  auto corr = [](const std::vector<double>& u, const std::vector<double>& v) {
    test::RunningStats su, sv;
    for (std::size_t i = 0; i < u.size(); ++i) {
      su.add(u[i]);
      sv.add(v[i]);
    }
    double c = 0.0;
    for (std::size_t i = 0; i < u.size(); ++i) {
      c += (u[i] - su.mean()) * (v[i] - sv.mean());
    }
    return c / (static_cast<double>(u.size() - 1) * su.sd() * sv.sd());
  };
  EXPECT_LT(std::abs(corr(x0, x1)), 0.065);
  EXPECT_LT(std::abs(corr(x0, x2)), 0.065);
}

TEST(SensorBoardModel, StatusBitsReportSupplySaturationAndInjectedFaults) {
  SensorBoardModel board = adxl_board();
  daq::RawSample raw;
  ASSERT_EQ(board.sample(kLevel_f_inB, 25.37, kDt_s, raw), SampleStatus::kOk);
  EXPECT_EQ(raw.channel_count, 8);
  EXPECT_EQ(raw.status, daq::status_bit::kSupplyOk | daq::status_bit::kTemperatureValid);
  EXPECT_EQ(raw.temperature_cC, 2537);

  ASSERT_EQ(board.set_supply_V(4.5), SampleStatus::kOk);  // 10 % low
  board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  EXPECT_EQ(raw.status & daq::status_bit::kSupplyOk, 0);
  board.set_supply_V(5.1);
  board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  EXPECT_NE(raw.status & daq::status_bit::kSupplyOk, 0);

  for (int k = 0; k < 100; ++k) {
    board.sample(3.0 * kLevel_f_inB, kRoom_degC, kDt_s, raw);  // 3 g: every axis sees ≥ 1.7 g
  }
  EXPECT_NE(raw.status & daq::status_bit::kSaturated, 0);
  for (int k = 0; k < 100; ++k) {
    board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  }
  EXPECT_EQ(raw.status & daq::status_bit::kSaturated, 0);

  ASSERT_EQ(board.inject_fault(3, Fault::bias_step(0.5)), FaultStatus::kOk);
  board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  EXPECT_NE(raw.status & daq::status_bit::kFaultInjected, 0);
  EXPECT_TRUE(board.any_fault_active());
  ASSERT_EQ(board.clear_faults(3), FaultStatus::kOk);
  board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  EXPECT_EQ(raw.status & daq::status_bit::kFaultInjected, 0);
  EXPECT_EQ(board.inject_fault(8, Fault::stuck()), FaultStatus::kNoChannel);
  EXPECT_EQ(board.inject_fault(0, Fault::dropouts(2.0)), FaultStatus::kBadValue);
}

TEST(SensorBoardModel, SensorFaultKillsBothAxesOfAPackage) {
  SensorBoardModel board = adxl_board();
  ASSERT_EQ(board.inject_sensor_fault(2, Fault::dead(DeadLevel::kZeroVolts)), FaultStatus::kOk);
  daq::RawSample raw;
  board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  EXPECT_EQ(raw.counts[4], 0);
  EXPECT_EQ(raw.counts[5], 0);
  EXPECT_NE(raw.counts[3], 0);
  EXPECT_NE(raw.counts[6], 0);
  EXPECT_EQ(board.inject_sensor_fault(4, Fault::stuck()), FaultStatus::kNoChannel);
  board.clear_all_faults();
  EXPECT_FALSE(board.any_fault_active());
}

TEST(SensorBoardModel, RatiometricCountsStayPutWhenTheSupplySags) {
  SensorBoardConfig config;
  config.adxl203 = test::quiet_adxl203();
  SensorBoardModel board = adxl_board(config);
  daq::RawSample at5, at48;
  for (int k = 0; k < 10; ++k) {
    board.sample(kLevel_f_inB, kRoom_degC, kDt_s, at5);
  }
  board.set_supply_V(4.8);
  board.sample(kLevel_f_inB, kRoom_degC, kDt_s, at48);
  for (int c = 0; c < 8; ++c) {
    EXPECT_NEAR(at5.counts[static_cast<std::size_t>(c)], at48.counts[static_cast<std::size_t>(c)], 1) << c;
  }
}

TEST(SensorBoardModel, MixedBlockGivesEachChannelItsSensorsAdc) {
  const estimators::Block triad = estimators::make_preset("triad");
  SensorBoardConfig config;
  config.adxl203 = test::quiet_adxl203();
  config.kx67 = test::quiet_kx67();
  SensorBoardModel board(triad, {SensorModel::kAdxl203, SensorModel::kKx67, SensorModel::kKx67}, config);
  daq::RawSample raw;
  for (int k = 0; k < 100; ++k) {
    board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  }
  EXPECT_EQ(raw.counts[0], 1 << 15);  // ADXL X at 0 g: mid-scale of a 16-bit unipolar ADC
  EXPECT_EQ(raw.counts[1], 0);        // KX67 at 0 g: 0 V on a bipolar ADC
  EXPECT_NEAR(board.nominal_conversion(2).to_mps2(raw.counts[2]), kGravity, 1e-5);
  EXPECT_EQ(board.adc(2).config().bits, 24);
}

TEST(SensorBoardModel, RefusesAKx67OnADualAxisSensorAndAWrongModelCount) {
  const estimators::Block block = estimators::make_preset("n4-octa");
  EXPECT_THROW(SensorBoardModel(block, all(4, SensorModel::kKx67)), std::invalid_argument);
  EXPECT_THROW(SensorBoardModel(block, all(3, SensorModel::kAdxl203)), std::invalid_argument);
}

TEST(SensorBoardModel, BadSampleInputIsRefusedWithoutAdvancing) {
  SensorBoardModel board = adxl_board();
  daq::RawSample raw;
  raw.seq = 42;
  EXPECT_EQ(board.sample(kLevel_f_inB, kRoom_degC, 0.0, raw), SampleStatus::kBadInput);
  EXPECT_EQ(board.sample(Vec3(std::nan(""), 0, 0), kRoom_degC, kDt_s, raw), SampleStatus::kBadInput);
  EXPECT_EQ(raw.channel_count, 0);
  EXPECT_EQ(board.set_supply_V(-1.0), SampleStatus::kBadInput);
  EXPECT_DOUBLE_EQ(board.supply_V(), 5.0);
}

TEST(SensorBoardModel, SamplingDoesNotAllocate) {
  SensorBoardModel board = adxl_board();
  daq::RawSample raw;
  board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  board.inject_fault(1, Fault::dropouts(0.2));
  const redlab::test::AllocationScope scope;
  for (int k = 0; k < 1000; ++k) {
    board.sample(kLevel_f_inB, kRoom_degC, kDt_s, raw);
  }
  EXPECT_EQ(scope.count(), 0U);
}

}  // namespace
}  // namespace redlab::rig
