// The calibration wizard (rig/calibration_wizard.hpp) on an in-process simulated rig over its real
// interfaces (a pty for the board, Modbus TCP on loopback for the table), with the units' seeded
// spread on: it recovers the simulator's true unit parameters within their reported standard
// errors, never uses a sample taken while the table moves or from another position, retries a
// disturbed position with the reason, pauses, resumes and aborts, waits out a table fault, and
// refuses a plan that cannot calibrate the block or that the table cannot reach.
//
// The table is made fast (360 °/s, a 20 ms settling constant) and the positions short (0.3 s at
// 200 Hz, 60 samples) so that a plan runs in a few seconds.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <mutex>
#include <thread>
#include <vector>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "redlab/estimators/calibration.hpp"
#include "redlab/rig/calibration_plan.hpp"
#include "redlab/rig/calibration_wizard.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/sim_calibration.hpp"
#include "redlab/rig/table_profile.hpp"
#include "redlab/rig/table_server.hpp"

namespace redlab::rig {
namespace {

using namespace std::chrono_literals;

constexpr double kRate_Hz = 200.0;
constexpr double kSeconds = 0.3;

template <class Done>
bool eventually(Done done, std::chrono::milliseconds timeout = 20s) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (done()) return true;
    std::this_thread::sleep_for(5ms);
  }
  return done();
}

/// The simulated rig in this process, units with spread, converted nominally (the wizard reads
/// raw counts; the conversion only sets what it expects), with a fast table.
SessionConfig fast_session(std::uint64_t seed) {
  SimBenchOptions o;
  o.rate_Hz = kRate_Hz;
  o.seed = seed;
  o.unit_spread = true;
  o.nominal = true;
  SessionConfig c = simulated_session_config(o);
  SimRigConfig& sim = std::get<SimRigConfig>(c.sim);
  sim.table.limits.max_speed_rad_s = 360.0 * kDegToRad;
  sim.table.home_speed_rad_s = 360.0 * kDegToRad;
  sim.table.settle_time_constant_s = 0.02;
  sim.table.in_position_dwell_s = 0.05;
  sim.table.start_homed = true;
  c.table.controller.default_speed_rad_s = 360.0 * kDegToRad;
  c.table.poll_period = 20ms;
  return c;
}

CalibrationWizardOptions fast_options() {
  CalibrationWizardOptions o;
  o.settle_window_s = 0.05;
  o.settle_timeout_s = 5.0;
  o.move_margin_s = 5.0;
  return o;
}

CalibrationPlan plan_for(const Session& s, const std::string& spec) {
  PlanRig r;
  r.block = s.block();
  r.seconds = kSeconds;
  return make_calibration_plan(spec, r);
}

/// Every sample set of the session with the table's truth at its time: a second consumer that
/// checks the wizard's records sample by sample.
class TruthRecorder {
 public:
  struct Entry {
    daq::RawSample sample;
    TableTruth truth;
  };
  explicit TruthRecorder(Session& s) : s_(s), tap_(s.open_tap()) {
    thread_ = std::thread([this] { loop(); });
  }
  ~TruthRecorder() { stop(); }
  void stop() {
    stop_.store(true);
    if (thread_.joinable()) thread_.join();
    s_.close_tap(tap_);
  }
  /// After stop().
  const std::vector<Entry>& entries() const { return entries_; }
  std::uint64_t dropped() const { return tap_->dropped(); }

 private:
  void loop() {
    std::vector<daq::RawSample> waiting;
    daq::RawSample x;
    while (!stop_.load()) {
      while (tap_->pop(x)) waiting.push_back(x);
      const std::int64_t newest = s_.table()->track().newest_ns();
      std::size_t k = 0;
      for (; k < waiting.size() && waiting[k].host_time_ns <= newest; ++k) {
        entries_.push_back({waiting[k], s_.truth_at(waiting[k].host_time_ns)});
      }
      waiting.erase(waiting.begin(), waiting.begin() + static_cast<std::ptrdiff_t>(k));
      std::this_thread::sleep_for(5ms);
    }
  }
  Session& s_;
  std::shared_ptr<SampleTap> tap_;
  std::atomic<bool> stop_{false};
  std::vector<Entry> entries_;
  std::thread thread_;
};

