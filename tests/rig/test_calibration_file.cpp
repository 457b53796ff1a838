// The calibration file (rig/docs/calibration-file.md): bit-exact round trip, every refusal with
// its file:line:column and key, the block check, applying it (conversion, calibrated block, R in
// (m/s²)², the detector's ρ), the wiring into the session set-up and the rig file, and the diff.
#include <gtest/gtest.h>

#include <unistd.h>

#include <bit>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "calibration_fixture.hpp"
#include "redlab/daq/raw_sample.hpp"
#include "redlab/estimators/number_text.hpp"
#include "redlab/rig/calibration_apply.hpp"
#include "redlab/rig/calibration_file.hpp"
#include "redlab/rig/rig_file.hpp"
#include "redlab/rig/sensor_board_model.hpp"
#include "redlab/rig/session_setup.hpp"
#include "redlab/rig/sim_calibration.hpp"

namespace redlab::rig {
namespace {

namespace fs = std::filesystem;

const estimators::Block& octa() {
  static const estimators::Block b = estimators::make_preset("n4-octa");
  return b;
}

std::vector<Vec3> octa_axes() {
  std::vector<Vec3> axes;
  for (int c = 0; c < octa().channel_count(); ++c) axes.push_back(octa().axis_inB(c));
  return axes;
}

/// A fresh, empty folder under the test's temporary directory.
fs::path temp_dir(const std::string& name) {
  const fs::path d = fs::path(testing::TempDir()) / ("redlab_cal_" + name + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

void expect_has(const std::string& text, const std::string& part) {
  EXPECT_NE(text.find(part), std::string::npos) << "missing '" << part << "' in: " << text;
}

/// The message parsing `text` gives ("" if it parses).
std::string error_of(const std::string& text) {
  try {
    (void)parse_calibration_toml(text, "cal.toml");
  } catch (const CalibrationFileError& e) {
    return e.what();
  }
  return "";
}

/// 1-based line of the first line of `text` that starts with `prefix`, after `after` lines.
int line_of(const std::string& text, const std::string& prefix, int after = 0) {
  std::istringstream in(text);
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    if (n > after && line.rfind(prefix, 0) == 0) return n;
  }
  ADD_FAILURE() << "no line starting with '" << prefix << "'";
  return -1;
}

/// Replaces the first occurrence of `from` (after the line `after_line`) by `to`.
std::string replaced(std::string text, const std::string& from, const std::string& to, int after_line = 0) {
  std::size_t start = 0;
  for (int n = 0; n < after_line; ++n) start = text.find('\n', start) + 1;
  const std::size_t at = text.find(from, start);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  return text;
}

/// A TOML float of exactly x, as the writer spells it.
std::string toml_float(double x) {
  std::string t = estimators::number_text(x);
  if (t.find_first_of(".e") == std::string::npos) t += ".0";
  return t;
}

std::uint64_t bits(double x) { return std::bit_cast<std::uint64_t>(x); }

/// A file whose doubles are hard to round-trip: thirds, tenths, subnormals, 17-digit values, a
/// huge integer-valued double, a negative zero; one channel with q and every noise figure.
CalibrationFile awkward_file() {
  CalibrationFile f = test::truth_calibration_file(octa(), 7);
  f.channels[0].bias_counts = -0.0;
  f.channels[0].residual_rms_counts = 1.0 / 3.0;
  f.channels[1].scale_counts_per_mps2 = 12345678901234567168.0;  // fixed text would be a TOML integer overflow
  f.channels[1].se[0] = 0.1;
  f.channels[1].cov(0, 0) = 0.1 * 0.1;
  f.channels[2].bias_counts = 2048.000000000001;
  f.channels[3].se[1] = 5e-324;  // the smallest subnormal
  f.channels[3].cov(1, 1) = 0.0;
  f.channels[3].se[1] = 0.0;
  f.R_counts2(0, 1) = f.R_counts2(1, 0) = 1e-310;  // subnormal correlation
  f.R_dof = 23976.5;
  f.c(4) = 1.0000000000000002;
  CalibrationChannel& q = f.channels[5];
  q.quadratic_counts_per_mps2_2 = -0.0123456789012345678;
  q.se.push_back(1e-5);
  Eigen::MatrixXd cov = Eigen::MatrixXd::Zero(5, 5);
  cov.topLeftCorner(4, 4) = q.cov;
  cov(4, 4) = 1e-10;
  cov(0, 4) = cov(4, 0) = 3.3e-12;
  q.cov = cov;
  q.se[4] = std::sqrt(cov(4, 4));
  q.noise.density_ug_rtHz = 112.34567;
  q.noise.datasheet_density_ug_rtHz = 110.0;
  q.noise.velocity_random_walk_mps_rts = 0.0010789;
  q.noise.bias_instability_ug = 12.5;
  q.noise.bias_instability_tau_s = 20.48;
  f.channels[6].noise.density_ug_rtHz = 1.0 / 7.0;
  f.channels[7].outlier_count = 2;
  f.provenance.samples_per_position[3] = 999;
  f.provenance.rig = "bench \"A\" \\ lab 3";
  return f;
}

void expect_bit_equal(const CalibrationFile& a, const CalibrationFile& b) {
  EXPECT_EQ(a.schema_version, b.schema_version);
  EXPECT_EQ(a.mode, b.mode);
  EXPECT_EQ(a.provenance.rig, b.provenance.rig);
  EXPECT_EQ(a.provenance.block, b.provenance.block);
  EXPECT_EQ(a.provenance.date_utc, b.provenance.date_utc);
  EXPECT_EQ(a.provenance.plan, b.provenance.plan);
  EXPECT_EQ(a.provenance.positions, b.provenance.positions);
  EXPECT_EQ(bits(a.provenance.seconds_per_position), bits(b.provenance.seconds_per_position));
  EXPECT_EQ(a.provenance.samples_per_position, b.provenance.samples_per_position);
  EXPECT_EQ(bits(a.provenance.sample_rate_Hz), bits(b.provenance.sample_rate_Hz));
  EXPECT_EQ(a.provenance.software, b.provenance.software);
  ASSERT_EQ(a.channels.size(), b.channels.size());
  const auto same_opt = [](const std::optional<double>& x, const std::optional<double>& y) {
    EXPECT_EQ(x.has_value(), y.has_value());
    if (x && y) {
      EXPECT_EQ(bits(*x), bits(*y));
    }
  };
  for (std::size_t c = 0; c < a.channels.size(); ++c) {
    SCOPED_TRACE("channel " + std::to_string(c + 1));
    const CalibrationChannel& x = a.channels[c];
    const CalibrationChannel& y = b.channels[c];
    EXPECT_EQ(x.label, y.label);
    for (int i = 0; i < 3; ++i) {
      EXPECT_EQ(bits(x.nominal_axis_inB(i)), bits(y.nominal_axis_inB(i)));
      EXPECT_EQ(bits(x.axis_inB(i)), bits(y.axis_inB(i)));
    }
    EXPECT_EQ(bits(x.scale_counts_per_mps2), bits(y.scale_counts_per_mps2));
    EXPECT_EQ(bits(x.bias_counts), bits(y.bias_counts));
    EXPECT_EQ(bits(x.tilt_u_rad), bits(y.tilt_u_rad));
    EXPECT_EQ(bits(x.tilt_w_rad), bits(y.tilt_w_rad));
    EXPECT_EQ(bits(x.misalignment_rad), bits(y.misalignment_rad));
    same_opt(x.quadratic_counts_per_mps2_2, y.quadratic_counts_per_mps2_2);
    ASSERT_EQ(x.se.size(), y.se.size());
    for (std::size_t k = 0; k < x.se.size(); ++k) EXPECT_EQ(bits(x.se[k]), bits(y.se[k]));
    ASSERT_EQ(x.cov.rows(), y.cov.rows());
    for (Eigen::Index i = 0; i < x.cov.size(); ++i) EXPECT_EQ(bits(x.cov.data()[i]), bits(y.cov.data()[i]));
    EXPECT_EQ(bits(x.residual_rms_counts), bits(y.residual_rms_counts));
    EXPECT_EQ(x.outlier_count, y.outlier_count);
    same_opt(x.noise.density_ug_rtHz, y.noise.density_ug_rtHz);
    same_opt(x.noise.datasheet_density_ug_rtHz, y.noise.datasheet_density_ug_rtHz);
    same_opt(x.noise.velocity_random_walk_mps_rts, y.noise.velocity_random_walk_mps_rts);
    same_opt(x.noise.bias_instability_ug, y.noise.bias_instability_ug);
    same_opt(x.noise.bias_instability_tau_s, y.noise.bias_instability_tau_s);
  }
  ASSERT_EQ(a.R_counts2.rows(), b.R_counts2.rows());
  for (Eigen::Index i = 0; i < a.R_counts2.rows(); ++i) {
    for (Eigen::Index j = 0; j < a.R_counts2.cols(); ++j) EXPECT_EQ(bits(a.R_counts2(i, j)), bits(b.R_counts2(i, j)));
  }
  EXPECT_EQ(bits(a.R_dof), bits(b.R_dof));
  ASSERT_EQ(a.c.size(), b.c.size());
  for (Eigen::Index i = 0; i < a.c.size(); ++i) EXPECT_EQ(bits(a.c(i)), bits(b.c(i)));
}

// ---------------------------------------------------------------------------------------------
// Round trip and writing

TEST(CalibrationFile, WriteThenReadIsBitExactForEveryDouble) {
  const fs::path dir = temp_dir("roundtrip");
  const CalibrationFile f = awkward_file();
  write_calibration_file(f, dir / "cal.toml");
  const CalibrationFile back = load_calibration_file(dir / "cal.toml");
  expect_bit_equal(f, back);
  EXPECT_EQ(back.path, dir / "cal.toml");
  // Writing what was read gives the same text: the format has one spelling per value.
  EXPECT_EQ(calibration_toml(back), calibration_toml(f));
  fs::remove_all(dir);
}

TEST(CalibrationFile, TableOffsetsRoundTripAndAreCheckedWithTheirKeys) {
  CalibrationFile f = test::truth_calibration_file(octa(), 1);
  CalibrationTableOffsets o;
  o.roll_rad = 0.4 * kDegToRad + 1e-17;
  o.pitch_rad = -0.3 * kDegToRad;
  o.cov << 4e-10, -1e-11, -1e-11, 2.5e-9;
  o.se = {std::sqrt(o.cov(0, 0)), std::sqrt(o.cov(1, 1))};
  f.table_offsets = o;
  const CalibrationFile back = parse_calibration_toml(calibration_toml(f), "cal.toml");
  ASSERT_TRUE(back.table_offsets.has_value());
  EXPECT_EQ(bits(back.table_offsets->roll_rad), bits(o.roll_rad));
  EXPECT_EQ(bits(back.table_offsets->pitch_rad), bits(o.pitch_rad));
  EXPECT_EQ(bits(back.table_offsets->cov(0, 1)), bits(o.cov(0, 1)));
  EXPECT_EQ(bits(back.table_offsets->se[1]), bits(o.se[1]));
  // A file without the table is schema 1 as before: no [table_offsets] written or needed.
  EXPECT_EQ(calibration_toml(test::truth_calibration_file(octa(), 1)).find("[table_offsets]"), std::string::npos);

  const std::string text = calibration_toml(f);
  const auto error_of_text = [](const std::string& t) {
    try {
      (void)parse_calibration_toml(t, "cal.toml");
    } catch (const CalibrationFileError& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  const int roll_line = line_of(text, "roll_rad = ", line_of(text, "[table_offsets]"));
  const std::string roll_text = text.substr(text.find("roll_rad = ", text.find("[table_offsets]")));
  expect_has(error_of_text(replaced(text, roll_text.substr(0, roll_text.find('\n')), "roll_rad = 0.3")),
             "cal.toml:" + std::to_string(roll_line) + ":12: table_offsets.roll_rad: 0.3 rad is more than 10° of table offset");
  expect_has(error_of_text(replaced(text, "[table_offsets]\n", "[table_offsets]\nyaw_rad = 0.0\n")),
             "table_offsets.yaw_rad");
  f.table_offsets->se[0] *= 2.0;
  try {
    validate(f);
    ADD_FAILURE();
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "table_offsets.se[1]");
    expect_has(e.what(), "is not the square root of the covariance's diagonal");
  }
  f.table_offsets->se[0] /= 2.0;
  f.mode = CalibrationMode::kTableFree;
  EXPECT_THROW(validate(f), CalibrationFileError);
}

TEST(CalibrationFile, WriteReplacesAtomicallyAndLeavesNoTemporaryFile) {
  const fs::path dir = temp_dir("atomic");
  const fs::path target = dir / "cal.toml";
  { std::ofstream(target) << "old contents\n"; }
  const CalibrationFile f = test::truth_calibration_file(octa(), 3);
  write_calibration_file(f, target);
  EXPECT_EQ(load_calibration_file(target).channels[2].bias_counts, f.channels[2].bias_counts);
  int entries = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    ++entries;
    EXPECT_EQ(e.path().filename(), "cal.toml");
  }
  EXPECT_EQ(entries, 1);
  // An invalid value is never written: the target keeps its contents.
  CalibrationFile bad = f;
  bad.channels[1].scale_counts_per_mps2 = -1.0;
  try {
    write_calibration_file(bad, target);
    ADD_FAILURE() << "an invalid calibration was written";
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "calibration: channel[2].scale_counts_per_mps2: -1 counts per m/s² must be > 0");
  }
  EXPECT_EQ(load_calibration_file(target).channels[1].scale_counts_per_mps2, f.channels[1].scale_counts_per_mps2);
  // A folder that does not exist is named, with what to do.
  try {
    write_calibration_file(f, dir / "no-such-folder" / "cal.toml");
    ADD_FAILURE() << "wrote into a missing folder";
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "no-such-folder/cal.toml: cannot write the calibration file: cannot create a file in");
    expect_has(e.what(), "choose a folder you can write to");
  }
  fs::remove_all(dir);
}

TEST(CalibrationFile, FromFitCopiesEveryChannelAndTheNoise) {
  // A fit's result (estimators/calibration.hpp) carrying the fixture's values.
  const CalibrationFile truth = test::truth_calibration_file(octa(), 8);
  estimators::CalibrationFit fit;
  fit.quadratic = true;
  for (const CalibrationChannel& ch : truth.channels) {
    estimators::ChannelFit fc;
    fc.scale_counts_per_mps2 = ch.scale_counts_per_mps2;
    fc.bias_counts = ch.bias_counts;
    fc.axis_inB = ch.axis_inB;
    fc.tilt_u_rad = ch.tilt_u_rad;
    fc.tilt_w_rad = ch.tilt_w_rad;
    fc.misalignment_rad = ch.misalignment_rad;
    fc.quadratic_counts_per_mps2_2 = 0.01;
    fc.se = ch.se;
    fc.se.push_back(0.002);
    fc.cov = Eigen::MatrixXd::Zero(5, 5);
    fc.cov.topLeftCorner(4, 4) = ch.cov;
    fc.cov(4, 4) = 0.002 * 0.002;
    fc.residual_rms_counts = 0.7;
    fc.outliers = {3, 17};
    fit.channels.push_back(fc);
  }
  estimators::NoiseModel noise;
  noise.R = truth.R_counts2;
  noise.c = truth.c;
  noise.dof = 12000.0;
  const CalibrationFile f = calibration_from_fit(octa(), fit, noise, truth.provenance);
  ASSERT_EQ(f.channel_count(), 8);
  EXPECT_EQ(f.provenance.block, octa().name());
  EXPECT_EQ(f.channels[4].label, "S3.a");
  EXPECT_EQ(f.channels[4].nominal_axis_inB, octa().axis_inB(4));
  EXPECT_EQ(f.channels[4].scale_counts_per_mps2, truth.channels[4].scale_counts_per_mps2);
  EXPECT_EQ(*f.channels[4].quadratic_counts_per_mps2_2, 0.01);
  EXPECT_EQ(f.channels[4].outlier_count, 2);
  EXPECT_EQ(f.R_dof, 12000.0);
  EXPECT_EQ(f.R_counts2, truth.R_counts2);
  fit.channels.pop_back();
  EXPECT_THROW((void)calibration_from_fit(octa(), fit, noise, truth.provenance), CalibrationFileError);
}

TEST(CalibrationFile, SoftwareVersionAndTimestampHaveTheDocumentedForm) {
  EXPECT_EQ(software_version().rfind("redlab ", 0), 0u) << software_version();
  EXPECT_EQ(utc_timestamp(std::chrono::system_clock::time_point{}), "1970-01-01T00:00:00Z");
  EXPECT_EQ(utc_timestamp(std::chrono::system_clock::time_point{std::chrono::seconds{1740837909}}),
            "2025-03-01T14:05:09Z");
}

// ---------------------------------------------------------------------------------------------
// Refusals: each names file:line:column and the key

class CalibrationFileRefusal : public testing::Test {
 protected:
  const std::string text = calibration_toml(test::truth_calibration_file(octa(), 1));
  /// Line of the second [[channel]] header, and of a key within channel 2.
  int channel2() const { return line_of(text, "[[channel]]", line_of(text, "[[channel]]")); }
  int key_in_channel2(const std::string& key) const { return line_of(text, key, channel2()); }
};

TEST_F(CalibrationFileRefusal, MalformedTomlNamesLineAndColumn) {
  const int line = line_of(text, "plan = ");
  const std::string e = error_of(replaced(text, "plan = \"24\"", "plan = \"24"));
  expect_has(e, "cal.toml:" + std::to_string(line) + ":");
  expect_has(e, "not valid TOML");
}

TEST_F(CalibrationFileRefusal, MissingKeyNamesItsTableAndKey) {
  const int bias = key_in_channel2("bias_counts = ");
  std::string t = text;
  const std::size_t from = t.find("bias_counts = ", t.find("[[channel]]", t.find("[[channel]]") + 1));
  t.erase(from, t.find('\n', from) - from + 1);
  const std::string e = error_of(t);
  // A missing key is reported at its table's header.
  expect_has(e, "cal.toml:" + std::to_string(channel2()) + ":1: channel[2].bias_counts: missing");
  EXPECT_GT(bias, channel2());
  expect_has(error_of(replaced(text, "schema_version = 1\n", "")), "cal.toml:1:1: schema_version: missing");
  std::string no_noise = text.substr(0, text.find("\n[noise]"));
  expect_has(error_of(no_noise), "noise: missing; add a [noise] table");
}

TEST_F(CalibrationFileRefusal, WrongTypeNamesTheValuesPosition) {
  const int line = key_in_channel2("scale_counts_per_mps2 = ");
  const std::string e = error_of(replaced(text, "scale_counts_per_mps2 = ", "scale_counts_per_mps2 = \"fast\" #", line - 1));
  expect_has(e, "cal.toml:" + std::to_string(line) + ":25: channel[2].scale_counts_per_mps2: expected a number");
  const int date = line_of(text, "date = ");
  expect_has(error_of(replaced(text, "date = 2025-03-01T14:05:09Z", "date = \"2025-03-01T14:05:09Z\"")),
             "cal.toml:" + std::to_string(date) + ":8: provenance.date: expected a UTC date-time");
  expect_has(error_of(replaced(text, "date = 2025-03-01T14:05:09Z", "date = 2025-03-01T14:05:09+02:00")),
             "provenance.date: expected a UTC date-time");
  expect_has(error_of(replaced(text, "outliers = 0", "outliers = 0.5", channel2())),
             "cal.toml:" + std::to_string(key_in_channel2("outliers = ")) + ":12: channel[2].outliers: expected an integer");
}

TEST_F(CalibrationFileRefusal, WrongSizesNameTheArray) {
  const int se = key_in_channel2("se = ");
  const std::size_t at = text.find("se = [", text.find("[[channel]]", text.find("[[channel]]") + 1));
  std::string t = text;
  t.replace(at, t.find(']', at) - at + 1, "se = [1.0, 0.05, 0.0002]");
  const std::string e = error_of(t);
  expect_has(e, "cal.toml:" + std::to_string(se) + ":6: channel[2].se: channel S1.b: 3 standard errors given; give 4");
  // R with a row too short, and one channel too few in c.
  const int r1 = line_of(text, "  [", line_of(text, "R_counts2 = "));
  std::string short_row = text;
  const std::size_t row = short_row.find('[', short_row.find("R_counts2 = [") + 13);
  short_row.insert(row + 1, "1.0, ");
  expect_has(error_of(short_row), "cal.toml:" + std::to_string(r1) + ":3: noise.R_counts2[1]: row 1 has 9 entries");
  const std::size_t c_at = text.find("\nc = [");
  std::string short_c = text;
  short_c.replace(c_at, short_c.find(']', c_at) - c_at + 1, "\nc = [1.1, 1.1]");
  expect_has(error_of(short_c), "noise.c: 2 entries for 8 channels");
  // One [[channel]] table too few: R is then the wrong size for the channels.
  std::string seven = text;
  const std::size_t last = seven.rfind("[[channel]]");
  seven.erase(last, seven.find("\n[noise]") - last);
  expect_has(error_of(seven), "noise.R_counts2: R is 8×8 for 7 channels");
}

TEST_F(CalibrationFileRefusal, RThatIsNotSymmetricPositiveDefiniteIsRefused) {
  // Channels 1 and 2 correlated beyond 1: symmetric but indefinite. The [noise] table of that R
  // replaces the good one in the text.
  CalibrationFile f = test::truth_calibration_file(octa(), 1);
  f.R_counts2(0, 1) = f.R_counts2(1, 0) = std::sqrt(f.R_counts2(0, 0) * f.R_counts2(1, 1)) * 1.5;
  const std::string bad_noise = [&] {
    // calibration_toml refuses to write it, so spell the matrix out as the writer would.
    std::string rows = "R_counts2 = [\n";
    for (int i = 0; i < 8; ++i) {
      rows += "  [";
      for (int j = 0; j < 8; ++j) rows += (j > 0 ? ", " : "") + toml_float(f.R_counts2(i, j));
      rows += "],\n";
    }
    return rows + "]";
  }();
  std::string bad = text;
  const std::size_t r = bad.find("R_counts2 = [");
  bad.replace(r, bad.find("\ndof = ", r) - r, bad_noise);
  const int line = line_of(bad, "R_counts2 = ");
  const std::string e = error_of(bad);
  expect_has(e, "cal.toml:" + std::to_string(line) + ":13: noise.R_counts2: R is not positive definite");
  expect_has(e, "redlab noise");
  // Asymmetric beyond 1e-12 of the largest entry.
  CalibrationFile g = test::truth_calibration_file(octa(), 1);
  g.R_counts2(2, 5) += 1e-3 * g.R_counts2(2, 2);
  try {
    validate(g);
    ADD_FAILURE() << "asymmetric R accepted";
  } catch (const CalibrationFileError& e2) {
    expect_has(e2.what(), "calibration: noise.R_counts2[3][6]: R is not symmetric");
  }
}

TEST_F(CalibrationFileRefusal, ANewerSchemaNamesTheVersionThisBuildReads) {
  const int line = line_of(text, "schema_version = ");
  const std::string e = error_of(replaced(text, "schema_version = 1", "schema_version = 2\nfuture_key = 3"));
  expect_has(e, "cal.toml:" + std::to_string(line) + ":18: schema_version: version 2 is newer than this build of "
                "RedLab reads (version 1); use a newer RedLab, or recalibrate with this one");
}

TEST_F(CalibrationFileRefusal, RangesAreCheckedWithTheKeyAndChannel) {
  const int scale = key_in_channel2("scale_counts_per_mps2 = ");
  const std::string k = text.substr(text.find("scale_counts_per_mps2 = ", text.find("[[channel]]", text.find("[[channel]]") + 1)));
  const std::string k_line = k.substr(0, k.find('\n'));
  expect_has(error_of(replaced(text, k_line, "scale_counts_per_mps2 = 0.0")),
             "cal.toml:" + std::to_string(scale) + ":25: channel[2].scale_counts_per_mps2: 0 counts per m/s² must be > 0");
  // A non-unit axis.
  CalibrationFile f = test::truth_calibration_file(octa(), 1);
  f.channels[3].axis_inB *= 1.001;
  try {
    validate(f);
    ADD_FAILURE();
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "channel[4].axis_inB: channel S2.b: |n| = 1.001 is not 1 within 1e-6");
  }
  // A negative standard error.
  f = test::truth_calibration_file(octa(), 1);
  f.channels[0].se[2] = -1e-4;
  try {
    validate(f);
    ADD_FAILURE();
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "channel[1].se[3]: -1e-04 must be ≥ 0");
  }
  // A misalignment that the axes contradict.
  f = test::truth_calibration_file(octa(), 1);
  f.channels[6].misalignment_rad += 1e-3;
  try {
    validate(f);
    ADD_FAILURE();
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "channel[7].misalignment_rad: channel S4.a:");
  }
  // An unknown key, anywhere.
  const int label = key_in_channel2("label = ");
  expect_has(error_of(replaced(text, "label = ", "lable = 1\nlabel = ", label - 1)),
             "cal.toml:" + std::to_string(label) + ":1: channel[2].lable: unknown key");
  // Bias instability without its τ.
  f = test::truth_calibration_file(octa(), 1);
  f.channels[0].noise.bias_instability_ug = 10.0;
  try {
    validate(f);
    ADD_FAILURE();
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "channel[1].noise.bias_instability_ug: bias_instability_ug and bias_instability_tau_s go together");
  }
}

