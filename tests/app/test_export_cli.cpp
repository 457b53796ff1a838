// `redlab export` as a user runs it, on a recording `redlab record` made of the simulated rig (its
// child process):
//   - --csv DIR and --mat OUT.mat at once: the files' rows are the counts `redlab session info`
//     prints, their headers carry the units, the counts are the file's to the digit (read back
//     with rig::SessionFileReader), the .mat file read back with matio holds the same sets, and
//     SciPy's loadmat reads it too (checked against Python's sqlite3; skipped without SciPy);
//   - refusals with their exit statuses: no --csv or --mat, FILE missing, not a session or
//     damaged (2, the SessionFileError's message), a folder that is not empty (2, naming it, then
//     --force), a folder that cannot be created (1, naming it), a file-size limit mid-write (1,
//     no partial file left);
//   - a file written before the `duplicates` link counter existed: `session info` says so and
//     the export leaves its column empty.
#include <gtest/gtest.h>

#include <matio.h>
#include <sqlite3.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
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

/// The number after `label`, e.g. "sets: 412 (seq …" → 412; −1 when absent.
long long number_after(const std::string& text, const std::string& label) {
  std::smatch m;
  if (!std::regex_search(text, m, std::regex(label + "\\s*(\\d+)"))) return -1;
  return std::stoll(m[1].str());
}

/// The lines of a CSV file whose fields hold no line break (the sample and link tables).
std::vector<std::vector<std::string>> simple_csv(const fs::path& p) {
  std::ifstream in(p);
  std::vector<std::vector<std::string>> rows;
  std::string line;
  while (std::getline(in, line)) {
    std::vector<std::string> row;
    std::stringstream ss(line);
    std::string field;
    while (std::getline(ss, field, ',')) row.push_back(field);
    if (!line.empty() && line.back() == ',') row.emplace_back();
    rows.push_back(row);
  }
  return rows;
}

/// Session time of `ns` nanoseconds as the export writes it: seconds with 9 decimals, exactly.
std::string seconds_text(std::int64_t ns) {
  const bool negative = ns < 0;
  const auto a = static_cast<unsigned long long>(negative ? -ns : ns);
  char buf[48];
  std::snprintf(buf, sizeof buf, "%s%llu.%09llu", negative ? "-" : "", a / 1'000'000'000ULL, a % 1'000'000'000ULL);
  return buf;
}

std::size_t column(const std::vector<std::vector<std::string>>& rows, const std::string& name) {
  for (std::size_t i = 0; i < rows.at(0).size(); ++i) {
    if (rows[0][i] == name) return i;
  }
  ADD_FAILURE() << "no column " << name;
  return 0;
}

/// One recording for the whole file: 1 s of the simulated rig at 200 Hz.
const fs::path& recording() {
  static const fs::path file = [] {
    const fs::path dir = fresh_dir("export_cli");
    const fs::path f = dir / "group4.sqlite";
    const redlab::test::CliResult rec = run("record --seconds 1 --rate 200 --group 4 --out " + q(f));
    EXPECT_EQ(rec.exit_code, 0) << rec.out << rec.err;
    return f;
  }();
  return file;
}

