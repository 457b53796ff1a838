// `redlab study --session FILE --out DIR` as a user runs it, on a synthetic table program of three
// positions (tests/support/synthetic_positions.hpp: block n4-octa, known truth, white Gaussian
// noise of the recorded R, quantised to counts):
//   - summary.csv, axes.csv and fdi.csv have exactly the headers of a simulated study's (read from
//     a run of the built-in study ml-vs-ls), one row per position and estimator (per axis for
//     axes.csv), and report.md has the simulated report's sections;
//   - least squares' variance per position and axis is within its standard-error tolerance of the
//     closed form G·R·Gᵀ of the recording's R and block, and the standard error itself is the size
//     the variance of that many Gaussian sets gives;
//   - --p-fa raises fdi.csv's alarm counts and leaves every variance as it was;
//   - FILE missing or not a session: exit 2 and the reason; --session with a study NAME or with
//     --runs: exit 2 naming both.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "redlab/estimators/estimator_bank.hpp"
#include "redlab/estimators/least_squares.hpp"
#include "redlab/estimators/types.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab_cli.hpp"
#include "synthetic_positions.hpp"

namespace {

namespace fs = std::filesystem;
namespace test = redlab::test;
using redlab::MatN3;
using redlab::MatNN;

constexpr std::size_t kPositions = 3;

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

/// The cells of a CSV line. The study's labels hold no quotes or commas ("roll 40.0° pitch 0.0°").
std::vector<std::string> cells_of(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream s(line);
  for (std::string cell; std::getline(s, cell, ',');) out.push_back(cell);
  if (!line.empty() && line.back() == ',') out.emplace_back();
  return out;
}

/// Column index of `name` in a header line.
std::size_t column(const std::string& header, const std::string& name) {
  const std::vector<std::string> h = cells_of(header);
  for (std::size_t i = 0; i < h.size(); ++i) {
    if (h[i] == name) return i;
  }
  ADD_FAILURE() << "no column " << name << " in " << header;
  return 0;
}

using redlab::test::expect_has;

/// The Markdown headings ("## …", "### …") of a report, in order.
std::vector<std::string> headings(const std::string& md) {
  std::vector<std::string> out;
  std::stringstream s(md);
  for (std::string line; std::getline(s, line);) {
    if (line.rfind("## ", 0) == 0 || line.rfind("### ", 0) == 0) out.push_back(line);
  }
  return out;
}

/// Three attitudes of 2 s at 500 Hz: about 1 000 sets a position, so that a variance's relative
/// standard error is about √(2/1000) = 4.5 %.
test::SyntheticProgram three_positions() {
  test::SyntheticProgram p;
  p.rate_Hz = 500.0;
  p.seed = 5;
  for (const double roll_deg : {0.0, 35.0, -30.0}) {
    p.holds.push_back({redlab::rig::TableAngles{roll_deg * redlab::kDegToRad, 10.0 * redlab::kDegToRad}, 2.0});
  }
  return p;
}

const fs::path& session_file() {
  static const fs::path f = [] {
    const fs::path file = fresh_dir("study_session_cli") / "group4.sqlite";
    test::write_synthetic_program(file, three_positions());
    return file;
  }();
  return f;
}

/// The session studied once, as recorded, for the tests that read it.
const fs::path& study_out() {
  static const fs::path out = [] {
    const fs::path d = fresh_dir("study_session_cli_out") / "study";
    const test::CliResult r = run("study --session " + q(session_file()) + " --out " + q(d));
    EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
    return d;
  }();
  return out;
}

/// A built-in study, for the headers and sections a simulated study writes (2 runs: well under a second).
const fs::path& simulated_out() {
  static const fs::path out = [] {
    const fs::path d = fresh_dir("study_session_cli_sim") / "ml-vs-ls";
    const test::CliResult r = run("study ml-vs-ls --runs 2 --threads 1 --out " + q(d));
    EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
    return d;
  }();
  return out;
}

TEST(StudySessionCli, WritesTheSimulatedStudysFilesAndColumnsOnePointPerPosition) {
  const fs::path& out = study_out();
  const fs::path& sim = simulated_out();
  const std::size_t estimators = redlab::estimators::kBankEstimatorCount;

  const std::vector<std::string> summary = lines_of(out / "summary.csv");
  const std::vector<std::string> sim_summary = lines_of(sim / "summary.csv");
  ASSERT_FALSE(summary.empty());
  ASSERT_FALSE(sim_summary.empty());
  EXPECT_EQ(summary[0], sim_summary[0]);
  EXPECT_EQ(summary.size(), 1U + kPositions * estimators);
  const std::vector<std::string> axes = lines_of(out / "axes.csv");
  const std::vector<std::string> sim_axes = lines_of(sim / "axes.csv");
  ASSERT_FALSE(axes.empty());
  ASSERT_FALSE(sim_axes.empty());
  EXPECT_EQ(axes[0], sim_axes[0]);
  EXPECT_EQ(axes.size(), 1U + kPositions * estimators * 3U);
  const std::vector<std::string> fdi = lines_of(out / "fdi.csv");
  const std::vector<std::string> sim_fdi = lines_of(sim / "fdi.csv");
  ASSERT_FALSE(fdi.empty());
  ASSERT_FALSE(sim_fdi.empty());
  EXPECT_EQ(fdi[0], sim_fdi[0]);
  EXPECT_EQ(fdi.size(), 1U + kPositions);

  // Every row of a point and estimator, in the study's order: point 0 … 2, the bank's six each.
  const std::size_t est = column(summary[0], "estimator");
  const std::size_t point = column(summary[0], "point");
  const std::size_t label = column(summary[0], "label");
  const std::size_t ratio = column(summary[0], "variance_ratio_to_ls");
  const std::size_t ratio_se = column(summary[0], "variance_ratio_se");
  for (std::size_t j = 0; j < kPositions; ++j) {
    for (std::size_t k = 0; k < estimators; ++k) {
      const std::vector<std::string> c = cells_of(summary[1 + j * estimators + k]);
      ASSERT_GT(c.size(), ratio_se);
      EXPECT_EQ(c[point], std::to_string(j));
      EXPECT_EQ(c[est], std::string(cells_of(sim_summary[1 + k])[column(sim_summary[0], "estimator")]));
      EXPECT_NE(c[label].find("pitch 10.0°"), std::string::npos) << c[label];
      EXPECT_FALSE(c[ratio_se].empty()) << summary[1 + j * estimators + k];
      if (c[est] == "least-squares") {
        EXPECT_EQ(c[ratio], "1");
      }
    }
  }
  // The detector's figures that need a known fault are empty cells; the alarms are counted.
  const std::vector<std::string> f1 = cells_of(fdi[1]);
  EXPECT_EQ(f1[column(fdi[0], "false_alarms")], "");
  EXPECT_EQ(f1[column(fdi[0], "correct_isolations")], "");
  EXPECT_NE(f1[column(fdi[0], "samples")], "0");
  EXPECT_NE(f1[column(fdi[0], "alarms")], "");

  // report.md: the simulated report's sections (its headings, less the sweep's own names), and the
  // recording's own.
  const std::string md = slurp(out / "report.md");
  const std::string sim_md = slurp(sim / "report.md");
  for (const std::string& h : headings(sim_md)) {
    // What names the study's own quantity ("…: the part of the error every run repeats") is cut.
    const std::string generic = h.substr(0, std::min(h.find(" ("), h.find(':')));
    expect_has(md, generic + (generic.size() < h.size() ? "" : "\n"));
  }
  for (const char* part : {"# Study of a recorded session: group4.sqlite", "| definition | recorded session ",
                           "### The positions", "### Least squares and maximum likelihood against their closed forms",
                           "### Fault detection", "No verdict on the brief's conclusions is given for a recording",
                           "![Error variance relative to least squares", "redlab study --session "}) {
    expect_has(md, part);
  }
  for (const char* png : {"variance.png", "variance-ratio.png", "systematic.png"}) {
    ASSERT_TRUE(fs::exists(out / png)) << png;
    EXPECT_GT(fs::file_size(out / png), 1000U) << png;
  }
}

TEST(StudySessionCli, LeastSquaresVariancePerPositionIsTheClosedFormOfTheRecordingsR) {
  const fs::path& out = study_out();
  // The closed form from the recording itself: its R and its channels' axes.
  const redlab::rig::SessionFileReader reader(session_file());
  ASSERT_TRUE(reader.metadata().estimation.has_value());
  const MatNN R = reader.metadata().estimation->noise_R_m2ps4;
  const std::vector<redlab::rig::SessionChannel>& channels = reader.channels();
  const auto n = static_cast<Eigen::Index>(channels.size());
  ASSERT_EQ(R.rows(), n);
  MatN3 N(n, 3);
  // The synthetic writer adds noise of variance R_cc and then rounds to counts, which adds the
  // rounding's q²/12 (q = the channel's count in m/s²) once more: R already holds one q²/12 for the
  // board's own rounding, and this file was rounded on top of noise that had it. The closed form of
  // what the file holds is therefore G·(R + diag(q²/12))·Gᵀ; the term is about 0.05 % of R here.
  MatNN R_file = R;
  for (Eigen::Index c = 0; c < n; ++c) {
    N.row(c) = channels[static_cast<std::size_t>(c)].axis_inB.transpose();
    const double lsb = channels[static_cast<std::size_t>(c)].conversion.scale_mps2_per_count;
    R_file(c, c) += lsb * lsb / 12.0;
  }
  const redlab::Mat3 P_R = redlab::estimators::solve_least_squares(N, R).P_inB;
  const redlab::Mat3 P = redlab::estimators::solve_least_squares(N, R_file).P_inB;

  const std::vector<std::string> axes = lines_of(out / "axes.csv");
  ASSERT_FALSE(axes.empty());
  const std::size_t est = column(axes[0], "estimator");
  const std::size_t axis = column(axes[0], "axis");
  const std::size_t var = column(axes[0], "variance_m2ps4");
  const std::size_t var_se = column(axes[0], "variance_se_m2ps4");
  const std::vector<std::string> summary = lines_of(out / "summary.csv");
  ASSERT_FALSE(summary.empty());
  const std::size_t samples = column(summary[0], "samples");
  std::map<std::string, double> sets;  // point → LS's counted sets
  for (std::size_t i = 1; i < summary.size(); ++i) {
    const std::vector<std::string> c = cells_of(summary[i]);
    if (c[column(summary[0], "estimator")] == "least-squares") sets[c[0]] = std::stod(c[samples]);
  }
  ASSERT_EQ(sets.size(), kPositions);

  int checked = 0;
  for (std::size_t i = 1; i < axes.size(); ++i) {
    const std::vector<std::string> c = cells_of(axes[i]);
    if (c[est] != "least-squares") continue;
    const Eigen::Index a = c[axis] == "x" ? 0 : c[axis] == "y" ? 1 : 2;
    const double v = std::stod(c[var]);
    const double se = std::stod(c[var_se]);
    const double closed = P(a, a);
    const double m = sets.at(c[0]);
    std::printf("point %s axis %s: LS variance %.4e ± %.2e, closed form %.4e (from R alone %.4e), z = %+.2f, "
                "SE / √(2/(m−1))·closed = %.2f\n",
                c[0].c_str(), c[axis].c_str(), v, se, closed, P_R(a, a), (v - closed) / se,
                se / (std::sqrt(2.0 / (m - 1.0)) * closed));
    // The SE comes from 20 batch variances: it is itself uncertain by about 1/√(2·19) = 16 %, so the
    // z-score is Student-t with 19 degrees of freedom. |t₁₉| > 4.5 has a probability of 2.4e-4; over
    // the 9 axes and positions, a correct closed form fails this test for about 1 seed in 450. The
    // tolerance is 4.5 SE ≈ 20 % of the variance with ~1 000 sets a position: a closed form with ML's
    // weights, a missing factor, or an R off by a quarter would fail.
    EXPECT_LE(std::abs(v - closed), 4.5 * se) << axes[i];
    // The SE is the size that m independent Gaussian errors give a variance, √(2/(m−1))·σ², within
    // the 16 % uncertainty of a 20-batch SE (a factor 2 is more than 4 of those): an SE inflated
    // (or shrunk) by the batching would make the test above meaningless (or flaky).
    EXPECT_GT(se, 0.5 * std::sqrt(2.0 / (m - 1.0)) * closed) << axes[i];
    EXPECT_LT(se, 2.0 * std::sqrt(2.0 / (m - 1.0)) * closed) << axes[i];
    ++checked;
  }
  EXPECT_EQ(checked, static_cast<int>(kPositions) * 3);
  // The report states the same closed form (the recording's R, without the synthetic file's extra
  // rounding) beside the measured variance.
  expect_has(slurp(out / "report.md"), "| roll 0.0° pitch 10.0° | x | ");
}

TEST(StudySessionCli, AnotherFalseAlarmProbabilityChangesTheAlarmsButNotTheVariances) {
  const fs::path& out = study_out();
  const fs::path what_if = fresh_dir("study_session_cli_pfa") / "study";
  const test::CliResult r = run("study --session " + q(session_file()) + " --out " + q(what_if) + " --p-fa 0.05");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "what-if: FDI false-alarm probability");

