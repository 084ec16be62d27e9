# Catch2 v2 benchmarks. Each executable times ours and the peer in the same run, on one thread
# and the same inputs; tools/bench_report.py turns their XML output into BENCHMARKS.md tables.
find_package(Catch2 2 REQUIRED)

add_library(vdt_bench_main OBJECT bench_main.cpp)
target_link_libraries(vdt_bench_main PUBLIC vdt Catch2::Catch2)
target_compile_definitions(vdt_bench_main PUBLIC CATCH_CONFIG_ENABLE_BENCHMARKING)

add_executable(vdt_bench_machine machine_limits.cpp)
target_link_libraries(vdt_bench_machine PRIVATE vdt_bench_main)
vdt_target_warnings(vdt_bench_machine)
add_executable(vdt_bench_io io_load.cpp)
target_link_libraries(vdt_bench_io PRIVATE vdt_bench_main)
vdt_target_warnings(vdt_bench_io)
add_executable(vdt_bench_stats stats_report.cpp)
target_link_libraries(vdt_bench_stats PRIVATE vdt_bench_main)
vdt_target_warnings(vdt_bench_stats)
add_executable(vdt_bench_diffusion diffusion_step.cpp)
target_link_libraries(vdt_bench_diffusion PRIVATE vdt_bench_main)
vdt_target_warnings(vdt_bench_diffusion)
add_executable(vdt_bench_status status.cpp)
target_link_libraries(vdt_bench_status PRIVATE vdt_bench_main)
vdt_target_warnings(vdt_bench_status)
set(VDT_BENCHMARKS vdt_bench_machine vdt_bench_io vdt_bench_stats vdt_bench_diffusion vdt_bench_status)

# The LibTorch peer: Debian's libtorch-dev (python3-torch 1.13) ships TorchConfig.cmake.
find_package(Torch QUIET)
if(Torch_FOUND)
  add_executable(vdt_bench_torch_mm torch_mm.cpp)
  target_link_libraries(vdt_bench_torch_mm PRIVATE vdt_bench_main ${TORCH_LIBRARIES})
  # Torch's headers are not clean under vdt's warning set; vdt's own code in this file is.
  target_include_directories(vdt_bench_torch_mm SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
  add_executable(vdt_bench_torch_nn torch_nn.cpp)
  target_link_libraries(vdt_bench_torch_nn PRIVATE vdt_bench_main ${TORCH_LIBRARIES})
  target_include_directories(vdt_bench_torch_nn SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
  # Batching: 16 samples in one call against 16 calls and LibTorch's batch.
  add_executable(vdt_bench_nn_batch nn_batch.cpp)
  target_link_libraries(vdt_bench_nn_batch PRIVATE vdt_bench_main ${TORCH_LIBRARIES})
  target_include_directories(vdt_bench_nn_batch SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
  list(APPEND VDT_BENCHMARKS vdt_bench_torch_mm vdt_bench_torch_nn vdt_bench_nn_batch)
  # ---- planner (bench): Policy<DefaultConfig> against its LibTorch peer (torch_planner.hpp) and the
  # frozen TorchScript module (VDT_PLANNER_TORCHSCRIPT); `bash tools/run_benchmarks.sh planner` runs it.
  add_executable(vdt_bench_planner planner.cpp)
  target_link_libraries(vdt_bench_planner PRIVATE vdt_bench_main ${TORCH_LIBRARIES})
  target_include_directories(vdt_bench_planner SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
  list(APPEND VDT_BENCHMARKS vdt_bench_planner)
  # ---- end planner (bench)
  # bev (peer): LSS's lift + voxel pooling (cumsum trick) ported to LibTorch, behind a header
  # without torch types (torch_bev.hpp). Link it into a benchmark executable to get the peer and
  # LibTorch: target_link_libraries(<exe> PRIVATE vdt_bench_torch_bev).
  add_library(vdt_bench_torch_bev OBJECT torch_bev.cpp)
  target_link_libraries(vdt_bench_torch_bev PUBLIC ${TORCH_LIBRARIES})
  target_include_directories(vdt_bench_torch_bev SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
  target_include_directories(vdt_bench_torch_bev INTERFACE "${CMAKE_CURRENT_SOURCE_DIR}")
  vdt_target_warnings(vdt_bench_torch_bev)
  # ---- end bev (peer)
  message(STATUS "vdt: LibTorch ${Torch_VERSION} found, building the torch::mm and nn peer benchmarks")
else()
  message(STATUS "vdt: LibTorch not found (install libtorch-dev), skipping the vdt_bench_torch_mm peer benchmark")
endif()

# ---- bev splat (splat): ours always; the LibTorch LSS port (vdt_bench_torch_bev) when Torch is found.
add_executable(vdt_bench_bev_splat bev_splat.cpp)
target_link_libraries(vdt_bench_bev_splat PRIVATE vdt_bench_main)
vdt_target_warnings(vdt_bench_bev_splat)
if(TARGET vdt_bench_torch_bev)
  target_link_libraries(vdt_bench_bev_splat PRIVATE vdt_bench_torch_bev)
  target_compile_definitions(vdt_bench_bev_splat PRIVATE VDT_BENCH_HAVE_TORCH_BEV=1)
endif()
list(APPEND VDT_BENCHMARKS vdt_bench_bev_splat)
# ---- end bev splat

# ---- vlm: the answer parser and renderer against nlohmann::json (a test-only dependency).
find_package(nlohmann_json 3 QUIET)
if(nlohmann_json_FOUND)
  add_executable(vdt_bench_vlm vlm_parse.cpp)
  target_link_libraries(vdt_bench_vlm PRIVATE vdt_bench_main nlohmann_json::nlohmann_json)
  vdt_target_warnings(vdt_bench_vlm)
  list(APPEND VDT_BENCHMARKS vdt_bench_vlm)
endif()
# ---- end vlm

# Smoke runs in ctest (label bench): one sample each, no warm-up and no bootstrap analysis, so the
# benchmarks and their result checks run in every test pass for a quarter of the time three
# analysed samples took (36 s instead of 127 s here). Real numbers come from tools/run_benchmarks.sh.
if(VDT_BUILD_TESTS)
  set(checkpoint "${CMAKE_CURRENT_BINARY_DIR}/planner")
  add_test(NAME bench.checkpoint COMMAND "${VDT_PYTHON}" "${PROJECT_SOURCE_DIR}/tools/vdt_io.py" checkpoint "${checkpoint}")
  set_tests_properties(bench.checkpoint PROPERTIES LABELS bench FIXTURES_SETUP bench_checkpoint)
  set(report_data "${CMAKE_CURRENT_BINARY_DIR}/report")
  add_test(NAME bench.report_data COMMAND "${VDT_PYTHON}" "${PROJECT_SOURCE_DIR}/tools/stats_check.py" paths "${report_data}" 20000)
  set_tests_properties(bench.report_data PROPERTIES LABELS bench FIXTURES_SETUP bench_checkpoint)
  foreach(bench IN LISTS VDT_BENCHMARKS)
    add_test(NAME bench.${bench} COMMAND ${bench} --benchmark-samples 1 --benchmark-resamples 1
      --benchmark-warmup-time 0 --benchmark-no-analysis)
    set_tests_properties(bench.${bench} PROPERTIES LABELS bench FIXTURES_REQUIRED bench_checkpoint
      ENVIRONMENT "OPENBLAS_NUM_THREADS=1;OMP_NUM_THREADS=1;VDT_CHECKPOINT=${checkpoint}.safetensors;VDT_REPORT_DATA=${report_data}")
  endforeach()
endif()
