// Replay (rig/replay_source.hpp, rig/session_replay.hpp): a recorded session through the same
// Session and LivePipeline as a live one.
//   - The test: a live session of the simulated rig (in this process, over its pty and
//     Modbus TCP) with a table move, a fault and its isolation, recorded by the Recorder while a
//     per-set hook (SessionConfig::on_processed) keeps every set's six estimates and FDI result;
//     replayed as fast as possible, every estimate (every component of f and P, as bit
//     patterns), every FDI result, every FDI event and the run statistics are the live ones, and
//     no set is dropped.
//   - What-ifs: another false-alarm probability moves the threshold to χ²_d(1 − p) and the alarm
//     count the expected way; another calibration file changes the estimates; a block of
//     another channel count is refused with a message naming both counts.
//   - A file whose recording was killed mid-batch (its -wal left beside it) replays the sets it
//     committed; a file written before the pipeline's settings and polls were kept replays with
//     them rebuilt and says so; a paced replay takes the recorded time over the speed; a Recorder consumes a
//     replay session as a live one and writes the very sets again; the table is played back
//     (its recorded state in snapshots, moves refused).
#include <gtest/gtest.h>

#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "calibration_fixture.hpp"
#include "redlab/estimators/stats.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/recorder.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_replay.hpp"
#include "redlab/rig/session_setup.hpp"
#include "synthetic_session.hpp"

