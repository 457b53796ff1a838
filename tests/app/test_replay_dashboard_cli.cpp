// `redlab replay` consumed as a live rig is, on a recording of the simulated rig with a 1 m/s² bias
// step on S2 (100 σ of its noise, so the detector isolates it within a few sets):
//   - --dashboard: `redlab run`'s dashboard inside tmux (tests/support/tmux_screen.hpp): the six
//     estimators against the recorded table's truth, the FDI state with S2 excluded and its
//     isolation among the events, a table key refused ("a recording cannot be moved"), the end of
//     the recording held until q, and q exiting 0; `a` re-admits S2 as it does live;
//   - --record OUT: the recording of a replay, as recorded and as a what-if, replays as it: the
//     error statistics and the FDI events printed are the same text, digit for digit, and OUT's
//     metadata says what it replays;
//   - refusals: --dashboard with --fast, --record with --fast, an OUT that exists (left as it
//     was), OUT the file replayed, --dashboard without a terminal.
#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "redlab/rig/session_file.hpp"
#include "redlab_cli.hpp"
#include "tmux_screen.hpp"

namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;
using redlab::test::has_row_starting;
using redlab::test::on_screen;
using redlab::test::Screen;
using redlab::test::screen_text;

redlab::test::CliResult run(const std::string& args) { return redlab::test::run_cli(REDLAB_BINARY, args); }

using redlab::test::q;

using redlab::test::expect_has;

using redlab::test::fresh_dir;

/// One recording for the whole file: 2.5 s of the simulated rig at 500 Hz, a 1 m/s² bias step on
/// S2 at 1 s.
const fs::path& faulty_recording() {
  static const fs::path file = [] {
    const fs::path f = fresh_dir("replay_dashboard") / "group7.sqlite";
    const redlab::test::CliResult rec =
        run("run --no-dashboard --duration 2.5 --rate 500 --group 7 --record " + q(f) +
            " --at '1:fault 2 bias-step 1.0'");
    EXPECT_EQ(rec.exit_code, 0) << rec.out << rec.err;
    return f;
  }();
  return file;
}

/// What a replay printed about its estimates: from the error table to the last FDI event line
/// (the lines before name the file and the pace, the lines after check and record).
std::string results_of(const std::string& out) {
  const std::size_t from = out.find("errors against the table's truth");
  const std::size_t to = out.find("check: ", from);
  if (from == std::string::npos || to == std::string::npos) return {};
  return out.substr(from, to - from);
}

// Every reaction within 20 s: those are hangs, not slowness, even on a loaded machine.
constexpr auto kReaction = 20s;

bool replay_dashboard_ready(const Screen& s) {
  return !s.empty() && s[0].rfind("RedLab replay  t = ", 0) == 0 && has_row_starting(s, "neural-net");
}

TEST(ReplayDashboardCli, ShowsTheEstimatorsTheFdiStateAndRefusesTheTableKeysThenQExitsZero) {
  ASSERT_TRUE(redlab::test::have_tmux()) << "these tests need tmux (apt-get install tmux)";
  const fs::path& file = faulty_recording();
  ASSERT_TRUE(fs::exists(file));
  redlab::test::TmuxDashboard t(REDLAB_BINARY, {"replay", file.string(), "--dashboard"}, 140, 44);
  ASSERT_TRUE(t.started());
  Screen s;
  ASSERT_TRUE(t.wait_screen(replay_dashboard_ready, kReaction, s)) << screen_text(s);
  // The title names the replay: its file, its pace and when it was recorded.
  EXPECT_NE(s[0].find("group7.sqlite ×1 (recorded "), std::string::npos) << screen_text(s);
  for (const char* row : {"no-redundancy", "least-squares", "max-likelihood", "bayesian", "kalman", "neural-net",
                          "truth", "FDI ", "    mask ", "link  lost ", "table "}) {
    EXPECT_TRUE(has_row_starting(s, row)) << row << "\n" << screen_text(s);
  }
  EXPECT_TRUE(on_screen(s, "played back from " + file.string())) << screen_text(s);
  // The recorded fault: S2 out of the estimates and its isolation among the FDI events; the
  // truth is the recorded table's, in position by then (at rest: the errors are counted).
  ASSERT_TRUE(t.wait_screen(
      [](const Screen& x) { return on_screen(x, "excluded: S2 ") && on_screen(x, "isolated S2"); }, kReaction, s))
      << screen_text(s);
  EXPECT_TRUE(has_row_starting(s, "table in-position")) << screen_text(s);
  EXPECT_TRUE(on_screen(s, "from the table")) << screen_text(s);
  // A table key moves nothing: the recording's table is played back.
  t.key("Right");
  ASSERT_TRUE(t.wait_screen(
      [](const Screen& x) { return on_screen(x, "key →: refused: a recording cannot be moved"); }, kReaction, s))
      << screen_text(s);
  // The end of the recording holds the last frame until q.
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, "every one of its") && on_screen(x, "q quits"); },
                            kReaction, s))
      << screen_text(s);
  EXPECT_FALSE(t.exited());
  t.keys("q");
  int code = -1;
  ASSERT_TRUE(t.wait_exit(15s, code));
  EXPECT_EQ(code, 0) << "the replay as recorded reproduces the recording's events: exit 0";
}

