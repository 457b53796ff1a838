// `redlab export FILE --csv DIR | --mat OUT.mat`: a session file as CSV files (one a table) and
// as a MATLAB .mat file, written by rig::export_session_csv / rig::export_session_mat
// (rig/session_export.hpp). Argument handling and presentation only. The page is app/docs/export.md.
#include <cstdio>
#include <memory>
#include <string>

#include <fmt/format.h>

#include "command_errors.hpp"
#include "commands.hpp"
#include "redlab/rig/session_export.hpp"
#include "redlab/rig/session_file.hpp"

namespace redlab::app {
namespace {

struct ExportArgs {
  std::string file;
  std::string csv;
  std::string mat;
  bool force{false};
  CLI::Option* csv_opt{nullptr};
  CLI::Option* mat_opt{nullptr};
};

/// "12.3 kB", "4.56 MB": a size for people.
std::string export_size_text(std::uintmax_t bytes) {
  if (bytes < 1000) return fmt::format("{} B", bytes);
  if (bytes < 1'000'000) return fmt::format("{:.1f} kB", static_cast<double>(bytes) / 1e3);
  if (bytes < 1'000'000'000) return fmt::format("{:.2f} MB", static_cast<double>(bytes) / 1e6);
  return fmt::format("{:.2f} GB", static_cast<double>(bytes) / 1e9);
}

/// The export's error as the command's: a folder or file in the way is a usage error (as `record
/// --out` over an existing file), anything that could not be written a failure.
[[noreturn]] void rethrow_export_error(const rig::SessionExportError& e) {
  if (e.problem() == rig::SessionExportError::Problem::kExists) throw UsageError(e.what());
  throw CommandError(kExitFailure, e.what());
}

void print_tables(const rig::SessionExportSummary& s, bool csv) {
  for (const rig::ExportedTable& t : s.tables) {
    std::printf("  %-22s %10llu row%s  %3zu column%s\n",
                (csv ? t.file.filename().string() : t.table).c_str(), static_cast<unsigned long long>(t.rows),
                t.rows == 1 ? " " : "s", t.columns, t.columns == 1 ? "" : "s");
  }
}

ExitCode export_session(const ExportArgs& a) {
  if (a.csv_opt->count() == 0 && a.mat_opt->count() == 0) {
    throw UsageError("nothing to write: give --csv DIR, --mat OUT.mat, or both");
  }
  // A SessionFileError (missing, not a session, damaged): its status in run_subcommand().
  const rig::SessionFileReader reader(a.file);
  const rig::SessionCounts n = reader.counts();
  std::printf("session %s: %llu sets of %d channels, %llu events, %llu table states, %llu table polls, %llu link "
              "rows\n",
              a.file.c_str(), static_cast<unsigned long long>(n.sets), reader.metadata().channels,
              static_cast<unsigned long long>(n.events), static_cast<unsigned long long>(n.table_states),
              static_cast<unsigned long long>(n.table_polls), static_cast<unsigned long long>(n.link_stats));
  rig::SessionExportOptions o;
  o.force = a.force;
  rig::SessionExportSummary last;
  try {
    if (a.csv_opt->count() > 0) {
      const rig::SessionExportSummary s = rig::export_session_csv(reader, a.csv, o);
      std::printf("wrote %zu CSV files into %s (%s):\n", s.tables.size(), a.csv.c_str(),
                  export_size_text(s.bytes).c_str());
      print_tables(s, true);
      std::fflush(stdout);
      last = s;
    }
    if (a.mat_opt->count() > 0) {
      const rig::SessionExportSummary s = rig::export_session_mat(reader, a.mat, o);
      std::printf("wrote %s (%s, MAT level 5, compressed): one struct per table\n", a.mat.c_str(),
                  export_size_text(s.bytes).c_str());
      print_tables(s, false);
      last = s;
    }
  } catch (const rig::SessionExportError& e) {
    rethrow_export_error(e);
  }
  for (const std::string& note : last.notes) std::printf("note: %s\n", note.c_str());
  std::fflush(stdout);
  return kExitOk;
}

}  // namespace

// -- export --
void add_export_command(CLI::App& app) {
  auto args = std::make_shared<ExportArgs>();
  CLI::App* cmd = app.add_subcommand(
      "export", "Export a session file as CSV files (one per table) or a MATLAB .mat file (app/docs/export.md)");
  cmd->add_option("FILE", args->file, "a session file (redlab record --out)")->required();
  args->csv_opt = cmd->add_option("--csv", args->csv,
                                  "write one CSV file per table into this folder (created if missing; refused if not "
                                  "empty, unless --force)");
  args->mat_opt = cmd->add_option("--mat", args->mat,
                                  "write a MATLAB .mat file (level 5, compressed): one struct per table, a field per "
                                  "column");
  cmd->add_flag("--force", args->force,
                "write into a --csv folder that is not empty (replacing an earlier export's files), or over --mat");
  cmd->callback([args] { run_subcommand("export", [&] { return export_session(*args); }); });
}

}  // namespace redlab::app
