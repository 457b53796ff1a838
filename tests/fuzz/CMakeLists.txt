# libFuzzer targets (clang only; configured by REDLAB_FUZZ in the top-level build, which builds
# everything with ASan and UBSan, and the libraries the inputs reach with fuzzer coverage). scripts/run-fuzz
# configures build-fuzz/, builds these and runs each on a copy of its seed corpus.
function(redlab_add_fuzz_target name)
  cmake_parse_arguments(F "" "" "LIBS" ${ARGN})
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE ${F_LIBS})
  target_compile_options(${name} PRIVATE -fsanitize=fuzzer-no-link)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  redlab_set_warnings(${name})
endfunction()

redlab_add_fuzz_target(fuzz_serial_decoder LIBS redlab::daq)
redlab_add_fuzz_target(fuzz_can_reassembler LIBS redlab::daq)
redlab_add_fuzz_target(fuzz_block_toml LIBS redlab::rig)
redlab_add_fuzz_target(fuzz_rig_toml LIBS redlab::rig)

# Regenerates the binary seeds from the encoders: fuzz_make_seeds tests/fuzz/corpus
add_executable(fuzz_make_seeds make_seed_corpus.cpp)
target_link_libraries(fuzz_make_seeds PRIVATE redlab::daq)
redlab_set_warnings(fuzz_make_seeds)
