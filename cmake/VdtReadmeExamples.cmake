# The README's C++ examples are programs that a test builds and runs (label `readme`).
#
# Marker convention: a fenced block whose opening ```cpp line directly follows a line
# `<!-- vdt:compile -->` is a complete program (includes, main). It is written to
# <build>/readme/readme_<n>.cpp with #line directives, so a compile error names README.md's line,
# built against vdt::vdt with the warning set as errors, and run: a nonzero exit fails the test.
# Blocks without the marker are fragments and are not compiled. A README without any marked
# block fails the test `readme.examples_marked`, so the check cannot silently vanish.
# vdt_add_readme_examples(<README.md> [SETUP <command>...]): SETUP runs first, in the blocks'
# working directory, to write the files they read (a test fixture).
function(vdt_add_readme_examples readme)
  cmake_parse_arguments(arg "" "" "SETUP" ${ARGN})
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS "${readme}")
  file(READ "${readme}" text)
  # The marker counts only as a line of its own (the README also names it inside prose).
  set(marker "\n<!-- vdt:compile -->\n")
  set(dir "${CMAKE_CURRENT_BINARY_DIR}/readme")
  file(MAKE_DIRECTORY "${dir}")
  if(arg_SETUP)
    add_test(NAME readme.setup COMMAND ${arg_SETUP} WORKING_DIRECTORY "${dir}")
    set_tests_properties(readme.setup PROPERTIES LABELS readme FIXTURES_SETUP readme_files)
  endif()
  set(n 0)
  set(line 1)  # README.md's line number at the start of `text`
  while(TRUE)
    string(FIND "${text}" "${marker}" at)
    if(at EQUAL -1)
      break()
    endif()
    string(SUBSTRING "${text}" 0 ${at} skipped)
    string(REGEX MATCHALL "\n" newlines "${skipped}")
    list(LENGTH newlines k)
    math(EXPR line "${line} + ${k} + 2")  # the fence line
    string(LENGTH "${marker}" marker_length)
    math(EXPR after "${at} + ${marker_length}")
    string(SUBSTRING "${text}" ${after} -1 text)
    string(FIND "${text}" "```cpp\n" fence)
    if(NOT fence EQUAL 0)
      message(FATAL_ERROR "${readme}:${line}: the line <!-- vdt:compile --> must be directly followed by a ```cpp line")
    endif()
    string(SUBSTRING "${text}" 7 -1 text)
    string(FIND "${text}" "\n```" close)
    if(close EQUAL -1)
      message(FATAL_ERROR "${readme}:${line}: the ```cpp block is not closed")
    endif()
    string(SUBSTRING "${text}" 0 ${close} code)
    string(SUBSTRING "${text}" ${close} -1 text)
    math(EXPR first "${line} + 1")
    math(EXPR n "${n} + 1")
    file(WRITE "${dir}/readme_${n}.cpp.new"
         "// generated from ${readme}:${first}; edit README.md, not this file\n#line ${first} \"README.md\"\n${code}\n")
    configure_file("${dir}/readme_${n}.cpp.new" "${dir}/readme_${n}.cpp" COPYONLY)
    string(REGEX MATCHALL "\n" newlines "${code}")
    list(LENGTH newlines k)
    math(EXPR line "${line} + ${k} + 1")  # `text` now starts at the closing fence's newline

    set(target vdt_readme_${n})
    add_executable(${target} EXCLUDE_FROM_ALL "${dir}/readme_${n}.cpp")
    target_link_libraries(${target} PRIVATE vdt)
    vdt_target_warnings(${target})
    add_test(NAME readme.build_${n} COMMAND "${CMAKE_COMMAND}" --build "${PROJECT_BINARY_DIR}" --target ${target})
    add_test(NAME readme.run_${n} COMMAND ${target} WORKING_DIRECTORY "${dir}")
    set_tests_properties(readme.build_${n} PROPERTIES LABELS readme FIXTURES_SETUP readme_${n})
    set_tests_properties(readme.run_${n} PROPERTIES LABELS readme FIXTURES_REQUIRED "readme_${n};readme_files")
  endwhile()
  add_test(NAME readme.examples_marked COMMAND "${CMAKE_COMMAND}" -E echo "${n} marked C++ blocks in README.md")
  set_tests_properties(readme.examples_marked PROPERTIES LABELS readme)
  if(n EQUAL 0)
    # Fails with a message naming the convention instead of passing with nothing checked.
    set_tests_properties(readme.examples_marked PROPERTIES
      PASS_REGULAR_EXPRESSION "never: README.md has no block marked <!-- vdt:compile -->")
  endif()
  message(STATUS "vdt: ${n} README C++ blocks are built and run by ctest (label readme)")
endfunction()
