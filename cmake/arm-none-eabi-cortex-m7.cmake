# Toolchain: bare-metal Arm Cortex-M7 with the double-precision FPU (fpv5-d16), hard float,
# newlib-nano, no exceptions, no RTTI (Debian's gcc-arm-none-eabi, libstdc++-arm-none-eabi-newlib).
#   cmake --preset firmware-m7     (CMakePresets.json; builds examples/firmware's image only)
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)
set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_CXX_COMPILER arm-none-eabi-g++)
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)  # no startup code for a test program to link with

set(vdt_cpu_flags "-mcpu=cortex-m7 -mfpu=fpv5-d16 -mfloat-abi=hard -mthumb")
# Each function and object in its own section, so --gc-sections drops what is never called.
set(CMAKE_C_FLAGS_INIT "${vdt_cpu_flags} -ffunction-sections -fdata-sections")
set(CMAKE_CXX_FLAGS_INIT "${vdt_cpu_flags} -ffunction-sections -fdata-sections -fno-exceptions -fno-rtti")
set(CMAKE_EXE_LINKER_FLAGS_INIT "--specs=nano.specs --specs=nosys.specs -Wl,--gc-sections")

# Header-only dependencies (Eigen) come from the host's /usr; programs run on the host.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