  const std::vector<std::string> fdi = lines_of(out / "fdi.csv");
  const std::vector<std::string> fdi_w = lines_of(what_if / "fdi.csv");
  ASSERT_EQ(fdi.size(), 1U + kPositions);
  ASSERT_EQ(fdi_w.size(), fdi.size());
  const std::size_t alarms = column(fdi[0], "alarms");
  const std::size_t isolated = column(fdi[0], "runs_with_isolation");
  double before = 0;
  double after = 0;
  for (std::size_t j = 1; j < fdi.size(); ++j) {
    before += std::stod(cells_of(fdi[j])[alarms]);
    after += std::stod(cells_of(fdi_w[j])[alarms]);
    // No isolation either way: the estimators keep every channel, so their errors cannot change.
    EXPECT_EQ(cells_of(fdi[j])[isolated], "0");
    EXPECT_EQ(cells_of(fdi_w[j])[isolated], "0");
  }
  // ~3 000 tested sets: at the recorded 1e-3 per set a few alarms (Poisson, mean ≤ 3); at 0.05 each
  // set starts one with a probability near 0.05 less the sets already in alarm, so well over a
  // hundred. 30 more is below the what-if's count but for a chance far below 1e-9.
  std::printf("alarms raised at the positions: %.0f as recorded, %.0f at p_fa = 0.05\n", before, after);
  EXPECT_GT(after, before + 30.0);

