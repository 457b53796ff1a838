// `redlab report FILE --out DIR` as a user runs it, on synthetic table programs
// (tests/support/synthetic_positions.hpp):
//   - a session of three positions: report.md with its sections, positions.csv with one row per
//     position and estimator, fdi_events.csv, link_losses.csv, link_stats.csv and trace.csv with
//     their headers, and the plots as PNG files (signature, size);
//   - an --out directory that is not empty is refused without --force (exit 2, naming it), and
//     written into with it;
//   - a session never at rest: the report is still written, saying there is no truth;
//   - FILE missing or not a session: exit 2 and the reason.
#include <gtest/gtest.h>

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "redlab/estimators/types.hpp"
#include "redlab/rig/session_report.hpp"
#include "redlab_cli.hpp"
#include "synthetic_positions.hpp"

namespace {

namespace fs = std::filesystem;
namespace test = redlab::test;

test::CliResult run(const std::string& args) { return test::run_cli(REDLAB_BINARY, args); }

using redlab::test::fresh_dir;

using redlab::test::q;

std::string slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<std::string> lines_of(const fs::path& p) {
  std::vector<std::string> out;
  std::ifstream in(p);
  for (std::string line; std::getline(in, line);) out.push_back(line);
  return out;
}

using redlab::test::expect_has;

/// Three attitudes of 1.5 s at 250 Hz.
test::SyntheticProgram three_positions() {
  test::SyntheticProgram p;
  p.rate_Hz = 250.0;
  for (const double roll_deg : {0.0, 40.0, -40.0}) {
    p.holds.push_back({redlab::rig::TableAngles{roll_deg * redlab::kDegToRad, 0.0}, 1.5});
  }
  return p;
}

const fs::path& session_file() {
  static const fs::path f = [] {
    const fs::path file = fresh_dir("report_cli_session") / "group7.sqlite";
    test::write_synthetic_program(file, three_positions());
    return file;
  }();
  return f;
}

/// The PNG signature and a non-empty image after it.
void expect_png(const fs::path& p) {
  ASSERT_TRUE(fs::exists(p)) << p;
  const std::string bytes = slurp(p);
  ASSERT_GT(bytes.size(), 8U) << p;
  EXPECT_EQ(bytes.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8)) << p;
  EXPECT_GT(fs::file_size(p), 1000U) << p;  // a 960×600 plot compresses to tens of kB, never to a header
}

TEST(ReportCli, WritesTheReportTheTablesAndThePlots) {
  const fs::path out = fresh_dir("report_cli_out") / "report";
  const test::CliResult r = run("report " + q(session_file()) + " --out " + q(out));
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "3 table positions");

  const std::string md = slurp(out / "report.md");
  for (const char* part : {"# Session report: group7.sqlite", "## Session", "| lab | Lab 3: estimators |",
                           "| group | 7 |", "| seed | 1 |", "| calibration | nominal datasheet conversion",
                           "## Table positions", "## Bias and variance against the truth", "### Position 3",
                           "| least squares (5) |", "## Fault detection", "## Link", "## Plots",
                           "![Parity statistic", "reproduces the live session's 0 FDI event(s) exactly"}) {
    expect_has(md, part);
  }

  // positions.csv: its header, and one row per position and estimator.
  const std::vector<std::string> positions = lines_of(out / "positions.csv");
  ASSERT_FALSE(positions.empty());
  expect_has(positions[0], "position,start_s,end_s,roll_deg,pitch_deg,commanded_roll_deg");
  expect_has(positions[0], "bias_x_mps2,bias_x_se_mps2,variance_x_m2ps4,variance_x_se_m2ps4");
  EXPECT_EQ(positions.size(), 1U + 3U * redlab::estimators::kBankEstimatorCount);
  expect_has(positions[1], "1,");
  expect_has(positions[1], ",no-redundancy,");
  expect_has(positions.back(), ",neural-net,");

  // No fault in the synthetic data: the FDI table has its header and no event.
  const std::vector<std::string> fdi = lines_of(out / "fdi_events.csv");
  ASSERT_EQ(fdi.size(), 1U);
  EXPECT_EQ(fdi[0], "t_s,kind,sensor,samples_in_alarm,statistic,threshold,glr_best,glr_second,working_channels");
  const std::vector<std::string> losses = lines_of(out / "link_losses.csv");
  ASSERT_EQ(losses.size(), 1U);  // the synthetic file has no link statistics: no loss
  expect_has(losses[0], "from_s,to_s,frames,crc_errors,");
  const std::vector<std::string> stats = lines_of(out / "link_stats.csv");
  ASSERT_EQ(stats.size(), 1U);
  expect_has(stats[0], "t_s,frames,");
  const std::vector<std::string> trace = lines_of(out / "trace.csv");
  ASSERT_GT(trace.size(), 100U);
  EXPECT_LE(trace.size(), 1U + redlab::rig::kReportPlotBins);
  expect_has(trace[0], "t_s,sets,truth_x_mps2,truth_y_mps2,truth_z_mps2,no-redundancy_x_mps2");

  for (const char* png : {"estimates-x.png", "estimates-y.png", "estimates-z.png", "error.png", "parity.png"}) {
    expect_png(out / png);
  }
  // Nothing left under a temporary name.
  for (const fs::directory_entry& e : fs::directory_iterator(out)) {
    EXPECT_EQ(e.path().string().find(".tmp"), std::string::npos) << e.path();
  }
}

