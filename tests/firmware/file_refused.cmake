# vdt/io/file.hpp in a VDT_FREESTANDING build must stop the compile with its own #error (cmake -P,
# run by ctest): -DCXX=<compiler> -DINCLUDE=<vdt include dir> -DWORK=<scratch dir>
cmake_minimum_required(VERSION 3.25)
file(MAKE_DIRECTORY "${WORK}")
file(WRITE "${WORK}/file_io.cpp" "#define VDT_FREESTANDING 1\n#include <vdt/io/file.hpp>\n")
execute_process(COMMAND "${CXX}" -std=c++17 -fsyntax-only -Wfatal-errors "-I${INCLUDE}" "${WORK}/file_io.cpp"
                RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE out)
if(rc EQUAL 0)
  message(FATAL_ERROR "vdt/io/file.hpp compiled with VDT_FREESTANDING=1; it must refuse")
endif()
string(FIND "${out}" "reads files with fopen and malloc: not in a VDT_FREESTANDING build" at)
if(at EQUAL -1)
  message(FATAL_ERROR "vdt/io/file.hpp failed with VDT_FREESTANDING=1, but not with its own error:\n${out}")
endif()
message(STATUS "vdt/io/file.hpp refuses a freestanding build")
