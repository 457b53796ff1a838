# rig/ — the physical bench, in three parts, each its own target (their READMEs say what each may
# use):
#   redlab::rig_sim      sensor and table models, the table's Modbus server, the simulated rig
#   redlab::rig_config   block, rig and study files (they name sensor models and table limits)
#   redlab::rig_runtime  components, the live pipeline, the table link, the Session
# redlab::rig is all three, for front ends and tests.

# ---- sim: models and the simulated rig
add_library(redlab_rig_sim
  sim/src/adc.cpp
  sim/src/sensor_faults.cpp
  sim/src/accel_channel.cpp
  sim/src/adxl203.cpp
  sim/src/kx67.cpp
  sim/src/sensor_board_model.cpp
  sim/src/sim_calibration.cpp
  sim/src/table_kinematics.cpp
  sim/src/table_model.cpp
  sim/src/table_registers.cpp
  sim/src/table_server.cpp
  sim/src/sim_rig.cpp)
add_library(redlab::rig_sim ALIAS redlab_rig_sim)
target_include_directories(redlab_rig_sim PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/sim/include>)
# sim_rig.hpp holds the board's and table's codec types; its threads need the thread library.
target_link_libraries(redlab_rig_sim PUBLIC redlab::estimators redlab::daq Threads::Threads
  PRIVATE PkgConfig::MODBUS util)  # util: openpty()
redlab_set_warnings(redlab_rig_sim)
redlab_precompile(redlab_rig_sim <Eigen/Dense> <string> <vector>)
# -- software faults --
# The simulator's fault kinds applied to a real board's counts (reading_faults.hpp), sharing
# the fault math with the simulated channel (fault_effects.hpp).
target_sources(redlab_rig_sim PRIVATE sim/src/reading_faults.cpp)

# ---- config: the files a user writes
# The built-in studies are the TOML files under studies/, compiled in so that `redlab study`
# finds them wherever the binary is.
set(redlab_builtin_studies ml-vs-ls kalman-d kalman-lag nn-bias r-norm kalman-d-range ml-correlation kalman-r-lag)
set(redlab_study_entries "")
foreach(study IN LISTS redlab_builtin_studies)
  set(study_file ${CMAKE_CURRENT_SOURCE_DIR}/studies/${study}.toml)
  file(READ ${study_file} study_text)
  string(APPEND redlab_study_entries "    {\"${study}\", R\"redlab_study(${study_text})redlab_study\"},\n")
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${study_file})
endforeach()
configure_file(config/src/builtin_studies.cpp.in ${CMAKE_CURRENT_BINARY_DIR}/builtin_studies.cpp @ONLY)
add_library(redlab_rig_config
  config/src/block_file.cpp
  config/src/rig_file.cpp
  config/src/study_file.cpp
  config/src/plan_file.cpp
  config/src/toml_writing.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/builtin_studies.cpp)
add_library(redlab::rig_config ALIAS redlab_rig_config)
target_include_directories(redlab_rig_config PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/config/include>
)
target_link_libraries(redlab_rig_config PUBLIC redlab::rig_sim redlab::estimators redlab::daq Threads::Threads
  PRIVATE tomlplusplus::tomlplusplus)
redlab_set_warnings(redlab_rig_config)
redlab_precompile(redlab_rig_config <toml++/toml.h> <Eigen/Dense> <string> <vector>)
# -- calibration file --
# rig/docs/calibration-file.md; a calibration records the software version, the project's.
target_sources(redlab_rig_config PRIVATE config/src/calibration_file.cpp)
target_compile_definitions(redlab_rig_config PRIVATE REDLAB_VERSION="${PROJECT_VERSION}")
# -- calibration: table-free --
# Raw samples from other tools' recordings (plain text or CSV), for the table-free calibration.
target_sources(redlab_rig_config PRIVATE config/src/sample_file.cpp)