bool has_log(const CalibrationWizard& w, PositionProblem problem, std::string* text = nullptr) {
  std::vector<WizardLogEntry> log;
  (void)w.log_since(0, log);
  for (const WizardLogEntry& e : log) {
    if (e.problem == problem) {
      if (text != nullptr) *text = e.text;
      return true;
    }
  }
  return false;
}

std::string all_log(const CalibrationWizard& w) {
  std::vector<WizardLogEntry> log;
  (void)w.log_since(0, log);
  std::string all;
  for (const WizardLogEntry& e : log) all += e.text + "\n";
  return all;
}

TEST(CalibrationWizard, RecoversTheSimulatedUnitsWithinTheirStandardErrors) {
  constexpr std::uint64_t kSeed = 3;
  Session s(fast_session(kSeed));
  ASSERT_TRUE(s.start().ok());
  TruthRecorder recorder(s);
  CalibrationWizard w(s, plan_for(s, "6"), fast_options());
  ASSERT_TRUE(w.check().prediction.has_value());
  w.start();
  ASSERT_TRUE(eventually([&] { return w.finished(); }, 60s)) << to_string(w.progress().state);
  recorder.stop();
  const WizardProgress p = w.progress();
  ASSERT_EQ(p.state, WizardState::kDone) << p.message << "\n" << all_log(w);
  const CalibrationResult* r = w.result();
  ASSERT_NE(r, nullptr);
  ASSERT_EQ(r->positions.size(), 6U);

  // Every sample the wizard kept is a sample of the session, in one unbroken run per position,
  // taken with the table at rest at that position's commanded angles: none from a move, none from
  // another position.
  ASSERT_EQ(recorder.dropped(), 0U);
  for (const PositionRecord& rec : r->positions) {
    std::vector<const TruthRecorder::Entry*> run;
    for (const TruthRecorder::Entry& e : recorder.entries()) {
      const double t = s.to_session_s(e.sample.host_time_ns);
      if (t >= rec.first_host_s && t <= rec.last_host_s) run.push_back(&e);
    }
    ASSERT_EQ(static_cast<long>(run.size()), rec.samples.cols()) << rec.label;
    for (std::size_t k = 0; k < run.size(); ++k) {
      const TruthRecorder::Entry& e = *run[k];
      ASSERT_TRUE(e.truth.known && e.truth.at_rest) << rec.label << " sample " << k;
      EXPECT_NEAR(e.truth.angles.roll_rad, rec.angles.roll_rad, kPositionTolerance_rad) << rec.label;
      EXPECT_NEAR(e.truth.angles.pitch_rad, rec.angles.pitch_rad, kPositionTolerance_rad) << rec.label;
      if (k > 0) {
        EXPECT_EQ(e.sample.seq, run[k - 1]->sample.seq + 1U) << rec.label;
      }
      for (int c = 0; c < s.block().channel_count(); ++c) {
        ASSERT_EQ(rec.samples(c, static_cast<Eigen::Index>(k)), e.sample.counts[static_cast<std::size_t>(c)]);
      }
    }
    // The position's force is the tumble plan's: ±g along a block axis.
    EXPECT_NEAR(rec.f_inB.norm(), kGravity, 1e-3) << rec.label;
    EXPECT_NEAR(rec.f_inB.cwiseAbs().maxCoeff(), kGravity, 1e-3) << rec.label;
  }

  // The fit against the simulator's truth for these units: error / reported standard error. With
  // the model exact (the simulator's chain at rest is y = k·n·f + b plus quantisation, 25 °C,
  // nominal supply) these are N(0, 1) draws, nearly independent across channels; 32 of them.
  // |z| < 4.5 for each: a false failure has probability 32 · 6.8e-6 = 2e-4. Their RMS is
  // √(χ²₃₂/32): 0.55 … 1.45 holds with probability > 0.998.
  const std::vector<SensorModel> models(static_cast<std::size_t>(s.block().sensor_count()), SensorModel::kAdxl203);
  const SimTruthCalibration truth = sim_truth_calibration(s.block(), models, kSeed, 25.0);
  double sum_z2 = 0.0;
  double sum_z = 0.0;
  int count = 0;
  for (int c = 0; c < s.block().channel_count(); ++c) {
    const estimators::ChannelFit& fit = r->fit.channels[static_cast<std::size_t>(c)];
    const double k = 1.0 / truth.conversion[static_cast<std::size_t>(c)].scale_mps2_per_count;
    const double b = truth.conversion[static_cast<std::size_t>(c)].offset_counts;
    const estimators::AxisParameters axis =
        estimators::axis_parameters(k * truth.block.axis_inB(c), s.block().axis_inB(c));
    const double true_value[4] = {k, b, axis.tilt_u_rad, axis.tilt_w_rad};
    const double fitted[4] = {fit.scale_counts_per_mps2, fit.bias_counts, fit.tilt_u_rad, fit.tilt_w_rad};
    for (int q = 0; q < 4; ++q) {
      const double z = (fitted[q] - true_value[q]) / fit.se[static_cast<std::size_t>(q)];
      EXPECT_LT(std::abs(z), 4.5) << s.block().channel_label(c) << " "
                                  << estimators::to_string(static_cast<estimators::ChannelParameter>(q)) << ": fit "
                                  << fitted[q] << " true " << true_value[q] << " se "
                                  << fit.se[static_cast<std::size_t>(q)];
      sum_z += z;
      sum_z2 += z * z;
      ++count;
    }
  }
  const double rms = std::sqrt(sum_z2 / count);
  std::printf("z over %d parameters: mean %.3f, rms %.3f; misfit factor %.3f\n", count, sum_z / count, rms,
              r->fit.se_inflation);
  EXPECT_GT(rms, 0.55);
  EXPECT_LT(rms, 1.45);
  // Their mean has a standard deviation of 1/√32 = 0.18: below 0.8 in size (4.5 of them).
  EXPECT_LT(std::abs(sum_z / count), 0.8);
  // The file carries the fit with its provenance.
  EXPECT_EQ(r->file.channel_count(), s.block().channel_count());
  EXPECT_EQ(r->file.provenance.positions, 6);
  EXPECT_EQ(r->file.provenance.plan, "6");
  EXPECT_EQ(r->file.provenance.sample_rate_Hz, kRate_Hz);
  for (const int n : r->file.provenance.samples_per_position) EXPECT_EQ(n, static_cast<int>(kSeconds * kRate_Hz));
  s.stop();
}

