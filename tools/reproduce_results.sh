#!/usr/bin/env bash
# tools/reproduce_results.sh [--quick] [WORKDIR (default build/results, --quick: build/results-quick)]: the one command that regenerates the shipped
# model and every table of RESULTS.md (issue 18; docs/training.md has the recipe).
#
#   bash tools/reproduce_results.sh                 # the full run: models/, RESULTS.md (training dominates:
#                                                   # RESULTS.md's "Training cost" has the minutes per run)
#   bash tools/reproduce_results.sh --quick /tmp/q  # tiny sizes and steps, everything under /tmp/q only
#
# Steps (each announced on stderr; any failure stops the run, nothing is skipped):
#   1. a Release build of vdt_synth, vdt_ks_report, vdt_embed_weights, vdt_evaluate_planner in
#      WORKDIR/build (the default flags, no -march=native: the build CI's training.shipped_metrics
#      compares against);
#   2. vdt_synth --grid coarse: training seeds 0 .. 23,999, validation seeds 500,000 .. (VAL_COUNT),
#      held-out seeds 1,000,000 .. 1,001,999 and CI's subset 1,000,000 .. 1,000,199;
#   3. the VLM residuals of the training set (tools/train_planner.py residuals) -> vdt_ks_report:
#      Table I and sigma_VLM (models/sim_planner.sigma_vlm.safetensors, .residuals.safetensors);
#   4. every variant trained by tools/train_planner.py (steps below); the default is the shipped
#      models/sim_planner.safetensors, the others stay in WORKDIR/variants; logs in models/training/;
#   5. models/sim_planner_weights.hpp by vdt_embed_weights;
#   6. vdt_evaluate_planner --json on the held-out set (stp3, uniad; every method) and on CI's
#      subset (stp3; the shipped model alone);
#   7. tools/write_results.py: RESULTS.md, models/MODEL_CARD.md, models/sim_planner.json,
#      models/training/loss.svg;
#   8. vdt_closed_loop --json: every planner drives CL_COUNT held-out seeds in closed loop (the shipped
#      model, its K-sample plan, the N(0, I) variant, AD-MLP, the VLM proposal, constant velocity, the
#      privileged expert), and tools/closed_loop_results.py writes RESULTS.md's "Closed loop" section
#      (docs/closed_loop.md) and docs/closed_loop_episode.svg.
# --quick: a few hundred samples and a few dozen steps, written under WORKDIR only (WORKDIR/models,
# WORKDIR/RESULTS.md); models/ and RESULTS.md are never touched. The same steps run, so a quick run
# checks the whole chain.
#
# --from N (2 .. 8): start at step N, reusing WORKDIR's and models/' files of the earlier steps (step 1
# always runs: an incremental build); e.g. --from 6 re-evaluates and rewrites the tables without retraining,
# --from 8 runs the closed loop alone on the variants of an earlier run (WORKDIR/variants).
# Environment: STEPS_DEFAULT, STEPS_ABLATION, STEPS_GAUSSIAN, STEPS_AD_MLP, BATCH override the schedule
# below (recorded in RESULTS.md's command line, e.g. a provisional model: STEPS_DEFAULT=300 ...).
# VDT_RESULTS_BIN=DIR uses the four programs already built in DIR instead of step 1 (said on stderr;
# for development). VDT_RESULTS_THREADS (default 1) is the trainer's --threads.
set -euo pipefail
OVERRIDABLE=(STEPS_DEFAULT STEPS_ABLATION STEPS_GAUSSIAN STEPS_AD_MLP BATCH)
declare -A FROM_ENV=()
for v in "${OVERRIDABLE[@]}"; do
  if [[ -n "${!v:-}" ]]; then
    [[ "${!v}" =~ ^[1-9][0-9]*$ ]] || { echo "reproduce_results.sh: $v=${!v} is not a positive integer" >&2; exit 2; }
    FROM_ENV[$v]="${!v}"
  fi
done

