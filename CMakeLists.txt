cmake_minimum_required(VERSION 3.25)
project(vdt VERSION 0.1.0 LANGUAGES CXX
        DESCRIPTION "Header-only C++17 VDT-Auto planner: lift-splat BEV, VLM interface, diffusion Transformer, KS checks")

list(APPEND CMAKE_MODULE_PATH "${PROJECT_SOURCE_DIR}/cmake")
include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

# Tests, examples, benchmarks and install rules are on by default only when vdt is the
# top-level project, so add_subdirectory(vdt) in a user's tree builds nothing extra.
option(VDT_BUILD_TESTS "Build the doctest suites (examples are built with them)" ${PROJECT_IS_TOP_LEVEL})
option(VDT_BUILD_EXAMPLES "Build the example programs" ${PROJECT_IS_TOP_LEVEL})
option(VDT_BUILD_BENCHMARKS "Build the Catch2 benchmarks" ${PROJECT_IS_TOP_LEVEL})
option(VDT_INSTALL "Generate the install rules" ${PROJECT_IS_TOP_LEVEL})
option(VDT_BUILD_FUZZERS "Build the libFuzzer targets (clang only)" OFF)
option(VDT_HEADER_CHECK "Test that every public header compiles alone (C++17/20, with and without exceptions)" ON)
option(VDT_WARNINGS_AS_ERRORS "Treat warnings in vdt's own targets as errors" OFF)
option(VDT_BUILD_FIRMWARE_IMAGE "Build examples/firmware's bare-metal Cortex-M7 image (the firmware-m7 preset)" OFF)

# Reuse the parent's Eigen target when there is one (Sophus/frugally-deep do the same).
if(NOT TARGET Eigen3::Eigen)
  find_package(Eigen3 3.4 REQUIRED NO_MODULE)
endif()

add_library(vdt INTERFACE)
add_library(vdt::vdt ALIAS vdt)
target_include_directories(vdt INTERFACE
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(vdt INTERFACE cxx_std_17)
target_link_libraries(vdt INTERFACE Eigen3::Eigen)

if(VDT_INSTALL)
  set(VDT_CMAKE_DIR "${CMAKE_INSTALL_DATADIR}/cmake/vdt")  # arch-independent: header-only
  install(DIRECTORY include/vdt DESTINATION "${CMAKE_INSTALL_INCLUDEDIR}")
  install(TARGETS vdt EXPORT vdtTargets)
  install(EXPORT vdtTargets NAMESPACE vdt:: DESTINATION "${VDT_CMAKE_DIR}")
  configure_package_config_file(cmake/vdtConfig.cmake.in
    "${PROJECT_BINARY_DIR}/vdtConfig.cmake" INSTALL_DESTINATION "${VDT_CMAKE_DIR}")
  # 0.x: a minor release may change the API, so only the same minor version is compatible.
  write_basic_package_version_file("${PROJECT_BINARY_DIR}/vdtConfigVersion.cmake"
    COMPATIBILITY SameMinorVersion ARCH_INDEPENDENT)
  install(FILES "${PROJECT_BINARY_DIR}/vdtConfig.cmake" "${PROJECT_BINARY_DIR}/vdtConfigVersion.cmake"
    DESTINATION "${VDT_CMAKE_DIR}")
  install(FILES LICENSE README.md DESTINATION "${CMAKE_INSTALL_DATADIR}/doc/vdt")
endif()

if(VDT_BUILD_TESTS OR VDT_BUILD_EXAMPLES OR VDT_BUILD_BENCHMARKS OR VDT_BUILD_FUZZERS OR VDT_BUILD_FIRMWARE_IMAGE)
  include(VdtWarnings)
endif()
if(VDT_BUILD_TESTS OR VDT_BUILD_EXAMPLES)
  add_subdirectory(examples)
elseif(VDT_BUILD_FIRMWARE_IMAGE)
  enable_testing()
  add_subdirectory(examples/firmware)
endif()
if(VDT_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(VDT_BUILD_BENCHMARKS)
  # Outside the bench preset (Release, where the numbers come from) the benchmarks are only
  # smoke-run by ctest, so they are built without debug info: the LibTorch TUs' DWARF was about
  # a third of their compile time. The option is scoped to bench/ (restored afterwards).
  get_directory_property(vdt_saved_options COMPILE_OPTIONS)
  add_compile_options($<$<CONFIG:RelWithDebInfo,Debug>:-g0>)
  add_subdirectory(bench)
  set_directory_properties(PROPERTIES COMPILE_OPTIONS "${vdt_saved_options}")
endif()
if(VDT_BUILD_FUZZERS)
  enable_testing()
  add_subdirectory(tests/fuzz)
endif()
