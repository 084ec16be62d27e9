# One small command-line program per component. VDT_EXAMPLES lists them for the --help tests.
set(VDT_EXAMPLES vdt_random vdt_demo)

add_executable(vdt_random random.cpp)
add_executable(vdt_demo demo.cpp)
foreach(example IN LISTS VDT_EXAMPLES)
  target_link_libraries(${example} PRIVATE vdt)
  vdt_target_warnings(${example})
endforeach()
set(VDT_EXAMPLES ${VDT_EXAMPLES} PARENT_SCOPE)
