find_package(GTest REQUIRED)
include(GoogleTest)

# The headers nearly every test parses, compiled once per build and reused by every test target
# (cmake/RedlabPch.cmake): about 2 s less per test translation unit. Every test links Eigen, so
# the headers the precompiled one stands for are found even if a compiler declines it.
# Clang only (the sanitizer builds): g++ 12 at -O2 reports false -Warray-bounds errors in
# std::string's operator+ inlined into test bodies when GTest comes from a precompiled header
# (tests/rig/test_block_file.cpp:97), which -Werror turns into a failed build.
set(redlab_test_pch OFF)
if(REDLAB_PCH AND CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  set(redlab_test_pch ON)
endif()
if(redlab_test_pch)
  add_library(redlab_test_pch STATIC support/pch_anchor.cpp)
  target_link_libraries(redlab_test_pch PRIVATE GTest::gtest Eigen3::Eigen)
  redlab_set_warnings(redlab_test_pch)
  target_precompile_headers(redlab_test_pch PRIVATE <gtest/gtest.h> <Eigen/Dense> <string> <vector>)
endif()

# redlab_add_test(<name> SOURCES <files...> LIBS <targets...> [NO_UNITY])
# One executable per test area; GTest discovers the individual tests for CTest. Its files are
# compiled in groups (cmake/RedlabUnity.cmake) unless NO_UNITY: for files that each define their
# own fixtures of the same names.
function(redlab_add_test name)
  cmake_parse_arguments(T "NO_UNITY" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main Eigen3::Eigen)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests/support)
  redlab_set_warnings(${name})
  if(NOT T_NO_UNITY)
    redlab_unity_build(${name})
  endif()
  if(redlab_test_pch)
    target_precompile_headers(${name} REUSE_FROM redlab_test_pch)
  endif()
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)
endfunction()

# Replaces operator new in the test executable that links it, to count allocations.
add_library(redlab_test_alloc STATIC support/alloc_counter.cpp)
target_include_directories(redlab_test_alloc PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/support>)
redlab_set_warnings(redlab_test_alloc)

# Every relative link in the tracked Markdown files resolves (scripts/check-links).
add_test(NAME check_links COMMAND ${PROJECT_SOURCE_DIR}/scripts/check-links
  WORKING_DIRECTORY ${PROJECT_SOURCE_DIR})
set_tests_properties(check_links PROPERTIES LABELS unit)

add_subdirectory(estimators)
add_subdirectory(daq)
add_subdirectory(rig)
add_subdirectory(gui)
add_subdirectory(app)
add_subdirectory(lab_manuals)
add_subdirectory(package)

# redlab_threaded_tests: every test executable of tests/daq, tests/rig and tests/app (the runtime,
# the transports and the command line), whatever their names, and the redlab binary the app tests
# run. The ThreadSanitizer build builds only this (scripts/build --tsan).
add_custom_target(redlab_threaded_tests)
add_dependencies(redlab_threaded_tests redlab)
foreach(area daq rig app)
  get_property(area_targets DIRECTORY ${area} PROPERTY BUILDSYSTEM_TARGETS)
  foreach(t IN LISTS area_targets)
    get_target_property(t_type ${t} TYPE)
    if(t_type STREQUAL "EXECUTABLE" AND t MATCHES "^test_")
      add_dependencies(redlab_threaded_tests ${t})
    endif()
  endforeach()
endforeach()
if(REDLAB_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()
if(REDLAB_FUZZ)
  add_subdirectory(fuzz)
endif()
