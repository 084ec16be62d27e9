# One small command-line program per component. VDT_EXAMPLES lists them for the --help tests.
set(VDT_EXAMPLES vdt_random vdt_demo vdt_tensor_info vdt_embed_weights vdt_ks_test vdt_ks_report)

add_executable(vdt_random random.cpp)
add_executable(vdt_demo demo.cpp)
add_executable(vdt_tensor_info tensor_info.cpp)
add_executable(vdt_embed_weights embed_weights.cpp)
add_executable(vdt_ks_test ks_test.cpp)
add_executable(vdt_ks_report ks_report.cpp)
foreach(example IN LISTS VDT_EXAMPLES)
  target_link_libraries(${example} PRIVATE vdt)
  vdt_target_warnings(${example})
endforeach()
set(VDT_EXAMPLES ${VDT_EXAMPLES} PARENT_SCOPE)
