#pragma once
// The simulated unit of the table-calibration tests (test_calibration.cpp,
// test_table_offsets.cpp): true scales, biases, tilts and AR(1)-correlated noise of an 8-channel
// block, the position means it gives, and running moments. See test_calibration.cpp's header for
// the unit's figures and why the tolerances built on it hold.

#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Cholesky>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/random.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators::calibration_sim {

inline constexpr double kNominalScale = 1044.0;  // counts per m/s²
inline constexpr double kScaleSpread = 0.03;     // relative, 1σ
inline constexpr double kBiasSd_counts = 250.0;
inline constexpr double kTiltSd_rad = 1.0 * kDegToRad;
inline constexpr double kQuadraticSd = 0.1;      // counts per (m/s²)²: ~10 counts at 1 g (0.1 % of 1 g)
inline constexpr double kSampleRate_Hz = 100.0;
inline constexpr double kSecondsEach = 10.0;
inline constexpr int kSamplesEach = 1000;        // kSecondsEach · kSampleRate_Hz
inline constexpr double kSameSensorCorrelation = 0.3;
inline constexpr double kOtherCorrelation = 0.1;

inline const char* const kKindNames[] = {"scale", "bias", "tilt u", "tilt w", "quadratic"};

/// The true parameters and noise of one simulated unit.
struct TrueUnit {
  std::vector<double> k, b, q, tu, tw;  // counts/(m/s²), counts, counts/(m/s²)², rad, rad
  std::vector<Vec3> n;                  // true unit axes
  MatNN R;                              // single-sample covariance (counts²)
  std::vector<double> rho;              // AR(1) coefficient per channel
  NoiseModel noise;                     // what the fit is told (R, c = (1+ρ)/(1−ρ), rate)

  double truth(int c, int kind) const {
    const auto i = static_cast<std::size_t>(c);
    switch (kind) {
      case kScale: return k[i];
      case kBias: return b[i];
      case kTiltU: return tu[i];
      case kTiltW: return tw[i];
      default: return q[i];
    }
  }
  double output(int c, const Vec3& f) const {
    const auto i = static_cast<std::size_t>(c);
    const double s = n[i].dot(f);
    return k[i] * s + q[i] * s * s + b[i];
  }
  VecN scales() const {
    VecN s(static_cast<Eigen::Index>(k.size()));
    for (std::size_t i = 0; i < k.size(); ++i) {
      s(static_cast<Eigen::Index>(i)) = k[i];
    }
    return s;
  }
};

inline MatNN unit_covariance(const Block& block) {
  const int n = block.channel_count();
  MatNN R(n, n);
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) {
      const double sd_i = 9.0 + 0.7 * i;
      const double sd_j = 9.0 + 0.7 * j;
      const double corr =
          i == j ? 1.0 : (block.sensor_of(i) == block.sensor_of(j) ? kSameSensorCorrelation : kOtherCorrelation);
      R(i, j) = sd_i * sd_j * corr;
    }
  }
  return R;
}

inline TrueUnit make_unit(const Block& block, std::uint64_t seed, bool with_quadratic) {
  SimRng rng(derive_seed(seed, 1));
  const int n = block.channel_count();
  TrueUnit u;
  for (int c = 0; c < n; ++c) {
    const Vec3& n0 = block.axis_inB(c);
    const auto [bu, bw] = tilt_basis(n0);
    u.k.push_back(kNominalScale * (1.0 + kScaleSpread * rng.normal()));
    u.b.push_back(kBiasSd_counts * rng.normal());
    u.q.push_back(with_quadratic ? kQuadraticSd * rng.normal() : 0.0);
    u.tu.push_back(kTiltSd_rad * rng.normal());
    u.tw.push_back(kTiltSd_rad * rng.normal());
    u.n.push_back((n0 + u.tu.back() * bu + u.tw.back() * bw).normalized());
    u.rho.push_back(0.4 + 0.2 * c / (n - 1));
  }
  u.R = unit_covariance(block);
  u.noise.R = u.R;
  u.noise.c.resize(n);
  for (int c = 0; c < n; ++c) {
    const double r = u.rho[static_cast<std::size_t>(c)];
    u.noise.c(c) = (1.0 + r) / (1.0 - r);
  }
  u.noise.sample_rate_Hz = kSampleRate_Hz;
  return u;
}

