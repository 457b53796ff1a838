# redlab::app — the command line: argument handling and wiring only.
add_library(redlab_app
  commands.cpp
  command_errors.cpp
  suggest.cpp
  # -- analyze command --
  analyze_command.cpp
  # -- sim command --
  sim_command.cpp
)
add_library(redlab::app ALIAS redlab_app)
target_include_directories(redlab_app PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}>)
target_link_libraries(redlab_app PUBLIC redlab::rig redlab::estimators CLI11::CLI11
  PRIVATE nlohmann_json::nlohmann_json fmt::fmt)
redlab_set_warnings(redlab_app)
redlab_precompile(redlab_app <CLI/CLI.hpp> <fmt/format.h> <Eigen/Dense> <string> <vector>)

add_executable(redlab main.cpp)
target_link_libraries(redlab PRIVATE redlab::app)
redlab_set_warnings(redlab)
# -- run: run and table commands --
target_sources(redlab_app PRIVATE
  run_command.cpp
  table_command.cpp
  run/dashboard.cpp
  run/dashboard_view.cpp
  run/table_text.cpp
  run/terminal.cpp)
# -- reports: what the study's report and the session report share (numbers, files, plots) --
target_sources(redlab_app PRIVATE report/report_files.cpp report/report_plots.cpp)
# -- study --
target_sources(redlab_app PRIVATE study_command.cpp study/report.cpp)
target_link_libraries(redlab_app PRIVATE redlab::gui)
# -- cal --
target_sources(redlab_app PRIVATE cal_command.cpp)
# -- calibrate --
target_sources(redlab_app PRIVATE calibrate_command.cpp)
# -- noise --
target_sources(redlab_app PRIVATE noise_command.cpp)
# -- record --
target_sources(redlab_app PRIVATE record_command.cpp)
# -- replay --
target_sources(redlab_app PRIVATE replay_command.cpp)
# -- report --
target_sources(redlab_app PRIVATE report_command.cpp report/session_report_writer.cpp)
# -- export --
target_sources(redlab_app PRIVATE export_command.cpp)
# -- gui --
if(REDLAB_WITH_WINDOW)
  target_sources(redlab_app PRIVATE gui_command.cpp)
  target_link_libraries(redlab_app PRIVATE redlab::window)
  target_compile_definitions(redlab_app PRIVATE REDLAB_WITH_WINDOW=1)
endif()