TEST(CalibrationWizard, FindsTheTableOffsetsOfATiltedSimulatedTableWithinTheirStandardErrors) {
  // The simulated table's base 0.4° off level about x and 0.3° about y; the 12-position plan
  // moves both axes, so the joint fit sees them. Their errors over the reported standard errors
  // are two N(0, 1) draws: |z| < 4.5 fails with probability 1.4e-5. The channels' fit stays
  // clean (no misfit), which a level-table fit of the same data would not be (χ²/dof ≈ 10³ at
  // these figures; estimators/test_table_offsets.cpp).
  const estimators::TableOffsets truth{0.4 * kDegToRad, -0.3 * kDegToRad};
  SessionConfig c = fast_session(5);
  std::get<SimRigConfig>(c.sim).table_offsets = truth;
  Session s(std::move(c));
  ASSERT_TRUE(s.start().ok());
  CalibrationWizardOptions options = fast_options();
  options.fit.table_offsets = true;
  CalibrationWizard w(s, plan_for(s, "12"), options);
  ASSERT_TRUE(w.check().prediction.has_value()) << w.check().refusal();
  ASSERT_TRUE(w.check().prediction->table_offsets_se.has_value());
  w.start();
  ASSERT_TRUE(eventually([&] { return w.finished(); }, 90s)) << to_string(w.progress().state);
  ASSERT_EQ(w.progress().state, WizardState::kDone) << w.progress().message << "\n" << all_log(w);
  const CalibrationResult* r = w.result();
  ASSERT_NE(r, nullptr);
  ASSERT_TRUE(r->fit.table_offsets.has_value());
  const auto& o = *r->fit.table_offsets;
  std::printf("table offsets: roll %.5f ± %.5f °, pitch %.5f ± %.5f ° (truth 0.4, -0.3); misfit factor %.3f\n",
              o.value.roll_rad * kRadToDeg, o.se[0] * kRadToDeg, o.value.pitch_rad * kRadToDeg, o.se[1] * kRadToDeg,
              r->fit.se_inflation);
  EXPECT_LT(std::abs(o.value.roll_rad - truth.roll_rad), 4.5 * o.se[0]);
  EXPECT_LT(std::abs(o.value.pitch_rad - truth.pitch_rad), 4.5 * o.se[1]);
  EXPECT_EQ(r->fit.se_inflation, 1.0);
  ASSERT_TRUE(r->file.table_offsets.has_value());
  EXPECT_EQ(r->file.table_offsets->roll_rad, o.value.roll_rad);
  s.stop();
}

