// The Session (rig/session.hpp) against the simulated rig over its real interfaces (a pty for the
// board, Modbus TCP on loopback for the table): bring-up order, a table that fails while the
// sensors stream, commands and their outcomes, events in true time order, three consumers at
// once, the truth at each sample's time when another master moves the table, and a "real" rig
// (a pty board and a TCP table the Session did not start).
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <thread>

#include <gtest/gtest.h>

#include "redlab/rig/session.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/table_controller.hpp"
#include "redlab/rig/table_server.hpp"
#include "closed_port.hpp"

namespace redlab::rig {
namespace {

using namespace std::chrono_literals;

/// Waits until `done()` or `timeout`; true if done.
template <class Done>
bool eventually(Done done, std::chrono::milliseconds timeout = 10s) {
  const auto end = std::chrono::steady_clock::now() + timeout;
  while (std::chrono::steady_clock::now() < end) {
    if (done()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return done();
}

SessionConfig simulated(double rate_Hz = 200.0) {
  SimBenchOptions o;
  o.rate_Hz = rate_Hz;
  o.seed = 7;
  return simulated_session_config(o);  // in process: no exe
}

std::vector<SessionEvent> all_events(const Session& s) {
  std::vector<SessionEvent> e;
  (void)s.events_since(0, e);
  return e;
}

const SessionEvent* find_event(const std::vector<SessionEvent>& events, SessionEvent::Kind kind,
                               const std::string& text_part) {
  for (const SessionEvent& e : events) {
    if (e.kind == kind && e.text.find(text_part) != std::string::npos) return &e;
  }
  return nullptr;
}

/// Submits `text` and waits for its outcome.
CommandOutcome run_command(Session& s, const std::string& text, std::chrono::milliseconds timeout = 5s) {
  return s.wait(s.submit(session_command(s, text)), timeout);
}

/// Waits until the table is homed and in position.
bool table_at_rest(Session& s) {
  return eventually([&] {
    SessionSnapshot snap;
    s.snapshot(snap);
    return snap.table.have_status && snap.table.status.homed && snap.table.status.in_position &&
           !snap.table.status.moving;
  });
}

using test::closed_port;

TEST(Session, BringsTheComponentsUpInDependencyOrderAndDownInReverse) {
  Session s(simulated());
  const Transition t = s.start();
  ASSERT_TRUE(t.ok()) << t.message;
  SessionSnapshot snap;
  s.snapshot(snap);
  ASSERT_EQ(snap.components.size(), 3U);
  EXPECT_EQ(snap.components[0].name, "simulated rig");
  EXPECT_EQ(snap.components[1].name, "sensor board");
  EXPECT_EQ(snap.components[2].name, "tilt table");
  for (const ComponentView& c : snap.components) EXPECT_EQ(c.state, ComponentState::kActive) << c.name;
  ASSERT_TRUE(eventually([&] { return all_events(s).size() >= 3; }));
  const std::vector<SessionEvent> e = all_events(s);
  std::vector<std::string> order;
  for (const SessionEvent& ev : e) {
    if (ev.kind == SessionEvent::Kind::kComponent && ev.text == "active") order.push_back(ev.source);
  }
  EXPECT_EQ(order, (std::vector<std::string>{"simulated rig", "sensor board", "tilt table"}));
  s.stop();
  s.snapshot(snap);
  for (const ComponentView& c : snap.components) EXPECT_EQ(c.state, ComponentState::kInactive) << c.name;
  EXPECT_EQ(s.sim()->state(), ComponentState::kInactive);
}

TEST(Session, EveryCommandGetsOneOutcomeOkRefusedOrFailed) {
  Session s(simulated());
  ASSERT_TRUE(s.start().ok());
  ASSERT_TRUE(table_at_rest(s));

  EXPECT_EQ(run_command(s, "move 10 0 30").status, CommandStatus::kOk);
  const CommandOutcome out_of_limits = run_command(s, "move 120 0");
  EXPECT_EQ(out_of_limits.status, CommandStatus::kRefused);
  EXPECT_NE(out_of_limits.text.find("roll"), std::string::npos) << out_of_limits.text;
  EXPECT_EQ(run_command(s, "fault 2 bias-step 2").status, CommandStatus::kOk);
  const CommandOutcome bad_value = run_command(s, "fault 1 noise -1");
  EXPECT_EQ(bad_value.status, CommandStatus::kRefused) << bad_value.text;
  EXPECT_EQ(run_command(s, "recover table").status, CommandStatus::kRefused) << "it is not in error";
  EXPECT_THROW((void)session_command(s, "fault 9 stuck"), SessionCommandError);
  EXPECT_THROW((void)session_command(s, "frobnicate"), SessionCommandError);

  SessionCommand wrong_size;
  wrong_size.kind = SessionCommand::Kind::kSetCalibration;
  wrong_size.text = "set calibration";
  wrong_size.calibration.resize(3);
  const CommandOutcome refused_cal = s.wait(s.submit(wrong_size), 5s);
  EXPECT_EQ(refused_cal.status, CommandStatus::kRefused);
  EXPECT_NE(refused_cal.text.find("3 conversions"), std::string::npos) << refused_cal.text;
  SessionCommand nominal;
  nominal.kind = SessionCommand::Kind::kSetCalibration;
  nominal.text = "set calibration";
  nominal.calibration = s.config().pipeline.conversion;
  EXPECT_EQ(s.wait(s.submit(nominal), 5s).status, CommandStatus::kOk);

  // Sensor 2 carries a 2 m/s² bias: the detector isolates it; re-admitting it is accepted once.
  ASSERT_TRUE(eventually([&] {
    SessionSnapshot snap;
    s.snapshot(snap);
    return snap.have_stats && snap.stats.isolations >= 1;
  }));
  const CommandOutcome cleared = run_command(s, "clear");
  ASSERT_EQ(cleared.status, CommandStatus::kOk);
  // Re-admit only once the sets processed are clean: the rig answers with the first clean set's
  // sequence number; 20 sets later (0.1 s at 200 Hz) its output filter has long settled.
  const std::size_t at = cleared.text.find("from seq ");
  ASSERT_NE(at, std::string::npos) << cleared.text;
  const std::uint32_t clean_seq = static_cast<std::uint32_t>(std::stoul(cleared.text.substr(at + 9)));
  ASSERT_TRUE(eventually([&] {
    SessionSnapshot snap;
    s.snapshot(snap);
    return snap.have_sample && snap.sample.raw.seq >= clean_seq + 20;
  }));
  EXPECT_EQ(run_command(s, "readmit 2").status, CommandStatus::kOk);
  ASSERT_TRUE(eventually([&] {
    SessionSnapshot snap;
    s.snapshot(snap);
    return snap.have_sample && snap.sample.mask == s.block().all_channels();
  })) << "the re-admitted sensor is back in the mask";
  EXPECT_EQ(run_command(s, "readmit all").status, CommandStatus::kRefused) << "nothing is excluded now";

  // A command still queued when the session stops is refused, never lost.
  const std::uint64_t late = s.submit(session_command(s, "move 0 0 1"));
  s.stop();
  const std::optional<CommandOutcome> o = s.outcome(late);
  ASSERT_TRUE(o.has_value());
  EXPECT_NE(o->status, CommandStatus::kPending);
  EXPECT_EQ(s.submit(session_command(s, "home")), late + 1);
  EXPECT_EQ(s.outcome(late + 1)->status, CommandStatus::kRefused);
}

TEST(Session, EventsAreInTrueTimeOrderAndStampedWhenTheyHappened) {
  Session s(simulated(500.0));
  ASSERT_TRUE(s.start().ok());
  ASSERT_TRUE(table_at_rest(s));
  // The move is commanded first, the fault second; the isolation follows the fault.
  const std::uint64_t move = s.submit(session_command(s, "move 5 0 10"));
  std::this_thread::sleep_for(100ms);
  ASSERT_EQ(run_command(s, "fault 3 bias-step 3").status, CommandStatus::kOk);
  ASSERT_TRUE(eventually([&] { return find_event(all_events(s), SessionEvent::Kind::kFdi, "isolated") != nullptr; }));
  ASSERT_TRUE(eventually([&] {
    const std::vector<SessionEvent> e = all_events(s);
    return std::any_of(e.begin(), e.end(), [&](const SessionEvent& x) {
      return x.kind == SessionEvent::Kind::kTable && x.text.find("in position") != std::string::npos &&
             x.t_s > s.outcome(move)->done_s;
    });
  }));
  s.stop();
  const std::vector<SessionEvent> e = all_events(s);
  for (std::size_t i = 1; i < e.size(); ++i) {
    EXPECT_LE(e[i - 1].t_s, e[i].t_s) << e[i - 1].text << " / " << e[i].text;
    EXPECT_EQ(e[i].seq, e[i - 1].seq + 1);
  }
  const std::optional<CommandOutcome> moved = s.outcome(move);
  const SessionEvent* isolated = find_event(e, SessionEvent::Kind::kFdi, "isolated S3");
  const SessionEvent* arrived = nullptr;
  for (const SessionEvent& x : e) {
    if (x.kind == SessionEvent::Kind::kTable && x.text.find("in position") != std::string::npos &&
        x.t_s > moved->done_s && arrived == nullptr) {
      arrived = &x;
    }
  }
  ASSERT_TRUE(moved && isolated && arrived);
  EXPECT_LT(moved->done_s, isolated->t_s) << "the move was accepted before the fault went in";
  EXPECT_GT(arrived->t_s, moved->done_s);
  // The isolation is stamped with its sample set's time, within a few samples of the fault.
  ASSERT_TRUE(isolated->fdi.has_value());
  EXPECT_NEAR(isolated->t_s, s.to_session_s(isolated->fdi->time_ns), 1e-9);
}

TEST(Session, ThreeConsumersReadAtOnceWithoutStallingAcquisition) {
  Session s(simulated(2000.0));
  ASSERT_TRUE(s.start().ok());
  std::atomic<bool> stop{false};
  std::atomic<int> violations{0};
  std::atomic<std::uint64_t> reads{0};
  auto consumer = [&] {
    std::uint64_t last_index = 0;
    std::uint64_t last_samples = 0;
    std::uint64_t last_seq = 0;
    std::vector<SessionEvent> events;
    SessionSnapshot snap;
    while (!stop.load()) {
      s.snapshot(snap);
      if (snap.have_sample) {
        if (snap.sample.index < last_index) ++violations;
        last_index = snap.sample.index;
      }
      if (snap.have_stats) {
        if (snap.stats.samples < last_samples) ++violations;
        last_samples = snap.stats.samples;
      }
      last_seq = s.events_since(last_seq, events);
      reads.fetch_add(1);
    }
  };
  std::thread a(consumer), b(consumer), c(consumer);
  std::this_thread::sleep_for(2s);
  stop = true;
  a.join();
  b.join();
  c.join();
  s.stop();
  SessionSnapshot snap;
  s.snapshot(snap);
  EXPECT_EQ(violations.load(), 0);
  EXPECT_GT(reads.load(), 300U);
  const LinkStats& l = snap.link;
  EXPECT_GT(l.sets_processed, 2000U);
  // Every set decoded was processed, unless the ring overflowed or it was rejected: nothing else.
  EXPECT_EQ(l.sets_processed, l.frames - l.queue_overflows - l.sets_rejected);
  EXPECT_EQ(s.final_stats().samples, l.sets_processed);
}

TEST(Session, ATapGetsEverySetInOrderAndOneClosedWhileStreamingIsNoLongerFed) {
  Session s(simulated(2000.0));
  std::shared_ptr<SampleTap> whole = s.open_tap();  // before start: from the first set
  ASSERT_NE(whole, nullptr);
  ASSERT_TRUE(s.start().ok());
  // Open and close taps while the pipeline streams at 2 kHz (TSan checks the hand-over).
  for (int i = 0; i < 50; ++i) {
    std::shared_ptr<SampleTap> t = s.open_tap();
    ASSERT_NE(t, nullptr);
    std::this_thread::sleep_for(2ms);
    s.close_tap(t);
    const std::uint64_t after_close = t->delivered();
    std::this_thread::sleep_for(2ms);
    EXPECT_EQ(t->delivered(), after_close) << "a closed tap was still fed";
  }
  std::vector<daq::RawSample> got;
  daq::RawSample r;
  const auto end = std::chrono::steady_clock::now() + 1500ms;
  while (std::chrono::steady_clock::now() < end) {
    while (whole->pop(r)) got.push_back(r);
    std::this_thread::sleep_for(20ms);
  }
  s.stop();
  while (whole->pop(r)) got.push_back(r);
  SessionSnapshot snap;
  s.snapshot(snap);
  EXPECT_EQ(whole->dropped(), 0U);
  // Every set the pipeline processed reached the tap, once, in the board's order.
  EXPECT_EQ(got.size(), snap.link.sets_processed);
  ASSERT_GT(got.size(), 2000U);
  std::uint64_t missing = 0;
  for (std::size_t i = 1; i < got.size(); ++i) {
    ASSERT_NE(got[i].seq, got[i - 1].seq) << "a set reached the tap twice";
    missing += static_cast<std::uint32_t>(got[i].seq - got[i - 1].seq - 1U);
    EXPECT_GE(got[i].host_time_ns, got[i - 1].host_time_ns);
  }
  // A hole can only be a set the link lost before processing (counted there), never one the tap skipped.
  EXPECT_LE(missing, snap.link.sets_lost());
  // All kSlots taps can be open at once; one more is refused.
  std::vector<std::shared_ptr<SampleTap>> many;
  for (int i = 1; i < SampleTaps::kSlots; ++i) many.push_back(s.open_tap());
  for (const auto& t : many) EXPECT_NE(t, nullptr);
  EXPECT_EQ(s.open_tap(), nullptr);
}

TEST(Session, TheSensorsStreamWhileTheTableCannotBeReachedAndTheTableRecoversByItself) {
  SimRigConfig rc;
  rc.modbus_port = 0;
  rc.rate_Hz = 200.0;
  rc.table.start_homed = true;
  SimulatedRig board(rc);
  board.start();

  const std::uint16_t port = closed_port();
  const estimators::Block block = board.block();
  SessionConfig c(LivePipeline::Config(block, nominal_conversions(block, board.models()),
                                       nominal_channel_noise(block, board.models())));
  daq::SerialConfig serial;
  serial.path = board.serial_device();
  c.board = serial;
  c.table.controller.link.endpoint = daq::ModbusTcpEndpoint{"127.0.0.1", port};
  c.table.controller.link.connect_timeout = 300ms;
  Session s(std::move(c));
  const Transition t = s.start();
  EXPECT_EQ(t.result, TransitionResult::kFailed);
  EXPECT_NE(t.message.find("tilt table"), std::string::npos) << t.message;
  SessionSnapshot snap;
  s.snapshot(snap);
  EXPECT_EQ(snap.components.size(), 2U) << "no simulated rig in this session";
  EXPECT_EQ(snap.components[0].state, ComponentState::kActive);
  EXPECT_EQ(snap.components[1].state, ComponentState::kError);
  ASSERT_TRUE(eventually([&] {
    s.snapshot(snap);
    return snap.link.sets_processed > 200;
  })) << "the sensors stream without the table";

  const CommandOutcome home = run_command(s, "home");
  EXPECT_EQ(home.status, CommandStatus::kRefused);
  EXPECT_NE(home.text.find("not connected"), std::string::npos) << home.text;
  const CommandOutcome fault = run_command(s, "fault 1 stuck");
  EXPECT_EQ(fault.status, CommandStatus::kRefused);
  EXPECT_NE(fault.text.find("simulated rig"), std::string::npos) << fault.text;

  // A table appears on that port: the Session brings the link up by itself.
  TableServerConfig tc;
  tc.tcp_port = port;
  tc.model.start_homed = true;
  TableServer table(tc);
  table.start();
  ASSERT_TRUE(eventually([&] {
    s.snapshot(snap);
    return snap.components[1].state == ComponentState::kActive;
  }, 8s));
  EXPECT_TRUE(eventually([&] {
    return find_event(all_events(s), SessionEvent::Kind::kComponent, "recovered") != nullptr;
  }));
  EXPECT_EQ(run_command(s, "home").status, CommandStatus::kOk);
  s.stop();
}

TEST(Session, AgainstARealPtyBoardAndAModbusTcpTableTheEstimatesMatchTheTruth) {
  SimRigConfig rc;
  rc.modbus_port = 0;
  rc.rate_Hz = 200.0;
  rc.seed = 11;
  SimulatedRig rig(rc);
  rig.start();
  const estimators::Block block = rig.block();
  SessionConfig c(LivePipeline::Config(block, nominal_conversions(block, rig.models()),
                                       nominal_channel_noise(block, rig.models())));
  c.pipeline.nominal_sample_period_s = 1.0 / rc.rate_Hz;
  daq::SerialConfig serial;
  serial.path = rig.serial_device();
  c.board = serial;
  c.table.controller.link.endpoint = daq::ModbusTcpEndpoint{"127.0.0.1", rig.modbus_port()};
  Session s(std::move(c));
  ASSERT_TRUE(s.start().ok());
  EXPECT_EQ(run_command(s, "home").status, CommandStatus::kOk);
  ASSERT_TRUE(table_at_rest(s));
  const CommandOutcome moved = run_command(s, "move 20 -10 30");
  EXPECT_EQ(moved.status, CommandStatus::kOk);
  ASSERT_TRUE(eventually([&] {
    const std::vector<SessionEvent> e = all_events(s);
    return std::any_of(e.begin(), e.end(), [&](const SessionEvent& x) {
      return x.kind == SessionEvent::Kind::kTable && x.text.find("in position") != std::string::npos &&
             x.t_s > moved.done_s;
    });
  }));
  std::this_thread::sleep_for(1s);
  s.stop();
  const RunStatsView v = s.final_stats();
  EXPECT_GT(v.samples_with_truth, 150U);
  // Datasheet-typical ADXL-203 units: σ = 0.0096 m/s² rms per channel. On the half-octahedron
  // NᵀN = 8/3·I, so least squares has an error norm of σ·√(tr (NᵀN)⁻¹) = 0.0096·√(9/8) ≈ 0.0102
  // m/s² rms (measured: 0.0100). Over 150+ samples the rms estimate scatters by a few percent
  // (even with the output filter's correlation), so 0.02 fails only if the estimates or the
  // truth are wrong: a truth 0.1° off alone adds 0.017 m/s².
  const ErrorStats& ls = v.error_all[static_cast<std::size_t>(estimators::BankEstimator::kLeastSquares)];
  EXPECT_LT(ls.rms(), 0.02);
}

TEST(Session, TheTruthFollowsTheSampleTimeWhenAnotherMasterMovesTheTable) {
  Session s(simulated(500.0));
  ASSERT_TRUE(s.start().ok());
  ASSERT_TRUE(table_at_rest(s));
  const SimEndpoints ep = s.sim()->endpoints();
  // A second Modbus master (another terminal's `redlab table move`) moves the table.
  TableControllerConfig other;
  other.link.endpoint = daq::ModbusTcpEndpoint{"127.0.0.1", ep.modbus_port};
  TableController master(other);
  ASSERT_TRUE(master.connect().ok());
  for (const double roll_deg : {15.0, -15.0, 0.0}) {
    ASSERT_TRUE(master.move_and_wait({roll_deg * kDegToRad, 0.0}, 10s, 30.0 * kDegToRad).ok());
    std::this_thread::sleep_for(700ms);
  }
  master.disconnect();
  std::this_thread::sleep_for(200ms);
  s.stop();
  const RunStatsView v = s.final_stats();
  // Only samples at rest count: the moves (2 s of about 5.5 s) and the settling after each are
  // left out, the 0.7 s rests are counted (less the last poll period and the settling).
  EXPECT_LT(v.samples_with_truth, v.samples * 7 / 10) << v.samples;
  EXPECT_GT(v.samples_with_truth, 700U) << v.samples;
  // At rest the LS error per axis is σ·√(3/8) ≈ 0.0059 m/s² (see the test above), so
  // |e|²/0.0059² is χ² with 3 degrees of freedom; |e| = 0.04 m/s² is χ² = 46, a probability of
  // 1e-9 per sample and 1e-6 over the ~1500 samples at rest. A sample taken while the table
  // moves carries 0.05 m/s² rms of vibration per axis, and an attitude 50 ms stale at 30°/s is
  // 1.5° off (0.26 m/s²): either would break the bound (measured before the truth followed the
  // sample's time, with the table polled every 50 ms: 0.05 … 0.21 m/s²).
  const ErrorStats& ls = v.error_all[static_cast<std::size_t>(estimators::BankEstimator::kLeastSquares)];
  EXPECT_LT(ls.max, 0.04) << "rms " << ls.rms() << " over " << ls.n;
}

}  // namespace
}  // namespace redlab::rig
