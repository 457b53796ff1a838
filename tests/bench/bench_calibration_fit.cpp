// Cost of the table calibration fit (calibration.hpp) for a 24-position plan on the 8 channels
// of the half-octahedron, against a baseline in the same run: a plain Eigen least-squares solve
// of the same 8 channels' [f, 1] design (one Householder QR of the 24×4 design, 8 right-hand
// sides), with no uncertainties, outliers, χ² or reparametrisation. The ratio of the two is the
// price of the honest uncertainties.
//   BM_CalibrationFit           fit_calibration, linear model (4 parameters per channel)
//   BM_CalibrationFitQuadratic  the same with q (Gauss–Newton, 5 parameters per channel)
//   BM_PlainLeastSquares        the baseline
//   BM_OptimalPlan              optimal_plan: 24 of the 325 attitudes of a 15° roll/pitch grid
// Target (issue 9 §5): report the fit's time and the ratio.

#include <cmath>
#include <vector>

#include <Eigen/QR>
#include <benchmark/benchmark.h>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/random.hpp"

namespace redlab::estimators {
namespace {

constexpr double kScale_counts_per_mps2 = 1044.0;
constexpr int kSamplesEach = 1000;
constexpr double kSampleRate_Hz = 100.0;
constexpr double kSecondsEach = 10.0;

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

/// Position means of a unit at nominal axes with small biases, a little quadratic and noise of
/// the mean's size (counts).
std::vector<PositionMean> bench_positions(const Block& block, const NoiseModel& noise) {
  SimRng rng(0xbe9c);
  std::vector<PositionMean> out;
  for (const Vec3& f : tumble_plan_f_inB(24)) {
    PositionMean p;
    p.f_inB = f;
    p.samples = kSamplesEach;
    p.mean.resize(block.channel_count());
    for (int c = 0; c < block.channel_count(); ++c) {
      const double s = block.axis_inB(c).dot(f);
      const double sd = std::sqrt(noise.R(c, c) * noise.c(c) / kSamplesEach);
      p.mean(c) = kScale_counts_per_mps2 * s + 0.05 * s * s + 100.0 * (c - 3) + sd * rng.normal();
    }
    out.push_back(p);
  }
  return out;
}

void BM_CalibrationFit(benchmark::State& state) {
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = bench_noise(block.channel_count());
  const std::vector<PositionMean> positions = bench_positions(block, noise);
  CalibrationFitOptions options;
  options.quadratic = state.range(0) != 0;
  for (auto _ : state) {
    CalibrationFit fit = fit_calibration(block, positions, noise, options);
    benchmark::DoNotOptimize(fit.chi2);
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_CalibrationFit)->ArgName("quadratic")->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

void BM_PlainLeastSquares(benchmark::State& state) {
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = bench_noise(block.channel_count());
  const std::vector<PositionMean> positions = bench_positions(block, noise);
  const auto J = static_cast<Eigen::Index>(positions.size());
  const int n = block.channel_count();
  for (auto _ : state) {
    Eigen::MatrixXd A(J, 4);
    Eigen::MatrixXd Y(J, n);
    for (Eigen::Index j = 0; j < J; ++j) {
      A.row(j) << positions[static_cast<std::size_t>(j)].f_inB.transpose(), 1.0;
      Y.row(j) = positions[static_cast<std::size_t>(j)].mean.transpose();
    }
    Eigen::MatrixXd theta = A.householderQr().solve(Y);
    benchmark::DoNotOptimize(theta.data());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_PlainLeastSquares)->Unit(benchmark::kMicrosecond);

void BM_OptimalPlan(benchmark::State& state) {
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = bench_noise(block.channel_count());
  std::vector<Vec3> candidates;
  for (int roll = -180; roll <= 180; roll += 15) {
    for (int pitch = -90; pitch <= 90; pitch += 15) {
      const Mat3 R_BtoW = (Eigen::AngleAxisd(roll * kDegToRad, Vec3::UnitX()) *
                           Eigen::AngleAxisd(pitch * kDegToRad, Vec3::UnitY()))
                              .toRotationMatrix();
      candidates.push_back(R_BtoW.transpose() * (kGravity * Vec3::UnitZ()));
    }
  }
  const VecN scales = VecN::Constant(block.channel_count(), kScale_counts_per_mps2);
  for (auto _ : state) {
    OptimalPlan plan = optimal_plan(block, candidates, 24, kSecondsEach, noise, scales);
    benchmark::DoNotOptimize(plan.chosen.data());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(BM_OptimalPlan)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace redlab::estimators

BENCHMARK_MAIN();