TEST(ReportCli, ANonEmptyOutDirectoryIsRefusedWithoutForce) {
  const fs::path out = fresh_dir("report_cli_full");
  { std::ofstream(out / "notes.txt") << "the students' notes\n"; }
  const test::CliResult refused = run("report " + q(session_file()) + " --out " + q(out));
  EXPECT_EQ(refused.exit_code, 2) << refused.out << refused.err;
  expect_has(refused.err, "redlab report: --out " + out.string() + ": the directory exists and is not empty");
  EXPECT_FALSE(fs::exists(out / "report.md"));

  const test::CliResult forced = run("report " + q(session_file()) + " --out " + q(out) + " --force");
  EXPECT_EQ(forced.exit_code, 0) << forced.out << forced.err;
  EXPECT_TRUE(fs::exists(out / "report.md"));
  EXPECT_TRUE(fs::exists(out / "notes.txt"));  // --force replaces the report's files only
}

TEST(ReportCli, ASessionNeverAtRestIsReportedWithoutTruth) {
  test::SyntheticProgram p = three_positions();
  p.never_at_rest = true;
  const fs::path dir = fresh_dir("report_cli_moving");
  test::write_synthetic_program(dir / "moving.sqlite", p);
  const test::CliResult r = run("report " + q(dir / "moving.sqlite") + " --out " + q(dir / "report"));
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "there is no truth to compare against");
  expect_has(slurp(dir / "report" / "report.md"), "There is no truth to compare against");
  EXPECT_EQ(lines_of(dir / "report" / "positions.csv").size(), 1U);  // the header alone
  expect_png(dir / "report" / "estimates-x.png");
  EXPECT_FALSE(fs::exists(dir / "report" / "error.png"));  // no error without a truth
}

TEST(ReportCli, AMissingFileOrOneThatIsNotASessionIsAUsageError) {
  const fs::path dir = fresh_dir("report_cli_bad");
  const test::CliResult missing = run("report " + q(dir / "nothing.sqlite") + " --out " + q(dir / "a"));
  EXPECT_EQ(missing.exit_code, 2) << missing.out << missing.err;
  expect_has(missing.err, "redlab report: ");
  expect_has(missing.err, "nothing.sqlite");
  { std::ofstream(dir / "text.sqlite") << "not a database\n"; }
  const test::CliResult text = run("report " + q(dir / "text.sqlite") + " --out " + q(dir / "b"));
  EXPECT_EQ(text.exit_code, 2) << text.out << text.err;
  expect_has(text.err, "text.sqlite");
  EXPECT_FALSE(fs::exists(dir / "b" / "report.md"));
}

}  // namespace