TEST(ReplayDashboardCli, ReadmitKeyBringsTheIsolatedSensorBackAsLive) {
  ASSERT_TRUE(redlab::test::have_tmux()) << "these tests need tmux (apt-get install tmux)";
  const fs::path& file = faulty_recording();
  ASSERT_TRUE(fs::exists(file));
  // Half speed: the 1.5 s of the recording after the isolation take 3 s, time for the keys.
  redlab::test::TmuxDashboard t(REDLAB_BINARY, {"replay", file.string(), "--dashboard", "--speed", "0.5"}, 140, 44);
  ASSERT_TRUE(t.started());
  Screen s;
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return replay_dashboard_ready(x) && on_screen(x, "excluded: S2 "); },
                            kReaction, s))
      << screen_text(s);
  t.keys("2a");
  ASSERT_TRUE(t.wait_screen([](const Screen& x) { return on_screen(x, ": readmit 2: S2 back in the estimates"); },
                            kReaction, s))
      << screen_text(s);
  t.keys("q");
  int code = -1;
  ASSERT_TRUE(t.wait_exit(15s, code));
  // The pipeline was changed on the dashboard: not a failure of the replay.
  EXPECT_EQ(code, 0);
}

TEST(ReplayDashboardCli, ARecordingOfAReplayReplaysAsItAsRecordedAndAsAWhatIf) {
  const fs::path& file = faulty_recording();
  ASSERT_TRUE(fs::exists(file));
  const fs::path dir = file.parent_path();

  // As recorded.
  const fs::path out = dir / "replayed.sqlite";
  fs::remove(out);
  const redlab::test::CliResult rec = run("replay " + q(file) + " --speed 20 --record " + q(out));
  std::printf("%s", rec.out.c_str());
  ASSERT_EQ(rec.exit_code, 0) << rec.out << rec.err;
  const std::uint64_t sets = redlab::rig::SessionFileReader(file).counts().sets;
  expect_has(rec.out, "recording: every one of the " + std::to_string(sets) + " sets and ");
  const redlab::test::CliResult original = run("replay " + q(file) + " --fast");
  const redlab::test::CliResult again = run("replay " + q(out) + " --fast");
  ASSERT_EQ(original.exit_code, 0) << original.out << original.err;
  ASSERT_EQ(again.exit_code, 0) << again.out << again.err;
  const std::string expected = results_of(original.out);
  ASSERT_FALSE(expected.empty()) << original.out;
  expect_has(expected, "isolated S2");  // the recorded fault is in what is compared
  EXPECT_EQ(results_of(again.out), expected);
  expect_has(again.out, "check: the replay as recorded reproduces the recording's");
  {
    const redlab::rig::SessionFileReader reader(out);
    EXPECT_EQ(reader.counts().sets, sets);
    EXPECT_EQ(reader.metadata().group, "7");
    expect_has(reader.metadata().command_line, "redlab replay " + file.string() + " --record " + out.string());
    const std::string recorded = redlab::rig::SessionFileReader(file).metadata().start_utc;
    bool said = false;
    for (const redlab::rig::RecordedEvent& e : reader.events()) {
      said = said || e.text == "a replay of " + file.string() + " (recorded " + recorded + "), as recorded";
    }
    EXPECT_TRUE(said) << "the recording names the file it replays";
  }

  // A what-if: its recording replays, as recorded, as the what-if did.
  const fs::path what_if = dir / "replayed-p-fa.sqlite";
  fs::remove(what_if);
  const redlab::test::CliResult rec2 = run("replay " + q(file) + " --speed 20 --p-fa 0.05 --record " + q(what_if));
  ASSERT_EQ(rec2.exit_code, 0) << rec2.out << rec2.err;
  const redlab::test::CliResult what_if_fast = run("replay " + q(file) + " --fast --p-fa 0.05");
  const redlab::test::CliResult again2 = run("replay " + q(what_if) + " --fast");
  ASSERT_EQ(what_if_fast.exit_code, 0) << what_if_fast.out << what_if_fast.err;
  ASSERT_EQ(again2.exit_code, 0) << again2.out << again2.err;
  // The what-if run's statistics are printed before the check, the baseline's only in the comparison.
  EXPECT_EQ(results_of(again2.out), results_of(what_if_fast.out));
  EXPECT_NE(results_of(again2.out), expected) << "a 50 times higher false-alarm probability changes the FDI figures";
  expect_has(again2.out, "pipeline: as recorded");
  const redlab::rig::SessionFileReader reader2(what_if);
  ASSERT_TRUE(reader2.metadata().estimation.has_value());
  EXPECT_EQ(reader2.metadata().estimation->fdi.p_fa, 0.05);
  expect_has(reader2.metadata().command_line, "--p-fa 0.05");
}

