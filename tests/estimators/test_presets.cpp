#include <gtest/gtest.h>

#include <cmath>

#include "redlab/estimators/block.hpp"

namespace redlab::estimators {
namespace {

double polar_deg(const Vec3& a) { return std::acos(a.z()) * kRadToDeg; }

TEST(Presets, ConeSensorKSitsAtRotPlusItsShareOfTheCircle) {
  const Block b = make_preset("cone:5:10");
  ASSERT_EQ(b.channel_count(), 5);
  for (int k = 0; k < 5; ++k) {
    EXPECT_NEAR(polar_deg(b.axis_inB(k)), 54.7356, 1e-3);
    const double azimuth = std::atan2(b.axis_inB(k).y(), b.axis_inB(k).x()) * kRadToDeg;
    EXPECT_NEAR(std::remainder(azimuth - (10.0 + 72.0 * k), 360.0), 0.0, 1e-9) << "sensor " << k + 1;
  }
}

TEST(Presets, PrintedN6IsTheSixSensorCone) {
  const Block printed = make_preset("n6-cone");
  const Block built = make_preset("cone:6");
  for (int c = 0; c < 6; ++c) {
    EXPECT_TRUE(printed.axis_inB(c).isApprox(built.axis_inB(c), 2e-6)) << "channel " << c + 1;
  }
}

TEST(Presets, OctaAt45PutsBothAxesOfEverySensorOnTheMagicCone) {
  const Block b = make_preset("n4-octa");
  ASSERT_EQ(b.channel_count(), 8);
  ASSERT_EQ(b.sensor_count(), 4);
  for (int c = 0; c < 8; ++c) {
    EXPECT_NEAR(polar_deg(b.axis_inB(c)), 54.7356, 1e-3) << b.channel_label(c);
  }
  for (int s = 0; s < 4; ++s) {
    const Sensor& sensor = b.sensor(s);
    EXPECT_EQ(sensor.kind, SensorKind::kDualAxis);
    EXPECT_NEAR(b.axis_inB(sensor.channels[0]).dot(b.axis_inB(sensor.channels[1])), 0.0, 1e-12);
  }
}

TEST(Presets, OctaAngleMovesOnlyTheInFaceAxis) {
  const Block a0 = make_preset("n4-octa:0");
  const Block a90 = make_preset("n4-octa:90");
  EXPECT_NEAR(a0.axis_inB(1).z(), 0.0, 1e-12);                      // along the base edge
  EXPECT_NEAR(polar_deg(a90.axis_inB(1)), 90.0 - 54.7356, 1e-3);    // up the slope
  EXPECT_TRUE(a0.axis_inB(0).isApprox(a90.axis_inB(0), 1e-12));
}

TEST(Presets, PrintedN4PairsAreOrthonormalAndNotTheOctaConstruction) {
  const Block b = make_preset("n4-thesis");
  for (int s = 0; s < 4; ++s) {
    const Sensor& sensor = b.sensor(s);
    EXPECT_NEAR(b.axis_inB(sensor.channels[0]).dot(b.axis_inB(sensor.channels[1])), 0.0, 1e-5);
  }
  EXPECT_GT(std::abs(polar_deg(b.axis_inB(0)) - 54.7356), 10.0);
}

TEST(Presets, CentralHasOneAxisAlongZAndIsotropicGeometry) {
  for (int n = 4; n <= 6; ++n) {
    const Block b = make_preset("central:" + std::to_string(n));
    EXPECT_TRUE(b.axis_inB(0).isApprox(Vec3::UnitZ()));
    const MatN3 N = b.N();
    const Mat3 info = N.transpose() * N;
    EXPECT_TRUE(info.isApprox(Mat3::Identity() * n / 3.0, 1e-12)) << "central:" << n << "\n" << info;
  }
}

TEST(Presets, DodecaAxesAreEquiangular) {
  const Block b = make_preset("dodeca6");
  for (int i = 0; i < 6; ++i) {
    for (int j = i + 1; j < 6; ++j) {
      EXPECT_NEAR(std::abs(b.axis_inB(i).dot(b.axis_inB(j))), 1.0 / std::sqrt(5.0), 1e-12);
    }
  }
}

TEST(Presets, UnknownOrMalformedSpecNamesItAndListsTheForms) {
  for (const char* spec : {"cube", "cone:x", "cone:2", "n4-octa:abc", "triad:3", "central:3"}) {
    try {
      (void)make_preset(spec);
      FAIL() << spec;
    } catch (const BlockError& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find(spec), std::string::npos) << what;
      EXPECT_NE(what.find("cone:N[:ROT]"), std::string::npos) << what;
    }
  }
}

}  // namespace
}  // namespace redlab::estimators
