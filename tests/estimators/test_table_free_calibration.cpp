// Table-free calibration (table_free_calibration.hpp): the model's Jacobians against central
// differences, the gauge, exact recovery from noise-free data, the fit against seeded simulations
// of n4-octa (8 channels) and a plain triad with random still orientations and AR(1) noise
// (error/SE statistics, efficiency against a Cramér–Rao bound computed here independently of the
// library), imu_tk's parametrisation, the refusals, and the still-interval detector on a
// synthesised continuous recording with moving segments, followed by the noise estimate
// (noise.hpp) and the fit on the intervals it found, as `redlab calibrate --table-free` chains them.
//
// The simulated unit: 1000 mV/g into a 16-bit ADC over ±3.2 V, 1044 counts per m/s², with a 3 %
// spread; biases of ~250 counts; tilts of 1° per direction; single-sample noise 9–14 counts
// (≈ 1 mg); 40 still orientations drawn uniformly on the sphere, 2 s each at 100 Hz (N = 200).
// Noise, chosen so that the fit's noise model Cov(mean) = D·R·D/N is exact (then the efficiency
// test measures the estimator, not a misspecified weight):
//   n4-octa: AR(1) with φ from 0.3 to 0.7 per channel, independent channels, so
//            c = (1+φ)/(1−φ) runs from 1.9 to 5.7 and ignoring c would misweight channels;
//   triad:   common φ = 0.6 (c ≈ 4) with innovations correlated 0.3 between channels.
// c is given for N = 200 exactly: c(N) = (1+φ)/(1−φ) − 2φ(1−φᴺ)/(N(1−φ)²).
//
// Truth in the gauge. The fit reports axes in its gauge frame (channel 0 along its nominal axis,
// channel 1 in the plane of the nominal axes 0 and 1). The simulated truth is in the block's
// frame, so before comparing, the truth's scaled axes a_i and specific forces f_j are turned by
// the proper rotation Q that takes (a_0, a_1) into that position (truth_in_gauge() below, written
// here without the library). Scales and biases do not change; tilts do.
//
// Tolerances of the error/SE statistics (z = (estimate − truth)/SE, pooled over the free
// parameters of a kind, 200 seeds): the z of one seed's channels correlate through the shared
// directions (the scales of all channels move together with the estimated |f|), so count each
// seed as one independent value in the worst case: SE(mean) = 1/√200 = 0.071 and
// SE(SD) = 1/√(2·200) = 0.05, so ±0.15 and ±0.12 are 2.1σ and 2.4σ even then, and several times
// that for the weakly correlated kinds (8 channels: SE(mean) ≈ 0.025). The efficiency ratio
// (RMS over seeds of error/CRB, bias included) has the SE of the SD: ±0.10 is ≥ 2σ worst case.
// The CRB is the gauge-constrained bound (Stoica & Ng 1998): full parametrisation (a_i, b_i,
// two tangent coordinates per direction), its Fisher information from a numerical Jacobian,
// restricted to the null space of the 3 gauge constraints' Jacobian, mapped to (k, b, tilts).

#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Geometry>
#include <Eigen/LU>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/noise.hpp"
#include "redlab/estimators/random.hpp"
#include "redlab/estimators/table_free_calibration.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {
namespace {

constexpr double kNominalScale = 1044.0;  // counts per m/s²
constexpr double kScaleSpread = 0.03;     // relative, 1σ
constexpr double kBiasSd_counts = 250.0;
constexpr double kTiltSd_rad = 1.0 * kDegToRad;
constexpr double kSampleRate_Hz = 100.0;
constexpr int kSamplesEach = 200;  // 2 s still at 100 Hz
constexpr int kIntervals = 40;
constexpr int kSeeds = 200;

const char* const kKindNames[] = {"scale", "bias", "tilt u", "tilt w"};

using Vec2 = Vec<2>;
using Vec4 = Vec<4>;

/// Exact variance factor of the mean of N samples of a stationary AR(1) with coefficient φ:
/// N·Var(mean)/Var(sample) = (1+φ)/(1−φ) − 2φ(1−φᴺ)/(N(1−φ)²).
double ar1_mean_factor(double phi, int N) {
  return (1.0 + phi) / (1.0 - phi) - 2.0 * phi * (1.0 - std::pow(phi, N)) / (N * (1.0 - phi) * (1.0 - phi));
}

/// Three normal draws in x, y, z order (one statement each: the order in which a call's
/// arguments are evaluated is unspecified, and compilers differ).
Vec3 normal3(SimRng& rng) {
  Vec3 v;
  for (int k = 0; k < 3; ++k) {
    v(k) = rng.normal();
  }
  return v;
}

Vec3 random_unit(SimRng& rng) { return normal3(rng).normalized(); }

/// One simulated unit: its true scaled axes and biases in the block's frame, and its noise.
struct Unit {
  MatN3 A;     ///< rows a_i = k_i·n_i (counts per m/s²)
  VecN b;      ///< counts
  VecN sd;     ///< single-sample noise SD (counts)
  VecN phi;    ///< AR(1) coefficient per channel
  MatNN corr;  ///< correlation of the channels' noise (and of their innovations)
  NoiseModel noise;  ///< what the fit is told: the exact model for N = kSamplesEach
};

enum class NoiseKind { kIndependentUnequalPhi, kCorrelatedCommonPhi };

Unit make_unit(const Block& block, std::uint64_t seed, NoiseKind kind) {
  SimRng rng(derive_seed(seed, 1));
  const int n = block.channel_count();
  Unit u;
  u.A.resize(n, 3);
  u.b.resize(n);
  u.sd.resize(n);
  u.phi.resize(n);
  u.corr = MatNN::Identity(n, n);
  for (int i = 0; i < n; ++i) {
    const Vec3& n0 = block.axis_inB(i);
    const auto [bu, bw] = tilt_basis(n0);
    const double k = kNominalScale * (1.0 + kScaleSpread * rng.normal());
    const double tilt_u = kTiltSd_rad * rng.normal();
    const double tilt_w = kTiltSd_rad * rng.normal();
    const Vec3 axis = (n0 + tilt_u * bu + tilt_w * bw).normalized();
    u.A.row(i) = k * axis.transpose();
    u.b(i) = kBiasSd_counts * rng.normal();
    u.sd(i) = 9.0 + 5.0 * i / std::max(1, n - 1);
    u.phi(i) = kind == NoiseKind::kIndependentUnequalPhi ? 0.3 + 0.4 * i / std::max(1, n - 1) : 0.6;
  }
  if (kind == NoiseKind::kCorrelatedCommonPhi) {
    for (int i = 0; i < n; ++i) {
      for (int j = 0; j < n; ++j) {
        u.corr(i, j) = i == j ? 1.0 : 0.3;
      }
    }
  }
  u.noise.R = u.sd.asDiagonal() * u.corr * u.sd.asDiagonal();
  u.noise.c.resize(n);
  for (int i = 0; i < n; ++i) {
    u.noise.c(i) = ar1_mean_factor(u.phi(i), kSamplesEach);
  }
  u.noise.sample_rate_Hz = kSampleRate_Hz;
  return u;
}

/// AR(1) noise of every channel, continuing from `e` (counts): e ← φ∘e + √(1−φ²)∘sd∘(L·z).
class ArNoise {
 public:
  ArNoise(const Unit& u, SimRng& rng)
      : u_(u), rng_(rng), L_(Eigen::LLT<MatNN>(u.corr).matrixL()), independent_(u.corr.isIdentity()) {
    e_ = draw();  // stationary start
  }
  const VecN& next() {
    const VecN xi = draw();
    for (Eigen::Index i = 0; i < e_.size(); ++i) {
      e_(i) = u_.phi(i) * e_(i) + std::sqrt(1.0 - u_.phi(i) * u_.phi(i)) * xi(i);
    }
    return e_;
  }
  const VecN& current() const { return e_; }