TEST(CalibrationFile, MissingFileIsNamedWithWhatToDo) {
  try {
    (void)load_calibration_file("/nonexistent/cal.toml");
    ADD_FAILURE();
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "/nonexistent/cal.toml: cannot open the calibration file (no such file)");
    expect_has(e.what(), "redlab calibrate");
  }
}

// ---------------------------------------------------------------------------------------------
// The block check

TEST(CalibrationFile, ItIsRefusedForAnotherBlockNamingBlockAndChannel) {
  CalibrationFile f = test::truth_calibration_file(octa(), 1);
  f.path = "octa.toml";
  check_against(f, octa());  // its own block: accepted
  const estimators::Block cone = estimators::make_preset("n6-cone");
  try {
    check_against(f, cone);
    ADD_FAILURE();
  } catch (const CalibrationMismatchError& e) {
    expect_has(e.what(), "calibration file octa.toml does not fit block 'n6-cone': made for block 'n4-octa:45', not for "
                         "block 'n6-cone'");
  }
  // Same name and labels, one axis moved: the channel is named.
  std::vector<Vec3> axes;
  for (int c = 0; c < octa().channel_count(); ++c) axes.push_back(octa().axis_inB(c));
  const Eigen::AngleAxisd turn(0.01, octa().axis_inB(6).cross(octa().axis_inB(7)).normalized());
  axes[6] = turn * axes[6];
  axes[7] = turn * axes[7];
  const estimators::Block moved(octa().name(), axes, octa().sensors());
  try {
    check_against(f, moved);
    ADD_FAILURE();
  } catch (const CalibrationMismatchError& e) {
    expect_has(e.what(), "channel S4.a of block 'n4-octa:45': the file's nominal axis");
    expect_has(e.what(), "0.57295779");  // 0.01 rad in degrees
  }
  // Same name, sensors renamed.
  std::vector<estimators::Sensor> sensors = octa().sensors();
  sensors[1].name = "left";
  const estimators::Block renamed(octa().name(), octa_axes(), sensors);
  try {
    check_against(f, renamed);
    ADD_FAILURE();
  } catch (const CalibrationMismatchError& e) {
    expect_has(e.what(), "channel 3 is 'S2.a' in the file but 'left.a' in block 'n4-octa:45'");
  }
}