# ---- the schedule (the lead sets these; docs/training.md explains the choice) ---------------------
STEPS_DEFAULT=4000        # the shipped model: about 15-20 minutes on one thread of this 2-core machine (the issue: within 30)
STEPS_ABLATION=1000       # default_short, no_tse, no_caf, no_cap, no_bfc: a shorter schedule, stated in RESULTS.md
STEPS_GAUSSIAN=1000       # gaussian_noise (N(0, I) in place of sigma_VLM): the ablations' schedule
STEPS_AD_MLP=2000         # the AD-MLP baseline
STEPS_NO_BFC=400; BATCH_NO_BFC=32   # no_bfc attends to all 2,500 BEV cells: a step of 256 scenes takes
                                    # over 10 s here (one thread), so it gets a smaller, shorter run
BATCH=256
SEED=0
LOG_EVERY=50; VAL_EVERY=500   # a log row every LOG_EVERY steps, the validation plan's L2 every VAL_EVERY
TRAIN_BEGIN=0; TRAIN_COUNT=24000
VAL_BEGIN=500000; VAL_COUNT=500
HELDOUT_BEGIN=1000000; HELDOUT_COUNT=2000
CI_COUNT=200              # CI's subset: the first 200 held-out seeds (tests/CMakeLists.txt, training block)
CI_DEBUG_COUNT=20         # ... and its first 20, what a Debug build (the asan preset, -O0) evaluates
KS_SIZES=2500,5000,10000,24000   # Table I's rows: growing prefixes of the training paths (clipped below)
K_SAMPLES=8               # the K-sample planner with the occupancy cost
CL_COUNT=300              # closed-loop episodes per planner (held-out seeds from HELDOUT_BEGIN)
CL_KEYFRAMES=20           # ... of 10 s each

QUICK=0
FROM=1
WORK=""
ARGS=("$@")
while [[ $# -gt 0 ]]; do
  case "$1" in
    --quick) QUICK=1 ;;
    --from)
      [[ $# -ge 2 && "$2" =~ ^[2-8]$ ]] || { echo "reproduce_results.sh: --from takes a step 2 .. 8" >&2; exit 2; }
      FROM=$2; shift ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    -*) echo "reproduce_results.sh: unknown option $1 (usage: [--quick] [--from N] [WORKDIR])" >&2; exit 2 ;;
    *) if [[ -n "$WORK" ]]; then echo "reproduce_results.sh: one WORKDIR only" >&2; exit 2; fi; WORK="$1" ;;
  esac
  shift
done

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
if [[ -z "$WORK" ]]; then
  if [[ $QUICK == 1 ]]; then WORK=build/results-quick; else WORK=build/results; fi
fi
mkdir -p "$WORK"
WORK="$(cd "$WORK" && pwd)"
PY=/usr/bin/python3
THREADS="${VDT_RESULTS_THREADS:-1}"  # one thread each: torch's two threads plus OpenBLAS's spin against each other here (1.2 s a step against 0.35)
export OPENBLAS_NUM_THREADS=1

if [[ $QUICK == 1 ]]; then
  STEPS_DEFAULT=30; STEPS_ABLATION=20; STEPS_GAUSSIAN=20; STEPS_AD_MLP=30; BATCH=8; LOG_EVERY=2; VAL_EVERY=10
  CL_COUNT=6; CL_KEYFRAMES=4
  TRAIN_COUNT=256; VAL_COUNT=32; HELDOUT_COUNT=64; CI_COUNT=32; CI_DEBUG_COUNT=8; KS_SIZES=64,128,256; K_SAMPLES=4
  MODELS="$WORK/models"; RESULTS="$WORK/RESULTS.md"
  # The paths the files are written under, relative to the repo when they are in it.
  MODELS_REL="$MODELS"
else
  MODELS="$REPO/models"; RESULTS="$REPO/RESULTS.md"
  MODELS_REL="models"
fi
ENV_TEXT=""
for v in "${OVERRIDABLE[@]}"; do
  if [[ -n "${FROM_ENV[$v]:-}" ]]; then printf -v "$v" '%s' "${FROM_ENV[$v]}"; ENV_TEXT+="$v=${FROM_ENV[$v]} "; fi
done
COMMAND="${ENV_TEXT}bash tools/reproduce_results.sh ${ARGS[*]}"
mkdir -p "$MODELS/training" "$WORK/variants" "$WORK/checkpoints" "$WORK/eval" "$WORK/residuals" "$WORK/cache"

