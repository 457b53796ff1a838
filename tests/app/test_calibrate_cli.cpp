// `redlab calibrate`, `redlab sim --describe-units` and `redlab run --profile` as a user runs them,
// against the simulated rig as their child process. The calibration of the simulated units must
// agree with their true parameters within its stated uncertainties; a refused plan is refused
// before anything moves, naming the file:line and field, the position, or the channel and
// parameter. CalibrateAcceptance is the acceptance test (a 60 s run); it carries the
// "integration" label and stays out of the sanitizer passes (tests/app/CMakeLists.txt).
#include <stdlib.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <regex>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <toml++/toml.h>

#include "redlab/estimators/calibration.hpp"
#include "redlab/rig/session_file.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/live_pipeline.hpp"
#include "redlab/rig/plan_file.hpp"
#include "redlab/rig/sim_calibration.hpp"
#include "redlab_cli.hpp"

namespace redlab {
namespace {

using test::CliResult;

CliResult redlab(const std::string& args) { return test::run_cli(REDLAB_BINARY, args); }

/// A fresh directory for one test's files.
std::string temp_dir() {
  std::string d = testing::TempDir() + "calibrate_cli_XXXXXX";
  EXPECT_NE(mkdtemp(d.data()), nullptr);
  return d;
}

void write(const std::string& path, const std::string& text) {
  std::ofstream f(path);
  f << text;
}

bool contains(const std::string& text, const std::string& part) { return text.find(part) != std::string::npos; }

/// The options that make the simulated table quick: its top speed, used for every move.
constexpr const char* kFast = "--table-speed 180";

TEST(SimDescribeUnits, PrintsTheSimulatorsTruthInTheCalibrationFilesFieldNames) {
  const CliResult r = redlab("sim --describe-units --unit-spread --seed 4");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const toml::table t = toml::parse(r.out);
  EXPECT_EQ(t["block"].value_or(std::string()), "n4-octa:45");
  EXPECT_EQ(t["seed"].value_or(0), 4);
  const estimators::Block block = estimators::make_preset("n4-octa");
  const std::vector<rig::SensorModel> models(4, rig::SensorModel::kAdxl203);
  const rig::SimTruthCalibration truth = rig::sim_truth_calibration(block, models, 4, 25.0);
  const toml::array* channels = t["channel"].as_array();
  ASSERT_NE(channels, nullptr);
  ASSERT_EQ(channels->size(), 8U);
  for (int c = 0; c < 8; ++c) {
    const toml::table& ch = *(*channels)[static_cast<std::size_t>(c)].as_table();
    EXPECT_EQ(ch["label"].value_or(std::string()), block.channel_label(c));
    // Written with the shortest round-trip text: read back bit for bit.
    EXPECT_EQ(ch["scale_counts_per_mps2"].value_or(0.0), 1.0 / truth.conversion[static_cast<std::size_t>(c)].scale_mps2_per_count);
    EXPECT_EQ(ch["bias_counts"].value_or(0.0), truth.conversion[static_cast<std::size_t>(c)].offset_counts);
    for (int k = 0; k < 3; ++k) {
      EXPECT_EQ((*ch["axis_inB"].as_array())[static_cast<std::size_t>(k)].value_or(0.0), truth.block.axis_inB(c)(k));
    }
    EXPECT_NEAR(ch["misalignment_rad"].value_or(-1.0),
                std::acos(std::clamp(truth.block.axis_inB(c).dot(block.axis_inB(c)), -1.0, 1.0)), 1e-15);
    EXPECT_GT(ch["noise_rms_counts"].value_or(0.0), 10.0);  // the ADXL-203's 0.98 mg ≈ 12.8 counts
  }
  // Without --unit-spread the units are datasheet-typical: the nominal axes, no misalignment.
  const CliResult typical = redlab("sim --describe-units");
  ASSERT_EQ(typical.exit_code, 0) << typical.err;
  const toml::table u = toml::parse(typical.out);
  EXPECT_EQ((*u["channel"].as_array())[0].as_table()->get("misalignment_rad")->value_or(-1.0), 0.0);
}

TEST(CalibrateCli, WritesACalibrationThatMatchesTheSimulatedUnitsWithinItsStandardErrors) {
  const std::string dir = temp_dir();
  const std::string cal = dir + "/cal.toml";
  const auto start = std::chrono::steady_clock::now();
  // Without --record the wizard's session is recorded beside the calibration file.
  const std::string session = dir + "/cal-session.sqlite";
  const CliResult r = redlab(std::string("calibrate --plan 6 --seconds 1 ") + kFast + " --out '" + cal + "'");
  const double took_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_TRUE(contains(r.out, "predicted standard errors")) << r.out;
  EXPECT_TRUE(contains(r.out, "progress: ")) << "stdout is a pipe: plain progress lines";
  EXPECT_FALSE(contains(r.out, "\r")) << "no progress bar on a pipe";
  EXPECT_TRUE(contains(r.out, "wrote " + cal)) << r.out;
  EXPECT_TRUE(contains(r.out, "recording the calibration's session to " + session + " (--no-record to leave it out)"))
      << r.out;
  // The output's header names the software and the simulated rig's seed (default 1).
  const CliResult version = redlab("--version");  // "redlab 0.1.0"
  EXPECT_TRUE(contains(r.out, "\nversion: " + version.out.substr(0, version.out.find('\n')) + ", seed 1\n")) << r.out;
  std::printf("calibrate --plan 6 --seconds 1 took %.1f s\n", took_s);

  // The wizard's session is recorded: every set it saw, and each of its steps in the event log.
  {
    const rig::SessionFileReader rec(session);
    EXPECT_EQ(rec.metadata().lab, "calibration");
    EXPECT_GE(rec.counts().sets, 600U) << "six positions of 100 sets, and the moves between them";
    int steps = 0;
    bool kept = false;
    for (const rig::RecordedEvent& e : rec.events()) {
      if (e.kind != rig::RecordedEventKind::kWizard) continue;
      ++steps;
      kept = kept || e.text.find("samples kept") != std::string::npos;
    }
    EXPECT_GE(steps, 6) << "one per accepted position at least";
    EXPECT_TRUE(kept);
    EXPECT_EQ(rec.integrity_check(), std::vector<std::string>{"ok"});
  }

  const rig::CalibrationFile f = rig::load_calibration_file(cal);
  EXPECT_EQ(f.provenance.plan, "6");
  EXPECT_EQ(f.provenance.positions, 6);
  EXPECT_EQ(f.provenance.sample_rate_Hz, 100.0);
  ASSERT_EQ(f.provenance.samples_per_position.size(), 6U);
  for (const int n : f.provenance.samples_per_position) EXPECT_EQ(n, 100);

  const CliResult units = redlab("sim --describe-units --unit-spread");
  ASSERT_EQ(units.exit_code, 0) << units.err;
  const toml::table t = toml::parse(units.out);
  const toml::array& channels = *t["channel"].as_array();
  ASSERT_EQ(static_cast<int>(channels.size()), f.channel_count());
  // 32 parameters, each (fit − truth)/SE ~ N(0, 1): all within 4 SE fails by chance with
  // probability 32 · 6.3e-5 = 0.2 %.
  double sum_z2 = 0.0;
  for (int c = 0; c < f.channel_count(); ++c) {
    const rig::CalibrationChannel& ch = f.channels[static_cast<std::size_t>(c)];
    const toml::table& u = *channels[static_cast<std::size_t>(c)].as_table();
    ASSERT_EQ(u["label"].value_or(std::string()), ch.label);
    const double fitted[4] = {ch.scale_counts_per_mps2, ch.bias_counts, ch.tilt_u_rad, ch.tilt_w_rad};
    const char* keys[4] = {"scale_counts_per_mps2", "bias_counts", "tilt_u_rad", "tilt_w_rad"};
    for (int q = 0; q < 4; ++q) {
      const double truth = u[keys[q]].value_or(NAN);
      const double z = (fitted[q] - truth) / ch.se[static_cast<std::size_t>(q)];
      EXPECT_LT(std::abs(z), 4.0) << ch.label << " " << keys[q] << ": file " << fitted[q] << ", true " << truth
                                  << ", se " << ch.se[static_cast<std::size_t>(q)];
      sum_z2 += z * z;
    }
  }
  std::printf("rms of (file − truth)/se over 32 parameters: %.3f\n", std::sqrt(sum_z2 / 32.0));
}

TEST(CalibrateCli, PredictsAPlanWithoutMovingAndWritesItAsAPlanFile) {
  const std::string dir = temp_dir();
  const CliResult optimal = redlab("calibrate --predict --plan optimal:8 --seconds 2");
  ASSERT_EQ(optimal.exit_code, 0) << optimal.err;
  EXPECT_TRUE(contains(optimal.out, "plan optimal:8: 8 positions, 2 s each at 100 Hz (200 samples)")) << optimal.out;
  EXPECT_TRUE(contains(optimal.out, "predicted standard errors")) << optimal.out;
  EXPECT_FALSE(contains(optimal.out, "source:")) << "--predict starts no rig";

  // The 24-position plan written as a file predicts the same as the built-in plan.
  const std::string file = dir + "/p24.toml";
  const CliResult builtin = redlab("calibrate --predict --plan 24 --seconds 2 --write-plan '" + file + "'");
  ASSERT_EQ(builtin.exit_code, 0) << builtin.err;
  const rig::PlanFile plan = rig::load_plan_file(file);
  ASSERT_EQ(plan.positions.size(), 24U);
  for (const rig::PlanPosition& p : plan.positions) EXPECT_EQ(p.dwell_s, 2.0);
  const CliResult again = redlab("calibrate --predict --plan '" + file + "'");
  ASSERT_EQ(again.exit_code, 0) << again.err;
  const auto table = [](const std::string& out) {
    const std::size_t from = out.find("predicted standard errors");
    return out.substr(from, out.find("wrote the plan") - from);
  };
  EXPECT_EQ(table(again.out), table(builtin.out));
}

TEST(CalibrateCli, RefusesBadPlansBeforeAnythingMovesNamingTheProblem) {
  const std::string dir = temp_dir();
  // A plan file with a mistake: file:line: field.
  write(dir + "/bad.toml", "dwell_s = 1\n\n[[position]]\nroll_deg = 0\n");
  CliResult r = redlab("calibrate --plan '" + dir + "/bad.toml' --out '" + dir + "/x.toml'");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(contains(r.err, dir + "/bad.toml:3: position[1].pitch_deg: missing")) << r.err;

  // A position the table cannot reach: named with its line, its value and the limit.
  write(dir + "/reach.toml",
        "dwell_s = 1\n[[position]]\nroll_deg = 0\npitch_deg = 0\n[[position]]\nname = \"over\"\nroll_deg = 120\n"
        "pitch_deg = 0\n");
  r = redlab("calibrate --plan '" + dir + "/reach.toml' --out '" + dir + "/x.toml'");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(contains(r.err, "reach.toml:5: position 2 'over': roll 120° is outside the table's roll limits -100° … "
                              "100°"))
      << r.err;
  EXPECT_FALSE(contains(r.out, "source:")) << "refused before the rig starts";

  // Attitudes that only roll leave every axis's tilt toward x unresolved: the channel and the
  // parameter are named.
  write(dir + "/roll.toml",
        "dwell_s = 1\n[[position]]\nroll_deg = 0\npitch_deg = 0\n[[position]]\nroll_deg = 45\npitch_deg = 0\n"
        "[[position]]\nroll_deg = -45\npitch_deg = 0\n[[position]]\nroll_deg = 90\npitch_deg = 0\n");
  r = redlab("calibrate --plan '" + dir + "/roll.toml' --out '" + dir + "/x.toml'");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(std::regex_search(r.err, std::regex("the plan cannot calibrate the block: .*S1\\.a.*tilt")))
      << r.err;

  r = redlab("calibrate --plan 7 --out '" + dir + "/x.toml'");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(contains(r.err, "--plan 7: not a plan; give 6, 12 or 24")) << r.err;
  r = redlab("calibrate --plan optimal:2 --predict");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(contains(r.err, "optimal:N with N a whole number of positions, 4 … 100")) << r.err;
  r = redlab("calibrate --plan 6");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(contains(r.err, "--out FILE is needed")) << r.err;
  r = redlab("calibrate --plan 6 --seconds 0.05 --out '" + dir + "/x.toml'");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(contains(r.err, "samples per position")) << r.err;
}

TEST(CalibrateCli, TheNonlinearityNeedsAPlanWithThreeSpecificForcesPerAxis) {
  // The six flips give each skewed n4-octa axis only ±g·0.577: two values, and a quadratic
  // through two points is not determined. The 24-position plan gives more, and predicts q's
  // standard error beside the others.
  CliResult r = redlab("calibrate --plan 6 --quadratic --predict");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(contains(r.err, "channel 1 (S1.a): the positions cannot separate the quadratic term")) << r.err;
  EXPECT_TRUE(contains(r.err, "only 2 distinct specific forces")) << r.err;
  r = redlab("calibrate --plan 24 --quadratic --predict");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(contains(r.out, "q (counts per (m/s²)²)")) << r.out;
  // Without --quadratic the same plan predicts no q column.
  r = redlab("calibrate --plan 24 --predict");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_FALSE(contains(r.out, "q (counts per")) << r.out;
}

TEST(RunProfile, PlaysThePositionsAndDwellsThenEnds) {
  const std::string dir = temp_dir();
  write(dir + "/profile.toml",
        "name = \"two\"\ndwell_s = 0.5\n[[position]]\nname = \"level\"\nroll_deg = 0\npitch_deg = 0\n"
        "[[position]]\nname = \"tilted\"\nroll_deg = 10\npitch_deg = -5\nspeed_deg_s = 20\n");
  const auto start = std::chrono::steady_clock::now();
  const CliResult r = redlab("run --no-dashboard --profile '" + dir + "/profile.toml'");
  const double took_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  EXPECT_TRUE(contains(r.out, "profile: 1/2 'level': in position, holding 0.5 s")) << r.out;
  EXPECT_TRUE(contains(r.out, "profile: 2/2 'tilted': moving to roll 10.000° pitch -5.000°")) << r.out;
  EXPECT_TRUE(contains(r.out, "profile: 2/2 'tilted': in position, holding 0.5 s")) << r.out;
  EXPECT_TRUE(contains(r.out, "profile: done, 2 positions played")) << r.out;
  EXPECT_LT(took_s, 20.0) << "the run ends when the profile has played";
  // A profile beyond the table's limits is refused before the rig starts.
  write(dir + "/far.toml", "dwell_s = 1\n[[position]]\nroll_deg = 0\npitch_deg = 200\n");
  const CliResult far = redlab("run --no-dashboard --profile '" + dir + "/far.toml'");
  EXPECT_EQ(far.exit_code, 2);
  EXPECT_TRUE(contains(far.err, "far.toml:2: position 1: pitch 200° is outside the table's pitch limits")) << far.err;
}

/// Isolations in a `redlab run` summary: "fdi event: t = 0.030 s isolated S1 …".
std::vector<double> isolation_times(const std::string& out) {
  std::vector<double> t;
  const std::regex re("fdi event: t = ([0-9.]+) s isolated");
  for (auto it = std::sregex_iterator(out.begin(), out.end(), re); it != std::sregex_iterator(); ++it) {
    t.push_back(std::stod((*it)[1].str()));
  }
  return t;
}

TEST(CalibrateAcceptance, CalibratedRunIsolatesNoHealthySensorIn60SecondsWhereNominalIsolatesAtOnce) {
  const std::string dir = temp_dir();
  const std::string cal = dir + "/cal.toml";
  // The same units (block n4-octa, seed 1, 100 Hz: run's defaults) calibrated on the table.
  const CliResult c =
      redlab(std::string("calibrate --plan 6 --seconds 2 ") + kFast + " --out '" + cal + "' --no-record");
  ASSERT_EQ(c.exit_code, 0) << c.out << c.err;
  EXPECT_FALSE(std::filesystem::exists(dir + "/cal-session.sqlite")) << "--no-record: no session file";
  EXPECT_FALSE(contains(c.out, "recording the calibration's session")) << c.out;

  const CliResult nominal = redlab("run --unit-spread --nominal --no-dashboard --duration 3");
  const std::vector<double> at = isolation_times(nominal.out);
  ASSERT_FALSE(at.empty()) << nominal.out;
  EXPECT_LT(at.front(), 0.5) << "the datasheet conversion of units with spread: a healthy sensor isolated at once";

  const CliResult calibrated = redlab("run --unit-spread --cal '" + cal + "' --no-dashboard --duration 60");
  ASSERT_EQ(calibrated.exit_code, 0) << calibrated.out << calibrated.err;
  EXPECT_TRUE(isolation_times(calibrated.out).empty()) << calibrated.out;
  EXPECT_TRUE(contains(calibrated.out, "isolated: none")) << calibrated.out;
  EXPECT_TRUE(contains(calibrated.out, "calibration: calibration file")) << calibrated.out;
}

}  // namespace
}  // namespace redlab
