#pragma once
/// The session report: what `redlab report FILE --out DIR` writes (app/docs/report.md), from a
/// rig::SessionReport (rig/session_report.hpp). The same kind of page as the study's report
/// (app/study/report.hpp), through the same helpers (report_files.hpp, report_plots.hpp):
///   DIR/report.md         the session, the positions, bias and variance per position and
///                         estimator with standard errors, the FDI events, the link, the plots;
///   DIR/positions.csv     one row per position and estimator: bias ± SE and variance ± SE per axis;
///   DIR/fdi_events.csv    the fault detector's events of the replay, one row each;
///   DIR/link_losses.csv   the intervals of the recorded link statistics in which sets were lost;
///   DIR/link_stats.csv    the live link's counters over time, as recorded;
///   DIR/trace.csv         the downsampled series the plots show;
///   DIR/*.png             estimates against the truth (one plot per block axis), the error per
///                         estimator, and the parity statistic with its threshold.
/// Every file is written to a temporary name and renamed, so an interrupted run leaves whole
/// files or none.

#include <filesystem>
#include <string>
#include <vector>

#include "redlab/rig/session_report.hpp"

namespace redlab::app {

/// Writes the CSV tables, the plots and report.md into `dir` (created if missing); returns the
/// files written, report.md first. `command` is the command line that remakes the report, for
/// its last section. Throws std::runtime_error naming the file and the reason when one cannot be
/// written; when only the plots fail, everything else is written first.
std::vector<std::filesystem::path> write_session_report(const rig::SessionReport& report, const std::string& command,
                                                        const std::filesystem::path& dir);

}  // namespace redlab::app
