#include <gtest/gtest.h>

#include <cmath>

#include "redlab/estimators/block.hpp"

namespace redlab::estimators {
namespace {

std::vector<Sensor> singles(int n) {
  std::vector<Sensor> s;
  for (int k = 0; k < n; ++k) {
    s.push_back({"S" + std::to_string(k + 1), SensorKind::kSingleAxis, {k}});
  }
  return s;
}

bool has_problem(const std::vector<BlockProblem>& problems, const std::string& field, int channel) {
  for (const BlockProblem& p : problems) {
    if (p.field == field && p.channel == channel) {
      return true;
    }
  }
  return false;
}

TEST(Block, RejectsNonUnitAxisNamingChannelAndLength) {
  const std::vector<Vec3> axes{Vec3::UnitX(), Vec3(0, 1.1, 0), Vec3::UnitZ()};
  const auto problems = Block::validate(axes, singles(3));
  ASSERT_TRUE(has_problem(problems, "axis", 1));
  EXPECT_NE(problems.front().message.find("1.1"), std::string::npos);
}

TEST(Block, AcceptsSmallRoundingAndNormalisesIt) {
  const Block b("t", {Vec3(1.0004, 0, 0), Vec3::UnitY(), Vec3::UnitZ()}, singles(3));
  EXPECT_NEAR(b.axis_inB(0).norm(), 1.0, 1e-15);
}

TEST(Block, RejectsDualAxisPairThatIsNotOrthogonal) {
  const double c = std::cos(80.0 * kDegToRad);
  const double s = std::sin(80.0 * kDegToRad);
  const std::vector<Vec3> axes{Vec3::UnitX(), Vec3(c, s, 0), Vec3::UnitZ()};
  const std::vector<Sensor> sensors{{"S1", SensorKind::kDualAxis, {0, 1}}, {"S2", SensorKind::kSingleAxis, {2}}};
  const auto problems = Block::validate(axes, sensors);
  ASSERT_TRUE(has_problem(problems, "pair", 0));
  EXPECT_NE(problems.front().message.find("80"), std::string::npos) << problems.front().message;
}

TEST(Block, RejectsFewerThanThreeIndependentAxes) {
  const double h = std::sqrt(0.5);
  const std::vector<Vec3> axes{Vec3::UnitX(), Vec3::UnitY(), Vec3(h, h, 0), Vec3(h, -h, 0)};
  EXPECT_TRUE(has_problem(Block::validate(axes, singles(4)), "rank", -1));
  EXPECT_TRUE(has_problem(Block::validate({Vec3::UnitX(), Vec3::UnitY()}, singles(2)), "rank", -1));
}

TEST(Block, RejectsDuplicateChannelsButAllowsReversedMounting) {
  const std::vector<Vec3> axes{Vec3::UnitX(), Vec3::UnitY(), Vec3::UnitZ(), Vec3(0, 1.0000001, 0)};
  const auto problems = Block::validate(axes, singles(4));
  ASSERT_TRUE(has_problem(problems, "axis", 3));
  EXPECT_EQ(problems.front().other_channel, 1);
  EXPECT_TRUE(Block::validate({Vec3::UnitX(), Vec3::UnitY(), Vec3::UnitZ(), -Vec3::UnitY()}, singles(4)).empty());
}

TEST(Block, RejectsChannelsOwnedTwiceOrByNobody) {
  const std::vector<Vec3> axes{Vec3::UnitX(), Vec3::UnitY(), Vec3::UnitZ()};
  const std::vector<Sensor> twice{{"S1", SensorKind::kSingleAxis, {0}},
                                  {"S2", SensorKind::kSingleAxis, {0}},
                                  {"S3", SensorKind::kSingleAxis, {2}}};
  const auto problems = Block::validate(axes, twice);
  EXPECT_TRUE(has_problem(problems, "channels", 0));
  EXPECT_TRUE(has_problem(problems, "channels", 1));
}

TEST(Block, ConstructorThrowsWithEveryProblemInTheMessage) {
  try {
    const Block b("bad", {Vec3(2, 0, 0), Vec3(0, 3, 0), Vec3::UnitZ()}, singles(3));
    FAIL() << "expected BlockError";
  } catch (const BlockError& e) {
    EXPECT_EQ(e.problems().size(), 2U);
    EXPECT_NE(std::string(e.what()).find("bad"), std::string::npos);
  }
}

TEST(Block, DualAxisFailureRemovesBothChannels) {
  const std::vector<Vec3> axes{Vec3::UnitX(), Vec3::UnitY(), Vec3::UnitZ(), Vec3(0, 0.6, 0.8)};
  const std::vector<Sensor> sensors{{"S1", SensorKind::kDualAxis, {0, 1}}, {"S2", SensorKind::kSingleAxis, {2}},
                                    {"S3", SensorKind::kSingleAxis, {3}}};
  const Block b("mixed", axes, sensors);
  const int failed[] = {0};
  const ChannelMask m = b.without_sensors(failed);
  EXPECT_FALSE(m.test(0));
  EXPECT_FALSE(m.test(1));
  EXPECT_TRUE(m.test(2));
  EXPECT_TRUE(m.test(3));
  EXPECT_EQ(m.count(), 2);
  EXPECT_EQ(b.channel_label(1), "S1.b");
  EXPECT_EQ(b.channel_label(3), "S3");
}

TEST(Block, RotationAboutZPreservesZAndTurnsAzimuth) {
  const double h = std::sqrt(0.5);
  const Block b("t", {Vec3::UnitX(), Vec3::UnitY(), Vec3(h, 0, h)}, singles(3));
  const Block r = b.rotated_about_z(90.0 * kDegToRad);
  EXPECT_TRUE(r.axis_inB(0).isApprox(Vec3::UnitY(), 1e-12));
  EXPECT_TRUE(r.axis_inB(2).isApprox(Vec3(0, h, h), 1e-12));
}

}  // namespace
}  // namespace redlab::estimators
