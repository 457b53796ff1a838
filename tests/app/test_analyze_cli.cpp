// `redlab analyze` as a user runs it: the built binary, its exit code, its stdout and stderr.
// The JSON fields checked are the ones app/docs/analyze.md documents.
#include <gtest/gtest.h>

#include <algorithm>

#include "redlab_cli.hpp"
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

#include <nlohmann/json.hpp>

namespace {

using RunResult = redlab::test::CliResult;

RunResult run(const std::string& args) { return redlab::test::run_cli(REDLAB_BINARY, args); }

nlohmann::json parse_json(const RunResult& r) {
  EXPECT_EQ(r.exit_code, 0) << r.err;
  return nlohmann::json::parse(r.out);
}

constexpr double kTol = 1e-4;  // the printed N6 matrix is rounded to 6 decimals (see test_analysis.cpp)

TEST(AnalyzeCli, JsonForN6ConeHoldsTheDocumentedFieldsAndFigures) {
  const nlohmann::json j = parse_json(run("analyze n6-cone --json"));
  EXPECT_EQ(j.at("block"), "n6-cone");
  EXPECT_EQ(j.at("channels"), 6);
  EXPECT_EQ(j.at("unit"), "D");
  EXPECT_EQ(j.at("mode"), "failures");
  ASSERT_EQ(j.at("sensors").size(), 6U);
  EXPECT_EQ(j.at("sensors")[0].at("sensor"), 1);
  EXPECT_EQ(j.at("sensors")[0].at("channels"), nlohmann::json::array({1}));
  EXPECT_NEAR(j.at("sensors")[0].at("axes")[0][2].get<double>(), 1.0 / std::sqrt(3.0), 1e-6);

  const nlohmann::json& cases = j.at("cases");
  ASSERT_EQ(cases.size(), 22U);  // 1 + 6 + 15
  const nlohmann::json& all = cases[0];
  EXPECT_TRUE(all.at("failed").empty());
  EXPECT_EQ(all.at("rank"), 3);
  EXPECT_TRUE(all.at("observable").get<bool>());
  for (int c = 0; c < 3; ++c) {
    EXPECT_NEAR(all.at("variance")[c].get<double>(), 0.5, kTol);
  }
  EXPECT_NEAR(all.at("trace").get<double>(), 1.5, kTol);
  EXPECT_NEAR(all.at("max_eigenvalue").get<double>(), 0.5, kTol);
  EXPECT_TRUE(all.at("detectable").get<bool>());
  EXPECT_TRUE(all.at("isolable").get<bool>());
  EXPECT_TRUE(all.at("mdb_sigma").is_number());

  double pair_min = 1e9;
  double pair_max = 0.0;
  for (const nlohmann::json& c : cases) {
    if (c.at("failed").size() == 1) {
      EXPECT_NEAR(c.at("trace").get<double>(), 2.0, kTol);
      EXPECT_NEAR(c.at("variance")[2].get<double>(), 2.0 / 3.0, kTol);
    }
    if (c.at("failed").size() == 2) {
      pair_min = std::min(pair_min, c.at("trace").get<double>());
      pair_max = std::max(pair_max, c.at("trace").get<double>());
      EXPECT_TRUE(c.at("detectable").get<bool>());
      EXPECT_FALSE(c.at("isolable").get<bool>());
    }
  }
  EXPECT_NEAR(pair_min, 2.5, kTol);
  EXPECT_NEAR(pair_max, 4.1, kTol);
  EXPECT_EQ(cases[7].at("failed"), nlohmann::json::array({1, 2}));  // 1-based sensor numbers

  const nlohmann::json& summary = j.at("summary");
  ASSERT_EQ(summary.size(), 3U);
  EXPECT_NEAR(summary[2].at("trace").at("min").get<double>(), 2.5, kTol);
  EXPECT_NEAR(summary[2].at("trace").at("max").get<double>(), 4.1, kTol);
  EXPECT_NEAR(summary[1].at("x_variance").at("max").get<double>(), 5.0 / 6.0, kTol);
}

TEST(AnalyzeCli, JsonGivesUnobservableCasesNullsInsteadOfNumbers) {
  const nlohmann::json j = parse_json(run("analyze triad --max-failures 1 --json"));
  const nlohmann::json& cases = j.at("cases");
  ASSERT_EQ(cases.size(), 4U);
  for (std::size_t i = 1; i < cases.size(); ++i) {
    const nlohmann::json& c = cases[i];
    EXPECT_FALSE(c.at("observable").get<bool>());
    EXPECT_EQ(c.at("rank"), 2);
    EXPECT_TRUE(c.at("variance").is_null());
    EXPECT_TRUE(c.at("trace").is_null());
    EXPECT_TRUE(c.at("max_eigenvalue").is_null());
    EXPECT_TRUE(c.at("mdb_sigma").is_null());
    EXPECT_FALSE(c.at("detectable").get<bool>());
  }
  EXPECT_TRUE(j.at("summary")[1].at("trace").is_null());
}

TEST(AnalyzeCli, TableSaysNotObservableInsteadOfNumbers) {
  const RunResult r = run("analyze triad --max-failures 1");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.out.find("Block triad: 3 channels"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("not observable"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("nan"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("inf"), std::string::npos) << r.out;
}

TEST(AnalyzeCli, RotationSweepJsonReportsPointsAndOptimum) {
  const nlohmann::json j = parse_json(run("analyze cone:6 --sweep rotation --failed 1 --json"));
  EXPECT_EQ(j.at("mode"), "rotation");
  EXPECT_EQ(j.at("failed"), 1);
  ASSERT_EQ(j.at("points").size(), 360U);
  EXPECT_EQ(j.at("points")[10].at("angle_deg").get<double>(), 10.0);
  EXPECT_TRUE(j.at("points")[10].at("I").is_number());
  EXPECT_EQ(j.at("optimum_deg").get<double>(), 45.0);
  EXPECT_NEAR(j.at("sum_I").at("min").get<double>(), 1.0 / 6.0, 1e-12);
}

TEST(AnalyzeCli, AlphaSweepJsonFindsTheOptimumAt45Deg) {
  const nlohmann::json j = parse_json(run("analyze n4-octa --sweep alpha --step 5 --json"));
  EXPECT_EQ(j.at("mode"), "alpha");
  EXPECT_EQ(j.at("points").size(), 19U);
  EXPECT_EQ(j.at("optimum_deg").get<double>(), 45.0);
  EXPECT_NEAR(j.at("minimum_trace").get<double>(), 1.125, 1e-12);
}

TEST(AnalyzeCli, ReliabilityJsonMatchesTheTriadClosedForm) {
  const nlohmann::json j = parse_json(run("analyze triad --reliability --lambda 1e-4 --hours 2000 --json"));
  EXPECT_EQ(j.at("grid").size(), 11U);
  EXPECT_NEAR(j.at("at_end").at("p_works").get<double>(), std::exp(-3.0 * 1e-4 * 2000.0), 1e-12);
  EXPECT_EQ(j.at("at_end").at("t_hours").get<double>(), 2000.0);
}

TEST(AnalyzeCli, FailedOutOfRangeNamesTheOptionValueAndRange) {
  const RunResult r = run("analyze n6-cone --sweep rotation --failed 7");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--failed 7"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("1..6"), std::string::npos) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;
}

TEST(AnalyzeCli, UnknownBlockListsThePresets) {
  const RunResult r = run("analyze no-such-block");
  EXPECT_EQ(r.exit_code, 2);
  for (const char* preset : {"n4-octa", "n6-cone", "cone:N", "triad"}) {
    EXPECT_NE(r.err.find(preset), std::string::npos) << "missing " << preset << " in: " << r.err;
  }
}

TEST(AnalyzeCli, HelpListsThePresetsAsTheBlockAndRigPagesSay) {
  const RunResult r = run("analyze --help");
  EXPECT_EQ(r.exit_code, 0);
  for (const char* form : {"n4-octa[:ALPHA]", "n4-thesis", "n6-cone", "cone:N[:ROT]", "central:N[:ROT]", "dodeca6",
                           "triad"}) {
    EXPECT_NE(r.out.find(std::string("  ") + form), std::string::npos) << form << " missing in:\n" << r.out;
  }
}

TEST(AnalyzeCli, MatrixPrintsOneRowPerChannelAndTheIsotropicConeGivesTwoTimesI) {
  // Six axes on the 54.74° cone spread evenly: NᵀN = (n/3)·I = 2·I (Lab 1's isotropy), and every
  // axis has z = cos 54.74° = 1/√3 = 0.577350.
  const RunResult r = run("analyze cone:6 --matrix");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (int i = 1; i <= 6; ++i) {
    const std::string row = "  " + std::to_string(i) + "   S" + std::to_string(i) + "      ";
    EXPECT_NE(r.out.find(row), std::string::npos) << "row " << i << " in:\n" << r.out;
  }
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1 + 2 + 6 + 1 + 3) << r.out;
  EXPECT_NE(r.out.find("+0.577350\n"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("NᵀN (trace 6.000000 = the channel count)"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("   +2.000000  +0.000000  +0.000000\n   +0.000000  +2.000000  +0.000000\n"
                       "   +0.000000  +0.000000  +2.000000\n"),
            std::string::npos)
      << r.out;
  EXPECT_EQ(run("analyze cone:6 --matrix --json").exit_code, 2);
}

TEST(AnalyzeCli, AMalformedBlockFileIsAUsageErrorNamingTheFile) {
  // A file named on the command line that cannot be used exits 2, as under every subcommand
  // (app/docs/exit-codes.md); before, analyze gave 1 for it.
  const std::string path = testing::TempDir() + "analyze_cli_bad_block.toml";
  std::FILE* f = std::fopen(path.c_str(), "w");
  ASSERT_NE(f, nullptr);
  std::fputs("[[sensor]]\naxis = [1, 0, 0]\n[[sensor]]\naxis = [0, 1, 0]\n", f);  // spans 2D only
  std::fclose(f);
  const RunResult r = run("analyze '" + path + "'");
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_EQ(r.err.rfind("redlab analyze: ", 0), 0U) << r.err;
  EXPECT_NE(r.err.find(path), std::string::npos) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;
  std::remove(path.c_str());
}

TEST(AnalyzeCli, ParserErrorsExitTwo) {
  EXPECT_EQ(run("analyze").exit_code, 2);                                  // BLOCK missing
  EXPECT_EQ(run("analyze n4-octa --max-failures two").exit_code, 2);       // not a number
  EXPECT_EQ(run("analyze n4-octa --max-failure 2").exit_code, 2);          // unknown option
}

TEST(AnalyzeCli, RefusedValuesAreQuotedExactly) {
  const RunResult r = run("analyze triad --reliability --lambda -1e-7 --hours 10");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--lambda -1e-07 is out of range"), std::string::npos) << r.err;
}

TEST(AnalyzeCli, AlphaSweepOfAnotherBlockIsRefusedWithAReason) {
  const RunResult r = run("analyze n6-cone --sweep alpha");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("n4-octa"), std::string::npos) << r.err;
}

TEST(AnalyzeCli, OptionsOfAnotherModeAreRefused) {
  const RunResult r = run("analyze n6-cone --failed 2");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--failed"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("--sweep rotation"), std::string::npos) << r.err;
}

TEST(AnalyzeCli, MaxFailuresBeyondTheSensorCountIsAUsageError) {
  const RunResult r = run("analyze n6-cone --max-failures 7");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("--max-failures 7"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("0..6"), std::string::npos) << r.err;
}

}  // namespace