 private:
  VecN draw() {
    VecN z(u_.sd.size());
    for (Eigen::Index i = 0; i < z.size(); ++i) {
      z(i) = rng_.normal();
    }
    return u_.sd.cwiseProduct(independent_ ? z : VecN(L_ * z));
  }
  const Unit& u_;
  SimRng& rng_;
  MatNN L_;
  bool independent_;  ///< L = I: skip the product (the sanitizer builds run this 10⁷ times)
  VecN e_;
};

/// Means of N real AR(1) samples at each specific force f (m/s², block frame), a fresh
/// stationary noise per interval (the motion between intervals lasts many correlation times).
std::vector<StillInterval> simulate_intervals(const Unit& u, const std::vector<Vec3>& f, int N, SimRng& rng) {
  std::vector<StillInterval> out;
  for (std::size_t j = 0; j < f.size(); ++j) {
    ArNoise noise(u, rng);
    VecN sum = noise.current();
    for (int t = 1; t < N; ++t) {
      sum += noise.next();
    }
    StillInterval s;
    s.begin = static_cast<int>(j) * N;
    s.end = s.begin + N;
    s.mean = u.A * f[j] + u.b + sum / N;
    out.push_back(s);
  }
  return out;
}

std::vector<StillInterval> exact_intervals(const MatN3& A, const VecN& b, const std::vector<Vec3>& f, int N) {
  std::vector<StillInterval> out;
  for (std::size_t j = 0; j < f.size(); ++j) {
    StillInterval s;
    s.begin = static_cast<int>(j) * N;
    s.end = s.begin + N;
    s.mean = A * f[j] + b;
    out.push_back(s);
  }
  return out;
}

std::vector<Vec3> random_forces(int m, SimRng& rng) {
  std::vector<Vec3> f;
  for (int j = 0; j < m; ++j) {
    f.push_back(kGravity * random_unit(rng));
  }
  return f;
}

TableFreeOptions nominal_options(int n) {
  TableFreeOptions o;
  o.nominal_scale_counts_per_mps2 = VecN::Constant(n, kNominalScale);
  o.nominal_bias_counts = VecN::Zero(n);
  return o;
}

// ---------------------------------------------------------------------------------------------
// The truth in the gauge, and the Cramér–Rao bound, written without the library.

/// Orthonormal frame (columns) with x along p and y in the plane of p and q, on q's side.
Mat3 frame_of(const Vec3& p, const Vec3& q) {
  Mat3 F;
  F.col(0) = p.normalized();
  F.col(1) = (q - q.dot(F.col(0)) * F.col(0)).normalized();
  F.col(2) = F.col(0).cross(F.col(1));
  return F;
}

struct GaugeTruth {
  MatN3 A;                    ///< rows Q·a_i
  std::vector<Vec3> f;        ///< Q·f_j
  std::vector<Vec4> params;   ///< per channel (k, b, tilt_u, tilt_w)
  Mat3 Q;
};

GaugeTruth truth_in_gauge(const Block& block, const MatN3& A, const VecN& b, const std::vector<Vec3>& f) {
  GaugeTruth t;
  t.Q = frame_of(block.axis_inB(0), block.axis_inB(1)) *
        frame_of(A.row(0).transpose(), A.row(1).transpose()).transpose();
  t.A = A * t.Q.transpose();
  for (const Vec3& fj : f) {
    t.f.push_back(t.Q * fj);
  }
  for (int i = 0; i < block.channel_count(); ++i) {
    const Vec3 a = t.A.row(i).transpose();
    const Vec3& n0 = block.axis_inB(i);
    const auto [u, w] = tilt_basis(n0);
    t.params.push_back(Vec4(a.norm(), b(i), a.dot(u) / a.dot(n0), a.dot(w) / a.dot(n0)));
  }
  return t;
}

/// (k, b, tilt_u, tilt_w) of one channel from (a, b).
Vec4 reported(const Vec3& a, double b, const Vec3& n0) {
  const auto [u, w] = tilt_basis(n0);
  return Vec4(a.norm(), b, a.dot(u) / a.dot(n0), a.dot(w) / a.dot(n0));
}

/// Covariance bound of all channels' (k, b, tilt_u, tilt_w) (4n × 4n) at the truth in the gauge.
Eigen::MatrixXd crb_at_truth(const Block& block, const GaugeTruth& t, const VecN& b, const NoiseModel& noise, int N) {
  const int n = block.channel_count();
  const int m = static_cast<int>(t.f.size());
  const int P = 4 * n + 2 * m;  // (a_i, b_i) per channel, then δ_j per interval
  std::vector<Mat<3, 2>> T(static_cast<std::size_t>(m));
  std::vector<Vec3> u(static_cast<std::size_t>(m));
  for (int j = 0; j < m; ++j) {
    u[static_cast<std::size_t>(j)] = t.f[static_cast<std::size_t>(j)].normalized();
    const Vec3 t1 = u[static_cast<std::size_t>(j)].unitOrthogonal();
    T[static_cast<std::size_t>(j)].col(0) = t1;
    T[static_cast<std::size_t>(j)].col(1) = u[static_cast<std::size_t>(j)].cross(t1);
  }
  Eigen::VectorXd phi0 = Eigen::VectorXd::Zero(P);
  for (int i = 0; i < n; ++i) {
    phi0.segment<3>(4 * i) = t.A.row(i).transpose();
    phi0(4 * i + 3) = b(i);
  }
  const double g = kGravity;
  const auto means = [&](const Eigen::VectorXd& phi) {
    Eigen::VectorXd y(n * m);
    for (int j = 0; j < m; ++j) {
      const Vec3 uj =
          (u[static_cast<std::size_t>(j)] + T[static_cast<std::size_t>(j)] * phi.segment<2>(4 * n + 2 * j)).normalized();
      for (int i = 0; i < n; ++i) {
        y(j * n + i) = phi.segment<3>(4 * i).dot(g * uj) + phi(4 * i + 3);
      }
    }
    return y;
  };
  Eigen::MatrixXd J(n * m, P);
  for (int q = 0; q < P; ++q) {
    const double h = q < 4 * n ? 1e-3 : 1e-6;
    Eigen::VectorXd plus = phi0;
    Eigen::VectorXd minus = phi0;
    plus(q) += h;
    minus(q) -= h;
    J.col(q) = (means(plus) - means(minus)) / (2.0 * h);
  }
  const VecN sc = noise.c.cwiseSqrt();
  const MatNN S = sc.asDiagonal() * noise.R * sc.asDiagonal();
  const MatNN L = Eigen::LLT<MatNN>(S).matrixL();
  Eigen::MatrixXd F = Eigen::MatrixXd::Zero(P, P);
  for (int j = 0; j < m; ++j) {
    Eigen::MatrixXd Jj = J.middleRows(j * n, n);
    L.triangularView<Eigen::Lower>().solveInPlace(Jj);
    F += static_cast<double>(N) * Jj.transpose() * Jj;
  }
  // Gauge constraints: a_0 ⊥ (u0, w0) (along n0_0), a_1 ⊥ n0_0 × n0_1 (in their plane).
  const Vec3 n00 = block.axis_inB(0);
  const Vec3 u0 = n00.unitOrthogonal();
  const Vec3 w0 = n00.cross(u0);
  const Vec3 pn = n00.cross(block.axis_inB(1)).normalized();
  Eigen::MatrixXd K = Eigen::MatrixXd::Zero(3, P);
  K.block<1, 3>(0, 0) = u0.transpose();
  K.block<1, 3>(1, 0) = w0.transpose();
  K.block<1, 3>(2, 4) = pn.transpose();
  const Eigen::MatrixXd U = Eigen::FullPivLU<Eigen::MatrixXd>(K).kernel();
  const Eigen::MatrixXd UFU = U.transpose() * F * U;
  const Eigen::MatrixXd crb_phi = U * UFU.ldlt().solve(U.transpose());
  // Map to the reported parameters by central differences of reported().
  Eigen::MatrixXd H = Eigen::MatrixXd::Zero(4 * n, P);
  for (int i = 0; i < n; ++i) {
    const Vec3& n0 = block.axis_inB(i);
    for (int q = 0; q < 4; ++q) {
      Vec4 x = phi0.segment<4>(4 * i);
      const double h = q < 3 ? 1e-4 * kNominalScale : 1e-3;
      Vec4 xp = x;
      Vec4 xm = x;
      xp(q) += h;
      xm(q) -= h;
      H.block<4, 1>(4 * i, 4 * i + q) =
          (reported(xp.head<3>(), xp(3), n0) - reported(xm.head<3>(), xm(3), n0)) / (2.0 * h);
    }
  }
  return H * crb_phi * H.transpose();
}

double estimate(const ChannelFit& ch, int kind) {
  switch (kind) {
    case kScale: return ch.scale_counts_per_mps2;
    case kBias: return ch.bias_counts;
    case kTiltU: return ch.tilt_u_rad;
    default: return ch.tilt_w_rad;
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

/// A parameter fixed by the gauge has a bound of exactly 0 (to rounding).
bool is_free(double crb_sd, int kind) {
  const double scale = kind == kScale || kind == kBias ? kNominalScale : 1.0;
  return crb_sd > 1e-9 * scale;
}

struct MonteCarlo {
  std::array<Moments, 4> z, eff;
  /// Largest |SE_fit/(se_inflation·CRB) − 1| (SE at the estimate, CRB at the truth).
  double worst_se_over_crb{0.0};
  int inflated{0};  ///< fits whose χ² exceeded its 99.9 % point (SEs inflated by √(χ²/dof))
  int free_per_seed{0};
  int not_converged{0};
  double iterations{0.0};
};

MonteCarlo run_monte_carlo(const Block& block, NoiseKind kind, int seeds) {
  const int n = block.channel_count();
  MonteCarlo mc;
  for (int seed = 0; seed < seeds; ++seed) {
    const std::uint64_t s = derive_seed(0x7ab1ef, static_cast<std::uint64_t>(seed), static_cast<std::uint64_t>(n));
    const Unit unit = make_unit(block, s, kind);
    SimRng rng(derive_seed(s, 2));
    const std::vector<Vec3> f = random_forces(kIntervals, rng);
    const std::vector<StillInterval> intervals = simulate_intervals(unit, f, kSamplesEach, rng);
    const TableFreeFit fit = fit_table_free(block, intervals, unit.noise, nominal_options(n));
    mc.not_converged += fit.converged ? 0 : 1;
    mc.inflated += fit.calibration.se_inflation > 1.0 ? 1 : 0;
    mc.iterations += fit.iterations;
    const GaugeTruth t = truth_in_gauge(block, unit.A, unit.b, f);
    const Eigen::MatrixXd crb = crb_at_truth(block, t, unit.b, unit.noise, kSamplesEach);
    int free_count = 0;
    for (int i = 0; i < n; ++i) {
      const ChannelFit& ch = fit.calibration.channels[static_cast<std::size_t>(i)];
      for (int k = 0; k < 4; ++k) {
        const double crb_sd = std::sqrt(std::max(0.0, crb(4 * i + k, 4 * i + k)));
        if (!is_free(crb_sd, k)) {
          continue;
        }
        ++free_count;
        const double err = estimate(ch, k) - t.params[static_cast<std::size_t>(i)](k);
        const double se = ch.se[static_cast<std::size_t>(k)];
        mc.z[static_cast<std::size_t>(k)].add(err / se);
        mc.eff[static_cast<std::size_t>(k)].add(err / crb_sd);
        mc.worst_se_over_crb =
            std::max(mc.worst_se_over_crb, std::abs(se / (fit.calibration.se_inflation * crb_sd) - 1.0));
      }
    }
    mc.free_per_seed = free_count;
  }
  mc.iterations /= seeds;
  return mc;
}

void expect_efficient_and_honest(const MonteCarlo& mc, const std::string& what) {
  for (std::size_t k = 0; k < 4; ++k) {
    const Moments& z = mc.z[k];
    if (z.count == 0) {
      continue;
    }
    std::printf("[ figures  ] %s, %-6s: z mean %+.3f, z SD %.3f, MC RMS error / CRB %.3f (n = %d)\n", what.c_str(),
                kKindNames[k], z.mean(), z.sd(), mc.eff[k].rms(), z.count);
    EXPECT_NEAR(z.mean(), 0.0, 0.15) << what << ", " << kKindNames[k];
    EXPECT_NEAR(z.sd(), 1.0, 0.12) << what << ", " << kKindNames[k];
    EXPECT_NEAR(mc.eff[k].rms(), 1.0, 0.10) << what << ", " << kKindNames[k];
  }
  std::printf("[ figures  ] %s: %d free parameters, largest |SE/(inflation·CRB) − 1| %.2g, %.1f LM steps on "
              "average, %d fits not converged, %d of %d inflated\n",
              what.c_str(), mc.free_per_seed, mc.worst_se_over_crb, mc.iterations, mc.not_converged, mc.inflated,
              kSeeds);
  EXPECT_EQ(mc.not_converged, 0) << what;
  // The misfit test's false-alarm rate is 0.1 %: 200 fits inflate none or one, rarely two or more
  // (P(≥ 3) = 0.1 %); more would mean χ² is not χ²(dof), i.e. a wrong noise model or fit.
  EXPECT_LE(mc.inflated, 2) << what;
  // The fit's standard errors are the Fisher bound at the estimate; the bound computed here is
  // at the truth, independently. They differ by the estimate's error, O(SE/value) ≈ 1e-4 for the
  // scales and ~1e-2 at most for anything else at this noise: 3 % means a wrong information matrix.
  EXPECT_LT(mc.worst_se_over_crb, 0.03) << what;
}

// ---------------------------------------------------------------------------------------------
// The model

TEST(TableFreeModel, JacobiansMatchCentralDifferences) {
  const Block block = make_preset("n4-octa");
  const TableFreeModel model(block);
  SimRng rng(11);
  const Unit unit = make_unit(block, 5, NoiseKind::kIndependentUnequalPhi);
  const MatN3 A = unit.A * model.gauge_rotation(unit.A).transpose();
  const Eigen::VectorXd theta = model.pack(A, unit.b);
  ASSERT_EQ(theta.size(), 4 * 8 - 3);
  for (int trial = 0; trial < 5; ++trial) {
    const Vec3 u = random_unit(rng);
    Eigen::MatrixXd d_theta;
    Eigen::Matrix<double, Eigen::Dynamic, 2> d_dir;
    model.jacobian(theta, u, d_theta, d_dir);
    // In the full parameters the Jacobian is I_n ⊗ (g·u, 1)ᵀ; Π maps it to θ.
    Eigen::MatrixXd full = Eigen::MatrixXd::Zero(8, 32);
    for (int i = 0; i < 8; ++i) {
      full.block<1, 3>(i, 4 * i) = kGravity * u.transpose();
      full(i, 4 * i + 3) = 1.0;
    }
    EXPECT_LT((full * model.full_from_reduced() - d_theta).norm(), 1e-12 * d_theta.norm());
    for (int q = 0; q < theta.size(); ++q) {
      const double h = 1e-3;
      Eigen::VectorXd plus = theta;
      Eigen::VectorXd minus = theta;
      plus(q) += h;
      minus(q) -= h;
      const VecN numeric = (model.predict(plus, u) - model.predict(minus, u)) / (2.0 * h);
      EXPECT_LT((numeric - d_theta.col(q)).norm(), 1e-7 * (1.0 + d_theta.col(q).norm())) << "θ " << q;
    }
    for (int q = 0; q < 2; ++q) {
      const double h = 1e-6;
      const Vec2 e = Vec2::Unit(q);
      const VecN numeric = (model.predict(theta, TableFreeModel::retract(u, h * e)) -
                            model.predict(theta, TableFreeModel::retract(u, -h * e))) /
                           (2.0 * h);
      // Central difference of a smooth function: error O(h²·g·k) plus rounding O(ε·y/h) ≈ 1e-5.
      EXPECT_LT((numeric - d_dir.col(q)).norm(), 1e-6 * d_dir.col(q).norm()) << "δ " << q;
    }
  }
}

TEST(TableFreeModel, ChannelParameterJacobianMatchesCentralDifferences) {
  const Block block = make_preset("n4-octa");
  const TableFreeModel model(block);
  const Unit unit = make_unit(block, 7, NoiseKind::kIndependentUnequalPhi);
  const MatN3 A = unit.A * model.gauge_rotation(unit.A).transpose();
  const Eigen::VectorXd theta = model.pack(A, unit.b);
  for (int i = 0; i < block.channel_count(); ++i) {
    Eigen::MatrixXd G;
    const Vec4 q0 = model.channel_parameters(theta, i, &G);
    for (int p = 0; p < theta.size(); ++p) {
      const double h = 1e-2;
      Eigen::VectorXd plus = theta;
      Eigen::VectorXd minus = theta;
      plus(p) += h;
      minus(p) -= h;
      const Vec4 numeric = (model.channel_parameters(plus, i) - model.channel_parameters(minus, i)) / (2.0 * h);
      // Second-order error h²·|∂³q/∂θ³| ≈ h²/k² ≈ 1e-10 relative; rounding ε·|q|/h ≈ 1e-11.
      EXPECT_LT((numeric - G.col(p)).norm(), 1e-9 * (1.0 + G.col(p).norm())) << "channel " << i << " θ " << p;
    }
    EXPECT_NEAR(q0(kScale), unit.A.row(i).norm(), 1e-9 * kNominalScale);
  }
}

TEST(TableFreeModel, TangentBasisIsOrthonormalAndRetractStaysOnTheSphere) {
  SimRng rng(3);
  for (int trial = 0; trial < 100; ++trial) {
    const Vec3 u = trial < 3 ? Vec3(Vec3::Unit(trial)) : random_unit(rng);
    const Mat<3, 2> T = TableFreeModel::tangent_basis(u);
    EXPECT_NEAR((T.transpose() * T - Mat<2, 2>::Identity()).norm(), 0.0, 1e-12);
    EXPECT_NEAR((T.transpose() * u).norm(), 0.0, 1e-12);
    const Vec3 r = TableFreeModel::retract(u, Vec2(0.3, -0.2));
    EXPECT_NEAR(r.norm(), 1.0, 1e-12);
    EXPECT_NEAR(r.dot(u), 1.0 / std::sqrt(1.0 + 0.13), 1e-12);
  }
}

TEST(TableFreeModel, GaugeRotationPutsChannelZeroOnItsAxisAndChannelOneInThePlane) {
  for (const char* preset : {"n4-octa", "triad", "n6-cone"}) {
    const Block block = make_preset(preset);
    const Unit unit = make_unit(block, 21, NoiseKind::kIndependentUnequalPhi);
    // Any rotation of the truth: the gauge must undo it.
    const Mat3 R0 = Eigen::AngleAxisd(0.7, Vec3(1, -2, 0.5).normalized()).toRotationMatrix();
    const MatN3 turned = unit.A * R0.transpose();
    const Mat3 Q = table_free_gauge_rotation(block, turned);
    EXPECT_NEAR(Q.determinant(), 1.0, 1e-12) << preset;
    EXPECT_NEAR((Q.transpose() * Q - Mat3::Identity()).norm(), 0.0, 1e-12) << preset;
    const MatN3 A = turned * Q.transpose();
    const Vec3 a0 = A.row(0).transpose();
    const Vec3 a1 = A.row(1).transpose();
    EXPECT_NEAR(a0.normalized().dot(block.axis_inB(0)), 1.0, 1e-12) << preset;
    EXPECT_NEAR(a1.dot(block.axis_inB(0).cross(block.axis_inB(1)).normalized()), 0.0, 1e-9) << preset;
    // The same as the test's own construction, whatever frame the truth was given in.
    const GaugeTruth t = truth_in_gauge(block, unit.A, unit.b, {});
    EXPECT_NEAR((A - t.A).norm(), 0.0, 1e-9 * kNominalScale) << preset;
  }
}

// ---------------------------------------------------------------------------------------------
// The fit

TEST(TableFreeFit, RecoversTheTruthInTheGaugeFromNoiseFreeMeans) {
  for (const char* preset : {"n4-octa", "triad", "n6-cone"}) {
    const Block block = make_preset(preset);
    const int n = block.channel_count();
    const Unit unit = make_unit(block, 31, NoiseKind::kIndependentUnequalPhi);
    SimRng rng(32);
    const std::vector<Vec3> f = random_forces(30, rng);
    const std::vector<StillInterval> intervals = exact_intervals(unit.A, unit.b, f, kSamplesEach);
    const GaugeTruth t = truth_in_gauge(block, unit.A, unit.b, f);
    for (const bool from_nominal : {true, false}) {
      const TableFreeFit fit =
          fit_table_free(block, intervals, unit.noise, from_nominal ? nominal_options(n) : TableFreeOptions{});
      EXPECT_TRUE(fit.converged) << preset;
      EXPECT_LT(fit.calibration.chi2, 1e-12) << preset;
      for (int i = 0; i < n; ++i) {
        const ChannelFit& ch = fit.calibration.channels[static_cast<std::size_t>(i)];
        const Vec4& q = t.params[static_cast<std::size_t>(i)];
        EXPECT_NEAR(ch.scale_counts_per_mps2, q(kScale), 1e-8 * kNominalScale) << preset << " channel " << i;
        EXPECT_NEAR(ch.bias_counts, q(kBias), 1e-6) << preset << " channel " << i;
        EXPECT_NEAR(ch.tilt_u_rad, q(kTiltU), 1e-10) << preset << " channel " << i;
        EXPECT_NEAR(ch.tilt_w_rad, q(kTiltW), 1e-10) << preset << " channel " << i;
        EXPECT_NEAR(ch.axis_inB.dot(t.A.row(i).transpose().normalized()), 1.0, 1e-12);
      }
      for (std::size_t j = 0; j < f.size(); ++j) {
        EXPECT_NEAR((fit.f_inB[j] - t.f[j]).norm(), 0.0, 1e-9 * kGravity) << preset << " interval " << j;
      }
      // Gauge: channel 0's tilts are 0 with SE 0.
      const ChannelFit& c0 = fit.calibration.channels[0];
      EXPECT_EQ(c0.tilt_u_rad, 0.0);
      EXPECT_EQ(c0.tilt_w_rad, 0.0);
      EXPECT_EQ(c0.se[kTiltU], 0.0);
      EXPECT_EQ(c0.se[kTiltW], 0.0);
      EXPECT_EQ(fit.calibration.dof, n * 30 - (4 * n - 3) - 2 * 30);
    }
  }
}

TEST(TableFreeFit, TriadHasImuTksNineParameters) {
  const Block block = make_preset("triad");
  const Unit unit = make_unit(block, 41, NoiseKind::kCorrelatedCommonPhi);
  SimRng rng(42);
  const std::vector<Vec3> f = random_forces(kIntervals, rng);
  const TableFreeFit fit =
      fit_table_free(block, simulate_intervals(unit, f, kSamplesEach, rng), unit.noise, nominal_options(3));
  int free = 0;
  for (const ChannelFit& ch : fit.calibration.channels) {
    for (const double se : ch.se) {
      free += se > 1e-12 ? 1 : 0;  // a gauge-fixed tilt's SE is 0 to rounding
    }
  }
  // 3 scales, 3 biases, channel 1's in-plane tilt (tilt_u about −x; tilt_w, about z, is the
  // gauge's) and channel 2's two tilts.
  EXPECT_EQ(free, 9);
  EXPECT_LT(fit.calibration.channels[1].se[kTiltW], 1e-12);
  EXPECT_LT(std::abs(fit.calibration.channels[1].tilt_w_rad), 1e-12);
  EXPECT_GT(fit.calibration.channels[1].se[kTiltU], 0.0);
  EXPECT_EQ(fit.calibration.dof, 3 * kIntervals - 9 - 2 * kIntervals);
}

TEST(TableFreeFit, ImuTkParametersComeFromTheRFactorInAnyGauge) {
  // imu_tk parameters → A = (T·K)⁻¹, turned by an arbitrary rotation: to_imu_tk gives them back.
  ImuTkTriad truth;
  truth.scale_mps2_per_count = Vec3(1.0 / 1040.0, 1.0 / 1051.0, 1.0 / 1033.0);
  truth.mis_yz = 0.012;
  truth.mis_zy = -0.007;
  truth.mis_zx = 0.004;
  truth.bias_counts = Vec3(120.0, -80.0, 35.0);
  Mat3 T;
  T << 1.0, -truth.mis_yz, truth.mis_zy, 0.0, 1.0, -truth.mis_zx, 0.0, 0.0, 1.0;
  const Mat3 TK = T * truth.scale_mps2_per_count.asDiagonal();
  const Mat3 A_imu = TK.partialPivLu().solve(Mat3::Identity());
  for (const double angle : {0.0, 0.4, 2.5}) {
    const Mat3 R0 = Eigen::AngleAxisd(angle, Vec3(0.3, 1.0, -0.6).normalized()).toRotationMatrix();
    const Mat3 A = A_imu * R0.transpose();
    CalibrationFit cal;
    for (int i = 0; i < 3; ++i) {
      ChannelFit ch;
      ch.scale_counts_per_mps2 = A.row(i).norm();
      ch.axis_inB = A.row(i).transpose().normalized();
      ch.bias_counts = truth.bias_counts(i);
      cal.channels.push_back(ch);
    }
    const ImuTkTriad got = to_imu_tk(cal);
    EXPECT_NEAR((got.scale_mps2_per_count - truth.scale_mps2_per_count).norm(), 0.0, 1e-15);
    EXPECT_NEAR(got.mis_yz, truth.mis_yz, 1e-12);
    EXPECT_NEAR(got.mis_zy, truth.mis_zy, 1e-12);
    EXPECT_NEAR(got.mis_zx, truth.mis_zx, 1e-12);
    EXPECT_EQ(got.bias_counts, truth.bias_counts);
  }
  // And from a fit of noise-free means of that triad.
  const Block block = make_preset("triad");
  SimRng rng(43);
  const std::vector<Vec3> f = random_forces(20, rng);
  NoiseModel noise;
  noise.R = MatNN::Identity(3, 3) * 100.0;
  noise.c = VecN::Ones(3);
  const TableFreeFit fit =
      fit_table_free(block, exact_intervals(A_imu, truth.bias_counts, f, kSamplesEach), noise, nominal_options(3));
  const ImuTkTriad got = to_imu_tk(fit.calibration);
  EXPECT_NEAR((got.scale_mps2_per_count - truth.scale_mps2_per_count).norm(), 0.0, 1e-13);
  EXPECT_NEAR(got.mis_yz, truth.mis_yz, 1e-10);
  EXPECT_NEAR(got.mis_zy, truth.mis_zy, 1e-10);
  EXPECT_NEAR(got.mis_zx, truth.mis_zx, 1e-10);
  EXPECT_NEAR((got.bias_counts - truth.bias_counts).norm(), 0.0, 1e-7);
  EXPECT_THROW(to_imu_tk(CalibrationFit{}), std::invalid_argument);
}

TEST(TableFreeFit, OctaErrorsOverStandardErrorsAreStandardNormalAndAttainTheBound) {
  const MonteCarlo mc = run_monte_carlo(make_preset("n4-octa"), NoiseKind::kIndependentUnequalPhi, kSeeds);
  // 29 independent: channel 1's two tilts are one in-plane angle (their covariance has rank 1).
  EXPECT_EQ(mc.free_per_seed, 4 * 8 - 2);
  expect_efficient_and_honest(mc, "n4-octa");
}

TEST(TableFreeFit, TriadErrorsOverStandardErrorsAreStandardNormalAndAttainTheBound) {
  const MonteCarlo mc = run_monte_carlo(make_preset("triad"), NoiseKind::kCorrelatedCommonPhi, kSeeds);
  EXPECT_EQ(mc.free_per_seed, 9);
  expect_efficient_and_honest(mc, "triad");
}

TEST(TableFreeFit, ConvergesFromAPoorNominalGuessWithTwentyIntervals) {
  // Nominal scale 8 % off, biases 0.05 g off, the true tilts 1° (and gravity direction unknown):
  // the fit must land on the same optimum as from the data-only guess.
  const Block block = make_preset("n4-octa");
  const int n = block.channel_count();
  int worse = 0;
  for (int seed = 0; seed < 20; ++seed) {
    const Unit unit = make_unit(block, 100 + static_cast<std::uint64_t>(seed), NoiseKind::kIndependentUnequalPhi);
    SimRng rng(derive_seed(200, static_cast<std::uint64_t>(seed)));
    const std::vector<Vec3> f = random_forces(20, rng);
    const std::vector<StillInterval> intervals = simulate_intervals(unit, f, kSamplesEach, rng);
    TableFreeOptions poor;
    poor.nominal_scale_counts_per_mps2 = VecN::Constant(n, 1.08 * kNominalScale);
    poor.nominal_bias_counts = VecN::Constant(n, 0.05 * kGravity * kNominalScale);
    const TableFreeFit a = fit_table_free(block, intervals, unit.noise, poor);
    const TableFreeFit b = fit_table_free(block, intervals, unit.noise, TableFreeOptions{});
    EXPECT_TRUE(a.converged && b.converged) << "seed " << seed;
    EXPECT_NEAR(a.calibration.chi2, b.calibration.chi2, 1e-6) << "seed " << seed;
    worse += a.calibration.chi2 > b.calibration.chi2 + 1e-6 ? 1 : 0;
    for (int i = 0; i < n; ++i) {
      const ChannelFit& ca = a.calibration.channels[static_cast<std::size_t>(i)];
      const ChannelFit& cb = b.calibration.channels[static_cast<std::size_t>(i)];
      EXPECT_NEAR(ca.scale_counts_per_mps2, cb.scale_counts_per_mps2, 1e-4 * ca.se[kScale]);
      EXPECT_NEAR(ca.bias_counts, cb.bias_counts, 1e-4 * ca.se[kBias]);
    }
  }
  EXPECT_EQ(worse, 0);
}

TEST(TableFreeFit, FlagsADisturbedIntervalAsAnOutlier) {
  const Block block = make_preset("n4-octa");
  const Unit unit = make_unit(block, 51, NoiseKind::kIndependentUnequalPhi);
  SimRng rng(52);
  const std::vector<Vec3> f = random_forces(kIntervals, rng);
  std::vector<StillInterval> intervals = simulate_intervals(unit, f, kSamplesEach, rng);
  // Channel 5 of interval 17 reads 60 counts high (a knock during the interval): ~40 SE of a mean.
  intervals[17].mean(5) += 60.0;
  const TableFreeFit fit = fit_table_free(block, intervals, unit.noise, nominal_options(8));
  const std::vector<int>& flagged = fit.calibration.channels[5].outliers;
  EXPECT_NE(std::find(flagged.begin(), flagged.end(), 17), flagged.end());
  EXPECT_GT(std::abs(fit.calibration.channels[5].standardised_residuals[17]), 10.0);
  EXPECT_GT(fit.calibration.se_inflation, 1.0);  // χ² far beyond its 99.9 % point
  // The interval's direction absorbs part of the knock (2 of its 8 degrees of freedom), the
  // channel's parameters a little: most of the 60 counts stay in the residual.
  EXPECT_GT(fit.calibration.channels[5].residuals_counts[17], 30.0);
}

// ---------------------------------------------------------------------------------------------
// Refusals

TEST(TableFreeFit, RefusesTooFewIntervalsNamingTheCounts) {
  EXPECT_EQ(table_free_minimum_intervals(3), 10);
  EXPECT_EQ(table_free_minimum_intervals(8), 5);
  EXPECT_EQ(table_free_minimum_intervals(6), 6);
  const Block block = make_preset("n4-octa");
  const Unit unit = make_unit(block, 61, NoiseKind::kIndependentUnequalPhi);
  SimRng rng(62);
  const std::vector<Vec3> f = random_forces(4, rng);
  try {
    fit_table_free(block, exact_intervals(unit.A, unit.b, f, 100), unit.noise, nominal_options(8));
    FAIL() << "expected a refusal";
  } catch (const CalibrationPlanError& e) {
    const std::string what = e.what();
    std::printf("[ message  ] %s\n", what.c_str());
    EXPECT_NE(what.find("found 4 still intervals"), std::string::npos) << what;
    EXPECT_NE(what.find("at least 5"), std::string::npos) << what;
    EXPECT_EQ(e.channel(), -1);
  }
}

TEST(TableFreeFit, RefusesOrientationsInOnePlane) {
  // The block turned about its x axis only: every f_j ⊥ x.
  const Block block = make_preset("n4-octa");
  const Unit unit = make_unit(block, 71, NoiseKind::kIndependentUnequalPhi);
  std::vector<Vec3> f;
  for (int j = 0; j < 30; ++j) {
    const double a = 2.0 * kPi * j / 30.0;
    f.push_back(kGravity * Vec3(0.0, std::cos(a), std::sin(a)));
  }
  for (const bool from_nominal : {true, false}) {
    try {
      fit_table_free(block, exact_intervals(unit.A, unit.b, f, 100), unit.noise,
                     from_nominal ? nominal_options(8) : TableFreeOptions{});
      FAIL() << "expected a refusal";
    } catch (const CalibrationPlanError& e) {
      const std::string what = e.what();
      std::printf("[ message  ] %s\n", what.c_str());
      EXPECT_NE(what.find("30 still orientations lie close to one plane"), std::string::npos) << what;
      EXPECT_EQ(e.parameter(), kBias);
    }
  }
}

TEST(TableFreeFit, RefusesOrientationsOnTwoCirclesNamingAChannelAndParameter) {
  // Turned about x, then about z: the directions lie on the great circles x = 0 and z = 0. Every
  // quadric of the pencil x² + y² + z² + t·x·z = 1 contains both (an ellipsoid for |t| < 2), so
  // one combination of scales, tilts and directions is unobservable although the directions
  // span 3-D (they are spread well: this is not the one-plane refusal).
  const Block block = make_preset("triad");
  MatN3 A = block.N() * kNominalScale;
  const VecN b = VecN::Zero(3);
  std::vector<Vec3> f;
  for (int j = 0; j < 12; ++j) {
    const double a = 2.0 * kPi * (j + 0.25) / 12.0;
    f.push_back(kGravity * Vec3(0.0, std::cos(a), std::sin(a)));
    f.push_back(kGravity * Vec3(std::cos(a), std::sin(a), 0.0));
  }
  NoiseModel noise;
  noise.R = MatNN::Identity(3, 3) * 100.0;
  noise.c = VecN::Ones(3);
  try {
    fit_table_free(block, exact_intervals(A, b, f, 200), noise, nominal_options(3));
    FAIL() << "expected a refusal";
  } catch (const CalibrationPlanError& e) {
    const std::string what = e.what();
    std::printf("[ message  ] %s\n", what.c_str());
    EXPECT_NE(what.find("cannot separate channel"), std::string::npos) << what;
    EXPECT_GE(e.channel(), 0);
    EXPECT_LT(e.channel(), 3);
  }
  // A third circle (turned about y too) resolves it.
  for (int j = 0; j < 12; ++j) {
    const double a = 2.0 * kPi * (j + 0.25) / 12.0;
    f.push_back(kGravity * Vec3(std::sin(a), 0.0, std::cos(a)));
  }
  EXPECT_NO_THROW(fit_table_free(block, exact_intervals(A, b, f, 200), noise, nominal_options(3)));
}

TEST(TableFreeFit, RejectsInconsistentInputNamingTheField) {
  const Block block = make_preset("n4-octa");
  const Unit unit = make_unit(block, 81, NoiseKind::kIndependentUnequalPhi);
  SimRng rng(82);
  const std::vector<Vec3> f = random_forces(20, rng);
  const std::vector<StillInterval> good = exact_intervals(unit.A, unit.b, f, 100);
  const auto message = [&](std::vector<StillInterval> iv, NoiseModel nm, TableFreeOptions o) -> std::string {
    try {
      fit_table_free(block, iv, nm, o);
    } catch (const CalibrationPlanError& e) {
      return std::string("plan error: ") + e.what();
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "no error";
  };
  std::vector<StillInterval> bad = good;
  bad[3].mean.resize(7);
  EXPECT_NE(message(bad, unit.noise, {}).find("interval 3 (samples 300–400) has 7 channel means, expected 8"),
            std::string::npos);
  bad = good;
  bad[4].end = bad[4].begin;
  EXPECT_NE(message(bad, unit.noise, {}).find("interval 4 (samples 400–400) has no samples"), std::string::npos);
  bad = good;
  bad[2].mean(6) = std::nan("");
  EXPECT_NE(message(bad, unit.noise, {}).find("the mean of channel 7 (S4.a) is not finite"), std::string::npos);
  NoiseModel nm = unit.noise;
  nm.c(2) = 0.0;
  EXPECT_NE(message(good, nm, {}).find("noise c of channel 3 (S2.a) is 0"), std::string::npos);
  nm = unit.noise;
  nm.R = MatNN::Identity(3, 3);
  EXPECT_NE(message(good, nm, {}).find("noise R is 3×3, expected 8×8"), std::string::npos);
  TableFreeOptions o;
  o.nominal_scale_counts_per_mps2 = VecN::Constant(8, kNominalScale);
  EXPECT_NE(message(good, unit.noise, o).find("give both"), std::string::npos);
  o.nominal_bias_counts = VecN::Zero(8);
  o.nominal_scale_counts_per_mps2(1) = -kNominalScale;
  EXPECT_NE(message(good, unit.noise, o).find("nominal scale of channel 2 (S1.b) is -1044"), std::string::npos);
  // A block whose channel 3 is wired reversed: its axis fits 180° from nominal.
  MatN3 reversed = unit.A;
  reversed.row(3) *= -1.0;
  EXPECT_NE(message(exact_intervals(reversed, unit.b, f, 100), unit.noise, nominal_options(8))
                .find("channel 4 (S2.b)'s fitted axis is"),
            std::string::npos)
      << message(exact_intervals(reversed, unit.b, f, 100), unit.noise, nominal_options(8));
}

// ---------------------------------------------------------------------------------------------
// Still intervals

/// A continuous recording: still segments at random orientations, joined by hand motions
/// (a smooth turn, smoothstep in angle, plus a 1.5 Hz shake of 0.5 m/s²).
struct Recording {
  Eigen::MatrixXd samples;               ///< channels × samples (counts)
  std::vector<std::pair<int, int>> still;  ///< true still segments [begin, end)
  std::vector<Vec3> f;                   ///< their specific forces (m/s², block frame)
};

Vec3 slerp(const Vec3& a, const Vec3& b, double s) {
  const double omega = std::acos(std::clamp(a.dot(b), -1.0, 1.0));
  return (std::sin((1.0 - s) * omega) * a + std::sin(s * omega) * b) / std::sin(omega);
}

Recording synthesise(const Unit& unit, int segments, SimRng& rng, double still_min_s = 2.0, double still_max_s = 4.0) {
  std::vector<Vec3> u{random_unit(rng)};
  while (static_cast<int>(u.size()) < segments) {
    const Vec3 next = random_unit(rng);
    if (std::acos(std::clamp(next.dot(u.back()), -1.0, 1.0)) > 20.0 * kDegToRad &&
        next.dot(u.back()) > -0.95) {
      u.push_back(next);
    }
  }
  std::vector<Vec3> column_f;  // specific force of every sample
  Recording rec;
  for (int k = 0; k < segments; ++k) {
    const int still =
        static_cast<int>(std::round((still_min_s + (still_max_s - still_min_s) * rng.uniform()) * kSampleRate_Hz));
    const int begin = static_cast<int>(column_f.size());
    for (int t = 0; t < still; ++t) {
      column_f.push_back(kGravity * u[static_cast<std::size_t>(k)]);
    }
    rec.still.emplace_back(begin, begin + still);
    rec.f.push_back(kGravity * u[static_cast<std::size_t>(k)]);
    if (k + 1 == segments) {
      break;
    }
    const int move = static_cast<int>(std::round((1.0 + rng.uniform()) * kSampleRate_Hz));
    const Vec3 shake_dir = random_unit(rng);
    for (int t = 1; t < move; ++t) {
      const double tau = static_cast<double>(t) / move;
      const double s = tau * tau * (3.0 - 2.0 * tau);
      const double shake = 0.5 * std::sin(2.0 * kPi * 1.5 * t / kSampleRate_Hz) * std::sin(kPi * tau);
      column_f.push_back(kGravity * slerp(u[static_cast<std::size_t>(k)], u[static_cast<std::size_t>(k) + 1], s) +
                         shake * shake_dir);
    }
  }
  const int n = static_cast<int>(unit.b.size());
  rec.samples.resize(n, static_cast<Eigen::Index>(column_f.size()));
  ArNoise noise(unit, rng);
  for (std::size_t t = 0; t < column_f.size(); ++t) {
    rec.samples.col(static_cast<Eigen::Index>(t)) = unit.A * column_f[t] + unit.b + (t == 0 ? noise.current() : noise.next());
  }
  return rec;
}

TEST(StillIntervals, FindsEveryStillSegmentOfAHandHeldRecordingWithinTheTrim) {
  const Block block = make_preset("n4-octa");
  const Unit unit = make_unit(block, 91, NoiseKind::kIndependentUnequalPhi);
  SimRng rng(92);
  const Recording rec = synthesise(unit, 30, rng);
  const StillDetectorOptions o;
  const StillDetection d = detect_still_intervals(rec.samples, kSampleRate_Hz, o);
  ASSERT_EQ(d.intervals.size(), rec.still.size());
  // Each found interval lies inside its true segment, and each boundary is within the trim plus
  // the window's reach into the motion (the last moving samples of a smoothstep turn change by
  // less than the noise: ≤ 0.1 s) plus one window step of the true one.
  const int trim = static_cast<int>(o.edge_trim_s * kSampleRate_Hz);
  const int slack = trim + d.window_step + static_cast<int>(0.1 * kSampleRate_Hz);
  int worst = 0;
  for (std::size_t k = 0; k < rec.still.size(); ++k) {
    const StillInterval& s = d.intervals[k];
    const auto [begin, end] = rec.still[k];
    EXPECT_GE(s.begin, begin) << "interval " << k;
    EXPECT_LE(s.end, end) << "interval " << k;
    EXPECT_LE(s.begin - begin, slack) << "interval " << k;
    EXPECT_LE(end - s.end, slack) << "interval " << k;
    worst = std::max({worst, s.begin - begin, end - s.end});
    EXPECT_LT(s.variance_ratio, o.variance_ratio);
  }
  std::printf("[ figures  ] detector: %zu of %zu segments, largest boundary offset %d samples (trim %d), %d of %d "
              "windows still\n",
              d.intervals.size(), rec.still.size(), worst, trim, d.still_windows, d.windows);
  // Noise level: the median window variance of still AR(1) data is below σ² by the window-mean's
  // share, ≈ c/w ≈ 2–11 % for φ = 0.3–0.7 and w = 50, and by the median's offset of a χ²-like
  // variable with ~10–30 degrees of freedom, a few % more.
  for (int i = 0; i < 8; ++i) {
    const double ratio = d.noise_variance(i) / (unit.sd(i) * unit.sd(i));
    EXPECT_GT(ratio, 0.75) << "channel " << i;
    EXPECT_LT(ratio, 1.05) << "channel " << i;
  }
  // The detected intervals calibrate the block, with the noise (R, c) estimated from their own
  // samples as `redlab calibrate --table-free` does: every parameter within 5 SE of the truth
  // (29 free parameters: P(any |z| > 5) ≈ 2e-5).
  std::vector<Eigen::MatrixXd> segments;
  for (const StillInterval& s : d.intervals) {
    segments.emplace_back(rec.samples.middleCols(s.begin, s.samples()));
  }
  const NoiseEstimate measured = estimate_noise(segments, kSampleRate_Hz);
  const TableFreeFit fit = fit_table_free(block, d.intervals, measured.model, nominal_options(8));
  const GaugeTruth t = truth_in_gauge(block, unit.A, unit.b, rec.f);
  EXPECT_TRUE(fit.converged);
  for (int i = 0; i < 8; ++i) {
    const ChannelFit& ch = fit.calibration.channels[static_cast<std::size_t>(i)];
    for (int k = 0; k < 4; ++k) {
      const double se = ch.se[static_cast<std::size_t>(k)];
      EXPECT_LE(std::abs(estimate(ch, k) - t.params[static_cast<std::size_t>(i)](k)), 5.0 * se + 1e-15)
          << "channel " << i << " " << kKindNames[k];
    }
  }
  std::printf("[ figures  ] detector → fit: χ²/dof %.2f (dof %d), noise c estimated %.2f…%.2f (true %.2f…%.2f)\n",
              fit.calibration.chi2 / fit.calibration.dof, fit.calibration.dof, measured.model.c.minCoeff(),
              measured.model.c.maxCoeff(), (1.0 + unit.phi.minCoeff()) / (1.0 - unit.phi.minCoeff()),
              (1.0 + unit.phi.maxCoeff()) / (1.0 - unit.phi.maxCoeff()));
}

TEST(StillIntervals, AnAllStillRecordingIsOneIntervalLessTheTrim) {
  const Block block = make_preset("triad");
  const Unit unit = make_unit(block, 95, NoiseKind::kCorrelatedCommonPhi);
  SimRng rng(96);
  ArNoise noise(unit, rng);
  Eigen::MatrixXd x(3, 1000);
  const Vec3 f = kGravity * Vec3(0.1, -0.2, 1.0).normalized();
  for (Eigen::Index t = 0; t < x.cols(); ++t) {
    x.col(t) = unit.A * f + unit.b + (t == 0 ? noise.current() : noise.next());
  }
  const StillDetection d = detect_still_intervals(x, kSampleRate_Hz);
  ASSERT_EQ(d.intervals.size(), 1U);
  EXPECT_EQ(d.intervals[0].begin, 25);  // the default trim, 0.25 s
  EXPECT_EQ(d.intervals[0].end, 975);   // the last window ends at the last sample
  const VecN expected = still_interval(x, 25, 975).mean;
  EXPECT_EQ(d.intervals[0].mean, expected);
  EXPECT_NEAR((d.intervals[0].mean - (unit.A * f + unit.b)).norm(), 0.0, 5.0);  // a few counts of noise
}

TEST(StillIntervals, DropsStillSegmentsShorterThanTheMinimum) {
  const Block block = make_preset("n4-octa");
  const Unit unit = make_unit(block, 97, NoiseKind::kIndependentUnequalPhi);
  SimRng rng(98);
  // Segments of 1.0–1.2 s: 0.5–0.7 s after 0.25 s off both ends, and a still run reaches at most
  // a window step plus the slow end of a turn (≤ 0.1 s) into the motion on either side, so every
  // interval is shorter than 1 s.
  const Recording rec = synthesise(unit, 12, rng, 1.0, 1.2);
  StillDetectorOptions o;
  EXPECT_TRUE(detect_still_intervals(rec.samples, kSampleRate_Hz, o).intervals.empty());
  o.min_duration_s = 0.3;
  EXPECT_EQ(detect_still_intervals(rec.samples, kSampleRate_Hz, o).intervals.size(), 12U);
}

TEST(StillIntervals, RejectsBadInputNamingTheValue) {
  const auto message = [](const Eigen::MatrixXd& x, double fs, StillDetectorOptions o) -> std::string {
    try {
      detect_still_intervals(x, fs, o);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "no error";
  };
  Eigen::MatrixXd x = Eigen::MatrixXd::Random(3, 400);
  EXPECT_NE(message(x, 0.0, {}).find("sample rate 0 Hz"), std::string::npos);
  EXPECT_NE(message(Eigen::MatrixXd::Random(3, 80), 100.0, {}).find("80 samples, fewer than two windows of 50"),
            std::string::npos);
  StillDetectorOptions o;
  o.window_s = 0.01;
  EXPECT_NE(message(x, 100.0, o).find("fewer than 2 samples"), std::string::npos);
  o = {};
  o.variance_ratio = 1.0;
  EXPECT_NE(message(x, 100.0, o).find("variance_ratio = 1"), std::string::npos);
  x(2, 123) = std::numeric_limits<double>::infinity();
  EXPECT_NE(message(x, 100.0, {}).find("sample 123 of channel 2 is not finite"), std::string::npos);
  EXPECT_THROW(still_interval(x, 10, 10), std::invalid_argument);
  EXPECT_THROW(still_interval(x, 10, 401), std::invalid_argument);
}

}  // namespace
}  // namespace redlab::estimators
