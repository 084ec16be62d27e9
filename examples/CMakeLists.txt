# One small command-line program per component. VDT_EXAMPLES lists them for the --help tests.
set(VDT_EXAMPLES vdt_random vdt_demo vdt_tensor_info vdt_embed_weights vdt_ks_test vdt_ks_report vdt_schedule vdt_attention)

add_executable(vdt_random random.cpp)
add_executable(vdt_demo demo.cpp)
add_executable(vdt_tensor_info tensor_info.cpp)
add_executable(vdt_embed_weights embed_weights.cpp)
add_executable(vdt_ks_test ks_test.cpp)
add_executable(vdt_ks_report ks_report.cpp)
add_executable(vdt_schedule schedule.cpp)
add_executable(vdt_attention attention.cpp)
# bev: LSS's lift-splat on a safetensors file of LSS tensors, or the synthetic round-trip scene (scene).
add_executable(vdt_lift_splat lift_splat.cpp)
list(APPEND VDT_EXAMPLES vdt_lift_splat)
# ---- end bev lift_splat
# vlm (fuzz): a VLM answer from stdin or a file, printed as canonical JSON or as the error with a caret.
add_executable(vdt_vlm_parse vlm_parse.cpp)
list(APPEND VDT_EXAMPLES vdt_vlm_parse)
# ---- end vlm vlm_parse
# vlm (sft): the VLM fine-tuning dataset (JSONL, LLaMA-Factory's chat format) from a ground-truth CSV.
add_executable(vdt_sft_dataset sft_dataset.cpp)
list(APPEND VDT_EXAMPLES vdt_sft_dataset)
# ---- end vlm sft_dataset
# eval (report, H6): open-loop planning metrics of a safetensors/.npz file under the four conventions.
add_executable(vdt_evaluate evaluate.cpp)
list(APPEND VDT_EXAMPLES vdt_evaluate)
# ---- end eval evaluate
# planner (loss, pipeline, example): one plan of planner::Policy<DefaultConfig> from weights and a case file.
add_executable(vdt_plan plan.cpp)
list(APPEND VDT_EXAMPLES vdt_plan)
# ---- end planner plan
# sim (dataset): the synthetic dataset as safetensors shards + dataset.json (docs/sim_shards.md).
add_executable(vdt_synth synth.cpp)
list(APPEND VDT_EXAMPLES vdt_synth)
# ---- end sim (dataset) synth
# sim (view): one scene drawn as an SVG, and the benchmark's measured properties (SIM.md's tables).
add_executable(vdt_synth_view synth_view.cpp)
add_executable(vdt_sim_report sim_report.cpp)
list(APPEND VDT_EXAMPLES vdt_synth_view vdt_sim_report)
# ---- end sim (view)
# eval_planner: trained planners, AD-MLP, the VLM proposal and constant velocity on vdt_synth's shards
# (stp3 / uniad on the sim's rear axle), and the K-sample plan of least BEV occupancy cost.
# The five configs' policies behind examples/sim_planners.hpp, compiled once for both programs that use them.
add_library(vdt_sim_planners OBJECT sim_planners.cpp)
target_include_directories(vdt_sim_planners PUBLIC ${PROJECT_SOURCE_DIR}/models)
target_link_libraries(vdt_sim_planners PUBLIC vdt)
vdt_target_warnings(vdt_sim_planners)
add_executable(vdt_evaluate_planner evaluate_planner.cpp)
target_link_libraries(vdt_evaluate_planner PRIVATE vdt_sim_planners)
list(APPEND VDT_EXAMPLES vdt_evaluate_planner)
# ---- end eval_planner
# closed_loop: the planners drive the synthetic world (sim::ClosedLoop), scored as NAVSIM's PDM score,
# next to the same planners open loop on the expert's drive.
add_executable(vdt_closed_loop closed_loop.cpp)
target_link_libraries(vdt_closed_loop PRIVATE vdt_sim_planners)
target_compile_definitions(vdt_closed_loop PRIVATE VDT_MODELS_DIR="${PROJECT_SOURCE_DIR}/models")
list(APPEND VDT_EXAMPLES vdt_closed_loop)
# ---- end closed_loop
# Extra flags for the programs only: the asan preset builds the tests at -O0 (compile time) and the
# programs at -O1, because tests/examples/bad_inputs.py runs them about a thousand times.
set(VDT_EXAMPLES_COMPILE_OPTIONS "" CACHE STRING "Extra compile options for the example programs")
foreach(example IN LISTS VDT_EXAMPLES)
  target_link_libraries(${example} PRIVATE vdt)
  target_compile_options(${example} PRIVATE ${VDT_EXAMPLES_COMPILE_OPTIONS})
  vdt_target_warnings(${example})
endforeach()
target_compile_options(vdt_sim_planners PRIVATE ${VDT_EXAMPLES_COMPILE_OPTIONS})
# demo: the shipped planner's config and compiled-in weights (models/sim_planner.hpp, sim_planner_weights.hpp).
target_include_directories(vdt_demo PRIVATE "${PROJECT_SOURCE_DIR}/models")
# ---- end demo
# firmware: the planner with static buffers and compiled-in weights behind a C API, its C example.
add_subdirectory(firmware)
list(APPEND VDT_EXAMPLES vdt_firmware_plan)
# ---- end firmware
set(VDT_EXAMPLES ${VDT_EXAMPLES} PARENT_SCOPE)
