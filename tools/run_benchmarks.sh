#!/usr/bin/env bash
# Builds the benchmarks (preset bench: Release, -march=native), runs every benchmark executable
# RUNS times (default 3) on one thread, and prints the BENCHMARKS.md tables.
#   bash tools/run_benchmarks.sh            # all benchmarks
#   RUNS=5 bash tools/run_benchmarks.sh
#   bash tools/run_benchmarks.sh planner    # only the planner (vdt_bench_planner, its peers, the
#                                           # machine's cache and DRAM rates) and its tables
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${RUNS:-3}
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1

# The planner's inputs: a seeded random policy (the weights vdt_bench_planner binds) and the frozen
# TorchScript module exported from the same file; the benchmark writes its FLOP/byte facts.
planner_setup() {
  /usr/bin/python3 tools/export_weights.py random-policy --out "$1/policy.safetensors" --std 0.05 >&2
  /usr/bin/python3 tools/export_weights.py torchscript --weights "$1/policy.safetensors" --out "$1/policy_frozen.pt" >&2
  export VDT_PLANNER_WEIGHTS="$1/policy.safetensors" VDT_PLANNER_TORCHSCRIPT="$1/policy_frozen.pt"
  export VDT_PLANNER_FACTS="$1/planner_facts.json"
}
planner_peer() {
  echo "run: Python planner peers" >&2
  taskset -c 1 /usr/bin/python3 tools/bench_planner_peer.py "$1/policy.safetensors" "$1/policy_frozen.pt" \
    "$1/planner_peer.json" >&2
}

if [ "${1:-}" = planner ]; then
  cmake --preset bench >/dev/null
  cmake --build build/bench --target vdt_bench_planner vdt_bench_machine >/dev/null
  out=build/bench/results-planner
  rm -rf "$out" && mkdir -p "$out"
  planner_setup "$out"
  for i in $(seq "$runs"); do
    echo "run $i/$runs: vdt_bench_planner" >&2
    taskset -c 1 build/bench/bench/vdt_bench_planner -r xml > "$out/vdt_bench_planner.$i.xml"
    taskset -c 1 build/bench/bench/vdt_bench_machine "[bandwidth]" -r xml > "$out/vdt_bench_machine.$i.xml"
  done
  planner_peer "$out"
  echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc --all) cores; load average $(cut -d' ' -f1-3 /proc/loadavg);" \
       "runs pinned to core 1 with taskset"
  echo
  /usr/bin/python3 tools/bench_report.py "$out"/*.xml "$out/planner_facts.json" "$out/planner_peer.json"
  exit 0
fi

cmake --workflow --preset bench >/dev/null
out=build/bench/results
rm -rf "$out" && mkdir -p "$out"
# The planner-sized checkpoint for the io benchmark, as .safetensors, .pt and .npz.
/usr/bin/python3 tools/vdt_io.py checkpoint "$out/planner" >&2
export VDT_CHECKPOINT="$out/planner.safetensors"
# The Table I data for the stats benchmark: 111,384 synthetic paths, as in the paper.
/usr/bin/python3 tools/stats_check.py paths "$out/report" 111384 >&2
export VDT_REPORT_DATA="$out/report"
planner_setup "$out"
for exe in build/bench/bench/vdt_bench_*; do
  [ -x "$exe" ] || continue
  for i in $(seq "$runs"); do
    echo "run $i/$runs: $(basename "$exe")" >&2
    taskset -c 1 "$exe" -r xml > "$out/$(basename "$exe").$i.xml"
  done
done
avx512=$(grep -q -w avx512f /proc/cpuinfo && echo yes || echo no)
echo "run: Python io peers" >&2
taskset -c 1 /usr/bin/python3 tools/bench_io_peer.py "$out/planner" "$out/io_peer.json" >&2
echo "run: Python stats peers" >&2
taskset -c 1 /usr/bin/python3 tools/stats_check.py bench-peer "$out/report" "$out/stats_peer.json" >&2
echo "run: Python diffusion peers" >&2
taskset -c 1 /usr/bin/python3 tools/bench_diffusion_peer.py "$out/diffusion_peer.json" >&2
planner_peer "$out"
echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc --all) cores, AVX-512 $avx512;" \
     "$(c++ --version | head -1); Eigen $(sed -n 's/#define EIGEN_WORLD_VERSION //p;s/#define EIGEN_MAJOR_VERSION //p;s/#define EIGEN_MINOR_VERSION //p' /usr/include/eigen3/Eigen/src/Core/util/Macros.h | paste -sd.);" \
     "runs pinned to core 1 with taskset"
echo
/usr/bin/python3 tools/bench_report.py "$out"/*.xml "$out/io_peer.json" "$out/stats_peer.json" "$out/diffusion_peer.json" \
  "$out/planner_facts.json" "$out/planner_peer.json"
