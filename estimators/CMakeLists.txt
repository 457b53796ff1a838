# redlab::estimators — the method's mathematics: geometry, analysis, estimators, FDI.
# Pure computation: depends on Eigen only (no I/O, threads, Qt, VTK, termios or libmodbus).
add_library(redlab_estimators
  src/block.cpp
  src/presets.cpp
  src/random.cpp
  src/number_text.cpp
  # -- stats and fault detection --
  src/parity.cpp
  src/fdi.cpp
  src/stats.cpp
  # -- configuration analysis --
  src/analysis.cpp
  # -- estimators --
  src/estimator.cpp
  src/linear_estimation.cpp
  src/no_redundancy.cpp
  src/least_squares.cpp
  src/bayesian.cpp
  src/kalman.cpp
  src/neural_net.cpp
  src/neural_net_data.cpp
  src/neural_net_estimator.cpp
  src/neural_net_lm.cpp
  src/neural_net_text.cpp
)
add_library(redlab::estimators ALIAS redlab_estimators)
target_include_directories(redlab_estimators PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(redlab_estimators PUBLIC Eigen3::Eigen)
target_compile_features(redlab_estimators PUBLIC cxx_std_20)
redlab_set_warnings(redlab_estimators)
redlab_precompile(redlab_estimators <Eigen/Dense> <string> <vector>)
# -- pipe: estimator bank --
target_sources(redlab_estimators PRIVATE src/estimator_bank.cpp)
# -- study: signals --
target_sources(redlab_estimators PRIVATE
  src/shaping_filter.cpp
  src/spectrum.cpp)
# -- study: Monte Carlo --
target_sources(redlab_estimators PRIVATE src/study.cpp src/study_claims.cpp src/study_theory.cpp)
# -- calibration --
target_sources(redlab_estimators PRIVATE src/calibration.cpp src/table_offsets.cpp)
# -- calibration: table-free --
target_sources(redlab_estimators PRIVATE src/table_free_calibration.cpp)
# -- noise --
target_sources(redlab_estimators PRIVATE src/noise.cpp)