// ---------------------------------------------------------------------------------------------
// Applying

TEST(CalibrationApply, TruthFileConvertsBoardCountsAsTheSimulatorsTruthDoes) {
  const std::uint64_t seed = 11;
  const std::vector<SensorModel> models(4, SensorModel::kAdxl203);
  const SimTruthCalibration truth = sim_truth_calibration(octa(), models, seed, SimRigConfig{}.temperature_degC);
  // Through the file text, as `redlab run --cal` reads it.
  const CalibrationFile f = parse_calibration_toml(calibration_toml(test::truth_calibration_file(octa(), seed)), "t.toml");
  const AppliedCalibration cal = apply_calibration(f, octa());

  SensorBoardConfig board_config;
  board_config.seed = seed;
  SensorBoardModel board(octa(), models, board_config);
  daq::RawSample raw;
  // Two roundings separate them (k = 1/scale in the file, 1/k when applied): ≤ 1 ulp of the scale
  // each, so the readings agree to a few ulp of their size (≤ 20 m/s²), 1e-14 m/s².
  double worst = 0.0;
  for (int k = 0; k < 200; ++k) {
    const Vec3 f_inB = kGravity * Vec3(std::sin(0.05 * k), std::cos(0.03 * k), 0.5).normalized();
    ASSERT_EQ(board.sample(f_inB, SimRigConfig{}.temperature_degC, 0.01, raw), SampleStatus::kOk);
    for (int c = 0; c < 8; ++c) {
      const auto i = static_cast<std::size_t>(c);
      worst = std::max(worst, std::abs(cal.conversion[i].to_mps2(raw.counts[i]) - truth.conversion[i].to_mps2(raw.counts[i])));
    }
  }
  EXPECT_LE(worst, 1e-14);
  for (int c = 0; c < 8; ++c) {
    EXPECT_LE((cal.block.axis_inB(c) - truth.block.axis_inB(c)).norm(), 1e-15) << c;
  }
  EXPECT_NEAR(cal.largest_axis_change_rad, truth.largest_axis_change_rad, 1e-12);
  // R in (m/s²)²: R_counts2 = R·k_i·k_j in the fixture, back through /(k_i·k_j): a few ulp.
  const MatNN diff = cal.noise.R() - truth.noise.R();
  EXPECT_LE(diff.cwiseAbs().maxCoeff(), 1e-14 * truth.noise.R().cwiseAbs().maxCoeff());
  // c = (1+ρ)/(1−ρ) of the output filter's ρ at 100 Hz, back to ρ.
  EXPECT_NEAR(cal.noise_correlation, nominal_noise_correlation(octa(), models, 100.0), 1e-12);
  EXPECT_EQ(cal.block.name(), octa().name());
}

