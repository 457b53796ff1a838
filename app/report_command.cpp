// `redlab report FILE --out DIR`: a session file replayed as recorded and written up — bias and
// variance per table position and estimator against the table's truth, the FDI events, the link,
// plots (rig/session_report.hpp, report/session_report_writer.hpp). Argument handling and
// presentation only. The page is app/docs/report.md.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <system_error>
#include <vector>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/rig/session_report.hpp"
#include "report/report_files.hpp"
#include "report/session_report_writer.hpp"
#include "run/terminal.hpp"

namespace redlab::app {
namespace {

namespace fs = std::filesystem;

struct ReportArgs {
  std::string file;
  std::string out;
  bool force{false};
};

/// Refuses an --out that exists and is not an empty directory (unless --force, for a directory).
void check_report_out(const ReportArgs& a) {
  const fs::path dir(a.out);
  std::error_code ec;
  if (!fs::exists(dir, ec)) return;
  if (!fs::is_directory(dir, ec)) {
    throw UsageError(fmt::format("--out {}: a file of that name exists; give a directory for the report", a.out));
  }
  if (!a.force && !fs::is_empty(dir, ec)) {
    throw UsageError(fmt::format("--out {}: the directory exists and is not empty; give a new directory, or --force "
                                 "to write the report into it (files of the same names are replaced)",
                                 a.out));
  }
}

ExitCode report(const ReportArgs& a) {
  check_report_out(a);
  SignalCatcher signals;
  bool interrupted = false;
  std::printf("report of %s: replaying it as recorded, as fast as possible\n", a.file.c_str());
  std::fflush(stdout);
  // A SessionFileError (missing, not a session, newer, damaged) gets its status in run_subcommand().
  const rig::SessionReport r = rig::make_session_report(a.file, [&] {
    if (SignalCatcher::caught() == 0) return true;
    interrupted = true;
    return false;
  });
  if (interrupted) {
    std::printf("interrupted: no report written\n");
    return kExitInterrupted;
  }
  std::printf("replayed %llu of %llu sets in %.2f s: %zu table position%s, %llu sets at rest, %zu FDI event%s\n",
              static_cast<unsigned long long>(r.run.stats.samples), static_cast<unsigned long long>(r.counts.sets),
              r.run.wall_s, r.positions.size(), r.positions.size() == 1 ? "" : "s",
              static_cast<unsigned long long>(r.sets_at_rest), r.run.fdi_events.size(),
              r.run.fdi_events.size() == 1 ? "" : "s");
  if (r.positions.empty()) std::printf("the table was never at rest: there is no truth to compare against\n");
  if (!r.run.failure.empty()) std::printf("the replay stopped early: %s\n", r.run.failure.c_str());
  const std::string command =
      fmt::format("redlab report {} --out {}{}", shell_quoted(a.file), shell_quoted(a.out), a.force ? " --force" : "");
  const std::vector<fs::path> files = write_session_report(r, command, a.out);
  std::printf("wrote:\n");
  for (const fs::path& f : files) std::printf("  %s\n", f.string().c_str());
  std::fflush(stdout);
  if (!r.run.failure.empty() || !r.run.finished) return kExitFailure;
  return kExitOk;
}

}  // namespace

// -- report --
void add_report_command(CLI::App& app) {
  auto args = std::make_shared<ReportArgs>();
  CLI::App* cmd = app.add_subcommand(
      "report", "Write a Markdown report with CSV tables and PNG plots of a session file: bias and variance per "
                "table position and estimator against the table's truth, FDI events, link (app/docs/report.md)");
  cmd->add_option("FILE", args->file, "a session file (redlab record --out)")->required();
  cmd->add_option("--out", args->out, "directory for report.md, the CSV tables and the PNG plots (new or empty)")
      ->required();
  cmd->add_flag("--force", args->force, "write into an --out directory that is not empty (same-named files are replaced)");
  cmd->callback([args] { run_subcommand("report", [&] { return report(*args); }); });
}

}  // namespace redlab::app
