// Per-sample cost of the estimators' update(), for the 6-channel cone and the 8-channel
// half-octahedron, against a naive baseline that rebuilds the least-squares pseudo-inverse with
// dynamic-size Eigen::MatrixXd at every sample (what update() avoids by precomputing at
// set_mask()). Each benchmark cycles through pre-generated noisy readings.
// Targets: least squares, maximum likelihood and Bayesian ≤ 200 ns/sample; Kalman ≤ 1 µs.

#include <memory>
#include <random>
#include <vector>

#include <benchmark/benchmark.h>

#include "redlab/estimators/bayesian.hpp"
#include "redlab/estimators/kalman.hpp"
#include "redlab/estimators/least_squares.hpp"
#include "redlab/estimators/no_redundancy.hpp"

namespace redlab::estimators {
namespace {

constexpr int kSampleRing = 256;
/// Channel noise sd of the simulated readings (m/s²).
constexpr double kNoiseSd_mps2 = 0.01;

const char* preset_of(std::int64_t channels) { return channels == 6 ? "n6-cone" : "n4-octa"; }

/// Unequal, mildly correlated channel noise covariance ((m/s²)²).
MatNN bench_R(int n) {
  MatNN R(n, n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) {
      const double sd_i = kNoiseSd_mps2 * (1.0 + 0.2 * i);
      const double sd_j = kNoiseSd_mps2 * (1.0 + 0.2 * j);
      R(i, j) = sd_i * sd_j * (i == j ? 1.0 : 0.2);
    }
  }
  return R;
}

std::vector<Measurement> readings(const Block& block) {
  std::mt19937_64 rng(0x5eedbe7c);
  std::normal_distribution<double> noise(0.0, kNoiseSd_mps2);
  const Vec3 f_inB(0.4, -0.9, 9.7);
  std::vector<Measurement> out(kSampleRing);
  for (Measurement& m : out) {
    m.y = block.N() * f_inB;
    for (int i = 0; i < m.y.size(); ++i) {
      m.y(i) += noise(rng);
    }
    m.mask = block.all_channels();
  }
  return out;
}

template <typename Make>
void run_estimator(benchmark::State& state, Make make) {
  const Block block = make_preset(preset_of(state.range(0)));
  const ChannelNoise noise = ChannelNoise::correlated(bench_R(block.channel_count()));
  std::unique_ptr<Estimator> e = make(block, noise);
  const std::vector<Measurement> samples = readings(block);
  Estimate out;
  std::size_t k = 0;
  for (auto _ : state) {
    const Status s = e->update(samples[k], 0.01, out);
    benchmark::DoNotOptimize(s);
    benchmark::DoNotOptimize(out);
    k = (k + 1) % samples.size();
  }
  state.SetItemsProcessed(state.iterations());
}

void BM_NoRedundancy(benchmark::State& state) {
  run_estimator(state, [](const Block& b, const ChannelNoise& n) {
    return std::make_unique<NoRedundancy>(b, n);
  });
}
void BM_LeastSquares(benchmark::State& state) {
  run_estimator(state, [](const Block& b, const ChannelNoise& n) {
    return std::make_unique<LeastSquares>(b, n);
  });
}
void BM_MaxLikelihood(benchmark::State& state) {
  run_estimator(state, [](const Block& b, const ChannelNoise& n) {
    return std::make_unique<MaxLikelihood>(b, n);
  });
}
void BM_Bayesian(benchmark::State& state) {
  run_estimator(state, [](const Block& b, const ChannelNoise& n) {
    return std::make_unique<Bayesian>(b, n);
  });
}
void BM_Kalman(benchmark::State& state) {
  run_estimator(state, [](const Block& b, const ChannelNoise& n) {
    return std::make_unique<Kalman>(b, n);
  });
}
void BM_KalmanWithClosure(benchmark::State& state) {
  run_estimator(state, [](const Block& b, const ChannelNoise& n) {
    KalmanOptions opts;
    opts.input_closure = true;
    return std::make_unique<Kalman>(b, n, opts);
  });
}

/// Naive baseline: per sample, gather the working rows into MatrixXd and form
/// (NᵀN)⁻¹Nᵀ with an explicit inverse, then apply it (heap allocation every sample).
void BM_NaivePseudoInverse(benchmark::State& state) {
  const Block block = make_preset(preset_of(state.range(0)));
  const MatN3 N = block.N();
  const std::vector<Measurement> samples = readings(block);
  std::size_t k = 0;
  for (auto _ : state) {
    const Measurement& m = samples[k];
    const int n = static_cast<int>(N.rows());
    int rows = 0;
    for (int i = 0; i < n; ++i) {
      rows += m.mask.test(i) ? 1 : 0;
    }
    Eigen::MatrixXd N_w(rows, 3);
    Eigen::VectorXd y_w(rows);
    for (int i = 0, r = 0; i < n; ++i) {
      if (m.mask.test(i)) {
        N_w.row(r) = N.row(i);
        y_w(r) = m.y(i);
        ++r;
      }
    }
    const Eigen::MatrixXd pinv = (N_w.transpose() * N_w).inverse() * N_w.transpose();
    Eigen::VectorXd f = pinv * y_w;
    benchmark::DoNotOptimize(f.data());
    k = (k + 1) % samples.size();
  }
  state.SetItemsProcessed(state.iterations());
}

/// Second baseline: per sample, a complete orthogonal decomposition of the dynamic N_w.
void BM_NaiveOrthogonalDecomposition(benchmark::State& state) {
  const Block block = make_preset(preset_of(state.range(0)));
  const Eigen::MatrixXd N = block.N();
  const std::vector<Measurement> samples = readings(block);
  std::size_t k = 0;
  for (auto _ : state) {
    const Eigen::VectorXd y = samples[k].y;
    Eigen::VectorXd f = N.completeOrthogonalDecomposition().solve(y);
    benchmark::DoNotOptimize(f.data());
    k = (k + 1) % samples.size();
  }
  state.SetItemsProcessed(state.iterations());
}

BENCHMARK(BM_NaivePseudoInverse)->Arg(6)->Arg(8);
BENCHMARK(BM_NaiveOrthogonalDecomposition)->Arg(6)->Arg(8);
BENCHMARK(BM_NoRedundancy)->Arg(6)->Arg(8);
BENCHMARK(BM_LeastSquares)->Arg(6)->Arg(8);
BENCHMARK(BM_MaxLikelihood)->Arg(6)->Arg(8);
BENCHMARK(BM_Bayesian)->Arg(6)->Arg(8);
BENCHMARK(BM_Kalman)->Arg(6)->Arg(8);
BENCHMARK(BM_KalmanWithClosure)->Arg(6)->Arg(8);

}  // namespace
}  // namespace redlab::estimators

BENCHMARK_MAIN();