T0=$(date +%s)
say() { echo "[reproduce $(( $(date +%s) - T0 ))s] $*" >&2; }
run() { say "$(printf "\$"; printf " %q" "$@")"; "$@"; }
# skip N: true (and said) when step N comes before --from.
skip() { if [[ $1 -lt $FROM ]]; then say "$1/8 skipped (--from $FROM): reusing the files of an earlier run"; return 0; fi; return 1; }

# ---- 1. the programs -------------------------------------------------------------------------------
PROGRAMS=(vdt_synth vdt_ks_report vdt_embed_weights vdt_evaluate_planner vdt_closed_loop)
if [[ -n "${VDT_RESULTS_BIN:-}" ]]; then
  BIN="$VDT_RESULTS_BIN"
  PROGRAMS_TEXT="prebuilt in $BIN (VDT_RESULTS_BIN)"
  say "1/8 programs: using the prebuilt ones in $BIN (VDT_RESULTS_BIN), not building"
else
  say "1/8 programs: Release build in $WORK/build"
  run cmake -S "$REPO" -B "$WORK/build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DVDT_BUILD_TESTS=OFF \
      -DVDT_BUILD_BENCHMARKS=OFF -DVDT_HEADER_CHECK=OFF -DVDT_INSTALL=OFF >&2
  run cmake --build "$WORK/build" --target "${PROGRAMS[@]}" -j "$(nproc)" >&2
  BIN="$WORK/build/examples"
  PROGRAMS_TEXT="a Release build (CMAKE_BUILD_TYPE=Release, the default target flags: no -march=native) with $("$(sed -n 's/^CMAKE_CXX_COMPILER:[A-Z]*=//p' "$WORK/build/CMakeCache.txt")" --version | head -1)"
fi
for p in "${PROGRAMS[@]}"; do
  [[ -x "$BIN/$p" ]] || { echo "reproduce_results.sh: $BIN/$p is missing" >&2; exit 1; }
done

SIGMA="$MODELS_REL/sim_planner.sigma_vlm.safetensors"  # relative in the repo: it is printed in Table I

# ---- 2. the data -------------------------------------------------------------------------------------
if ! skip 2; then
  say "2/8 data: vdt_synth --grid coarse (train $TRAIN_COUNT, validation $VAL_COUNT, held-out $HELDOUT_COUNT, CI $CI_COUNT)"
  synth() {  # name begin count
    run "$BIN/vdt_synth" --grid coarse --quiet --seed-begin "$2" --count "$3" --out "$WORK/data/$1" > "$WORK/data.$1.txt"
  }
  mkdir -p "$WORK/data"
  synth train "$TRAIN_BEGIN" "$TRAIN_COUNT"
  synth val "$VAL_BEGIN" "$VAL_COUNT"
  synth heldout "$HELDOUT_BEGIN" "$HELDOUT_COUNT"
  synth ci "$HELDOUT_BEGIN" "$CI_COUNT"
fi

# ---- 3. Table I and sigma_VLM -------------------------------------------------------------------------
if ! skip 3; then
  say "3/8 residuals of the training set -> vdt_ks_report (Table I, sigma_VLM)"
  run "$PY" tools/train_planner.py residuals --data "$WORK/data/train" --out-dir "$WORK/residuals"
  # Table I's rows: the sizes below the number of residual paths, then all of them.
  PATHS=$("$PY" -c "import numpy, sys; print(numpy.load(sys.argv[1], mmap_mode='r').shape[0])" "$WORK/residuals/vlm.npy")
  SIZES=$("$PY" -c "import sys; n = int(sys.argv[2]); s = [int(v) for v in sys.argv[1].split(',') if int(v) < n]; print(','.join(map(str, s + [n])))" "$KS_SIZES" "$PATHS")
  run "$BIN/vdt_ks_report" --vlm "$WORK/residuals/vlm.npy" --gt "$WORK/residuals/gt.npy" --sizes "$SIZES" \
      --sigma-out "$SIGMA" --residuals-out "$MODELS_REL/sim_planner.residuals.safetensors" | tee "$WORK/ks_report.txt" >&2
