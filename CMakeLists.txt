cmake_minimum_required(VERSION 3.25)
project(redlab VERSION 0.1.0 LANGUAGES C CXX)

# The whole build's policy lives here: language level, warnings, sanitizers.
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

option(REDLAB_WARNINGS_AS_ERRORS "Treat warnings in RedLab's own code as errors" ON)
option(REDLAB_SANITIZE "Build everything with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(REDLAB_TSAN "Build everything with ThreadSanitizer (clang; scripts/build --tsan)" OFF)
option(REDLAB_BUILD_TESTS "Build the test suite" ON)
option(REDLAB_BUILD_BENCHMARKS "Build the Google Benchmark targets under tests/bench" ON)
# Drawing (gui/): the plots of the reports (VTK, offscreen) and the bench's window (`redlab gui`:
# Qt 5 Widgets with VTK's QVTKOpenGLNativeWidget). Off, the estimators and the command line build
# without VTK, Qt, MPI or X11: reports then say that their plots are not built.
option(REDLAB_WITH_GUI "Build the plots (VTK) and the window (Qt); off: no VTK or Qt needed" ON)
include(CMakeDependentOption)
cmake_dependent_option(REDLAB_WITH_WINDOW "Build the Qt window (redlab gui)" ON "REDLAB_WITH_GUI" OFF)
if(REDLAB_BUILD_TESTS AND NOT REDLAB_WITH_GUI)
  message(FATAL_ERROR "The test suite checks the plots and the window, so it needs REDLAB_WITH_GUI=ON. "
                      "Configure with -DREDLAB_BUILD_TESTS=OFF to build RedLab without VTK and Qt.")
endif()

include(cmake/RedlabWarnings.cmake)
include(cmake/RedlabPch.cmake)
include(cmake/RedlabUnity.cmake)

if(REDLAB_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()
# ThreadSanitizer: its own build (build-tsan/); not with REDLAB_SANITIZE or REDLAB_FUZZ.
if(REDLAB_TSAN)
  include(cmake/RedlabThreadSanitizer.cmake)
endif()

# libFuzzer targets under tests/fuzz (scripts/run-fuzz). Needs clang. With ASan and UBSan on
# everything; the coverage that guides the fuzzer only where the fuzz targets' inputs go (the
# libraries listed after add_subdirectory below, and the targets themselves), since compiling every
# test with it would cost the sanitizer build time for nothing.
option(REDLAB_FUZZ "Build the libFuzzer targets under tests/fuzz (clang only)" OFF)
if(REDLAB_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "REDLAB_FUZZ needs clang (libFuzzer); configure with CC=clang-14 CXX=clang++-14, "
                        "or run scripts/run-fuzz")
  endif()
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(tomlplusplus REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(fmt REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(MODBUS REQUIRED IMPORTED_TARGET libmodbus>=3.1.6)
find_package(Threads REQUIRED)
if(REDLAB_WITH_GUI)
  # gui/: VTK's charts, rendered offscreen. Debian's VTK 9.1 needs MPI found first (its VTK::mpi
  # target links MPI::MPI_C), and is built for X11 only, hence X11 for the display check.
  find_package(MPI REQUIRED COMPONENTS C)
  set(redlab_vtk_components
    CommonCore CommonDataModel ChartsCore ViewsContext2D RenderingCore RenderingContext2D
    RenderingContextOpenGL2 RenderingOpenGL2 RenderingFreeType InteractionStyle IOImage)
  if(REDLAB_WITH_WINDOW)
    # The window: Qt Widgets (Qt Test for its panels' tests) and VTK's Qt widget, sources and glyphs.
    find_package(Qt5 5.15 REQUIRED COMPONENTS Widgets Test)
    list(APPEND redlab_vtk_components GUISupportQt FiltersSources FiltersGeneral FiltersCore)
  endif()
  find_package(VTK REQUIRED COMPONENTS ${redlab_vtk_components})
  find_package(X11 REQUIRED)
endif()

add_subdirectory(estimators)
add_subdirectory(daq)
add_subdirectory(rig)
add_subdirectory(gui)
add_subdirectory(app)

# The fuzz targets' inputs are decoded and parsed in these (tests/fuzz): coverage for libFuzzer.
if(REDLAB_FUZZ)
  foreach(fuzzed redlab_daq redlab_estimators redlab_rig_config redlab_rig_sim)
    target_compile_options(${fuzzed} PRIVATE -fsanitize=fuzzer-no-link)
  endforeach()
endif()

if(REDLAB_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

# Installing, the Debian package, and RedLab::estimators for other projects.
include(cmake/RedlabInstall.cmake)
