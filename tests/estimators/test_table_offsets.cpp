// The table's offsets fitted jointly with the channels (table_offsets.hpp): the vertical's
// Jacobian against central differences, the gauge (what the fit can and cannot see), exact
// recovery from noiseless means, the joint standard errors against the prediction, error/SE
// statistics and efficiency against the Cramér–Rao bound over seeded simulations, and the
// refusals.
//
// The unit is test_calibration.cpp's (calibration_sim.hpp): n4-octa, 1044 counts per m/s²,
// AR(1)-correlated noise, 10 s per position. Its table offsets: β_x = 0.4°, β_y = −0.3°, a base
// a few tenths of a degree off level, as a table on an ordinary lab bench is.
//
// Tolerances: the channels' z statistics pool 8 correlated channels, as in test_calibration.cpp
// (≥ 4.2 independent values per seed for the mean, 7 for the spread); β's two are one value per
// seed each. With 600 seeds: SE(mean of z) = 1/√600 = 0.041 for β, so ±0.2 is 4.9σ;
// SE(SD of z) = 1/√1200 = 0.029, so ±0.12 is 4.2σ; the efficiency ratio RMS(error/CRB) has the
// same SE, and ±0.10 (the 10 %) is 3.5σ.

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Geometry>

#include "calibration_sim.hpp"
#include "redlab/estimators/block.hpp"
#include "redlab/estimators/calibration.hpp"
#include "redlab/estimators/random.hpp"
#include "redlab/estimators/table_offsets.hpp"
#include "redlab/estimators/types.hpp"