TEST(ExportCli, CsvAndMatHoldEveryRowSessionInfoCountsWithItsExactCounts) {
  const fs::path& file = recording();
  ASSERT_TRUE(fs::exists(file));
  const fs::path dir = fresh_dir("export_cli_both");
  const redlab::test::CliResult info = run("session info " + q(file));
  ASSERT_EQ(info.exit_code, 0) << info.out << info.err;
  const long long sets = number_after(info.out, "sets:");
  const long long events = number_after(info.out, "events:");
  const long long states = number_after(info.out, "table states:");
  const long long links = number_after(info.out, "link stats:");
  ASSERT_GT(sets, 100) << info.out;

  const redlab::test::CliResult r =
      run("export " + q(file) + " --csv " + q(dir / "csv") + " --mat " + q(dir / "group4.mat"));
  std::printf("%s", r.out.c_str());
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_EQ(r.err, "");
  expect_has(r.out, "wrote 10 CSV files into " + (dir / "csv").string());
  expect_has(r.out, "wrote " + (dir / "group4.mat").string() + " (");
  expect_has(r.out, "MAT level 5, compressed");

  const auto samples = simple_csv(dir / "csv" / "samples.csv");
  const auto mps2 = simple_csv(dir / "csv" / "samples_mps2.csv");
  const auto links_csv = simple_csv(dir / "csv" / "link_stats.csv");
  const auto states_csv = simple_csv(dir / "csv" / "table_states.csv");
  EXPECT_EQ(static_cast<long long>(samples.size()) - 1, sets) << "one row per set, as session info counts them";
  EXPECT_EQ(static_cast<long long>(mps2.size()) - 1, sets);
  EXPECT_EQ(static_cast<long long>(links_csv.size()) - 1, links);
  EXPECT_EQ(static_cast<long long>(states_csv.size()) - 1, states);
  std::string header;
  for (const std::string& h : samples.at(0)) header += (header.empty() ? "" : ",") + h;
  EXPECT_EQ(header, "set,utc,t_s,seq,device_time_us,host_time_ns,status,temperature_cC,temperature_degC,c0_counts,"
                    "c1_counts,c2_counts,c3_counts,c4_counts,c5_counts,c6_counts,c7_counts");
  EXPECT_EQ(mps2.at(0).at(3), "c0_mps2");
  EXPECT_EQ(states_csv.at(0).at(column(states_csv, "actual_roll_deg")), "actual_roll_deg");

  // The counts and stamps as the file holds them, to the digit.
  const redlab::rig::SessionFileReader reader(file);
  std::vector<redlab::daq::RawSample> x;
  reader.read_sets(0, static_cast<std::size_t>(sets), x);
  ASSERT_EQ(static_cast<long long>(x.size()), sets);
  const std::int64_t zero = reader.metadata().session_clock_zero_ns;
  for (std::size_t i = 0; i < x.size(); ++i) {
    const std::vector<std::string>& row = samples[i + 1];
    ASSERT_EQ(row.size(), samples[0].size()) << i;
    EXPECT_EQ(row[column(samples, "seq")], std::to_string(x[i].seq));
    EXPECT_EQ(row[column(samples, "host_time_ns")], std::to_string(x[i].host_time_ns));
    const std::int64_t t_ns = x[i].host_time_ns - zero;
    EXPECT_EQ(row[column(samples, "t_s")], seconds_text(t_ns)) << i;
    for (int c = 0; c < 8; ++c) {
      EXPECT_EQ(row[column(samples, "c" + std::to_string(c) + "_counts")],
                std::to_string(x[i].counts[static_cast<std::size_t>(c)]));
    }
  }
  EXPECT_EQ(samples[1][column(samples, "utc")].substr(0, 2), "20") << "an ISO 8601 time";
  EXPECT_EQ(samples[1][column(samples, "utc")].back(), 'Z');

  // The .mat file: the same sets, read back with matio.
  mat_t* mat = Mat_Open((dir / "group4.mat").c_str(), MAT_ACC_RDONLY);
  ASSERT_NE(mat, nullptr);
  matvar_t* s = Mat_VarRead(mat, "samples");
  ASSERT_NE(s, nullptr);
  matvar_t* c5 = Mat_VarGetStructFieldByName(s, "c5_counts", 0);
  ASSERT_NE(c5, nullptr);
  ASSERT_EQ(static_cast<long long>(c5->dims[0]), sets);
  const auto* d = static_cast<const double*>(c5->data);
  for (std::size_t i = 0; i < x.size(); ++i) EXPECT_EQ(d[i], static_cast<double>(x[i].counts[5])) << i;
  Mat_VarFree(s);
  matvar_t* ev = Mat_VarRead(mat, "events");
  ASSERT_NE(ev, nullptr);
  matvar_t* text = Mat_VarGetStructFieldByName(ev, "text", 0);
  ASSERT_NE(text, nullptr);
  EXPECT_EQ(static_cast<long long>(text->dims[0]), events);
  Mat_VarFree(ev);
  Mat_Close(mat);
}

