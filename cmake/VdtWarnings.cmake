# The warning set that vdt's own targets (tests, examples, benchmarks, header checks) build with.
set(VDT_WARNING_FLAGS -Wall -Wextra -Wpedantic -Wshadow -Wconversion)

function(vdt_target_warnings target)
  if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(${target} PRIVATE ${VDT_WARNING_FLAGS})
    if(VDT_WARNINGS_AS_ERRORS)
      target_compile_options(${target} PRIVATE -Werror)
    endif()
  endif()
endfunction()
