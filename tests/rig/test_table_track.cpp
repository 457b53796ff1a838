// The truth at a sample's time (rig::TableTrack): interpolated between the bracketing polls, at
// rest only between two resting polls with the same angles, unknown past the newest poll or
// across a gap in the link.
#include <cmath>

#include <gtest/gtest.h>

#include "redlab/rig/table_kinematics.hpp"
#include "redlab/rig/table_link.hpp"
#include "redlab/rig/table_model.hpp"

namespace redlab::rig {
namespace {

constexpr std::int64_t kMs = 1'000'000;  // ns

TableStatus resting_at(double roll_deg, double pitch_deg) {
  TableStatus s;
  s.homed = true;
  s.in_position = true;
  s.actual = {roll_deg * kDegToRad, pitch_deg * kDegToRad};
  s.target = s.actual;
  return s;
}

TableStatus moving_at(double roll_deg, double pitch_deg) {
  TableStatus s = resting_at(roll_deg, pitch_deg);
  s.in_position = false;
  s.moving = true;
  return s;
}

TEST(TableTrack, InterpolatesTheAttitudeToTheSampleTimeBetweenTwoPolls) {
  TableTrack track(Mat3::Identity());
  track.push(100 * kMs, moving_at(0.0, 0.0));
  track.push(150 * kMs, moving_at(10.0, -4.0));
  const TableTruth t = track.truth_at(120 * kMs);  // 40 % of the way
  ASSERT_TRUE(t.known);
  EXPECT_FALSE(t.at_rest);
  EXPECT_NEAR(t.angles.roll_rad, 4.0 * kDegToRad, 1e-12);
  EXPECT_NEAR(t.angles.pitch_rad, -1.6 * kDegToRad, 1e-12);
  // The force is interpolated between the polls' forces: within (Δθ)²/8 of g of the force at the
  // interpolated angles (Δθ = 10.8° here: 0.035 rad² / 8 · 9.8 = 0.017 m/s²).
  const Vec3 expected =
      static_specific_force_inB(TableAngles{4.0 * kDegToRad, -1.6 * kDegToRad}, Mat3(Mat3::Identity()));
  const double dtheta = std::hypot(10.0, 4.0) * kDegToRad;
  EXPECT_LT((t.f_inB - expected).norm(), dtheta * dtheta / 8.0 * kGravity);
  const Vec3 f0 = static_specific_force_inB(TableAngles{0.0, 0.0}, Mat3(Mat3::Identity()));
  const Vec3 f1 = static_specific_force_inB(TableAngles{10.0 * kDegToRad, -4.0 * kDegToRad}, Mat3(Mat3::Identity()));
  EXPECT_LT((t.f_inB - (0.6 * f0 + 0.4 * f1)).norm(), 1e-12);
}

TEST(TableTrack, AtRestOnlyBetweenTwoRestingPollsWithTheSameAngles) {
  TableTrack track(Mat3::Identity());
  track.push(-50 * kMs, resting_at(5.0, 0.0));
  track.push(0, resting_at(5.0, 0.0));
  track.push(50 * kMs, resting_at(5.0, 0.0));
  track.push(100 * kMs, resting_at(6.0, 0.0));  // another master moved it between two polls
  track.push(150 * kMs, moving_at(7.0, 0.0));
  track.push(200 * kMs, resting_at(8.0, 0.0));
  track.push(250 * kMs, resting_at(8.0, 0.0));
  track.push(300 * kMs, resting_at(8.0, 0.0));
  EXPECT_TRUE(track.truth_at(25 * kMs).at_rest);
  const TableTruth between_moves = track.truth_at(75 * kMs);
  ASSERT_TRUE(between_moves.known);
  EXPECT_FALSE(between_moves.at_rest) << "both polls said in position, but at different angles";
  EXPECT_FALSE(track.truth_at(125 * kMs).at_rest);
  EXPECT_FALSE(track.truth_at(175 * kMs).at_rest);
  EXPECT_FALSE(track.truth_at(225 * kMs).at_rest) << "the first poll period after a move is settling";
  EXPECT_TRUE(track.truth_at(275 * kMs).at_rest);
  EXPECT_TRUE(track.truth_at(250 * kMs).at_rest);
}

TEST(TableTrack, AnEncoderTogglingOneCountAtRestStillCountsAsRest) {
  TableTrack track(Mat3::Identity());
  track.push(-50 * kMs, resting_at(5.0, 0.0));
  track.push(0, resting_at(5.0, 0.0));
  track.push(50 * kMs, resting_at(5.001, 0.0));  // one count of the angle register
  track.push(100 * kMs, resting_at(5.004, 0.0));  // four counts: still creeping
  EXPECT_TRUE(track.truth_at(25 * kMs).at_rest);
  EXPECT_FALSE(track.truth_at(75 * kMs).at_rest);
}

TEST(TableTrack, ASampleNewerThanTheNewestPollHasNoTruthYet) {
  TableTrack track(Mat3::Identity());
  track.push(-50 * kMs, resting_at(0.0, 0.0));
  track.push(0, resting_at(0.0, 0.0));
  track.push(50 * kMs, resting_at(0.0, 0.0));
  EXPECT_FALSE(track.truth_at(51 * kMs).known);
  EXPECT_FALSE(track.truth_at(-51 * kMs).known) << "older than the oldest poll";
  track.push(100 * kMs, resting_at(0.0, 0.0));
  EXPECT_TRUE(track.truth_at(51 * kMs).known);
  EXPECT_TRUE(track.truth_at(51 * kMs).at_rest);
}

TEST(TableTrack, ALinkGapLeavesTheSamplesAroundItWithoutTruth) {
  TableTrack track(Mat3::Identity());
  track.push(0, resting_at(0.0, 0.0));
  track.push(50 * kMs, resting_at(0.0, 0.0));
  track.push_gap(100 * kMs);
  track.push(150 * kMs, resting_at(0.0, 0.0));
  track.push(200 * kMs, resting_at(0.0, 0.0));
  track.push(250 * kMs, resting_at(0.0, 0.0));
  EXPECT_TRUE(track.truth_at(25 * kMs).known);
  EXPECT_FALSE(track.truth_at(75 * kMs).known);
  EXPECT_FALSE(track.truth_at(125 * kMs).known);
  EXPECT_FALSE(track.truth_at(175 * kMs).at_rest) << "right after the gap the table's past is unknown";
  EXPECT_TRUE(track.truth_at(225 * kMs).at_rest);
}

TEST(TableTrack, KeepsTheNewestPollsWhenTheHistoryWrapsAround) {
  TableTrack track(Mat3::Identity());
  const int n = 3 * TableTrack::kCapacity + 7;
  for (int i = 0; i < n; ++i) track.push(i * 50 * kMs, moving_at(0.01 * i, 0.0));
  const std::int64_t t = (n - 2) * 50 * kMs + 25 * kMs;
  const TableTruth truth = track.truth_at(t);
  ASSERT_TRUE(truth.known);
  EXPECT_NEAR(truth.angles.roll_rad, 0.01 * (n - 1.5) * kDegToRad, 1e-12);
  EXPECT_FALSE(track.truth_at(0).known) << "that poll was overwritten long ago";
}

}  // namespace
}  // namespace redlab::rig