TEST(ReplayDashboardCli, RefusesTheDashboardOrARecordingWithFastAnOutThatExistsAndTheFileItself) {
  const fs::path& file = faulty_recording();
  ASSERT_TRUE(fs::exists(file));
  const fs::path dir = file.parent_path();

  const redlab::test::CliResult fast = run("replay " + q(file) + " --dashboard --fast");
  EXPECT_EQ(fast.exit_code, 2);
  expect_has(fast.err, "--dashboard shows the replay as it goes");
  expect_has(fast.err, "Give --speed X instead");
  EXPECT_EQ(fast.out, "");

  const fs::path fresh = dir / "never.sqlite";
  const redlab::test::CliResult fast_rec = run("replay " + q(file) + " --fast --record " + q(fresh));
  EXPECT_EQ(fast_rec.exit_code, 2);
  expect_has(fast_rec.err, "--fast would outrun it");
  EXPECT_FALSE(fs::exists(fresh));

  // An OUT that exists is never overwritten (without --force), and is left as it was.
  const fs::path existing = dir / "existing.sqlite";
  {
    std::FILE* f = std::fopen(existing.c_str(), "w");
    ASSERT_NE(f, nullptr);
    std::fputs("a student's notes\n", f);
    std::fclose(f);
  }
  const redlab::test::CliResult exists = run("replay " + q(file) + " --speed 20 --record " + q(existing));
  EXPECT_EQ(exists.exit_code, 2);
  expect_has(exists.err, "already exists");
  expect_has(exists.err, "--force");
  EXPECT_EQ(fs::file_size(existing), std::string("a student's notes\n").size());
  EXPECT_EQ(exists.out, "") << "refused before anything ran";

  const redlab::test::CliResult itself = run("replay " + q(file) + " --speed 20 --force --record " + q(file));
  EXPECT_EQ(itself.exit_code, 2);
  expect_has(itself.err, "is the file being replayed");
  EXPECT_EQ(redlab::rig::SessionFileReader(file).counts().sets > 0, true);

  const redlab::test::CliResult force_alone = run("replay " + q(file) + " --fast --force");
  EXPECT_EQ(force_alone.exit_code, 2);
  expect_has(force_alone.err, "give --record OUT");

  // stdin is /dev/null here: no terminal for the dashboard.
  const redlab::test::CliResult no_tty = run("replay " + q(file) + " --dashboard");
  EXPECT_EQ(no_tty.exit_code, 2);
  expect_has(no_tty.err, "--dashboard needs a terminal");
}

}  // namespace
