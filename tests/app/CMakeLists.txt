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
# `redlab run` headless with the simulated rig as its child, and the dashboard inside a pty and
# inside tmux (its own server on a socket of the test's; the screen read with capture-pane).
redlab_add_test(test_app_run_cli
  SOURCES test_run_cli.cpp
  LIBS util)
target_compile_definitions(test_app_run_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_run_cli redlab)
# -- run: the dashboard's frame --
# render_dashboard (app/run/dashboard.hpp) on a terminal model of the test's: fits 80×24 and 160×48.
redlab_add_test(test_app_dashboard
  SOURCES test_dashboard.cpp
  LIBS redlab::app fmt::fmt)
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
# -- cal --
# `redlab cal show|diff` on files written with rig::write_calibration_file, and `redlab run --cal`.
redlab_add_test(test_app_cal_cli
  SOURCES test_cal_cli.cpp
  LIBS redlab::rig fmt::fmt)
target_compile_definitions(test_app_cal_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_cal_cli redlab)
# -- calibrate --
# `redlab calibrate`, `redlab sim --describe-units` and `redlab run --profile` against the simulated
# rig as their child. CalibrateAcceptance.* (the issue's acceptance test: calibrate, then a 60 s run
# with the file and a run with the datasheet conversion) is left out of the discovered "unit" tests
# and runs as one test labelled "integration", in the normal build only: the sanitizer passes would
# take minutes over it, and `scripts/run-tests --tsan` runs -L unit.
add_executable(test_app_calibrate_cli test_calibrate_cli.cpp)
target_link_libraries(test_app_calibrate_cli PRIVATE redlab::rig tomlplusplus::tomlplusplus GTest::gtest
  GTest::gtest_main)
target_include_directories(test_app_calibrate_cli PRIVATE ${PROJECT_SOURCE_DIR}/tests/support)
redlab_set_warnings(test_app_calibrate_cli)
target_compile_definitions(test_app_calibrate_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_calibrate_cli redlab)
gtest_discover_tests(test_app_calibrate_cli TEST_FILTER "-CalibrateAcceptance.*" DISCOVERY_TIMEOUT 60
  PROPERTIES LABELS unit)
if(NOT REDLAB_SANITIZE AND NOT REDLAB_TSAN)
  add_test(NAME calibrate_acceptance
           COMMAND test_app_calibrate_cli --gtest_filter=CalibrateAcceptance.*)
  set_tests_properties(calibrate_acceptance PROPERTIES LABELS integration TIMEOUT 600)
endif()
# -- noise --
# `redlab noise` against the simulated rig as its child: the noise file read back with toml++ against
# the simulator's known noise, the plots read back as PNGs (vtkPNGReader, tests/gui/png_image.hpp).
redlab_add_test(test_app_noise_cli
  SOURCES test_noise_cli.cpp
  LIBS redlab::rig redlab::gui VTK::IOImage VTK::CommonDataModel tomlplusplus::tomlplusplus)
target_compile_definitions(test_app_noise_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_noise_cli redlab)
# -- calibration: table-free --
# `redlab calibrate --table-free --from FILE` on a CSV recording written as another tool would.
redlab_add_test(test_app_table_free_cli
  SOURCES test_table_free_cli.cpp
  LIBS redlab::rig fmt::fmt)
target_compile_definitions(test_app_table_free_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_table_free_cli redlab)
# -- record --
# `redlab record`, `redlab session info|list` against the simulated rig as their child; the files
# read back with rig::SessionFileReader.
redlab_add_test(test_app_record_cli
  SOURCES test_record_cli.cpp
  LIBS redlab::rig)
target_compile_definitions(test_app_record_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_record_cli redlab)
# -- replay --
# `redlab replay` on a recording of the simulated rig: as recorded, the what-ifs, the refusals (a
# newer schema made with SQLite itself), a file killed mid-recording (a forked writer).
find_package(SQLite3 REQUIRED)
redlab_add_test(test_app_replay_cli
  SOURCES test_replay_cli.cpp
  LIBS redlab::rig SQLite::SQLite3)
target_compile_definitions(test_app_replay_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_replay_cli redlab)
# -- report --
# `redlab report` on synthetic table programs (tests/support/synthetic_positions.hpp): report.md,
# the CSV tables (headers, row counts), the PNG plots; --out refusals, a session never at rest.
redlab_add_test(test_app_report_cli
  SOURCES test_report_cli.cpp
  LIBS redlab::rig)
target_compile_definitions(test_app_report_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_report_cli redlab)
# -- study on a session --
# `redlab study --session` on a synthetic table program (tests/support/synthetic_positions.hpp):
# the simulated study's headers and sections, LS's variance against the closed form of the
# recording's R, --p-fa, the refusals.
redlab_add_test(test_app_study_session_cli
  SOURCES test_study_session_cli.cpp
  LIBS redlab::rig)
target_compile_definitions(test_app_study_session_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_study_session_cli redlab)
# -- export --
# `redlab export --csv/--mat` on a recording of the simulated rig: rows as `session info` counts
# them, exact counts, the .mat read back with matio; refusals and their statuses; a file-size limit
# (ulimit -f); a file written before the `duplicates` link counter (made with SQLite itself).
pkg_check_modules(MATIO REQUIRED IMPORTED_TARGET matio)
redlab_add_test(test_app_export_cli
  SOURCES test_export_cli.cpp
  LIBS redlab::rig SQLite::SQLite3 PkgConfig::MATIO)
target_compile_definitions(test_app_export_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_export_cli redlab)
# -- replay dashboard --
# `redlab replay --dashboard` inside tmux (tests/support/tmux_screen.hpp) on a recording with a
# fault, `redlab replay --record` (the recording of a replay replays as it), and their refusals.
redlab_add_test(test_app_replay_dashboard_cli
  SOURCES test_replay_dashboard_cli.cpp
  LIBS redlab::rig)
target_compile_definitions(test_app_replay_dashboard_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
add_dependencies(test_app_replay_dashboard_cli redlab)
# -- gui command tests --
# `redlab gui` without a display, and with --offscreen --screenshot (a private Xvfb; the PNG read
# back with Qt's image reader).
if(REDLAB_WITH_WINDOW)
  redlab_add_test(test_app_gui_cli
    SOURCES test_gui_cli.cpp
    LIBS Qt5::Gui)
  target_compile_definitions(test_app_gui_cli PRIVATE REDLAB_BINARY="$<TARGET_FILE:redlab>")
  add_dependencies(test_app_gui_cli redlab)
endif()
