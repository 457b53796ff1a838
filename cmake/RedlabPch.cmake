# Precompiled headers for the third-party headers that most translation units parse.
# Measured on these machines at -O2 -g1, parsing alone costs per translation unit:
# <CLI/CLI.hpp> 6.2 s, <toml++/toml.h> 1.7 s, <Eigen/Dense> 1.7 s, <gtest/gtest.h> 1.5 s,
# <fmt/format.h> 0.8 s. CI builds the project three times (normal, ASan, TSan) on 2 cores, so
# compiling each once per target (libraries) or once per build (tests) saves minutes per pass.
option(REDLAB_PCH "Precompile the heavy third-party headers (Eigen, GTest, CLI11, fmt, toml++)" ON)

# redlab_precompile(<target> <header>...): the target's translation units get the headers
# precompiled (each target builds its own; for libraries of many translation units).
function(redlab_precompile target)
  if(REDLAB_PCH)
    target_precompile_headers(${target} PRIVATE ${ARGN})
  endif()
endfunction()
