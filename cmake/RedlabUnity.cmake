# Unity builds for the test executables: CMake compiles a test target's files a few at a time as
# one translation unit, so GTest, Eigen and the headers under test are parsed, and the templates
# the files share are instantiated and optimised, once per group instead of once per file. A test
# file is mostly such shared material (g++ parses <gtest/gtest.h> and <Eigen/Dense> in 3.2 s per
# file; see cmake/RedlabPch.cmake), and the g++ build has no precompiled test header.
#
# The libraries are compiled file by file. Their files instantiate mostly different templates, and
# a group is as slow as its files together: measured in the ASan build on 2 loaded cores, the group
# holding table_free_calibration.cpp took 633 s where the slowest single file takes 194 s, and the
# rest of the build waits for the library. scripts/build prints the slowest translation units of
# each build (scripts/compile-times).
#
# A file of a test target must not give a file-local name (anonymous namespace, static) that another
# file of the same target gives too; redlab_add_test(... NO_UNITY) builds a target file by file.
option(REDLAB_UNITY_BUILD "Compile each test executable's files in groups (CMake unity builds)" ON)

# g++ warns (-Wsubobject-linkage) when a class with linkage has a member of a file-local type and
# its definition comes from an included file rather than the main one, which is where a unity
# build puts every source; the types are file-local on purpose, so that warning is off there.
function(redlab_unity_build)
  if(REDLAB_UNITY_BUILD)
    set_target_properties(${ARGN} PROPERTIES UNITY_BUILD ON UNITY_BUILD_BATCH_SIZE 6)
    if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
      foreach(t IN LISTS ARGN)
        target_compile_options(${t} PRIVATE -Wno-subobject-linkage)
      endforeach()
    endif()
  endif()
endfunction()
