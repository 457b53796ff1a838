// `redlab study`: argument handling and wiring for the Monte Carlo study. The study itself is
// redlab::estimators::run_study (estimators/), its files and threads are in rig/study_file.hpp, the report
// in app/study/report.cpp; the options and outputs are specified in app/docs/study.md.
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
#include "redlab/estimators/study.hpp"
#include "redlab/estimators/study_claims.hpp"
#include "redlab/rig/study_file.hpp"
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
      "study", "Compare the six estimators and the fault detector by Monte Carlo simulation");
  sub->add_option("study", args->study, "a built-in study (see --list) or a study TOML file");
  sub->add_flag("--list", args->list, "name the built-in studies, one a line");
  sub->add_option("--out", args->out, "directory for report.md, the CSV tables and the PNG plots");
  sub->add_option("--runs", args->runs, "runs per sweep point, overriding the study's (e.g. 4 for a quick look)");
  sub->add_option("--seed", args->seed, "seed, overriding the study's");
  sub->add_option("--threads", args->threads, "worker threads (default 0: one per core); the numbers do not depend on it");
  sub->callback([args] {
    run_subcommand("study", [&] {
      run(*args);
      return kExitOk;
    });
  });
}

}  // namespace redlab::app
