// `redlab record` and `redlab session info|list` as a user runs them, on the simulated rig as the
// recording's child process: a 2 s recording whose counts `session info` prints as the file holds
// them (read back with rig::SessionFileReader); `session list` over a folder of two sessions and
// a file that is not one; an existing recording is never overwritten without --force; a file that
// is not a session is refused with exit 2 and its reason.
#include <gtest/gtest.h>

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <string>
#include <vector>

#include "redlab/rig/session_file.hpp"
#include "redlab_cli.hpp"

namespace {

namespace fs = std::filesystem;

redlab::test::CliResult run(const std::string& args) { return redlab::test::run_cli(REDLAB_BINARY, args); }

using redlab::test::fresh_dir;

using redlab::test::q;

using redlab::test::expect_has;

/// The number after `label` on its line, e.g. "sets: 412 (seq …" → 412; −1 when absent.
long long number_after(const std::string& text, const std::string& label) {
  std::smatch m;
  if (!std::regex_search(text, m, std::regex(label + "\\s*(\\d+)"))) return -1;
  return std::stoll(m[1].str());
}

constexpr double kRate_Hz = 200.0;

TEST(RecordCli, TwoSecondsThenSessionInfoShowsWhatTheFileHolds) {
  const fs::path dir = fresh_dir("record_cli_info");
  const fs::path file = dir / "group3.sqlite";
  const redlab::test::CliResult rec =
      run("record --seconds 2 --rate 200 --group 3 --lab 'Lab 2: noise' --operator 'Ana P' --out " + q(file));
  std::printf("%s", rec.out.c_str());
  ASSERT_EQ(rec.exit_code, 0) << rec.out << rec.err;
  expect_has(rec.out, "recording to ");
  expect_has(rec.out, "dropped by the recorder: 0 ");
  expect_has(rec.out, "lost on the link: 0");
  EXPECT_FALSE(fs::exists(file.string() + "-wal")) << "a closed recording is one file";

  const redlab::rig::SessionFileReader reader(file);
  const redlab::rig::SessionCounts n = reader.counts();
  // 2 s at 200 Hz, plus the sets of the start-up and the stop (the recording holds the session's
  // first set to its last): at least the 2 s, at most 2 s more.
  EXPECT_GE(static_cast<double>(n.sets), 2.0 * kRate_Hz);
  EXPECT_LE(static_cast<double>(n.sets), 4.0 * kRate_Hz);
  EXPECT_EQ(number_after(rec.out, "recorded [^:]+: "), static_cast<long long>(n.sets));

  const redlab::test::CliResult info = run("session info " + q(file));
  ASSERT_EQ(info.exit_code, 0) << info.out << info.err;
  std::printf("%s", info.out.c_str());
  EXPECT_EQ(number_after(info.out, "sets:"), static_cast<long long>(n.sets));
  EXPECT_EQ(number_after(info.out, "events:"), static_cast<long long>(n.events));
  EXPECT_EQ(number_after(info.out, "table states:"), static_cast<long long>(n.table_states));
  EXPECT_EQ(number_after(info.out, "link stats:"), static_cast<long long>(n.link_stats));
  expect_has(info.out, "contiguous");
  expect_has(info.out, "integrity: ok");
  expect_has(info.out, "lab: Lab 2: noise  group: 3  operator: Ana P");
  expect_has(info.out, "rig: simulated rig (seed 1)");
  expect_has(info.out, "200 Hz configured");
  expect_has(info.out, "nominal datasheet conversion");
  expect_has(info.out, "(stopped)");
  EXPECT_GE(n.table_states, 20U) << "the table is polled every 50 ms";
  EXPECT_GE(n.link_stats, 2U);
  EXPECT_NE(reader.metadata().command_line.find("--out"), std::string::npos);
}

TEST(RecordCli, SessionListGivesOneLineASessionAndAReasonForAFileThatIsNotOne) {
  const fs::path dir = fresh_dir("record_cli_list");
  const redlab::test::CliResult a =
      run("record --seconds 0.5 --group 3 --lab 'Lab 2: noise' --operator 'Ana P' --out " + q(dir / "group3.sqlite"));
  ASSERT_EQ(a.exit_code, 0) << a.out << a.err;
  const redlab::test::CliResult b = run("record --seconds 0.5 --seed 4 --group 4 --out " + q(dir / "group4.sqlite"));
  ASSERT_EQ(b.exit_code, 0) << b.out << b.err;
  std::ofstream(dir / "readme.txt") << "hand in group<N>.sqlite\n";
  const redlab::test::CliResult list = run("session list " + q(dir));
  ASSERT_EQ(list.exit_code, 0) << list.out << list.err;
  std::printf("%s", list.out.c_str());
  std::istringstream lines(list.out);
  std::vector<std::string> l;
  for (std::string line; std::getline(lines, line);) l.push_back(line);
  ASSERT_EQ(l.size(), 4U) << list.out;
  EXPECT_EQ(l[0].rfind("group3.sqlite  lab Lab 2: noise  group 3  operator Ana P  start ", 0), 0U) << l[0];
  expect_has(l[0], "integrity ok");
  expect_has(l[0], "closed");
  EXPECT_EQ(l[1].rfind("group4.sqlite  lab -  group 4", 0), 0U) << l[1];
  std::smatch m;
  ASSERT_TRUE(std::regex_search(l[1], m, std::regex("(\\d+) sets")));
  EXPECT_EQ(std::stoull(m[1].str()), redlab::rig::SessionFileReader(dir / "group4.sqlite").counts().sets);
  EXPECT_EQ(l[2].rfind("readme.txt  not a session: ", 0), 0U) << l[2];
  expect_has(l[2], "not an SQLite database");
  EXPECT_EQ(l[3], "2 session files, 1 other file in " + dir.string());

  const redlab::test::CliResult missing = run("session list " + q(dir / "nowhere"));
  EXPECT_EQ(missing.exit_code, 2);
  expect_has(missing.err, "no such folder");
}

TEST(RecordCli, AnExistingRecordingIsNeverOverwrittenWithoutForce) {
  const fs::path dir = fresh_dir("record_cli_force");
  const fs::path file = dir / "group4.sqlite";
  const redlab::test::CliResult first = run("record --seconds 0.5 --group 4 --out " + q(file));
  ASSERT_EQ(first.exit_code, 0) << first.out << first.err;
  const std::uintmax_t size = fs::file_size(file);
  const auto written = fs::last_write_time(file);
  const std::uint64_t sets = redlab::rig::SessionFileReader(file).counts().sets;
  const redlab::test::CliResult again = run("record --seconds 1 --out " + q(file));
  EXPECT_EQ(again.exit_code, 2) << again.out << again.err;
  expect_has(again.err, "redlab record: " + file.string() + " already exists");
  expect_has(again.err, "--force");
  EXPECT_EQ(again.out, "") << "refused before anything started";
  EXPECT_EQ(fs::file_size(file), size);
  EXPECT_EQ(fs::last_write_time(file), written);
  EXPECT_EQ(redlab::rig::SessionFileReader(file).counts().sets, sets);

  const fs::path copy = dir / "copy" / "g.sqlite";
  fs::create_directories(copy.parent_path());
  fs::copy_file(file, copy);
  const redlab::test::CliResult forced = run("record --seconds 0.5 --rate 50 --force --out " + q(copy));
  ASSERT_EQ(forced.exit_code, 0) << forced.out << forced.err;
  EXPECT_EQ(redlab::rig::SessionFileReader(copy).metadata().group, "") << "the new recording replaced it";
}

TEST(RecordCli, SessionInfoRefusesAFileThatIsNotASessionNamingIt) {
  const fs::path dir = fresh_dir("record_cli_junk");
  const fs::path junk = dir / "photo.jpg";
  std::ofstream(junk) << "\xff\xd8\xff\xe0 not really a photo";
  const redlab::test::CliResult info = run("session info " + q(junk));
  EXPECT_EQ(info.exit_code, 2);
  expect_has(info.err, "redlab session info: " + junk.string() + " is not a RedLab session file");
  const redlab::test::CliResult none = run("session info " + q(dir / "none.sqlite"));
  EXPECT_EQ(none.exit_code, 2);
  expect_has(none.err, "no such file");
}

TEST(RecordCli, RunRecordsItsSessionWithTheNotesAndNeverOverwrites) {
  // `redlab run --record`: the dashboard's session recorded as `record` records it, with a note
  // from --at in the event log at its time and the isolation of the fault the run injected.
  const fs::path dir = fresh_dir("record_cli_run");
  const fs::path file = dir / "run.sqlite";
  const redlab::test::CliResult r =
      run("run --no-dashboard --duration 2.5 --group 4 --record " + q(file) +
          " --at '1:note the table is level' --at '1.5:fault 2 bias-step 1'");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "recording to " + file.string());
  expect_has(r.out, "dropped by the recorder 0 ");
  const redlab::rig::SessionFileReader reader(file);
  EXPECT_EQ(reader.metadata().group, "4");
  // 100 Hz for 2.5 s: every set the run processed (its summary's "processed N").
  const long long processed = number_after(r.out, "processed ");
  EXPECT_GT(processed, 200);
  EXPECT_EQ(static_cast<long long>(reader.counts().sets), processed);
  bool note = false;
  bool isolation = false;
  for (const redlab::rig::RecordedEvent& e : reader.events()) {
    if (e.kind == redlab::rig::RecordedEventKind::kNote && e.text == "the table is level") {
      note = true;
      EXPECT_NEAR(e.t_s, 1.0, 0.3);
    }
    if (e.fdi && e.fdi->kind == redlab::rig::FdiEvent::Kind::kIsolated) isolation = true;
  }
  EXPECT_TRUE(note);
  EXPECT_TRUE(isolation);
  // The file is kept: a second run into it is refused before anything starts.
  const auto bytes = fs::file_size(file);
  const redlab::test::CliResult again = run("run --no-dashboard --duration 1 --record " + q(file));
  EXPECT_EQ(again.exit_code, 2);
  expect_has(again.err, file.string());
  EXPECT_EQ(fs::file_size(file), bytes);
  // A note needs a recording to go into.
  const redlab::test::CliResult no_file = run("run --no-dashboard --duration 1 --at '0.5:note hello'");
  EXPECT_EQ(no_file.exit_code, 2);
  expect_has(no_file.err, "give --record FILE");
  fs::remove_all(dir);
}

}  // namespace
