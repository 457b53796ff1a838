// Per-sample cost of FaultDetector::update() for the 6-channel cone and the 8-channel
// half-octahedron, against a naive baseline that rebuilds the whitened parity matrix from a
// Cholesky factorisation and a full SVD of dynamic-size Eigen::MatrixXd at every sample (what
// update() avoids by building the parity space once per mask).
//   BM_FdiUpdate         fault-free readings: the common path (projection, χ², CUSUMs)
//   BM_FdiUpdateInAlarm  a persistent fault the detector may not isolate (margin set to +inf),
//                        so the isolation search over all onset windows runs every sample: the
//                        worst case
//   BM_NaiveParity       the baseline: parity vector and χ² test only
// Target: ≤ 1 µs per sample for update().

#include <limits>
#include <random>
#include <vector>

#include <benchmark/benchmark.h>

#include "redlab/estimators/fdi.hpp"
#include "redlab/estimators/stats.hpp"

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

/// Noisy readings of a fixed specific force; `fault_mps2` added to channel 0 (m/s²).
std::vector<VecN> readings(const Block& block, const MatNN& R, double fault_mps2) {
  std::mt19937_64 rng(0x5eedfd1);
  std::normal_distribution<double> normal(0.0, 1.0);
  const Eigen::LLT<MatNN> llt(R);
  const MatNN L = llt.matrixL();
  const Vec3 f_inB(0.4, -0.9, 9.7);
  std::vector<VecN> out(kSampleRing);
  for (VecN& y : out) {
    VecN z(block.channel_count());
    for (int i = 0; i < z.size(); ++i) {
      z(i) = normal(rng);
    }
    y = block.N() * f_inB + L * z;
    y(0) += fault_mps2;
  }
  return out;
}

void BM_FdiUpdate(benchmark::State& state) {
  const Block block = make_preset(preset_of(state.range(0)));
  const MatNN R = bench_R(block.channel_count());
  FaultDetector det(block, R);
  const std::vector<VecN> ys = readings(block, R, 0.0);
  std::size_t k = 0;
  for (auto _ : state) {
    FdiResult r = det.update(ys[k]);
    benchmark::DoNotOptimize(r);
    k = (k + 1) % ys.size();
  }
  state.SetItemsProcessed(state.iterations());
}

void BM_FdiUpdateInAlarm(benchmark::State& state) {
  const Block block = make_preset(preset_of(state.range(0)));
  const MatNN R = bench_R(block.channel_count());
  FdiOptions opt;
  opt.isolation_margin = std::numeric_limits<double>::max();
  FaultDetector det(block, R, opt);
  const std::vector<VecN> ys = readings(block, R, 20.0 * kNoiseSd_mps2);
  std::size_t k = 0;
  for (auto _ : state) {
    FdiResult r = det.update(ys[k]);
    benchmark::DoNotOptimize(r);
    k = (k + 1) % ys.size();
  }
  state.counters["in_alarm"] = det.state() == FdiState::kConfirmed ? 1.0 : 0.0;
  state.SetItemsProcessed(state.iterations());
}

void BM_NaiveParity(benchmark::State& state) {
  const Block block = make_preset(preset_of(state.range(0)));
  const int n = block.channel_count();
  const Eigen::MatrixXd R = bench_R(n);
  const Eigen::MatrixXd N = block.N();
  const double threshold = stats::chi2_threshold(1e-3, n - 3);
  std::vector<Eigen::VectorXd> ys;
  for (const VecN& y : readings(block, bench_R(n), 0.0)) {
    ys.emplace_back(y);
  }
  std::size_t k = 0;
  for (auto _ : state) {
    const Eigen::LLT<Eigen::MatrixXd> llt(R);
    const Eigen::MatrixXd N_white = llt.matrixL().solve(N);
    const Eigen::JacobiSVD<Eigen::MatrixXd> svd(N_white, Eigen::ComputeFullU);
    const Eigen::MatrixXd V = svd.matrixU().rightCols(n - 3).transpose();
    const Eigen::VectorXd p = V * llt.matrixL().solve(ys[k]);
    const bool alarm = p.squaredNorm() > threshold;
    benchmark::DoNotOptimize(alarm);
    k = (k + 1) % ys.size();
  }
  state.SetItemsProcessed(state.iterations());
}

BENCHMARK(BM_FdiUpdate)->Arg(6)->Arg(8);
BENCHMARK(BM_FdiUpdateInAlarm)->Arg(6)->Arg(8);
BENCHMARK(BM_NaiveParity)->Arg(6)->Arg(8);

}  // namespace
}  // namespace redlab::estimators

BENCHMARK_MAIN();
