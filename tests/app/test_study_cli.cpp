// `redlab study` as a user runs it: --list, a built-in study with few runs into a directory, and
// what the report, the tables and the plots hold; bad arguments and files are refused by name.
#include <gtest/gtest.h>

#include "redlab_cli.hpp"
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;

std::string read_file(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

using RunResult = redlab::test::CliResult;

RunResult run(const std::string& args) { return redlab::test::run_cli(REDLAB_BINARY, args); }

std::vector<std::string> lines(const std::string& text) {
  std::vector<std::string> out;
  std::istringstream s(text);
  for (std::string l; std::getline(s, l);) out.push_back(l);
  return out;
}

TEST(StudyCli, ListNamesEveryBuiltInStudyOneALine) {
  const RunResult r = run("study --list");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const auto ls = lines(r.out);
  ASSERT_EQ(ls.size(), 8U) << r.out;
  const char* names[] = {"ml-vs-ls", "kalman-d",       "kalman-lag",     "nn-bias",
                         "r-norm",   "kalman-d-range", "ml-correlation", "kalman-r-lag"};
  for (std::size_t i = 0; i < 8; ++i) {
    EXPECT_EQ(ls[i].rfind(names[i], 0), 0U) << ls[i];
    EXPECT_GT(ls[i].size(), std::string(names[i]).size() + 10) << "no title on: " << ls[i];
  }
}

TEST(StudyCli, ABuiltInStudyWritesTheReportTablesAndPlots) {
  const fs::path out = fs::path(testing::TempDir()) / "study_cli_ml";
  fs::remove_all(out);
  const RunResult r = run("study ml-vs-ls --runs 3 --out '" + out.string() + "'");
  // One run has no spread across runs: refused, as a bad value of --runs.
  const RunResult one = run("study ml-vs-ls --runs 1 --out '" + out.string() + "'");
  EXPECT_EQ(one.exit_code, 2);
  // The message blames the flag and says why, not the study ("study ml-vs-ls: runs = 1").
  EXPECT_EQ(one.err.rfind("redlab study: --runs 1: give at least 2. The variances, biases and their standard errors "
                          "are taken across the runs of a point, and one run has no spread",
                          0),
            0U)
      << one.err;
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_NE(r.out.find("wrote " + (out / "report.md").string()), std::string::npos) << r.out;

  const std::string md = read_file(out / "report.md");
  EXPECT_NE(md.find("# Maximum likelihood against least squares"), std::string::npos);
  // Under the title: the version and the study's seed (ml-vs-ls.toml: seed = 11), as the labs'
  // report template asks.
  const std::vector<std::string> md_lines = lines(md);
  ASSERT_GE(md_lines.size(), 3U);
  const std::vector<std::string> version = lines(run("--version").out);  // "redlab 0.1.0"
  ASSERT_EQ(version.size(), 1U);
  EXPECT_EQ(md_lines[2], version[0] + ", seed 11") << md;
  EXPECT_NE(md.find("## Where the method was right"), std::string::npos);
  EXPECT_NE(md.find("LS matches ML only for equal, uncorrelated channel noise."), std::string::npos);
  EXPECT_NE(md.find("![Error variance"), std::string::npos);
  EXPECT_NE(md.find("redlab study ml-vs-ls --out"), std::string::npos) << "no reproduction line";

  // 7 spreads × 6 estimators, plus the header; × 3 axes in axes.csv.
  const auto summary = lines(read_file(out / "summary.csv"));
  ASSERT_EQ(summary.size(), 1U + 7 * 6);
  EXPECT_EQ(summary[0].rfind("point,x,label,estimator,mean_variance_m2ps4", 0), 0U);
  EXPECT_EQ(summary[2].rfind("0,1,1,least-squares,", 0), 0U) << summary[2];
  EXPECT_EQ(lines(read_file(out / "axes.csv")).size(), 1U + 7 * 6 * 3);

  for (const char* png : {"variance.png", "variance-ratio.png", "systematic.png"}) {
    const std::string bytes = read_file(out / png);
    ASSERT_GT(bytes.size(), 1000U) << png;
    EXPECT_EQ(bytes.substr(1, 3), "PNG") << png;
  }
  EXPECT_FALSE(fs::exists(out / "gain.png")) << "no harmonic input, no gain plot";
  for (const auto& entry : fs::directory_iterator(out)) {
    EXPECT_NE(entry.path().extension(), ".tmp") << "a temporary file was left: " << entry.path();
  }
}

TEST(StudyCli, AStepAndAHarmonicInputGiveStepTimesAndTheKalmanFiltersClosedForm) {
  const fs::path out = fs::path(testing::TempDir()) / "study_cli_rlag";
  fs::remove_all(out);
  const RunResult r = run("study kalman-r-lag --runs 3 --out '" + out.string() + "'");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  // 5 norms × 6 estimators, one step each.
  const auto steps = lines(read_file(out / "steps.csv"));
  ASSERT_EQ(steps.size(), 1U + 5 * 6);
  EXPECT_EQ(steps[0], "point,x,label,estimator,axis,t_step_s,step_mps2,response_time_s,response_time_se_s");
  EXPECT_EQ(steps[2].rfind("0,1e-06,1e-06,least-squares,y,5,1,0,", 0), 0U) << steps[2];
  // 5 norms × 3 axes; the harmonic is on x, the step on y.
  const auto theory = lines(read_file(out / "kalman-theory.csv"));
  ASSERT_EQ(theory.size(), 1U + 5 * 3);
  EXPECT_EQ(theory[1].rfind("0,1e-06,1e-06,x,", 0), 0U) << theory[1];
  EXPECT_EQ(theory[1].back(), ',') << "no step on x: " << theory[1];
  EXPECT_NE(lines(read_file(out / "harmonics.csv"))[0].find(",gain_se,lag_se_s"), std::string::npos);
  const std::string md = read_file(out / "report.md");
  EXPECT_NE(md.find("### The Kalman filter against its closed-form steady state"), std::string::npos);
  EXPECT_NE(md.find("### Response to the step input"), std::string::npos);
  EXPECT_NE(md.find("The Kalman filter's inertia grows with large R."), std::string::npos);
  for (const char* png : {"step-response.png", "kalman-theory.png", "lag.png"}) {
    EXPECT_EQ(read_file(out / png).substr(1, 3), "PNG") << png;
  }
}

TEST(StudyCli, VariantsGetRowsOfTheirOwnAndTheKalmanVariantsAPlot) {
  const fs::path out = fs::path(testing::TempDir()) / "study_cli_drange";
  fs::remove_all(out);
  const RunResult r = run("study kalman-d-range --runs 2 --out '" + out.string() + "'");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  // 13 truths × (6 bank estimators + 4 fixed-D filters).
  const auto summary = lines(read_file(out / "summary.csv"));
  ASSERT_EQ(summary.size(), 1U + 13 * 10);
  EXPECT_NE(summary[0].find(",mse_m2ps4"), std::string::npos) << summary[0];
  EXPECT_EQ(summary[7].rfind("0,1e-08,1e-08,kalman(d=1e-06),", 0), 0U) << summary[7];
  EXPECT_EQ(summary[10].rfind("0,1e-08,1e-08,kalman(d=8e-04),", 0), 0U) << summary[10];
  const std::string md = read_file(out / "report.md");
  EXPECT_NE(md.find("| variants beside the bank | kalman(d=1e-06), kalman(d=1e-05)"), std::string::npos);
  EXPECT_NE(md.find("bound D's norm rather than chase its true value"), std::string::npos);
  for (const char* png : {"kalman-mse.png", "kalman-mse-ratio.png"}) {
    EXPECT_EQ(read_file(out / png).substr(1, 3), "PNG") << png;
  }
}

TEST(StudyCli, ABadVariantIsRefusedWithItsLineAndField) {
  const fs::path bad = fs::path(testing::TempDir()) / "bad-variant.toml";
  std::ofstream(bad) << "name = \"b\"\nblock = \"n4-octa\"\n[[variant]]\nestimator = \"kalman\"\nd = -1\n";
  RunResult r = run("study '" + bad.string() + "' --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find(bad.string() + ":5: variant[0].d: -1 must be > 0"), std::string::npos) << r.err;
  std::ofstream(bad) << "name = \"b\"\nblock = \"n4-octa\"\n[[variant]]\nestimator = \"max-likelihood\"\n";
  r = run("study '" + bad.string() + "' --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("variant[0].r: give r = \"diagonal\""), std::string::npos) << r.err;
  std::ofstream(bad) << "name = \"b\"\nblock = \"n4-octa\"\n[[variant]]\nestimator = \"max-likelihood\"\n"
                        "r = \"diagonal\"\nname = \"kalman\"\n";
  r = run("study '" + bad.string() + "' --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("variant[0] name = kalman is a bank estimator's"), std::string::npos) << r.err;
}

TEST(StudyCli, ThreadCountDoesNotChangeTheTables) {
  const fs::path a = fs::path(testing::TempDir()) / "study_cli_t1";
  const fs::path b = fs::path(testing::TempDir()) / "study_cli_t2";
  ASSERT_EQ(run("study kalman-d --runs 2 --threads 1 --out '" + a.string() + "'").exit_code, 0);
  ASSERT_EQ(run("study kalman-d --runs 2 --threads 2 --out '" + b.string() + "'").exit_code, 0);
  EXPECT_EQ(read_file(a / "summary.csv"), read_file(b / "summary.csv"));
  EXPECT_EQ(read_file(a / "axes.csv"), read_file(b / "axes.csv"));
}

TEST(StudyCli, BadArgumentsAndFilesAreRefusedByName) {
  RunResult r = run("study ml-vs-ls");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--out"), std::string::npos) << r.err;

  // A study that is neither built in nor a file, or a file that is malformed: usage (2), as
  // for every file named on the command line (app/docs/exit-codes.md).
  r = run("study no-such-study --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("the built-in studies are"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("kalman-lag"), std::string::npos) << r.err;

  const fs::path bad = fs::path(testing::TempDir()) / "bad-study.toml";
  std::ofstream(bad) << "name = \"b\"\nblock = \"n4-octa\"\n[noise]\nsigma = \"loud\"\n";
  r = run("study '" + bad.string() + "' --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find(bad.string() + ":4: noise.sigma: expected a number"), std::string::npos) << r.err;

  r = run("study ml-vs-ls --runs 0 --out /tmp/x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--runs 0"), std::string::npos) << r.err;

  // The output path is a file: nothing is written, and the message says what to do.
  const fs::path file = fs::path(testing::TempDir()) / "study-out-is-a-file";
  std::ofstream(file) << "x";
  r = run("study ml-vs-ls --runs 2 --out '" + file.string() + "'");
  EXPECT_EQ(r.exit_code, 1);  // a report that cannot be written is a failure, not a usage error
  EXPECT_EQ(r.err.rfind("redlab study: ", 0), 0U) << r.err;
  EXPECT_NE(r.err.find("give --out a directory"), std::string::npos) << r.err;
}

TEST(StudyCli, AnOutThatCannotBeWrittenIsRefusedBeforeTheRunsStart) {
  // 100 000 runs a point take hours: the command can only end within 20 s if it refuses --out
  // before the Monte Carlo runs (`timeout` ends it with 124 otherwise). As root, access(2)
  // says yes to /proc, so these need a real write: /proc takes no new file or directory.
  const fs::path file = fs::path(testing::TempDir()) / "study-out-is-a-file-early";
  std::ofstream(file) << "x";
  struct Case {
    std::string out;
    std::string says;
  };
  const Case cases[] = {
      {file.string(), "--out " + file.string() + ": is a file; give --out a directory"},
      {"/proc/redlab-study-out", "--out /proc/redlab-study-out: cannot create the directory ("},
      {"/proc", "--out /proc: cannot write a file in this directory; choose a directory you can write to"},
  };
  for (const Case& c : cases) {
    const RunResult r = redlab::test::run_cli(
        "timeout", std::string("20 '") + REDLAB_BINARY + "' study ml-vs-ls --runs 100000 --out '" + c.out + "'");
    EXPECT_EQ(r.exit_code, 1) << c.out << ": " << r.err;
    EXPECT_EQ(r.err.rfind("redlab study: " + c.says, 0), 0U) << r.err;
    EXPECT_NE(r.err.find("(nothing was computed)"), std::string::npos) << r.err;
    EXPECT_EQ(r.out.find("sample updates"), std::string::npos) << "the study ran first:\n" << r.out;
  }
}

}  // namespace