  // The variances and biases are those of the recording, to the last digit.
  const std::vector<std::string> summary = lines_of(out / "summary.csv");
  const std::vector<std::string> summary_w = lines_of(what_if / "summary.csv");
  EXPECT_EQ(summary, summary_w);
  EXPECT_EQ(lines_of(out / "axes.csv"), lines_of(what_if / "axes.csv"));
  expect_has(slurp(what_if / "report.md"), "FDI false-alarm probability");
}

TEST(StudySessionCli, AMissingFileOrOneThatIsNotASessionIsAUsageError) {
  const fs::path dir = fresh_dir("study_session_cli_bad");
  const test::CliResult missing = run("study --session " + q(dir / "nothing.sqlite") + " --out " + q(dir / "a"));
  EXPECT_EQ(missing.exit_code, 2) << missing.out << missing.err;
  expect_has(missing.err, "redlab study: ");
  expect_has(missing.err, "nothing.sqlite");
  EXPECT_FALSE(fs::exists(dir / "a"));
  { std::ofstream(dir / "text.sqlite") << "not a database\n"; }
  const test::CliResult text = run("study --session " + q(dir / "text.sqlite") + " --out " + q(dir / "b"));
  EXPECT_EQ(text.exit_code, 2) << text.out << text.err;
  expect_has(text.err, "text.sqlite");
  EXPECT_FALSE(fs::exists(dir / "b" / "report.md"));
}

