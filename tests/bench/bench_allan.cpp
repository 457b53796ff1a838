// Overlapping Allan deviation at octave τ (estimators/noise.hpp; issue 9 §5): 3.6 million samples
// on each of 8 channels (an hour at 1 kHz), 16-bit counts of the ADXL-203 process (50 Hz pole,
// 12.8 counts rms, quantised), as `redlab noise` hands them over: one channels × samples matrix.
//   BM_AllanOctave/fast        allan_deviation(matrix): all 20 octave τ (m = 1 … 2^19), one call
//                              (its one buffer of running sums, 230 MB, allocated per call)
//   BM_AllanSameTau/direct     the baseline: allan_deviation_direct, the definition's double loop,
//                              on each channel's row, m = 1 … 16 (5 τ; the double loop costs
//                              O(N·m) per τ, so the full set would take hours)
//   BM_AllanSameTau/fast       allan_deviation(matrix) on the same 5 τ: equal work
//   BM_AllanAllTau/direct      the baseline on every octave τ (m = 1 … 2^13) of the first 36 000
//   BM_AllanAllTau/fast        samples (36 s at 1 kHz) of every channel
// Target: BM_AllanOctave/fast ≤ 0.5 s. Report: its time, and speedup_vs_direct on the same τ
// (direct time / fast time, both measured in this run; each direct one runs first). The small-τ
// pair shows the fast path's fixed cost (one pass to build the running sums, and the fresh
// buffer's page faults); the all-τ pair the O(N) against O(N·m) per τ.
// Items = overlapping terms summed (Σ_τ (N − 2m + 1) per channel). Wall time.

#include <chrono>
#include <cmath>
#include <vector>

#include <benchmark/benchmark.h>

#include "redlab/estimators/noise.hpp"
#include "redlab/estimators/random.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {
namespace {

constexpr int kChannels = 8;
constexpr long long kSamples = 3'600'000;
constexpr double kFs_Hz = 1000.0;
constexpr long long kSameTauMaxFactor = 16;
constexpr long long kSubsetSamples = 36'000;

/// 8 channels of quantised AR(1) counts around mid-scale (one-off, ≈ 1 s).
const Eigen::MatrixXd& capture() {
  static const Eigen::MatrixXd X = [] {
    Eigen::MatrixXd m(kChannels, kSamples);
    const double phi = std::exp(-2.0 * kPi * 50.0 / kFs_Hz);
    const double sd = 12.8;
    const double drive = sd * std::sqrt(1.0 - phi * phi);
    SimRng rng(0xA11A);
    for (int c = 0; c < kChannels; ++c) {
      double x = sd * rng.normal();
      for (long long k = 0; k < kSamples; ++k) {
        x = phi * x + drive * rng.normal();
        m(c, k) = std::round(32768.0 + 150.0 * c + x);
      }
    }
    return m;
  }();
  return X;
}

std::int64_t terms_of(long long max_factor, long long samples = kSamples) {
  std::int64_t t = 0;
  for (const long long m : allan_octave_factors(samples, max_factor)) {
    t += samples - 2 * m + 1;
  }
  return t * kChannels;
}

/// Each channel's first `samples` samples as contiguous rows (copied outside the timing).
std::vector<std::vector<double>> rows_of(long long samples) {
  const Eigen::MatrixXd& X = capture();
  std::vector<std::vector<double>> rows(kChannels, std::vector<double>(static_cast<std::size_t>(samples)));
  for (int c = 0; c < kChannels; ++c) {
    for (long long k = 0; k < samples; ++k) {
      rows[static_cast<std::size_t>(c)][static_cast<std::size_t>(k)] = X(c, k);
    }
  }
  return rows;
}

/// Runs the direct baseline on `rows` and returns seconds per call.
double run_direct(benchmark::State& state, const std::vector<std::vector<double>>& rows, long long max_factor) {
  double seconds = 0.0;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    for (const std::vector<double>& y : rows) {
      const AllanCurve a = allan_deviation_direct(y, kFs_Hz, max_factor);
      benchmark::DoNotOptimize(a.adev.data());
    }
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  return seconds / static_cast<double>(state.iterations());
}

/// Runs the fast one on `X` and sets speedup_vs_direct from `direct_seconds` (if measured).
void run_fast(benchmark::State& state, const Eigen::Ref<const Eigen::MatrixXd>& X, long long max_factor,
              double direct_seconds) {
  double seconds = 0.0;
  for (auto _ : state) {
    const auto t0 = std::chrono::steady_clock::now();
    const std::vector<AllanCurve> curves = allan_deviation(X, kFs_Hz, max_factor);
    benchmark::DoNotOptimize(curves.data());
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  if (direct_seconds > 0.0) {
    state.counters["speedup_vs_direct"] = direct_seconds / (seconds / static_cast<double>(state.iterations()));
  }
}

double g_direct_same_tau_s = 0.0;
double g_direct_all_tau_s = 0.0;

void BM_AllanOctaveFast(benchmark::State& state) {
  const Eigen::MatrixXd& X = capture();
  for (auto _ : state) {
    const std::vector<AllanCurve> curves = allan_deviation(X, kFs_Hz);
    benchmark::DoNotOptimize(curves.data());
  }
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) * terms_of(0));
  state.counters["tau"] = static_cast<double>(allan_octave_factors(kSamples).size());
}
BENCHMARK(BM_AllanOctaveFast)->Name("BM_AllanOctave/fast")->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3.0);

void BM_AllanSameTauDirect(benchmark::State& state) {
  const std::vector<std::vector<double>> rows = rows_of(kSamples);
  g_direct_same_tau_s = run_direct(state, rows, kSameTauMaxFactor);
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) * terms_of(kSameTauMaxFactor));
}
BENCHMARK(BM_AllanSameTauDirect)->Name("BM_AllanSameTau/direct")->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(2);

void BM_AllanSameTauFast(benchmark::State& state) {
  run_fast(state, capture(), kSameTauMaxFactor, g_direct_same_tau_s);
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) * terms_of(kSameTauMaxFactor));
}
BENCHMARK(BM_AllanSameTauFast)->Name("BM_AllanSameTau/fast")->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(2.0);

void BM_AllanAllTauDirect(benchmark::State& state) {
  const std::vector<std::vector<double>> rows = rows_of(kSubsetSamples);
  g_direct_all_tau_s = run_direct(state, rows, 0);
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) * terms_of(0, kSubsetSamples));
}
BENCHMARK(BM_AllanAllTauDirect)->Name("BM_AllanAllTau/direct")->Unit(benchmark::kMillisecond)->UseRealTime()->Iterations(1);

void BM_AllanAllTauFast(benchmark::State& state) {
  run_fast(state, capture().leftCols(kSubsetSamples), 0, g_direct_all_tau_s);
  state.SetItemsProcessed(static_cast<std::int64_t>(state.iterations()) * terms_of(0, kSubsetSamples));
}
BENCHMARK(BM_AllanAllTauFast)->Name("BM_AllanAllTau/fast")->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace
}  // namespace redlab::estimators

BENCHMARK_MAIN();
