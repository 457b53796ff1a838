find_package(benchmark REQUIRED)
# -- estimator and FDI benchmarks --
add_executable(bench_fdi bench_fdi.cpp)
target_link_libraries(bench_fdi PRIVATE redlab::estimators benchmark::benchmark)
redlab_set_warnings(bench_fdi)
add_executable(bench_neural_net bench_neural_net.cpp)
target_link_libraries(bench_neural_net PRIVATE redlab::estimators benchmark::benchmark)
redlab_set_warnings(bench_neural_net)
add_executable(bench_codecs bench_codecs.cpp)
target_link_libraries(bench_codecs PRIVATE redlab::daq benchmark::benchmark)
redlab_set_warnings(bench_codecs)
add_executable(bench_estimators bench_estimators.cpp)
target_link_libraries(bench_estimators PRIVATE redlab::estimators benchmark::benchmark)
redlab_set_warnings(bench_estimators)
# -- pipe: live pipeline latency and estimator bank --
add_executable(bench_pipeline_latency bench_pipeline_latency.cpp)
target_link_libraries(bench_pipeline_latency PRIVATE redlab::rig redlab::estimators util benchmark::benchmark)
redlab_set_warnings(bench_pipeline_latency)
# -- run: per-sample bookkeeping of `redlab run` against the bank update --
add_executable(bench_run_stats bench_run_stats.cpp)
target_link_libraries(bench_run_stats PRIVATE redlab::app redlab::rig benchmark::benchmark)
redlab_set_warnings(bench_run_stats)
# -- study: Monte Carlo throughput and thread scaling --
add_executable(bench_study bench_study.cpp)
target_link_libraries(bench_study PRIVATE redlab::rig redlab::estimators benchmark::benchmark)
redlab_set_warnings(bench_study)
# -- calibration: fit --
add_executable(bench_calibration_fit bench_calibration_fit.cpp)
target_link_libraries(bench_calibration_fit PRIVATE redlab::estimators benchmark::benchmark)
redlab_set_warnings(bench_calibration_fit)
# -- calibration: table-free --
add_executable(bench_table_free bench_table_free.cpp)
target_link_libraries(bench_table_free PRIVATE redlab::estimators benchmark::benchmark)
redlab_set_warnings(bench_table_free)
# -- calibration: Allan deviation --
add_executable(bench_allan bench_allan.cpp)
target_link_libraries(bench_allan PRIVATE redlab::estimators benchmark::benchmark)
redlab_set_warnings(bench_allan)
# -- record: session file writer against a bare SQLite bulk insert --
find_package(SQLite3 REQUIRED)
add_executable(bench_recorder bench_recorder.cpp)
target_link_libraries(bench_recorder PRIVATE redlab::rig SQLite::SQLite3 fmt::fmt benchmark::benchmark)
redlab_set_warnings(bench_recorder)
# -- replay: a one-hour 1 kHz session through the Session as fast as possible, against the pipeline
# fed from memory and the file read alone --
add_executable(bench_replay bench_replay.cpp)
target_link_libraries(bench_replay PRIVATE redlab::rig fmt::fmt benchmark::benchmark)
target_include_directories(bench_replay PRIVATE ${PROJECT_SOURCE_DIR}/tests/support)
redlab_set_warnings(bench_replay)
# -- window: frame rate and sample-to-screen latency of the 3D view and the live charts at 2 kHz,
# against the same scene with the charts hidden (a private Xvfb, software rendering) --
if(REDLAB_WITH_WINDOW)
  add_executable(bench_window bench_window.cpp)
  target_link_libraries(bench_window PRIVATE redlab::window redlab::gui redlab::rig benchmark::benchmark)
  redlab_set_warnings(bench_window)
endif()
# -- reader: the live pipeline's reader wake-up latency on a pty, idle vs CPU hog, SCHED_OTHER vs
# SCHED_FIFO, against an idle normal-priority baseline in the same run; the pty's buffer --
add_executable(bench_reader_wakeup bench_reader_wakeup.cpp)
target_link_libraries(bench_reader_wakeup PRIVATE redlab::rig redlab::estimators util benchmark::benchmark)
redlab_set_warnings(bench_reader_wakeup)
