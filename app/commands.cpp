#include "commands.hpp"

namespace redlab::app {

void add_all_commands(CLI::App& app) {
  app.require_subcommand(1);
  add_analyze_command(app);
  // -- sim --
  add_sim_command(app);
  // -- run: run and table commands --
  add_run_command(app);
  add_table_command(app);
  // -- study --
  add_study_command(app);
  // -- calibrate --
  add_calibrate_command(app);
  // -- cal --
  add_cal_command(app);
  // -- noise --
  add_noise_command(app);
  // -- record --
  add_record_command(app);
  add_session_command(app);
  // -- replay --
  add_replay_command(app);
  // -- report --
  add_report_command(app);
  // -- export --
  add_export_command(app);
  // -- gui --
#if defined(REDLAB_WITH_WINDOW) && REDLAB_WITH_WINDOW
  add_gui_command(app);
#endif
}

}  // namespace redlab::app
