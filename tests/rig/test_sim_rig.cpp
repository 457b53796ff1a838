// The simulated rig over its real interfaces: the sensor board's pty read with daq::SerialPort and
// decoded with daq::SerialDecoder, the table driven with rig::TableController over loopback
// Modbus TCP (and RTU on the rig's own pty). Truth comes from a twin SensorBoardModel built from
// the rig's block, models and board configuration: same seed, so the same units.
#include <gtest/gtest.h>

#include "can_bus.hpp"

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <functional>
#include <span>
#include <string>
#include <thread>
#include <vector>

#include <net/if.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>

#include "redlab/daq/can_codec.hpp"
#include "redlab/daq/can_socket.hpp"
#include "redlab/daq/serial_codec.hpp"
#include "redlab/daq/serial_port.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/rig/sensor_board_model.hpp"
#include "redlab/rig/sim_rig.hpp"
#include "redlab/rig/table_controller.hpp"
#include "redlab/rig/table_kinematics.hpp"

namespace redlab::rig {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

constexpr double kNominalSupply_V = 5.0;
constexpr double kTemperature_degC = 25.0;

// Mean of kAverage readings of a channel: the ADXL-203's noise is 0.975 mg = 0.0096 m/s² rms per
// sample; at 500 Hz its 50 Hz output filter correlates neighbours (a = exp(-2 ms / 3.18 ms) =
// 0.53), which inflates the variance of a mean by (1 + a)/(1 − a) = 3.3, so the mean of 250
// samples has σ = 0.0096·sqrt(3.3/250) = 0.0011 m/s². Quantisation (one count = 7.5e-4 m/s²) is
// dithered by ~13 counts of noise and adds no bias worth counting; a settled table is within
// 0.005° of its target, 8.6e-4 m/s² at most. 0.006 m/s² is > 5σ of the mean.
constexpr int kAverage = 250;
constexpr double kMeanTol_mps2 = 0.006;
// A difference of two such means has σ = 0.0011·√2 = 0.0016 m/s²: 0.008 m/s² is 5σ.
constexpr double kShiftTol_mps2 = 0.008;

/// Reads the rig's serial pty and decodes every frame, keeping the counters.
class BoardReader {
 public:
  explicit BoardReader(const std::string& path) : port_({.path = path, .baud = 115'200, .reopen = {20ms, 200ms}}) {
    const daq::Error o = port_.open();
    EXPECT_TRUE(o.ok()) << o.message;
    const daq::Error s = port_.start();
    EXPECT_TRUE(s.ok()) << s.message;
  }

  /// Calls `on_frame` for every frame until it returns false or `timeout` passes. False on timeout.
  bool read_until(const std::function<bool(const daq::RawSample&)>& on_frame, std::chrono::milliseconds timeout) {
    const auto deadline = Clock::now() + timeout;
    std::array<std::uint8_t, 4096> buf{};
    bool done = false;
    while (!done && Clock::now() < deadline) {
      const daq::IoResult r = port_.read(buf, 50ms);
      if (r.status != daq::IoStatus::kOk) continue;
      decoder_.feed(std::span<const std::uint8_t>(buf.data(), r.size), 0, [&](const daq::RawSample& s) {
        if (!done) done = !on_frame(s);
      });
    }
    return done;
  }

  /// The next `n` frames whose seq is at least `from_seq`.
  std::vector<daq::RawSample> collect(int n, std::uint32_t from_seq = 0, std::chrono::milliseconds timeout = 10s) {
    std::vector<daq::RawSample> out;
    read_until(
        [&](const daq::RawSample& s) {
          if (s.seq >= from_seq) out.push_back(s);
          return static_cast<int>(out.size()) < n;
        },
        timeout);
    EXPECT_EQ(static_cast<int>(out.size()), n) << "frames did not arrive in time";
    return out;
  }

  const daq::serial::DecoderCounters& counters() const { return decoder_.counters(); }

 private:
  daq::SerialPort port_;
  daq::serial::SerialDecoder decoder_;
};

SimRigConfig base_config(double rate_Hz = 500.0) {
  SimRigConfig c;
  c.block = estimators::make_preset("n4-octa");
  c.rate_Hz = rate_Hz;
  c.seed = 7;
  c.modbus_port = 0;  // ephemeral
  return c;
}

/// Means of the nominally converted readings, per channel (m/s²).
std::vector<double> mean_readings(const SimulatedRig& rig, const std::vector<daq::RawSample>& sets) {
  const int n = rig.block().channel_count();
  std::vector<double> mean(static_cast<std::size_t>(n), 0.0);
  for (const daq::RawSample& s : sets) {
    for (int c = 0; c < n; ++c) mean[static_cast<std::size_t>(c)] += rig.nominal_conversion(c).to_mps2(s.counts[static_cast<std::size_t>(c)]);
  }
  for (double& m : mean) m /= static_cast<double>(sets.size());
  return mean;
}

/// What a channel's nominally converted reading settles to at specific force f_inB with an
/// extra bias (m/s²) ahead of the filter, for the twin board's unit (no noise).
double expected_reading(const SensorBoardModel& twin, const SimulatedRig& rig, int c, const Vec3& f_inB,
                        double bias_mps2 = 0.0) {
  const AccelChannel& ch = twin.channel(c);
  const AccelChannelParams& p = ch.params();
  const double a_g = (p.axis_inB + p.cross_axis_inB).dot(f_inB) / kGravity + bias_mps2 / kGravity;
  const double v = ch.zero_g_output_V(kNominalSupply_V, kTemperature_degC) +
                   ch.sensitivity_V_per_g(kNominalSupply_V, kTemperature_degC) * a_g;
  const double counts = v / twin.adc(c).lsb_V(kNominalSupply_V);
  const NominalConversion conv = rig.nominal_conversion(c);
  return conv.scale_mps2_per_count * (counts - conv.offset_counts);
}

SensorBoardModel twin_of(const SimulatedRig& rig) {
  return SensorBoardModel(rig.block(), rig.models(), rig.board_config());
}

TableControllerConfig controller_for(std::uint16_t port) {
  TableControllerConfig c;
  c.link.endpoint = daq::ModbusTcpEndpoint{"127.0.0.1", port};
  c.link.connect_timeout = 1s;
  // The rig's server answers at once, but on a loaded machine its thread may be scheduled late:
  // these tests are about what the table does, not how fast a request is answered.
  c.request_timeout = 3s;
  return c;
}

TEST(SimulatedRig, StreamsOnItsScheduleAndEveryGapIsASetItCounted) {
  SimulatedRig rig(base_config(500.0));
  rig.start();
  ASSERT_FALSE(rig.serial_device().empty());
  EXPECT_NE(rig.modbus_port(), 0);
  // The ADXL-203's 16-bit unipolar codes 0…65535 need 24-bit signed samples on the wire.
  EXPECT_EQ(rig.serial_width(), daq::serial::SampleWidth::k24);
  BoardReader reader(rig.serial_device());
  ASSERT_EQ(reader.collect(50).size(), 50U);  // stream established

  // Read frames over a measured interval of at least 2 s of host time. What the sim promises,
  // loaded or not: set k is due at the absolute deadline t_0 + k/rate of the host's monotonic
  // clock and carries seq k and device_time_us = k·2000; each deadline's set is sent, dropped
  // (link full) or skipped (the thread fell kMaxLateness behind), and counted as such.
  //
  // The rate is that schedule, so it is checked as the schedule: each frame's lag, the host time
  // since t_0 when the frame was read minus its device time. A set is never sent before its
  // deadline, so no lag is negative: a sim that numbered or slept at a wrong rate (a factor, or
  // 1 ms per frame off) would run ahead of its deadlines within the window, or fall behind by
  // a growing lag. A loaded machine only adds lateness, and not for long: the sim catches up (or
  // skips to the present past 1 s), so most frames are read within milliseconds of their
  // deadline and the median lag stays far below the 0.5 s that a sim behind its schedule, whose
  // lag grows until it skips at 1 s, would show. Counting frames per second instead, as this
  // test once did (±10 %), measured the machine's load as well: after a stall of a second the
  // frames owed arrive late, or are skipped, and both are the promised behaviour.
  std::uint32_t prev_seq = 0;
  std::uint64_t prev_time = 0;
  bool have_prev = false;
  int frames = 0;
  int wrong_spacing = 0;
  int wrong_channels = 0;
  int early = 0;
  std::vector<double> lags_s;
  // t_0 on the steady clock (CLOCK_MONOTONIC, the sim's clock): status() reads elapsed_s at some
  // instant after `asked`, so t_0 ≥ asked − elapsed_s. That earliest t_0 gives each frame its
  // largest possible lag, so "early" cannot come from the scheduler delaying this thread.
  const Clock::time_point asked = Clock::now();
  const SimRigStatus before = rig.status();
  const Clock::time_point sim_t0 =
      asked - std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(before.elapsed_s));
  const auto t0 = Clock::now();
  reader.read_until(
      [&](const daq::RawSample& s) {
        ++frames;
        if (s.channel_count != 8) ++wrong_channels;
        // device_time_us is the deadline of each set: exactly 1/rate apart per sequence number
        // (2000 µs at 500 Hz), across a gap as well.
        if (have_prev && s.device_time_us - prev_time != 2000ULL * (s.seq - prev_seq)) ++wrong_spacing;
        const double lag_s = std::chrono::duration<double>(Clock::now() - sim_t0).count() - 1e-6 * static_cast<double>(s.device_time_us);
        if (lag_s < -1e-3) ++early;  // 1 ms for rounding the clock reads
        lags_s.push_back(lag_s);
        prev_seq = s.seq;
        prev_time = s.device_time_us;
        have_prev = true;
        return Clock::now() - t0 < 2s;
      },
      10s);
  const double elapsed_s = std::chrono::duration<double>(Clock::now() - t0).count();
  const SimRigStatus during = rig.status();
  const auto lost_in_window = (during.sets_dropped - before.sets_dropped) + (during.late_skips - before.late_skips);
  ASSERT_GT(frames, 0);
  std::sort(lags_s.begin(), lags_s.end());
  const double median_lag_s = lags_s[lags_s.size() / 2];
  std::printf("measured: %d frames in %.3f s (configured 500 Hz), %llu dropped or skipped; lag behind the "
              "deadlines %.4f s min, %.4f s median, %.4f s max\n",
              frames, elapsed_s, static_cast<unsigned long long>(lost_in_window), lags_s.front(), median_lag_s,
              lags_s.back());
  EXPECT_EQ(early, 0) << "sets arrived before their deadline: the sim runs ahead of its rate";
  EXPECT_LT(median_lag_s, 0.5) << "the sim runs behind its schedule";
  EXPECT_EQ(wrong_spacing, 0);
  EXPECT_EQ(wrong_channels, 0);
  EXPECT_EQ(reader.counters().crc_errors, 0U);
  EXPECT_EQ(reader.counters().malformed, 0U);
  EXPECT_EQ(reader.counters().sequence_restarts, 0U);