/// A Python with SciPy ("python3" on the PATH, else Debian's own), or "" when there is none.
std::string python_with_scipy() {
  for (const std::string py : {"python3", "/usr/bin/python3"}) {
    if (std::system((py + " -c 'import scipy.io' >/dev/null 2>&1").c_str()) == 0) return py;
  }
  return {};
}

TEST(ExportCli, SciPysLoadmatReadsTheMatFileWithTheSessionsValues) {
  const std::string py = python_with_scipy();
  if (py.empty()) GTEST_SKIP() << "no python3 with SciPy (Debian: python3-scipy)";
  const fs::path& file = recording();
  const fs::path dir = fresh_dir("export_cli_scipy");
  const fs::path mat = dir / "group4.mat";
  ASSERT_EQ(run("export " + q(file) + " --mat " + q(mat)).exit_code, 0);
  // Another reader than matio: SciPy's loadmat against Python's sqlite3 on the session file itself.
  const fs::path script = dir / "check.py";
  std::ofstream(script) << R"(import sqlite3, sys
import scipy.io
# char is UTF-16, as MATLAB keeps it; SciPy decodes it with the system codec unless told
m = scipy.io.loadmat(sys.argv[1], squeeze_me=True, struct_as_record=False, uint16_codec="utf-16")
con = sqlite3.connect("file:" + sys.argv[2] + "?mode=ro", uri=True)
meta = dict(con.execute("SELECT key, value FROM metadata"))
zero = meta["session_clock_zero_ns"]
rows = con.execute("SELECT host_time_ns, c0, c7 FROM samples ORDER BY id").fetchall()
s = m["samples"]
assert len(s.c0_counts) == len(rows), (len(s.c0_counts), len(rows))
assert all(int(a) == r[1] for a, r in zip(s.c0_counts, rows))
assert all(int(a) == r[2] for a, r in zip(s.c7_counts, rows))
assert all(int(a) == r[0] for a, r in zip(s.host_time_ns, rows))
assert all(a == (r[0] - zero) / 1e9 for a, r in zip(s.t_s, rows))
text = [t for (t,) in con.execute("SELECT text FROM events ORDER BY id")]
assert list(m["events"].text) == text
assert m["metadata"].group == meta["group"] and int(m["metadata"].channels) == meta["channels"]
print("loadmat ok", len(rows))
)";
  const redlab::test::CliResult r = redlab::test::run_cli(py, q(script) + " " + q(mat) + " " + q(file));
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "loadmat ok");
}

TEST(ExportCli, WithoutCsvOrMatAndForAFileThatIsNotAReadableSessionItExits2) {
  const fs::path dir = fresh_dir("export_cli_refused");
  redlab::test::CliResult r = run("export " + q(recording()));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "redlab export: nothing to write: give --csv DIR, --mat OUT.mat, or both");

  r = run("export " + q(dir / "nothing.sqlite") + " --csv " + q(dir / "csv"));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, (dir / "nothing.sqlite").string() + ": no such file");

  const fs::path text = dir / "notes.txt";
  std::ofstream(text) << "group 4 notes\n";
  r = run("export " + q(text) + " --csv " + q(dir / "csv"));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "is not a RedLab session file: it is not an SQLite database");

  // Damaged: pages in the middle (the sample sets' tree) overwritten; the folder is not left behind.
  const fs::path damaged = dir / "damaged.sqlite";
  fs::copy_file(recording(), damaged);
  {
    std::fstream f(damaged, std::ios::in | std::ios::out | std::ios::binary);
    const auto size = static_cast<std::streamoff>(fs::file_size(damaged));
    f.seekp(size / 2);
    const std::string junk(16384, '\xA5');
    f.write(junk.data(), static_cast<std::streamsize>(std::min<std::streamoff>(16384, size / 2 - 1)));
  }
  r = run("export " + q(damaged) + " --csv " + q(dir / "damaged-csv"));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "damaged");
  EXPECT_EQ(r.err.find('\n'), r.err.size() - 1) << "one message line: " << r.err;
  EXPECT_FALSE(fs::exists(dir / "damaged-csv")) << "no half export";
  EXPECT_FALSE(fs::exists(dir / "csv"));
}