/// Waits until the wizard collects at `position` with at least `seconds` collected.
bool collecting_at(const CalibrationWizard& w, int position, double seconds = 0.0) {
  return eventually([&] {
    const WizardProgress p = w.progress();
    return p.state == WizardState::kCollecting && p.position == position && p.collected_s >= seconds;
  });
}

TEST(CalibrationWizard, RetriesADisturbedPositionAndSaysWhy) {
  Session s(fast_session(5));
  ASSERT_TRUE(s.start().ok());
  CalibrationWizardOptions o = fast_options();
  o.max_retries = 4;
  CalibrationWizard w(s, plan_for(s, "6"), o);
  w.start();
  const auto run = [&](const std::string& text) {
    const CommandOutcome out = s.wait(s.submit(session_command(s, text)), 5s);
    EXPECT_EQ(out.status, CommandStatus::kOk) << text << ": " << out.text;
  };

  // A noise burst while collecting: too noisy, the channel named.
  ASSERT_TRUE(collecting_at(w, 0));
  run("noise 10");
  std::string why;
  ASSERT_TRUE(eventually([&] { return has_log(w, PositionProblem::kNoisy, &why); })) << all_log(w);
  EXPECT_NE(why.find("expected variance"), std::string::npos) << why;
  run("noise 1");
  ASSERT_TRUE(eventually([&] { return w.progress().done >= 1; })) << all_log(w);

  // A bias step on sensor 2 half-way through a collection: a step between the blocks, on one of
  // sensor 2's channels. 0.3 m/s² is 400 counts, 30 times the channels' noise.
  ASSERT_TRUE(collecting_at(w, 1, 0.15));
  run("fault 2 bias-step 0.3");
  ASSERT_TRUE(eventually([&] { return has_log(w, PositionProblem::kDisturbed, &why); })) << all_log(w);
  EXPECT_NE(why.find(s.block().sensor(1).name), std::string::npos) << why;
  EXPECT_NE(why.find("while collecting"), std::string::npos) << why;
  run("clear 2");
  ASSERT_TRUE(eventually([&] { return w.progress().done >= 2; })) << all_log(w);

  // The table moved away by someone else while collecting: the position is taken again.
  ASSERT_TRUE(collecting_at(w, 2, 0.1));
  const TableAngles there = w.progress().target;
  run(fmt::format("move {} {}", there.roll_rad * kRadToDeg + 5.0, there.pitch_rad * kRadToDeg));
  ASSERT_TRUE(eventually([&] { return has_log(w, PositionProblem::kLeftPosition, &why); })) << all_log(w);
  EXPECT_NE(why.find("left the position"), std::string::npos) << why;
  ASSERT_TRUE(eventually([&] { return w.progress().done >= 3; })) << all_log(w);
  EXPECT_GE(w.progress().retries, 3);

  w.abort();
  ASSERT_TRUE(eventually([&] { return w.finished(); }));
  EXPECT_EQ(w.progress().state, WizardState::kAborted);
  EXPECT_EQ(w.result(), nullptr);
  s.stop();
}