  // After stop() the counters are final: every sequence number the rig used up is exactly one of
  // sent, dropped or skipped, and every set missing from what the reader decoded is one of the
  // rig's dropped or skipped sets (the pty itself loses nothing: a full buffer refuses the write,
  // which the rig counts as a drop).
  rig.stop();
  const SimRigStatus st = rig.status();
  EXPECT_EQ(st.sets_sent + st.sets_dropped + st.late_skips, std::uint64_t{st.next_seq});
  EXPECT_LE(reader.counters().missing_sets, st.sets_dropped + st.late_skips);
  EXPECT_LE(reader.counters().sequence_gaps, reader.counters().missing_sets);
  EXPECT_GT(st.sets_sent, static_cast<std::uint64_t>(frames));
}

TEST(SimulatedRig, LevelTableReadingsMatchTheSpecificForceOfTheTableAttitude) {
  SimulatedRig rig(base_config());
  rig.start();
  const SensorBoardModel twin = twin_of(rig);
  BoardReader reader(rig.serial_device());
  const std::vector<daq::RawSample> sets = reader.collect(kAverage, 20);
  const std::vector<double> mean = mean_readings(rig, sets);
  const Vec3 f_inB = static_specific_force_inB(rig.table().status().actual, Mat3::Identity());
  EXPECT_NEAR(f_inB.z(), kGravity, 1e-12);
  for (int c = 0; c < 8; ++c) {
    EXPECT_NEAR(mean[static_cast<std::size_t>(c)], expected_reading(twin, rig, c, f_inB), kMeanTol_mps2) << "channel " << c;
    // And the plain nominal calibration reads n_i·f within the unit spread (±0.1 g offset,
    // ±4 % sensitivity, 1° misalignment and 2 % cross-axis as 3σ: well inside 2 m/s²).
    EXPECT_NEAR(mean[static_cast<std::size_t>(c)], rig.block().axis_inB(c).dot(f_inB), 2.0) << "channel " << c;
  }
  for (const daq::RawSample& s : sets) {
    EXPECT_EQ(s.status & daq::status_bit::kFaultInjected, 0);
    EXPECT_NE(s.status & daq::status_bit::kSupplyOk, 0);
  }
}

TEST(SimulatedRig, ReadingsFollowTheTableWhenTheControllerTiltsIt) {
  SimulatedRig rig(base_config());
  rig.start();
  const SensorBoardModel twin = twin_of(rig);
  BoardReader reader(rig.serial_device());
  const std::vector<double> level = mean_readings(rig, reader.collect(kAverage, 20));

  TableController table(controller_for(rig.modbus_port()));
  ASSERT_TRUE(table.connect().ok());
  ASSERT_TRUE(table.home().ok());
  const TableResult homed = table.wait_in_position(10s);
  ASSERT_TRUE(homed.ok()) << homed.message;
  const TableAngles target{20.0 * kDegToRad, -30.0 * kDegToRad};
  const TableResult moved = table.move_and_wait(target, 15s, 30.0 * kDegToRad);
  ASSERT_TRUE(moved.ok()) << moved.message;
  const TableAngles actual = rig.table().status().actual;
  EXPECT_NEAR(actual.roll_rad, target.roll_rad, 1e-4);
  EXPECT_NEAR(actual.pitch_rad, target.pitch_rad, 1e-4);

  // Sets from 20 on after the move completed: the sensors' filters (τ = 3.2 ms) have settled.
  const std::uint32_t settled = rig.status().next_seq + 20;
  const std::vector<double> tilted = mean_readings(rig, reader.collect(kAverage, settled));
  const Vec3 f_inB = static_specific_force_inB(actual, Mat3::Identity());
  double largest_change = 0.0;
  for (int c = 0; c < 8; ++c) {
    const auto i = static_cast<std::size_t>(c);
    EXPECT_NEAR(tilted[i], expected_reading(twin, rig, c, f_inB), kMeanTol_mps2) << "channel " << c;
    largest_change = std::max(largest_change, std::abs(tilted[i] - level[i]));
  }
  EXPECT_GT(largest_change, 2.0);  // a 20°/30° tilt moves some axis by several m/s²
}

TEST(SimulatedRig, BiasStepOnOneSensorShowsInItsChannelsOnly) {
  SimulatedRig rig(base_config());
  rig.start();
  const SensorBoardModel twin = twin_of(rig);
  BoardReader reader(rig.serial_device());
  const std::vector<double> before = mean_readings(rig, reader.collect(kAverage, 20));

  constexpr int kSensor = 1;  // "S2": channels 2 and 3
  constexpr double kBias_mps2 = 0.5;
  const SimCommandResult r = rig.inject_fault(kSensor, Fault::bias_step(kBias_mps2));
  ASSERT_TRUE(r.ok()) << to_string(r.status);
  // 20 sets = 40 ms = 12 τ after the step: settled.
  const std::vector<daq::RawSample> sets = reader.collect(kAverage, r.effective_seq + 20);
  const std::vector<double> after = mean_readings(rig, sets);
  const Vec3 f_inB(0.0, 0.0, kGravity);
  for (int c = 0; c < 8; ++c) {
    const auto i = static_cast<std::size_t>(c);
    const bool faulted = rig.block().sensor_of(c) == kSensor;
    const double shift = faulted ? expected_reading(twin, rig, c, f_inB, kBias_mps2) - expected_reading(twin, rig, c, f_inB)
                                 : 0.0;
    EXPECT_NEAR(after[i] - before[i], shift, kShiftTol_mps2) << "channel " << c;
    if (faulted) {
      EXPECT_NEAR(shift, kBias_mps2, 0.05);  // the unit's sensitivity is within ±4 %
    }
  }
  for (const daq::RawSample& s : sets) EXPECT_NE(s.status & daq::status_bit::kFaultInjected, 0);
  const SimRigStatus st = rig.status();
  ASSERT_EQ(st.faults.size(), 1U);
  EXPECT_EQ(st.faults[0].sensor, kSensor);
  EXPECT_EQ(st.faults[0].fault.kind, FaultKind::kBiasStep);

  // Clearing restores the readings (the bias decays with τ) and the status bit.
  const SimCommandResult cleared = rig.clear_faults(kSensor);
  ASSERT_TRUE(cleared.ok());
  const std::vector<daq::RawSample> later = reader.collect(kAverage, cleared.effective_seq + 20);
  const std::vector<double> restored = mean_readings(rig, later);
  for (int c = 0; c < 8; ++c) {
    EXPECT_NEAR(restored[static_cast<std::size_t>(c)], before[static_cast<std::size_t>(c)], kShiftTol_mps2) << "channel " << c;
  }
  for (const daq::RawSample& s : later) EXPECT_EQ(s.status & daq::status_bit::kFaultInjected, 0);
  EXPECT_TRUE(rig.status().faults.empty());
}

/// Sample standard deviation of one channel's readings (m/s²).
double stddev(const SimulatedRig& rig, const std::vector<daq::RawSample>& sets, int c) {
  double sum = 0.0;
  double sum2 = 0.0;
  for (const daq::RawSample& s : sets) {
    const double y = rig.nominal_conversion(c).to_mps2(s.counts[static_cast<std::size_t>(c)]);
    sum += y;
    sum2 += y * y;
  }
  const double n = static_cast<double>(sets.size());
  return std::sqrt((sum2 - sum * sum / n) / (n - 1.0));
}

TEST(SimulatedRig, NoiseFactorMultipliesEveryChannelsNoise) {
  SimulatedRig rig(base_config());
  rig.start();
  BoardReader reader(rig.serial_device());
  constexpr int kN = 1000;
  const std::vector<daq::RawSample> nominal = reader.collect(kN, 20);
  const SimCommandResult r = rig.set_noise_factor(5.0);
  ASSERT_TRUE(r.ok());
  const std::vector<daq::RawSample> noisy = reader.collect(kN, r.effective_seq + 20);
  // 1000 correlated samples (variance inflation 3.3) are worth ~300 independent ones: a standard
  // deviation estimate is good to 1/sqrt(2·300) = 4 %, a ratio of two to 6 %. ±20 % is > 3σ.
  for (int c = 0; c < 8; ++c) {
    EXPECT_NEAR(stddev(rig, noisy, c) / stddev(rig, nominal, c), 5.0, 1.0) << "channel " << c;
  }
  EXPECT_EQ(rig.status().noise_factor, 5.0);
  EXPECT_TRUE(rig.status().faults.empty());  // the noise setting is not a sensor fault
  EXPECT_EQ(rig.set_noise_factor(-1.0).status, SimCommandStatus::kBadValue);
}

TEST(SimulatedRig, TheTableVibratesTheReadingsOnlyWhileItMoves) {
  SimulatedRig rig(base_config());
  rig.start();
  BoardReader reader(rig.serial_device());
  TableController table(controller_for(rig.modbus_port()));
  ASSERT_TRUE(table.connect().ok());
  ASSERT_TRUE(table.home().ok());
  ASSERT_TRUE(table.wait_in_position(10s).ok());
  const std::vector<daq::RawSample> still = reader.collect(500, rig.status().next_seq + 20);

  // A slow move (2°/s over 6°: 3 s) changes the readings by at most g·(2°/s)/500 Hz = 7e-4 m/s²
  // per set, far below the vibration; first differences remove the slow change.
  ASSERT_TRUE(table.move_to({6.0 * kDegToRad, 0.0}, 2.0 * kDegToRad).ok());
  const std::vector<daq::RawSample> moving = reader.collect(500, rig.status().next_seq + 20);
  TableStatus ts;
  ASSERT_TRUE(table.poll_status(ts).ok());
  EXPECT_TRUE(ts.moving);  // all 500 sets were taken during the motion

  auto diff_std = [&](const std::vector<daq::RawSample>& sets) {
    double sum2 = 0.0;
    for (std::size_t k = 1; k < sets.size(); ++k) {
      const double dy = rig.nominal_conversion(0).to_mps2(sets[k].counts[0]) -
                        rig.nominal_conversion(0).to_mps2(sets[k - 1].counts[0]);
      sum2 += dy * dy;
    }
    return std::sqrt(sum2 / static_cast<double>(sets.size() - 1));
  };
  // At rest the first differences carry the sensor noise only: 0.0096·sqrt(2(1 − a)) = 0.0093
  // m/s². The 0.05 m/s² vibration through the same filter adds 0.05·sqrt((1 − a)/(1 + a))·
  // sqrt(2(1 − a)) = 0.027 m/s², so the ratio is about 3; 500 differences estimate each rms to
  // 3 %, so "more than twice" cannot fail by chance yet fails without vibration.
  EXPECT_GT(diff_std(moving) / diff_std(still), 2.0);
}

TEST(SimulatedRig, ASetThePtyCannotTakeIsDroppedCountedAndSeenAsAGap) {
  SimulatedRig rig(base_config());
  rig.start();
  BoardReader reader(rig.serial_device());
  ASSERT_EQ(reader.collect(20).size(), 20U);
  const std::uint64_t dropped_at_start = rig.status().sets_dropped;
  // Stop reading until the pty buffer is full and the rig has dropped sets (bounded wait).
  const auto deadline = Clock::now() + 10s;
  while (rig.status().sets_dropped < dropped_at_start + 10 && Clock::now() < deadline) {
    std::this_thread::sleep_for(10ms);  // polling a counter, not synchronising on time
  }
  const SimRigStatus paused = rig.status();
  ASSERT_GE(paused.sets_dropped, dropped_at_start + 10) << "the rig never dropped a set";
  // The loop went on: sequence numbers kept advancing while nobody read.
  EXPECT_GT(paused.next_seq, 20U + paused.sets_dropped);
  // Reading again: frames flow, the drops appear as missing sequence numbers, frames are whole.
  const std::vector<daq::RawSample> resumed = reader.collect(100, paused.next_seq);
  ASSERT_EQ(resumed.size(), 100U);
  const SimRigStatus st = rig.status();
  EXPECT_GE(reader.counters().sequence_gaps, 1U);
  EXPECT_LE(reader.counters().missing_sets, st.sets_dropped);
  // The sets dropped before `paused` all have numbers below paused.next_seq, and frames from
  // there on were read, so each of them is a gap the reader has seen. Later drops (the rig goes
  // on dropping while a slow reader drains the backlog) may lie past the last frame read yet.
  EXPECT_GE(reader.counters().missing_sets, paused.sets_dropped - dropped_at_start);
  EXPECT_EQ(reader.counters().crc_errors, 0U);
  EXPECT_EQ(reader.counters().malformed, 0U);
}

TEST(SimulatedRig, SerialLinkPointsAtThePtyAndIsRemovedOnStop) {
  const std::filesystem::path dir = std::filesystem::path(testing::TempDir()) / "redlab_sim_rig_link";
  std::filesystem::create_directories(dir);
  const std::filesystem::path link = dir / "board";
  std::filesystem::remove(link);
  std::filesystem::create_symlink("/nonexistent/stale", link);  // left by a killed sim: replaced
  SimRigConfig c = base_config();
  c.serial_link = link;
  SimulatedRig rig(c);
  rig.start();
  EXPECT_EQ(std::filesystem::read_symlink(link).string(), rig.serial_device());
  BoardReader reader(link.string());
  EXPECT_EQ(reader.collect(10).size(), 10U);
  rig.stop();
  EXPECT_FALSE(std::filesystem::exists(std::filesystem::symlink_status(link)));
}

TEST(SimulatedRig, ALinkPathThatIsARegularFileIsRefused) {
  const std::filesystem::path dir = std::filesystem::path(testing::TempDir()) / "redlab_sim_rig_file";
  std::filesystem::create_directories(dir);
  const std::filesystem::path file = dir / "board";
  std::ofstream(file) << "not a link\n";
  SimRigConfig c = base_config();
  c.serial_link = file;
  SimulatedRig rig(c);
  try {
    rig.start();
    FAIL() << "start() accepted a regular file as link path";
  } catch (const SimRigError& e) {
    EXPECT_EQ(e.kind(), SimRigError::Kind::kLink);
    EXPECT_NE(std::string(e.what()).find(file.string()), std::string::npos) << e.what();
  }
  EXPECT_TRUE(std::filesystem::is_regular_file(file));  // untouched
  EXPECT_FALSE(rig.running());
}

TEST(SimulatedRig, APortInUseIsReportedWithThePort) {
  SimulatedRig first(base_config());
  first.start();
  SimRigConfig c = base_config();
  c.modbus_port = first.modbus_port();
  SimulatedRig second(c);
  try {
    second.start();
    FAIL() << "two rigs bound the same port";
  } catch (const SimRigError& e) {
    EXPECT_EQ(e.kind(), SimRigError::Kind::kModbus);
    EXPECT_NE(std::string(e.what()).find(std::to_string(first.modbus_port())), std::string::npos) << e.what();
  }
  EXPECT_FALSE(second.running());
  EXPECT_TRUE(second.serial_device().empty());
}

TEST(SimulatedRig, StatusAndModbusPortMayBeReadWhileAnotherThreadRestartsTheRig) {
  // A dashboard thread polls the rig while the controlling thread restarts it (each start()
  // builds a new table server). Run under ThreadSanitizer (scripts/run-tests --tsan) this is
  // where a torn or unsynchronised read of the server would show.
  SimulatedRig rig(base_config(100.0));
  std::atomic<bool> done{false};
  std::atomic<int> polls{0};
  std::atomic<int> running_polls{0};
  std::thread dashboard([&] {
    while (!done.load()) {
      const SimRigStatus st = rig.status();
      const std::uint16_t port = rig.modbus_port();
      if (st.running && port != 0) running_polls.fetch_add(1);
      polls.fetch_add(1);
      std::this_thread::sleep_for(200us);
    }
  });
  for (int k = 0; k < 4; ++k) {
    rig.start();
    const int before = running_polls.load();
    const auto deadline = Clock::now() + 10s;
    while (running_polls.load() < before + 3 && Clock::now() < deadline) std::this_thread::sleep_for(1ms);
    EXPECT_GE(running_polls.load(), before + 3) << "start " << k;
    EXPECT_NE(rig.modbus_port(), 0);
    rig.stop();
  }
  done.store(true);
  dashboard.join();
  EXPECT_GT(polls.load(), 0);
  EXPECT_FALSE(rig.status().running);
}

TEST(SimulatedRig, BadConfigurationsAreRefusedWithTheField) {
  auto refused = [](SimRigConfig c, const std::string& word) {
    try {
      SimulatedRig rig(std::move(c));
      ADD_FAILURE() << "accepted; expected a message with '" << word << "'";
    } catch (const SimRigError& e) {
      EXPECT_EQ(e.kind(), SimRigError::Kind::kConfig);
      EXPECT_NE(std::string(e.what()).find(word), std::string::npos) << e.what();
    }
  };
  SimRigConfig c = base_config(5.0);
  refused(c, "rate 5 Hz");
  c = base_config(2001.0);
  refused(c, "rate 2001 Hz");
  c = base_config();
  c.link = SimLinkKind::kCan;
  c.can_interface = "vcan0";
  c.can_base_id = 0x105;
  refused(c, "0x105");
  c = base_config();
  c.R_BtoT = 2.0 * Mat3::Identity();
  refused(c, "R_BtoT");
  c = base_config();
  c.vibration_rms_mps2 = -1.0;
  refused(c, "vibration");
}

TEST(SimulatedRig, FaultCommandsCheckTheSensorAndTheValue) {
  SimulatedRig rig(base_config());
  EXPECT_EQ(rig.inject_fault(4, Fault::stuck()).status, SimCommandStatus::kNoSensor);  // n4-octa: 0..3
  EXPECT_EQ(rig.inject_fault(-1, Fault::stuck()).status, SimCommandStatus::kNoSensor);
  EXPECT_EQ(rig.inject_fault(0, Fault::dropouts(1.5)).status, SimCommandStatus::kBadValue);
  EXPECT_EQ(rig.inject_fault(0, Fault::scale_change(-2.0)).status, SimCommandStatus::kBadValue);
  EXPECT_EQ(rig.clear_faults(9).status, SimCommandStatus::kNoSensor);
  // Every kind is accepted, before start() as while running.
  const std::vector<Fault> all = {Fault::stuck(),          Fault::dead(DeadLevel::kZeroVolts),
                                  Fault::dead(DeadLevel::kHighRail), Fault::bias_step(0.3),
                                  Fault::bias_ramp(0.01),  Fault::noise_increase(3.0),
                                  Fault::scale_change(1.1), Fault::dropouts(0.2)};
  EXPECT_TRUE(rig.inject_fault(0, all[0]).ok());
  rig.start();
  for (const Fault& f : all) EXPECT_TRUE(rig.inject_fault(3, f).ok()) << sim_fault_text(f);
  // dead-zero and dead-rail are one kind: the second replaced the first.
  EXPECT_EQ(rig.status().faults.size(), 1U + 7U);
  EXPECT_TRUE(rig.clear_all_faults().ok());
  EXPECT_TRUE(rig.status().faults.empty());
}

TEST(SimulatedRig, StuckAndDeadFaultsShowInTheSensorsCounts) {
  SimulatedRig rig(base_config());
  rig.start();
  BoardReader reader(rig.serial_device());
  reader.collect(10);
  const SimCommandResult stuck = rig.inject_fault(0, Fault::stuck());
  const SimCommandResult dead = rig.inject_fault(2, Fault::dead(DeadLevel::kZeroVolts));
  ASSERT_TRUE(stuck.ok() && dead.ok());
  const std::vector<daq::RawSample> sets = reader.collect(50, dead.effective_seq);
  for (const daq::RawSample& s : sets) {
    EXPECT_EQ(s.counts[0], sets.front().counts[0]);  // stuck: the same code every set
    EXPECT_EQ(s.counts[1], sets.front().counts[1]);
    EXPECT_EQ(s.counts[4], 0);  // dead at 0 V: code 0 on both channels of S3
    EXPECT_EQ(s.counts[5], 0);
  }
  EXPECT_NE(sets.front().counts[2], sets.back().counts[2]);  // S2 still noisy
}

TEST(SimulatedRig, ServesModbusRtuOnItsOwnPty) {
  SimRigConfig c = base_config();
  c.modbus_rtu = true;
  SimulatedRig rig(c);
  rig.start();
  ASSERT_FALSE(rig.rtu_device().empty());
  TableControllerConfig cc;
  cc.link.endpoint = daq::ModbusRtuEndpoint{rig.rtu_device()};
  cc.link.connect_timeout = 1s;
  cc.request_timeout = 3s;  // as controller_for(): answered at once unless the machine is loaded
  TableController table(cc);
  const TableResult connected = table.connect();
  ASSERT_TRUE(connected.ok()) << connected.message;
  ASSERT_TRUE(table.home().ok());
  ASSERT_TRUE(table.wait_in_position(10s).ok());
  TableStatus ts;
  ASSERT_TRUE(table.poll_status(ts).ok());
  EXPECT_TRUE(ts.homed);
  EXPECT_TRUE(rig.table().status().homed);  // the same table as TCP serves
}

// ---------------------------------------------------------------------------------------------
// The CAN link. The host kernel has no AF_CAN, so these report "skipped: …" there; ctest's
// sim_rig_can_in_uml runs them inside User-mode Linux on vcan0, where a missing bus fails.

/// Receives the board's frames on `ifname` and reassembles sets.
class CanBoardReader {
 public:
  explicit CanBoardReader(const char* ifname) : socket_(config(ifname)) {
    const daq::Error o = socket_.open();
    EXPECT_TRUE(o.ok()) << o.message;
    const daq::Error s = socket_.start();
    EXPECT_TRUE(s.ok()) << s.message;
  }
  std::vector<daq::RawSample> collect(int n, std::uint32_t from_seq = 0, std::chrono::milliseconds timeout = 10s) {
    std::vector<daq::RawSample> out;
    const auto deadline = Clock::now() + timeout;
    daq::CanReceived rx;
    daq::RawSample set;
    while (static_cast<int>(out.size()) < n && Clock::now() < deadline) {
      if (socket_.receive(rx, 50ms) != daq::IoStatus::kOk) continue;
      if (reassembler_.push(rx.frame, 0, set) == daq::can::PushResult::kSetComplete && set.seq >= from_seq) {
        out.push_back(set);
      }
    }
    EXPECT_EQ(static_cast<int>(out.size()), n) << "sets did not arrive in time";
    return out;
  }
  const daq::can::ReassemblerCounters& counters() const { return reassembler_.counters(); }
  const daq::CanCounters& socket_counters() const { return socket_.counters(); }

