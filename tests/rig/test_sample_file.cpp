// Sample files (sample_file.hpp): CSV and whitespace-separated text with and without a header,
// comments, CRLF and a byte-order mark; the sample rate and its jitter; every refusal with its
// file:line:column; reading from disk; and a round trip through the still-interval detector.

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <string>

#include <unistd.h>

#include "redlab/estimators/random.hpp"
#include "redlab/estimators/table_free_calibration.hpp"
#include "redlab/rig/sample_file.hpp"

namespace redlab::rig {
namespace {

std::string error_of(const std::string& text, const SampleFileOptions& options = {}) {
  try {
    parse_sample_text(text, "rec.csv", options);
  } catch (const SampleFileError& e) {
    return e.what();
  }
  return "no error";
}

TEST(SampleFile, ReadsCsvWithHeaderCommentsCrlfAndByteOrderMark) {
  const std::string text =
      "\xEF\xBB\xBF# exported by the logger\r\n"
      "time_s, \"ax\", ay,az\r\n"
      "\r\n"
      "0.00, 32768, 32000.5, -1.5e3  # first\r\n"
      "0.01,32769,32001,-1500\r\n"
      "  0.02 , +32770 , 32002 , -1.499e3\r\n";
  const SampleRecording r = parse_sample_text(text, "rec.csv");
  EXPECT_EQ(r.time_name, "time_s");
  ASSERT_EQ(r.channel_names, (std::vector<std::string>{"ax", "ay", "az"}));
  ASSERT_EQ(r.channel_count(), 3);
  ASSERT_EQ(r.sample_count(), 3);
  EXPECT_EQ(r.time_s, (std::vector<double>{0.0, 0.01, 0.02}));
  EXPECT_EQ(r.line, (std::vector<int>{4, 5, 6}));
  EXPECT_EQ(r.samples(0, 0), 32768.0);
  EXPECT_EQ(r.samples(1, 0), 32000.5);
  EXPECT_EQ(r.samples(2, 0), -1500.0);
  EXPECT_EQ(r.samples(0, 2), 32770.0);
  EXPECT_EQ(r.samples(2, 2), -1499.0);
  // 0.01 and 0.02 − 0.01 differ in the last bits only.
  EXPECT_NEAR(r.sample_rate_Hz, 100.0, 1e-9);
  EXPECT_LT(r.interval_deviation_max, 1e-12);
}

TEST(SampleFile, ReadsWhitespaceSeparatedTextWithoutHeader) {
  const std::string text =
      "# t  x  y\n"
      "1.000\t0.5   -0.25\n"
      "1.002 \t 0.51\t-0.26   # trailing comment\n"
      "\t1.004 0.52 -0.27\n"
      "1.006 0.53 -0.28";  // no final newline
  const SampleRecording r = parse_sample_text(text, "rec.txt");
  EXPECT_EQ(r.time_name, "");
  EXPECT_EQ(r.channel_names, (std::vector<std::string>{"ch1", "ch2"}));
  ASSERT_EQ(r.sample_count(), 4);
  EXPECT_EQ(r.samples(1, 3), -0.28);
  EXPECT_NEAR(r.sample_rate_Hz, 500.0, 1e-6);
  EXPECT_NEAR(r.median_interval_s, 0.002, 1e-12);
}

TEST(SampleFile, MeasuresTheJitterOfTheTimeStamps) {
  // Host time stamps: 10 ms ± 1 ms, alternating.
  std::string text = "t,a\n";
  double t = 0.0;
  for (int k = 0; k < 101; ++k) {
    text += std::to_string(t) + "," + std::to_string(k) + "\n";
    t += k % 2 == 0 ? 0.011 : 0.009;
  }
  const SampleRecording r = parse_sample_text(text, "rec.csv");
  // std::to_string writes 6 decimals: the steps are 0.011 and 0.009 to 1e-6.
  EXPECT_NEAR(r.interval_deviation_max, 0.1, 2e-4);
  EXPECT_NEAR(r.interval_jitter_rms, 0.1, 2e-4);
  EXPECT_NEAR(r.sample_rate_Hz, 100.0, 0.05);
}

TEST(SampleFile, RefusesMalformedFilesNamingLineAndColumn) {
  // Wrong column counts: too many (the first extra field's column) and too few (after the last).
  EXPECT_EQ(error_of("t,a,b\n0,1,2\n0.1,1,2,3\n"),
            "rec.csv:3:9: 4 columns, expected 3 (the time and 2 channels, as on line 2)");
  EXPECT_EQ(error_of("t,a,b\n0,1,2\n0.1,1\n"),
            "rec.csv:3:6: 2 columns, expected 3 (the time and 2 channels, as on line 2)");
  // Not a number, with the column and the channel's name.
  EXPECT_EQ(error_of("t,ax,ay\n0,1,2\n0.1,1,2x\n"),
            "rec.csv:3:7: '2x' is not a number (column 3 ('ay')); only the first content line may be a header");
  EXPECT_EQ(error_of("0 1 2\n0.1 1 abc\n"),
            "rec.csv:2:7: 'abc' is not a number (column 3 (channel 2)); only the first content line may be a "
            "header");
  EXPECT_EQ(error_of("0,1,2\n0.1,nan,2\n"),
            "rec.csv:2:5: 'nan' is not a finite number (column 2 (channel 1)); remove or repair the sample");
  EXPECT_EQ(error_of("0,1,2\n0.1,,2\n"),
            "rec.csv:2:5: empty field (column 2 (channel 1)); every column of a sample needs a number");
  EXPECT_EQ(error_of("0,1,2\n0.1 1 2\n"),
            "rec.csv:2:1: '0.1 1 2' holds spaces: the file is comma-separated (line 1), so separate every column "
            "with a comma");
  // Time not increasing: repeated and decreasing.
  EXPECT_EQ(error_of("t,a\n0,1\n0.01,1\n0.01,2\n"),
            "rec.csv:4:1: time 0.01 s is not after the previous sample's 0.01 s (line 3); times must increase: sort "
            "the file or remove the repeated sample");
  EXPECT_EQ(error_of("t,a\n0.02,1\n# gap\n0.01,2\n"),
            "rec.csv:4:1: time 0.01 s is not after the previous sample's 0.02 s (line 2); times must increase: sort "
            "the file or remove the repeated sample");
  // A gap: one sample missing doubles a step.
  EXPECT_EQ(error_of("t,a\n0,1\n1,1\n2,1\n4,1\n5,1\n"),
            "rec.csv:5:1: the time step from the previous sample (line 4) is 2 s, 100 % off the median step 1 s "
            "(allowed 50 %): a gap or a change of rate; the still-interval detection needs a uniform rate, so split "
            "the file there or resample it");
  SampleFileOptions lenient;
  lenient.max_interval_deviation = std::numeric_limits<double>::infinity();
  EXPECT_EQ(error_of("t,a\n0,1\n1,1\n2,1\n4,1\n5,1\n", lenient), "no error");
  // Header and data disagree; headers alone; too little data.
  EXPECT_EQ(error_of("t,ax,ay\n0,1\n"),
            "rec.csv:2:1: 2 columns, but the header (line 1) names 3; give one name per column, the time first");
  EXPECT_EQ(error_of("t,,ay\n0,1,2\n"), "rec.csv:1:3: empty column name in the header; name every column, the time first");
  EXPECT_EQ(error_of("# nothing\n\n  \n"),
            "rec.csv: no samples (only comments and blank lines); a sample file has one line per sample: the time "
            "(s), then one column per channel");
  EXPECT_EQ(error_of("time,a\n"),
            "rec.csv: no samples (only a header, comments and blank lines); a sample file has one line per sample: "
            "the time (s), then one column per channel");
  EXPECT_EQ(error_of("t,a\n\n0,1\n"),
            "rec.csv:3:1: only one sample; the sample rate needs at least two (and a calibration many more)");
  EXPECT_EQ(error_of("0\n1\n"),
            "rec.csv:1:1: only 1 column; a sample file has the time (s) and then one column per channel");
  SampleFileOptions bad;
  bad.max_interval_deviation = 0.0;
  EXPECT_EQ(error_of("0,1\n1,1\n", bad),
            "rec.csv: max_interval_deviation = 0 must be positive (+inf accepts any increasing times)");
}

TEST(SampleFile, LoadsFromDiskAndNamesAMissingFile) {
  // Per process: the plain and sanitizer builds may run this test at the same time.
  const std::filesystem::path dir =
      std::filesystem::temp_directory_path() / ("redlab_test_sample_file_" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  const std::filesystem::path path = dir / "still.csv";
  {
    std::ofstream out(path);
    out << "t,a,b\n0,1,2\n0.5,1.5,2.5\n1.0,2,3\n";
  }
  const SampleRecording r = load_sample_file(path);
  EXPECT_EQ(r.source, path.string());
  EXPECT_EQ(r.sample_count(), 3);
  EXPECT_NEAR(r.sample_rate_Hz, 2.0, 1e-12);
  {
    std::ofstream out(path);
    out << "t,a\n0,1\n0.5,x\n";
  }
  try {
    load_sample_file(path);
    FAIL() << "expected an error";
  } catch (const SampleFileError& e) {
    EXPECT_EQ(std::string(e.what()).rfind(path.string() + ":3:5: 'x' is not a number", 0), 0U) << e.what();
  }
  std::filesystem::remove_all(dir);
  try {
    load_sample_file(dir / "missing.csv");
    FAIL() << "expected an error";
  } catch (const SampleFileError& e) {
    EXPECT_NE(std::string(e.what()).find("missing.csv: cannot open the sample file (no such file)"),
              std::string::npos)
        << e.what();
  }
}

TEST(SampleFile, ARecordingWrittenAsCsvCalibratesLikeTheOriginal) {
  // Three still orientations of a triad, 3 s each at 100 Hz, joined by 1 s ramps, written with
  // the time column and read back: the detector finds the same intervals and means.
  const auto block = estimators::make_preset("triad");
  estimators::SimRng rng(7);
  const std::vector<Vec3> f{kGravity * Vec3::UnitZ(), kGravity * Vec3::UnitX(), kGravity * Vec3(0, 1, 1).normalized()};
  Eigen::MatrixXd x(3, 1100);
  std::string text = "time_s,x,y,z\n";
  for (Eigen::Index t = 0; t < x.cols(); ++t) {
    const Eigen::Index seg = t / 400;
    const Eigen::Index phase = t % 400;
    Vec3 ft = f[static_cast<std::size_t>(seg)];
    if (phase >= 300 && seg + 1 < 3) {
      const double s = static_cast<double>(phase - 300) / 100.0;
      ft = kGravity * ((1.0 - s) * f[static_cast<std::size_t>(seg)] + s * f[static_cast<std::size_t>(seg) + 1]).normalized();
    }
    char buf[128];
    x.col(t) = 1044.0 * (block.N() * ft);
    for (int i = 0; i < 3; ++i) {
      x(i, t) = std::round(x(i, t) + 32768.0 + 10.0 * rng.normal());  // ADC counts
    }
    std::snprintf(buf, sizeof buf, "%.2f,%.0f,%.0f,%.0f\n", static_cast<double>(t) / 100.0, x(0, t), x(1, t), x(2, t));
    text += buf;
  }
  const SampleRecording r = parse_sample_text(text, "triad.csv");
  ASSERT_EQ(r.sample_count(), 1100);
  EXPECT_EQ(r.samples, x);
  EXPECT_NEAR(r.sample_rate_Hz, 100.0, 1e-6);
  const auto a = estimators::detect_still_intervals(r.samples, r.sample_rate_Hz);
  const auto b = estimators::detect_still_intervals(x, 100.0);
  ASSERT_EQ(a.intervals.size(), 3U);
  ASSERT_EQ(b.intervals.size(), 3U);
  for (std::size_t k = 0; k < 3; ++k) {
    EXPECT_EQ(a.intervals[k].begin, b.intervals[k].begin);
    EXPECT_EQ(a.intervals[k].mean, b.intervals[k].mean);
  }
}

}  // namespace
}  // namespace redlab::rig
