// The still capture (rig/still_capture.hpp) on an in-process simulated rig over its real interfaces
// (a pty for the board, Modbus TCP on loopback for the table): a capture at rest keeps exactly
// round(T·rate) consecutive sets and measures the rate on the board's clock; a capture during which
// the table moves, one the caller aborts, and one on an e-stopped table are refused, each with its
// reason.
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <string>

#include <gtest/gtest.h>

#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/still_capture.hpp"

namespace redlab::rig {
namespace {

using namespace std::chrono_literals;

constexpr double kRate_Hz = 250.0;

/// The simulated rig in this process; the session homes its table at start (a table that powers
/// on homed has made no move, so it is not "in position" and the truth never counts it at rest).
SessionConfig simulated(double rate_Hz = kRate_Hz) {
  SimBenchOptions o;
  o.rate_Hz = rate_Hz;
  o.seed = 11;
  SessionConfig c = simulated_session_config(o);
  c.table.poll_period = 20ms;
  return c;
}

StillCaptureOptions short_capture(double seconds) {
  StillCaptureOptions o;
  o.seconds = seconds;
  o.lead_in_s = 0.1;
  o.table_timeout_s = 10.0;
  return o;
}

TEST(StillCapture, AtRestKeepsRoundTRateConsecutiveSetsAndMeasuresTheRateOnTheBoardsClock) {
  Session s(simulated());
  ASSERT_TRUE(s.start().ok());
  int calls = 0;
  const auto t0 = std::chrono::steady_clock::now();
  StillCapture c = capture_still(s, short_capture(2.0), [&](const StillCaptureProgress&) {
    ++calls;
    return true;
  });
  const double elapsed_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  s.stop();
  const long long n = std::llround(2.0 * kRate_Hz);
  ASSERT_EQ(c.counts.cols(), n);
  ASSERT_EQ(c.counts.rows(), s.block().channel_count());
  EXPECT_EQ(static_cast<long long>(c.last_seq - c.first_seq), n - 1) << "consecutive sets";
  std::printf("[ figures  ] %lld sets, measured %.4f Hz (configured %.0f), span %.4f s, %d progress calls in %.2f s\n",
              static_cast<long long>(c.counts.cols()), c.sample_rate_Hz, c.configured_rate_Hz, c.device_span_s, calls,
              elapsed_s);
  EXPECT_NEAR(c.sample_rate_Hz, kRate_Hz, 0.005 * kRate_Hz);
  EXPECT_EQ(c.configured_rate_Hz, kRate_Hz);
  EXPECT_GE(calls, static_cast<int>(5.0 * elapsed_s) - 1) << "at least 5 progress calls a second";
  // Level and at rest: the truth's specific force is g along +z, and every channel is noise
  // about its 0 g level (not constant, no rail).
  EXPECT_NEAR(c.f_inB.z(), kGravity, 1e-6);
  EXPECT_NEAR(std::abs(c.table_angles.roll_rad) + std::abs(c.table_angles.pitch_rad), 0.0, 1e-4);
  for (Eigen::Index i = 0; i < c.counts.rows(); ++i) {
    EXPECT_GT(c.counts.row(i).maxCoeff() - c.counts.row(i).minCoeff(), 5.0) << "channel " << i;
  }
}

TEST(StillCapture, WithoutAConfiguredRateMeasuresItOverTheLeadIn) {
  SessionConfig config = simulated();
  config.rate_Hz = 0.0;  // a real board whose rate the rig file does not give
  Session s(std::move(config));
  ASSERT_TRUE(s.start().ok());
  const StillCapture c = capture_still(s, short_capture(1.0));
  s.stop();
  // The lead-in's rate is measured on the board's exact clock, so N = round(T·rate) is exact.
  EXPECT_EQ(c.counts.cols(), std::llround(1.0 * kRate_Hz));
  EXPECT_EQ(c.configured_rate_Hz, 0.0);
  EXPECT_NEAR(c.sample_rate_Hz, kRate_Hz, 0.005 * kRate_Hz);
}

TEST(StillCapture, IsRefusedWhenTheTableMovesWithTheReason) {
  Session s(simulated());
  ASSERT_TRUE(s.start().ok());
  std::atomic<bool> moved{false};
  try {
    (void)capture_still(s, short_capture(10.0), [&](const StillCaptureProgress& p) {
      // A move once the capture has 0.4 s: the sets from the move's first poll on are not at rest.
      if (p.phase == StillCapturePhase::kCollecting && p.collected_s > 0.4 && !moved.exchange(true)) {
        (void)s.submit(session_command(s, "move 5 0"));
      }
      return true;
    });
    ADD_FAILURE() << "the capture was not refused";
  } catch (const StillCaptureError& e) {
    std::printf("[ figures  ] refused: %s\n", e.what());
    EXPECT_EQ(e.problem(), StillCaptureProblem::kTableMoved) << e.what();
    EXPECT_NE(std::string(e.what()).find("the table moved during the capture"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("capture again"), std::string::npos) << e.what();
  }
  EXPECT_TRUE(moved.load());
  s.stop();
}

TEST(StillCapture, IsAbortedWhenTheProgressCallbackSaysSo) {
  Session s(simulated());
  ASSERT_TRUE(s.start().ok());
  try {
    (void)capture_still(s, short_capture(10.0),
                        [&](const StillCaptureProgress& p) { return !(p.phase == StillCapturePhase::kCollecting); });
    ADD_FAILURE() << "the capture was not aborted";
  } catch (const StillCaptureError& e) {
    EXPECT_EQ(e.problem(), StillCaptureProblem::kAborted) << e.what();
  }
  s.stop();
}

TEST(StillCapture, WaitsForAnEStoppedTableAndGivesUpWithTheReasonAndWhatToDo) {
  Session s(simulated());
  ASSERT_TRUE(s.start().ok());
  ASSERT_EQ(s.wait(s.submit(session_command(s, "estop")), 5s).status, CommandStatus::kOk);
  StillCaptureOptions o = short_capture(1.0);
  o.table_timeout_s = 0.5;
  std::string last_message;
  try {
    (void)capture_still(s, o, [&](const StillCaptureProgress& p) {
      last_message = p.message;
      return true;
    });
    ADD_FAILURE() << "the capture was not refused";
  } catch (const StillCaptureError& e) {
    EXPECT_EQ(e.problem(), StillCaptureProblem::kTableNotReady) << e.what();
    EXPECT_NE(std::string(e.what()).find("emergency stop is latched"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("reset"), std::string::npos) << e.what();
  }
  EXPECT_NE(last_message.find("waiting: "), std::string::npos) << "the wait was shown: " << last_message;
  s.stop();
}

TEST(StillCapture, RefusesOptionsThatCannotWork) {
  Session s(simulated());
  EXPECT_THROW((void)capture_still(s, short_capture(1.0)), std::invalid_argument) << "not started";
  ASSERT_TRUE(s.start().ok());
  EXPECT_THROW((void)capture_still(s, short_capture(0.0)), std::invalid_argument);
  EXPECT_THROW((void)capture_still(s, short_capture(0.02)), std::invalid_argument) << "5 sets";
  StillCaptureOptions slow = short_capture(1.0);
  slow.period = 500ms;
  EXPECT_THROW((void)capture_still(s, slow), std::invalid_argument) << "progress under 5 times a second";
  s.stop();
}

}  // namespace
}  // namespace redlab::rig
