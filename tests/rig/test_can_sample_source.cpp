// CanSampleSource and the live pipeline on a real SocketCAN bus (vcan0). The host kernel has no
// AF_CAN, so these tests report "skipped: …" there; ctest's can_sample_source_in_uml runs this
// binary inside User-mode Linux (scripts/uml-run), where a missing bus is a failure, not a skip.
// A daq::CanSocket plays the sensor board, sending the frames of daq::can::encode_set.

#include <linux/can.h>
#include <net/if.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "can_bus.hpp"

#include "redlab/daq/can_codec.hpp"
#include "redlab/daq/can_socket.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/sensor_board_model.hpp"

namespace redlab::rig {
namespace {

using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;


bool wait_for(const std::function<bool()>& condition) {
  const auto deadline = Clock::now() + 20s;
  while (!condition()) {
    if (Clock::now() > deadline) return false;
    std::this_thread::sleep_for(1ms);
  }
  return true;
}

/// The board's side of the bus.
class BoardNode {
 public:
  BoardNode() : socket_({.interface = "vcan0", .error_mask = 0}) {
    EXPECT_TRUE(socket_.open().ok()) << socket_.last_error().message;
    EXPECT_TRUE(socket_.start().ok()) << socket_.last_error().message;
  }
  void send_set(const daq::RawSample& s) {
    std::array<daq::CanFrame, daq::can::kMaxFramesPerSet> frames{};
    const auto r = daq::can::encode_set(s, daq::can::CanWidth::k24, daq::can::kDefaultBaseId, frames);
    ASSERT_EQ(r.status, daq::can::CanEncodeStatus::kOk);
    for (std::size_t k = 0; k < r.frames; ++k) {
      ASSERT_EQ(socket_.send(frames[k], 2s), daq::IoStatus::kOk) << socket_.last_error().message;
    }
  }

