// End-to-end latency of the live pipeline over a real pty, against the pty's own latency measured
// in the same run: write one frame on the master, then
//   floor:    a plain poll()/read() loop on a second pty's slave until the frame's bytes are in;
//   pipeline: poll LivePipeline::latest() until the snapshot of that sequence number is out
//             (decode → ring → calibration → six estimators + FDI → publication).
// Both are sampled alternately in one benchmark so that machine load hits them alike; counters
// report p50 and p99 of each (µs) and the ratios pipeline/floor.
// Also: EstimatorBank::update per sample for 6 and 8 channels, and the bank's construction (which
// trains the neural net), to show it stays well under a second.

#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <benchmark/benchmark.h>

#include "redlab/daq/serial_codec.hpp"
#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/sample_source.hpp"
#include "redlab/rig/sensor_board_model.hpp"

namespace redlab {
namespace {

/// A raw pty pair; both ends close on destruction.
struct Pty {
  int master{-1};
  int slave{-1};
  std::string slave_path;
  Pty() {
    termios raw{};
    ::cfmakeraw(&raw);
    std::array<char, 128> name{};
    if (::openpty(&master, &slave, name.data(), &raw, nullptr) == 0) slave_path = name.data();
  }
  ~Pty() {
    if (master >= 0) ::close(master);
    if (slave >= 0) ::close(slave);
  }
  Pty(const Pty&) = delete;
  Pty& operator=(const Pty&) = delete;
};

bool write_all(int fd, const std::uint8_t* data, std::size_t size) {
  std::size_t done = 0;
  while (done < size) {
    const ssize_t n = ::write(fd, data + done, size - done);
    if (n > 0) {
      done += static_cast<std::size_t>(n);
    } else {
      pollfd p{fd, POLLOUT, 0};
      if (::poll(&p, 1, 1000) <= 0) return false;
    }
  }
  return true;
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  const auto k = static_cast<std::size_t>(q * static_cast<double>(v.size() - 1));
  std::nth_element(v.begin(), v.begin() + static_cast<long>(k), v.end());
  return v[k];
}

/// Frames of the simulated n4-octa board, precomputed so that encoding is not timed.
std::vector<std::vector<std::uint8_t>> board_frames(const estimators::Block& block, int count) {
  const std::vector<rig::SensorModel> models(static_cast<std::size_t>(block.sensor_count()),
                                             rig::SensorModel::kAdxl203);
  rig::SensorBoardModel board(block, models);
  std::vector<std::vector<std::uint8_t>> out;
  const Vec3 f_inB(1.5, -1.0, 9.6);
  for (int k = 0; k < count; ++k) {
    daq::RawSample s;
    (void)board.sample(f_inB, 25.0, 0.01, s);
    s.seq = static_cast<std::uint32_t>(k);
    s.device_time_us = static_cast<std::uint64_t>(k) * 10'000U;
    std::array<std::uint8_t, daq::serial::kMaxWireFrameSize> buf{};
    const auto r = daq::serial::encode_frame(s, daq::serial::SampleWidth::k24, buf);
    const std::size_t lead = k == 0 ? 1U : 0U;  // a stream starts with an extra 0x00
    std::vector<std::uint8_t> f(lead + r.size, 0x00);
    std::memcpy(f.data() + lead, buf.data(), r.size);
    out.push_back(std::move(f));
  }
  return out;
}

void BM_PipelineLatencyVsPtyFloor(benchmark::State& state) {
  const estimators::Block block = estimators::make_preset("n4-octa");
  const std::vector<rig::SensorModel> models(static_cast<std::size_t>(block.sensor_count()),
                                             rig::SensorModel::kAdxl203);
  constexpr int kFrames = 1 << 16;
  const auto frames = board_frames(block, kFrames);

  // The pipeline's pty: the pipeline opens the slave by path.
  Pty pipe_pty;
  ::close(pipe_pty.slave);
  pipe_pty.slave = -1;
  rig::LivePipeline::Config cfg(block, rig::nominal_conversions(block, models),
                                rig::nominal_channel_noise(block, models));
  cfg.nominal_sample_period_s = 0.01;
  rig::LivePipeline pipe(std::move(cfg), std::make_unique<rig::SerialSampleSource>(
                                             daq::SerialConfig{.path = pipe_pty.slave_path, .baud = 921'600}));
  if (const daq::Error e = pipe.start(); !e.ok()) {
    state.SkipWithError(e.message.c_str());
    return;
  }
  // The floor's pty: a plain read loop on its slave.
  Pty floor_pty;
  const int fl = ::fcntl(floor_pty.slave, F_GETFL);
  ::fcntl(floor_pty.slave, F_SETFL, fl | O_NONBLOCK);

  std::vector<double> pipeline_us;
  std::vector<double> floor_us;
  std::array<std::uint8_t, 512> rx{};
  int k = 0;
  rig::PipelineSnapshot snap;
  for (auto _ : state) {
    const auto& frame = frames[static_cast<std::size_t>(k % kFrames)];
    const auto seq = static_cast<std::uint32_t>(k % kFrames);
    ++k;

    // Floor: write, then read until all the frame's bytes arrived.
    std::int64_t t0 = rig::monotonic_now_ns();
    if (!write_all(floor_pty.master, frame.data(), frame.size())) {
      state.SkipWithError("floor pty write failed");
      break;
    }
    std::size_t got = 0;
    while (got < frame.size()) {
      pollfd p{floor_pty.slave, POLLIN, 0};
      if (::poll(&p, 1, 1000) <= 0) break;
      const ssize_t n = ::read(floor_pty.slave, rx.data(), rx.size());
      if (n > 0) got += static_cast<std::size_t>(n);
    }
    floor_us.push_back(static_cast<double>(rig::monotonic_now_ns() - t0) * 1e-3);

    // Pipeline: write, then poll latest() until this sequence number is published.
    const std::uint64_t before = pipe.snapshot_count();
    t0 = rig::monotonic_now_ns();
    if (!write_all(pipe_pty.master, frame.data(), frame.size())) {
      state.SkipWithError("pipeline pty write failed");
      break;
    }
    const std::int64_t give_up = t0 + 2'000'000'000;  // 2 s: a lost frame, not a slow one
    bool seen = false;
    while (!seen && rig::monotonic_now_ns() < give_up) {
      if (pipe.snapshot_count() > before && pipe.latest(snap) && snap.raw.seq == seq) {
        seen = true;
      } else {
        std::this_thread::yield();  // two cores: let the reader and processing threads run
      }
    }
    if (!seen) {
      state.SkipWithError("the pipeline did not publish a written frame within 2 s");
      break;
    }
    pipeline_us.push_back(static_cast<double>(snap.publish_time_ns - t0) * 1e-3);
  }
  pipe.stop();
  const double p50 = percentile(pipeline_us, 0.50);
  const double p99 = percentile(pipeline_us, 0.99);
  const double f50 = percentile(floor_us, 0.50);
  const double f99 = percentile(floor_us, 0.99);
  state.counters["pipeline_p50_us"] = p50;
  state.counters["pipeline_p99_us"] = p99;
  state.counters["pty_floor_p50_us"] = f50;
  state.counters["pty_floor_p99_us"] = f99;
  state.counters["ratio_p50"] = f50 > 0 ? p50 / f50 : 0.0;
  state.counters["ratio_p99"] = f99 > 0 ? p99 / f99 : 0.0;
  const rig::LinkStats st = pipe.link_stats();
  state.counters["sets_lost"] = static_cast<double>(st.sets_lost());
}
BENCHMARK(BM_PipelineLatencyVsPtyFloor)->Iterations(3000)->Unit(benchmark::kMicrosecond)->UseRealTime();

const char* preset_of(std::int64_t channels) { return channels == 6 ? "n6-cone" : "n4-octa"; }
constexpr double kSigma_mps2 = 0.01;

void BM_EstimatorBankUpdate(benchmark::State& state) {
  const estimators::Block block = estimators::make_preset(preset_of(state.range(0)));
  const estimators::ChannelNoise noise = estimators::ChannelNoise::white(block.channel_count(), kSigma_mps2 * kSigma_mps2);
  estimators::EstimatorBank bank(block, noise);
  std::mt19937_64 rng(0x5eed);
  std::normal_distribution<double> z(0.0, kSigma_mps2);
  const Vec3 f_inB(0.4, -0.9, 9.7);
  std::vector<estimators::Measurement> samples(256);
  for (estimators::Measurement& m : samples) {
    m.y = block.N() * f_inB;
    for (int i = 0; i < m.y.size(); ++i) m.y(i) += z(rng);
    m.mask = block.all_channels();
  }
  estimators::BankResult out;
  std::size_t k = 0;
  for (auto _ : state) {
    bank.update(samples[k++ & 255U], 0.01, out);
    benchmark::DoNotOptimize(out);
  }
  state.counters["isolations"] = out.mask == block.all_channels() ? 0.0 : 1.0;
}
BENCHMARK(BM_EstimatorBankUpdate)->Arg(6)->Arg(8)->Unit(benchmark::kNanosecond);

void BM_EstimatorBankConstructionWithNetTraining(benchmark::State& state) {
  const estimators::Block block = estimators::make_preset(preset_of(state.range(0)));
  const estimators::ChannelNoise noise = estimators::ChannelNoise::white(block.channel_count(), kSigma_mps2 * kSigma_mps2);
  int epochs = 0;
  for (auto _ : state) {
    estimators::EstimatorBank bank(block, noise);
    epochs = bank.net_training_report()->epochs;
    benchmark::DoNotOptimize(bank);
  }
  state.counters["lm_epochs"] = epochs;
}
BENCHMARK(BM_EstimatorBankConstructionWithNetTraining)->Arg(6)->Arg(8)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace redlab

BENCHMARK_MAIN();
