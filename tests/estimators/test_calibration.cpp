// Table calibration (calibration.hpp): the reparametrisation's Jacobians against central
// differences, the plans, the fit against seeded simulations of an 8-channel block with known
// scales, biases, tilts and AR(1)-correlated noise (error/SE statistics, efficiency against the
// Cramér–Rao bound of predict_plan, outliers, misfit), the refusals of unobservable plans, and
// the D-optimal plan.
//
// The simulated unit: n4-octa (4 ADXL-203, 8 channels) at 1000 mV/g into a 16-bit ADC over
// ±3.2 V: 10240 counts/g = 1044 counts per m/s², with a 3 % spread; biases of ~250 counts
// (25 mg); tilts of 1° per direction; single-sample noise 9–14 counts (≈ 1 mg, the datasheet's
// 110 µg/√Hz over the output filter's ~80 Hz), correlated 0.3 between the two axes of a sensor
// and 0.1 otherwise; AR(1) with ρ from 0.4 to 0.6 per channel at 100 Hz, so c = (1+ρ)/(1−ρ)
// runs from 2.3 to 4; 10 s per position.
//
// Tolerances of the error/SE statistics (z = (estimate − truth)/SE, pooled over the 8 channels):
// the z of different channels correlate like their noise (0.3 or 0.1), so one seed's 8 values
// count as 64/Σρ_ik = 64/15.2 = 4.2 independent ones for the mean, and 64/Σρ_ik² = 7 for the
// spread. With 300 seeds: SE(mean) = 1/√(300·4.2) = 0.028 and SE(SD) = 1/√(2·300·7) = 0.015,
// so ±0.15 and ±0.12 are 5σ and 8σ (and still 2.6σ and 2.9σ if all channels were perfectly
// correlated). The efficiency ratio (RMS of error/CRB) has the SE of the SD: ±0.10 is 6σ.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Cholesky>

#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/random.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/estimators/types.hpp"
#include "calibration_sim.hpp"

