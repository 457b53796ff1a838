redlab_add_test(test_estimators_number_text
  SOURCES test_number_text.cpp
  LIBS redlab::estimators)
redlab_add_test(test_estimators_geometry
  SOURCES test_block.cpp test_presets.cpp
  LIBS redlab::estimators)
# -- stats and fault detection tests --
redlab_add_test(test_estimators_fdi
  SOURCES test_stats.cpp test_parity.cpp test_fdi.cpp
  LIBS redlab::estimators)
redlab_add_test(test_estimators_fdi_allocations
  SOURCES test_fdi_allocations.cpp
  LIBS redlab::estimators redlab_test_alloc)
# -- configuration analysis tests --
redlab_add_test(test_estimators_analysis
  SOURCES test_analysis.cpp
  LIBS redlab::estimators)
# -- estimator tests --
redlab_add_test(test_estimators_linear
  SOURCES test_no_redundancy.cpp test_least_squares.cpp test_bayesian.cpp test_kalman.cpp
  LIBS redlab::estimators)
redlab_add_test(test_estimators_allocations
  SOURCES test_estimator_allocations.cpp
  LIBS redlab::estimators redlab_test_alloc)
redlab_add_test(test_estimators_neural_net
  SOURCES test_neural_net.cpp
  LIBS redlab::estimators)
redlab_add_test(test_estimators_nn_allocations
  SOURCES test_neural_net_allocations.cpp
  LIBS redlab::estimators redlab_test_alloc)
# -- pipe: estimator bank tests --
redlab_add_test(test_estimators_bank
  SOURCES test_estimator_bank.cpp
  LIBS redlab::estimators redlab_test_alloc)
# -- study: signals tests --
redlab_add_test(test_estimators_signals
  SOURCES test_shaping_filter.cpp test_spectrum.cpp
  LIBS redlab::estimators)
redlab_add_test(test_estimators_signals_allocations
  SOURCES test_shaping_filter_allocations.cpp
  LIBS redlab::estimators redlab_test_alloc)
# -- study: Monte Carlo tests --
redlab_add_test(test_estimators_study
  SOURCES test_study.cpp test_study_claims.cpp
  LIBS redlab::estimators)
# -- calibration tests --
redlab_add_test(test_estimators_calibration
  SOURCES test_calibration.cpp
  LIBS redlab::estimators)
# -- calibration: table offsets tests --
redlab_add_test(test_estimators_table_offsets
  SOURCES test_table_offsets.cpp
  LIBS redlab::estimators)
# -- noise tests --
redlab_add_test(test_estimators_noise
  SOURCES test_noise.cpp
  LIBS redlab::estimators)
# -- calibration: table-free tests --
redlab_add_test(test_estimators_table_free
  SOURCES test_table_free_calibration.cpp
  LIBS redlab::estimators)