TEST(CalibrationApply, QuadraticTermIsInvertedExactly) {
  CalibrationFile f = test::truth_calibration_file(octa(), 2);
  CalibrationChannel& ch = f.channels[0];
  ch.quadratic_counts_per_mps2_2 = 0.004 * ch.scale_counts_per_mps2 / kGravity;  // 0.4 % of reading at 1 g
  ch.se.push_back(1e-3);
  Eigen::MatrixXd cov = Eigen::MatrixXd::Zero(5, 5);
  cov.topLeftCorner(4, 4) = ch.cov;
  cov(4, 4) = 1e-6;
  ch.cov = cov;
  const AppliedCalibration cal = apply_calibration(f, octa());
  const NominalConversion& conv = cal.conversion[0];
  const double k = ch.scale_counts_per_mps2;
  const double q = *ch.quadratic_counts_per_mps2_2;
  const double b = ch.bias_counts;
  // Over ±1.7 g (the element's range) the returned s satisfies the model to rounding: the
  // residual of k·s + q·s² + b − counts is a few ulp of the counts (≤ 4096).
  for (int counts = static_cast<int>(b - 1.7 * kGravity * k); counts <= static_cast<int>(b + 1.7 * kGravity * k);
       counts += 7) {
    const double s = conv.to_mps2(counts);
    EXPECT_NEAR(k * s + q * s * s + b, counts, 1e-9) << counts;
  }
  // The other channels are linear and exactly the linear formula.
  EXPECT_EQ(cal.conversion[1].quadratic_per_mps2, 0.0);
  EXPECT_EQ(cal.conversion[1].to_mps2(2500), cal.conversion[1].scale_mps2_per_count * (2500.0 - cal.conversion[1].offset_counts));
}

