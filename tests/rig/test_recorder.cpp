// The recorder (rig/recorder.hpp) on the simulated rig over its real interfaces (a pty board, a
// Modbus TCP table), in this process and in recorder_driver, a recording process of its own:
//   - a 2 kHz session with a move, a fault and its isolation, and a note: the file holds exactly
//     the sets a second tap saw (bit for bit, in order, none dropped), every event of the
//     Session's log with the note, the table's states, and link counters; batches 200 ms apart;
//   - a disk that stalls for a second (another program holds the file's lock): the tap absorbs it,
//     the depth it reached is reported, nothing is lost;
//   - SIGKILL at RECORDER_KILLS random moments (seeded) of a recording process, spread over its
//     start-up, its steady state and its commits: after each, the file is absent (killed before it
//     was created) or opens with integrity ok, holds a contiguous prefix of the sets, every batch
//     the process reported committed, and lacks at most the last batch;
//   - a full disk (RLIMIT_FSIZE in the recording process): the recording stops with a clear
//     message while the session goes on streaming, and the file is intact.
#include <gtest/gtest.h>

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <mutex>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "redlab/rig/recorder.hpp"
#include "redlab/rig/session.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/session_setup.hpp"

namespace redlab::rig {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

fs::path temp_dir(const std::string& name) {
  const fs::path d = fs::path(testing::TempDir()) / ("redlab_rec_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

void expect_has(const std::string& text, const std::string& part) {
  EXPECT_NE(text.find(part), std::string::npos) << "missing '" << part << "' in: " << text;
}

SessionConfig simulated(double rate_Hz) {
  SimBenchOptions o;
  o.rate_Hz = rate_Hz;
  o.seed = 5;
  return simulated_session_config(o);
}

/// Every set of the file, in recording order.
std::vector<daq::RawSample> all_sets(const SessionFileReader& r) {
  std::vector<daq::RawSample> sets;
  std::uint64_t row = 0;
  for (;;) {
    const std::uint64_t last = r.read_sets(row, 50'000, sets);
    if (last == row) return sets;
    row = last;
  }
}

/// Sets whose seq does not follow the one before.
std::size_t seq_breaks(const std::vector<daq::RawSample>& sets) {
  std::size_t n = 0;
  for (std::size_t i = 1; i < sets.size(); ++i) n += sets[i].seq != sets[i - 1].seq + 1U ? 1 : 0;
  return n;
}

/// Sequence numbers skipped between consecutive sets (a backwards step counts as a break of 1).
std::uint64_t seq_missing(const std::vector<daq::RawSample>& sets) {
  std::uint64_t n = 0;
  for (std::size_t i = 1; i < sets.size(); ++i) {
    const std::uint32_t step = sets[i].seq - sets[i - 1].seq;
    n += step == 1U ? 0U : (step < (1U << 31) ? step - 1U : 1U);
  }
  return n;
}

bool eventually(const std::function<bool()>& f, std::chrono::milliseconds limit = 10s) {
  const auto end = Clock::now() + limit;
  while (Clock::now() < end) {
    if (f()) return true;
    std::this_thread::sleep_for(10ms);
  }
  return f();
}

CommandOutcome run_command(Session& s, const std::string& text) {
  return s.wait(s.submit(session_command(s, text)), 10s);
}

TEST(Recorder, RecordsEverySetInOrderEveryEventTheNoteAndTheTableAt2kHz) {
  constexpr double kRate_Hz = 2000.0;
  const fs::path dir = temp_dir("round_trip");
  const fs::path path = dir / "g1.sqlite";
  Session s(simulated(kRate_Hz));
  // A second consumer takes every set too: the file must hold exactly what it saw.
  const std::shared_ptr<SampleTap> witness = s.open_tap();
  ASSERT_NE(witness, nullptr);
  std::vector<Clock::time_point> commits;  // written on the recorder thread, read after stop()
  RecorderOptions ro;
  ro.on_commit = [&commits](const RecorderCounts&) { commits.push_back(Clock::now()); };
  RecordingInfo info;
  info.lab = "Lab 4";
  info.group = "1";
  info.operator_name = "T. A.";
  info.seed = 5;
  Recorder rec(s, path, info, ro);
  EXPECT_EQ(rec.status().state, RecorderState::kReady);
  ASSERT_TRUE(s.start().ok());
  rec.start();
  std::vector<daq::RawSample> seen;
  const auto drain = [&] {
    daq::RawSample x;
    while (witness->pop(x)) seen.push_back(x);
  };
  const auto wait_draining = [&](std::chrono::milliseconds d) {
    const auto end = Clock::now() + d;
    while (Clock::now() < end) {
      drain();
      std::this_thread::sleep_for(20ms);
    }
  };
  ASSERT_TRUE(eventually([&] {
    drain();
    SessionSnapshot snap;
    s.snapshot(snap);
    return snap.table.have_status && snap.table.status.homed && !snap.table.status.moving;
  }));
  EXPECT_EQ(run_command(s, "move 4 -3 20").status, CommandStatus::kOk);
  rec.note("group 1 starts the fault exercise");
  rec.log(RecordedEventKind::kWizard, "wizard", "position 1 of 6: collecting");
  EXPECT_EQ(run_command(s, "fault 2 bias-step 3").status, CommandStatus::kOk);
  ASSERT_TRUE(eventually([&] {
    drain();
    std::vector<SessionEvent> e;
    (void)s.events_since(0, e);
    return std::any_of(e.begin(), e.end(), [](const SessionEvent& x) { return x.kind == SessionEvent::Kind::kFdi; });
  }));
  wait_draining(1200ms);
  EXPECT_EQ(rec.status().state, RecorderState::kRecording);
  s.stop();
  drain();
  rec.stop();
  s.close_tap(witness);
  const RecorderStatus st = rec.status();
  EXPECT_EQ(st.state, RecorderState::kStopped);
  EXPECT_EQ(st.message, "");

  const SessionFileReader r(path);
  EXPECT_EQ(r.integrity_check(), std::vector<std::string>{"ok"});
  EXPECT_TRUE(r.closed());
  EXPECT_EQ(r.metadata().end_reason, "stopped");
  EXPECT_EQ(r.metadata().group, "1");
  EXPECT_EQ(r.metadata().lab, "Lab 4");
  EXPECT_EQ(r.metadata().seed, std::optional<std::uint64_t>(5));
  EXPECT_EQ(r.metadata().rate_Hz, kRate_Hz);
  ASSERT_EQ(r.calibrations().size(), 1U);
  EXPECT_EQ(r.calibrations()[0].source, SessionCalibration::Source::kNominal);
  expect_has(r.calibrations()[0].description, "nominal datasheet conversion");

  // Sets: exactly the witness's, every field, contiguous, none dropped by either tap.
  const std::vector<daq::RawSample> sets = all_sets(r);
  EXPECT_EQ(witness->dropped(), 0U);
  EXPECT_EQ(st.counts.tap_dropped, 0U) << "the recorder lost sets at 2 kHz";
  ASSERT_EQ(sets.size(), seen.size());
  EXPECT_EQ(st.counts.sets, sets.size());
  EXPECT_EQ(st.counts.tap_delivered, sets.size());
  // No hole but those the link made (none on an idle machine; a loaded one can overflow the pty).
  EXPECT_LE(seq_missing(sets), r.link_stats().back().link.sets_lost());
  for (std::size_t i = 0; i < sets.size(); ++i) {
    ASSERT_EQ(sets[i].seq, seen[i].seq) << i;
    ASSERT_EQ(sets[i].device_time_us, seen[i].device_time_us) << i;
    ASSERT_EQ(sets[i].host_time_ns, seen[i].host_time_ns) << i;
    ASSERT_EQ(sets[i].status, seen[i].status) << i;
    ASSERT_EQ(sets[i].temperature_cC, seen[i].temperature_cC) << i;
    ASSERT_EQ(sets[i].counts, seen[i].counts) << i;
  }
  EXPECT_GT(sets.size(), static_cast<std::size_t>(kRate_Hz)) << "more than a second of sets";
  const bool saw_fault_bit = std::any_of(sets.begin(), sets.end(), [](const daq::RawSample& x) {
    return (x.status & daq::status_bit::kFaultInjected) != 0;
  });
  EXPECT_TRUE(saw_fault_bit) << "the sets after the fault carry its status bit";
  // The session clock's origin puts the first set within the first seconds of the session.
  const double first_s = static_cast<double>(sets.front().host_time_ns - r.metadata().session_clock_zero_ns) * 1e-9;
  EXPECT_GT(first_s, 0.0);
  EXPECT_LT(first_s, 5.0);

  // Events: the Session's whole log, field for field, then the note, the wizard step, the recorder's own.
  std::vector<SessionEvent> log;
  (void)s.events_since(0, log);
  const std::vector<RecordedEvent> events = r.events();
  std::map<std::uint64_t, const RecordedEvent*> by_seq;
  int notes = 0;
  int wizard = 0;
  int recorder = 0;
  for (const RecordedEvent& e : events) {
    if (e.session_seq != 0) by_seq[e.session_seq] = &e;
    notes += e.kind == RecordedEventKind::kNote ? 1 : 0;
    wizard += e.kind == RecordedEventKind::kWizard ? 1 : 0;
    recorder += e.kind == RecordedEventKind::kRecorder ? 1 : 0;
  }
  ASSERT_EQ(by_seq.size(), log.size()) << "every event of the Session's log, once";
  int fdi = 0;
  for (const SessionEvent& e : log) {
    const RecordedEvent* x = by_seq.at(e.seq);
    EXPECT_EQ(x->text, e.text);
    EXPECT_EQ(x->source, e.source);
    EXPECT_EQ(x->t_s, e.t_s);
    EXPECT_EQ(x->command_id, e.command_id);
    EXPECT_EQ(x->status, e.status);
    ASSERT_EQ(x->fdi.has_value(), e.fdi.has_value());
    if (e.fdi) {
      ++fdi;
      EXPECT_EQ(x->fdi->time_ns, e.fdi->time_ns);
      EXPECT_EQ(x->fdi->statistic, e.fdi->statistic);
      EXPECT_EQ(x->fdi->mask, e.fdi->mask);
    }
  }
  EXPECT_GE(fdi, 1);
  EXPECT_EQ(notes, 1);
  EXPECT_EQ(wizard, 1);
  EXPECT_EQ(recorder, 2) << "recording to …, recording closed";

  // Table: a state per poll seen (50 ms) at least every other poll, in time order, ending at the target.
  const std::vector<RecordedTableState> table = r.table_states();
  const double span_s = static_cast<double>(sets.back().host_time_ns - sets.front().host_time_ns) * 1e-9;
  EXPECT_GE(static_cast<double>(table.size()), 0.5 * span_s / 0.05) << span_s << " s";
  for (std::size_t i = 1; i < table.size(); ++i) {
    EXPECT_GE(table[i].t_s, table[i - 1].t_s);
    EXPECT_GE(table[i].polls, table[i - 1].polls);
  }
  ASSERT_FALSE(table.empty());
  EXPECT_NEAR(table.back().status.target.roll_rad, 4.0 * kDegToRad, 1e-5);
  EXPECT_NEAR(table.back().status.target.pitch_rad, -3.0 * kDegToRad, 1e-5);
  EXPECT_NEAR(table.back().status.actual.roll_rad, 4.0 * kDegToRad, 1e-3);

  // Link statistics: one at the start, one a second, one at the end.
  const std::vector<RecordedLinkStats> link = r.link_stats();
  EXPECT_GE(link.size(), 3U);
  EXPECT_EQ(link.back().link.sets_processed, sets.size() + 0U) << "every processed set is recorded";
  EXPECT_EQ(link.back().tap_dropped, 0U);
  EXPECT_EQ(link.back().max_queue_depth, st.counts.max_queue_depth);

  // Batches: at most commit_period (200 ms) apart; the thread is woken on time, so the gap is the
  // period plus one turn (a few ms), and 100 ms of slack covers a loaded machine.
  double max_gap_ms = 0.0;
  for (std::size_t i = 1; i < commits.size(); ++i) {
    max_gap_ms = std::max(max_gap_ms, std::chrono::duration<double, std::milli>(commits[i] - commits[i - 1]).count());
  }
  std::printf("[ figures  ] %zu sets at %.0f Hz in %llu batches, largest gap %.1f ms, at most %llu sets waiting in "
              "the tap, %zu events (%d FDI), %zu table states, %zu link rows\n",
              sets.size(), kRate_Hz, static_cast<unsigned long long>(st.counts.batches), max_gap_ms,
              static_cast<unsigned long long>(st.counts.max_queue_depth), events.size(), fdi, table.size(), link.size());
  EXPECT_LT(max_gap_ms, 300.0);
  EXPECT_GE(static_cast<double>(st.counts.batches), span_s / 0.2 - 1.0);
  EXPECT_LT(st.counts.max_queue_depth, SampleTap::kCapacity);
}

TEST(Recorder, AStalledDiskIsAbsorbedByTheTapAndItsDepthReported) {
  constexpr double kRate_Hz = 1000.0;
  const fs::path dir = temp_dir("stall");
  const fs::path path = dir / "g2.sqlite";
  Session s(simulated(kRate_Hz));
  Recorder rec(s, path, RecordingInfo{});
  ASSERT_TRUE(s.start().ok());
  rec.start();
  ASSERT_TRUE(eventually([&] { return rec.status().counts.batches >= 2; }));
  // Another program takes the write lock for 1.2 s: every write of the recorder waits for it
  // (its busy timeout is 2 s), as it would on a disk that stalls.
  sqlite3* other = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &other), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(other, "BEGIN IMMEDIATE", nullptr, nullptr, nullptr), SQLITE_OK);
  std::this_thread::sleep_for(1200ms);
  const std::uint64_t batches_during = rec.status().counts.batches;
  ASSERT_EQ(sqlite3_exec(other, "COMMIT", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(other);
  ASSERT_TRUE(eventually([&] { return rec.status().counts.batches >= batches_during + 3; }));
  s.stop();
  rec.stop();
  const RecorderStatus st = rec.status();
  EXPECT_EQ(st.state, RecorderState::kStopped) << st.message;
  // The recorder drains every poll period (50 ms, 50 sets); stalled 1.2 s minus the part of the
  // wait before the stall began it finds at least a second of sets waiting: ≥ 0.8 s · rate with
  // a margin for where in its period the stall fell.
  std::printf("[ figures  ] a 1.2 s stall at %.0f Hz: at most %llu sets waited in the tap (of %zu), %llu dropped\n",
              kRate_Hz, static_cast<unsigned long long>(st.counts.max_queue_depth), SampleTap::kCapacity,
              static_cast<unsigned long long>(st.counts.tap_dropped));
  EXPECT_GE(static_cast<double>(st.counts.max_queue_depth), 0.8 * kRate_Hz);
  EXPECT_LT(st.counts.max_queue_depth, SampleTap::kCapacity);
  EXPECT_EQ(st.counts.tap_dropped, 0U);
  const SessionFileReader r(path);
  EXPECT_EQ(r.integrity_check(), std::vector<std::string>{"ok"});
  const std::vector<daq::RawSample> sets = all_sets(r);
  EXPECT_EQ(sets.size(), st.counts.tap_delivered);
  EXPECT_LE(seq_missing(sets), r.link_stats().back().link.sets_lost()) << "a hole the link did not make";
  EXPECT_EQ(r.link_stats().back().max_queue_depth, st.counts.max_queue_depth);
}

// ---------------------------------------------------------------------------------------------
// The recording process: recorder_driver
// ---------------------------------------------------------------------------------------------

/// What a recorder_driver said before it ended.
struct DriverReport {
  bool ready{false};
  bool have_commit{false};
  std::uint64_t committed_sets{0};
  std::uint32_t committed_last_seq{0};
  bool have_processed{false};
  std::uint32_t processed_seq{0};  ///< the newest set it reported processed
  std::uint32_t first_processed_seq{0};  ///< the first it reported
  std::uint64_t link_lost{0};      ///< sets the link had lost by then (never reached the recorder)
  std::string failed;              ///< the "failed" line's message
  long long streaming{-1};
  std::string end;
};

void parse_line(const std::string& line, DriverReport& r) {
  std::istringstream in(line);
  std::string tag;
  in >> tag;
  if (tag == "ready") {
    r.ready = true;
  } else if (tag == "c") {
    std::uint64_t batches = 0;
    in >> r.committed_sets >> r.committed_last_seq >> batches;
    r.have_commit = true;
  } else if (tag == "p") {
    in >> r.processed_seq >> r.link_lost;
    if (!r.have_processed) r.first_processed_seq = r.processed_seq;
    r.have_processed = true;
  } else if (tag == "failed") {
    r.failed = line.substr(7);
  } else if (tag == "streaming") {
    in >> r.streaming;
  } else if (tag == "end") {
    r.end = line.substr(4);
  }
}

class Driver {
 public:
  /// Starts `recorder_driver args…` with its stdout on a pipe. Everything the child does before
  /// execv is async-signal-safe (the crash test forks from two threads at once).
  explicit Driver(std::vector<std::string> args) : args_(std::move(args)) {
    exe_ = RECORDER_DRIVER;
    argv_.push_back(exe_.data());
    for (std::string& a : args_) argv_.push_back(a.data());
    argv_.push_back(nullptr);
    int fds[2];
    EXPECT_EQ(::pipe2(fds, O_CLOEXEC), 0);
    pid_ = ::fork();
    if (pid_ == 0) {
      ::dup2(fds[1], STDOUT_FILENO);
      ::execv(exe_.c_str(), argv_.data());
      ::_exit(127);
    }
    ::close(fds[1]);
    fd_ = fds[0];
    start_ = Clock::now();
  }
  ~Driver() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
    if (fd_ >= 0) ::close(fd_);
  }
  Driver(const Driver&) = delete;
  Driver& operator=(const Driver&) = delete;

  /// Reads what the driver wrote, waiting at most until `until`; false at end of file.
  bool read_until(Clock::time_point until) {
    for (;;) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - Clock::now()).count();
      pollfd p{fd_, POLLIN, 0};
      const int n = ::poll(&p, 1, static_cast<int>(std::max<long long>(0, left)));
      if (n <= 0) return true;
      char buf[4096];
      const ssize_t got = ::read(fd_, buf, sizeof buf);
      if (got <= 0) return false;
      pending_.append(buf, static_cast<std::size_t>(got));
      for (std::size_t nl; (nl = pending_.find('\n')) != std::string::npos;) {
        parse_line(pending_.substr(0, nl), report_);
        pending_.erase(0, nl + 1);
        if (report_.ready && ready_at_ == Clock::time_point{}) ready_at_ = Clock::now();
        if (report_.committed_sets != commits_seen_) {
          commits_seen_ = report_.committed_sets;
          last_commit_at_ = Clock::now();
          // How far the pipeline was ahead of what this batch committed: the recorder's lag.
          lag_at_commit_ = report_.have_processed && report_.processed_seq > report_.committed_last_seq
                               ? report_.processed_seq - report_.committed_last_seq
                               : 0U;
        }
      }
      if (Clock::now() >= until) return true;
    }
  }
  /// SIGKILL, then everything it had written.
  void kill() {
    killed_at_ = Clock::now();
    ::kill(pid_, SIGKILL);
    int status = 0;
    ::waitpid(pid_, &status, 0);
    pid_ = -1;
    while (read_until(Clock::now() + 1s)) {
    }
  }
  /// Waits for it to exit by itself (at most `limit`); its exit status, or −1.
  int wait_exit(std::chrono::seconds limit) {
    const auto end = Clock::now() + limit;
    while (Clock::now() < end && read_until(end)) {
    }
    // Its stdout closes as it exits; reaping it may take a moment longer (a sanitizer's exit).
    int status = 0;
    pid_t reaped = 0;
    while ((reaped = ::waitpid(pid_, &status, WNOHANG)) == 0 && Clock::now() < end + 10s) {
      std::this_thread::sleep_for(10ms);
    }
    if (reaped != pid_) return -1;
    pid_ = -1;
    return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  }
  [[nodiscard]] const DriverReport& report() const { return report_; }
  [[nodiscard]] Clock::time_point started() const { return start_; }
  /// Seconds from the last commit it reported (or from its start, before one) to the kill, as
  /// this process read its lines: what its recorder had not committed yet.
  [[nodiscard]] double uncommitted_s() const {
    const Clock::time_point from = last_commit_at_ != Clock::time_point{} ? last_commit_at_ : start_;
    return std::chrono::duration<double>(killed_at_ - from).count();
  }
  /// Sets the pipeline had processed beyond the last reported commit when it was reported.
  [[nodiscard]] std::uint32_t lag_at_commit() const { return lag_at_commit_; }
  /// Seconds from the fork to its "ready" line; 0 if it never said it.
  [[nodiscard]] double startup_s() const {
    return ready_at_ == Clock::time_point{} ? 0.0 : std::chrono::duration<double>(ready_at_ - start_).count();
  }

 private:
  std::string exe_;
  std::vector<std::string> args_;
  std::vector<char*> argv_;
  pid_t pid_{-1};
  int fd_{-1};
  std::string pending_;
  DriverReport report_;
  Clock::time_point start_;
  Clock::time_point ready_at_{};
  Clock::time_point last_commit_at_{};
  Clock::time_point killed_at_{};
  std::uint64_t commits_seen_{0};
  std::uint32_t lag_at_commit_{0};
};

/// What the kills of one lane found.
struct KillTally {
  int kills{0};
  int absent{0};               ///< killed before the file existed
  int before_first_commit{0};  ///< the file existed, no batch reported committed
  int steady{0};
  int at_commit{0};            ///< aimed at a commit
  int unreported_commit{0};    ///< the file holds a batch the process had not reported yet
  int link_losses{0};          ///< kills of a process whose link had lost sets (load)
  int late_commits{0};         ///< kills of a recorder that was behind (a loaded machine)
  double max_lost_on_time{0.0};  ///< the most lost by a kill of a recorder that kept up
  double max_lost{0.0};
  double sum_lost{0.0};
  int lost_n{0};
  double max_startup_s{0.0};
  void add(const KillTally& o) {
    kills += o.kills;
    absent += o.absent;
    before_first_commit += o.before_first_commit;
    steady += o.steady;
    at_commit += o.at_commit;
    unreported_commit += o.unreported_commit;
    link_losses += o.link_losses;
    late_commits += o.late_commits;
    max_lost_on_time = std::max(max_lost_on_time, o.max_lost_on_time);
    max_lost = std::max(max_lost, o.max_lost);
    sum_lost += o.sum_lost;
    lost_n += o.lost_n;
    max_startup_s = std::max(max_startup_s, o.max_startup_s);
  }
};

constexpr double kCrashRate_Hz = 1000.0;
// What a kill may lose: the batch being gathered (≤ commit_period of sets, plus the commit's own
// time) and the sets still in the tap (≤ one poll period): 200 + 50 ms, bounded by the issue's
// "200 ms of sets plus one batch" = 400 ms of sets.
constexpr double kMaxLost = 0.4 * kCrashRate_Hz;

/// `kills` recordings, each killed at a random moment drawn from `seed`: a third in the start-up
/// (from the exec to just past the first commit), a third in the steady state (a random moment
/// of the 0.5 s after it), a third aimed at a commit (one commit period after a reported one,
/// ± 1 ms: the next commit runs then).
KillTally kill_lane(const fs::path& dir, int lane, int kills, std::uint64_t seed) {
  KillTally t;
  std::mt19937_64 rng(seed);
  double startup_s = 0.0;  // the longest start-up seen so far ("ready" after the fork)
  const auto after = [](Driver& d, Clock::time_point from, double s) {
    (void)d.read_until(from + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s)));
  };
  for (int k = 0; k < kills; ++k) {
    const std::string name = fmt::format("lane{}-kill{}", lane, k);
    const fs::path path = dir / (name + ".sqlite");
    Driver d({"--out", path.string(), "--rate", "1000", "--seed", std::to_string(100 * k + lane)});
    const int mode = k % 3;
    if (mode == 0) {
      after(d, d.started(), std::uniform_real_distribution<double>(0.0, startup_s + 0.22)(rng));
    } else {
      while (!d.report().ready && Clock::now() - d.started() < 10s) (void)d.read_until(Clock::now() + 2ms);
      if (mode == 1) {
        after(d, Clock::now(), std::uniform_real_distribution<double>(0.0, 0.5)(rng));
      } else {
        const std::uint64_t first = d.report().committed_sets;
        while (d.report().committed_sets == first && Clock::now() - d.started() < 10s) {
          (void)d.read_until(Clock::now() + 1ms);
        }
        after(d, Clock::now(), 0.2 + std::uniform_real_distribution<double>(-1e-3, 1e-3)(rng));
      }
    }
    d.kill();
    ++t.kills;
    startup_s = std::max(startup_s, d.startup_s());
    t.max_startup_s = startup_s;
    const DriverReport& rep = d.report();
    if (!fs::exists(path)) {
      ++t.absent;
      EXPECT_FALSE(rep.have_commit) << name << ": a batch was reported committed, but there is no file";
      continue;
    }
    std::vector<daq::RawSample> sets;
    try {
      const SessionFileReader r(path);
      EXPECT_EQ(r.integrity_check(), std::vector<std::string>{"ok"}) << name;
      sets = all_sets(r);
    } catch (const SessionFileError& e) {
      ADD_FAILURE() << name << ": " << e.what();
      continue;
    }
    // A contiguous prefix of what the recorder was given: a hole is allowed only where the link
    // itself lost sets (a loaded machine can overflow the pty), never one the recorder made.
    const std::uint64_t missing = seq_missing(sets);
    EXPECT_LE(missing, rep.link_lost) << name << ": not a contiguous prefix (" << seq_breaks(sets) << " breaks)";
    if (rep.link_lost > 0) ++t.link_losses;
    EXPECT_GE(sets.size(), rep.committed_sets) << name << ": a batch reported committed is missing";
    if (rep.have_commit && !sets.empty()) {
      EXPECT_GE(sets.back().seq, rep.committed_last_seq) << name;
    }
    if (sets.size() > rep.committed_sets) ++t.unreported_commit;
    if (!rep.have_commit) {
      ++t.before_first_commit;
    } else if (mode == 2) {
      ++t.at_commit;
    } else {
      ++t.steady;
    }
    if (rep.have_processed) {
      // Sets the process had processed (as it last said) that the file lacks; the board's
      // sequence numbers are contiguous here, so their difference counts them (an empty file
      // lacks every set since the first one it reported).
      const auto seq = [](std::uint32_t x) { return static_cast<double>(x); };
      // Sets the link lost that are not holes inside the file fell after its last set: they
      // never reached the recorder, so they are not the kill's.
      const double after_file = static_cast<double>(rep.link_lost - std::min(rep.link_lost, missing));
      const double lost = (sets.empty() ? seq(rep.processed_seq) - seq(rep.first_processed_seq) + 1.0
                                        : seq(rep.processed_seq) - seq(sets.back().seq)) -
                          after_file;
      // The bound holds while the recorder keeps up: its last commit held the sets up to one
      // pass (50 ms) before it, and it came on time. A machine loaded enough to starve the
      // recorder's thread (other builds on the 2 cores) lengthens the batch being gathered; then
      // what is lost is still that batch alone: the recorder's lag at its last reported commit
      // and every set since, plus one pass.
      const double since_commit_s = d.uncommitted_s();
      const double lag = static_cast<double>(d.lag_at_commit());
      const bool on_time = since_commit_s <= 0.25 && lag <= 0.1 * kCrashRate_Hz;
      // What had arrived after the newest set of the last reported commit: the batch being
      // gathered. A loaded machine can stall the simulated board, which then sends the late sets
      // at once (sim_rig.hpp), so 200 ms of arrivals can hold more than 200 ms of sets; what is
      // lost must still lie within that open batch (nothing committed is lost).
      const double open_batch = rep.have_commit ? seq(rep.processed_seq) - seq(rep.committed_last_seq) : lost;
      const double bound = on_time ? std::max(kMaxLost, open_batch) : lag + kCrashRate_Hz * (since_commit_s + 0.1);
      if (!on_time) ++t.late_commits;
      EXPECT_LE(lost, std::max(kMaxLost, bound))
          << name << ": " << lost << " sets lost, " << since_commit_s << " s after the last commit it reported, "
          << lag << " sets behind at that commit";
      if (on_time) t.max_lost_on_time = std::max(t.max_lost_on_time, lost);
      t.max_lost = std::max(t.max_lost, lost);
      t.sum_lost += std::max(0.0, lost);
      ++t.lost_n;
    }
    fs::remove(path);
    fs::remove(path.string() + "-wal");
    fs::remove(path.string() + "-shm");
  }
  return t;
}

