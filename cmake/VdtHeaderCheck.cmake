# Header self-containment: every public header (include/vdt/**/*.hpp outside detail/) is compiled
# alone, included twice, in a generated translation unit of its own. Four variants: C++17 and
# C++20, each with exceptions and RTTI and without them, all with the full warning set as errors.
# The objects are not part of `all`; the ctest test `headers` builds target vdt_header_check.
function(vdt_add_header_check)
  file(GLOB_RECURSE headers RELATIVE "${PROJECT_SOURCE_DIR}/include"
       CONFIGURE_DEPENDS "${PROJECT_SOURCE_DIR}/include/vdt/*.hpp")
  list(FILTER headers EXCLUDE REGEX "/detail/")
  set(dir "${CMAKE_CURRENT_BINARY_DIR}/header_check")
  set(sources "")
  foreach(header IN LISTS headers)
    string(MAKE_C_IDENTIFIER "${header}" id)
    set(src "${dir}/${id}.cpp")
    file(CONFIGURE OUTPUT "${src}" CONTENT
      "// generated: ${header} must compile on its own and survive a second inclusion\n#include <${header}>\n#include <${header}>\n")
    list(APPEND sources "${src}")
  endforeach()

  set(variants cxx17 cxx20 cxx17_noexcept cxx20_noexcept)
  set(targets "")
  foreach(variant IN LISTS variants)
    set(target vdt_header_check_${variant})
    add_library(${target} OBJECT EXCLUDE_FROM_ALL ${sources})
    target_link_libraries(${target} PRIVATE vdt)
    string(REGEX MATCH "[0-9]+" std "${variant}")
    set_target_properties(${target} PROPERTIES CXX_STANDARD ${std} CXX_STANDARD_REQUIRED ON CXX_EXTENSIONS OFF)
    # -O0 -g0: this checks that headers compile cleanly, not code generation, and keeps 80 TUs cheap.
    target_compile_options(${target} PRIVATE ${VDT_WARNING_FLAGS} -Werror -O0 -g0)
    if(variant MATCHES "noexcept")
      target_compile_options(${target} PRIVATE -fno-exceptions -fno-rtti)
    endif()
    list(APPEND targets ${target})
  endforeach()
  add_custom_target(vdt_header_check)
  add_dependencies(vdt_header_check ${targets})
  list(LENGTH headers n)
  message(STATUS "vdt: header self-containment check covers ${n} public headers x ${variants}")

  add_test(NAME headers
    COMMAND "${CMAKE_COMMAND}" --build "${PROJECT_BINARY_DIR}" --target vdt_header_check)
  set_tests_properties(headers PROPERTIES LABELS headers)
endfunction()
