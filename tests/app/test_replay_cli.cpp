// `redlab replay` as a user runs it, on a recording `redlab record` made of the simulated rig (its
// child process):
//   - as recorded, as fast as possible: every set replayed, none dropped, the error table of the
//     six estimators, and the check that the recording's FDI events come out again exactly;
//   - what-ifs: another false-alarm probability (the comparison shows the threshold falling and
//     the alarms rising), another calibration file (the estimators' errors change), a block of
//     another channel count (refused, exit 2);
//   - files that cannot be replayed: not a session, a newer schema, a damaged one (exit 2 and the
//     reason); one whose recording was killed mid-batch (its -wal beside it) replays the sets it
//     committed;
//   - --speed and --fast exclude each other; --speed 0 is refused.
#include <gtest/gtest.h>

#include <signal.h>
#include <sqlite3.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <regex>
#include <string>
#include <vector>

#include "calibration_fixture.hpp"
#include "redlab/rig/block_file.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab_cli.hpp"
#include "synthetic_session.hpp"

namespace {

namespace fs = std::filesystem;

redlab::test::CliResult run(const std::string& args) { return redlab::test::run_cli(REDLAB_BINARY, args); }

using redlab::test::fresh_dir;

using redlab::test::q;

using redlab::test::expect_has;

/// The numbers of the first match of `pattern` (its groups), or empty.
std::vector<double> numbers(const std::string& text, const std::string& pattern) {
  std::smatch m;
  std::vector<double> out;
  if (!std::regex_search(text, m, std::regex(pattern))) return out;
  for (std::size_t i = 1; i < m.size(); ++i) out.push_back(std::stod(m[i].str()));
  return out;
}

constexpr double kRate_Hz = 500.0;

/// One recording for the whole file: 2 s of the simulated rig at 500 Hz.
const fs::path& recording() {
  static const fs::path file = [] {
    const fs::path dir = fresh_dir("replay_cli");
    const fs::path f = dir / "group5.sqlite";
    const redlab::test::CliResult rec = run("record --seconds 2 --rate 500 --group 5 --out " + q(f));
    EXPECT_EQ(rec.exit_code, 0) << rec.out << rec.err;
    return f;
  }();
  return file;
}

TEST(ReplayCli, AsRecordedEverySetIsReplayedAndTheFdiEventsComeOutAgain) {
  const fs::path& file = recording();
  ASSERT_TRUE(fs::exists(file));
  const std::uint64_t sets = redlab::rig::SessionFileReader(file).counts().sets;
  const redlab::test::CliResult r = run("replay " + q(file) + " --fast");
  std::printf("%s", r.out.c_str());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "pipeline: as recorded");
  expect_has(r.out, "pace: as fast as possible");
  const std::vector<double> replayed = numbers(r.out, R"(replayed: (\d+) of (\d+) sets in [0-9.]+ s \([0-9.]+× real time\), (\d+) dropped)");
  ASSERT_EQ(replayed.size(), 3U) << r.out;
  EXPECT_EQ(replayed[0], static_cast<double>(sets));
  EXPECT_EQ(replayed[1], static_cast<double>(sets));
  EXPECT_EQ(replayed[2], 0.0);
  for (const char* e : {"no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net"}) {
    expect_has(r.out, std::string("  ") + e);
  }
  expect_has(r.out, "check: the replay as recorded reproduces the recording's");
  EXPECT_EQ(r.err, "");
}

TEST(ReplayCli, AnotherFalseAlarmProbabilityShowsTheThresholdFallingAndTheAlarmsRising) {
  const fs::path& file = recording();
  ASSERT_TRUE(fs::exists(file));
  const redlab::test::CliResult r = run("replay " + q(file) + " --fast --p-fa 0.05");
  std::printf("%s", r.out.c_str());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "what-if:\n  - FDI false-alarm probability: 0.05 per sample instead of the recorded 0.001");
  expect_has(r.out, "replaying as recorded first");
  expect_has(r.out, "what changed against the recording");
  const std::vector<double> t = numbers(r.out, R"(FDI threshold ([0-9.]+) → ([0-9.]+); instant alarms (\d+) → (\d+))");
  ASSERT_EQ(t.size(), 4U) << r.out;
  EXPECT_GT(t[0], t[1]) << "a higher false-alarm probability lowers the threshold";
  // About p_fa per fault-free set: ~1 000 sets give ~1 at 1e-3 and ~50 at 0.05 (Poisson): the
  // what-if's count is above the recording's but for a chance far below 1e-9.
  EXPECT_GT(t[3], t[2]);
}

TEST(ReplayCli, AnotherCalibrationFileChangesTheEstimatorsErrors) {
  const fs::path& file = recording();
  ASSERT_TRUE(fs::exists(file));
  const fs::path cal = file.parent_path() / "other-units.toml";
  redlab::rig::write_calibration_file(
      redlab::test::truth_calibration_file(redlab::rig::resolve_block("n4-octa"), 7, kRate_Hz), cal);
  const redlab::test::CliResult r = run("replay " + q(file) + " --fast --cal " + q(cal));
  std::printf("%s", r.out.c_str());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "  - calibration: calibration file " + cal.string());
  expect_has(r.out, "instead of the recorded nominal datasheet conversion");
  // Another unit's conversion is wrong for these units by up to 0.1 g: the errors grow many times.
  const std::size_t comparison = r.out.find("what changed against the recording");
  ASSERT_NE(comparison, std::string::npos) << r.out;
  const std::vector<double> ls = numbers(r.out.substr(comparison), R"(\n  least-squares +([0-9.e+-]+) +([0-9.e+-]+) )");
  ASSERT_EQ(ls.size(), 2U) << r.out;
  EXPECT_GT(ls[1], 2.0 * ls[0]);
}

