// The least-squares estimate of a known specific force from simulated readings of the n4-octa
// block, with the library installed, as another project would use it. Exits 0 when the mean
// error is within 4 standard errors of zero on every axis and the reported covariance matches
// the scatter (ratio within 0.8…1.25 for 4000 samples: the variance estimate's relative standard
// deviation is sqrt(2/4000) = 2.2 %, so these bounds are about ±10 of them).
#include <cmath>
#include <cstdio>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/least_squares.hpp"
#include "redlab/estimators/linear_estimation.hpp"
#include "redlab/estimators/random.hpp"

int main() {
  using namespace redlab;
  using namespace redlab::estimators;
  const Block block = make_preset("n4-octa");
  const int n = block.channel_count();
  const double sigma_mps2 = 0.01;
  LeastSquares ls(block, ChannelNoise::white(n, sigma_mps2 * sigma_mps2));
  if (ls.set_mask(block.all_channels()) != Status::kOk) return 1;

  const Vec3 f_true_inB(0.5, -1.0, 9.7);
  const MatN3 N = block.N();
  SimRng rng(42);
  constexpr int kSamples = 4000;
  Vec3 sum = Vec3::Zero();
  Vec3 sum_sq = Vec3::Zero();
  Measurement m{VecN(n), block.all_channels()};
  Estimate e;
  for (int k = 0; k < kSamples; ++k) {
    m.y = N * f_true_inB;
    for (int i = 0; i < n; ++i) m.y(i) += sigma_mps2 * rng.normal();
    if (ls.update(m, 0.01, e) != Status::kOk) return 1;
    const Vec3 err = e.f_inB - f_true_inB;
    sum += err;
    sum_sq += err.cwiseProduct(err);
  }
  bool ok = true;
  for (int a = 0; a < 3; ++a) {
    const double mean = sum(a) / kSamples;
    const double var = sum_sq(a) / kSamples - mean * mean;
    const double reported = e.P_inB(a, a);
    const double z = mean / std::sqrt(reported / kSamples);
    std::printf("axis %d: mean error %+.2e m/s^2 (z %+.2f), variance %.3e reported %.3e\n", a, mean, z,
                var, reported);
    ok = ok && std::abs(z) < 4.0 && var / reported > 0.8 && var / reported < 1.25;
  }
  std::printf("%s\n", ok ? "RedLab::estimators: least squares agrees with the truth" : "FAILED");
  return ok ? 0 : 1;
}