/// Noise that does not go away keeps the block from settling (its windows vary 100 times too
/// much); with no retries allowed the user is asked at once. Returns the question's progress.
WizardProgress ask_with_noise(Session& s, CalibrationWizard& w) {
  EXPECT_EQ(s.wait(s.submit(session_command(s, "noise 10")), 5s).status, CommandStatus::kOk);
  EXPECT_TRUE(eventually([&] { return w.progress().state == WizardState::kAsking; })) << all_log(w);
  return w.progress();
}

TEST(CalibrationWizard, AsksAfterTheRetriesAndSkipsWhenTheRestStillCalibrates) {
  Session s(fast_session(6));
  ASSERT_TRUE(s.start().ok());
  CalibrationWizardOptions o = fast_options();
  o.max_retries = 0;
  o.settle_timeout_s = 1.0;
  const CalibrationPlan plan = plan_for(s, "6");
  CalibrationWizard w(s, plan, o);
  w.start();
  ASSERT_TRUE(eventually([&] { return w.progress().state == WizardState::kMoving; }));
  const WizardProgress p = ask_with_noise(s, w);
  ASSERT_EQ(p.state, WizardState::kAsking);
  EXPECT_EQ(p.last_problem, PositionProblem::kNotSettling);
  EXPECT_NE(p.question.find("Retry, skip"), std::string::npos) << p.question;
  // Five of the six ±axis positions still separate every parameter of every channel.
  std::vector<Vec3> rest = plan.f_inB;
  rest.erase(rest.begin() + p.position);
  EXPECT_NO_THROW(estimators::check_plan(s.block(), rest));
  EXPECT_TRUE(p.skip_possible);
  w.answer(WizardDecision::kSkip);
  ASSERT_TRUE(eventually([&] { return w.progress().skipped == 1; })) << all_log(w);
  EXPECT_EQ(w.progress().position, p.position + 1);
  EXPECT_NE(all_log(w).find("skipped, as asked"), std::string::npos);
  w.abort();
  ASSERT_TRUE(eventually([&] { return w.finished(); }));
  EXPECT_EQ(w.progress().state, WizardState::kAborted);
  s.stop();
}

