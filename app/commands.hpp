#pragma once
/// Registration of the `redlab` subcommands. Each add_*_command() attaches one subcommand to the
/// CLI11 app and sets its callback; on failure the callback prints a message that names what was
/// wrong and what to do, then throws CLI::RuntimeError(code) with a status of
/// app/docs/exit-codes.md (run_subcommand() in command_errors.hpp does both).

#include <cstdint>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include "redlab/estimators/calibration.hpp"
#include "redlab/rig/session.hpp"

namespace redlab::app {

/// `redlab analyze BLOCK ...`: configuration analysis (failure sets, sweeps, reliability).
void add_analyze_command(CLI::App& app);

// -- sim --
/// `redlab sim ...`: the simulated rig, controlled on stdin (app/docs/sim.md).
void add_sim_command(CLI::App& app);
/// The simulated table's offsets of a --table-tilt ROLL,PITCH option (degrees; sim, calibrate).
/// Throws UsageError for anything but two finite angles within ±10°.
estimators::TableOffsets table_tilt(const std::vector<double>& degrees);

// -- run: run and table commands --
/// The bench a front end's options choose (`redlab run` and `redlab gui` take the same ones).
struct BenchChoice {
  bool rig_given{false};  ///< --rig given: a real rig from `rig`
  std::string rig;
  std::string block;
  double rate_Hz{0.0};
  std::uint64_t seed{0};
  bool unit_spread{false};
  bool nominal{false};
  std::string cal;
  std::vector<double> table_tilt_deg;
};
/// Its SessionConfig: the simulated rig in a child process, or the rig file's. Throws UsageError
/// naming the option or the file's line.
rig::SessionConfig bench_session_config(const BenchChoice& b);
/// `redlab run ...`: the live view, on the simulated rig or a rig file (app/docs/run.md).
void add_run_command(CLI::App& app);
/// `redlab table status|move|home|stop|estop|reset`: the tilt table alone (app/docs/table.md).
void add_table_command(CLI::App& app);

// -- study --
/// `redlab study NAME|FILE --out DIR`: the Monte Carlo comparison (app/docs/study.md).
void add_study_command(CLI::App& app);

// -- cal --
/// `redlab cal show FILE`, `redlab cal diff A B`: calibration files (app/docs/cal.md).
void add_cal_command(CLI::App& app);

// -- calibrate --
/// `redlab calibrate ...`: the calibration wizard on the tilt table (app/docs/calibrate.md).
void add_calibrate_command(CLI::App& app);

// -- noise --
/// `redlab noise ... --out FILE`: noise characterisation of a still capture (app/docs/noise.md).
void add_noise_command(CLI::App& app);

// -- record --
/// `redlab record ... --out FILE`: a session recorded into a session file (app/docs/record.md).
void add_record_command(CLI::App& app);
/// `redlab session info FILE`, `redlab session list DIR`: what session files hold (app/docs/record.md).
void add_session_command(CLI::App& app);

// -- replay --
/// `redlab replay FILE ...`: a session file through the live pipeline, as recorded or as a what-if (app/docs/replay.md).
void add_replay_command(CLI::App& app);

// -- report --
/// `redlab report FILE --out DIR`: a session file written up against the table's truth (app/docs/report.md).
void add_report_command(CLI::App& app);

// -- export --
/// `redlab export FILE --csv DIR | --mat OUT.mat`: a session file as CSV files or a MATLAB file (app/docs/export.md).
void add_export_command(CLI::App& app);

// -- gui --
/// `redlab gui ...`: the bench's window (app/docs/gui.md). Registered only in a build with the
/// window (REDLAB_WITH_WINDOW).
void add_gui_command(CLI::App& app);

/// Builds the whole command line.
void add_all_commands(CLI::App& app);

}  // namespace redlab::app
