#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>
#include <string>

#include "redlab/estimators/block.hpp"
#include "redlab/rig/table_kinematics.hpp"

namespace redlab::rig {
namespace {

// Every quantity here is a few sin/cos products of doubles: exact to ~1e-15 relative, so 1e-12
// (m/s² or dimensionless) leaves three orders of margin while still catching any sign or
// ordering mistake, which would be O(1).
constexpr double kTight = 1e-12;
constexpr double kG = kGravity;

Mat3 hat(const Vec3& w) {
  Mat3 W;
  W << 0.0, -w.z(), w.y(),  //
      w.z(), 0.0, -w.x(),   //
      -w.y(), w.x(), 0.0;
  return W;
}

void expect_vec_near(const Vec3& actual, const Vec3& expected, double tol) {
  EXPECT_LT((actual - expected).cwiseAbs().maxCoeff(), tol)
      << "actual   " << actual.transpose() << "\nexpected " << expected.transpose();
}

TEST(TableKinematics, LevelTableGivesUpThroughTheMountRotationOnly) {
  const Mat3 R_BtoT = mount_rotation_zyx(0.7, -0.3, 0.25);
  const Vec3 f_inB = static_specific_force_inB(TableAngles{}, R_BtoT);
  expect_vec_near(f_inB, R_BtoT.transpose() * Vec3(0.0, 0.0, kG), kTight);
}

TEST(TableKinematics, SquareMountedLevelBlockReadsPlusGOnZ) {
  expect_vec_near(static_specific_force_inB(TableAngles{}, Mat3::Identity()), Vec3(0.0, 0.0, kG),
                  kTight);
}

TEST(TableKinematics, PositiveRollOfNinetyDegreesTurnsTableYUp) {
  const TableAngles a{90.0 * kDegToRad, 0.0};
  expect_vec_near(static_specific_force_inB(a, Mat3::Identity()), Vec3(0.0, kG, 0.0), kTight);
  // The +y edge went up: table y expressed in world axes is world z.
  expect_vec_near(R_TtoW(a) * Vec3::UnitY(), Vec3::UnitZ(), kTight);
}

TEST(TableKinematics, PositivePitchOfNinetyDegreesTurnsTableXDown) {
  const TableAngles a{0.0, 90.0 * kDegToRad};
  expect_vec_near(static_specific_force_inB(a, Mat3::Identity()), Vec3(-kG, 0.0, 0.0), kTight);
  expect_vec_near(R_TtoW(a) * Vec3::UnitX(), -Vec3::UnitZ(), kTight);
}

TEST(TableKinematics, UpsideDownTableReadsMinusGOnZ) {
  expect_vec_near(static_specific_force_inB(TableAngles{0.0, 180.0 * kDegToRad}, Mat3::Identity()),
                  Vec3(0.0, 0.0, -kG), kTight);
  expect_vec_near(static_specific_force_inB(TableAngles{180.0 * kDegToRad, 0.0}, Mat3::Identity()),
                  Vec3(0.0, 0.0, -kG), kTight);
}

TEST(TableKinematics, OuterRollComposesBeforeInnerPitch) {
  const TableAngles a{0.4, -1.1};
  const Mat3 outer_then_inner = rotation_x(a.roll_rad) * rotation_y(a.pitch_rad);
  const Mat3 inner_then_outer = rotation_y(a.pitch_rad) * rotation_x(a.roll_rad);
  EXPECT_LT((R_TtoW(a) - outer_then_inner).cwiseAbs().maxCoeff(), kTight);
  EXPECT_GT((R_TtoW(a) - inner_then_outer).cwiseAbs().maxCoeff(), 0.1);  // the order matters
  // The inner (pitch) axis is the rolled y: it lies in the world y-z plane and is unmoved by pitch.
  const Vec3 pitch_axis_inW = R_TtoW(a) * Vec3::UnitY();
  expect_vec_near(pitch_axis_inW, rotation_x(a.roll_rad) * Vec3::UnitY(), kTight);
  // The outer (roll) axis is world x whatever the pitch.
  const Vec3 roll_axis_inT = R_TtoW(a).transpose() * Vec3::UnitX();
  expect_vec_near(rotation_y(a.pitch_rad) * roll_axis_inT, Vec3::UnitX(), kTight);
}

TEST(TableKinematics, SpecificForceMatchesClosedFormOverAGridOfAttitudes) {
  const Mat3 R_BtoT = mount_rotation_zyx(-0.4, 0.9, 2.0);
  for (double roll_deg = -100.0; roll_deg <= 100.0; roll_deg += 12.5) {
    for (double pitch_deg = -185.0; pitch_deg <= 185.0; pitch_deg += 18.5) {
      const double phi = roll_deg * kDegToRad;
      const double theta = pitch_deg * kDegToRad;
      const Vec3 f_inT(-kG * std::sin(theta) * std::cos(phi), kG * std::sin(phi),
                       kG * std::cos(theta) * std::cos(phi));
      const Vec3 f_inB = static_specific_force_inB(TableAngles{phi, theta}, R_BtoT);
      expect_vec_near(f_inB, R_BtoT.transpose() * f_inT, 1e-11);
      EXPECT_NEAR(f_inB.norm(), kG, 1e-11);
    }
  }
}

TEST(TableKinematics, RotationMatricesFollowTheRightHandRuleNumerically) {
  // d/dε R_axis(ε) at ε = 0 must be [axis]×, the generator of a right-handed rotation; a
  // left-handed (transposed) matrix would give −[axis]×. Central difference error is O(h²)=1e-12.
  constexpr double h = 1e-6;
  const struct {
    Mat3 (*rot)(double);
    Vec3 axis;
  } cases[] = {{&rotation_x, Vec3::UnitX()}, {&rotation_y, Vec3::UnitY()}, {&rotation_z, Vec3::UnitZ()}};
  for (const auto& c : cases) {
    const Mat3 derivative = (c.rot(h) - c.rot(-h)) / (2.0 * h);
    EXPECT_LT((derivative - hat(c.axis)).cwiseAbs().maxCoeff(), 1e-8) << derivative;
  }
  // And a finite check: a quarter turn about z takes x to y.
  expect_vec_near(rotation_z(kPi / 2.0) * Vec3::UnitX(), Vec3::UnitY(), kTight);
}

TEST(TableKinematics, AnglesForUpInvertTheProjectionForRandomDirections) {
  std::mt19937_64 rng(20240611);
  std::normal_distribution<double> n01(0.0, 1.0);
  for (int i = 0; i < 500; ++i) {
    const Vec3 up_inT(n01(rng), n01(rng), n01(rng));
    const TableAngles a = table_angles_for_up_inT(up_inT);
    EXPECT_GE(a.roll_rad, -kPi / 2.0);
    EXPECT_LE(a.roll_rad, kPi / 2.0);
    EXPECT_GT(a.pitch_rad, -kPi);
    EXPECT_LE(a.pitch_rad, kPi);
    expect_vec_near(static_specific_force_inB(a, Mat3::Identity()), kG * up_inT.normalized(), 1e-11);
  }
}

TEST(TableKinematics, AnglesForUpHandleTheAxesExactly) {
  const TableAngles down = table_angles_for_up_inT(-Vec3::UnitZ());
  EXPECT_NEAR(down.roll_rad, 0.0, kTight);
  EXPECT_NEAR(down.pitch_rad, kPi, kTight);  // (-180°, 180°]: +180°, not −180°
  const TableAngles y_up = table_angles_for_up_inT(Vec3::UnitY());
  EXPECT_NEAR(y_up.roll_rad, kPi / 2.0, kTight);
  EXPECT_EQ(y_up.pitch_rad, 0.0);  // undetermined pitch is reported as 0
  EXPECT_THROW(table_angles_for_up_inT(Vec3::Zero()), std::invalid_argument);
}

TEST(TableKinematics, EachSensingAxisReadsPlusGWhenTurnedUp) {
  // The calibration use: point a channel's axis up and expect +g on it, 0 on axes orthogonal to it.
  const estimators::Block block = estimators::make_preset("n4-octa");
  const Mat3 R_BtoT = mount_rotation_zyx(0.5, 0.0, 0.0);
  for (int ch = 0; ch < block.channel_count(); ++ch) {
    const Vec3 n_inB = block.axis_inB(ch);
    const TableAngles a = table_angles_for_up_inT(R_BtoT * n_inB);
    const Vec3 f_inB = static_specific_force_inB(a, R_BtoT);
    EXPECT_NEAR(n_inB.dot(f_inB), kG, 1e-11) << "channel " << ch;
  }
}

TEST(TableKinematics, AngularVelocityMatchesNumericalDerivativeOfAttitude) {
  // dR/dt = R [ω_inT]× ; the central difference over ±h has error O(h²·|ω|³) ≈ 1e-12 here.
  const TableAngles a{0.6, -2.1};
  const TableRates r{0.35, -0.8};
  constexpr double h = 1e-6;
  const auto at = [&](double t) {
    return R_TtoW(TableAngles{a.roll_rad + r.roll_rad_s * t, a.pitch_rad + r.pitch_rad_s * t});
  };
  const Mat3 dR = (at(h) - at(-h)) / (2.0 * h);
  const Mat3 analytic = R_TtoW(a) * hat(table_angular_velocity_inT(a, r));
  EXPECT_LT((dR - analytic).cwiseAbs().maxCoeff(), 1e-8) << dR << "\nvs\n" << analytic;
}

TEST(TableKinematics, CheckRotationAcceptsRotationsAndNamesTheBadMatrix) {
  EXPECT_NO_THROW(check_rotation(mount_rotation_zyx(1.0, 0.5, -2.0), "R_BtoT"));
  Mat3 reflection = Mat3::Identity();
  reflection(2, 2) = -1.0;
  try {
    check_rotation(reflection, "R_BtoT of block 'cone6'");
    FAIL() << "a reflection was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("R_BtoT of block 'cone6'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("det = -1"), std::string::npos) << e.what();
  }
  EXPECT_THROW(check_rotation(1.01 * Mat3::Identity(), "R"), std::invalid_argument);
}

}  // namespace
}  // namespace redlab::rig