TEST(CalibrationWizard, RefusesToSkipAPositionThePlanCannotDoWithoutAndRetriesOnRequest) {
  Session s(fast_session(10));
  ASSERT_TRUE(s.start().ok());
  CalibrationWizardOptions o = fast_options();
  o.max_retries = 0;
  o.settle_timeout_s = 1.0;
  // Four positions for four parameters per channel: none can be left out.
  PlanRig r;
  r.block = s.block();
  r.seconds = kSeconds;
  const ExpectedChannels expected = expected_channels(s.config(), kRate_Hz);
  r.noise = expected.noise;
  r.scale_counts_per_mps2 = expected.scale_counts_per_mps2;
  CalibrationWizard w(s, make_calibration_plan("optimal:4", r), o);
  w.start();
  ASSERT_TRUE(eventually([&] { return w.progress().state == WizardState::kMoving; }));
  const WizardProgress p = ask_with_noise(s, w);
  ASSERT_EQ(p.state, WizardState::kAsking);
  EXPECT_FALSE(p.skip_possible);
  EXPECT_NE(p.question.find("not possible"), std::string::npos) << p.question;
  w.answer(WizardDecision::kSkip);
  ASSERT_TRUE(eventually([&] { return all_log(w).find("cannot skip") != std::string::npos; })) << all_log(w);
  EXPECT_EQ(w.progress().state, WizardState::kAsking);
  EXPECT_EQ(w.progress().skipped, 0);
  ASSERT_EQ(s.wait(s.submit(session_command(s, "noise 1")), 5s).status, CommandStatus::kOk);
  w.answer(WizardDecision::kRetry);
  ASSERT_TRUE(eventually([&] { return w.progress().done == p.done + 1; })) << all_log(w);
  w.abort();
  ASSERT_TRUE(eventually([&] { return w.finished(); }));
  s.stop();
}

TEST(CalibrationWizard, ReportsASaturatedChannelAndAsks) {
  Session s(fast_session(11));
  ASSERT_TRUE(s.start().ok());
  CalibrationWizardOptions o = fast_options();
  o.max_retries = 1;
  CalibrationWizard w(s, plan_for(s, "6"), o);
  w.start();
  ASSERT_TRUE(eventually([&] { return w.progress().state == WizardState::kMoving; }));
  // Sensor 3 latched at its high rail: every sample set carries the saturated bit.
  ASSERT_EQ(s.wait(s.submit(session_command(s, "fault 3 dead-rail")), 5s).status, CommandStatus::kOk);
  ASSERT_TRUE(eventually([&] { return w.progress().state == WizardState::kAsking; })) << all_log(w);
  EXPECT_EQ(w.progress().last_problem, PositionProblem::kSaturated);
  EXPECT_EQ(w.progress().retries, 1) << "one retry before the question";
  std::string why;
  ASSERT_TRUE(has_log(w, PositionProblem::kSaturated, &why));
  EXPECT_NE(why.find("saturated status bit"), std::string::npos) << why;
  w.answer(WizardDecision::kAbort);
  ASSERT_TRUE(eventually([&] { return w.finished(); }));
  EXPECT_EQ(w.progress().state, WizardState::kAborted);
  s.stop();
}

TEST(CalibrationWizard, PausesResumesAndAborts) {
  Session s(fast_session(7));
  ASSERT_TRUE(s.start().ok());
  CalibrationWizard w(s, plan_for(s, "6"), fast_options());
  w.start();
  ASSERT_TRUE(collecting_at(w, 0, 0.1));
  w.pause();
  ASSERT_TRUE(eventually([&] { return w.progress().state == WizardState::kPaused; }));
  std::this_thread::sleep_for(300ms);
  EXPECT_EQ(w.progress().state, WizardState::kPaused);
  EXPECT_EQ(w.progress().done, 0) << "nothing is collected while paused";
  const double resumed_s = s.now_s();
  w.resume();
  ASSERT_TRUE(eventually([&] { return w.progress().done >= 1; })) << all_log(w);
  w.abort();
  ASSERT_TRUE(eventually([&] { return w.finished(); }));
  EXPECT_EQ(w.progress().state, WizardState::kAborted);
  EXPECT_EQ(w.result(), nullptr);
  w.join();
  // The position restarted after the pause: none of what was collected before it was kept. (The
  // record itself is not public after an abort; the log says when the position was kept.)
  std::vector<WizardLogEntry> log;
  (void)w.log_since(0, log);
  const auto kept = std::find_if(log.begin(), log.end(),
                                 [](const WizardLogEntry& e) { return e.text.find("samples kept") != std::string::npos; });
  ASSERT_NE(kept, log.end());
  EXPECT_GT(kept->t_s, resumed_s + kSeconds);
  s.stop();
}

