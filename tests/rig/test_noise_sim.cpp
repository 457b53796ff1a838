// Noise characterisation (estimators/noise.hpp) against the simulator's own sensor model: the
// 8-channel ADXL-203 board of `n4-octa` (default unit spread, so every channel has its own
// filter corner and sensitivity), level and at rest, sampled at 500 Hz for 120 s.
//
// The truth of channel k, from its model (rig/docs/sensor-models.md, accel_channel.cpp): the
// output filter state is an exactly discretised first-order process of stationary sd
// σ = density·√((π/2)·f_−3dB) (0.98 mg ≈ 12.8 counts), AR(1) with φ = e^{−Δt/τ}, plus the ADC's
// rounding, white with variance 1 count²/12 (sim_calibration.cpp adds the same LSB²/12). So
//   R = diag(σ² + 1/12)                                        (counts², independent channels)
//   c = 1 + 2wφ/(1 − φ),  w = σ²/(σ² + 1/12)
//   S₁(0) = (2/fs)·(σ²(1 + φ)/(1 − φ) + 1/12) = 2Rc/fs          (one-sided, counts²/Hz)
// S₁(0) is the sampled process's low-frequency density: the model's 110 µg/√Hz is the analog
// one, and sampling the 50 Hz pole at 500 Hz folds its noise above 250 Hz back in, so the
// sampled density is 110·√((πf/fs)·coth(πf/fs)) ≈ 111.8 µg/√Hz (+1.6 %).

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include "redlab/daq/raw_sample.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/noise.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/rig/sensor_board_model.hpp"