TEST(CalibrationApply, NoiseCorrelationIsTheLargestChannelsAr1Coefficient) {
  CalibrationFile f = test::truth_calibration_file(octa(), 2);
  f.c = VecN::Constant(8, 1.0);
  f.c(3) = 3.0;   // ρ = 0.5
  f.c(5) = 1.5;   // ρ = 0.2
  EXPECT_NEAR(apply_calibration(f, octa()).noise_correlation, 0.5, 1e-15);
  f.c = VecN::Constant(8, 0.8);  // anti-correlated noise: the detector's sums need no widening
  EXPECT_EQ(apply_calibration(f, octa()).noise_correlation, 0.0);
}

TEST(CalibrationApply, DualAxesFarFromOrthogonalAreRefusedNamingTheBlock) {
  CalibrationFile f = test::truth_calibration_file(octa(), 2);
  // Turn S1.b 20° towards S1.a: |n_a·n_b| = sin 20° = 0.34 > 0.2.
  CalibrationChannel& b = f.channels[1];
  const Vec3 a = f.channels[0].axis_inB;
  b.axis_inB = (std::cos(20.0 * kDegToRad) * b.axis_inB + std::sin(20.0 * kDegToRad) * a).normalized();
  const auto [u, w] = test::fixture_tilt_basis(b.nominal_axis_inB);
  const Vec3 t = b.axis_inB / b.axis_inB.dot(b.nominal_axis_inB) - b.nominal_axis_inB;
  b.tilt_u_rad = t.dot(u);
  b.tilt_w_rad = t.dot(w);
  b.misalignment_rad = std::atan2(b.axis_inB.cross(b.nominal_axis_inB).norm(), b.axis_inB.dot(b.nominal_axis_inB));
  validate(f);  // a valid file …
  try {
    (void)apply_calibration(f, octa());  // … that does not make a valid block
    ADD_FAILURE();
  } catch (const CalibrationFileError& e) {
    expect_has(e.what(), "the calibrated axes do not make a valid block 'n4-octa:45'");
  }
}

