// Throughput of the Monte Carlo study and its scaling over threads (issue: "the study"):
//   BM_Study/threads:T   run_study() of a fixed study (the built-in r-norm, 8 runs a point) on T
//                        worker threads (rig::thread_parallel_for); items = sample updates, each
//                        one simulated sample through all six estimators and the detector
//   BM_BankOnly          the floor: EstimatorBank::update() alone on pre-drawn readings of the
//                        same block, no simulation and no statistics
// Report: sample updates per second; the 2-thread/1-thread ratio (target ≥ 1.8) and the study's
// cost per sample against the bank's. Wall time (UseRealTime): threads are what is measured.

#include <random>
#include <vector>

#include <benchmark/benchmark.h>

#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/estimators/study.hpp"
#include "redlab/rig/study_file.hpp"

namespace redlab::estimators {
namespace {

StudyDefinition bench_study() {
  StudyDefinition s = rig::resolve_study("r-norm");
  s.runs = 8;  // 5 points × 8 runs = 40 tasks: enough to keep two threads busy to the end
  return s;
}

void BM_Study(benchmark::State& state) {
  const StudyDefinition s = bench_study();
  const ParallelFor pool = rig::thread_parallel_for(static_cast<int>(state.range(0)));
  std::int64_t updates = 0;
  for (auto _ : state) {
    const StudyResult r = run_study(s, pool);
    updates += r.sample_updates;
    benchmark::DoNotOptimize(r.points.data());
  }
  state.SetItemsProcessed(updates);
}
BENCHMARK(BM_Study)->ArgName("threads")->Arg(1)->Arg(2)->UseRealTime()->Unit(benchmark::kMillisecond)->MinTime(2.0);

void BM_BankOnly(benchmark::State& state) {
  const Block block = make_preset("n4-octa");
  const ChannelNoise noise = ChannelNoise::white(8, 1e-4);
  EstimatorBank bank(block, noise);
  std::mt19937_64 rng(3);
  std::normal_distribution<double> normal(0.0, 0.01);
  std::vector<Measurement> ms;
  const MatN3 N = block.N();
  for (int k = 0; k < 256; ++k) {
    Measurement m{N * Vec3(0.1, 0.2, kGravity), block.all_channels()};
    for (int c = 0; c < 8; ++c) m.y(c) += normal(rng);
    ms.push_back(m);
  }
  BankResult out;
  std::size_t k = 0;
  for (auto _ : state) {
    bank.update(ms[k++ & 255U], 0.01, out);
    benchmark::DoNotOptimize(out.estimators[0].estimate.f_inB.data());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_BankOnly)->UseRealTime();

}  // namespace
}  // namespace redlab::estimators

BENCHMARK_MAIN();
