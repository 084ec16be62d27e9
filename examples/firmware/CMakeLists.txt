# examples/firmware: the planner as firmware holds it (vdt_firmware.h's C API over firmware.cpp).
#   vdt_firmware          static library: the C API, VDT_FREESTANDING=1, VDT_NN_PACKED_WEIGHTS=0,
#                         -fno-exceptions -fno-rtti, the shipped weights compiled in
#   vdt_firmware_plan     hosted: main.c, the C example (prints the plan)
#   vdt_firmware_nomalloc hosted: main.c linked statically with every allocation function wrapped
#                         to abort (nomalloc.c), so one allocation anywhere fails the run
#   vdt_firmware_m7.elf   bare metal (VDT_BUILD_FIRMWARE_IMAGE, the firmware-m7 preset): cortex_m7/
enable_language(C)

add_library(vdt_firmware STATIC firmware.cpp)
target_link_libraries(vdt_firmware PUBLIC vdt)
target_include_directories(vdt_firmware PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}" PRIVATE "${PROJECT_SOURCE_DIR}/models")
# VDT_NN_PLAIN_KERNELS: Eigen's blocked GEMM keeps a malloc fallback for a call without buffers (vdt always
# passes its workspace, but the call stays in the image); the plain loops have none, and a Cortex-M7
# has no SIMD for Eigen's packets to use. EIGEN_DONT_VECTORIZE: Eigen's own vectorised functions
# (exp, tanh, reductions) use a fused multiply-add on NEON (vfmaq) and none on x86-64's SSE2, which
# moved the plan by 44 ulp between the two; scalar, as on the Cortex-M7, they agree bit for bit.
target_compile_definitions(vdt_firmware PRIVATE VDT_FREESTANDING=1 VDT_NN_PACKED_WEIGHTS=0 VDT_NN_PLAIN_KERNELS=1 EIGEN_DONT_VECTORIZE)
# -ffp-contract=off: no fused multiply-adds the source does not write, so x86-64 (no FMA in its
# baseline) and Arm (FMA everywhere) round the same operations the same way (tests/firmware:
# the same plan bit for bit on x86-64 and aarch64).
target_compile_options(vdt_firmware PRIVATE -fno-exceptions -fno-rtti -ffp-contract=off)
vdt_target_warnings(vdt_firmware)

if(VDT_BUILD_FIRMWARE_IMAGE)
  add_executable(vdt_firmware_m7 cortex_m7/startup.c)
  set_target_properties(vdt_firmware_m7 PROPERTIES SUFFIX ".elf")
  target_link_libraries(vdt_firmware_m7 PRIVATE vdt_firmware)
  target_link_options(vdt_firmware_m7 PRIVATE -nostartfiles "-T${CMAKE_CURRENT_SOURCE_DIR}/cortex_m7/cortex_m7.ld"
    "-Wl,-Map=$<TARGET_FILE_DIR:vdt_firmware_m7>/vdt_firmware_m7.map")
  set_target_properties(vdt_firmware_m7 PROPERTIES LINK_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cortex_m7/cortex_m7.ld")
  vdt_target_warnings(vdt_firmware_m7)
  # The image links no allocator, stdio, exceptions, RTTI or floating to_chars, and its weights are
  # read-only data in flash; the sizes go to BENCHMARKS.md. The same check on an image that calls
  # malloc and printf (cortex_m7/negative.c) must name both.
  set(VDT_PYTHON "/usr/bin/python3" CACHE FILEPATH "Python used by the tests")  # as tests/CMakeLists.txt
  add_test(NAME firmware.m7_image COMMAND "${VDT_PYTHON}" "${PROJECT_SOURCE_DIR}/tests/firmware/check_image.py"
    "$<TARGET_FILE:vdt_firmware_m7>" "$<TARGET_FILE_DIR:vdt_firmware_m7>/vdt_firmware_m7.map"
    "${CMAKE_CURRENT_BINARY_DIR}/firmware_m7_sizes.json")
  add_executable(vdt_firmware_m7_negative cortex_m7/negative.c)
  set_target_properties(vdt_firmware_m7_negative PROPERTIES SUFFIX ".elf")
  target_link_options(vdt_firmware_m7_negative PRIVATE -nostartfiles "-T${CMAKE_CURRENT_SOURCE_DIR}/cortex_m7/cortex_m7.ld"
    "-Wl,-Map=$<TARGET_FILE_DIR:vdt_firmware_m7>/vdt_firmware_m7_negative.map")
  add_test(NAME firmware.m7_check_catches COMMAND "${VDT_PYTHON}" "${PROJECT_SOURCE_DIR}/tests/firmware/check_image.py"
    "$<TARGET_FILE:vdt_firmware_m7_negative>" "$<TARGET_FILE_DIR:vdt_firmware_m7>/vdt_firmware_m7_negative.map"
    "${CMAKE_CURRENT_BINARY_DIR}/negative_sizes.json")
  set_tests_properties(firmware.m7_check_catches PROPERTIES
    PASS_REGULAR_EXPRESSION "FAIL: heap linked: \\['malloc'.*FAIL: stdio linked: \\[.*'printf'")
  set_tests_properties(firmware.m7_image firmware.m7_check_catches PROPERTIES LABELS firmware)
else()
  add_executable(vdt_firmware_plan main.c)
  target_link_libraries(vdt_firmware_plan PRIVATE vdt_firmware)
  vdt_target_warnings(vdt_firmware_plan)
  # A sanitizer build cannot link statically, and its runtime replaces the allocator: there the
  # no-heap run is left to the other builds (tests/firmware/check_c_api.py says so when it runs).
  if(NOT "${CMAKE_CXX_FLAGS} ${CMAKE_EXE_LINKER_FLAGS}" MATCHES "-fsanitize")
    add_executable(vdt_firmware_nomalloc main.c nomalloc.c)
    target_link_libraries(vdt_firmware_nomalloc PRIVATE vdt_firmware)
    target_compile_definitions(vdt_firmware_nomalloc PRIVATE VDT_FW_NO_FILES=1)
    set(wrapped malloc free calloc realloc aligned_alloc posix_memalign memalign valloc
        _Znwm _Znam _ZnwmRKSt9nothrow_t _ZnamRKSt9nothrow_t _ZnwmSt11align_val_t _ZnamSt11align_val_t
        _ZdlPv _ZdaPv _ZdlPvm _ZdaPvm _ZdlPvSt11align_val_t _ZdaPvSt11align_val_t)
    list(JOIN wrapped ",--wrap=" wrap_list)
    target_link_options(vdt_firmware_nomalloc PRIVATE -static "-Wl,--wrap=${wrap_list}")
    vdt_target_warnings(vdt_firmware_nomalloc)
  endif()
endif()