// ---------------------------------------------------------------------------------------------
// Wiring: the session set-up and the rig file

TEST(CalibrationSession, SimulatedSessionUsesTheFileAndRefusesMismatchAndNominal) {
  const fs::path dir = temp_dir("session");
  write_calibration_file(test::truth_calibration_file(octa(), 5), dir / "octa.toml");
  write_calibration_file(test::truth_calibration_file(estimators::make_preset("n6-cone"), 5), dir / "cone.toml");

  SimBenchOptions o;
  o.seed = 5;
  o.unit_spread = true;
  o.calibration = (dir / "octa.toml").string();
  const SessionConfig c = simulated_session_config(o);
  const SimTruthCalibration truth = sim_truth_calibration(octa(), std::vector<SensorModel>(4, SensorModel::kAdxl203), 5,
                                                          SimRigConfig{}.temperature_degC);
  for (int ch = 0; ch < 8; ++ch) {
    const auto i = static_cast<std::size_t>(ch);
    EXPECT_NEAR(c.pipeline.conversion[i].to_mps2(3000), truth.conversion[i].to_mps2(3000), 1e-14);
    EXPECT_LE((c.pipeline.block.axis_inB(ch) - truth.block.axis_inB(ch)).norm(), 1e-15);
  }
  // The estimators and the detector get the file's R through the pipeline's noise.
  EXPECT_LE((c.pipeline.noise.R() - truth.noise.R()).cwiseAbs().maxCoeff(), 1e-14 * truth.noise.R().maxCoeff());
  expect_has(c.calibration_text, "calibration file " + (dir / "octa.toml").string());
  expect_has(c.calibration_text, "2025-03-01T14:05:09Z");

  o.calibration = (dir / "cone.toml").string();
  try {
    (void)simulated_session_config(o);
    ADD_FAILURE();
  } catch (const SessionSetupError& e) {
    expect_has(e.what(), "--cal: calibration file " + (dir / "cone.toml").string() +
                             " does not fit block 'n4-octa:45': made for block 'n6-cone'");
  }
  o.calibration = (dir / "octa.toml").string();
  o.nominal = true;
  try {
    (void)simulated_session_config(o);
    ADD_FAILURE();
  } catch (const SessionSetupError& e) {
    expect_has(e.what(), "--cal and --nominal exclude each other");
  }
  // At another rate the file's c does not hold: the detector uses the filter's ρ and says so.
  o.nominal = false;
  o.rate_Hz = 500.0;
  const SessionConfig fast = simulated_session_config(o);
  EXPECT_NEAR(fast.pipeline.bank.fdi.noise_correlation,
              nominal_noise_correlation(octa(), std::vector<SensorModel>(4, SensorModel::kAdxl203), 500.0), 1e-15);
  expect_has(fast.calibration_text, "measured at 100 Hz");
  fs::remove_all(dir);
}