namespace redlab::rig {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

/// Sample rate of the live run: 2 500 sets over its ~5 s keep the test short; the replay's
/// exactness does not depend on the rate.
constexpr double kLiveRate_Hz = 500.0;
/// Sets a SetLog holds at most (the live run has about 2 500).
constexpr std::size_t kMaxSets = 40'000;

fs::path temp_dir(const std::string& name) {
  const fs::path d = fs::path(testing::TempDir()) / ("redlab_replay_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

bool eventually(const std::function<bool()>& f, std::chrono::milliseconds limit = 15s) {
  const auto end = Clock::now() + limit;
  while (Clock::now() < end) {
    if (f()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return f();
}

bool same_bits(double a, double b) { return std::bit_cast<std::uint64_t>(a) == std::bit_cast<std::uint64_t>(b); }

/// One processed set as the per-set hook saw it.
struct SetRecord {
  std::uint32_t seq{0};
  std::uint64_t device_time_us{0};
  std::int64_t host_time_ns{0};
  double dt_s{0.0};
  std::array<double, kMaxChannels> y_mps2{};
  estimators::BankResult bank{};
};

/// Every processed set, kept by SessionConfig::on_processed on the processing thread: one slot of
/// a preallocated vector per set and an atomic count (no lock, no allocation).
class SetLog {
 public:
  SetLog() : records_(kMaxSets) {}
  void add(const PipelineSnapshot& s) noexcept {
    const std::size_t i = count_.load(std::memory_order_relaxed);
    if (i >= records_.size()) {
      overflow_.store(true, std::memory_order_relaxed);
      return;
    }
    SetRecord& r = records_[i];
    r.seq = s.raw.seq;
    r.device_time_us = s.raw.device_time_us;
    r.host_time_ns = s.raw.host_time_ns;
    r.dt_s = s.dt_s;
    r.y_mps2 = s.y_mps2;
    r.bank = s.bank;
    count_.store(i + 1, std::memory_order_release);
  }
  [[nodiscard]] std::size_t size() const noexcept { return count_.load(std::memory_order_acquire); }
  [[nodiscard]] bool overflowed() const noexcept { return overflow_.load(std::memory_order_relaxed); }
  const SetRecord& operator[](std::size_t i) const { return records_[i]; }
  /// Hooks this log into `config`.
  void attach(SessionConfig& config) {
    config.on_processed = [this](const PipelineSnapshot& s) { add(s); };
  }

 private:
  std::vector<SetRecord> records_;
  std::atomic<std::size_t> count_{0};
  std::atomic<bool> overflow_{false};
};

/// "" when the two sets are the same bit for bit, else the first field that differs.
std::string difference(const SetRecord& a, const SetRecord& b, int channels) {
  if (a.seq != b.seq || a.device_time_us != b.device_time_us || a.host_time_ns != b.host_time_ns) return "raw set";
  if (!same_bits(a.dt_s, b.dt_s)) return "dt";
  for (int c = 0; c < channels; ++c) {
    if (!same_bits(a.y_mps2[static_cast<std::size_t>(c)], b.y_mps2[static_cast<std::size_t>(c)])) {
      return fmt::format("reading of channel {}", c);
    }
  }
  for (std::size_t k = 0; k < a.bank.estimators.size(); ++k) {
    const estimators::BankEstimate& x = a.bank.estimators[k];
    const estimators::BankEstimate& y = b.bank.estimators[k];
    if (x.status != y.status || x.estimate.valid != y.estimate.valid ||
        x.estimate.has_covariance != y.estimate.has_covariance) {
      return fmt::format("{}: status", x.name);
    }
    for (int i = 0; i < 3; ++i) {
      if (!same_bits(x.estimate.f_inB(i), y.estimate.f_inB(i))) return fmt::format("{}: f_inB({})", x.name, i);
      for (int j = 0; j < 3; ++j) {
        if (!same_bits(x.estimate.P_inB(i, j), y.estimate.P_inB(i, j))) {
          return fmt::format("{}: P_inB({},{})", x.name, i, j);
        }
      }
    }
  }
  const estimators::FdiResult& f = a.bank.fdi;
  const estimators::FdiResult& g = b.bank.fdi;
  if (f.state != g.state || f.instant_alarm != g.instant_alarm || f.cusum_alarm != g.cusum_alarm ||
      f.candidate_sensor != g.candidate_sensor || f.samples_in_alarm != g.samples_in_alarm ||
      f.isolated_sensor != g.isolated_sensor || !(f.mask == g.mask) || f.mode != g.mode || f.input_ok != g.input_ok) {
    return "FDI state";
  }
  if (!same_bits(f.statistic, g.statistic) || !same_bits(f.threshold, g.threshold) || !same_bits(f.cusum, g.cusum) ||
      !same_bits(f.cusum_threshold, g.cusum_threshold) || !same_bits(f.glr_best, g.glr_best) ||
      !same_bits(f.glr_second, g.glr_second)) {
    return "FDI numbers";
  }
  if (!(a.bank.mask == b.bank.mask) || a.bank.mask_changed != b.bank.mask_changed) return "mask";
  return "";
}

void expect_same_errors(const ErrorStats& a, const ErrorStats& b, const std::string& what) {
  EXPECT_EQ(a.n, b.n) << what;
  EXPECT_TRUE(same_bits(a.sum_sq, b.sum_sq)) << what << ": " << a.sum_sq << " vs " << b.sum_sq;
  EXPECT_TRUE(same_bits(a.max, b.max)) << what;
}

std::vector<FdiEvent> fdi_events(const Session& s) {
  std::vector<SessionEvent> log;
  (void)s.events_since(0, log);
  std::vector<FdiEvent> out;
  for (const SessionEvent& e : log) {
    if (e.kind == SessionEvent::Kind::kFdi && e.fdi) out.push_back(*e.fdi);
  }
  return out;
}

std::string joined(const std::vector<std::string>& lines) {
  std::string t;
  for (const std::string& l : lines) t += l + "\n";
  return t;
}

// ---------------------------------------------------------------------------------------------
// The live run, recorded once for the whole suite
// ---------------------------------------------------------------------------------------------

struct LiveRun {
  fs::path dir;
  fs::path file;
  SetLog sets;
  RunStatsView stats{};
  std::vector<FdiEvent> fdi;
  int channels{0};
  std::string failure;  ///< why the live run could not be made ("" when it was)
};

CommandOutcome run_command(Session& s, const std::string& text) {
  return s.wait(s.submit(session_command(s, text)), 10s);
}

void record_live(LiveRun& L) {
  L.dir = temp_dir("live");
  L.file = L.dir / "live.sqlite";
  SimBenchOptions o;
  o.rate_Hz = kLiveRate_Hz;
  o.seed = 5;
  SessionConfig c = simulated_session_config(o);
  L.channels = c.pipeline.block.channel_count();
  L.sets.attach(c);
  Session s(std::move(c));
  RecordingInfo info;
  info.seed = 5;
  info.group = "replay test";
  Recorder rec(s, L.file, info);
  if (!s.start().ok()) {
    L.failure = "the simulated session did not start";
    return;
  }
  rec.start();
  const auto at_rest = [&] {
    SessionSnapshot snap;
    s.snapshot(snap);
    return snap.table.have_status && snap.table.status.homed && !snap.table.status.moving && snap.truth.at_rest;
  };
  if (!eventually(at_rest)) {
    L.failure = "the table did not come to rest after homing";
    return;
  }
  std::this_thread::sleep_for(300ms);
  // A move (no truth while it runs), rest again, then a fault the detector isolates.
  if (run_command(s, "move 4 -3 20").status != CommandStatus::kOk) {
    L.failure = "the move was not accepted";
    return;
  }
  std::this_thread::sleep_for(200ms);
  if (!eventually(at_rest)) {
    L.failure = "the table did not come to rest after the move";
    return;
  }
  std::this_thread::sleep_for(500ms);
  if (run_command(s, "fault 2 bias-step 3").status != CommandStatus::kOk) {
    L.failure = "the fault was not injected";
    return;
  }
  const bool isolated = eventually([&] {
    for (const FdiEvent& e : fdi_events(s)) {
      if (e.kind == FdiEvent::Kind::kIsolated) return true;
    }
    return false;
  });
  if (!isolated) {
    L.failure = "the detector did not isolate the faulty sensor";
    return;
  }
  std::this_thread::sleep_for(500ms);
  s.stop();
  rec.stop();
  L.stats = s.final_stats();
  L.fdi = fdi_events(s);
  if (rec.status().state != RecorderState::kStopped) L.failure = "the recording failed: " + rec.status().message;
  if (rec.status().counts.tap_dropped != 0) L.failure = "the recorder dropped sets";
}

const LiveRun& live() {
  static LiveRun* run = [] {
    auto* r = new LiveRun;  // the suite's, kept to the end of the process
    record_live(*r);
    return r;
  }();
  return *run;
}

ReplayOptions fast() {
  ReplayOptions o;
  o.pacing.fast = true;
  return o;
}

/// Replays `config` to its end; the per-set hook fills `log` when given.
ReplayRun replay(SessionConfig config, SetLog* log = nullptr) {
  if (log != nullptr) log->attach(config);
  Session s(std::move(config));
  return run_replay(s);
}

// ---------------------------------------------------------------------------------------------

TEST(Replay, ReproducesEveryEstimateAndFdiEventOfTheLiveRunBitForBit) {
  const LiveRun& L = live();
  ASSERT_EQ(L.failure, "");
  ASSERT_FALSE(L.sets.overflowed());
  const SessionReplay r(L.file, fast());
  EXPECT_TRUE(r.caveats().empty()) << joined(r.caveats());
  EXPECT_FALSE(r.what_if());
  EXPECT_TRUE(r.closed());

  SetLog got;
  const ReplayRun run = replay(r.session_config(), &got);
  ASSERT_TRUE(run.finished) << run.failure;
  // Back-pressure: nothing dropped at any speed, every set through the estimators.
  EXPECT_EQ(run.link.queue_overflows, 0U);
  EXPECT_EQ(run.link.sets_processed, L.sets.size());
  ASSERT_EQ(got.size(), L.sets.size());
  std::size_t differing = 0;
  std::string first;
  for (std::size_t i = 0; i < got.size(); ++i) {
    const std::string d = difference(L.sets[i], got[i], L.channels);
    if (d.empty()) continue;
    if (differing++ == 0) first = fmt::format("set {} (seq {}): {}", i, L.sets[i].seq, d);
  }
  EXPECT_EQ(differing, 0U) << "first difference: " << first;

  // The run statistics: every estimator's errors against the truth, the parity statistic, the alarms.
  const RunStatsView& a = L.stats;
  const RunStatsView& b = run.stats;
  for (std::size_t k = 0; k < a.error_all.size(); ++k) {
    expect_same_errors(a.error_all[k], b.error_all[k], std::string(kBankEstimatorNames[k]) + " (whole run)");
    expect_same_errors(a.error_since_isolation[k], b.error_since_isolation[k],
                       std::string(kBankEstimatorNames[k]) + " (since the isolation)");
  }
  EXPECT_EQ(a.samples, b.samples);
  EXPECT_EQ(a.samples_with_truth, b.samples_with_truth);
  EXPECT_EQ(a.samples_without_truth, b.samples_without_truth);
  EXPECT_TRUE(same_bits(a.statistic_sum, b.statistic_sum));
  EXPECT_EQ(a.statistic_n, b.statistic_n);
  EXPECT_TRUE(same_bits(a.statistic_max, b.statistic_max));
  EXPECT_EQ(a.instant_alarms, b.instant_alarms);
  EXPECT_EQ(a.alarms, b.alarms);
  EXPECT_EQ(a.alarms_cleared, b.alarms_cleared);
  EXPECT_EQ(a.isolations, b.isolations);
  EXPECT_GE(a.isolations, 1U);
  EXPECT_GT(a.samples_with_truth, 0U) << "the table was at rest for part of the run";
  EXPECT_LT(a.samples_with_truth, a.samples) << "and moved for another part";

  // Every FDI event, every field: the live log's, the file's, the replay's.
  ASSERT_EQ(run.fdi_events.size(), L.fdi.size());
  ASSERT_EQ(r.recorded_fdi_events().size(), L.fdi.size());
  for (std::size_t i = 0; i < L.fdi.size(); ++i) {
    EXPECT_TRUE(identical(run.fdi_events[i], L.fdi[i])) << "event " << i << " " << to_string(L.fdi[i].kind);
    EXPECT_TRUE(identical(r.recorded_fdi_events()[i], L.fdi[i])) << "recorded event " << i;
  }
  const ReplayComparison c = compare_runs(ReplayRun{L.stats, L.fdi, {}, 0.0, true, ""}, run);
  EXPECT_TRUE(c.fdi_only.empty());
  EXPECT_EQ(c.fdi_identical, L.fdi.size());
  std::printf("[ figures  ] live run: %zu sets at %.0f Hz, %llu with truth, %zu FDI events (%llu isolations); "
              "replayed in %.3f s, 0 of %zu sets differ\n",
              L.sets.size(), kLiveRate_Hz, static_cast<unsigned long long>(a.samples_with_truth), L.fdi.size(),
              static_cast<unsigned long long>(a.isolations), run.wall_s, got.size());
}

TEST(Replay, AnotherFalseAlarmProbabilityMovesTheThresholdAndTheAlarmCountTheExpectedWay) {
  const LiveRun& L = live();
  ASSERT_EQ(L.failure, "");
  const SessionReplay as_recorded(L.file, fast());
  const ReplayRun before = replay(as_recorded.session_config());
  ReplayOptions higher = fast();
  higher.fdi_p_fa = 3e-2;
  const SessionReplay h(L.file, higher);
  ASSERT_EQ(h.changes().size(), 1U);
  EXPECT_NE(h.changes()[0].find("0.03 per sample instead of the recorded 0.001"), std::string::npos) << h.changes()[0];
  const ReplayRun hi = replay(h.session_config());
  ReplayOptions lower = fast();
  lower.fdi_p_fa = 1e-6;
  const ReplayRun lo = replay(SessionReplay(L.file, lower).session_config());
  ASSERT_TRUE(before.finished && hi.finished && lo.finished);

  // The threshold is χ²_d(1 − p_fa) for the parity dimension d of the last set.
  const int d = before.stats.last_dof;
  ASSERT_EQ(hi.stats.last_dof, d);
  EXPECT_EQ(before.stats.last_threshold, estimators::stats::chi2_threshold(1e-3, d));
  EXPECT_EQ(hi.stats.last_threshold, estimators::stats::chi2_threshold(3e-2, d));
  EXPECT_EQ(lo.stats.last_threshold, estimators::stats::chi2_threshold(1e-6, d));
  EXPECT_LT(hi.stats.last_threshold, before.stats.last_threshold);
  EXPECT_GT(lo.stats.last_threshold, before.stats.last_threshold);
  // Instantaneous alarms: about p_fa per fault-free set (~1 300 of them: ~1.3 at 1e-3, ~40 at
  // 3e-2, Poisson), plus the few sets in alarm around the fault, alike in both runs. The chance
  // that the 3e-2 run has no more than the 1e-3 run is below 1e-10 for those means, and every one
  // of its extra instant alarms opens an alarm unless one is open already (alarms: ~1 → ~30).
  // (At 1e-6 the counts are printed, not tested: a later isolation can leave more faulty sets in
  // the parity statistic, so fewer alarms is not guaranteed set for set.)
  EXPECT_GT(hi.stats.instant_alarms, before.stats.instant_alarms);
  EXPECT_GT(hi.stats.alarms, before.stats.alarms);
  const ReplayComparison c = compare_runs(before, hi);
  EXPECT_EQ(c.before.instant_alarms, before.stats.instant_alarms);
  EXPECT_EQ(c.after.instant_alarms, hi.stats.instant_alarms);
  std::printf("[ figures  ] p_fa 1e-6 / 1e-3 / 3e-2: threshold %.3f / %.3f / %.3f (d = %d), instant alarms %llu / %llu "
              "/ %llu, alarms %llu / %llu / %llu, isolations %llu / %llu / %llu\n",
              lo.stats.last_threshold, before.stats.last_threshold, hi.stats.last_threshold, d,
              static_cast<unsigned long long>(lo.stats.instant_alarms),
              static_cast<unsigned long long>(before.stats.instant_alarms),
              static_cast<unsigned long long>(hi.stats.instant_alarms), static_cast<unsigned long long>(lo.stats.alarms),
              static_cast<unsigned long long>(before.stats.alarms), static_cast<unsigned long long>(hi.stats.alarms),
              static_cast<unsigned long long>(lo.stats.isolations),
              static_cast<unsigned long long>(before.stats.isolations),
              static_cast<unsigned long long>(hi.stats.isolations));
}

TEST(Replay, AnotherCalibrationFileChangesTheEstimates) {
  const LiveRun& L = live();
  ASSERT_EQ(L.failure, "");
  // The truth of other units (seed 7, with their spread) as a calibration file: the recording's
  // units are datasheet-typical, so it converts their counts wrongly by the other units' 0 g
  // offsets (up to 0.1 g) and sensitivities (a few %), ≫ the 1e-3 m/s² counted as a change.
  const fs::path cal = L.dir / "other-units.toml";
  write_calibration_file(test::truth_calibration_file(resolve_block("n4-octa"), 7, kLiveRate_Hz), cal);
  ReplayOptions o = fast();
  o.calibration = cal.string();
  const SessionReplay r(L.file, o);
  ASSERT_EQ(r.changes().size(), 1U);
  EXPECT_NE(r.changes()[0].find("calibration: calibration file"), std::string::npos) << r.changes()[0];
  EXPECT_NE(r.changes()[0].find("instead of the recorded nominal datasheet conversion"), std::string::npos)
      << r.changes()[0];
  SetLog got;
  const ReplayRun run = replay(r.session_config(), &got);
  ASSERT_TRUE(run.finished) << run.failure;
  ASSERT_EQ(got.size(), L.sets.size());
  const std::size_t ls = estimators::slot(estimators::BankEstimator::kLeastSquares);
  std::size_t changed = 0;
  for (std::size_t i = 0; i < got.size(); ++i) {
    const Vec3 d = got[i].bank.estimators[ls].estimate.f_inB - L.sets[i].bank.estimators[ls].estimate.f_inB;
    changed += d.norm() > 1e-3 ? 1 : 0;
  }
  EXPECT_GE(static_cast<double>(changed), 0.99 * static_cast<double>(got.size()));
  // The wrong conversion shows in the errors against the table's truth.
  EXPECT_GT(run.stats.error_all[ls].rms(), 2.0 * L.stats.error_all[ls].rms());
  std::printf("[ figures  ] another unit's calibration: least-squares rms error %.4f → %.4f m/s², %zu of %zu sets "
              "changed by more than 1e-3 m/s²\n",
              L.stats.error_all[ls].rms(), run.stats.error_all[ls].rms(), changed, got.size());
}

TEST(Replay, ABlockOfAnotherChannelCountIsRefusedClearly) {
  const LiveRun& L = live();
  ASSERT_EQ(L.failure, "");
  ReplayOptions o = fast();
  o.block = "n6-cone";
  try {
    const SessionReplay r(L.file, o);
    ADD_FAILURE() << "a 6-channel block was accepted for an 8-channel recording";
  } catch (const ReplayError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("--block n6-cone"), std::string::npos) << m;
    EXPECT_NE(m.find("has 6 channels but the recording has 8"), std::string::npos) << m;
  }
  // One of the same channel count replaces the axes (the conversion and noise stay).
  o.block = "n4-octa:30";
  const SessionReplay r(L.file, o);
  ASSERT_EQ(r.changes().size(), 1U);
  EXPECT_NE(r.changes()[0].find("block: n4-octa:30"), std::string::npos) << r.changes()[0];
  const SessionConfig c = r.session_config();
  EXPECT_EQ(c.pipeline.block.channel_count(), 8);
  const estimators::Block rotated = resolve_block("n4-octa:30");
  for (int ch = 0; ch < 8; ++ch) EXPECT_EQ(c.pipeline.block.axis_inB(ch), rotated.axis_inB(ch));
}

TEST(Replay, TheTableIsPlayedBackAndARecorderConsumesAReplayAsALiveSession) {
  const LiveRun& L = live();
  ASSERT_EQ(L.failure, "");
  const SessionReplay r(L.file, fast());
  Session s(r.session_config());
  const fs::path again = L.dir / "recorded-again.sqlite";
  Recorder rec(s, again, RecordingInfo{});  // before start(): from the replay's first set
  ASSERT_TRUE(s.start().ok());
  rec.start();
  const CommandOutcome move = run_command(s, "move 1 1");
  EXPECT_EQ(move.status, CommandStatus::kRefused);
  EXPECT_NE(move.text.find("a recording cannot be moved"), std::string::npos) << move.text;
  const ReplayRun run = run_replay(s);
  rec.stop();
  ASSERT_TRUE(run.finished);
  // The table as recorded: after the replay, its last state is the move's target.
  SessionSnapshot snap;
  s.snapshot(snap);
  ASSERT_TRUE(snap.table.have_status);
  EXPECT_NEAR(snap.table.status.target.roll_rad, 4.0 * kDegToRad, 1e-5);
  EXPECT_NEAR(snap.table.status.target.pitch_rad, -3.0 * kDegToRad, 1e-5);
  EXPECT_NE(snap.table.endpoint.find("played back"), std::string::npos);
  EXPECT_GT(s.now_s(), 1.0) << "the session clock is the recording's";

  // The recorder wrote the replayed sets, exactly, and the same FDI events.
  const SessionFileReader a(L.file);
  const SessionFileReader b(again);
  std::vector<daq::RawSample> sa;
  std::vector<daq::RawSample> sb;
  (void)a.read_sets(0, kMaxSets, sa);
  (void)b.read_sets(0, kMaxSets, sb);
  ASSERT_EQ(sa.size(), sb.size());
  for (std::size_t i = 0; i < sa.size(); ++i) {
    ASSERT_EQ(sa[i].seq, sb[i].seq) << i;
    ASSERT_EQ(sa[i].host_time_ns, sb[i].host_time_ns) << i;
    ASSERT_EQ(sa[i].device_time_us, sb[i].device_time_us) << i;
    ASSERT_EQ(sa[i].counts, sb[i].counts) << i;
  }
  const SessionReplay rr(again, fast());
  ASSERT_EQ(rr.recorded_fdi_events().size(), L.fdi.size());
  for (std::size_t i = 0; i < L.fdi.size(); ++i) EXPECT_TRUE(identical(rr.recorded_fdi_events()[i], L.fdi[i])) << i;
  ASSERT_TRUE(b.metadata().estimation.has_value());
  EXPECT_EQ(b.metadata().estimation->noise_R_m2ps4, a.metadata().estimation->noise_R_m2ps4);
  // Its polls are the ones fed back (every recorded poll up to the end of the replay).
  EXPECT_EQ(b.table_polls().size(), a.table_polls().size());
}

TEST(Replay, AFileKilledMidRecordingReplaysWhatWasCommitted) {
  const fs::path dir = temp_dir("killed");
  const fs::path path = dir / "killed.sqlite";
  test::SyntheticSession spec;
  spec.seconds = 2.0;
  spec.rate_Hz = 500.0;
  spec.batch = 300;  // 1 000 sets: 3 batches committed, the 4th written but not committed
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    (void)test::write_synthetic_session(path, spec, /*die_uncommitted=*/true);
    ::_exit(3);  // not reached: the writer's process kills itself with its batch open
  }
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL) << status;
  EXPECT_TRUE(fs::exists(fs::path(path.string() + "-wal"))) << "a killed recording leaves its log";

  const SessionReplay r(path, fast());
  EXPECT_FALSE(r.closed());
  EXPECT_EQ(r.counts().sets, 900U);
  ASSERT_EQ(r.notes().size(), 1U);
  EXPECT_NE(r.notes()[0].find("not closed"), std::string::npos) << r.notes()[0];
  EXPECT_NE(r.notes()[0].find("900 sets"), std::string::npos) << r.notes()[0];
  EXPECT_TRUE(r.caveats().empty()) << joined(r.caveats());
  SetLog got;
  const ReplayRun run = replay(r.session_config(), &got);
  ASSERT_TRUE(run.finished) << run.failure;
  EXPECT_EQ(got.size(), 900U);
  EXPECT_EQ(got[899].seq, 900U);
  EXPECT_EQ(run.stats.samples, 900U);
  // At rest on a level table the whole time: every set whose bracketing polls exist has its truth.
  EXPECT_EQ(run.stats.samples_with_truth + run.stats.samples_without_truth, 900U);
  EXPECT_GT(run.stats.samples_with_truth, 850U);
}

TEST(Replay, AFileWrittenBeforeThePipelineSettingsWereKeptReplaysWithThemRebuiltAndSaysSo) {
  const fs::path dir = temp_dir("older");
  const fs::path path = dir / "new.sqlite";
  const fs::path old_file = dir / "old.sqlite";
  test::SyntheticSession spec;
  spec.seconds = 1.0;
  spec.rate_Hz = 500.0;
  (void)test::write_synthetic_session(path, spec);
  fs::copy_file(path, old_file);
  // What the first recorder wrote: no pipeline settings, no channel_noise, no table_polls.
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(old_file.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db,
                         "DELETE FROM metadata WHERE key LIKE 'fdi%' OR key LIKE 'truth%' OR "
                         "key = 'nominal_sample_period_s'; DROP TABLE channel_noise; DROP TABLE table_polls;",
                         nullptr, nullptr, nullptr),
            SQLITE_OK)
      << sqlite3_errmsg(db);
  sqlite3_close(db);

  const SessionReplay current(path, fast());
  const SessionReplay older(old_file, fast());
  EXPECT_TRUE(current.caveats().empty()) << joined(current.caveats());
  ASSERT_EQ(older.caveats().size(), 2U) << joined(older.caveats());
  EXPECT_NE(older.caveats()[0].find("has no table polls"), std::string::npos) << older.caveats()[0];
  EXPECT_NE(older.caveats()[1].find("before the pipeline's settings were kept"), std::string::npos)
      << older.caveats()[1];
  SetLog a;
  SetLog b;
  const ReplayRun ra = replay(current.session_config(), &a);
  const ReplayRun rb = replay(older.session_config(), &b);
  ASSERT_TRUE(ra.finished && rb.finished);
  // The synthetic session was made with the datasheet noise of ADXL-203s and their filter's ρ at its
  // rate, which is what the rebuilding assumes: the estimates come out the same, bit for bit.
  ASSERT_EQ(a.size(), b.size());
  std::size_t differing = 0;
  for (std::size_t i = 0; i < a.size(); ++i) differing += difference(a[i], b[i], 8).empty() ? 0 : 1;
  EXPECT_EQ(differing, 0U);
  // No polls and no table states: no truth, every set counted without it.
  EXPECT_GT(ra.stats.samples_with_truth, 0U);
  EXPECT_EQ(rb.stats.samples_with_truth, 0U);
  EXPECT_EQ(rb.stats.samples_without_truth, rb.stats.samples);
}

TEST(Replay, APacedReplayTakesTheRecordedTimeOverTheSpeed) {
  const fs::path dir = temp_dir("paced");
  const fs::path path = dir / "two-seconds.sqlite";
  test::SyntheticSession spec;
  spec.seconds = 2.0;
  spec.rate_Hz = 500.0;
  (void)test::write_synthetic_session(path, spec);
  ReplayOptions o;
  o.pacing.speed = 8.0;  // 2 s of sets (1 998 ms from the first to the last) in 0.25 s
  const SessionReplay r(path, o);
  const ReplayRun run = replay(r.session_config());
  ASSERT_TRUE(run.finished);
  EXPECT_EQ(run.stats.samples, 1000U);
  const double expected_s = r.duration_s() / 8.0;
  std::printf("[ figures  ] 2 s at ×8: %.3f s (pacing alone %.3f s; the rest is start-up and the end's poll)\n",
              run.wall_s, expected_s);
  // No sooner than the pacing allows; later only by the session's start-up (the net's training, a
  // few ms) and run_replay's 20 ms look at the end, with room for a loaded machine.
  EXPECT_GE(run.wall_s, expected_s);
  EXPECT_LT(run.wall_s, expected_s + 1.5);
}

TEST(Replay, ASpeedThatIsNoSpeedIsRefused) {
  const fs::path dir = temp_dir("speed");
  const fs::path path = dir / "s.sqlite";
  test::SyntheticSession spec;
  spec.seconds = 0.2;
  (void)test::write_synthetic_session(path, spec);
  ReplayOptions o;
  o.pacing.speed = 0.0;
  EXPECT_THROW(SessionReplay(path, o), ReplayError);
  o.pacing.speed = 1.0;
  o.fdi_p_fa = 1.5;
  try {
    const SessionReplay r(path, o);
    ADD_FAILURE() << "p_fa 1.5 accepted";
  } catch (const ReplayError& e) {
    EXPECT_NE(std::string(e.what()).find("--p-fa 1.5 is not a probability"), std::string::npos) << e.what();
  }
}

TEST(Replay, ExactBlockRebuildsEveryPresetsAxesToTheLastBit) {
  for (const char* spec : {"n4-octa", "n4-octa:30", "n4-octa:17.3", "n4-thesis", "n6-cone", "cone:5", "central:6", "dodeca6"}) {
    const estimators::Block b = resolve_block(spec);
    std::vector<Vec3> axes;
    for (int c = 0; c < b.channel_count(); ++c) axes.push_back(b.axis_inB(c));
    const std::optional<estimators::Block> x = exact_block(b.name(), axes, b.sensors());
    ASSERT_TRUE(x.has_value()) << spec;
    for (int c = 0; c < b.channel_count(); ++c) {
      for (int i = 0; i < 3; ++i) EXPECT_TRUE(same_bits(x->axis_inB(c)(i), b.axis_inB(c)(i))) << spec << " " << c;
    }
  }
}

}  // namespace
}  // namespace redlab::rig
