# REDLAB_TSAN: every target with ThreadSanitizer (clang; scripts/build --tsan configures it in
# build-tsan/). Included from the top-level CMakeLists.txt only.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "REDLAB_TSAN is set up for clang (configure with CC=clang-14 CXX=clang++-14, "
                      "or run scripts/build --tsan)")
endif()
if(REDLAB_SANITIZE OR REDLAB_FUZZ)
  message(FATAL_ERROR "REDLAB_TSAN cannot be combined with REDLAB_SANITIZE or REDLAB_FUZZ (ThreadSanitizer "
                      "and AddressSanitizer cannot share a binary); use its own build directory")
endif()
add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)

# The runtime is linked by hand, without its C++ part: tests/support/alloc_counter.cpp replaces
# the global operator new/delete, and clang 14's libclang_rt.tsan_cxx defines them as strong
# symbols (ASan's are weak), so the driver's usual runtimes do not link with it
# ("multiple definition of operator new"). Without tsan_cxx, new/delete are libstdc++'s (or the
# counter's) on top of malloc/free, which the main runtime intercepts: every heap block is still
# tracked. (-shared-libsan would avoid this too, but Debian's shared TSan runtime crashes at start.)
execute_process(COMMAND ${CMAKE_CXX_COMPILER} -print-runtime-dir
                OUTPUT_VARIABLE redlab_tsan_dir OUTPUT_STRIP_TRAILING_WHITESPACE)
set(redlab_tsan_runtime ${redlab_tsan_dir}/libclang_rt.tsan-${CMAKE_SYSTEM_PROCESSOR}.a)
if(NOT EXISTS ${redlab_tsan_runtime})
  message(FATAL_ERROR "REDLAB_TSAN: ThreadSanitizer runtime ${redlab_tsan_runtime} not found; install "
                      "libclang-rt-14-dev (scripts/install-deps)")
endif()
add_link_options(-fsanitize=thread -fno-sanitize-link-runtime
  "LINKER:--whole-archive,${redlab_tsan_runtime},--no-whole-archive"
  "LINKER:--dynamic-list=${redlab_tsan_runtime}.syms")
