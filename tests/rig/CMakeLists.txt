redlab_add_test(test_rig_block_file
  SOURCES test_block_file.cpp
  LIBS redlab::rig)
target_compile_definitions(test_rig_block_file PRIVATE
  REDLAB_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# -- sensor model tests --
redlab_add_test(test_rig_sensor_models
  SOURCES test_adc.cpp test_adxl203.cpp test_kx67.cpp test_sensor_faults.cpp
          test_sensor_board_model.cpp
  LIBS redlab::rig redlab_test_alloc
  NO_UNITY)  # each sensor model's test has its own supply, temperature and make_channel
# -- tilt table tests --
redlab_add_test(test_rig_table
  SOURCES test_table_kinematics.cpp test_table_model.cpp
  LIBS redlab::rig)
# Server and controller over loopback TCP and over RTU on a pty pair (openpty from libutil).
redlab_add_test(test_rig_table_modbus
  SOURCES test_table_modbus.cpp
  LIBS redlab::rig util)
# -- run: rig file tests --
redlab_add_test(test_rig_rig_file
  SOURCES test_rig_file.cpp
  LIBS redlab::rig)
target_compile_definitions(test_rig_rig_file PRIVATE REDLAB_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
# -- sim: simulated rig tests --
# The rig over a real pty (daq::SerialPort), loopback Modbus TCP and RTU on the rig's pty.
redlab_add_test(test_rig_sim_rig
  SOURCES test_sim_rig.cpp
  LIBS redlab::rig)
# The CAN link of the simulated rig inside User-mode Linux on vcan0 (exit 77 = UML unusable: skip).
# Not in the sanitizer build: ASan's shadow memory does not fit the UML guest (see tests/daq).
if(NOT REDLAB_SANITIZE)
  add_test(NAME sim_rig_can_in_uml
           COMMAND ${PROJECT_SOURCE_DIR}/scripts/uml-run --timeout 150 $<TARGET_FILE:test_rig_sim_rig>
                   --gtest_filter=SimulatedRigCan.*)
  set_tests_properties(sim_rig_can_in_uml PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 200 LABELS integration)
endif()
# -- pipe: live pipeline tests (real ptys through openpty from libutil) --
redlab_add_test(test_rig_live_pipeline
  SOURCES test_live_pipeline.cpp
  LIBS redlab::rig util redlab_test_alloc)
# -- pipe: CAN sample source on vcan inside User-mode Linux (skipped on the host, no AF_CAN) --
redlab_add_test(test_rig_can_sample_source
  SOURCES test_can_sample_source.cpp
  LIBS redlab::rig)
if(NOT REDLAB_SANITIZE)
  # An ASan binary does not fit the UML guest's address space (see tests/daq/CMakeLists.txt);
  # the sanitizer build runs the host copy only, which skips.
  add_test(NAME can_sample_source_in_uml
           COMMAND ${PROJECT_SOURCE_DIR}/scripts/uml-run --timeout 150 $<TARGET_FILE:test_rig_can_sample_source>)
  set_tests_properties(can_sample_source_in_uml PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 200 LABELS integration)
endif()
# -- study: study files, built-in studies, threads --
redlab_add_test(test_rig_study_file
  SOURCES test_study_file.cpp
  LIBS redlab::rig)
# -- runtime: components, the table's track, the Session (real ptys and loopback Modbus TCP) --
redlab_add_test(test_rig_session
  SOURCES test_component.cpp test_table_track.cpp test_session.cpp
  LIBS redlab::rig)
# -- window: trace taps --
# The trace tap of the window's charts on the in-process simulated rig at 2 kHz (trace_tap.hpp).
redlab_add_test(test_rig_trace_tap
  SOURCES test_trace_tap.cpp
  LIBS redlab::rig)
# -- calibration file --
# Round trip, refusals with file:line:column, the block check, applying it (against the
# simulator's truth), the session set-up and the rig file's key, the diff.
redlab_add_test(test_rig_calibration_file
  SOURCES test_calibration_file.cpp
  LIBS redlab::rig)
# -- calibration wizard: plans, plan files, the wizard on the in-process simulated rig --
redlab_add_test(test_rig_calibration_wizard
  SOURCES test_calibration_wizard.cpp test_plan_file.cpp
  LIBS redlab::rig fmt::fmt)
# -- noise: checks against the simulator --
redlab_add_test(test_rig_noise_sim
  SOURCES test_noise_sim.cpp
  LIBS redlab::rig_sim)
# -- calibration: table-free sample files --
redlab_add_test(test_rig_sample_file
  SOURCES test_sample_file.cpp
  LIBS redlab::rig_config)
# -- noise capture --
# The still capture on the in-process simulated rig (a pty board, a Modbus TCP table): count, rate
# on the board's clock, and refusals (the table moves, abort, an e-stopped table).
redlab_add_test(test_rig_still_capture
  SOURCES test_still_capture.cpp
  LIBS redlab::rig)
# -- recording: session files and the recorder --
# The session file's round trip, refusals and creation rules (SQLite, rig/docs/session-file.md);
# the tests open the files with the plain SQLite library too, as another program would.
find_package(SQLite3 REQUIRED)
redlab_add_test(test_rig_session_file
  SOURCES test_session_file.cpp
  LIBS redlab::rig SQLite::SQLite3)
# The recorder on the in-process simulated rig, and in recorder_driver (a recording process, test-only)
# killed with SIGKILL at random moments and run under RLIMIT_FSIZE. The sanitizer builds kill it
# fewer times: the crash guarantee is the file's, and their slower start-up would take minutes.
add_executable(recorder_driver recorder_driver.cpp)
target_link_libraries(recorder_driver PRIVATE redlab::rig fmt::fmt)
redlab_set_warnings(recorder_driver)
redlab_add_test(test_rig_recorder
  SOURCES test_recorder.cpp
  LIBS redlab::rig SQLite::SQLite3 fmt::fmt)
add_dependencies(test_rig_recorder recorder_driver)
if(REDLAB_SANITIZE OR REDLAB_TSAN)
  set(redlab_recorder_kills 20)
else()
  set(redlab_recorder_kills 200)
endif()
target_compile_definitions(test_rig_recorder PRIVATE RECORDER_DRIVER="$<TARGET_FILE:recorder_driver>"
  RECORDER_KILLS=${redlab_recorder_kills})
# -- replay --
# A live session of the in-process simulated rig (a move, a fault, its isolation) recorded and
# replayed: every estimate and FDI event bit for bit; the what-ifs; a killed file; pacing.
redlab_add_test(test_rig_replay
  SOURCES test_replay.cpp
  LIBS redlab::rig SQLite::SQLite3 fmt::fmt)
# -- replay controls --
# A replay paused, resumed, sped up and sought (ReplayFeed's controls): nothing delivered while
# paused, no gap or duplicate after, and the estimates of an unpaused run bit for bit.
redlab_add_test(test_rig_replay_control
  SOURCES test_replay_control.cpp
  LIBS redlab::rig fmt::fmt)
# -- report --
# The session report's statistics on synthetic table programs with a known truth (positions found,
# bias within k·SE of the truth, variance and SE against the closed form of the noise).
redlab_add_test(test_rig_session_report
  SOURCES test_session_report.cpp
  LIBS redlab::rig)
# -- export --
# A session file written with every kind of row exported as CSV (read back with the test's own
# RFC 4180 reader) and as a MAT file (read back with matio): every value exactly; refusals; a
# file-size limit mid-write; files written before the `duplicates` link counter existed.
pkg_check_modules(MATIO REQUIRED IMPORTED_TARGET matio)
redlab_add_test(test_rig_session_export
  SOURCES test_session_export.cpp
  LIBS redlab::rig SQLite::SQLite3 PkgConfig::MATIO)
# -- software faults --
# The simulator's fault kinds on a real board's counts (reading_faults.hpp) against counts of
# known truth, and the SampleSource wrapper taking commands while another thread reads (faulted_source.hpp).
redlab_add_test(test_rig_reading_faults
  SOURCES test_reading_faults.cpp
  LIBS redlab::rig)
# -- reader: the live pipeline's reader under load: its lag behind the board, what a loss is put
# down to, and the scheduling it reports (issue 8 §5) --
redlab_add_test(test_rig_reader_timing
  SOURCES test_reader_timing.cpp
  LIBS redlab::rig)
