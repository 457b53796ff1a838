// Cost of the table-free calibration (table_free_calibration.hpp): a fit of 50 still intervals on
// the 8 channels of the half-octahedron, against baselines measured in the same run on the same
// means.
//   BM_TableFreeFit            fit_table_free from the nominal guess: the joint Levenberg–Marquardt
//                              over 29 channel parameters and 100 direction parameters, with the
//                              covariance, residuals and outliers
//   BM_TableFreeFitLinearGuess the same from the data-only (ellipsoid) initial guess
//   BM_KnownDirectionsSolve    the baseline: the same 8 channels' weighted least squares with the
//                              specific forces known (one Householder QR of the 50×4 design, 8
//                              right-hand sides), no uncertainties: the price of not knowing them
//                              is the ratio of the two
//   BM_TableFit                fit_calibration on the same means with the forces known (the
//                              table fit with its uncertainties), for scale
//   BM_DetectStillIntervals    the detector on a 10-minute, 8-channel recording at 100 Hz
// Target (issue 9 §5): report the table-free fit's time and the ratio.

#include <cmath>
#include <vector>

#include <Eigen/QR>
#include <benchmark/benchmark.h>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/random.hpp"
#include "redlab/estimators/table_free_calibration.hpp"

namespace redlab::estimators {
namespace {

constexpr double kScale_counts_per_mps2 = 1044.0;
constexpr int kIntervals = 50;
constexpr int kSamplesEach = 200;  // 2 s at 100 Hz
constexpr double kSampleRate_Hz = 100.0;

NoiseModel bench_noise(int n) {
  NoiseModel noise;
  noise.R.resize(n, n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) {
      const double sd_i = 9.0 + 0.7 * i;
      const double sd_j = 9.0 + 0.7 * j;
      noise.R(i, j) = sd_i * sd_j * (i == j ? 1.0 : 0.1);
    }
  }
  noise.c = VecN::Constant(n, 3.0);
  noise.sample_rate_Hz = kSampleRate_Hz;
  return noise;
}

struct BenchData {
  Block block = make_preset("n4-octa");
  NoiseModel noise = bench_noise(8);
  std::vector<Vec3> f;
  std::vector<StillInterval> intervals;
};

/// 50 random still orientations of a unit with 2 % scale errors, 0.5° tilts and biases of ~100
/// counts, means with noise of their own size (counts).
/// Three normal draws in x, y, z order (sequenced: argument evaluation order is unspecified).
Vec3 normal3(SimRng& rng) {
  Vec3 v;
  for (int k = 0; k < 3; ++k) {
    v(k) = rng.normal();
  }
  return v;
}

const BenchData& bench_data() {
  static const BenchData data = [] {
    BenchData d;
    SimRng rng(0x7ab1e);
    const int n = d.block.channel_count();
    MatN3 A(n, 3);
    VecN b(n);
    for (int i = 0; i < n; ++i) {
      const Vec3 tilt = normal3(rng);
      A.row(i) = kScale_counts_per_mps2 * (1.0 + 0.02 * rng.normal()) *
                 (d.block.axis_inB(i) + 0.5 * kDegToRad * tilt).normalized().transpose();
      b(i) = 100.0 * rng.normal();
    }
    const Eigen::LLT<MatNN> llt(d.noise.R);
    const MatNN L = llt.matrixL();
    for (int j = 0; j < kIntervals; ++j) {
      const Vec3 u = normal3(rng).normalized();
      d.f.push_back(kGravity * u);
      VecN z(n);
      for (int i = 0; i < n; ++i) {
        z(i) = rng.normal();
      }
      StillInterval s;
      s.begin = j * kSamplesEach;
      s.end = s.begin + kSamplesEach;
      s.mean = A * d.f.back() + b + std::sqrt(3.0 / kSamplesEach) * (L * z);
      d.intervals.push_back(s);
    }
    return d;
  }();
  return data;
}

void BM_TableFreeFit(benchmark::State& state) {
  const BenchData& d = bench_data();
  TableFreeOptions options;
  options.nominal_scale_counts_per_mps2 = VecN::Constant(8, kScale_counts_per_mps2);
  options.nominal_bias_counts = VecN::Zero(8);
  int iterations = 0;
  for (auto _ : state) {
    TableFreeFit fit = fit_table_free(d.block, d.intervals, d.noise, options);
    iterations = fit.iterations;
    benchmark::DoNotOptimize(fit.calibration.chi2);
  }
  state.counters["lm_steps"] = iterations;
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_TableFreeFit)->Unit(benchmark::kMicrosecond);

void BM_TableFreeFitLinearGuess(benchmark::State& state) {
  const BenchData& d = bench_data();
  int iterations = 0;
  for (auto _ : state) {
    TableFreeFit fit = fit_table_free(d.block, d.intervals, d.noise);
    iterations = fit.iterations;
    benchmark::DoNotOptimize(fit.calibration.chi2);
  }
  state.counters["lm_steps"] = iterations;
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_TableFreeFitLinearGuess)->Unit(benchmark::kMicrosecond);

void BM_KnownDirectionsSolve(benchmark::State& state) {
  const BenchData& d = bench_data();
  const int n = d.block.channel_count();
  for (auto _ : state) {
    Eigen::MatrixXd A(kIntervals, 4);
    Eigen::MatrixXd Y(kIntervals, n);
    for (int j = 0; j < kIntervals; ++j) {
      A.row(j) << d.f[static_cast<std::size_t>(j)].transpose(), 1.0;
      Y.row(j) = d.intervals[static_cast<std::size_t>(j)].mean.transpose();
    }
    Eigen::MatrixXd theta = A.householderQr().solve(Y);
    benchmark::DoNotOptimize(theta.data());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_KnownDirectionsSolve)->Unit(benchmark::kMicrosecond);

void BM_TableFit(benchmark::State& state) {
  const BenchData& d = bench_data();
  std::vector<PositionMean> positions;
  for (int j = 0; j < kIntervals; ++j) {
    PositionMean p;
    p.f_inB = d.f[static_cast<std::size_t>(j)];
    p.mean = d.intervals[static_cast<std::size_t>(j)].mean;
    p.samples = kSamplesEach;
    positions.push_back(p);
  }
  for (auto _ : state) {
    CalibrationFit fit = fit_calibration(d.block, positions, d.noise);
    benchmark::DoNotOptimize(fit.chi2);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_TableFit)->Unit(benchmark::kMicrosecond);

void BM_DetectStillIntervals(benchmark::State& state) {
  // 10 minutes at 100 Hz: 6 s still, 2 s of turning, repeated.
  const auto samples = static_cast<Eigen::Index>(600.0 * kSampleRate_Hz);
  Eigen::MatrixXd x(8, samples);
  SimRng rng(0xde7ec7);
  const Block block = make_preset("n4-octa");
  Vec3 u_from = Vec3::UnitZ();
  Vec3 u_to = normal3(rng).normalized();
  for (Eigen::Index t = 0; t < samples; ++t) {
    const Eigen::Index phase = t % 800;
    if (phase == 0) {
      u_from = u_to;
      u_to = normal3(rng).normalized();
    }
    const double s = phase < 600 ? 0.0 : static_cast<double>(phase - 600) / 200.0;
    const Vec3 f = kGravity * ((1.0 - s) * u_from + s * u_to).normalized();
    for (int i = 0; i < 8; ++i) {
      x(i, t) = kScale_counts_per_mps2 * block.axis_inB(i).dot(f) + 10.0 * rng.normal();
    }
  }
  std::size_t found = 0;
  for (auto _ : state) {
    StillDetection det = detect_still_intervals(x, kSampleRate_Hz);
    found = det.intervals.size();
    benchmark::DoNotOptimize(det.intervals.data());
  }
  state.counters["intervals"] = static_cast<double>(found);
  state.SetItemsProcessed(state.iterations() * samples);
}
BENCHMARK(BM_DetectStillIntervals)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace redlab::estimators

BENCHMARK_MAIN();