namespace redlab::rig {
namespace {


constexpr double kFs_Hz = 500.0;  // sample rate (Hz)
constexpr double kSeconds = 120.0;
constexpr double kRoom_degC = 25.0;
constexpr std::uint64_t kBoardSeed = 20240917;

struct ChannelTruth {
  double sigma_counts;          ///< filtered noise sd (counts)
  double phi;                   ///< AR(1) coefficient per sample
  double R;                     ///< counts²
  double c;
  double S1_counts2_per_Hz;     ///< one-sided low-frequency PSD of the samples
  double scale_counts_per_mps2; ///< true scale of the channel
  double analog_density_ug;     ///< the density the model was given (µg/√Hz)
  double f3dB_Hz;
};

/// Exact Allan variance of the model's samples at factor m (counts²): for window sums W of m
/// samples, (Var(W) − Cov(W₁, W₂))/m², with γ(0) = R and γ(k) = σ²φ^k.
double exact_avar(const ChannelTruth& t, long long m) {
  const double s2 = t.sigma_counts * t.sigma_counts;
  const auto gamma = [&](long long k) { return k == 0 ? t.R : s2 * std::pow(t.phi, static_cast<double>(k)); };
  double var_w = static_cast<double>(m) * t.R;
  for (long long k = 1; k < m; ++k) {
    var_w += 2.0 * static_cast<double>(m - k) * gamma(k);
  }
  double cov = 0.0;
  for (long long d = 1; d < 2 * m; ++d) {
    cov += static_cast<double>(std::min(d, 2 * m - d)) * gamma(d);
  }
  return (var_w - cov) / (static_cast<double>(m) * static_cast<double>(m));
}

struct Capture {
  Eigen::MatrixXd counts;  ///< 8 × N
  std::vector<ChannelTruth> truth;
};

const Capture& capture() {
  static const Capture cap = [] {
    const estimators::Block block = estimators::make_preset("n4-octa");
    SensorBoardConfig config;
    config.seed = kBoardSeed;
    SensorBoardModel board(block, std::vector<SensorModel>(4, SensorModel::kAdxl203), config);
    const double dt = 1.0 / kFs_Hz;
    const long n = static_cast<long>(kSeconds * kFs_Hz);
    Capture c;
    c.counts.resize(board.channel_count(), n);
    const Vec3 f_inB = kGravity * Vec3::UnitZ();  // level, at rest
    daq::RawSample raw;
    for (long k = 0; k < n; ++k) {
      EXPECT_EQ(board.sample(f_inB, kRoom_degC, dt, raw), SampleStatus::kOk);
      EXPECT_EQ(raw.status & daq::status_bit::kSaturated, 0);
      for (int ch = 0; ch < board.channel_count(); ++ch) {
        c.counts(ch, k) = static_cast<double>(raw.counts[static_cast<std::size_t>(ch)]);
      }
    }
    const double supply = board.supply_V();
    for (int ch = 0; ch < board.channel_count(); ++ch) {
      const AccelChannel& a = board.channel(ch);
      const double lsb_V = board.adc(ch).lsb_V(supply);
      const double sens_V_per_g = a.sensitivity_V_per_g(supply, kRoom_degC);
      ChannelTruth t;
      t.sigma_counts = a.noise_rms_g(supply) * sens_V_per_g / lsb_V;
      t.phi = std::exp(-dt / a.time_constant_s());
      const double s2 = t.sigma_counts * t.sigma_counts;
      const double q2 = 1.0 / 12.0;
      t.R = s2 + q2;
      t.c = 1.0 + 2.0 * s2 / t.R * t.phi / (1.0 - t.phi);
      t.S1_counts2_per_Hz = 2.0 / kFs_Hz * (s2 * (1.0 + t.phi) / (1.0 - t.phi) + q2);
      t.scale_counts_per_mps2 = sens_V_per_g / (lsb_V * kGravity);
      t.analog_density_ug = a.params().noise_density_g_rtHz * 1e6;  // supply = reference (5 V)
      t.f3dB_Hz = a.params().f3dB_Hz;
      c.truth.push_back(t);
    }
    return c;
  }();
  return cap;
}

TEST(NoiseSim, EstimatedRMatchesTheModelsRWithinItsSamplingError) {
  const Capture& cap = capture();
  const estimators::NoiseEstimate e = estimators::estimate_noise(cap.counts, kFs_Hz);
  const int C = static_cast<int>(cap.counts.rows());
  // z of the 36 distinct entries: the channels are independent, so the entries of R̂ are
  // uncorrelated with each other (Wishart/Bartlett) and Σz² is χ²_36; 99.9 % two-sided.
  double sum_z2 = 0.0;
  double max_z = 0.0;
  int entries = 0;
  for (int i = 0; i < C; ++i) {
    for (int j = i; j < C; ++j) {
      const double truth = i == j ? cap.truth[static_cast<std::size_t>(i)].R : 0.0;
      const double z = (e.model.R(i, j) - truth) / e.R_se(i, j);
      sum_z2 += z * z;
      max_z = std::max(max_z, std::abs(z));
      ++entries;
    }
  }
  std::printf("[ figures  ] R: %d entries, Σz² %.1f (χ²_36 99.9 %%: %.1f–%.1f), max |z| %.2f\n", entries, sum_z2,
              estimators::stats::chi2_threshold(0.9995, entries), estimators::stats::chi2_threshold(0.0005, entries),
              max_z);
  EXPECT_GT(sum_z2, estimators::stats::chi2_threshold(0.9995, entries));
  EXPECT_LT(sum_z2, estimators::stats::chi2_threshold(0.0005, entries));
  EXPECT_LT(max_z, 4.5);  // P(|z| > 4.5) = 7e-6 per entry
  // c against the model, per channel, 4 of its standard errors.
  for (int i = 0; i < C; ++i) {
    const ChannelTruth& t = cap.truth[static_cast<std::size_t>(i)];
    std::printf("[ figures  ] channel %d: f3dB %.1f Hz, R %.2f (truth %.2f ± %.2f), c %.3f (truth %.3f ± %.3f), "
                "window %d\n",
                i, t.f3dB_Hz, e.model.R(i, i), t.R, e.R_se(i, i), e.model.c(i), t.c, e.c_se(i),
                e.window[static_cast<std::size_t>(i)]);
    EXPECT_NEAR(e.model.c(i), t.c, 4.0 * e.c_se(i)) << "channel " << i;
    for (int j = 0; j < i; ++j) {
      // Correlation of independent channels: sd 1/√ν_eff.
      EXPECT_LT(std::abs(e.correlation(i, j)), 4.0 / std::sqrt(std::min(e.effective_dof(i), e.effective_dof(j))));
    }
  }
}

TEST(NoiseSim, SegmentMeansScatterAsRcOverN) {
  // What the calibration fit relies on: the mean of n samples has variance R_ii·c_i/n. Cut the
  // capture into 60 still segments of 2 s, estimate R and c from them (each segment's own mean
  // removed, as the wizard's positions), and compare the segment means' scatter about their grand
  // mean: Σ over 8 channels of Σ_s (x̄_s − x̄)²/(R̂ĉ/n) is χ² with 8·59 dof; 99.9 % two-sided.
  const Capture& cap = capture();
  constexpr int kSegments = 60;
  const Eigen::Index n = cap.counts.cols() / kSegments;
  std::vector<Eigen::MatrixXd> segs;
  for (int s = 0; s < kSegments; ++s) {
    segs.push_back(cap.counts.middleCols(s * n, n));
  }
  const estimators::NoiseEstimate e = estimators::estimate_noise(segs, kFs_Hz);
  double chi2 = 0.0;
  const int C = static_cast<int>(cap.counts.rows());
  for (int i = 0; i < C; ++i) {
    Eigen::VectorXd means(kSegments);
    for (int s = 0; s < kSegments; ++s) {
      means(s) = segs[static_cast<std::size_t>(s)].row(i).mean();
    }
    const double var_pred = e.model.R(i, i) * e.model.c(i) / static_cast<double>(n);
    const double ss = (means.array() - means.mean()).square().sum();
    std::printf("[ figures  ] channel %d: Var(segment mean) %.4f, R̂ĉ/n %.4f (c %.3f, truth %.3f)\n", i,
                ss / (kSegments - 1), var_pred, e.model.c(i), cap.truth[static_cast<std::size_t>(i)].c);
    chi2 += ss / var_pred;
  }
  const double dof = C * (kSegments - 1);
  std::printf("[ figures  ] segment means: χ² %.1f on %.0f dof\n", chi2, dof);
  EXPECT_GT(chi2, estimators::stats::chi2_threshold(0.9995, dof));
  EXPECT_LT(chi2, estimators::stats::chi2_threshold(0.0005, dof));
}

TEST(NoiseSim, AllanSlopeIsMinusHalfAtTheDensityTheModelWasGiven) {
  const Capture& cap = capture();
  const int C = static_cast<int>(cap.counts.rows());
  VecN scale(C);
  for (int i = 0; i < C; ++i) {
    scale(i) = cap.truth[static_cast<std::size_t>(i)].scale_counts_per_mps2;
  }
  estimators::NoiseCharacterisationOptions o;
  o.band_high_Hz = 5.0;  // a tenth of the 50 Hz corner
  const estimators::NoiseCharacterisation nc = estimators::characterise_noise(cap.counts, kFs_Hz, scale, o);
  int outside = 0;
  int checked = 0;
  for (int i = 0; i < C; ++i) {
    const ChannelTruth& t = cap.truth[static_cast<std::size_t>(i)];
    const estimators::ChannelNoiseFigures& f = nc.channels[static_cast<std::size_t>(i)];
    const estimators::AllanReadout& r = f.allan_readout;
    ASSERT_TRUE(r.white_found) << "channel " << i;
    const double to_ug = 1e6 / (t.scale_counts_per_mps2 * kGravity);
    const double sampled_ug = std::sqrt(t.S1_counts2_per_Hz) * to_ug;
    const double x = kPi * t.f3dB_Hz / kFs_Hz;
    const double aliasing = std::sqrt(x / std::tanh(x));  // √(Σ_k |H(k·fs)|²) of a single pole
    const double se_ug = std::sqrt(2.0) * r.white_sigma_1s_se * to_ug;
    std::printf("[ figures  ] channel %d: Allan range τ %.3f–%.1f s, slope %.4f ± %.4f, density %.2f ± %.2f µg/√Hz "
                "(sampled truth %.2f = %.1f × %.4f), PSD %.2f µg/√Hz (%d bins), bend %.2f ms\n",
                i, f.allan.tau_s[static_cast<std::size_t>(r.white_first)],
                f.allan.tau_s[static_cast<std::size_t>(r.white_last)], r.white_slope, r.white_slope_se,
                f.density_allan_ug_rtHz, se_ug, sampled_ug, t.analog_density_ug, aliasing, f.density_psd_ug_rtHz,
                f.psd.bins, 1e3 * r.white_bend_s);
    // The model's figure, through the sampling: S₁(0) is 110 µg/√Hz × the aliasing factor.
    EXPECT_NEAR(sampled_ug, t.analog_density_ug * aliasing, 1e-3 * sampled_ug);
    // Slope −1/2: the independence SE is ≈ √2 small for overlapping octaves; 4·√2·SE.
    EXPECT_NEAR(r.white_slope, -0.5, 4.0 * std::sqrt(2.0) * r.white_slope_se) << "channel " << i;
    // Level: the SE is an upper bound; 4 of it.
    EXPECT_NEAR(f.density_allan_ug_rtHz, sampled_ug, 4.0 * se_ug) << "channel " << i;
    // PSD over 0–5 Hz: the sampled PSD there is flat to 0.1 %; 4 sd of the band estimate.
    EXPECT_NEAR(f.density_psd_ug_rtHz / sampled_ug, 1.0, 4.0 * 0.5 * std::sqrt(2.0 / f.psd.dof) + 2e-3)
        << "channel " << i;
    // Every point from 5 filter time constants on (where ν's white approximation holds) follows
    // the model's exact Allan variance within its 99.9 % χ² interval.
    for (std::size_t k = 0; k < f.allan.tau_s.size(); ++k) {
      const double tau = f.allan.tau_s[k];
      if (tau < 5.0 / (2.0 * kPi * t.f3dB_Hz)) {
        continue;
      }
      const double nu = f.allan.edf[k];
      const double ratio = f.allan.adev[k] * f.allan.adev[k] / exact_avar(t, f.allan.factor[k]);
      const double lo = estimators::stats::chi2_threshold(0.9995, nu) / nu;
      const double hi = estimators::stats::chi2_threshold(0.0005, nu) / nu;
      outside += ratio < lo || ratio > hi ? 1 : 0;
      ++checked;
    }
  }
  std::printf("[ figures  ] Allan points from 5 τ_filter on outside their 99.9 %% interval: %d of %d\n", outside,
              checked);
  EXPECT_LE(outside, 2);  // expected 0.1 of ~100 (the points are correlated, not independent)
}

}  // namespace
}  // namespace redlab::rig