fi

# ---- 4. training -----------------------------------------------------------------------------------------
if ! skip 4; then
  # name:variant:steps:output. default_short is the shipped recipe at the ablations' schedule: Table II
  # and the N(0, I) comparison set it against the runs of the same length, so the difference measured
  # is the switch, not the schedule (left out when the two schedules are equal).
  RUNS=("default:default:$STEPS_DEFAULT:$MODELS/sim_planner.safetensors")
  if [[ $STEPS_ABLATION != "$STEPS_DEFAULT" ]]; then
    RUNS+=("default_short:default:$STEPS_ABLATION:$WORK/variants/default_short.safetensors")
  fi
  for v in no_tse no_caf no_cap; do RUNS+=("$v:$v:$STEPS_ABLATION:$WORK/variants/$v.safetensors"); done
  RUNS+=("no_bfc:no_bfc:$STEPS_NO_BFC:$WORK/variants/no_bfc.safetensors:$BATCH_NO_BFC")
  RUNS+=("gaussian_noise:gaussian_noise:$STEPS_GAUSSIAN:$WORK/variants/gaussian_noise.safetensors")
  RUNS+=("ad_mlp:ad_mlp:$STEPS_AD_MLP:$WORK/variants/ad_mlp.safetensors")
  VAL_ARGS=()
  if [[ $VAL_COUNT -gt 0 ]]; then VAL_ARGS=(--val "$WORK/data/val"); fi
  i=0
  for r in "${RUNS[@]}"; do
    IFS=: read -r name variant steps out batch <<< "$r"
    i=$((i + 1))
    say "4/8 training $i/${#RUNS[@]}: $name (variant $variant, $steps steps)"
    # A fresh run: an old checkpoint of another schedule must not be resumed.
    rm -f "$WORK/checkpoints/$name.ckpt"
    run "$PY" tools/train_planner.py --data "$WORK/data/train" --sigma-vlm "$SIGMA" --out "$out" \
        --variant "$variant" --steps "$steps" --batch "${batch:-$BATCH}" --seed "$SEED" --threads "$THREADS" \
        --log-every "$LOG_EVERY" --val-every "$VAL_EVERY" "${VAL_ARGS[@]}" --log "$MODELS/training/$name.log.csv" \
        --checkpoint "$WORK/checkpoints/$name.ckpt" --cache "$WORK/cache/train.npz"
  done
fi

# ---- 5. the embedded header (the path argument is part of the header's first line: keep it relative)
if ! skip 5; then
  say "5/8 embedding the weights: $MODELS_REL/sim_planner_weights.hpp"
  run "$BIN/vdt_embed_weights" --namespace vdt::models::sim_planner_weights "$MODELS_REL/sim_planner.safetensors" \
      -o "$MODELS_REL/sim_planner_weights.hpp"
fi