 private:
  daq::CanSocket socket_;
};

daq::RawSample synthetic_set(std::uint32_t seq) {
  daq::RawSample s;
  s.seq = seq;
  s.device_time_us = static_cast<std::uint64_t>(seq) * 10'000U;
  s.channel_count = 8;
  for (int c = 0; c < 8; ++c) s.counts[static_cast<std::size_t>(c)] = 32'768 + 100 * c;
  return s;
}

TEST(CanSampleSource, SocketQueueDropsAreCountedAndEveryLostSetIsAccountedFor) {
  REDLAB_REQUIRE_CAN_BUS("vcan0", "can_sample_source_in_uml");
  // A 16 KiB receive buffer (the kernel doubles it) holds a few sets' frames (a frame's buffer
  // takes under 1 KiB), far fewer than the 300 sets sent while nobody reads.
  CanSampleSource source({.socket = {.interface = "vcan0", .receive_buffer_bytes = 16 * 1024}});
  ASSERT_TRUE(source.open().ok()) << source.last_error().message;
  ASSERT_TRUE(source.start().ok()) << source.last_error().message;
  BoardNode board;
  constexpr std::uint32_t kSets = 300;  // 6 frames each, far more than the queue holds
  for (std::uint32_t q = 0; q < kSets; ++q) board.send_set(synthetic_set(q));

  std::uint64_t delivered = 0;
  const auto sink = [&](const daq::RawSample&) { ++delivered; };
  while (source.read(50ms, sink) == SourceStatus::kOk) {
  }
  // One more set once the queue is empty: its header closes the sequence accounting.
  board.send_set(synthetic_set(kSets));
  ASSERT_TRUE(wait_for([&] {
    (void)source.read(10ms, sink);
    return source.counters().frames + source.counters().incomplete_sets +
               source.counters().sets_missed ==
           kSets + 1;
  })) << "delivered " << source.counters().frames << ", incomplete " << source.counters().incomplete_sets
      << ", missed " << source.counters().sets_missed;
  const SourceCounters c = source.counters();
  std::printf("[ report   ] %u sets sent: %llu delivered, %llu incomplete, %llu missed; %llu socket drops\n",
              kSets + 1, static_cast<unsigned long long>(c.frames),
              static_cast<unsigned long long>(c.incomplete_sets),
              static_cast<unsigned long long>(c.sets_missed),
              static_cast<unsigned long long>(c.can_socket_drops));
  EXPECT_GT(c.can_socket_drops, 0U) << "the queue of a few frames did not overflow";
  EXPECT_LT(c.frames, kSets + 1);
  // The first sets went into an empty queue, and so did the last one: those arrive whole.
  EXPECT_GE(c.frames, 2U);
  EXPECT_EQ(delivered, c.frames);
}

/// An ideal ADXL-203 board, as in test_live_pipeline.cpp.
SensorBoardConfig ideal_board() {
  SensorBoardConfig c;
  c.adxl203.sensitivity_limit_rel = 0.0;
  c.adxl203.zero_g_offset_limit_g = 0.0;
  c.adxl203.filter_resistor_limit_rel = 0.0;
  c.adxl203.misalignment_rms_rad = 0.0;
  c.adxl203.cross_axis_rms = 0.0;
  c.adxl203.offset_tc_rms_g_per_degC = 0.0;
  c.adxl203.sensitivity_tc_rms_per_degC = 0.0;
  return c;
}

TEST(CanSampleSource, ThePipelineEstimatesTheTruthFromSetsOnTheBusWithoutLoss) {
  REDLAB_REQUIRE_CAN_BUS("vcan0", "can_sample_source_in_uml");
  const estimators::Block block = estimators::make_preset("n4-octa");
  const std::vector<SensorModel> models(4, SensorModel::kAdxl203);
  SensorBoardModel model(block, models, ideal_board());
  LivePipeline::Config cfg(block, nominal_conversions(block, models, ideal_board()),
                           nominal_channel_noise(block, models, ideal_board()));
  LivePipeline pipe(std::move(cfg), std::make_unique<CanSampleSource>(
                                        CanSourceConfig{.socket = {.interface = "vcan0"}}));
  ASSERT_TRUE(pipe.start().ok()) << pipe.error();
  BoardNode board;
  const Vec3 f_inB(1.5, -1.0, 9.6);
  constexpr std::uint32_t kSets = 200;
  for (std::uint32_t q = 0; q < kSets; ++q) {
    daq::RawSample s;
    ASSERT_EQ(model.sample(f_inB, 25.0, 0.01, s), SampleStatus::kOk);
    s.seq = q;
    s.device_time_us = static_cast<std::uint64_t>(q) * 10'000U;
    board.send_set(s);
    // Pace the board at the speed of the reader so that the default socket queue cannot
    // overflow: this test is about the path, the previous one about drops.
    ASSERT_TRUE(wait_for([&] { return pipe.link_stats().frames == q + 1; })) << "set " << q;
  }
  ASSERT_TRUE(wait_for([&] { return pipe.snapshot_count() == kSets; }));
  PipelineSnapshot snap;
  ASSERT_TRUE(pipe.latest(snap));
  pipe.stop();
  EXPECT_EQ(snap.raw.seq, kSets - 1);
  const LinkStats st = pipe.link_stats();
  EXPECT_EQ(st.sets_lost(), 0U);
  EXPECT_EQ(st.can_socket_drops, 0U);
  const estimators::BankEstimate& ls = snap.bank[estimators::BankEstimator::kLeastSquares];
  ASSERT_EQ(ls.status, estimators::Status::kOk);
  for (int c = 0; c < 3; ++c) {
    // One sample's error, within 5 of its own reported sd (two-sided 5.7e-7).
    EXPECT_LE(std::abs(ls.estimate.f_inB(c) - f_inB(c)), 5.0 * std::sqrt(ls.estimate.P_inB(c, c)))
        << "component " << c;
  }
}

}  // namespace
}  // namespace redlab::rig
