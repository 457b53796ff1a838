// Study files: every built-in study parses and validates; bad files are refused naming the file,
// the line and the field; the table profile is the table's own gravity projection; and the
// thread pool gives the same numbers on 1 and 2 threads.

#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>

#include <unistd.h>

#include <gtest/gtest.h>

#include "redlab/estimators/study.hpp"
#include "redlab/rig/study_file.hpp"
#include "redlab/rig/table_kinematics.hpp"

namespace redlab::rig {
namespace {

/// The error text a study source gives, or "" if it parses.
std::string error_of(const std::string& text) {
  try {
    parse_study_toml(text, "bad.toml");
  } catch (const StudyFileError& e) {
    return e.what();
  }
  return "";
}

const std::string kMinimal = "name = \"t\"\nblock = \"n4-octa\"\n";

TEST(StudyFile, EveryBuiltInStudyParsesValidatesAndNamesItself) {
  ASSERT_EQ(builtin_studies().size(), 8U);
  for (const BuiltinStudy& b : builtin_studies()) {
    const estimators::StudyDefinition s = resolve_study(b.name);
    EXPECT_EQ(s.name, b.name);
    EXPECT_FALSE(b.title.empty()) << b.name;
    EXPECT_EQ(s.title, b.title);
    EXPECT_FALSE(s.claims.empty()) << b.name << " checks none of the brief's conclusions";
    EXPECT_GE(s.sweep.point_count(), 2) << b.name;
  }
}

TEST(StudyFile, AStudyWithoutANameIsNamedAfterItsFileSoCopiesDoNotShareOne) {
  const std::filesystem::path dir = std::filesystem::temp_directory_path() / ("redlab-study-name-" + std::to_string(::getpid()));
  std::filesystem::create_directories(dir);
  // The shipped studies carry no name: a copy of one is named after the copy.
  const BuiltinStudy& shipped = builtin_studies().front();
  for (const char* copy : {"spread-4", "spread-16"}) {
    std::ofstream(dir / (std::string(copy) + ".toml")) << shipped.toml;
    EXPECT_EQ(load_study_file(dir / (std::string(copy) + ".toml")).name, copy);
  }
  // A name in the file wins; an empty one is refused, naming the field.
  std::ofstream(dir / "named.toml") << "name = \"mine\"\nblock = \"n4-octa\"\n";
  EXPECT_EQ(load_study_file(dir / "named.toml").name, "mine");
  std::ofstream(dir / "empty.toml") << "name = \"\"\nblock = \"n4-octa\"\n";
  try {
    load_study_file(dir / "empty.toml");
    ADD_FAILURE() << "an empty name was accepted";
  } catch (const StudyFileError& e) {
    EXPECT_NE(std::string(e.what()).find("name: empty"), std::string::npos) << e.what();
  }
  // Text without a file and without a name has nothing to be named after.
  EXPECT_THROW(parse_study_toml("block = \"n4-octa\"\n", "text"), StudyFileError);
  std::filesystem::remove_all(dir);
}

TEST(StudyFile, FieldsReachTheDefinition) {
  const estimators::StudyDefinition s = parse_study_toml(R"(
name = "full"
title = "All of it"
runs = 7
seed = 99
block = "n6-cone"
failed = ["S2"]
claims = ["kf-lowest-variance"]
[simulation]
rate_hz = 250
samples_per_run = 400
warmup_samples = 40
[noise]
sigma = 0.02
diag_spread = 3
correlation = 0.2
distribution = "uniform"
[process_noise]
d = 1e-6
[kalman]
d = 1e-5
closure = true
[input]
constant = [0, 0, 9.8]
[[input.harmonic]]
axis = "y"
amplitude = 0.5
frequency_hz = 3
phase_deg = 90
[[input.random]]
axis = "z"
psd = "oscillator"
sigma = 0.1
frequency_hz = 2
damping = 0.1
[sensor_errors]
scale_rms = 0.01
misalignment_rms_deg = 1
bias_rms = 0.03
[fault]
sensor = 4
step_sigma = 8
onset_s = 0.5
[neural_net]
samples = 300
[sweep]
parameter = "correlation"
from = 0
to = 0.6
points = 4
)", "full.toml");
  EXPECT_EQ(s.runs, 7);
  EXPECT_EQ(s.seed, 99U);
  EXPECT_EQ(s.base.block.name(), "n6-cone");
  EXPECT_EQ(s.base.failed_sensors, std::vector<int>{1});
  EXPECT_EQ(s.base.rate_hz, 250.0);
  EXPECT_EQ(s.base.noise, estimators::NoiseDistribution::kUniform);
  EXPECT_EQ(s.base.noise_spec.diag_spread, 3.0);
  EXPECT_EQ(s.base.D(0, 0), 1e-6);
  ASSERT_TRUE(s.base.kalman_D.has_value());
  EXPECT_TRUE(s.base.kalman_closure);
  ASSERT_EQ(s.base.input.harmonics.size(), 1U);
  EXPECT_EQ(s.base.input.harmonics[0].axis, 1);
  EXPECT_NEAR(s.base.input.harmonics[0].phase_rad, kPi / 2, 1e-15);
  ASSERT_EQ(s.base.input.random.size(), 1U);
  EXPECT_NEAR(s.base.sensor_errors.misalignment_rms_rad, kDegToRad, 1e-15);
  ASSERT_TRUE(s.base.fault.has_value());
  EXPECT_EQ(s.base.fault->sensor, 3);
  EXPECT_EQ(s.base.net_training.sample_count, 300);
  EXPECT_EQ(s.sweep.parameter, estimators::SweepParameter::kCorrelation);
  EXPECT_EQ(s.sweep.values, (std::vector<double>{0.0, 0.2, 0.4, 0.6}));
}

TEST(StudyFile, BadFilesAreRefusedWithFileLineAndField) {
  struct Case {
    std::string text;
    std::string expect;
  };
  const Case cases[] = {
      {kMinimal + "colour = 3\n", "bad.toml:3: colour: unknown key"},
      {"name = \"t\"\n", "block: missing"},
      {kMinimal + "[noise]\nsigma = -1\n", "bad.toml:4: noise.sigma"},
      {kMinimal + "[[input.random]]\naxis = \"x\"\npsd = \"pink\"\n", "bad.toml:5: input.random[0].psd: 'pink'"},
      {kMinimal + "[[input.random]]\naxis = \"x\"\npsd = \"markov\"\nsigma = 1\ntau_s = -2\n", "input.random[0].psd"},
      {kMinimal + "[[input.harmonic]]\naxis = \"w\"\namplitude = 1\n", "input.harmonic[0].axis: 'w'"},
      {kMinimal + "failed = [\"S9\"]\n", "bad.toml:3: failed[0]: 'S9' is not a sensor of block n4-octa"},
      {kMinimal + "failed = [1, 2, 3]\n", "do not span 3 axes"},
      {kMinimal + "[input.piecewise]\npoints = [[0, 0, 0, 9.8], [0, 0, 0, 9.8]]\n", "input.piecewise.points[1]: times must increase"},
      {kMinimal + "claims = [\"kf-is-magic\"]\n", "bad.toml:3: claims[0]: 'kf-is-magic' is not a claim"},
      {kMinimal + "[sweep]\nparameter = \"temperature\"\n", "sweep.parameter: 'temperature'"},
      {kMinimal + "[sweep]\nparameter = \"input-frequency\"\nvalues = [1, 2]\n", "needs at least one harmonic"},
      {kMinimal + "[simulation]\nrate_hz = 100\nwarmup_samples = 5000\n", "warmup_samples = 5000"},
      {kMinimal + "runs = \n", "bad.toml:3"},
      {kMinimal + "block = \"n4-octa\"\n", "bad.toml:3"},
  };
  for (const Case& c : cases) {
    const std::string e = error_of(c.text);
    EXPECT_NE(e.find(c.expect), std::string::npos) << "file:\n" << c.text << "\nerror: " << e;
  }
}

TEST(StudyFile, UnknownNamesListTheBuiltInsAndMissingFilesSaySo) {
  try {
    resolve_study("ml-vs-lss");
    ADD_FAILURE();
  } catch (const StudyFileError& e) {
    EXPECT_NE(std::string(e.what()).find("ml-vs-ls"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("kalman-lag"), std::string::npos) << e.what();
  }
  try {
    resolve_study("/nonexistent/study.toml");
    ADD_FAILURE();
  } catch (const StudyFileError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/study.toml: cannot open"), std::string::npos);
  }
}

TEST(StudyFile, BlockFilesAreFoundBesideTheStudy) {
  const auto dir = std::filesystem::path(testing::TempDir()) / "study_block_dir";
  std::filesystem::create_directories(dir);
  {
    std::ofstream(dir / "triad.toml") << "name = \"my-triad\"\n"
                                         "[[sensor]]\nkind = \"single\"\naxis = [1, 0, 0]\n"
                                         "[[sensor]]\nkind = \"single\"\naxis = [0, 1, 0]\n"
                                         "[[sensor]]\nkind = \"single\"\naxis = [0, 0, 1]\n"
                                         "[[sensor]]\nkind = \"single\"\naxis = [0.57735, 0.57735, 0.57735]\n";
    std::ofstream(dir / "s.toml") << "name = \"s\"\nblock = \"triad.toml\"\n";
  }
  const estimators::StudyDefinition s = load_study_file(dir / "s.toml");
  EXPECT_EQ(s.base.block.name(), "my-triad");
  EXPECT_EQ(s.base.block.channel_count(), 4);
}

TEST(StudyFile, TableProfileIsTheTablesGravityProjectionInterpolatedInAngle) {
  const estimators::StudyDefinition s = parse_study_toml(kMinimal + "[input.table]\npoints = [[0, 0, 0], [1, 30, 0], [2, 30, -40]]\n",
                                             "t.toml");
  ASSERT_TRUE(s.base.input.piecewise.has_value());
  EXPECT_EQ(s.base.input.constant_inB, Vec3::Zero()) << "the table profile carries gravity itself";
  const estimators::PiecewiseInput& p = *s.base.input.piecewise;
  EXPECT_TRUE(p.linear);
  // 100 steps a second between waypoints, plus the first.
  ASSERT_EQ(p.t_s.size(), 201U);
  const Vec3 at1 = static_specific_force_inB(TableAngles{30 * kDegToRad, 0.0}, Mat3::Identity());
  EXPECT_TRUE(p.f_inB[100].isApprox(at1, 1e-12));
  const Vec3 mid = static_specific_force_inB(TableAngles{30 * kDegToRad, -20 * kDegToRad}, Mat3::Identity());
  EXPECT_TRUE(p.f_inB[150].isApprox(mid, 1e-12));
  EXPECT_NEAR(p.f_inB[37].norm(), kGravity, 1e-9);
}

TEST(StudyFile, OneAndTwoThreadsGiveIdenticalNumbers) {
  estimators::StudyDefinition s = resolve_study("r-norm");
  s.runs = 4;
  s.base.samples_per_run = 300;
  s.base.warmup_samples = 50;
  const estimators::StudyResult one = run_study(s, thread_parallel_for(1));
  const estimators::StudyResult two = run_study(s, thread_parallel_for(2));
  ASSERT_EQ(one.points.size(), two.points.size());
  for (std::size_t j = 0; j < one.points.size(); ++j) {
    for (std::size_t e = 0; e < estimators::kBankEstimatorCount; ++e) {
      const estimators::EstimatorStats& a = one.points[j].estimators[e];
      const estimators::EstimatorStats& b = two.points[j].estimators[e];
      for (std::size_t ax = 0; ax < 3; ++ax) {
        // Bit for bit: the same runs, reduced in the same order.
        EXPECT_EQ(a.axis[ax].bias_mps2, b.axis[ax].bias_mps2) << j << " " << a.name;
        EXPECT_EQ(a.axis[ax].variance_m2ps4, b.axis[ax].variance_m2ps4) << j << " " << a.name;
        EXPECT_EQ(a.axis[ax].bias_se_mps2, b.axis[ax].bias_se_mps2) << j << " " << a.name;
      }
      EXPECT_EQ(a.variance_ratio_se, b.variance_ratio_se);
    }
    EXPECT_EQ(one.points[j].fdi.alarms, two.points[j].fdi.alarms);
  }
  EXPECT_THROW(thread_parallel_for(0), std::invalid_argument);
}

}  // namespace
}  // namespace redlab::rig
