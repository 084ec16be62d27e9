# Runs one libFuzzer target for SECONDS on a fresh scratch corpus seeded from SEEDS.
cmake_minimum_required(VERSION 3.25)
file(REMOVE_RECURSE "${SCRATCH}")
file(MAKE_DIRECTORY "${SCRATCH}")
file(GLOB seeds "${SEEDS}/*")
list(LENGTH seeds n)
if(n LESS 10)
  message(FATAL_ERROR "the seed corpus ${SEEDS} has only ${n} files")
endif()
file(COPY ${seeds} DESTINATION "${SCRATCH}")
execute_process(COMMAND "${FUZZER}" -max_total_time=${SECONDS} -print_final_stats=1
                        -artifact_prefix=${SCRATCH}/crash- "${SCRATCH}"
                RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "${FUZZER} found a failure (exit ${rc}); the input is in ${SCRATCH}/crash-*")
endif()
