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
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <thread>

#include <gtest/gtest.h>

#include "redlab/estimators/stats.hpp"
#include "redlab/rig/recorder.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_replay.hpp"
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
  // A real board takes faults on its readings, in software (faulted_source.hpp), with the table down too.
  const CommandOutcome fault = run_command(s, "fault 1 stuck");
  EXPECT_EQ(fault.status, CommandStatus::kOk) << fault.text;
  EXPECT_EQ(fault.text.rfind("software fault on the board's readings: S1 stuck", 0), 0U) << fault.text;
  EXPECT_EQ(run_command(s, "clear").status, CommandStatus::kOk);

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


// A rig file's board (the in-process simulated rig serving a pty and a Modbus TCP table, which the
// Session does not know is simulated) takes `fault 2 bias-step 1.0` as a software fault on its
// readings: the detector isolates S2, the outcome and the event log say what it was, the board
// itself has no fault, and the recording holds the faulted sets, marked, which a replay
// reproduces to the same isolation.
TEST(Session, ARigFilesBoardTakesASoftwareFaultOnItsReadingsMarkedAsSuchAndTheDetectorIsolatesTheSensor) {
  SimRigConfig rc;
  rc.modbus_port = 0;
  rc.rate_Hz = 200.0;
  rc.seed = 13;
  rc.table.start_homed = true;
  SimulatedRig board(rc);
  board.start();
  const std::filesystem::path dir = std::filesystem::path(testing::TempDir()) /
                                    ("software_fault_" + std::to_string(getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  const std::filesystem::path rig_path = dir / "pty-bench.toml";
  std::ofstream(rig_path) << "name = \"pty-bench\"\nblock = \"n4-octa\"\n[sensor_board]\ntransport = \"serial\"\n"
                          << "device = \"" << board.serial_device() << "\"\nmodel = \"adxl203\"\nrate_hz = 200\n"
                          << "[table]\nmodbus = \"tcp\"\nhost = \"127.0.0.1\"\nport = " << board.modbus_port() << "\n";
  const std::filesystem::path file = dir / "g2.sqlite";
  std::vector<daq::RawSample> sets;
  {
    Session s(rig_session_config(load_rig_file(rig_path)));
    EXPECT_FALSE(s.simulated());
    EXPECT_TRUE(s.software_faults());
    RecordingInfo info;
    info.rig_file = rig_path.string();
    Recorder rec(s, file, info);
    const std::shared_ptr<SampleTap> tap = s.open_tap();
    ASSERT_NE(tap, nullptr);
    ASSERT_TRUE(s.start().ok());
    rec.start();
    SessionSnapshot snap;
    ASSERT_TRUE(eventually([&] {
      s.snapshot(snap);
      return snap.link.sets_processed > 200;  // a clean second first
    }));
    const CommandOutcome o = run_command(s, "fault 2 bias-step 1.0");
    EXPECT_EQ(o.status, CommandStatus::kOk) << o.text;
    EXPECT_EQ(o.text, "software fault on the board's readings: S2 bias-step 1, from the next sample set");
    EXPECT_TRUE(board.status().faults.empty()) << "the board itself runs without a fault";
    ASSERT_TRUE(eventually([&] {
      return find_event(all_events(s), SessionEvent::Kind::kFdi, "isolated S2") != nullptr;
    }));
    std::this_thread::sleep_for(300ms);
    s.stop();
    rec.stop();
    daq::RawSample x;
    while (tap->pop(x)) sets.push_back(x);
    const std::vector<SessionEvent> events = all_events(s);
    const SessionEvent* marked = find_event(events, SessionEvent::Kind::kCommand, "software fault on the board's readings");
    ASSERT_NE(marked, nullptr);
    EXPECT_EQ(marked->source, "software fault");
    // Only S2: one isolation, and the other sensors stay in.
    int isolations = 0;
    for (const SessionEvent& e : events) {
      if (e.kind == SessionEvent::Kind::kFdi && e.fdi && e.fdi->kind == FdiEvent::Kind::kIsolated) {
        ++isolations;
        EXPECT_EQ(e.fdi->sensor, 1) << e.text;
        EXPECT_GE(e.t_s, marked->t_s) << "isolated before the fault";
      }
    }
    EXPECT_EQ(isolations, 1);
  }
  // The sets as the pipeline saw them: clean ones unmarked, then faulted ones with the bit. At rest
  // S2's first channel (channel 2) reads 1.0 m/s² more after the fault: the means of 100+ sets of
  // σ = 0.0096 m/s² noise (correlated by ρ = 0.26 at 200 Hz) are good to 0.002, so 0.05 is only
  // passed by a wrong size or channel. Its neighbour of S3 (channel 4) does not move.
  ASSERT_GT(sets.size(), 300U);
  const NominalConversion k = nominal_conversions(estimators::make_preset("n4-octa"),
                                                  std::vector<SensorModel>(4, SensorModel::kAdxl203))[2];
  double before = 0.0, after = 0.0, before4 = 0.0, after4 = 0.0;
  int nb = 0, na = 0;
  bool marked_seen = false;
  for (const daq::RawSample& r : sets) {
    const bool faulted = (r.status & daq::status_bit::kFaultInjected) != 0;
    if (marked_seen) {
      EXPECT_TRUE(faulted) << "seq " << r.seq << ": the fault stays until cleared";
    }
    marked_seen = marked_seen || faulted;
    (faulted ? after : before) += k.to_mps2(r.counts[2]);
    (faulted ? after4 : before4) += k.to_mps2(r.counts[4]);
    ++(faulted ? na : nb);
  }
  ASSERT_GT(nb, 100);
  ASSERT_GT(na, 50);
  EXPECT_NEAR(after / na - before / nb, 1.0, 0.05);
  EXPECT_NEAR(after4 / na - before4 / nb, 0.0, 0.05);

  // The file: its event log marks the fault, its sets are the faulted ones (the same as the tap's).
  {
    const SessionFileReader reader(file);
    const std::vector<RecordedEvent> recorded = reader.events();
    const auto it = std::find_if(recorded.begin(), recorded.end(), [](const RecordedEvent& e) {
      return e.kind == RecordedEventKind::kCommand && e.source == "software fault" &&
             e.text.find("software fault on the board's readings: S2 bias-step 1") != std::string::npos;
    });
    EXPECT_NE(it, recorded.end()) << "no marked fault in the recording's events";
    std::vector<daq::RawSample> stored;
    (void)reader.read_sets(0, sets.size() + 1000, stored);
    ASSERT_EQ(stored.size(), sets.size());
    for (std::size_t i = 0; i < sets.size(); ++i) {
      ASSERT_EQ(stored[i].counts, sets[i].counts) << "set " << i;
      ASSERT_EQ(stored[i].status, sets[i].status) << "set " << i;
    }
  }
  // A replay plays what the live pipeline saw: the same isolation of S2, at the same set.
  const SessionReplay replay(file, ReplayOptions{});
  ReplayOptions fast;
  fast.pacing.fast = true;
  Session again(SessionReplay(file, fast).session_config());
  EXPECT_FALSE(again.software_faults()) << "a replay's sets carry their faults already";
  const ReplayRun run = run_replay(again);
  EXPECT_TRUE(run.finished) << run.failure;
  ASSERT_EQ(run.fdi_events.size(), replay.recorded_fdi_events().size());
  for (std::size_t i = 0; i < run.fdi_events.size(); ++i) {
    EXPECT_TRUE(identical(run.fdi_events[i], replay.recorded_fdi_events()[i])) << "event " << i;
  }
  board.stop();
  std::filesystem::remove_all(dir);
}


// "p-fa P" (session_command.hpp): the detector's false-alarm probability changes while the bench
// runs; the published threshold is χ²_d at P to the last bit, the outcome says it, the recording's
// event log carries it and a replay of the file warns that it is not repeated. A P outside
// 0 < P < 0.5 is refused naming it, at parse time and in the Session.
TEST(Session, TheFalseAlarmCommandChangesThePublishedThresholdAndARefusalSaysWhy) {
  const std::filesystem::path file =
      std::filesystem::path(testing::TempDir()) / ("p_fa_" + std::to_string(getpid()) + ".sqlite");
  std::filesystem::remove(file);
  {
    Session s(simulated());
    Recorder rec(s, file, RecordingInfo{});
    ASSERT_TRUE(s.start().ok());
    rec.start();
    SessionSnapshot snap;
    ASSERT_TRUE(eventually([&] {
      s.snapshot(snap);
      return snap.have_sample;
    }));
    const double start_p_fa = s.config().pipeline.bank.fdi.p_fa;
    EXPECT_EQ(snap.sample.bank.fdi.p_fa, start_p_fa);
    const int d = snap.sample.mask.count() - 3;  // n4-octa, nothing excluded: 8 − 3
    ASSERT_EQ(d, 5);
    EXPECT_EQ(snap.sample.bank.fdi.threshold, estimators::stats::chi2_threshold(start_p_fa, d));

    const double chi2 = estimators::stats::chi2_threshold(1e-6, d);  // 35.89
    const CommandOutcome o = run_command(s, "p-fa 1e-6");
    EXPECT_EQ(o.status, CommandStatus::kOk) << o.text;
    char expected[96];
    std::snprintf(expected, sizeof expected, "threshold χ²_5 = %.2f for p_fa 1e-06 on 8 working channels", chi2);
    EXPECT_EQ(o.text.rfind(expected, 0), 0U) << o.text;
    ASSERT_TRUE(eventually([&] {
      s.snapshot(snap);
      return snap.have_sample && snap.sample.bank.fdi.p_fa == 1e-6;
    }));
    EXPECT_EQ(snap.sample.bank.fdi.threshold, chi2);
    EXPECT_EQ(snap.sample.mask, s.block().all_channels()) << "the mask is kept";

    try {
      (void)session_command(s, "p-fa 0.7");
      ADD_FAILURE() << "p-fa 0.7 was accepted";
    } catch (const SessionCommandError& e) {
      EXPECT_NE(std::string(e.what()).find("P = 0.7 is outside 0 < P < 0.5"), std::string::npos) << e.what();
    }
    EXPECT_THROW((void)session_command(s, "p-fa often"), SessionCommandError);
    EXPECT_THROW((void)session_command(s, "p-fa"), SessionCommandError);
    SessionCommand direct;  // built without the parser: the Session refuses it too
    direct.kind = SessionCommand::Kind::kFalseAlarm;
    direct.text = "p-fa 0.7";
    direct.p_fa = 0.7;
    const CommandOutcome refused = s.wait(s.submit(direct), 5s);
    EXPECT_EQ(refused.status, CommandStatus::kRefused);
    EXPECT_EQ(refused.text, "P = 0.7 is outside 0 < P < 0.5");
    std::this_thread::sleep_for(100ms);
    s.snapshot(snap);
    EXPECT_EQ(snap.sample.bank.fdi.threshold, chi2) << "a refused value changes nothing";
    // The outcome is an event, which is what the recorder writes.
    ASSERT_TRUE(eventually([&] {
      return find_event(all_events(s), SessionEvent::Kind::kCommand, "for p_fa 1e-06") != nullptr;
    }));
    s.stop();
    rec.stop();
  }
  const SessionFileReader reader(file);
  const std::vector<RecordedEvent> recorded = reader.events();
  EXPECT_TRUE(std::any_of(recorded.begin(), recorded.end(), [](const RecordedEvent& e) {
    return e.kind == RecordedEventKind::kCommand && e.status == CommandStatus::kOk &&
           e.text.find("threshold χ²_5 = 35.89 for p_fa 1e-06") != std::string::npos;
  })) << "the change is in the recording's event log";
  const SessionReplay replay(file, ReplayOptions{});
  EXPECT_TRUE(std::any_of(replay.caveats().begin(), replay.caveats().end(), [](const std::string& c) {
    return c.find("'threshold χ²_5 = 35.89 for p_fa 1e-06") != std::string::npos;
  })) << "a replay says it does not repeat the change";
  std::filesystem::remove(file);
}

}  // namespace
}  // namespace redlab::rig
