# Tests of the command line: they run the built `redlab` binary as a user would.

# -- analyze command tests --
redlab_add_test(test_app_analyze_cli
  SOURCES test_analyze_cli.cpp
  LIBS nlohmann_json::nlohmann_json)
target_compile_definitions(test_app_analyze_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_analyze_cli redlab)
# -- sim command tests --
# Runs `redlab sim` as a child process: contract lines, stdin commands, the pty through --link,
# unplug/replug of a restarted sim; reads the board with daq::SerialPort, the table over Modbus.
redlab_add_test(test_app_sim_cli
  SOURCES test_sim_cli.cpp
  LIBS redlab::rig redlab::daq)
target_compile_definitions(test_app_sim_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_sim_cli redlab)
# -- run: table and run command tests --
# `redlab table` against an in-test TableServer (loopback TCP on an ephemeral port, RTU on ptys).
redlab_add_test(test_app_table_cli
  SOURCES test_table_cli.cpp
  LIBS redlab::rig util)
target_compile_definitions(test_app_table_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_table_cli redlab)
# `redlab run` headless with the simulated rig as its child, and the dashboard inside a pty.
redlab_add_test(test_app_run_cli
  SOURCES test_run_cli.cpp
  LIBS util)
target_compile_definitions(test_app_run_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_run_cli redlab)
# -- study command tests --
redlab_add_test(test_app_study_cli
  SOURCES test_study_cli.cpp)
target_compile_definitions(test_app_study_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_study_cli redlab)
# -- the app's error path: exit statuses of CLI11's parse errors, did-you-mean (app/suggest.hpp) --
redlab_add_test(test_app_cli_errors
  SOURCES test_cli_errors.cpp
  LIBS redlab::app)
target_compile_definitions(test_app_cli_errors PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_cli_errors redlab)
