// Plan files (rig/plan_file.hpp, rig/docs/plan-file.md): what they read to, how each mistake is
// refused (file:line: field: what to do), the round trip through plan_toml(), and the check of
// the positions against a table's limits.
#include <string>

#include <gtest/gtest.h>

#include "redlab/rig/plan_file.hpp"

namespace redlab::rig {
namespace {

constexpr const char* kPlan = R"(name = "three"
description = "level, +x up, tilted"
dwell_s = 4

[[position]]
name = "level"
roll_deg = 0
pitch_deg = 0

[[position]]
name = "+x up"
roll_deg = 0
pitch_deg = -90
dwell_s = 2.5
speed_deg_s = 20

[[position]]
roll_deg = 30.5
pitch_deg = 10
)";

/// The message a text is refused with ("" if it is accepted).
std::string refusal(const std::string& text) {
  try {
    (void)parse_plan_toml(text, "plan.toml");
  } catch (const PlanFileError& e) {
    return e.what();
  }
  return "";
}

TEST(PlanFile, ReadsPositionsWithTheirDwellsAndDefaults) {
  const PlanFile plan = parse_plan_toml(kPlan, "three.toml");
  EXPECT_EQ(plan.name, "three");
  EXPECT_EQ(plan.description, "level, +x up, tilted");
  ASSERT_EQ(plan.positions.size(), 3U);
  EXPECT_EQ(plan.positions[0].name, "level");
  EXPECT_EQ(plan.positions[0].dwell_s, 4.0) << "the top-level dwell_s";
  EXPECT_FALSE(plan.positions[0].speed_rad_s.has_value());
  EXPECT_DOUBLE_EQ(plan.positions[1].angles.pitch_rad, -90.0 * kDegToRad);
  EXPECT_EQ(plan.positions[1].dwell_s, 2.5);
  ASSERT_TRUE(plan.positions[1].speed_rad_s.has_value());
  EXPECT_DOUBLE_EQ(*plan.positions[1].speed_rad_s, 20.0 * kDegToRad);
  EXPECT_EQ(plan.positions[2].name, "position 3");
  EXPECT_DOUBLE_EQ(plan.positions[2].angles.roll_rad, 30.5 * kDegToRad);
  EXPECT_EQ(plan.positions[2].where, "three.toml:17");
  // Without a name the file's name is the plan's.
  EXPECT_EQ(parse_plan_toml("[[position]]\nroll_deg = 0\npitch_deg = 0\ndwell_s = 1\n", "dir/mine.toml").name, "mine");
}

TEST(PlanFile, RefusesEachMistakeNamingTheLineAndTheField) {
  EXPECT_EQ(refusal(kPlan), "");
  EXPECT_NE(refusal("name = \"x\"\n").find("plan.toml:1: position: no [[position]] tables"), std::string::npos);
  EXPECT_NE(refusal("[[position]]\nroll_deg = 0\npitch_deg = 0\n").find("plan.toml:1: position[1].dwell_s: missing"),
            std::string::npos);
  EXPECT_NE(refusal("[[position]]\nroll_deg = 0\ndwell_s = 1\n").find("position[1].pitch_deg: missing"),
            std::string::npos);
  EXPECT_NE(refusal("dwell_s = 1\n[[position]]\nroll_deg = 0\npitch_deg = 0\nyaw_deg = 3\n")
                .find("plan.toml:5: position[1].yaw_deg: unknown key"),
            std::string::npos);
  EXPECT_NE(refusal("dwell_s = -1\n[[position]]\nroll_deg = 0\npitch_deg = 0\n").find("plan.toml:1: dwell_s: -1 s"),
            std::string::npos);
  EXPECT_NE(refusal("dwell_s = 1e9\n[[position]]\nroll_deg = 0\npitch_deg = 0\n").find("at most 3600"),
            std::string::npos);
  EXPECT_NE(refusal("dwell_s = 1\n[[position]]\nroll_deg = \"ten\"\npitch_deg = 0\n")
                .find("plan.toml:3: position[1].roll_deg: expected a number"),
            std::string::npos);
  EXPECT_NE(refusal("dwell_s = 1\n[[position]]\nroll_deg = nan\npitch_deg = 0\n").find("finite"), std::string::npos);
  EXPECT_NE(refusal("dwell_s = 1\n[[position]]\nroll_deg = 0\npitch_deg = 0\nspeed_deg_s = 0\n")
                .find("position[1].speed_deg_s: 0 °/s is not a speed"),
            std::string::npos);
  EXPECT_NE(refusal("dwell_s = 1\nsteps = 2\n[[position]]\nroll_deg = 0\npitch_deg = 0\n").find("plan.toml:2: steps: unknown key"),
            std::string::npos);
  EXPECT_NE(refusal("dwell_s = 1\n[[position]\n").find("plan.toml:2:"), std::string::npos) << "TOML syntax";
  EXPECT_NE(refusal("position = 3\n").find("plan.toml:1: position: expected [[position]] tables"), std::string::npos);
  try {
    (void)load_plan_file("/nonexistent/plan.toml");
    FAIL();
  } catch (const PlanFileError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/plan.toml: cannot open the plan file (no such file)"),
              std::string::npos)
        << e.what();
  }
}

TEST(PlanFile, WritesWhatItReadsBack) {
  PlanFile plan = parse_plan_toml(kPlan, "three.toml");
  plan.name = "a \"quoted\" name\\";
  const PlanFile again = parse_plan_toml(plan_toml(plan), "again.toml");
  EXPECT_EQ(again.name, plan.name);
  ASSERT_EQ(again.positions.size(), plan.positions.size());
  for (std::size_t i = 0; i < plan.positions.size(); ++i) {
    EXPECT_EQ(again.positions[i].name, plan.positions[i].name);
    EXPECT_NEAR(again.positions[i].angles.roll_rad, plan.positions[i].angles.roll_rad, 1e-6 * kDegToRad);
    EXPECT_NEAR(again.positions[i].angles.pitch_rad, plan.positions[i].angles.pitch_rad, 1e-6 * kDegToRad);
    EXPECT_EQ(again.positions[i].dwell_s, plan.positions[i].dwell_s);
    EXPECT_EQ(again.positions[i].speed_rad_s.has_value(), plan.positions[i].speed_rad_s.has_value());
  }
}

TEST(PlanFile, NamesThePositionsATableCannotReach) {
  const PlanFile plan = parse_plan_toml(kPlan, "three.toml");
  TableLimits limits;
  EXPECT_TRUE(plan_limit_problems(plan.positions, limits).empty());
  limits.roll = {-20.0 * kDegToRad, 20.0 * kDegToRad};
  limits.pitch = {-45.0 * kDegToRad, 45.0 * kDegToRad};
  limits.max_speed_rad_s = 10.0 * kDegToRad;
  const std::vector<std::string> p = plan_limit_problems(plan.positions, limits);
  ASSERT_EQ(p.size(), 3U);
  EXPECT_EQ(p[0], "three.toml:10: position 2 '+x up': pitch -90° is outside the table's pitch limits -45° … 45°");
  EXPECT_EQ(p[1], "three.toml:10: position 2 '+x up': speed 20 °/s is above the table's maximum 10 °/s");
  EXPECT_EQ(p[2], "three.toml:17: position 3: roll 30.5° is outside the table's roll limits -20° … 20°");
}

}  // namespace
}  // namespace redlab::rig