TEST(ReplayCli, ASessionRecordedWithACalibrationReplaysAsRecorded) {
  // The session file then holds the fitted axes, whose dual pairs are not orthogonal to the
  // nominal block's 1e-3: they are checked as `run --cal` checks them, not refused as damaged.
  const fs::path dir = fresh_dir("replay_cli_calibrated");
  const fs::path cal = dir / "units.toml";
  redlab::rig::write_calibration_file(
      redlab::test::truth_calibration_file(redlab::rig::resolve_block("n4-octa"), 1, 100.0), cal);
  const fs::path f = dir / "calibrated.sqlite";
  const redlab::test::CliResult rec =
      run("run --no-dashboard --duration 1.5 --unit-spread --cal " + q(cal) + " --record " + q(f));
  ASSERT_EQ(rec.exit_code, 0) << rec.out << rec.err;
  const redlab::test::CliResult r = run("replay " + q(f) + " --fast");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "pipeline: as recorded");
  expect_has(r.out, "check: the replay as recorded reproduces the recording's");
  const redlab::test::CliResult rep = run("report " + q(f) + " --out " + q(dir / "report"));
  EXPECT_EQ(rep.exit_code, 0) << rep.out << rep.err;
}

TEST(ReplayCli, ABlockOfAnotherChannelCountIsRefusedWithExit2) {
  const fs::path& file = recording();
  ASSERT_TRUE(fs::exists(file));
  const redlab::test::CliResult r = run("replay " + q(file) + " --block n6-cone");
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "redlab replay: --block n6-cone: block 'n6-cone' has 6 channels but the recording has 8");
}

TEST(ReplayCli, NotASessionANewerSchemaAndADamagedFileAreRefusedWithExit2) {
  const fs::path& file = recording();
  ASSERT_TRUE(fs::exists(file));
  const fs::path dir = fresh_dir("replay_cli_refused");

  const fs::path text = dir / "notes.txt";
  std::ofstream(text) << "group 5 notes\n";
  redlab::test::CliResult r = run("replay " + q(text));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "is not a RedLab session file: it is not an SQLite database");

  const fs::path newer = dir / "newer.sqlite";
  fs::copy_file(file, newer);
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(newer.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "PRAGMA user_version = 2", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
  r = run("replay " + q(newer));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "is a RedLab session of schema version 2, newer than the version 1 this redlab reads");

  // Damaged: a run of pages in the middle of the file (the sample sets' tree) overwritten.
  const fs::path damaged = dir / "damaged.sqlite";
  fs::copy_file(file, damaged);
  {
    std::fstream f(damaged, std::ios::in | std::ios::out | std::ios::binary);
    const auto size = static_cast<std::streamoff>(fs::file_size(damaged));
    f.seekp(size / 2);
    const std::string junk(16384, '\xA5');
    f.write(junk.data(), static_cast<std::streamsize>(std::min<std::streamoff>(16384, size / 2 - 1)));
  }
  r = run("replay " + q(damaged) + " --fast");
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "redlab replay: ");
  expect_has(r.err, "damaged");
  EXPECT_EQ(r.err.find('\n'), r.err.size() - 1) << "one message line, no trace: " << r.err;
}

TEST(ReplayCli, AFileKilledMidRecordingReplaysTheSetsItCommitted) {
  const fs::path dir = fresh_dir("replay_cli_killed");
  const fs::path file = dir / "killed.sqlite";
  redlab::test::SyntheticSession spec;
  spec.seconds = 2.0;
  spec.rate_Hz = 500.0;
  spec.batch = 300;  // 3 batches of 300 committed, the last 100 sets written but not committed
  const pid_t child = ::fork();
  ASSERT_GE(child, 0);
  if (child == 0) {
    (void)redlab::test::write_synthetic_session(file, spec, /*die_uncommitted=*/true);
    ::_exit(3);
  }
  int status = 0;
  ASSERT_EQ(::waitpid(child, &status, 0), child);
  ASSERT_TRUE(WIFSIGNALED(status)) << status;
  ASSERT_TRUE(fs::exists(file.string() + "-wal"));
  const redlab::test::CliResult r = run("replay " + q(file) + " --fast");
  std::printf("%s", r.out.c_str());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "note: the recording was not closed (killed, or stopped on a full disk): the replay has the 900 "
                    "sets it committed");
  expect_has(r.out, "replayed: 900 of 900 sets");
}

TEST(ReplayCli, SpeedAndFastExcludeEachOtherAndSpeedZeroIsRefused) {
  const fs::path& file = recording();
  ASSERT_TRUE(fs::exists(file));
  redlab::test::CliResult r = run("replay " + q(file) + " --speed 2 --fast");
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  r = run("replay " + q(file) + " --speed 0");
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "--speed 0 is not a speed");
  r = run("replay " + q(file) + " --p-fa 2");
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "--p-fa 2 is not a probability in (0, 1)");
}

}  // namespace
