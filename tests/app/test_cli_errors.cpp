// The app's one error path as a user meets it (app/docs/exit-codes.md): CLI11's own parse errors
// exit 2, an unknown subcommand or option gets the nearest known name, --help and --version exit
// 0. The suggestion function itself is tested directly.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <string>
#include <vector>

#include "redlab_cli.hpp"
#include "suggest.hpp"

namespace {

using redlab::app::closest_match;
using redlab::app::edit_distance;
using redlab::app::suggestion_threshold;

// ---------------------------------------------------------------- suggest.hpp

TEST(CliSuggest, EditDistanceCountsInsertionsDeletionsSubstitutionsAndSwaps) {
  EXPECT_EQ(edit_distance("", ""), 0U);
  EXPECT_EQ(edit_distance("analyze", "analyze"), 0U);
  EXPECT_EQ(edit_distance("", "abc"), 3U);
  EXPECT_EQ(edit_distance("abc", ""), 3U);
  EXPECT_EQ(edit_distance("analyse", "analyze"), 1U);              // substitution
  EXPECT_EQ(edit_distance("--max-failure", "--max-failures"), 1U);  // insertion
  EXPECT_EQ(edit_distance("studdy", "study"), 1U);                  // deletion
  EXPECT_EQ(edit_distance("tabel", "table"), 1U);                   // adjacent swap
  EXPECT_EQ(edit_distance("kitten", "sitting"), 3U);
  EXPECT_EQ(edit_distance("ca", "abc"), 3U);  // optimal string alignment: no edit of a swapped pair
}

TEST(CliSuggest, ThresholdGrowsWithTheWordWithoutItsDashes) {
  EXPECT_EQ(suggestion_threshold("x"), 1U);
  EXPECT_EQ(suggestion_threshold("run"), 1U);
  EXPECT_EQ(suggestion_threshold("analyse"), 2U);
  EXPECT_EQ(suggestion_threshold("--max-failure"), 3U);
  EXPECT_EQ(suggestion_threshold("-x"), 1U);
}

TEST(CliSuggest, ClosestMatchPicksTheNearestCandidateWithinTheThreshold) {
  const std::vector<std::string> subs = {"analyze", "sim", "run", "table", "study"};
  EXPECT_EQ(closest_match("analyse", subs), "analyze");
  EXPECT_EQ(closest_match("tabel", subs), "table");
  EXPECT_EQ(closest_match("rn", subs), "run");
  EXPECT_EQ(closest_match("studie", subs), "study");
  EXPECT_FALSE(closest_match("frobnicate", subs));
  EXPECT_FALSE(closest_match("", subs));
  EXPECT_FALSE(closest_match("anything", {}));
  const std::vector<std::string> options = {"--max-failures", "--json", "--sweep", "--step", "-h", "--help"};
  EXPECT_EQ(closest_match("--max-failure", options), "--max-failures");
  EXPECT_EQ(closest_match("--jsno", options), "--json");
  EXPECT_EQ(closest_match("--stpe", options), "--step");
  EXPECT_FALSE(closest_match("-x", options));  // one letter off a one-letter option is no typo
}

TEST(CliSuggest, AnUnambiguousAbbreviationIsAMatch) {
  const std::vector<std::string> subs = {"status", "move", "home", "stop", "estop", "reset"};
  EXPECT_EQ(closest_match("stat", subs), "status");
  EXPECT_EQ(closest_match("res", subs), "reset");
  EXPECT_FALSE(closest_match("s", subs));  // too short to say
  EXPECT_EQ(closest_match("--max", {"--max-failures", "--json"}), "--max-failures");
  EXPECT_FALSE(closest_match("--s", {"--step", "--sweep"}));
  EXPECT_FALSE(closest_match("--st", {"--step", "--stop-after"}));  // two candidates start so
}

TEST(CliSuggest, ATieGoesToTheFirstCandidate) {
  EXPECT_EQ(closest_match("--cat", {"--bat", "--cut"}), "--bat");
  EXPECT_EQ(closest_match("--cat", {"--cut", "--bat"}), "--cut");
}

// ---------------------------------------------------------------- the binary

using RunResult = redlab::test::CliResult;

RunResult run(const std::string& args) { return redlab::test::run_cli(REDLAB_BINARY, args); }

TEST(CliErrors, AMisspelledSubcommandGetsTheNearestOne) {
  const RunResult r = run("analyse n4-octa");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_EQ(r.err, "redlab: unknown subcommand 'analyse'; did you mean 'analyze'?\n");
  EXPECT_TRUE(r.out.empty()) << r.out;
}

TEST(CliErrors, AMisspelledOptionGetsTheNearestOneOfItsSubcommand) {
  const RunResult r = run("analyze n4-octa --max-failure 2");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_EQ(r.err, "redlab analyze: unknown option '--max-failure'; did you mean '--max-failures'?\n");
  EXPECT_TRUE(r.out.empty()) << "the analysis ran: " << r.out;
}

TEST(CliErrors, EverySubcommandSuggestsItsOwnOptions) {
  struct Case {
    std::string args;
    std::string message;
  };
  const std::vector<Case> cases = {
      {"sim --rat 100", "redlab sim: unknown option '--rat'; did you mean '--rate'?"},
      {"study ml-vs-ls --ot x", "redlab study: unknown option '--ot'; did you mean '--out'?"},
      {"run --duraton 1", "redlab run: unknown option '--duraton'; did you mean '--duration'?"},
      {"table --hots 127.0.0.1 status", "redlab table status: unknown option '--hots'; did you mean '--host'?"},
      {"table move 1 2 --sped 3", "redlab table move: unknown option '--sped'; did you mean '--speed'?"},
      {"table stauts", "redlab table: unknown subcommand 'stauts'; did you mean 'status'?"},
      {"analyze n4-octa --json=1 --sweeep rotation", "redlab analyze: unknown option '--sweeep'; did you mean '--sweep'?"},
      {"analyze n4-octa extra --jsno", "redlab analyze: unknown option '--jsno'; did you mean '--json'?"},
      {"analyse n4-octa --max-failures 2", "redlab: unknown subcommand 'analyse'; did you mean 'analyze'?"},
  };
  for (const Case& c : cases) {
    const RunResult r = run(c.args);
    EXPECT_EQ(r.exit_code, 2) << c.args << ": " << r.err;
    EXPECT_NE(r.err.find(c.message), std::string::npos) << c.args << ": " << r.err;
  }
}

TEST(CliErrors, NothingCloseSaysSoAndPointsToHelp) {
  const RunResult sub = run("frobnicate");
  EXPECT_EQ(sub.exit_code, 2);
  EXPECT_NE(sub.err.find("redlab: unknown subcommand 'frobnicate'; no subcommand"), std::string::npos) << sub.err;
  EXPECT_NE(sub.err.find("redlab --help"), std::string::npos) << sub.err;
  const RunResult opt = run("analyze n4-octa --frobnicate");
  EXPECT_EQ(opt.exit_code, 2);
  EXPECT_NE(opt.err.find("redlab analyze: unknown option '--frobnicate'; no option"), std::string::npos) << opt.err;
  EXPECT_NE(opt.err.find("redlab analyze --help"), std::string::npos) << opt.err;
}

TEST(CliErrors, ParseErrorsOfCli11ExitWithTheUsageStatus) {
  const std::vector<std::string> cases = {
      "",                                     // RequiredError: no subcommand
      "analyze",                              // RequiredError: BLOCK
      "analyze n4-octa --max-failures two",   // ConversionError
      "analyze n4-octa n6-cone",              // ExtrasError: a second positional
      "analyze n4-octa --max-failures",       // ArgumentMismatch: no value
      "table move 1",                         // RequiredError: PITCH
      "table --rig x.toml --host 127.0.0.1 status",  // ExcludesError
      "table --baud 9600 status",                    // RequiresError
      "table --port 70000 status",                   // ValidationError
  };
  for (const std::string& args : cases) {
    const RunResult r = run(args);
    EXPECT_EQ(r.exit_code, 2) << "'" << args << "': " << r.err;
    EXPECT_FALSE(r.err.empty()) << "'" << args << "' printed no message";
  }
}

TEST(CliErrors, HelpAndVersionExitZero) {
  for (const char* args : {"--help", "analyze --help", "table move --help", "--version"}) {
    const RunResult r = run(args);
    EXPECT_EQ(r.exit_code, 0) << args << ": " << r.err;
    EXPECT_FALSE(r.out.empty()) << args;
  }
}

}  // namespace