const std::string kRigText = R"(block = "n4-octa"
calibration = "cals/octa.toml"
[sensor_board]
transport = "serial"
device = "/dev/ttyUSB0"
model = "adxl203"
[table]
modbus = "tcp"
host = "127.0.0.1"
)";

TEST(CalibrationSession, RigFileKeyIsRelativeToTheRigFileAndTheOptionOverridesIt) {
  const fs::path dir = temp_dir("rigkey");
  fs::create_directories(dir / "cals");
  write_calibration_file(test::truth_calibration_file(octa(), 6), dir / "cals" / "octa.toml");
  CalibrationFile other = test::truth_calibration_file(octa(), 9);
  other.provenance.date_utc = "2025-04-02T08:00:00Z";
  write_calibration_file(other, dir / "later.toml");
  { std::ofstream(dir / "bench.toml") << kRigText; }
  const RigFile rig = load_rig_file(dir / "bench.toml");
  EXPECT_EQ(rig.calibration, dir / "cals/octa.toml");
  EXPECT_EQ(rig.calibration_where, (dir / "bench.toml").string() + ":2");

  const SessionConfig from_key = rig_session_config(rig);
  expect_has(from_key.calibration_text, "cals/octa.toml");
  expect_has(from_key.calibration_text, "assumes the board runs at the calibration's 100 Hz");
  EXPECT_GT(from_key.pipeline.bank.fdi.noise_correlation, 0.0);
  const SessionConfig from_option = rig_session_config(rig, (dir / "later.toml").string());
  expect_has(from_option.calibration_text, "later.toml");
  expect_has(from_option.calibration_text, "2025-04-02T08:00:00Z");

  // A broken file behind the key is reported at the rig file's line, then the file's own message.
  { std::ofstream(dir / "cals" / "octa.toml") << "schema_version = 1\nmode = \"table\"\n"; }
  try {
    (void)rig_session_config(rig);
    ADD_FAILURE();
  } catch (const SessionSetupError& e) {
    expect_has(e.what(), (dir / "bench.toml").string() + ":2: calibration: " + (dir / "cals/octa.toml").string() +
                             ":1:1: provenance: missing");
  }
  // Without the key: nominal.
  const RigFile plain = parse_rig_toml(replaced(kRigText, "calibration = \"cals/octa.toml\"\n", ""), "p.toml", dir);
  EXPECT_TRUE(plain.calibration.empty());
  expect_has(rig_session_config(plain).calibration_text, "nominal conversion");
  // The key inside a table is refused with where it belongs.
  try {
    (void)parse_rig_toml(kRigText + "calibration = \"x.toml\"\n", "p.toml", dir);
    ADD_FAILURE();
  } catch (const RigFileError& e) {
    expect_has(e.what(), "p.toml:10: table.calibration: calibration is a top-level key");
  }
  fs::remove_all(dir);
}

