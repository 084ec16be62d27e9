# A detail/ header included directly must stop the build with internal_header.hpp's error, and
# compile once a public header came first (cmake -P script, run by ctest).
# -DCXX=<compiler> -DHEADER=vdt/detail/<name>.hpp -DINCLUDES=<dir>|<dir>... -DWORK=<scratch dir>
cmake_minimum_required(VERSION 3.25)
string(REPLACE "|" ";" include_dirs "${INCLUDES}")
set(flags -std=c++17 -fsyntax-only)
foreach(d IN LISTS include_dirs)
  list(APPEND flags "-I${d}")
endforeach()
file(MAKE_DIRECTORY "${WORK}")

file(WRITE "${WORK}/direct.cpp" "#include <${HEADER}>\n")
# -Wfatal-errors: stop at the guard's #error instead of parsing the rest (all of Eigen, for gemm_kernels).
execute_process(COMMAND "${CXX}" ${flags} -Wfatal-errors "${WORK}/direct.cpp"
                RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE out)
if(rc EQUAL 0)
  message(FATAL_ERROR "including <${HEADER}> directly compiled; it must fail (include vdt/detail/internal_header.hpp first)")
endif()
string(FIND "${out}" "vdt/detail/ headers are internal" at)
if(at EQUAL -1)
  message(FATAL_ERROR "including <${HEADER}> directly failed, but not with internal_header.hpp's error:\n${out}")
endif()

file(WRITE "${WORK}/after_config.cpp" "#include <vdt/config.hpp>\n#include <${HEADER}>\n")
execute_process(COMMAND "${CXX}" ${flags} "${WORK}/after_config.cpp"
                RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE out)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "<${HEADER}> after <vdt/config.hpp> does not compile:\n${out}")
endif()
message(STATUS "<${HEADER}>: refused alone, compiles after a public header")