 private:
  static daq::CanConfig config(const char* ifname) {
    daq::CanConfig c;
    c.interface = ifname;
    // 1 MiB of receive queue: the UML guest schedules this reader slowly, and a frame the
    // reader's own queue drops would look like the rig's fault.
    c.receive_buffer_bytes = 1 << 20;
    return c;
  }
  daq::CanSocket socket_;
  daq::can::CanReassembler reassembler_{daq::can::kDefaultBaseId};
};

TEST(SimulatedRigCan, StreamsWholeSetsOnTheBusThatFollowTheTableAndTheFaults) {
  REDLAB_REQUIRE_CAN_BUS("vcan0", "sim_rig_can_in_uml");
  // 200 Hz: 1200 frames/s, which the emulated guest's reader keeps up with. The sensors' filter
  // then correlates neighbours less (a = 0.21), so kMeanTol_mps2 holds with more margin.
  SimRigConfig c = base_config(200.0);
  c.link = SimLinkKind::kCan;
  c.can_interface = "vcan0";
  SimulatedRig rig(c);
  EXPECT_EQ(rig.can_width(), daq::can::CanWidth::k24);  // 16-bit unipolar codes need 24 bits
  rig.start();
  EXPECT_TRUE(rig.serial_device().empty());
  const SensorBoardModel twin = twin_of(rig);
  CanBoardReader reader("vcan0");
  const std::vector<daq::RawSample> sets = reader.collect(kAverage, 20);
  // Sets come in order, 1/rate apart per sequence number (5000 µs at 200 Hz). A loaded host or a
  // slow guest may lose sets (counted below); across such a gap the spacing still holds.
  int wrong_spacing = 0;
  for (std::size_t k = 1; k < sets.size(); ++k) {
    EXPECT_EQ(sets[k].channel_count, 8);
    if (sets[k].seq <= sets[k - 1].seq ||
        sets[k].device_time_us - sets[k - 1].device_time_us != 5000ULL * (sets[k].seq - sets[k - 1].seq)) {
      ++wrong_spacing;
    }
  }
  EXPECT_EQ(wrong_spacing, 0);
  const std::vector<double> mean = mean_readings(rig, sets);
  const Vec3 f_inB(0.0, 0.0, kGravity);
  for (int ch = 0; ch < 8; ++ch) {
    EXPECT_NEAR(mean[static_cast<std::size_t>(ch)], expected_reading(twin, rig, ch, f_inB), kMeanTol_mps2) << "channel " << ch;
  }
  const SimCommandResult r = rig.inject_fault(3, Fault::bias_step(0.5));
  ASSERT_TRUE(r.ok());
  const std::vector<double> after = mean_readings(rig, reader.collect(kAverage, r.effective_seq + 20));
  for (int ch = 0; ch < 8; ++ch) {
    const auto i = static_cast<std::size_t>(ch);
    const double shift = rig.block().sensor_of(ch) == 3
                             ? expected_reading(twin, rig, ch, f_inB, 0.5) - expected_reading(twin, rig, ch, f_inB)
                             : 0.0;
    EXPECT_NEAR(after[i] - mean[i], shift, kShiftTol_mps2) << "channel " << ch;
  }
  // Nothing is lost uncounted. Each set the rig numbered is sent, dropped (a full CAN queue: the
  // frames sent before the refusal arrive as an incomplete set) or skipped (the rig's thread
  // fell behind); on the way, the reader's socket may drop frames when the guest schedules it
  // late, each costing at most one set. So the sets missing or incomplete at the reader are at
  // most what those counters account for. Under load they are not zero, and need not be: the
  // readings above were averaged over whatever sets arrived whole.
  rig.stop();
  const SimRigStatus st = rig.status();
  EXPECT_EQ(st.sets_sent + st.sets_dropped + st.late_skips, std::uint64_t{st.next_seq});
  const daq::can::ReassemblerCounters& rc = reader.counters();
  EXPECT_LE(rc.missing_sets + rc.incomplete_sets,
            st.sets_dropped + st.late_skips + reader.socket_counters().queue_drops)
      << "missing " << rc.missing_sets << ", incomplete " << rc.incomplete_sets << "; rig dropped "
      << st.sets_dropped << ", skipped " << st.late_skips << "; socket queue drops "
      << reader.socket_counters().queue_drops;
  EXPECT_EQ(rc.malformed_frames, 0U);
  EXPECT_EQ(rc.sequence_restarts, 0U);
}

}  // namespace
}  // namespace redlab::rig
