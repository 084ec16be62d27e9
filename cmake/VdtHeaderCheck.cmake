# Header hygiene, four checks (label `headers`; the dev workflow runs them, no other preset):
#
# 1. Self-containment: every public header (include/vdt/**/*.hpp outside detail/) is compiled
#    alone, included twice, in a generated translation unit of its own, with the full warning set
#    as errors. Each such TU is compiled twice: C++17 with exceptions and RTTI, and C++20 without
#    them, so a header is proved self-contained under both standards (libstdc++'s transitive
#    includes differ between them) and both exception modes. The two other combinations (C++20
#    with exceptions, C++17 without) compile one TU that includes every public header. That is
#    2N + 2 TUs instead of 4N; every header still compiles in all four modes.
#    Parsing Eigen is most of such a TU, so the headers that include Eigen anyway, and whose own
#    #include lines all come before their code, start from a precompiled <Eigen/Core> (one per
#    mode): a TU then takes about a third of the time, and proves the same thing, since their
#    code can only run after Eigen/Core was included (tests/headers/eigen_headers.py says why,
#    picks them at configure time, and its test `headers.eigen_set` fails when an edit changed
#    the set since: reconfigure). Every other header compiles alone without it.
# 2. Linking: the C++17 objects are linked into one program together with tests/headers/
#    instantiate_*.cpp (one per module), which explicitly instantiate each module's typical
#    templates. A header that compiles but defines a non-inline function (a multiple definition
#    once two TUs include it) or a template that does not instantiate fails here.
# 3. detail/ refuses direct inclusion: for each detail header, a TU including only it must fail
#    with vdt/detail/internal_header.hpp's error, and the same TU with vdt/config.hpp first must
#    compile (so the failure is the guard, not something else).
#
# Nothing here is part of `all`; the ctest tests build the targets they need.
function(vdt_add_header_check)
  set(include_root "${PROJECT_SOURCE_DIR}/include")
  file(GLOB_RECURSE headers RELATIVE "${include_root}" CONFIGURE_DEPENDS "${include_root}/vdt/*.hpp")
  set(details "${headers}")
  list(FILTER headers EXCLUDE REGEX "/detail/")
  list(FILTER details INCLUDE REGEX "/detail/")
  set(dir "${CMAKE_CURRENT_BINARY_DIR}/header_check")
  execute_process(COMMAND "${VDT_PYTHON}" "${PROJECT_SOURCE_DIR}/tests/headers/eigen_headers.py" "${include_root}"
    OUTPUT_VARIABLE eigen_headers RESULT_VARIABLE eigen_rc)
  if(NOT eigen_rc EQUAL 0)
    message(FATAL_ERROR "tests/headers/eigen_headers.py failed (${eigen_rc})")
  endif()
  set(sources "")
  set(eigen_sources "")
  set(all_includes "")
  foreach(header IN LISTS headers)
    string(MAKE_C_IDENTIFIER "${header}" id)
    set(src "${dir}/${id}.cpp")
    file(CONFIGURE OUTPUT "${src}" CONTENT
      "// generated: ${header} must compile on its own and survive a second inclusion\n#include <${header}>\n#include <${header}>\n")
    if(header IN_LIST eigen_headers)
      list(APPEND eigen_sources "${src}")
    else()
      list(APPEND sources "${src}")
    endif()
    string(APPEND all_includes "#include <${header}>\n")
  endforeach()
  set(all_src "${dir}/all_public_headers.cpp")
  file(CONFIGURE OUTPUT "${all_src}" CONTENT "// generated: every public header in one TU\n${all_includes}")

  # -O0 -g0: these check that headers compile cleanly, not code generation.
  set(flags ${VDT_WARNING_FLAGS} -Werror -O0 -g0)
  set(targets "")
  foreach(variant cxx17 cxx20_noexcept cxx20 cxx17_noexcept cxx17_eigen cxx20_noexcept_eigen)
    set(target vdt_header_check_${variant})
    if(variant MATCHES "_eigen$")
      set(variant_sources ${eigen_sources})
    elseif(variant STREQUAL "cxx17" OR variant STREQUAL "cxx20_noexcept")
      set(variant_sources ${sources})
    else()
      set(variant_sources ${all_src})
    endif()
    add_library(${target} OBJECT EXCLUDE_FROM_ALL ${variant_sources})
    target_link_libraries(${target} PRIVATE vdt)
    string(REGEX MATCH "[0-9]+" std "${variant}")
    set_target_properties(${target} PROPERTIES CXX_STANDARD ${std} CXX_STANDARD_REQUIRED ON CXX_EXTENSIONS OFF)
    target_compile_options(${target} PRIVATE ${flags})
    if(variant MATCHES "noexcept")
      target_compile_options(${target} PRIVATE -fno-exceptions -fno-rtti)
    endif()
    if(variant MATCHES "_eigen$")
      target_precompile_headers(${target} PRIVATE <Eigen/Core>)
    endif()
    list(APPEND targets ${target})
  endforeach()

  # 2. One program: every header's C++17 object plus the per-module instantiations.
  file(GLOB instantiations CONFIGURE_DEPENDS "${PROJECT_SOURCE_DIR}/tests/headers/instantiate_*.cpp")
  add_executable(vdt_header_link EXCLUDE_FROM_ALL "${PROJECT_SOURCE_DIR}/tests/headers/link_main.cpp"
    ${instantiations} $<TARGET_OBJECTS:vdt_header_check_cxx17> $<TARGET_OBJECTS:vdt_header_check_cxx17_eigen>)
  target_link_libraries(vdt_header_link PRIVATE vdt)
  set_target_properties(vdt_header_link PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON CXX_EXTENSIONS OFF)
  target_compile_options(vdt_header_link PRIVATE ${flags})
  # The instantiation TUs (not self-containment checks) start from the same precompiled Eigen.
  target_precompile_headers(vdt_header_link REUSE_FROM vdt_header_check_cxx17_eigen)
  list(APPEND targets vdt_header_link)

  add_custom_target(vdt_header_check)
  add_dependencies(vdt_header_check ${targets})
  list(LENGTH headers n)
  list(LENGTH eigen_headers n_eigen)
  list(LENGTH instantiations n_inst)
  message(STATUS "vdt: header check: ${n} public headers alone (C++17; C++20 -fno-exceptions; ${n_eigen} of them "
                 "after a precompiled <Eigen/Core>), all together (C++20; C++17 -fno-exceptions), linked with "
                 "${n_inst} instantiation TUs")

  add_test(NAME headers
    COMMAND "${CMAKE_COMMAND}" --build "${PROJECT_BINARY_DIR}" --target vdt_header_check)
  add_test(NAME headers.link COMMAND vdt_header_link)
  # The longest test: a high COST makes ctest start it first even without cost data (a clean
  # clone), so the other tests fill the second core instead of waiting for it at the end.
  set_tests_properties(headers PROPERTIES LABELS headers FIXTURES_SETUP vdt_header_link COST 10000)
  set_tests_properties(headers.link PROPERTIES LABELS headers FIXTURES_REQUIRED vdt_header_link)
  string(REPLACE ";" "," eigen_list "${eigen_headers}")
  add_test(NAME headers.eigen_set
    COMMAND "${VDT_PYTHON}" "${PROJECT_SOURCE_DIR}/tests/headers/eigen_headers.py" "${include_root}" --expect "${eigen_list}")
  set_tests_properties(headers.eigen_set PROPERTIES LABELS headers)

  # 3. detail/ headers refuse direct inclusion.
  get_target_property(eigen_includes Eigen3::Eigen INTERFACE_INCLUDE_DIRECTORIES)
  string(JOIN "|" includes "${include_root}" ${eigen_includes})
  foreach(detail IN LISTS details)
    get_filename_component(name "${detail}" NAME_WE)
    add_test(NAME headers.detail_refused.${name}
      COMMAND "${CMAKE_COMMAND}" "-DCXX=${CMAKE_CXX_COMPILER}" "-DHEADER=${detail}"
              "-DINCLUDES=${includes}" "-DWORK=${dir}/detail_${name}"
              -P "${PROJECT_SOURCE_DIR}/tests/headers/detail_refused.cmake")
    set_tests_properties(headers.detail_refused.${name} PROPERTIES LABELS headers)
  endforeach()

  # 4. The second compiler and the freestanding mode: every public header in one TU, compiled by
  #    clang++-14 in C++20 without exceptions and RTTI (as firmware builds; the suite itself is
  #    built by clang in asan and without exceptions on aarch64), and with VDT_FREESTANDING=1 by
  #    both compilers (docs/embedding.md). Syntax only: what is checked is that it compiles.
  find_program(VDT_CLANG_CXX NAMES clang++-14 clang++)
  set(syntax ${VDT_WARNING_FLAGS} -Werror -fsyntax-only "-I${include_root}")
  foreach(d IN LISTS eigen_includes)
    list(APPEND syntax -isystem "${d}")
  endforeach()
  set(compilers "${CMAKE_CXX_COMPILER}")
  if(VDT_CLANG_CXX)
    list(APPEND compilers "${VDT_CLANG_CXX}")
    add_test(NAME headers.clang_cxx20_noexcept
      COMMAND "${VDT_CLANG_CXX}" -std=c++20 -fno-exceptions -fno-rtti ${syntax} "${all_src}")
    set_tests_properties(headers.clang_cxx20_noexcept PROPERTIES LABELS headers)
  endif()
  set(freestanding_src "${dir}/freestanding.cpp")  # the umbrella: everything but io/file.hpp
  file(CONFIGURE OUTPUT "${freestanding_src}" CONTENT "// generated: vdt/vdt.hpp, freestanding\n#include <vdt/vdt.hpp>\n")
  foreach(cxx IN LISTS compilers)
    get_filename_component(name "${cxx}" NAME)
    string(MAKE_C_IDENTIFIER "${name}" name)
    add_test(NAME headers.freestanding.${name}
      COMMAND "${cxx}" -std=c++17 -fno-exceptions -fno-rtti -DVDT_FREESTANDING=1 ${syntax} "${freestanding_src}")
    set_tests_properties(headers.freestanding.${name} PROPERTIES LABELS headers)
  endforeach()
endfunction()
