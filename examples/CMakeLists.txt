# One small command-line program per component. VDT_EXAMPLES lists them for the --help tests.
set(VDT_EXAMPLES vdt_random vdt_demo vdt_tensor_info vdt_embed_weights)

add_executable(vdt_random random.cpp)
add_executable(vdt_demo demo.cpp)
add_executable(vdt_tensor_info tensor_info.cpp)
add_executable(vdt_embed_weights embed_weights.cpp)
foreach(example IN LISTS VDT_EXAMPLES)
  target_link_libraries(${example} PRIVATE vdt)
  vdt_target_warnings(${example})
endforeach()
set(VDT_EXAMPLES ${VDT_EXAMPLES} PARENT_SCOPE)