TEST(CalibrationWizard, PausesOnATableFaultAndResumesWhenTheTableIsBack) {
  Session s(fast_session(8));
  ASSERT_TRUE(s.start().ok());
  auto* sim = dynamic_cast<SimRigInProcess*>(s.sim());
  ASSERT_NE(sim, nullptr);
  CalibrationWizard w(s, plan_for(s, "6"), fast_options());
  w.start();
  ASSERT_TRUE(collecting_at(w, 0, 0.05));
  sim->rig()->table().with_model([](TableModel& m) { m.set_limit_switch_tripped(TableAxis::kRoll, true); });
  ASSERT_TRUE(eventually([&] { return w.progress().state == WizardState::kFaulted; })) << all_log(w);
  EXPECT_NE(w.progress().message.find("limit-switch"), std::string::npos) << w.progress().message;
  std::this_thread::sleep_for(200ms);
  EXPECT_EQ(w.progress().state, WizardState::kFaulted);
  EXPECT_EQ(w.progress().done, 0);
  sim->rig()->table().with_model([](TableModel& m) { m.set_limit_switch_tripped(TableAxis::kRoll, false); });
  const double reset_s = s.now_s();
  ASSERT_EQ(s.wait(s.submit(session_command(s, "reset")), 5s).status, CommandStatus::kOk);
  ASSERT_TRUE(eventually([&] { return w.progress().done >= 1; })) << all_log(w);
  const std::string log = all_log(w);
  EXPECT_NE(log.find("the table is back"), std::string::npos) << log;
  std::vector<WizardLogEntry> entries;
  (void)w.log_since(0, entries);
  const auto kept = std::find_if(entries.begin(), entries.end(), [](const WizardLogEntry& e) {
    return e.text.find("samples kept") != std::string::npos;
  });
  ASSERT_NE(kept, entries.end());
  EXPECT_GT(kept->t_s, reset_s + kSeconds) << "the position was collected again after the fault";
  w.abort();
  ASSERT_TRUE(eventually([&] { return w.finished(); }));
  s.stop();
}

TEST(CalibrationWizard, RefusesAPlanThatCannotSeparateAParameterNamingTheChannel) {
  Session s(fast_session(9));  // not started: the check needs no table
  CalibrationPlan level;
  level.spec = level.name = "level";
  for (int k = 0; k < 3; ++k) {
    PlanPosition p;
    p.name = "level " + std::to_string(k + 1);
    p.dwell_s = 1.0;
    level.positions.push_back(p);
    level.f_inB.push_back(static_specific_force_inB(p.angles, Mat3::Identity()));
  }
  try {
    CalibrationWizard w(s, level, fast_options());
    FAIL() << "a plan of one attitude was accepted";
  } catch (const CalibrationRefusedError& e) {
    const PlanCheck& c = e.check();
    ASSERT_GE(c.channel, 0);
    EXPECT_NE(std::string(e.what()).find(s.block().channel_label(c.channel)), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("cannot"), std::string::npos) << e.what();
    EXPECT_TRUE(c.unreachable.empty());
  }

  // A position beyond the table's roll limits is named with its value and the limit.
  CalibrationPlan six = plan_for(s, "6");
  six.positions[2].angles.roll_rad = 120.0 * kDegToRad;
  six.positions[2].where = "plan.toml:9";
  CalibrationWizardOptions o = fast_options();
  o.limits = TableLimits{};
  try {
    CalibrationWizard w(s, six, o);
    FAIL() << "an unreachable position was accepted";
  } catch (const CalibrationRefusedError& e) {
    ASSERT_EQ(e.check().unreachable.size(), 1U) << e.what();
    EXPECT_NE(e.check().unreachable[0].find("plan.toml:9: position 3"), std::string::npos) << e.what();
    EXPECT_NE(e.check().unreachable[0].find("roll 120°"), std::string::npos) << e.what();
  }
}