TEST(CalibrationSession, TheRigFilesRateSetsThePeriodAndTheDetectorsCorrelation) {
  // rate_hz = 500 with a calibration made at 100 Hz: the calibration's c does not hold at 500 Hz,
  // so the detector takes the sensors' filter figure there; at 100 Hz it takes the file's. Without
  // a calibration the rate still sets the period and the filter figure (before: 0 Hz, ρ = 0).
  const fs::path dir = temp_dir("rigrate");
  fs::create_directories(dir / "cals");
  write_calibration_file(test::truth_calibration_file(octa(), 6), dir / "cals" / "octa.toml");
  const std::string with_rate = replaced(kRigText, "model = \"adxl203\"\n", "model = \"adxl203\"\nrate_hz = 500\n");
  ASSERT_NE(with_rate, kRigText);
  const RigFile fast = parse_rig_toml(with_rate, (dir / "bench.toml").string(), dir);
  const std::vector<SensorModel> models(4, SensorModel::kAdxl203);
  const SessionConfig c = rig_session_config(fast);
  EXPECT_EQ(c.rate_Hz, 500.0);
  EXPECT_DOUBLE_EQ(c.pipeline.nominal_sample_period_s, 1.0 / 500.0);
  EXPECT_DOUBLE_EQ(c.pipeline.bank.fdi.noise_correlation, nominal_noise_correlation(octa(), models, 500.0));
  expect_has(c.calibration_text, "measured at 100 Hz, so the detector uses the sensors' filter figure at the board's 500 Hz");
  const RigFile plain = parse_rig_toml(replaced(with_rate, "calibration = \"cals/octa.toml\"\n", ""), "p.toml", dir);
  const SessionConfig n = rig_session_config(plain);
  EXPECT_EQ(n.rate_Hz, 500.0);
  EXPECT_DOUBLE_EQ(n.pipeline.bank.fdi.noise_correlation, nominal_noise_correlation(octa(), models, 500.0));
  const RigFile same = parse_rig_toml(replaced(with_rate, "rate_hz = 500", "rate_hz = 100"), "p.toml", dir);
  const SessionConfig s = rig_session_config(same);
  EXPECT_EQ(s.rate_Hz, 100.0);
  EXPECT_DOUBLE_EQ(s.pipeline.bank.fdi.noise_correlation,
                   apply_calibration(load_calibration_file(dir / "cals" / "octa.toml"), octa()).noise_correlation);
  fs::remove_all(dir);
}

// ---------------------------------------------------------------------------------------------
// Diff and the misalignment's standard error

TEST(CalibrationDiff, AShiftBeyondThreeSigmaIsFlaggedAndACopyIsNot) {
  const CalibrationFile a = test::truth_calibration_file(octa(), 4);
  const CalibrationDiff same = diff_calibrations(a, a);
  EXPECT_EQ(same.flagged, 0);
  EXPECT_EQ(same.changes.size(), 32u);  // 8 channels × (k, b, tilt u, tilt w)
  for (const ParameterChange& c : same.changes) {
    ASSERT_TRUE(c.z.has_value());
    EXPECT_EQ(*c.z, 0.0);
  }
  CalibrationFile b = a;
  b.channels[2].bias_counts += 5.0 * std::sqrt(2.0) * test::kFixtureBiasSe_counts;  // z = 5 exactly
  b.channels[5].scale_counts_per_mps2 *= 1.0 + 2.0 * test::kFixtureScaleSeRel;       // z ≈ 1.4: not flagged
  const CalibrationDiff d = diff_calibrations(a, b);
  EXPECT_EQ(d.flagged, 1);
  const ParameterChange& bias = d.changes[2 * 4 + estimators::kBias];
  EXPECT_EQ(bias.label, "S2.a");
  EXPECT_EQ(bias.parameter, estimators::kBias);
  EXPECT_NEAR(*bias.z, 5.0, 1e-9);
  EXPECT_TRUE(bias.flagged);
  const ParameterChange& scale = d.changes[5 * 4 + estimators::kScale];
  EXPECT_NEAR(*scale.z, 2.0 / std::sqrt(2.0), 1e-3);
  EXPECT_FALSE(scale.flagged);

  CalibrationFile cone = test::truth_calibration_file(estimators::make_preset("n6-cone"), 4);
  EXPECT_THROW((void)diff_calibrations(a, cone), CalibrationMismatchError);
}

TEST(CalibrationDiff, MisalignmentStandardErrorMatchesANumericalGradient) {
  CalibrationChannel ch = test::truth_calibration_file(octa(), 4).channels[0];
  ch.tilt_u_rad = 0.012;
  ch.tilt_w_rad = -0.007;
  ch.cov(2, 2) = 4e-8;
  ch.cov(3, 3) = 9e-8;
  ch.cov(2, 3) = ch.cov(3, 2) = -1.5e-8;
  // Central differences of atan(|t|) at |t| = 0.014 rad: truncation f‴·h²/6 with f‴ ≈ 3·u·w²/|t|⁵
  // ≈ 3e3 gives 6e-12 at h = 1e-7, rounding ε·f/h ≈ 1e-16·0.014/1e-7 ≈ 1.4e-11: 1e-9 relative holds.
  const auto angle = [](double u, double w) { return std::atan(std::hypot(u, w)); };
  const double h = 1e-7;
  const Eigen::Vector2d g((angle(ch.tilt_u_rad + h, ch.tilt_w_rad) - angle(ch.tilt_u_rad - h, ch.tilt_w_rad)) / (2 * h),
                          (angle(ch.tilt_u_rad, ch.tilt_w_rad + h) - angle(ch.tilt_u_rad, ch.tilt_w_rad - h)) / (2 * h));
  const Eigen::Matrix2d S = ch.cov.block<2, 2>(2, 2);
  EXPECT_NEAR(misalignment_se_rad(ch), std::sqrt(g.dot(S * g)), 1e-9 * std::sqrt(g.dot(S * g)));
  // At zero tilt: the worst direction's spread, √(largest eigenvalue).
  ch.tilt_u_rad = ch.tilt_w_rad = 0.0;
  const double lmax = Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(S).eigenvalues().maxCoeff();
  EXPECT_NEAR(misalignment_se_rad(ch), std::sqrt(lmax), 1e-15);
}

}  // namespace
}  // namespace redlab::rig
