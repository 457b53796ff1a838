// What `redlab run` adds per sample to the live pipeline's processing thread, against what that
// thread already does per sample:
//   BM_RunStatsRecord  RunStats::record(): error of six estimates against the truth, parity
//                      statistic sums, FDI transition check, the truth interpolated between
//                      two table polls at the sample's time (rig/runtime run_stats)
//   BM_BankUpdate      the baseline: EstimatorBank::update() on the same 8-channel block, the
//                      six estimators and the detector
//   BM_DashboardFrame  one dashboard frame (render_dashboard), done ~10 times a second on the UI
//                      thread, never per sample
// Target: record() under 15 % of one bank update. Measured 99 ns against 839 ns (12 %, median of
// 5, 2026-12-16); it was 5 % when it compared each sample with the newest poll, before the truth
// followed the sample's time (three polls read under sequence locks, the sample queued until the
// poll after it).

#include <random>
#include <vector>

#include <benchmark/benchmark.h>

#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "run/dashboard.hpp"
#include "redlab/rig/run_stats.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::app {
namespace {

constexpr int kRing = 256;
constexpr double kNoiseSd_mps2 = 0.0096;  ///< ADXL-203 channel noise at 50 Hz (m/s²)

struct Fixture {
  estimators::Block block = estimators::make_preset("n4-octa");
  estimators::ChannelNoise noise = estimators::ChannelNoise::white(8, kNoiseSd_mps2 * kNoiseSd_mps2);
  Vec3 truth{0.0, 0.8547, 9.7693};
  std::vector<estimators::Measurement> measurements;
  Fixture() {
    std::mt19937_64 rng(0x5eed2);
    std::normal_distribution<double> normal(0.0, kNoiseSd_mps2);
    const MatN3 N = block.N();
    for (int k = 0; k < kRing; ++k) {
      estimators::Measurement m;
      m.y = N * truth;
      for (int c = 0; c < 8; ++c) {
        m.y(c) += normal(rng);
      }
      m.mask = block.all_channels();
      measurements.push_back(m);
    }
  }
};

void BM_BankUpdate(benchmark::State& state) {
  Fixture f;
  estimators::EstimatorBank bank(f.block, f.noise);
  estimators::BankResult out;
  std::size_t k = 0;
  for (auto _ : state) {
    bank.update(f.measurements[k++ % kRing], 0.01, out);
    benchmark::DoNotOptimize(out);
  }
}
BENCHMARK(BM_BankUpdate);

void BM_RunStatsRecord(benchmark::State& state) {
  Fixture f;
  estimators::EstimatorBank bank(f.block, f.noise);
  std::vector<rig::PipelineSnapshot> snaps(kRing);
  for (int k = 0; k < kRing; ++k) {
    bank.update(f.measurements[static_cast<std::size_t>(k)], 0.01, snaps[static_cast<std::size_t>(k)].bank);
    snaps[static_cast<std::size_t>(k)].raw.host_time_ns = 1'000'000LL * k;
  }
  // A table at rest, polled every 50 ms across the whole span the samples' times cover.
  rig::TableTrack track(Mat3::Identity());
  rig::TableStatus rest;
  rest.homed = true;
  rest.in_position = true;
  auto stats = std::make_unique<rig::RunStats>(&track);
  std::size_t k = 0;
  std::int64_t offset_ns = 0;
  std::int64_t polled_to_ns = -1;
  for (auto _ : state) {
    rig::PipelineSnapshot& s = snaps[k % kRing];
    const std::int64_t t = offset_ns + 1'000'000LL * static_cast<std::int64_t>(k % kRing);
    s.raw.host_time_ns = t;
    while (polled_to_ns < t) {
      polled_to_ns += 50'000'000;
      track.push(polled_to_ns, rest);
    }
    stats->record(s);
    if (++k % kRing == 0) offset_ns += 1'000'000LL * kRing;
  }
  rig::RunStatsView v;
  benchmark::DoNotOptimize(stats->latest(v));
}
BENCHMARK(BM_RunStatsRecord);

void BM_DashboardFrame(benchmark::State& state) {
  Fixture f;
  estimators::EstimatorBank bank(f.block, f.noise);
  DashboardData d;
  d.block = &f.block;
  rig::SessionSnapshot snap;
  snap.have_sample = true;
  bank.update(f.measurements[0], 0.01, snap.sample.bank);
  snap.truth.known = true;
  snap.truth.at_rest = true;
  snap.truth.f_inB = f.truth;
  snap.have_stats = true;
  d.session = &snap;
  d.source = "simulated rig (pid 1, serial /dev/pts/1, modbus 127.0.0.1:1502)";
  d.calibration = "nominal conversion";
  d.next_fault = "bias-step 1.0";
  for (auto _ : state) {
    std::string frame = render_dashboard(d);
    benchmark::DoNotOptimize(frame);
  }
}
BENCHMARK(BM_DashboardFrame);

}  // namespace
}  // namespace redlab::app

BENCHMARK_MAIN();