# ---- 6. evaluation ---------------------------------------------------------------------------------------
if ! skip 6; then
  say "6/8 evaluation on the held-out set (every method) and on CI's subset (the shipped model)"
  # Names: what RESULTS.md prints; write_results.py knows each run by its file, not by its name.
  METHODS=(--weights "$MODELS/sim_planner.safetensors" --name "VDT planner")
  if [[ $STEPS_ABLATION != "$STEPS_DEFAULT" ]]; then
    METHODS+=(--weights "$WORK/variants/default_short.safetensors" --name "VDT planner, short schedule")
  fi
  METHODS+=(--weights "$WORK/variants/gaussian_noise.safetensors" --name "N(0, I) noise"
            --weights "$WORK/variants/no_tse.safetensors" --name "no TSE"
            --weights "$WORK/variants/no_caf.safetensors" --name "no CAF"
            --weights "$WORK/variants/no_cap.safetensors" --name "no CAP"
            --weights "$WORK/variants/no_bfc.safetensors" --name "no BFC"
            --mlp "$WORK/variants/ad_mlp.safetensors"
            --samples "$K_SAMPLES" --sigma-vlm "$SIGMA" --residuals "$MODELS/sim_planner.residuals.safetensors" --seed 0)
  # The two conventions at once, one core each (each program is single-threaded); uniad's progress bar
  # is off so that stp3's stays readable.
  run "$BIN/vdt_evaluate_planner" --data "$WORK/data/heldout" --convention stp3 --json "${METHODS[@]}" \
      > "$WORK/eval/heldout.stp3.json" &
  STP3_PID=$!
  run "$BIN/vdt_evaluate_planner" --data "$WORK/data/heldout" --convention uniad --json --quiet "${METHODS[@]}" \
      > "$WORK/eval/heldout.uniad.json" &
  UNIAD_PID=$!
  wait "$STP3_PID" || { echo "reproduce_results.sh: the stp3 evaluation failed" >&2; kill "$UNIAD_PID" 2>/dev/null; exit 1; }
  wait "$UNIAD_PID" || { echo "reproduce_results.sh: the uniad evaluation failed" >&2; exit 1; }
  run "$BIN/vdt_evaluate_planner" --data "$WORK/data/ci" --convention stp3 --json \
      --weights "$MODELS/sim_planner.safetensors" --name "VDT planner" --no-baselines > "$WORK/eval/ci.stp3.json"
  rm -f "$WORK"/eval/ci.stp3.first*.json
  run "$BIN/vdt_evaluate_planner" --data "$WORK/data/ci" --convention stp3 --json --limit "$CI_DEBUG_COUNT" \
      --weights "$MODELS/sim_planner.safetensors" --name "VDT planner" --no-baselines \
      > "$WORK/eval/ci.stp3.first$CI_DEBUG_COUNT.json"
fi

# ---- 7. the tables ---------------------------------------------------------------------------------------
if ! skip 7; then
say "7/8 writing $RESULTS, $MODELS/MODEL_CARD.md, $MODELS/sim_planner.json, $MODELS/training/loss.svg"
# The wall time only when this run did every step.
TIME_ARGS=()
if [[ $FROM == 1 ]]; then TIME_ARGS=(--seconds "$(( $(date +%s) - T0 ))"); fi
run "$PY" tools/write_results.py --work "$WORK" --models "$MODELS" --results "$RESULTS" \
    --command "$COMMAND" --programs "$PROGRAMS_TEXT" "${TIME_ARGS[@]}"
fi

# ---- 8. closed loop -----------------------------------------------------------------------------------------
if ! skip 8; then
  say "8/8 closed loop: every planner on $CL_COUNT held-out seeds of $CL_KEYFRAMES keyframes (vdt_closed_loop)"
  # The svg's path goes into RESULTS.md: relative to the repo, under the work dir in a quick run.
  if [[ $QUICK == 1 ]]; then CL_SVG="$WORK/closed_loop_episode.svg"; else CL_SVG="docs/closed_loop_episode.svg"; fi
  CL_ARGS=(--planner vdt,vdt_k,ad_mlp,vlm,cv,expert --seed-begin "$HELDOUT_BEGIN" --count "$CL_COUNT"
           --keyframes "$CL_KEYFRAMES" --weights "$MODELS_REL/sim_planner.safetensors" --name "VDT planner"
           --weights "$WORK/variants/gaussian_noise.safetensors" --name "N(0, I) noise"
           --mlp "$WORK/variants/ad_mlp.safetensors" --samples "$K_SAMPLES" --sigma-vlm "$SIGMA"
           --residuals "$MODELS_REL/sim_planner.residuals.safetensors")
  run "$BIN/vdt_closed_loop" "${CL_ARGS[@]}" --json --svg "$CL_SVG" > "$WORK/eval/closed_loop.json"
  CL_COMMAND="vdt_closed_loop"
  for a in "${CL_ARGS[@]}"; do
    a="${a//$WORK/WORKDIR}"
    if [[ "$a" == *" "* ]]; then CL_COMMAND+=" \"$a\""; else CL_COMMAND+=" $a"; fi
  done
  run "$PY" tools/closed_loop_results.py --json "$WORK/eval/closed_loop.json" --results "$RESULTS" \
      --command "$CL_COMMAND   # $COMMAND, step 8" --svg "${CL_SVG#"$REPO/"}"
fi
say "done in $(( $(date +%s) - T0 )) s"