TEST(CalibrationPlan, TumblePlansGiveTheirForcesAtReachableAttitudes) {
  PlanRig r;
  r.seconds = 2.0;
  // A block mounted yawed 30° and pitched 10° on the table: the attitudes still give the plan's
  // forces, through the one gravity projection.
  r.R_BtoT = mount_rotation_zyx(30.0 * kDegToRad, 10.0 * kDegToRad, 0.0);
  for (const int n : {6, 12, 24}) {
    const CalibrationPlan plan = make_calibration_plan(std::to_string(n), r);
    ASSERT_EQ(plan.positions.size(), static_cast<std::size_t>(n));
    std::vector<Vec3> want = estimators::tumble_plan_f_inB(n);
    EXPECT_TRUE(plan_limit_problems(plan.positions, r.limits).empty());
    for (std::size_t i = 0; i < plan.positions.size(); ++i) {
      EXPECT_EQ(plan.positions[i].dwell_s, 2.0);
      const Vec3 f = static_specific_force_inB(plan.positions[i].angles, r.R_BtoT);
      EXPECT_LT((f - plan.f_inB[i]).norm(), 1e-12);
      const auto match = std::find_if(want.begin(), want.end(), [&](const Vec3& g) { return (g - f).norm() < 1e-9; });
      ASSERT_NE(match, want.end()) << n << " position " << i << " gives " << f.transpose();
      want.erase(match);  // each of the plan's forces once
    }
  }
}

TEST(CalibrationPlan, OptimalPlanStaysWithinTheLimitsAndBeatsTheSixPositionPlan) {
  PlanRig r;
  r.seconds = 1.0;
  // A table that rolls only ±45°: the plan must live with it.
  r.limits.roll = {-45.0 * kDegToRad, 45.0 * kDegToRad};
  r.noise.R = MatNN::Identity(8, 8) * 160.0;  // ≈ 12.6 counts rms, the ADXL-203 at 100 Hz
  r.noise.c = VecN::Ones(8);
  r.noise.sample_rate_Hz = 100.0;
  r.scale_counts_per_mps2 = VecN::Constant(8, 1336.0);
  const CalibrationPlan optimal = make_calibration_plan("optimal:8", r);
  ASSERT_EQ(optimal.positions.size(), 8U);
  EXPECT_TRUE(plan_limit_problems(optimal.positions, r.limits).empty());
  const estimators::PlanPrediction best =
      estimators::predict_plan(r.block, optimal.f_inB, r.seconds, r.noise, r.scale_counts_per_mps2);
  // Any 8 of the grid's attitudes do worse or equal: compare with the first 8 of the 24-position
  // tumble plan that the limited table can reach.
  PlanRig wide = r;
  wide.limits = TableLimits{};
  const CalibrationPlan tumble = make_calibration_plan("24", wide);
  std::vector<Vec3> reachable;
  for (std::size_t i = 0; i < tumble.positions.size() && reachable.size() < 8; ++i) {
    const TableAngles a = table_angles_for_up_inB(tumble.f_inB[i], r.R_BtoT, r.limits);
    if (r.limits.roll.contains(a.roll_rad) && r.limits.pitch.contains(a.pitch_rad)) reachable.push_back(tumble.f_inB[i]);
  }
  ASSERT_EQ(reachable.size(), 8U);
  const estimators::PlanPrediction other =
      estimators::predict_plan(r.block, reachable, r.seconds, r.noise, r.scale_counts_per_mps2);
  EXPECT_GE(best.log_det_information, other.log_det_information);
  EXPECT_THROW((void)make_calibration_plan("optimal:3", r), PlanSpecError);
  EXPECT_THROW((void)make_calibration_plan("optimal:x", r), PlanSpecError);
  EXPECT_THROW((void)make_calibration_plan("seven", r), PlanSpecError);
}

}  // namespace
}  // namespace redlab::rig