TEST(StudySessionCli, ASessionWithAStudyNameOrRunsIsAUsageErrorNamingBoth) {
  const fs::path dir = fresh_dir("study_session_cli_both");
  const test::CliResult named = run("study ml-vs-ls --session " + q(session_file()) + " --out " + q(dir / "a"));
  EXPECT_EQ(named.exit_code, 2) << named.out << named.err;
  expect_has(named.err, "--session " + session_file().string());
  expect_has(named.err, "the study ml-vs-ls");
  expect_has(named.err, "exclude each other");
  const test::CliResult runs = run("study --session " + q(session_file()) + " --runs 4 --out " + q(dir / "b"));
  EXPECT_EQ(runs.exit_code, 2) << runs.out << runs.err;
  expect_has(runs.err, "--session " + session_file().string());
  expect_has(runs.err, "--runs 4");
  EXPECT_FALSE(fs::exists(dir / "a"));
  EXPECT_FALSE(fs::exists(dir / "b"));
  // A what-if without a recording.
  const test::CliResult p_fa = run("study ml-vs-ls --p-fa 0.01 --out " + q(dir / "c"));
  EXPECT_EQ(p_fa.exit_code, 2) << p_fa.out << p_fa.err;
  expect_has(p_fa.err, "--p-fa 0.01 goes with --session FILE");
}

}  // namespace
