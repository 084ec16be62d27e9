# Toolchain: 64-bit Arm Linux (Debian's g++-aarch64-linux-gnu), run by qemu-user-static: ctest
# runs each test program through qemu-aarch64-static with the cross sysroot's loader and libraries.
#   cmake --workflow --preset aarch64
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(CMAKE_CROSSCOMPILING_EMULATOR qemu-aarch64-static -L /usr/aarch64-linux-gnu)

# Header-only dependencies (Eigen, doctest, nlohmann_json) come from the host's /usr; host
# programs (python3) run on the host.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)

# doctest's and nlohmann_json's imported targets name /usr/include, which CMake would pass as
# -isystem /usr/include: the host's glibc headers ahead of the sysroot's. Searched after the
# cross compiler's own directories instead, /usr/include only supplies what the sysroot lacks
# (doctest/, nlohmann/). Seen in the compiler's search list (also during CMake's compiler
# detection, which reads this file too), /usr/include counts as implicit, so CMake drops it from
# the imported targets' -isystem flags.
add_compile_options(-idirafter /usr/include)
