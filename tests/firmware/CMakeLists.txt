# examples/firmware in hosted builds (label firmware): the C example on the compiled-in sample scene
# and on files, no allocation with every allocation function wrapped to abort, bad input, and the
# plan against x86-64's (tests/firmware/plan_x86_64.txt). check_c_api.py says what each step checks.
# The Cortex-M7 image's symbol and size check is in examples/firmware/CMakeLists.txt (firmware-m7).
if(TARGET vdt_firmware_nomalloc)
  set(nomalloc "$<TARGET_FILE:vdt_firmware_nomalloc>")
else()
  set(nomalloc -)  # a sanitizer build (examples/firmware/CMakeLists.txt)
endif()
set(args "${CMAKE_CURRENT_SOURCE_DIR}/check_c_api.py" "$<TARGET_FILE:vdt_firmware_plan>" "${nomalloc}"
    "$<TARGET_FILE:vdt_demo>" "${CMAKE_CURRENT_BINARY_DIR}/c_api" "${CMAKE_CURRENT_SOURCE_DIR}/plan_x86_64.txt")
if(CMAKE_CROSSCOMPILING)
  list(APPEND args --cross)
endif()
vdt_add_test(NAME firmware.c_api COMMAND "${VDT_PYTHON}" ${args})
set_tests_properties(firmware.c_api PROPERTIES LABELS "firmware;examples")

# VDT_FREESTANDING=1: Status messages format floats with vdt's own digits (against to_chars), and the
# umbrellas leave the file loader out.
add_executable(vdt_test_freestanding test_freestanding.cpp)
target_link_libraries(vdt_test_freestanding PRIVATE vdt_doctest_main vdt_alloc_counter)
target_compile_definitions(vdt_test_freestanding PRIVATE VDT_FREESTANDING=1)
vdt_target_warnings(vdt_test_freestanding)
add_test(NAME firmware.freestanding_format COMMAND vdt_test_freestanding)
# vdt/io/file.hpp refuses to compile in a freestanding build, naming why.
add_test(NAME firmware.freestanding_refuses_file_io
  COMMAND "${CMAKE_COMMAND}" "-DCXX=${CMAKE_CXX_COMPILER}" "-DINCLUDE=${PROJECT_SOURCE_DIR}/include"
          "-DWORK=${CMAKE_CURRENT_BINARY_DIR}/refused" -P "${CMAKE_CURRENT_SOURCE_DIR}/file_refused.cmake")
set_tests_properties(firmware.freestanding_format firmware.freestanding_refuses_file_io PROPERTIES LABELS firmware)