TEST(RecorderCrash, SigkillAtRandomMomentsLosesAtMostTheLastBatchAndLeavesASoundFile) {
  constexpr int kKills = RECORDER_KILLS;
  constexpr int kLanes = 2;  // two recording processes at a time: each needs a few % of a core
  const fs::path dir = temp_dir("crash");
  const auto t0 = Clock::now();
  std::vector<KillTally> tallies(kLanes);
  std::vector<std::thread> lanes;
  for (int lane = 0; lane < kLanes; ++lane) {
    lanes.emplace_back([&, lane] {
      tallies[static_cast<std::size_t>(lane)] = kill_lane(dir, lane, kKills / kLanes, 20'260'301U + lane);
    });
  }
  for (std::thread& l : lanes) l.join();
  KillTally t;
  for (const KillTally& x : tallies) t.add(x);
  const double wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  std::printf("[ figures  ] %d SIGKILLs in %.1f s (start-up up to %.0f ms): %d before the file existed, %d before "
              "the first commit, %d in the steady state, %d at a commit (%d just after a COMMIT not yet reported); "
              "sets lost per kill: max %.0f (%.0f while the recorder kept up; bound %.0f), mean %.1f at %.0f Hz; %d "
              "kills of a recorder the machine's load had put behind; %d processes had link losses\n",
              t.kills, wall_s, 1e3 * t.max_startup_s, t.absent, t.before_first_commit, t.steady, t.at_commit,
              t.unreported_commit, t.max_lost, t.max_lost_on_time, kMaxLost,
              t.lost_n > 0 ? t.sum_lost / t.lost_n : 0.0, kCrashRate_Hz, t.late_commits, t.link_losses);
  EXPECT_EQ(t.kills, kKills);
  EXPECT_GT(t.before_first_commit + t.absent, 0) << "no kill landed in the start-up";
  EXPECT_GT(t.steady, 0);
  EXPECT_GT(t.at_commit, 0);
}