namespace redlab::estimators {
namespace {

using namespace calibration_sim;

/// z statistics per parameter kind and the efficiency ratio RMS(error/CRB) per kind.
struct MonteCarlo {
  std::vector<Moments> z, eff, z_without_dof_factor;
  int outlier_flags{0}, residuals{0}, inflated{0};
  explicit MonteCarlo(int kinds)
      : z(static_cast<std::size_t>(kinds)), eff(static_cast<std::size_t>(kinds)),
        z_without_dof_factor(static_cast<std::size_t>(kinds)) {}
};

enum class NoiseKnowledge { kKnown, kEstimated };

MonteCarlo run_monte_carlo(const std::vector<Vec3>& plan, int seeds, bool quadratic, bool real_samples,
                           NoiseKnowledge knowledge, double noise_dof = 0.0) {
  const Block block = make_preset("n4-octa");
  const int n = block.channel_count();
  const int kinds = quadratic ? 5 : 4;
  MonteCarlo mc(kinds);
  CalibrationFitOptions options;
  options.quadratic = quadratic;
  for (int seed = 0; seed < seeds; ++seed) {
    const std::uint64_t s = derive_seed(0xca1b, static_cast<std::uint64_t>(seed), plan.size());
    const TrueUnit u = make_unit(block, s, quadratic);
    SimRng rng(derive_seed(s, 2));
    const std::vector<PositionMean> positions = simulate(u, plan, rng, real_samples);
    NoiseModel told = u.noise;
    if (knowledge == NoiseKnowledge::kEstimated) {
      // Each channel's variance estimated with ν degrees of freedom: R_ii·χ²(ν)/ν, independent
      // per channel, the correlations kept (a full Wishart R with ν < 8 would be singular).
      VecN scale(n);
      for (int c = 0; c < n; ++c) {
        double chi2 = 0.0;
        for (int k = 0; k < static_cast<int>(noise_dof); ++k) {
          const double x = rng.normal();
          chi2 += x * x;
        }
        scale(c) = std::sqrt(chi2 / noise_dof);
      }
      told.R = u.R.cwiseProduct(scale * scale.transpose());
      told.dof = noise_dof;
    }
    const CalibrationFit fit = fit_calibration(block, positions, told, options);
    const PlanPrediction crb = predict_plan(block, plan, kSecondsEach, u.noise, u.scales(), quadratic);
    for (int c = 0; c < n; ++c) {
      const ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
      for (int kind = 0; kind < kinds; ++kind) {
        const double err = estimate(ch, kind) - u.truth(c, kind);
        mc.z[static_cast<std::size_t>(kind)].add(err / ch.se[static_cast<std::size_t>(kind)]);
        mc.z_without_dof_factor[static_cast<std::size_t>(kind)].add(err * fit.noise_dof_factor /
                                                                     ch.se[static_cast<std::size_t>(kind)]);
        const double crb_se = crb.se[static_cast<std::size_t>(c)][static_cast<std::size_t>(kind)];
        mc.eff[static_cast<std::size_t>(kind)].add(err / crb_se);
      }
      mc.outlier_flags += static_cast<int>(ch.outliers.size());
      mc.residuals += fit.positions;
    }
    mc.inflated += fit.se_inflation > 1.0 ? 1 : 0;
  }
  return mc;
}

void expect_standard_normal(const MonteCarlo& mc, const std::string& what, double mean_tol, double sd_tol,
                            bool check_efficiency) {
  for (std::size_t kind = 0; kind < mc.z.size(); ++kind) {
    const Moments& z = mc.z[kind];
    std::printf("[ figures  ] %s, %-9s: z mean %+.3f, z SD %.3f, MC RMS error / CRB %.3f (n = %d)\n", what.c_str(),
                kKindNames[kind], z.mean(), z.sd(), mc.eff[kind].rms(), z.count);
    EXPECT_NEAR(z.mean(), 0.0, mean_tol) << what << ", " << kKindNames[kind];
    EXPECT_NEAR(z.sd(), 1.0, sd_tol) << what << ", " << kKindNames[kind];
    if (check_efficiency) {
      EXPECT_NEAR(mc.eff[kind].rms(), 1.0, 0.10) << what << ", " << kKindNames[kind];
    }
  }
}

/// f_inB of a block on a roll (about x) then pitch (about y) table: f_inB = R_BtoWᵀ·g·e_z.
Vec3 table_f_inB(double roll_deg, double pitch_deg) {
  const Mat3 R_BtoW = (Eigen::AngleAxisd(roll_deg * kDegToRad, Vec3::UnitX()) *
                       Eigen::AngleAxisd(pitch_deg * kDegToRad, Vec3::UnitY()))
                          .toRotationMatrix();
  return R_BtoW.transpose() * (kGravity * Vec3::UnitZ());
}

std::vector<Vec3> table_candidates(double roll_limit_deg, double pitch_limit_deg, double step_deg) {
  std::vector<Vec3> f;
  for (double roll = -roll_limit_deg; roll <= roll_limit_deg + 1e-9; roll += step_deg) {
    for (double pitch = -pitch_limit_deg; pitch <= pitch_limit_deg + 1e-9; pitch += step_deg) {
      f.push_back(table_f_inB(roll, pitch));
    }
  }
  return f;
}

NoiseModel white_noise(const Block& block) {
  NoiseModel noise;
  noise.R = unit_covariance(block);
  noise.c = VecN::Constant(block.channel_count(), 3.0);
  noise.sample_rate_Hz = kSampleRate_Hz;
  return noise;
}

// ---------------------------------------------------------------------------------------------

TEST(CalibrationJacobians, AxisParametersMatchCentralDifferences) {
  const Block block = make_preset("n4-octa");
  SimRng rng(7);
  for (int c = 0; c < block.channel_count(); ++c) {
    const Vec3& n0 = block.axis_inB(c);
    const Vec3 a = kNominalScale * (n0 + 0.05 * Vec3(rng.normal(), rng.normal(), rng.normal()));
    const Mat3 J = axis_parameters_jacobian(a, n0);
    const double h = 1e-5 * a.norm();
    for (int k = 0; k < 3; ++k) {
      Vec3 ap = a;
      Vec3 am = a;
      ap(k) += h;
      am(k) -= h;
      const AxisParameters p = axis_parameters(ap, n0);
      const AxisParameters m = axis_parameters(am, n0);
      const Vec3 numeric((p.scale_counts_per_mps2 - m.scale_counts_per_mps2) / (2 * h),
                         (p.tilt_u_rad - m.tilt_u_rad) / (2 * h), (p.tilt_w_rad - m.tilt_w_rad) / (2 * h));
      // Central differences: truncation O(h²·|f'''|) ~ 1e-10 relative, rounding ε·|f|/h ~ 1e-11.
      EXPECT_LT((J.col(k) - numeric).norm(), 1e-8 * J.col(k).norm() + 1e-12) << "channel " << c << ", a_" << k;
    }
  }
}

TEST(CalibrationJacobians, QuadraticModelGradientMatchesCentralDifferences) {
  SimRng rng(11);
  for (int trial = 0; trial < 20; ++trial) {
    Vec<5> theta;
    theta << kNominalScale * Vec3(rng.normal(), rng.normal(), rng.normal()), 200.0 * rng.normal(), rng.normal();
    const Vec3 f = kGravity * Vec3(rng.normal(), rng.normal(), rng.normal()).normalized();
    const Vec<5> g = quadratic_channel_gradient(theta, f);
    for (int k = 0; k < 5; ++k) {
      const double h = 1e-6 * std::max(1.0, std::abs(theta(k)));
      Vec<5> tp = theta;
      Vec<5> tm = theta;
      tp(k) += h;
      tm(k) -= h;
      const double numeric = (quadratic_channel_output(tp, f) - quadratic_channel_output(tm, f)) / (2 * h);
      EXPECT_NEAR(g(k), numeric, 1e-6 * std::max(1.0, std::abs(g(k)))) << "trial " << trial << ", θ_" << k;
    }
  }
}

TEST(CalibrationPlans, TumblePlansAreOneGAndIsotropic) {
  for (const int n : {6, 12, 24}) {
    const std::vector<Vec3> f = tumble_plan_f_inB(n);
    ASSERT_EQ(static_cast<int>(f.size()), n);
    Vec3 sum = Vec3::Zero();
    Mat3 second = Mat3::Zero();
    for (const Vec3& v : f) {
      EXPECT_NEAR(v.norm(), kGravity, 1e-12);
      sum += v;
      second += v * v.transpose();
    }
    EXPECT_LT(sum.norm(), 1e-12);
    EXPECT_LT((second - (n * kGravity * kGravity / 3.0) * Mat3::Identity()).norm(), 1e-9) << n;
    for (std::size_t i = 0; i < f.size(); ++i) {
      for (std::size_t j = i + 1; j < f.size(); ++j) {
        EXPECT_GT((f[i] - f[j]).norm(), 1.0) << "plan " << n << " repeats a position";
      }
    }
  }
  EXPECT_EQ(tumble_plan_f_inB(6)[0], kGravity * Vec3::UnitX());  // "+x up"
  EXPECT_THROW(tumble_plan_f_inB(8), std::invalid_argument);
}

TEST(CalibrationPlans, TiltBasisIsRightHandedAndHorizontal) {
  const Block block = make_preset("n4-octa");
  std::vector<Vec3> axes;
  for (int c = 0; c < block.channel_count(); ++c) {
    axes.push_back(block.axis_inB(c));
  }
  axes.push_back(Vec3::UnitZ());
  axes.push_back(-Vec3::UnitZ());
  for (const Vec3& n0 : axes) {
    const auto [u, w] = tilt_basis(n0);
    EXPECT_NEAR(u.norm(), 1.0, 1e-14);
    EXPECT_NEAR(w.norm(), 1.0, 1e-14);
    EXPECT_NEAR(u.dot(n0), 0.0, 1e-14);
    EXPECT_NEAR(w.dot(n0), 0.0, 1e-14);
    EXPECT_LT((u.cross(w) - n0).norm(), 1e-14);
    if (std::abs(n0.z()) <= 0.9) {
      EXPECT_NEAR(u.z(), 0.0, 1e-14);  // horizontal
      EXPECT_GE(w.z(), 0.0);           // up the slope
    }
  }
}

TEST(CalibrationFit, RecoversTheParametersExactlyFromNoiselessMeans) {
  const Block block = make_preset("n4-octa");
  for (const bool quadratic : {false, true}) {
    const TrueUnit u = make_unit(block, 42, quadratic);
    const std::vector<Vec3> plan = tumble_plan_f_inB(24);
    std::vector<PositionMean> positions;
    for (const Vec3& f : plan) {
      PositionMean p;
      p.f_inB = f;
      p.samples = kSamplesEach;
      p.mean.resize(block.channel_count());
      for (int c = 0; c < block.channel_count(); ++c) {
        p.mean(c) = u.output(c, f);
      }
      positions.push_back(p);
    }
    CalibrationFitOptions options;
    options.quadratic = quadratic;
    const CalibrationFit fit = fit_calibration(block, positions, u.noise, options);
    EXPECT_EQ(fit.quadratic, quadratic);
    EXPECT_EQ(fit.positions, 24);
    EXPECT_EQ(fit.dof, block.channel_count() * (24 - (quadratic ? 5 : 4)));
    EXPECT_LT(fit.chi2, 1e-12);
    EXPECT_EQ(fit.se_inflation, 1.0);
    for (int c = 0; c < block.channel_count(); ++c) {
      const ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
      const auto i = static_cast<std::size_t>(c);
      EXPECT_NEAR(ch.scale_counts_per_mps2, u.k[i], 1e-9 * u.k[i]);
      EXPECT_NEAR(ch.bias_counts, u.b[i], 1e-8);
      EXPECT_NEAR(ch.tilt_u_rad, u.tu[i], 1e-12);
      EXPECT_NEAR(ch.tilt_w_rad, u.tw[i], 1e-12);
      EXPECT_NEAR(ch.quadratic_counts_per_mps2_2, u.q[i], 1e-10);
      EXPECT_LT((ch.axis_inB - u.n[i]).norm(), 1e-12);
      EXPECT_NEAR(ch.misalignment_rad, std::acos(std::min(1.0, u.n[i].dot(block.axis_inB(c)))), 1e-7);
      EXPECT_EQ(ch.se.size(), quadratic ? 5U : 4U);
      EXPECT_EQ(ch.cov.rows(), quadratic ? 5 : 4);
      EXPECT_LT(ch.residual_rms_counts, 1e-8);
      EXPECT_TRUE(ch.outliers.empty());
    }
    const Block calibrated = fit.calibrated_block(block);
    for (int c = 0; c < block.channel_count(); ++c) {
      EXPECT_LT((calibrated.axis_inB(c) - u.n[static_cast<std::size_t>(c)]).norm(), 1e-12);
    }
    EXPECT_EQ(calibrated.name(), block.name());
  }
}

TEST(CalibrationFit, StandardErrorsEqualThePlanPredictionAtNominal) {
  // Noiseless data of a unit at its nominal parameters: the fit's covariance (rules 2–3, at the
  // estimate) and predict_plan's bound are the same numbers by two code paths.
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = white_noise(block);
  const VecN scales = VecN::Constant(block.channel_count(), kNominalScale);
  for (const int n : {6, 12, 24}) {
    const std::vector<Vec3> plan = tumble_plan_f_inB(n);
    std::vector<PositionMean> positions;
    for (const Vec3& f : plan) {
      PositionMean p;
      p.f_inB = f;
      p.samples = kSamplesEach;
      p.mean.resize(block.channel_count());
      for (int c = 0; c < block.channel_count(); ++c) {
        p.mean(c) = kNominalScale * block.axis_inB(c).dot(f);
      }
      positions.push_back(p);
    }
    const bool quadratic = n != 6;  // the 6-position plan cannot separate q on S1.a (see the refusals)
    for (const bool q : quadratic ? std::vector<bool>{false, true} : std::vector<bool>{false}) {
      CalibrationFitOptions options;
      options.quadratic = q;
      const CalibrationFit fit = fit_calibration(block, positions, noise, options);
      const PlanPrediction pred = predict_plan(block, plan, kSecondsEach, noise, scales, q);
      for (int c = 0; c < block.channel_count(); ++c) {
        for (std::size_t k = 0; k < fit.channels[static_cast<std::size_t>(c)].se.size(); ++k) {
          EXPECT_NEAR(fit.channels[static_cast<std::size_t>(c)].se[k], pred.se[static_cast<std::size_t>(c)][k],
                      1e-9 * pred.se[static_cast<std::size_t>(c)][k])
              << "plan " << n << ", channel " << c << ", " << kKindNames[k];
        }
      }
    }
  }
}

TEST(CalibrationFit, ErrorsOverStandardErrorsAreStandardNormalAndEfficient) {
  for (const int n : {6, 24}) {
    const MonteCarlo mc = run_monte_carlo(tumble_plan_f_inB(n), 300, false, false, NoiseKnowledge::kKnown);
    expect_standard_normal(mc, std::to_string(n) + "-position, known noise", 0.15, 0.12, true);
    std::printf("[ figures  ] %d-position: %d outlier flags in %d clean residuals, %d of 300 fits inflated\n", n,
                mc.outlier_flags, mc.residuals, mc.inflated);
    // Each standardised residual is exactly N(0, 1), so |z| > 3.29 has probability 0.001; rule 4
    // also asks it to stand out from the others' scatter, which only lowers the rate. Bound: the
    // Poisson count at 0.001 plus 5 of its SDs (the flags of correlated channels cluster a little).
    const double expected = 1e-3 * mc.residuals;
    EXPECT_LE(mc.outlier_flags, expected + 5.0 * std::sqrt(expected)) << n << "-position";
    // The misfit test has false-alarm probability 0.001 per fit: P(≥ 4 of 300) = 3e-4.
    EXPECT_LE(mc.inflated, 3) << n << "-position";
  }
}

TEST(CalibrationFit, StandardErrorsStayHonestWithEstimatedNoise) {
  // Variances estimated with ν = 6: error/SE without rule 6 is Student-t(6), SD √(6/4) = 1.22.
  for (const int n : {6, 24}) {
    const MonteCarlo mc = run_monte_carlo(tumble_plan_f_inB(n), 300, false, false, NoiseKnowledge::kEstimated, 6.0);
    // t(6)'s heavier tails (kurtosis 6 after scaling) make the spread's SE √(5/2100)/2 = 0.025:
    // ±0.12 is 5σ. The mean's SE is as with known noise.
    expect_standard_normal(mc, std::to_string(n) + "-position, variances estimated (dof 6)", 0.15, 0.12, false);
    for (std::size_t kind = 0; kind < mc.z.size(); ++kind) {
      // Without the factor: SD 1.22, its SE √(11.25/2100)/(2·1.22) = 0.03; ±0.12 is 4σ.
      std::printf("[ figures  ] %d-position, dof 6, %-7s: z SD without the dof factor %.3f (t(6): 1.225)\n", n,
                  kKindNames[kind], mc.z_without_dof_factor[kind].sd());
      EXPECT_NEAR(mc.z_without_dof_factor[kind].sd(), std::sqrt(1.5), 0.12) << kKindNames[kind];
    }
  }
}

TEST(CalibrationFit, StandardErrorsAreHonestOnRealAr1Samples) {
  // 200 seeds of 6 positions × 1000 AR(1) samples: SE(mean) = 1/√(200·4.2) = 0.035, SE(SD) = 0.019;
  // ±0.15 and ±0.12 are 4σ and 6σ. The fit is told the asymptotic c = (1+ρ)/(1−ρ); the exact
  // finite-N factor differs by 0.1 %.
  const MonteCarlo mc = run_monte_carlo(tumble_plan_f_inB(6), 200, false, true, NoiseKnowledge::kKnown);
  expect_standard_normal(mc, "6-position, AR(1) samples", 0.15, 0.12, true);
}

TEST(CalibrationFit, QuadraticFitIsHonestAndEfficient) {
  // 200 seeds: SE(mean) = 0.035, SE(SD) = 0.019; tolerances as above (4σ, 6σ).
  const MonteCarlo mc = run_monte_carlo(tumble_plan_f_inB(24), 200, true, false, NoiseKnowledge::kKnown);
  expect_standard_normal(mc, "24-position, quadratic", 0.15, 0.12, true);
}

TEST(CalibrationFit, FlagsAndRemovesAGrossErrorOnOnePosition) {
  const Block block = make_preset("n4-octa");
  const std::vector<Vec3> plan = tumble_plan_f_inB(24);
  constexpr int kBadChannel = 2;
  constexpr int kBadPosition = 5;
  int others_flagged = 0;
  Moments z_bad;
  for (int seed = 0; seed < 50; ++seed) {
    const TrueUnit u = make_unit(block, 1000 + seed, false);
    SimRng rng(derive_seed(77, static_cast<std::uint64_t>(seed)));
    std::vector<PositionMean> positions = simulate(u, plan, rng, false);
    const double sd_mean = std::sqrt(u.noise.R(kBadChannel, kBadChannel) * u.noise.c(kBadChannel) / kSamplesEach);
    positions[kBadPosition].mean(kBadChannel) += 50.0 * sd_mean;
    const CalibrationFit fit = fit_calibration(block, positions, u.noise);
    const std::vector<int>& flagged = fit.channels[kBadChannel].outliers;
    EXPECT_NE(std::find(flagged.begin(), flagged.end(), kBadPosition), flagged.end()) << "seed " << seed;
    others_flagged += static_cast<int>(flagged.size()) - 1;
    EXPECT_GT(fit.channels[kBadChannel].standardised_residuals[kBadPosition], 40.0);
    for (int c = 0; c < block.channel_count(); ++c) {
      if (c != kBadChannel) {
        others_flagged += static_cast<int>(fit.channels[static_cast<std::size_t>(c)].outliers.size());
      }
    }
    // Removed, so the bad channel's estimates stay within their errors.
    for (int kind = 0; kind < 4; ++kind) {
      z_bad.add((estimate(fit.channels[kBadChannel], kind) - u.truth(kBadChannel, kind)) /
                fit.channels[kBadChannel].se[static_cast<std::size_t>(kind)]);
    }
    EXPECT_EQ(fit.se_inflation, 1.0) << "seed " << seed;
  }
  std::printf("[ figures  ] gross error: flagged 50/50, z of the bad channel after removal: mean %+.3f SD %.3f; %d "
              "false flags on the clean residuals\n",
              z_bad.mean(), z_bad.sd(), others_flagged);
  // 50 seeds × 191 clean residuals at ≤ 0.001: ≤ 9.6 expected.
  EXPECT_LE(others_flagged, 9.6 + 5.0 * std::sqrt(9.6));
  // 200 z values: the mean's SE is 0.07 (4 kinds of one channel are correlated: bound 0.14).
  EXPECT_NEAR(z_bad.mean(), 0.0, 0.45);
  EXPECT_NEAR(z_bad.sd(), 1.0, 0.25);
}

TEST(CalibrationFit, SixPositionPlanFlagsBothPositionsOfAnIndistinguishablePair) {
  // With 6 positions the residuals of +x up and −x up are identical: a gross error in either
  // shows in both, so both are flagged and neither is removed.
  const Block block = make_preset("n4-octa");
  const TrueUnit u = make_unit(block, 5, false);
  SimRng rng(5);
  std::vector<PositionMean> positions = simulate(u, tumble_plan_f_inB(6), rng, false);
  positions[2].mean(4) += 50.0 * std::sqrt(u.noise.R(4, 4) * u.noise.c(4) / kSamplesEach);  // +y up, S3.a
  const CalibrationFit fit = fit_calibration(block, positions, u.noise);
  EXPECT_EQ(fit.channels[4].outliers, (std::vector<int>{2, 3}));
  EXPECT_NEAR(fit.channels[4].standardised_residuals[2], fit.channels[4].standardised_residuals[3], 1e-6);
  EXPECT_GT(fit.se_inflation, 1.0);  // kept, so the misfit shows in χ²
}

TEST(CalibrationFit, InflatesStandardErrorsWhenTheTableLimitsTheFit) {
  // The table's attitude errs by 0.02° per position (random axis): ~2 counts on a channel, 4× the
  // noise of a mean. The fit, told the nominal f, sees χ²/dof ≫ 1 and inflates.
  const Block block = make_preset("n4-octa");
  const std::vector<Vec3> plan = tumble_plan_f_inB(24);
  Moments z_raw;
  Moments z_inflated;
  int inflated = 0;
  constexpr int kSeeds = 100;
  for (int seed = 0; seed < kSeeds; ++seed) {
    const TrueUnit u = make_unit(block, 5000 + seed, false);
    SimRng rng(derive_seed(99, static_cast<std::uint64_t>(seed)));
    std::vector<Vec3> true_f;
    for (const Vec3& f : plan) {
      const Vec3 axis = Vec3(rng.normal(), rng.normal(), rng.normal()).normalized();
      true_f.push_back(Eigen::AngleAxisd(0.02 * kDegToRad * rng.normal(), axis).toRotationMatrix() * f);
    }
    const std::vector<PositionMean> positions = simulate(u, plan, rng, false, &true_f);
    const CalibrationFit fit = fit_calibration(block, positions, u.noise);
    inflated += fit.se_inflation > 1.0 ? 1 : 0;
    for (int c = 0; c < block.channel_count(); ++c) {
      const ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
      for (int kind = 0; kind < 4; ++kind) {
        const double err = estimate(ch, kind) - u.truth(c, kind);
        z_inflated.add(err / ch.se[static_cast<std::size_t>(kind)]);
        z_raw.add(err * fit.se_inflation / ch.se[static_cast<std::size_t>(kind)]);
      }
    }
  }
  std::printf("[ figures  ] table errors 0.02 deg: %d/%d fits inflated; z SD %.2f without, %.2f with inflation\n",
              inflated, kSeeds, z_raw.sd(), z_inflated.sd());
  EXPECT_EQ(inflated, kSeeds);
  EXPECT_GT(z_raw.sd(), 2.0);
  // The inflation is one factor for all channels and kinds, so it is honest on average, not per
  // parameter: the pooled spread lands near 1 (measured 1.09; the channels' excess differs with
  // their axes, so no tighter claim is made).
  EXPECT_NEAR(z_inflated.sd(), 1.0, 0.25);
}

TEST(CalibrationPlans, RefusesAPlanWithEveryPositionLevel) {
  const Block block = make_preset("n4-octa");
  const std::vector<Vec3> level(6, kGravity * Vec3::UnitZ());
  try {
    check_plan(block, level);
    FAIL() << "an all-level plan was accepted";
  } catch (const CalibrationPlanError& e) {
    EXPECT_EQ(e.channel(), 0);
    EXPECT_EQ(e.parameter(), kBias);
    const std::string what = e.what();
    EXPECT_NE(what.find("channel 1 (S1.a)"), std::string::npos) << what;
    EXPECT_NE(what.find("cannot separate the bias from the scale"), std::string::npos) << what;
    EXPECT_NE(what.find("add positions where it points up and down"), std::string::npos) << what;
    std::printf("[ message  ] %s\n", what.c_str());
  }
  // The fit refuses the same way before fitting.
  const TrueUnit u = make_unit(block, 1, false);
  SimRng rng(1);
  EXPECT_THROW(fit_calibration(block, simulate(u, level, rng, false), u.noise), CalibrationPlanError);
}

TEST(CalibrationPlans, RefusesAPlanWithOnlyZUpAndDown) {
  const Block block = make_preset("n4-octa");
  const std::vector<Vec3> plan{kGravity * Vec3::UnitZ(), -kGravity * Vec3::UnitZ(), kGravity * Vec3::UnitZ(),
                               -kGravity * Vec3::UnitZ()};
  try {
    check_plan(block, plan);
    FAIL() << "a ±z plan was accepted";
  } catch (const CalibrationPlanError& e) {
    EXPECT_EQ(e.channel(), 0);
    EXPECT_TRUE(e.parameter() == kTiltU || e.parameter() == kTiltW);
    const std::string what = e.what();
    EXPECT_NE(what.find("channel 1 (S1.a)"), std::string::npos) << what;
    EXPECT_NE(what.find("cannot resolve the axis's tilt"), std::string::npos) << what;
    EXPECT_NE(what.find("differ only along one line, (0, 0, 1)"), std::string::npos) << what;
    std::printf("[ message  ] %s\n", what.c_str());
  }
}

TEST(CalibrationPlans, RefusesAQuadraticWhereAnAxisSeesTwoValues) {
  // n4-octa's first axes are (±1, ±1, 1)/√3: in the 6-position plan they see only ±g/√3.
  const Block block = make_preset("n4-octa");
  EXPECT_NO_THROW(check_plan(block, tumble_plan_f_inB(6), false));
  try {
    check_plan(block, tumble_plan_f_inB(6), true);
    FAIL() << "a quadratic with two values of s was accepted";
  } catch (const CalibrationPlanError& e) {
    EXPECT_EQ(e.channel(), 0);
    EXPECT_EQ(e.parameter(), kQuadratic);
    const std::string what = e.what();
    EXPECT_NE(what.find("channel 1 (S1.a)"), std::string::npos) << what;
    EXPECT_NE(what.find("quadratic term"), std::string::npos) << what;
    EXPECT_NE(what.find("only 2 distinct specific forces (-5.662 and 5.662 m/s²)"), std::string::npos) << what;
    std::printf("[ message  ] %s\n", what.c_str());
  }
  EXPECT_NO_THROW(check_plan(block, tumble_plan_f_inB(12), true));
  EXPECT_NO_THROW(check_plan(block, tumble_plan_f_inB(24), true));
}

TEST(CalibrationPlans, RefusesAScaleOnAnAxisThatIsAlwaysHorizontal) {
  // A triad turned only about x: the x axis is horizontal at every position.
  const Block triad = make_preset("triad");
  std::vector<Vec3> plan;
  for (const double roll : {0.0, 90.0, 180.0, 270.0, 45.0}) {
    plan.push_back(table_f_inB(roll, 0.0));
  }
  try {
    check_plan(triad, plan);
    FAIL() << "a plan with x always horizontal was accepted";
  } catch (const CalibrationPlanError& e) {
    EXPECT_EQ(e.channel(), 0);
    EXPECT_EQ(e.parameter(), kScale);
    EXPECT_NE(std::string(e.what()).find("sees no specific force"), std::string::npos) << e.what();
  }
}

TEST(CalibrationPlans, PredictionScalesWithDwellAndNoise) {
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = white_noise(block);
  const VecN scales = VecN::Constant(block.channel_count(), kNominalScale);
  const PlanPrediction p10 = predict_plan(block, tumble_plan_f_inB(24), 10.0, noise, scales);
  const PlanPrediction p40 = predict_plan(block, tumble_plan_f_inB(24), 40.0, noise, scales);
  for (int c = 0; c < block.channel_count(); ++c) {
    for (std::size_t k = 0; k < 4; ++k) {
      EXPECT_NEAR(p40.se[static_cast<std::size_t>(c)][k], 0.5 * p10.se[static_cast<std::size_t>(c)][k],
                  1e-12 * p10.se[static_cast<std::size_t>(c)][k]);
    }
  }
  // Four times the data: each of the 8 channels' 4×4 information grows by 4.
  EXPECT_NEAR(p40.log_det_information - p10.log_det_information, 8 * 4 * std::log(4.0), 1e-9);
  EXPECT_NEAR(p40.trace_covariance, p10.trace_covariance / 4.0, 1e-12 * p10.trace_covariance);
  // The 6-position plan: the bias of a skewed axis comes from 6 means of sd σ/√N: SE = σ/√(6N).
  const PlanPrediction p6 = predict_plan(block, tumble_plan_f_inB(6), 10.0, noise, scales);
  const double sigma_mean = std::sqrt(noise.R(0, 0) * noise.c(0) / (10.0 * kSampleRate_Hz));
  EXPECT_NEAR(p6.se[0][kBias], sigma_mean / std::sqrt(6.0), 1e-12);
  std::printf("[ figures  ] 6-position, 10 s, S1.a: SE scale %.4f counts/(m/s²), bias %.4f counts, "
              "tilts %.2e, %.2e rad\n",
              p6.se[0][kScale], p6.se[0][kBias], p6.se[0][kTiltU], p6.se[0][kTiltW]);
}

TEST(OptimalPlan, MatchesTheSixPositionPlanForSixPositions) {
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = white_noise(block);
  const VecN scales = VecN::Constant(block.channel_count(), kNominalScale);
  const std::vector<Vec3> candidates = table_candidates(180.0, 90.0, 15.0);
  const OptimalPlan plan = optimal_plan(block, candidates, 6, kSecondsEach, noise, scales);
  const PlanPrediction six = predict_plan(block, tumble_plan_f_inB(6), kSecondsEach, noise, scales);
  std::printf("[ figures  ] D-criterion, 6 positions: optimal %.6f, 6-position plan %.6f\n",
              plan.prediction.log_det_information, six.log_det_information);
  ASSERT_EQ(plan.chosen.size(), 6U);
  EXPECT_GE(plan.prediction.log_det_information, six.log_det_information - 1e-9);
  EXPECT_TRUE(std::is_sorted(plan.chosen.begin(), plan.chosen.end()));
  // Deterministic.
  EXPECT_EQ(optimal_plan(block, candidates, 6, kSecondsEach, noise, scales).chosen, plan.chosen);
  // For 12 and 24 positions, from the grid and the tumble's own attitudes, it is a local optimum:
  // at least 99.9 % of the tumble plan's D-efficiency (det ratio to the 1/p per channel), and
  // with q, where the tumble is not optimal, better.
  for (const int n : {12, 24}) {
    std::vector<Vec3> with_tumble = candidates;
    for (const Vec3& f : tumble_plan_f_inB(n)) {
      with_tumble.push_back(f);
    }
    for (const bool q : {false, true}) {
      const OptimalPlan opt = optimal_plan(block, with_tumble, n, kSecondsEach, noise, scales, q);
      const PlanPrediction tumble = predict_plan(block, tumble_plan_f_inB(n), kSecondsEach, noise, scales, q);
      const double efficiency = std::exp((opt.prediction.log_det_information - tumble.log_det_information) /
                                         (block.channel_count() * (q ? 5 : 4)));
      std::printf("[ figures  ] D-criterion, %d positions%s: optimal %.4f, tumble plan %.4f, D-efficiency %.5f\n", n,
                  q ? ", q" : "", opt.prediction.log_det_information, tumble.log_det_information, efficiency);
      EXPECT_GE(efficiency, q ? 1.0 : 0.999) << n << (q ? " with q" : "");
    }
  }
}

TEST(OptimalPlan, FindsAnObservablePlanWithinTheTableLimits) {
  // Roll and pitch within ±45°: no axis of the block ever points down, yet the cap of directions
  // is not planar, so every parameter is observable.
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = white_noise(block);
  const VecN scales = VecN::Constant(block.channel_count(), kNominalScale);
  const std::vector<Vec3> candidates = table_candidates(45.0, 45.0, 5.0);
  const OptimalPlan plan = optimal_plan(block, candidates, 8, kSecondsEach, noise, scales);
  std::vector<Vec3> f;
  for (const int j : plan.chosen) {
    f.push_back(candidates[static_cast<std::size_t>(j)]);
    EXPECT_GT(f.back().z(), 0.0);
  }
  EXPECT_NO_THROW(check_plan(block, f));
  const PlanPrediction six = predict_plan(block, tumble_plan_f_inB(6), kSecondsEach, noise, scales);
  for (std::size_t k = 0; k < 4; ++k) {
    EXPECT_TRUE(std::isfinite(plan.prediction.se[0][k]));
    std::printf("[ figures  ] ±45° table, 8 positions, S1.a %-6s SE %.3e (6-position plan %.3e)\n", kKindNames[k],
                plan.prediction.se[0][k], six.se[0][k]);
  }
  // Fitting data from that plan works and is honest on one seed (|z| < 4.5 for all 32).
  const TrueUnit u = make_unit(block, 3, false);
  SimRng rng(3);
  const CalibrationFit fit = fit_calibration(block, simulate(u, f, rng, false), u.noise);
  for (int c = 0; c < block.channel_count(); ++c) {
    for (int kind = 0; kind < 4; ++kind) {
      const ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
      EXPECT_LT(std::abs(estimate(ch, kind) - u.truth(c, kind)), 4.5 * ch.se[static_cast<std::size_t>(kind)]);
    }
  }
}

TEST(OptimalPlan, RefusesClearlyWhenNoCandidatePlanIsObservable) {
  // Roll only (pitch 0): every specific force lies in the y–z plane.
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = white_noise(block);
  const VecN scales = VecN::Constant(block.channel_count(), kNominalScale);
  const std::vector<Vec3> candidates = table_candidates(45.0, 0.0, 5.0);
  try {
    optimal_plan(block, candidates, 8, kSecondsEach, noise, scales);
    FAIL() << "a roll-only candidate set was accepted";
  } catch (const CalibrationPlanError& e) {
    const std::string what = e.what();
    EXPECT_EQ(what.rfind("no plan from these candidates can calibrate the block: channel 1 (S1.a)", 0), 0U) << what;
    EXPECT_TRUE(e.parameter() == kTiltU || e.parameter() == kTiltW);
    EXPECT_NE(what.find("normal to (1, 0, 0)"), std::string::npos) << what;
    std::printf("[ message  ] %s\n", what.c_str());
  }
  EXPECT_THROW(optimal_plan(block, candidates, 3, kSecondsEach, noise, scales), std::invalid_argument);
  EXPECT_THROW(optimal_plan(block, tumble_plan_f_inB(6), 7, kSecondsEach, noise, scales), std::invalid_argument);
}

TEST(CalibrationDistributions, ThresholdsMatchClosedForms) {
  // F(2, ν): P(F > x) = (1 + 2x/ν)^(−ν/2), so x = (ν/2)(α^(−2/ν) − 1).
  for (const double nu : {3.0, 6.0, 40.0}) {
    for (const double alpha : {1e-3, 0.05}) {
      const double exact = nu / 2.0 * (std::pow(alpha, -2.0 / nu) - 1.0);
      EXPECT_NEAR(misfit_threshold(2, nu, alpha), exact, 1e-9 * exact) << nu << " " << alpha;
    }
  }
  // Known noise: the χ² point over dof.
  EXPECT_DOUBLE_EQ(misfit_threshold(160, 0.0, 1e-3), stats::chi2_threshold(1e-3, 160) / 160.0);
  // Large ν approaches it.
  EXPECT_NEAR(misfit_threshold(10, 1e5, 1e-3), stats::chi2_threshold(1e-3, 10) / 10.0, 2e-3);
  // t(1) is Cauchy: P(T > t) = 1/2 − atan(t)/π; t(2): P(T > t) = 1/2 − t/(2√(2 + t²)).
  const double z = 3.29;
  const double tail = stats::normal_cdf(-z);
  const double t1 = outlier_threshold(z, 1.0);
  EXPECT_NEAR(0.5 - std::atan(t1) / kPi, tail, 1e-9 * tail);
  const double t2 = outlier_threshold(z, 2.0);
  EXPECT_NEAR(0.5 - t2 / (2.0 * std::sqrt(2.0 + t2 * t2)), tail, 1e-9 * tail);
  EXPECT_EQ(outlier_threshold(z, 0.0), z);
  EXPECT_THROW(misfit_threshold(0, 0.0, 1e-3), std::invalid_argument);
}

TEST(CalibrationFit, RejectsInconsistentInputNamingTheField) {
  const Block block = make_preset("n4-octa");
  const TrueUnit u = make_unit(block, 9, false);
  SimRng rng(9);
  const std::vector<PositionMean> good = simulate(u, tumble_plan_f_inB(6), rng, false);
  const auto message = [&](std::vector<PositionMean> positions, NoiseModel noise) -> std::string {
    try {
      fit_calibration(block, positions, noise);
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "";
  };
  std::vector<PositionMean> short_mean = good;
  short_mean[1].mean.resize(7);
  EXPECT_NE(message(short_mean, u.noise).find("position 2 (position 2): mean has 7 entries"), std::string::npos);
  std::vector<PositionMean> no_samples = good;
  no_samples[3].samples = 0;
  EXPECT_NE(message(no_samples, u.noise).find("position 4 (position 4): samples = 0"), std::string::npos);
  NoiseModel bad_c = u.noise;
  bad_c.c(5) = 0.0;
  EXPECT_NE(message(good, bad_c).find("noise.c of channel 6 (S3.b)"), std::string::npos);
  NoiseModel bad_dof = u.noise;
  bad_dof.dof = 1.5;
  EXPECT_NE(message(good, bad_dof).find("noise.dof = 1.5"), std::string::npos);
  // A channel wired reversed fits 180° from its nominal axis.
  std::vector<PositionMean> reversed = good;
  for (PositionMean& p : reversed) {
    p.mean(1) = -p.mean(1);
  }
  const std::string what = message(reversed, u.noise);
  EXPECT_NE(what.find("channel 2 (S1.b): the fitted axis"), std::string::npos) << what;
  EXPECT_NE(what.find("wiring"), std::string::npos) << what;
}

}  // namespace
}  // namespace redlab::estimators
