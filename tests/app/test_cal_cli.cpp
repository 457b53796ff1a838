// `redlab cal show|diff` and `redlab run --cal` as a user runs them (app/docs/cal.md). The
// calibration files are the simulated rig's truth (tests/support/calibration_fixture.hpp),
// written with rig::write_calibration_file.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>

#include <fmt/format.h>

#include "calibration_fixture.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab_cli.hpp"

namespace redlab {
namespace {

namespace fs = std::filesystem;
using test::run_cli;

void expect_has(const std::string& text, const std::string& part) {
  EXPECT_NE(text.find(part), std::string::npos) << "missing '" << part << "' in:\n" << text;
}

/// The line of `text` that starts with `prefix` ("" if none).
std::string line_starting(const std::string& text, const std::string& prefix) {
  std::size_t at = 0;
  while (at < text.size()) {
    const std::size_t end = text.find('\n', at);
    const std::string line = text.substr(at, end == std::string::npos ? std::string::npos : end - at);
    if (line.rfind(prefix, 0) == 0) return line;
    if (end == std::string::npos) break;
    at = end + 1;
  }
  return "";
}

class CalCli : public testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(testing::TempDir()) / ("redlab_cal_cli_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    octa_ = test::truth_calibration_file(estimators::make_preset("n4-octa"), 1);
    octa_.channels[0].noise.density_ug_rtHz = 112.3;
    octa_.channels[0].noise.datasheet_density_ug_rtHz = 110.0;
    rig::write_calibration_file(octa_, path("octa.toml"));
    rig::write_calibration_file(octa_, path("copy.toml"));
    rig::write_calibration_file(test::truth_calibration_file(estimators::make_preset("n6-cone"), 1), path("cone.toml"));
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string path(const std::string& name) const { return (dir_ / name).string(); }

  fs::path dir_;
  rig::CalibrationFile octa_;
};

TEST_F(CalCli, ShowPrintsProvenanceAndEveryChannelWithItsUncertainty) {
  const test::CliResult r = run_cli(REDLAB_BINARY, "cal show '" + path("octa.toml") + "'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "calibration file: " + path("octa.toml"));
  expect_has(r.out, "schema version 1, table calibration");
  expect_has(r.out, "  rig       simulated rig");
  expect_has(r.out, "  block     n4-octa:45, 8 channels");
  expect_has(r.out, "  date      2025-03-01T14:05:09Z (UTC)");
  expect_has(r.out, "  plan      24: 24 positions, 10 s each, 1000 samples per position at 100 Hz");
  expect_has(r.out, "  software  redlab ");
  // k to two significant digits of its standard error (1e-4·k ≈ 0.004 counts per m/s²).
  const rig::CalibrationChannel& c = octa_.channels[3];
  const std::string line = line_starting(r.out, "S2.b ");
  ASSERT_FALSE(line.empty()) << r.out;
  const auto two_digits = [](double v, double se) {
    const int d = std::max(0, 1 - static_cast<int>(std::floor(std::log10(se))));
    return fmt::format("{:.{}f} ± {:.{}f}", v, d, se, d);
  };
  expect_has(line, two_digits(c.scale_counts_per_mps2, c.se[0]));
  expect_has(line, fmt::format("{:.3f} ± 0.050", c.bias_counts));
  expect_has(line, fmt::format("{:.3f} ±", c.misalignment_rad * kRadToDeg));
  // The noise table: density against the datasheet where the file has it, "-" where not.
  expect_has(line_starting(r.out.substr(r.out.find("\nnoise ")), "S1.a "), "112.3 (datasheet 110)");
  EXPECT_EQ(line_starting(r.out.substr(r.out.find("\nnoise ")), "S1.b ").find("datasheet"), std::string::npos);
}

TEST_F(CalCli, DiffOfACopyFlagsNothing) {
  const test::CliResult r = run_cli(REDLAB_BINARY, "cal diff '" + path("octa.toml") + "' '" + path("copy.toml") + "'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "summary: no change beyond 3σ among 32 (largest |z| 0.00");
  EXPECT_EQ(r.out.find(" !\n", r.out.find("\nS1.a")), std::string::npos) << r.out;
}

TEST_F(CalCli, DiffFlagsAShiftedParameterBeyondThreeSigma) {
  rig::CalibrationFile b = octa_;
  b.channels[2].bias_counts += 4.0 * std::sqrt(2.0) * test::kFixtureBiasSe_counts;  // z = +4
  b.channels[4].tilt_u_rad -= 1.0 * std::sqrt(2.0) * test::kFixtureTiltSe_rad;      // z = −1: shown, not flagged
  b.channels[4].misalignment_rad = std::atan(std::hypot(b.channels[4].tilt_u_rad, b.channels[4].tilt_w_rad));
  const auto [u, w] = test::fixture_tilt_basis(b.channels[4].nominal_axis_inB);
  b.channels[4].axis_inB =
      (b.channels[4].nominal_axis_inB + b.channels[4].tilt_u_rad * u + b.channels[4].tilt_w_rad * w).normalized();
  b.provenance.date_utc = "2025-06-01T09:30:00Z";
  rig::write_calibration_file(b, path("later.toml"));
  const test::CliResult r = run_cli(REDLAB_BINARY, "cal diff '" + path("octa.toml") + "' '" + path("later.toml") + "'");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  expect_has(r.out, "calibration diff: A = " + path("octa.toml") + " (2025-03-01T14:05:09Z), B = " +
                        path("later.toml") + " (2025-06-01T09:30:00Z)");
  const std::string bias = line_starting(r.out, "S2.a     b (counts)");
  expect_has(bias, "+4.00 !");
  const std::string tilt = line_starting(r.out, "S3.a     tilt u (°)");
  expect_has(tilt, "-1.00");
  EXPECT_EQ(tilt.find('!'), std::string::npos) << tilt;
  expect_has(r.out, "summary: 1 of 32 changes beyond 3σ: S2.a b (counts) (+4.0σ)");
}

TEST_F(CalCli, DiffRefusesCalibrationsOfDifferentBlocks) {
  const test::CliResult r = run_cli(REDLAB_BINARY, "cal diff '" + path("octa.toml") + "' '" + path("cone.toml") + "'");
  EXPECT_EQ(r.exit_code, 2);
  expect_has(r.err, "redlab cal: ");
  expect_has(r.err, "are calibrations of different blocks: made for block 'n4-octa:45', not for block 'n6-cone'");
}

TEST_F(CalCli, AMalformedFileIsAUsageErrorWithFileLineAndKey) {
  { std::ofstream(path("bad.toml")) << "schema_version = 1\nmode = \"sideways\"\n"; }
  const test::CliResult r = run_cli(REDLAB_BINARY, "cal show '" + path("bad.toml") + "'");
  EXPECT_EQ(r.exit_code, 2);
  expect_has(r.err, "redlab cal: " + path("bad.toml") + ":2:8: mode: 'sideways' is not a calibration mode");
  const test::CliResult missing = run_cli(REDLAB_BINARY, "cal show '" + path("none.toml") + "'");
  EXPECT_EQ(missing.exit_code, 2);
  expect_has(missing.err, "cannot open the calibration file (no such file)");
}

TEST_F(CalCli, RunWithTheCalibrationOfAnotherBlockIsRefusedNamingTheBlock) {
  const test::CliResult r =
      run_cli(REDLAB_BINARY, "run --no-dashboard --duration 1 --cal '" + path("cone.toml") + "'");
  EXPECT_EQ(r.exit_code, 2);
  expect_has(r.err, "redlab run: --cal: calibration file " + path("cone.toml") +
                        " does not fit block 'n4-octa:45': made for block 'n6-cone'");
  const test::CliResult nominal = run_cli(
      REDLAB_BINARY, "run --no-dashboard --duration 1 --unit-spread --nominal --cal '" + path("octa.toml") + "'");
  EXPECT_EQ(nominal.exit_code, 2);
  expect_has(nominal.err, "--cal and --nominal exclude each other");
}

TEST_F(CalCli, RunWithTheUnitsOwnCalibrationConvertsWithIt) {
  // Seed 1 in the file and the run: the file holds these units' truth, so the detector sees only
  // noise (with --nominal it isolates a sensor within a second; app/docs/run.md "Calibration").
  const test::CliResult r = run_cli(
      REDLAB_BINARY, "run --no-dashboard --duration 3 --unit-spread --seed 1 --cal '" + path("octa.toml") + "'");
  ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
  expect_has(r.out, "calibration: calibration file " + path("octa.toml") +
                        " (table calibration of block 'n4-octa:45' on simulated rig, 2025-03-01T14:05:09Z, plan 24)");
  expect_has(r.out, "isolated: none");
}

/// The "rms X m/s²" figure of the summary's least-squares line (−1 if absent).
double least_squares_rms(const std::string& out) {
  const std::string line = line_starting(out, "estimator least-squares");
  const std::size_t at = line.find("rms ");
  return at == std::string::npos ? -1.0 : std::stod(line.substr(at + 4));
}

TEST_F(CalCli, RunOnATiltedTableTakesTheFilesTableOffsetsIntoTheTruth) {
  // The simulated table's base 0.4° and −0.3° off level. The truth file with those offsets in
  // [table_offsets]: the errors at rest are the noise's (LS rms 0.0100 m/s² expected, ≈ 0.01 mg
  // per channel through the 8-channel LS); without them the truth is off by g·|β| = 0.086 m/s².
  rig::CalibrationFile tilted = octa_;
  rig::CalibrationTableOffsets o;
  o.roll_rad = 0.4 * kDegToRad;
  o.pitch_rad = -0.3 * kDegToRad;
  o.cov << 1e-10, 0.0, 0.0, 1e-10;
  o.se = {1e-5, 1e-5};
  tilted.table_offsets = o;
  rig::write_calibration_file(tilted, path("tilted.toml"));
  const std::string run = "run --no-dashboard --duration 3 --unit-spread --seed 1 --table-tilt 0.4,-0.3 --cal ";
  const test::CliResult with = run_cli(REDLAB_BINARY, run + "'" + path("tilted.toml") + "'");
  ASSERT_EQ(with.exit_code, 0) << with.out << with.err;
  expect_has(with.out, "the truth takes the table's offsets (roll 0.4000°, pitch -0.3000°)");
  const test::CliResult without = run_cli(REDLAB_BINARY, run + "'" + path("octa.toml") + "'");
  ASSERT_EQ(without.exit_code, 0) << without.out << without.err;
  const double rms_with = least_squares_rms(with.out);
  const double rms_without = least_squares_rms(without.out);
  std::printf("[ figures  ] tilted table: LS rms %.4f m/s² with the offsets, %.4f without\n", rms_with, rms_without);
  EXPECT_GT(rms_with, 0.0);
  EXPECT_LT(rms_with, 0.015);
  EXPECT_GT(rms_without, 0.06);
  const test::CliResult show = run_cli(REDLAB_BINARY, "cal show '" + path("tilted.toml") + "'");
  expect_has(show.out, "table     offsets roll 0.4000 ± 0.0006 °, pitch -0.3000 ± 0.0006 °");
}

}  // namespace
}  // namespace redlab