TEST(RecorderCrash, AFullDiskStopsTheRecordingWithAClearMessageWhileTheSessionGoesOn) {
  const fs::path dir = temp_dir("full");
  const fs::path path = dir / "g3.sqlite";
  // 160 kB: the creation and a second or two of batches fit, then the log reaches the limit.
  Driver d({"--out", path.string(), "--rate", "1000", "--seconds", "30", "--fsize", "160000"});
  const int code = d.wait_exit(30s);
  const DriverReport& rep = d.report();
  EXPECT_EQ(code, 0) << "the process died: SIGXFSZ not ignored?";
  ASSERT_FALSE(rep.failed.empty()) << "the recording did not stop";
  std::printf("[ figures  ] %s\n[ figures  ] after it: %lld sets processed in 0.5 s\n", rep.failed.c_str(),
              rep.streaming);
  expect_has(rep.failed, "recording stopped: disk full writing " + path.string() + " after ");
  expect_has(rep.failed, "what was written is intact");
  expect_has(rep.failed, "File too large");
  // The session goes on: in the half second after the failure the pipeline processes sets at
  // its rate (500 at 1 kHz); half of that allows for a loaded machine.
  EXPECT_GE(rep.streaming, 250);
  expect_has(rep.end, "failed");
  const SessionFileReader r(path);
  EXPECT_EQ(r.integrity_check(), std::vector<std::string>{"ok"});
  const std::vector<daq::RawSample> sets = all_sets(r);
  EXPECT_LE(seq_missing(sets), rep.link_lost) << "a hole the link did not make";
  EXPECT_EQ(sets.size(), rep.committed_sets) << "every batch reported committed, nothing after the failure";
  expect_has(rep.failed, "after " + std::to_string(rep.committed_sets) + " sets");
  EXPECT_FALSE(r.closed());
}

}  // namespace
}  // namespace redlab::rig
