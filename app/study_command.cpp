// `redlab study`: argument handling and wiring for the Monte Carlo study. The study itself is
// redlab::estimators::run_study (estimators/), its files and threads are in rig/study_file.hpp, the report
// in app/study/report.cpp; the options and outputs are specified in app/docs/study.md. With --session FILE
// the points are a recording's table positions: rig::make_session_report() and rig::session_study()
// (rig/session_study.hpp) make the statistics, the same report writer writes them up.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "report/report_files.hpp"
#include "redlab/estimators/study.hpp"
#include "redlab/estimators/study_claims.hpp"
#include "redlab/rig/session_replay.hpp"
#include "redlab/rig/session_report.hpp"
#include "redlab/rig/session_study.hpp"
#include "redlab/rig/study_file.hpp"
#include "run/terminal.hpp"
#include "study/report.hpp"
#include "version_line.hpp"

namespace redlab::app {
namespace {

struct StudyArgs {
  std::string study;
  std::string out;
  bool list{false};
  std::optional<int> runs;
  std::optional<std::uint64_t> seed;
  int threads{0};  // 0: one per core
  // --session FILE and its what-ifs.
  std::string session;
  bool force{false};
  std::string cal;
  std::optional<double> p_fa;
  std::string block;
  bool threads_given{false};
};

void list_studies() {
  std::size_t width = 0;
  for (const rig::BuiltinStudy& b : rig::builtin_studies()) width = std::max(width, b.name.size());
  for (const rig::BuiltinStudy& b : rig::builtin_studies()) {
    std::printf("%-*s  %s\n", static_cast<int>(width), std::string(b.name).c_str(), b.title.c_str());
  }
}

/// Refuses an --out DIR the report cannot be written to, before the Monte Carlo runs start (a
/// study may take minutes): DIR is created as write_study_report() would, and a file is created
/// and removed in it. A real write, not access(2): it also catches a read-only file system, and
/// a directory that root may write only in name (/proc). Throws CommandError(1) naming DIR.
void study_check_out_dir(const std::filesystem::path& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (fs::exists(dir, ec) && !fs::is_directory(dir, ec)) {
    throw CommandError(kExitFailure, fmt::format("--out {}: is a file; give --out a directory for report.md, the "
                                                 "tables and the plots (nothing was computed)",
                                                 dir.string()));
  }
  fs::create_directories(dir, ec);
  if (ec) {
    throw CommandError(kExitFailure, fmt::format("--out {}: cannot create the directory ({}); choose a directory "
                                                 "you can write to (nothing was computed)",
                                                 dir.string(), ec.message()));
  }
  const fs::path probe = dir / ".redlab-study-write-check.tmp";
  bool written = false;
  {
    std::ofstream out(probe, std::ios::binary | std::ios::trunc);
    written = out && (out << "x") && out.flush();
  }
  fs::remove(probe, ec);
  if (!written) {
    throw CommandError(kExitFailure, fmt::format("--out {}: cannot write a file in this directory; choose a "
                                                 "directory you can write to (nothing was computed)",
                                                 dir.string()));
  }
}

/// The options that belong to a simulated study or to --session only, given with the other.
void study_check_combination(const StudyArgs& a) {
  if (!a.session.empty()) {
    const auto refuse = [&](const std::string& other, const std::string& why) {
      throw UsageError(fmt::format("--session {} and {} exclude each other: {}", a.session, other, why));
    };
    if (!a.study.empty()) {
      refuse("the study " + a.study, "--session studies a recording's table positions, a study NAME or FILE "
                                     "simulates its sweep; give one of them");
    }
    if (a.list) refuse("--list", "--list only names the built-in studies");
    if (a.runs) {
      refuse(fmt::format("--runs {}", *a.runs),
             "a recording is one run (each position's batches give the standard errors)");
    }
    if (a.seed) refuse(fmt::format("--seed {}", *a.seed), "a recording's noise is the one recorded");
    if (a.threads_given) refuse(fmt::format("--threads {}", a.threads), "a replay runs on the session's own threads");
    return;
  }
  const auto session_only = [](const std::string& option) {
    throw UsageError(fmt::format("{} goes with --session FILE (a what-if of a recording's replay, or writing into "
                                 "a directory that is not empty); a simulated study has no recording",
                                 option));
  };
  if (a.force) session_only("--force");
  if (!a.cal.empty()) session_only("--cal " + a.cal);
  if (a.p_fa) session_only(fmt::format("--p-fa {}", *a.p_fa));
  if (!a.block.empty()) session_only("--block " + a.block);
}

/// `redlab study --session FILE --out DIR`: the recording's table positions as the points.
ExitCode study_session(const StudyArgs& a) {
  if (a.out.empty()) throw UsageError("give --out DIR: the directory for the report, tables and plots");
  {
    namespace fs = std::filesystem;
    std::error_code ec;
    const fs::path dir(a.out);
    if (fs::exists(dir, ec) && fs::is_directory(dir, ec) && !a.force && !fs::is_empty(dir, ec)) {
      throw UsageError(fmt::format("--out {}: the directory exists and is not empty; give a new directory, or "
                                   "--force to write the study into it (files of the same names are replaced)",
                                   a.out));
    }
  }
  rig::ReplayOptions options;
  options.calibration = a.cal;
  options.fdi_p_fa = a.p_fa;
  options.block = a.block;
  // A missing or unreadable FILE is a SessionFileError, whose status run_subcommand() gives; a what-if
  // that cannot be made is a usage error naming its option. Both before --out is touched.
  std::optional<rig::SessionReplay> check;
  try {
    check.emplace(a.session, options);
  } catch (const rig::ReplayError& e) {
    throw UsageError(e.what());
  }
  check.reset();
  study_check_out_dir(a.out);

  SignalCatcher signals;
  bool interrupted = false;
  std::printf("study of session %s: its table positions as the points, replaying it as fast as possible\n",
              a.session.c_str());
  std::fflush(stdout);
  rig::SessionReport report;
  try {
    report = rig::make_session_report(a.session, options, [&] {
      if (SignalCatcher::caught() == 0) return true;
      interrupted = true;
      return false;
    });
  } catch (const rig::ReplayError& e) {
    throw UsageError(e.what());
  }
  if (interrupted) {
    std::printf("interrupted: no report written\n");
    return kExitInterrupted;
  }
  for (const std::string& c : report.changes) std::printf("what-if: %s\n", c.c_str());
  std::printf("replayed %llu of %llu sets in %.2f s: %zu table position%s, %llu sets at rest\n",
              static_cast<unsigned long long>(report.run.stats.samples),
              static_cast<unsigned long long>(report.counts.sets), report.run.wall_s, report.positions.size(),
              report.positions.size() == 1 ? "" : "s", static_cast<unsigned long long>(report.sets_at_rest));
  if (report.positions.empty()) std::printf("the table was never at rest: there is no truth to compare against\n");
  if (!report.run.failure.empty()) std::printf("the replay stopped early: %s\n", report.run.failure.c_str());

  const rig::SessionStudy study = rig::session_study(report, std::filesystem::path(a.session).stem().string());
  StudyProvenance prov;
  prov.source = "recorded session " + a.session;
  prov.header = version_and_seed(report.metadata.seed);
  prov.command = fmt::format("redlab study --session {} --out {}{}{}{}{}", shell_quoted(a.session),
                             shell_quoted(a.out), a.force ? " --force" : "",
                             a.cal.empty() ? "" : " --cal " + shell_quoted(a.cal),
                             a.p_fa ? fmt::format(" --p-fa {}", *a.p_fa) : std::string(),
                             a.block.empty() ? "" : " --block " + shell_quoted(a.block));
  prov.threads = 1;
  prov.elapsed_s = report.run.wall_s;
  const auto files = write_session_study_report(report, study, prov, a.out);
  for (const auto& f : files) std::printf("wrote %s\n", f.string().c_str());
  std::fflush(stdout);
  if (!report.run.failure.empty() || !report.run.finished) return kExitFailure;
  return kExitOk;
}

void run(const StudyArgs& args) {
  if (args.list) {
    if (!args.study.empty() || !args.out.empty()) {
      throw UsageError("--list takes no study and no --out; it only names the built-in studies");
    }
    list_studies();
    return;
  }
  if (args.study.empty()) {
    throw UsageError("give a study: a built-in name (redlab study --list) or a TOML file");
  }
  if (args.out.empty()) throw UsageError("give --out DIR: the directory for the report, tables and plots");
  if (args.runs && *args.runs < 2) {
    throw UsageError(fmt::format("--runs {}: give at least 2. The variances, biases and their standard errors are "
                                 "taken across the runs of a point, and one run has no spread (--runs 4 is a quick "
                                 "look)",
                                 *args.runs));
  }
  if (args.threads < 0) throw UsageError(fmt::format("--threads {} must be 0 (one per core) or more", args.threads));

  // A study file that is missing or malformed is a usage error (2), like every file named on the
  // command line; a report that cannot be written is a failure (1).
  estimators::StudyDefinition study = rig::resolve_study(args.study);
  if (args.runs) study.runs = *args.runs;
  if (args.seed) study.seed = *args.seed;
  const int threads = args.threads > 0 ? args.threads
                                       : static_cast<int>(std::max(1U, std::thread::hardware_concurrency()));
  study_check_out_dir(args.out);

  std::printf("study %s: %d points x %d runs x %d samples on %d thread(s)\n", study.name.c_str(),
              study.sweep.point_count(), study.runs, study.base.samples_per_run, threads);
  std::fflush(stdout);
  const auto t0 = std::chrono::steady_clock::now();
  const estimators::StudyResult result = run_study(study, rig::thread_parallel_for(threads));
  const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

  std::vector<estimators::ClaimVerdict> verdicts;
  for (const std::string& id : study.claims) verdicts.push_back(evaluate_claim(id, result));

  StudyProvenance prov;
  const bool builtin = std::any_of(rig::builtin_studies().begin(), rig::builtin_studies().end(),
                                   [&](const rig::BuiltinStudy& b) { return b.name == args.study; });
  prov.source = builtin ? "built-in study " + args.study + " (redlab study --list)" : args.study;
  prov.command = fmt::format("redlab study {} --out {} --runs {} --seed {}", args.study, args.out,
                             study.runs, study.seed);
  prov.header = version_and_seed(study.seed);
  prov.threads = threads;
  prov.elapsed_s = elapsed;
  std::printf("%lld sample updates in %.2f s (%.3g per second)\n",
              static_cast<long long>(result.sample_updates), elapsed,
              static_cast<double>(result.sample_updates) / elapsed);
  for (const estimators::ClaimVerdict& v : verdicts) {
    std::printf("%-14s %s\n", std::string(to_string(v.verdict)).c_str(), v.id.c_str());
  }
  const auto files = write_study_report(study, result, verdicts, prov, args.out);
  for (const auto& f : files) std::printf("wrote %s\n", f.string().c_str());
}

}  // namespace

void add_study_command(CLI::App& app) {
  auto args = std::make_shared<StudyArgs>();
  CLI::App* sub = app.add_subcommand(
      "study", "Compare the six estimators and the fault detector by Monte Carlo simulation, or on a recorded "
      "session's table positions (--session FILE)");
  sub->add_option("study", args->study, "a built-in study (see --list) or a study TOML file");
  sub->add_option("--session", args->session,
                  "study a recorded session instead (redlab record --out): its table positions are the points, "
                  "the truth the table's (excludes a study, --runs, --seed, --threads)");
  sub->add_flag("--list", args->list, "name the built-in studies, one a line");
  sub->add_option("--out", args->out, "directory for report.md, the CSV tables and the PNG plots");
  sub->add_option("--runs", args->runs, "runs per sweep point, overriding the study's (e.g. 4 for a quick look)");
  sub->add_option("--seed", args->seed, "seed, overriding the study's");
  CLI::Option* threads =
      sub->add_option("--threads", args->threads, "worker threads (default 0: one per core); the numbers do not depend on it");
  sub->add_flag("--force", args->force, "with --session: write into an --out directory that is not empty");
  sub->add_option("--cal", args->cal,
                  "with --session, what-if: convert with this calibration file instead of the recorded conversion");
  sub->add_option("--p-fa", args->p_fa,
                  "with --session, what-if: the fault detector's per-sample false-alarm probability, 0 < P < 1");
  sub->add_option("--block", args->block,
                  "with --session, what-if: a block preset or file whose axes replace the recorded ones");
  sub->callback([args, threads] {
    run_subcommand("study", [&] {
      args->threads_given = threads->count() > 0;
      study_check_combination(*args);
      if (!args->session.empty()) return study_session(*args);
      run(*args);
      return kExitOk;
    });
  });
}

}  // namespace redlab::app