# ---- runtime: what runs the bench
add_library(redlab_rig_runtime
  runtime/src/component.cpp
  runtime/src/sample_source.cpp
  runtime/src/live_pipeline.cpp
  runtime/src/table_controller.cpp
  runtime/src/table_text.cpp
  runtime/src/table_link.cpp
  runtime/src/sensor_link.cpp
  runtime/src/sim_child.cpp
  runtime/src/sim_component.cpp
  runtime/src/run_stats.cpp
  runtime/src/session_command.cpp
  runtime/src/sample_tap.cpp
  runtime/src/session.cpp
  runtime/src/session_setup.cpp
  runtime/src/table_profile.cpp
  runtime/src/calibration_plan.cpp
  runtime/src/calibration_wizard.cpp)
add_library(redlab::rig_runtime ALIAS redlab_rig_runtime)
target_include_directories(redlab_rig_runtime PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/runtime/include>)
# Its headers hold std::thread members: users need the thread library.
target_link_libraries(redlab_rig_runtime PUBLIC redlab::rig_config redlab::rig_sim redlab::daq redlab::estimators
  Threads::Threads PRIVATE PkgConfig::MODBUS fmt::fmt)
redlab_set_warnings(redlab_rig_runtime)
redlab_precompile(redlab_rig_runtime <Eigen/Dense> <fmt/format.h> <string> <vector>)
# -- window: trace taps --
# A compact trace point of every processed set for the window's live charts (trace_tap.hpp).
target_sources(redlab_rig_runtime PRIVATE runtime/src/trace_tap.cpp)
# -- calibration file --
# Applying a calibration file: calibrated block, conversions, R in (m/s²)², the FDI's ρ.
target_sources(redlab_rig_runtime PRIVATE runtime/src/calibration_apply.cpp)
# -- calibration: table-free --
# A table-free calibration from a recording of raw samples (table_free_run.hpp).
target_sources(redlab_rig_runtime PRIVATE runtime/src/table_free_run.cpp)
# -- noise capture --
# A still capture through a sample tap, for `redlab noise` (still_capture.hpp).
target_sources(redlab_rig_runtime PRIVATE runtime/src/still_capture.cpp)
# -- recording: session files --
# The session file (SQLite in WAL mode, rig/docs/session-file.md) and the recorder that writes it.
find_package(SQLite3 REQUIRED)
target_sources(redlab_rig_runtime PRIVATE runtime/src/session_file.cpp runtime/src/recorder.cpp)
target_link_libraries(redlab_rig_runtime PRIVATE SQLite::SQLite3)
# -- replay --
# A session file through the same Session: the recorded sets as a SampleSource (with back-pressure),
# the table played back from its recorded polls, the replay clock (replay_source.hpp); the recorded
# pipeline rebuilt from the file, the what-ifs and the comparison of two runs (session_replay.hpp).
target_sources(redlab_rig_runtime PRIVATE runtime/src/replay_source.cpp runtime/src/session_replay.cpp)
# -- report --
# A session file replayed as recorded and reduced per table position and estimator: bias and
# variance against the table's truth with standard errors, downsampled series (session_report.hpp).
target_sources(redlab_rig_runtime PRIVATE runtime/src/session_report.cpp)
# -- study on a session --
# A session report in the Monte Carlo study's shapes, one point per table position, with the
# closed-form LS and ML covariances of the recording's R and block (session_study.hpp).
target_sources(redlab_rig_runtime PRIVATE runtime/src/session_study.cpp)
# -- export --
# A session file as CSV (one file per table) and as a MAT level-5 file (libmatio, from Debian's
# libmatio-dev), from one flattening of its tables (session_export.hpp, app/docs/export.md).
pkg_check_modules(MATIO REQUIRED IMPORTED_TARGET matio)
target_sources(redlab_rig_runtime PRIVATE runtime/src/session_export.cpp)
target_link_libraries(redlab_rig_runtime PRIVATE PkgConfig::MATIO)

# -- software faults --
# fault/clear/noise on a real board's readings: the plan handed to the reader lock-free, and a
# SampleSource that applies it to every set (faulted_source.hpp).
target_sources(redlab_rig_runtime PRIVATE runtime/src/faulted_source.cpp)

# ---- all of rig/
add_library(redlab_rig INTERFACE)
add_library(redlab::rig ALIAS redlab_rig)
target_link_libraries(redlab_rig INTERFACE redlab::rig_runtime redlab::rig_config redlab::rig_sim)
