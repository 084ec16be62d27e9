# The same seed gives the same bytes on another compiler: builds examples/synth.cpp again with
# OTHER_CXX (clang++-14 next to a GCC build), runs both programs on the same seeds and requires
# byte-identical files. The order in which C++ evaluates an argument list is unspecified, so a
# draw that is not sequenced shows here first (docs/sim_shards.md).
#   cmake -DOTHER_CXX=... -DSOURCE=<repo> -DEIGEN=<dir> -DSYNTH=<this build's vdt_synth> -DWORK=<dir> -P cross_compiler.cmake
file(REMOVE_RECURSE "${WORK}")
file(MAKE_DIRECTORY "${WORK}")
execute_process(COMMAND "${OTHER_CXX}" -std=c++17 -O2 -DNDEBUG -I "${SOURCE}/include" -isystem "${EIGEN}"
                        -I "${SOURCE}/examples" "${SOURCE}/examples/synth.cpp" -o "${WORK}/synth_other"
                RESULT_VARIABLE rc)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "building vdt_synth with ${OTHER_CXX} failed (${rc})")
endif()
foreach(grid coarse lss)
  foreach(which this other)
    if(which STREQUAL "this")
      set(program "${SYNTH}")
    else()
      set(program "${WORK}/synth_other")
    endif()
    execute_process(COMMAND "${program}" --seed-begin 0 --count 27 --mix all --grid ${grid} --shard-size 16
                            --out "${WORK}/${which}_${grid}" --quiet
                    RESULT_VARIABLE rc OUTPUT_QUIET)
    if(NOT rc EQUAL 0)
      message(FATAL_ERROR "${program} --grid ${grid} failed (${rc})")
    endif()
  endforeach()
  foreach(f dataset.json shard_00000.safetensors shard_00001.safetensors)
    execute_process(COMMAND "${CMAKE_COMMAND}" -E compare_files "${WORK}/this_${grid}/${f}" "${WORK}/other_${grid}/${f}"
                    RESULT_VARIABLE differ)
    if(differ)
      message(FATAL_ERROR "--grid ${grid}: ${f} differs between this build and ${OTHER_CXX}'s")
    endif()
  endforeach()
  message(STATUS "--grid ${grid}: 27 samples of the 'all' mix byte-identical from both compilers")
endforeach()