namespace redlab::estimators {
namespace {

using namespace calibration_sim;

constexpr double kTrueRoll_rad = 0.4 * kDegToRad;
constexpr double kTruePitch_rad = -0.3 * kDegToRad;

Mat3 rot_x(double a) { return Eigen::AngleAxisd(a, Vec3::UnitX()).toRotationMatrix(); }
Mat3 rot_y(double a) { return Eigen::AngleAxisd(a, Vec3::UnitY()).toRotationMatrix(); }

/// R_WtoB of a block mounted square (R_BtoT = I) on a table at (roll, pitch): R_TtoW = Rx·Ry.
Mat3 attitude(double roll_rad, double pitch_rad) { return (rot_x(roll_rad) * rot_y(pitch_rad)).transpose(); }

/// The table attitudes of a tumble plan for a square mounting: each f = g·R_TtoWᵀ·e_z solved
/// for (roll, pitch) from f = g·(−sin θ cos φ, sin φ, cos θ cos φ).
std::vector<Mat3> tumble_attitudes(int positions) {
  std::vector<Mat3> M;
  for (const Vec3& f : tumble_plan_f_inB(positions)) {
    const double roll = std::asin(std::clamp(f.y() / kGravity, -1.0, 1.0));
    const double pitch = std::atan2(-f.x(), f.z());
    M.push_back(attitude(roll, pitch));
  }
  return M;
}

std::vector<Vec3> forces(const std::vector<Mat3>& M, const TableOffsets& beta) {
  std::vector<Vec3> f;
  for (const Mat3& R : M) f.push_back(offset_specific_force(R, beta));
  return f;
}

/// Position means of unit `u` on a table with offsets `beta`, each carrying its attitude and the
/// level table's force (what a fit without the offsets would assume).
std::vector<PositionMean> simulate_on_table(const TrueUnit& u, const std::vector<Mat3>& M, const TableOffsets& beta,
                                            SimRng& rng) {
  const std::vector<Vec3> assumed = forces(M, {});
  const std::vector<Vec3> truth = forces(M, beta);
  std::vector<PositionMean> out = simulate(u, assumed, rng, false, &truth);
  for (std::size_t j = 0; j < out.size(); ++j) out[j].R_WtoB = M[j];
  return out;
}

std::vector<PositionMean> noiseless_on_table(const TrueUnit& u, const std::vector<Mat3>& M, const TableOffsets& beta) {
  std::vector<PositionMean> out;
  for (const Mat3& R : M) {
    PositionMean p;
    p.f_inB = offset_specific_force(R, {});
    p.R_WtoB = R;
    p.samples = kSamplesEach;
    p.mean.resize(static_cast<Eigen::Index>(u.k.size()));
    for (int c = 0; c < static_cast<int>(u.k.size()); ++c) p.mean(c) = u.output(c, offset_specific_force(R, beta));
    out.push_back(p);
  }
  return out;
}

CalibrationFitOptions with_offsets() {
  CalibrationFitOptions o;
  o.table_offsets = true;
  return o;
}

// ---------------------------------------------------------------------------------------------

TEST(TableOffsets, VerticalIsATiltedTablesVerticalAndItsJacobianMatchesCentralDifferences) {
  for (const auto& [bx, by] : {std::pair{0.0, 0.0}, std::pair{0.3, -0.2}, std::pair{-1.0, 0.7}}) {
    const TableOffsets beta{bx, by};
    // v(β) = Ry(β_y)ᵀ·Rx(β_x)ᵀ·e_z, built from Eigen's rotations, not from the closed form.
    const Vec3 expected = rot_y(by).transpose() * rot_x(bx).transpose() * Vec3::UnitZ();
    EXPECT_LT((table_vertical(beta) - expected).norm(), 1e-15);
    const double h = 1e-6;
    Mat<3, 2> numeric;
    numeric.col(0) = (table_vertical({bx + h, by}) - table_vertical({bx - h, by})) / (2.0 * h);
    numeric.col(1) = (table_vertical({bx, by + h}) - table_vertical({bx, by - h})) / (2.0 * h);
    EXPECT_LT((table_vertical_jacobian(beta) - numeric).cwiseAbs().maxCoeff(), 1e-9);
  }
}

TEST(TableOffsets, BaseTiltAndRollEncoderZeroAreWhatTheFitSeesWhileMountAndPitchZeroAreAGauge) {
  // A real table: the base tilted by (0.25°, −0.3°), the roll encoder's zero off by 0.15°, the
  // pitch encoder's by 0.5°, and the block turned 0.7° about z on its mount. Noiseless means
  // from the exact chain: f = ΔR_BtoTᵀ·Ry(θ + δθ)ᵀ·Rx(φ + δφ)ᵀ·R_baseᵀ·g·e_z.
  const Block block = make_preset("n4-octa");
  const TrueUnit u = make_unit(block, 3, false);
  const double base_x = 0.25 * kDegToRad, base_y = -0.3 * kDegToRad;
  const double roll_zero = 0.15 * kDegToRad, pitch_zero = 0.5 * kDegToRad;
  const Mat3 mount = Eigen::AngleAxisd(0.7 * kDegToRad, Vec3::UnitZ()).toRotationMatrix();
  const Mat3 base = rot_x(base_x) * rot_y(base_y);
  std::vector<PositionMean> positions;
  for (const Vec3& f_plan : tumble_plan_f_inB(24)) {
    const double roll = std::asin(std::clamp(f_plan.y() / kGravity, -1.0, 1.0));
    const double pitch = std::atan2(-f_plan.x(), f_plan.z());
    const Vec3 f_true = mount.transpose() * rot_y(pitch + pitch_zero).transpose() *
                        rot_x(roll + roll_zero).transpose() * base.transpose() * (kGravity * Vec3::UnitZ());
    PositionMean p;
    p.R_WtoB = attitude(roll, pitch);
    p.f_inB = offset_specific_force(*p.R_WtoB, {});
    p.samples = kSamplesEach;
    p.mean.resize(block.channel_count());
    for (int c = 0; c < block.channel_count(); ++c) p.mean(c) = u.output(c, f_true);
    positions.push_back(p);
  }
  const CalibrationFit fit = fit_calibration(block, positions, u.noise, with_offsets());
  // What the fit sees: v = Rx(δφ)ᵀ·(the true vertical in the base's frame), as (β_x, β_y).
  const Vec3 v = rot_x(roll_zero).transpose() * base.transpose() * Vec3::UnitZ();
  const double beta_x = std::asin(v.y());
  const double beta_y = std::atan2(-v.x(), v.z());
  ASSERT_TRUE(fit.table_offsets.has_value());
  EXPECT_NEAR(fit.table_offsets->value.roll_rad, beta_x, 1e-9);
  EXPECT_NEAR(fit.table_offsets->value.pitch_rad, beta_y, 1e-9);
  // The data are exact, so the residuals vanish: the mount and the pitch zero went into the axes.
  EXPECT_LT(fit.chi2, 1e-12);
  // Each axis is the true one turned by the common rotation Q = mountᵀ·Ry(δθ)ᵀ.
  const Mat3 Q = mount.transpose() * rot_y(pitch_zero).transpose();
  for (int c = 0; c < block.channel_count(); ++c) {
    const Vec3 expected = (Q.transpose() * u.n[static_cast<std::size_t>(c)]).normalized();
    EXPECT_LT((fit.channels[static_cast<std::size_t>(c)].axis_inB - expected).norm(), 1e-9) << "channel " << c;
  }
}

TEST(TableOffsets, RecoversEveryParameterExactlyFromNoiselessMeans) {
  const Block block = make_preset("n4-octa");
  for (const int plan : {12, 24}) {
    const TrueUnit u = make_unit(block, 11, false);
    const CalibrationFit fit =
        fit_calibration(block, noiseless_on_table(u, tumble_attitudes(plan), {kTrueRoll_rad, kTruePitch_rad}),
                        u.noise, with_offsets());
    ASSERT_TRUE(fit.table_offsets.has_value());
    EXPECT_NEAR(fit.table_offsets->value.roll_rad, kTrueRoll_rad, 1e-10) << plan;
    EXPECT_NEAR(fit.table_offsets->value.pitch_rad, kTruePitch_rad, 1e-10) << plan;
    for (int c = 0; c < block.channel_count(); ++c) {
      const ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
      for (int kind = 0; kind < 4; ++kind) {
        const double scale = kind == kScale || kind == kBias ? kNominalScale : 1.0;
        EXPECT_NEAR(estimate(ch, kind), u.truth(c, kind), 1e-9 * scale) << plan << " " << c << " " << kKindNames[kind];
      }
    }
    EXPECT_EQ(fit.dof, plan * block.channel_count() - 4 * block.channel_count() - 2);
  }
}

TEST(TableOffsets, StandardErrorsEqualThePredictionAtNominalAndGrowOnlyByWhatTheOffsetsTake) {
  // Noiseless data at nominal parameters: the fit's joint covariance and
  // predict_plan_with_table_offsets are the same numbers by two code paths. Each channel's
  // standard error is at least the one without offsets (more parameters cannot add information).
  const Block block = make_preset("n4-octa");
  const int n = block.channel_count();
  NoiseModel noise;
  noise.R = unit_covariance(block);
  noise.c = VecN::Constant(n, 3.0);
  noise.sample_rate_Hz = kSampleRate_Hz;
  const VecN scales = VecN::Constant(n, kNominalScale);
  for (const int plan : {12, 24}) {
    const std::vector<Mat3> M = tumble_attitudes(plan);
    std::vector<PositionMean> positions;
    for (const Mat3& R : M) {
      PositionMean p;
      p.R_WtoB = R;
      p.f_inB = offset_specific_force(R, {});
      p.samples = kSamplesEach;
      p.mean.resize(n);
      for (int c = 0; c < n; ++c) p.mean(c) = kNominalScale * block.axis_inB(c).dot(p.f_inB);
      positions.push_back(p);
    }
    const CalibrationFit fit = fit_calibration(block, positions, noise, with_offsets());
    const PlanPrediction joint = predict_plan_with_table_offsets(block, M, kSecondsEach, noise, scales);
    const PlanPrediction alone = predict_plan(block, forces(M, {}), kSecondsEach, noise, scales);
    ASSERT_TRUE(joint.table_offsets_se.has_value());
    for (int k = 0; k < 2; ++k) {
      EXPECT_NEAR(fit.table_offsets->se[static_cast<std::size_t>(k)], (*joint.table_offsets_se)[static_cast<std::size_t>(k)],
                  1e-9 * (*joint.table_offsets_se)[static_cast<std::size_t>(k)]);
    }
    for (int c = 0; c < n; ++c) {
      for (std::size_t k = 0; k < 4; ++k) {
        const double predicted = joint.se[static_cast<std::size_t>(c)][k];
        EXPECT_NEAR(fit.channels[static_cast<std::size_t>(c)].se[k], predicted, 1e-9 * predicted);
        EXPECT_GE(predicted, alone.se[static_cast<std::size_t>(c)][k] * (1.0 - 1e-12));
      }
    }
    std::printf("[ figures  ] plan %2d: offsets' SE (roll, pitch) %.4f°, %.4f° at %g s a position\n", plan,
                (*joint.table_offsets_se)[0] * kRadToDeg, (*joint.table_offsets_se)[1] * kRadToDeg, kSecondsEach);
  }
}

TEST(TableOffsets, ErrorsOverStandardErrorsAreStandardNormalAndTheFitIsEfficient) {
  const Block block = make_preset("n4-octa");
  const int n = block.channel_count();
  const std::vector<Mat3> M = tumble_attitudes(24);
  const TableOffsets truth{kTrueRoll_rad, kTruePitch_rad};
  constexpr int kSeeds = 600;
  std::vector<Moments> z(6), eff(6);
  for (int seed = 0; seed < kSeeds; ++seed) {
    const std::uint64_t s = derive_seed(0x7ab1e, static_cast<std::uint64_t>(seed));
    const TrueUnit u = make_unit(block, s, false);
    SimRng rng(derive_seed(s, 2));
    const CalibrationFit fit = fit_calibration(block, simulate_on_table(u, M, truth, rng), u.noise, with_offsets());
    const PlanPrediction crb = predict_plan_with_table_offsets(block, M, kSecondsEach, u.noise, u.scales());
    for (int c = 0; c < n; ++c) {
      const ChannelFit& ch = fit.channels[static_cast<std::size_t>(c)];
      for (int kind = 0; kind < 4; ++kind) {
        const double err = estimate(ch, kind) - u.truth(c, kind);
        z[static_cast<std::size_t>(kind)].add(err / ch.se[static_cast<std::size_t>(kind)]);
        eff[static_cast<std::size_t>(kind)].add(err / crb.se[static_cast<std::size_t>(c)][static_cast<std::size_t>(kind)]);
      }
    }
    const double err_roll = fit.table_offsets->value.roll_rad - truth.roll_rad;
    const double err_pitch = fit.table_offsets->value.pitch_rad - truth.pitch_rad;
    z[4].add(err_roll / fit.table_offsets->se[0]);
    z[5].add(err_pitch / fit.table_offsets->se[1]);
    eff[4].add(err_roll / (*crb.table_offsets_se)[0]);
    eff[5].add(err_pitch / (*crb.table_offsets_se)[1]);
  }
  const char* const names[] = {"scale", "bias", "tilt u", "tilt w", "table roll", "table pitch"};
  for (std::size_t k = 0; k < 6; ++k) {
    std::printf("[ figures  ] 24-position plan with offsets, %-11s: z mean %+.3f, z SD %.3f, MC RMS error / CRB %.3f "
                "(n = %d)\n",
                names[k], z[k].mean(), z[k].sd(), eff[k].rms(), z[k].count);
    EXPECT_NEAR(z[k].mean(), 0.0, k < 4 ? 0.15 : 0.2) << names[k];
    EXPECT_NEAR(z[k].sd(), 1.0, 0.12) << names[k];
    EXPECT_NEAR(eff[k].rms(), 1.0, 0.10) << names[k];
  }
}

TEST(TableOffsets, WithoutTheOptionATiltedBaseShowsAsAMisfitAndWithItTheFitIsClean) {
  // 0.4° of base tilt moves the specific force by 0.07 m/s², 70 counts, far above a mean's
  // noise (≈ 0.5 counts): the plain fit cannot explain it and inflates its errors; the joint fit
  // explains it and does not.
  const Block block = make_preset("n4-octa");
  const TrueUnit u = make_unit(block, 21, false);
  SimRng rng(derive_seed(21, 2));
  const std::vector<PositionMean> positions =
      simulate_on_table(u, tumble_attitudes(24), {kTrueRoll_rad, kTruePitch_rad}, rng);
  const CalibrationFit plain = fit_calibration(block, positions, u.noise);
  const CalibrationFit joint = fit_calibration(block, positions, u.noise, with_offsets());
  std::printf("[ figures  ] tilted base: χ²/dof %.1f without the offsets, %.3f with them\n",
              plain.chi2 / plain.dof, joint.chi2 / joint.dof);
  EXPECT_GT(plain.se_inflation, 3.0);
  EXPECT_EQ(joint.se_inflation, 1.0);
  EXPECT_LT(joint.chi2 / joint.dof, joint.chi2_per_dof_threshold);
}

TEST(TableOffsets, AGrossErrorOnOnePositionIsLeftOutAndTheOffsetsStayRight) {
  // 60 counts (≈ 120 noise SDs of a mean) added to one channel at one position: the joint fit
  // flags it, leaves it out of that channel, and β stays within 4 standard errors of the truth
  // (the rest of the data are clean, so the error is the noise's); the misfit test then passes.
  const Block block = make_preset("n4-octa");
  const TableOffsets truth{kTrueRoll_rad, kTruePitch_rad};
  for (const std::uint64_t seed : {31, 32, 33}) {
    const TrueUnit u = make_unit(block, seed, false);
    SimRng rng(derive_seed(seed, 2));
    std::vector<PositionMean> positions = simulate_on_table(u, tumble_attitudes(24), truth, rng);
    positions[7].mean(5) += 60.0;
    const CalibrationFit fit = fit_calibration(block, positions, u.noise, with_offsets());
    EXPECT_EQ(fit.channels[5].excluded, std::vector<int>{7}) << seed;
    EXPECT_NEAR(fit.table_offsets->value.roll_rad, truth.roll_rad, 4.0 * fit.table_offsets->se[0]) << seed;
    EXPECT_NEAR(fit.table_offsets->value.pitch_rad, truth.pitch_rad, 4.0 * fit.table_offsets->se[1]) << seed;
    EXPECT_EQ(fit.se_inflation, 1.0) << seed;
    EXPECT_EQ(fit.dof, 24 * 8 - 1 - 4 * 8 - 2) << seed;
  }
}

TEST(TableOffsets, RefusesWhatItCannotDoNamingTheReason) {
  const Block block = make_preset("n4-octa");
  const TrueUnit u = make_unit(block, 4, false);
  std::vector<PositionMean> positions = noiseless_on_table(u, tumble_attitudes(24), {});
  {
    CalibrationFitOptions o = with_offsets();
    o.quadratic = true;
    try {
      fit_calibration(block, positions, u.noise, o);
      ADD_FAILURE() << "quadratic with offsets was accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("cannot be fitted together"), std::string::npos) << e.what();
    }
  }
  positions[5].R_WtoB.reset();
  positions[5].label = "+y up";
  try {
    fit_calibration(block, positions, u.noise, with_offsets());
    ADD_FAILURE() << "a position without attitude was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("position 6 (+y up) has no table attitude"), std::string::npos) << e.what();
  }
  positions[5].R_WtoB = 1.01 * Mat3::Identity();
  EXPECT_THROW(fit_calibration(block, positions, u.noise, with_offsets()), std::invalid_argument);
}

TEST(TableOffsets, RefusesAPlanWhoseAttitudesCannotSeparateTheOffsets) {
  // The 6-position plan as tumble_attitudes() reaches it: +y up at roll 90°, −y up at roll −90°
  // and pitch 180°. Per position, β_y moves the force by g·M_j·∂v/∂β_y = g·M_j·(−1, 0, 0):
  //   ±z up: ∓e_x,  ±x up: ±e_z,  +y up: −e_x,  −y up (pitch 180°): +e_x,
  // which is X·u_j for every position, u_j the position's up and X the linear map e_z → −e_x,
  // e_x → e_z, e_y → −e_x: every channel's a absorbs it (Δa = Xᵀ·a), so β_y is unobservable.
  // Reached at pitch 0 instead, −y up gives −e_x like +y up, no X fits both, and it is observable.
  const Block block = make_preset("n4-octa");
  const NoiseModel noise = make_unit(block, 1, false).noise;
  const VecN scales = VecN::Constant(block.channel_count(), kNominalScale);
  std::vector<Mat3> M = tumble_attitudes(6);
  ASSERT_LT((M[3] - attitude(-kPi / 2.0, kPi)).cwiseAbs().maxCoeff(), 1e-12) << "−y up is not at pitch 180°";
  try {
    check_table_offsets(block, M, noise, scales);
    ADD_FAILURE() << "the plan was accepted";
  } catch (const CalibrationPlanError& e) {
    EXPECT_EQ(e.channel(), -1);
    EXPECT_EQ(e.parameter(), kTiltW);
    EXPECT_NE(std::string(e.what()).find("the table's offset about y"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("outer (roll) axis"), std::string::npos) << e.what();
  }
  M[3] = attitude(-kPi / 2.0, 0.0);
  EXPECT_NO_THROW(check_table_offsets(block, M, noise, scales));
  const TrueUnit u = make_unit(block, 9, false);
  std::vector<PositionMean> positions = noiseless_on_table(u, tumble_attitudes(6), {});
  EXPECT_THROW(fit_calibration(block, positions, u.noise, with_offsets()), CalibrationPlanError);
}

}  // namespace
}  // namespace redlab::estimators