TEST(ExportCli, AFolderThatIsNotEmptyExits2NamingItAndForceReplacesTheEarlierExport) {
  const fs::path dir = fresh_dir("export_cli_force");
  const fs::path out = dir / "csv";
  ASSERT_EQ(run("export " + q(recording()) + " --csv " + q(out)).exit_code, 0);
  redlab::test::CliResult r = run("export " + q(recording()) + " --csv " + q(out));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, "redlab export: " + out.string() + " is not empty");
  r = run("export " + q(recording()) + " --csv " + q(out) + " --force");
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
  r = run("export " + q(recording()) + " --mat " + q(dir / "a.mat"));
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
  r = run("export " + q(recording()) + " --mat " + q(dir / "a.mat"));
  EXPECT_EQ(r.exit_code, 2) << r.out << r.err;
  expect_has(r.err, (dir / "a.mat").string() + " already exists");
}

TEST(ExportCli, AFolderThatCannotBeCreatedOrAFileSizeLimitExits1AndLeavesNoPartialFile) {
  const fs::path dir = fresh_dir("export_cli_full");
  const fs::path blocker = dir / "a-file";
  std::ofstream(blocker) << "x\n";
  redlab::test::CliResult r = run("export " + q(recording()) + " --csv " + q(blocker / "csv"));
  EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
  expect_has(r.err, "cannot create the folder " + (blocker / "csv").string());

  // ulimit -f 16: 8 KiB (dash counts 512-byte blocks) or 16 KiB; samples.csv is ~25 kB.
  const std::string cmd = "-c \"ulimit -f 16; exec '" + std::string(REDLAB_BINARY) + "' export '" +
                          recording().string() + "' --csv '" + (dir / "csv").string() + "'\"";
  r = redlab::test::run_cli("/bin/sh", cmd);
  EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
  expect_has(r.err, "redlab export: disk full writing " + (dir / "csv").string());
  expect_has(r.err, "the partial files were removed");
  EXPECT_FALSE(fs::exists(dir / "csv")) << "the folder it created goes with its files";
  for (const fs::directory_entry& e : fs::directory_iterator(dir)) {
    EXPECT_EQ(e.path().filename().string().find("exporting"), std::string::npos) << e.path();
  }
}

TEST(ExportCli, AFileWrittenBeforeTheDuplicatesCounterIsReadAndSaysSo) {
  const fs::path dir = fresh_dir("export_cli_old");
  const fs::path old = dir / "old.sqlite";
  fs::copy_file(recording(), old);
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(old.c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "ALTER TABLE link_stats DROP COLUMN duplicates", nullptr, nullptr, nullptr), SQLITE_OK);
  sqlite3_close(db);
  redlab::test::CliResult r = run("session info " + q(old));
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "note: written before the link counter 'duplicates' existed: absent, read as 0");
  r = run("export " + q(old) + " --csv " + q(dir / "csv"));
  EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "note: the file was written before the link counter 'duplicates' existed");
  const auto links = simple_csv(dir / "csv" / "link_stats.csv");
  ASSERT_GE(links.size(), 2U);
  EXPECT_EQ(links[1].at(column(links, "duplicates")), "");
  EXPECT_NE(links[1].at(column(links, "frames")), "");
}

}  // namespace