/// Exact variance factor of the mean of N samples of a stationary AR(1) with coefficient ρ:
/// N·Var(mean)/Var(sample) = (1+ρ)/(1−ρ) − 2ρ(1−ρᴺ)/(N(1−ρ)²).
inline double ar1_mean_factor(double rho, int N) {
  return (1.0 + rho) / (1.0 - rho) - 2.0 * rho * (1.0 - std::pow(rho, N)) / (N * (1.0 - rho) * (1.0 - rho));
}

/// Means at the positions `f`. `real_samples`: N AR(1) samples per channel with innovations of
/// covariance (1 − ρ²)·R (stationary start), averaged. Otherwise one draw from the mean's
/// distribution: exact per-channel variance R_ii·c_i(N)/N, channel correlation that of R.
inline std::vector<PositionMean> simulate(const TrueUnit& u, const std::vector<Vec3>& f, SimRng& rng, bool real_samples,
                                   const std::vector<Vec3>* true_f = nullptr) {
  const int n = static_cast<int>(u.k.size());
  const Eigen::LLT<MatNN> llt_R(u.R);
  const MatNN L_R = llt_R.matrixL();
  VecN sd(n);
  for (int c = 0; c < n; ++c) {
    sd(c) = std::sqrt(u.R(c, c));
  }
  const MatNN P = u.R.cwiseQuotient(sd * sd.transpose());
  const Eigen::LLT<MatNN> llt_P(P);
  const MatNN L_P = llt_P.matrixL();
  std::vector<PositionMean> out;
  for (std::size_t j = 0; j < f.size(); ++j) {
    PositionMean pos;
    pos.f_inB = f[j];
    pos.samples = kSamplesEach;
    pos.label = "position " + std::to_string(j + 1);
    pos.mean.resize(n);
    VecN noise_mean = VecN::Zero(n);
    VecN z(n);
    if (real_samples) {
      for (int c = 0; c < n; ++c) {
        z(c) = rng.normal();
      }
      VecN e = L_R * z;
      VecN sum = e;
      for (int t = 1; t < kSamplesEach; ++t) {
        for (int c = 0; c < n; ++c) {
          z(c) = rng.normal();
        }
        const VecN xi = L_R * z;
        for (int c = 0; c < n; ++c) {
          const double r = u.rho[static_cast<std::size_t>(c)];
          e(c) = r * e(c) + std::sqrt(1.0 - r * r) * xi(c);
        }
        sum += e;
      }
      noise_mean = sum / kSamplesEach;
    } else {
      for (int c = 0; c < n; ++c) {
        z(c) = rng.normal();
      }
      noise_mean = L_P * z;
      for (int c = 0; c < n; ++c) {
        noise_mean(c) *=
            std::sqrt(u.R(c, c) * ar1_mean_factor(u.rho[static_cast<std::size_t>(c)], kSamplesEach) / kSamplesEach);
      }
    }
    const Vec3& f_true = true_f != nullptr ? (*true_f)[j] : f[j];
    for (int c = 0; c < n; ++c) {
      pos.mean(c) = u.output(c, f_true) + noise_mean(c);
    }
    out.push_back(pos);
  }
  return out;
}

inline double estimate(const ChannelFit& ch, int kind) {
  switch (kind) {
    case kScale: return ch.scale_counts_per_mps2;
    case kBias: return ch.bias_counts;
    case kTiltU: return ch.tilt_u_rad;
    case kTiltW: return ch.tilt_w_rad;
    default: return ch.quadratic_counts_per_mps2_2;
  }
}

struct Moments {
  double sum{0.0}, sum2{0.0};
  int count{0};
  void add(double x) {
    sum += x;
    sum2 += x * x;
    ++count;
  }
  double mean() const { return sum / count; }
  double sd() const { return std::sqrt(sum2 / count - mean() * mean()); }
  double rms() const { return std::sqrt(sum2 / count); }
};

}  // namespace redlab::estimators::calibration_sim
