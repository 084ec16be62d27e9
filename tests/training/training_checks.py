#!/usr/bin/python3
"""The training checks of CI (ctest label `training`, tests/CMakeLists.txt's "training" block):

  training_checks.py smoke SYNTH KS_REPORT WORKDIR
      a few iterations of tools/train_planner.py on a tiny vdt_synth set, for the variants default,
      no_cap and ad_mlp: the recipe's whole chain (residuals -> vdt_ks_report's sigma_VLM -> training),
      every logged loss finite, the files in the contract's layout and loadable by the torch mirror,
      and --resume from a checkpoint written at step K giving bit-identical weights (and logged losses)
      to an uninterrupted run;
  training_checks.py header-fresh EMBED REPO WORKDIR
      vdt_embed_weights run today on models/sim_planner.safetensors reproduces the committed
      models/sim_planner_weights.hpp byte for byte (a retrained model needs its header regenerated);
  training_checks.py shipped-metrics SYNTH EVALUATE REPO WORKDIR all|N
      the shipped model evaluated on CI's held-out subset (vdt_synth of the seeds models/sim_planner.json
      names, coarse grid; vdt_evaluate_planner --json, stp3) agrees with models/sim_planner.json's CI
      numbers within the tolerances stated at compare_ci(); N: only the first N of those seeds, against
      the card's numbers for them ("first"), for a Debug build (the asan preset runs the programs at -O0);
Each fails (exit 1, the reason on stderr) when a file of models/ is missing.
"""
import json
import math
import os
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
TOOLS = os.path.join(REPO, "tools")
sys.path.insert(0, TOOLS)
import vdt_io  # noqa: E402

FAILURES = []


def check(ok, what):
    if not ok:
        FAILURES.append(what)
        print(f"FAIL: {what}", file=sys.stderr)
    return ok


def run(cmd, **kw):
    t = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        sys.stderr.write(r.stdout + r.stderr)
        sys.exit(f"training_checks.py: {' '.join(cmd)} exited {r.returncode}")
    print(f"  {os.path.basename(cmd[0])} {' '.join(cmd[1:3])} ... {time.time() - t:.1f} s", file=sys.stderr)
    return r.stdout


def need(path):
    if not os.path.exists(path):
        sys.exit(f"training_checks.py: {path} is missing (the shipped model's files are written by "
                 f"tools/reproduce_results.sh and committed under models/)")
    return path


# ---- smoke -----------------------------------------------------------------------------------------

def read_log(path):
    with open(path) as f:
        lines = [ln.strip() for ln in f if ln.strip()]
    head = lines[0].split(",")
    rows = [dict(zip(head, ln.split(","))) for ln in lines[1:]]
    return head, rows


def weights_equal(a, b):
    ta, _ = vdt_io.load_file(a)
    tb, _ = vdt_io.load_file(b)
    if sorted(ta) != sorted(tb):
        return [f"names differ: {sorted(set(ta) ^ set(tb))[:4]}"]
    return [n for n in ta if ta[n].dtype != tb[n].dtype or ta[n].shape != tb[n].shape or
            ta[n].tobytes() != tb[n].tobytes()]


def check_planner_file(path, variant):
    import torch
    from vdt_torch import planner
    tensors, meta = vdt_io.load_file(path)
    meta = meta or {}
    check(set(n.split(".")[0] for n in tensors) == {"policy", "options"}, f"{path}: tensors outside policy.* / options.*")
    for n, t in tensors.items():
        if n.startswith("policy."):
            check(t.dtype == np.float32, f"{path}: {n} is {t.dtype}, not F32")
        check(bool(np.all(np.isfinite(t))), f"{path}: {n} is not finite")
    s = tensors.get("options.sigma_start")
    check(s is not None and s.dtype == np.float64 and s.shape == (1,) and s[0] > 0,
          f"{path}: options.sigma_start is not a positive F64 [1]")
    cfg = planner.PlannerConfig.from_json(meta["vdt.planner.config"])
    # models/sim_planner.hpp's SimPlannerConfig (the contract), and the variant's one switch off.
    want = dict(hidden=64, heads=4, depth=4, mlp_hidden=256, bev_channels=8, bev_nx=50, bev_ny=50, bev_token_h=10,
                bev_token_w=10, context_tokens=8, tse=True, caf=True, cap=variant != "no_cap", bfc=True)
    for k, v in want.items():
        check(getattr(cfg, k) == v, f"{path}: config {k} = {getattr(cfg, k)}, want {v}")
    policy = planner.Policy(cfg)
    sd = {n[len("policy."):]: torch.from_numpy(np.array(t)) for n, t in tensors.items() if n.startswith("policy.")}
    missing, unexpected = policy.load_state_dict(sd, strict=False)
    check(not missing and not unexpected, f"{path}: the mirror's Policy misses {list(missing)[:3]}, "
                                          f"does not know {list(unexpected)[:3]}")
    return meta


def check_ad_mlp_file(path):
    tensors, meta = vdt_io.load_file(path)
    want = {"ad_mlp.fc1.weight": (256, 15), "ad_mlp.fc1.bias": (256,), "ad_mlp.fc2.weight": (12, 256),
            "ad_mlp.fc2.bias": (12,), "ad_mlp.in_mean": (15,), "ad_mlp.in_std": (15,), "ad_mlp.out_mean": (12,),
            "ad_mlp.out_std": (12,)}
    check(sorted(tensors) == sorted(want), f"{path}: tensors {sorted(tensors)}, want {sorted(want)}")
    for n, shape in want.items():
        t = tensors.get(n)
        if check(t is not None, f"{path}: no {n}"):
            check(t.shape == shape and t.dtype == np.float32, f"{path}: {n} is {t.dtype} {t.shape}, want F32 {shape}")
            check(bool(np.all(np.isfinite(t))), f"{path}: {n} is not finite")
    check(bool(np.all(tensors["ad_mlp.in_std"] > 0)) and bool(np.all(tensors["ad_mlp.out_std"] > 0)),
          f"{path}: a standard deviation is not positive")
    return meta or {}


def check_training_meta(path, meta, variant, steps):
    t = json.loads(meta.get("vdt.training", "{}"))
    for k in ("variant", "noise", "steps", "seed", "train_seconds"):
        check(k in t, f"{path}: vdt.training has no {k!r}")
    check(t.get("variant") == variant, f"{path}: vdt.training variant {t.get('variant')!r}, want {variant!r}")
    check(t.get("steps") == steps, f"{path}: vdt.training steps {t.get('steps')!r}, want {steps}")
    if variant != "ad_mlp":
        check(t.get("noise") == "sigma_vlm", f"{path}: vdt.training noise {t.get('noise')!r}, want 'sigma_vlm'")


def check_log(path, steps):
    head, rows = read_log(path)
    check(rows and int(rows[-1]["step"]) == steps, f"{path}: the last row is not step {steps}")
    for col in ("loss", "mse", "cumsum_mse"):
        check(col in head, f"{path}: no column {col}")
    for r in rows:
        for col in ("loss", "mse", "cumsum_mse", "val_loss", "val_l2_avg"):
            if r.get(col, "") != "":
                check(math.isfinite(float(r[col])), f"{path}: step {r['step']} {col} = {r[col]}")
    check(any(r.get("val_loss", "") != "" for r in rows), f"{path}: no validation row")
    return rows


def fresh_dir(work):
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)


def smoke(synth, ks_report, work):
    t0 = time.time()
    fresh_dir(work)
    data = os.path.join(work, "data")
    # 40 seeds: about 38 usable samples (answer parsed, full ground truth) of every scenario of the mix.
    run([synth, "--grid", "coarse", "--quiet", "--seed-begin", "0", "--count", "40", "--out", data])
    trainer = os.path.join(TOOLS, "train_planner.py")
    import torch
    import train_planner  # the trainer in this process: one torch import for all but the resumed run

    # The trainer's batched graph (fast cross-attention, batched CAP and masks) against the mirror's
    # per-scene Policy.condition + Policy.denoise, float64, random weights, every switch. The same
    # arithmetic in another order: 1e-15 here; 1e-12 leaves room and still catches any wrong term
    # (a missing mask or a wrong pooling row moves the x0 prediction by O(0.1)).
    for variant in ("default", "no_tse", "no_caf", "no_cap", "no_bfc"):
        err = train_planner.check_batched(variant)
        if not err <= 1e-12:
            raise SystemExit(f"training.smoke: the trainer's batched {variant} graph differs from the mirror by {err}")

    res = os.path.join(work, "residuals")
    train_planner.main(["residuals", "--data", data, "--out-dir", res])
    sigma = os.path.join(work, "sigma_vlm.safetensors")
    run([ks_report, "--vlm", os.path.join(res, "vlm.npy"), "--gt", os.path.join(res, "gt.npy"), "--sigma-out", sigma])

    def args(variant, steps, name, *extra):
        a = ["--data", data, "--out", os.path.join(work, name + ".safetensors"), "--variant", variant,
             "--steps", str(steps), "--batch", "4", "--seed", "3", "--threads", "1", "--warmup", "2",
             "--val", data, "--val-every", "3", "--log-every", "1", "--log", os.path.join(work, name + ".log.csv"),
             "--quiet"]
        if variant != "ad_mlp":
            a += ["--sigma-vlm", sigma]
        return a + list(extra)

    steps, k = 6, 3
    for variant, n in (("default", steps), ("no_cap", 4), ("ad_mlp", 4)):
        t = time.time()
        train_planner.main(args(variant, n, variant, "--checkpoint", os.path.join(work, variant + ".ckpt"),
                                "--checkpoint-every", str(k)))
        print(f"  train_planner.py --variant {variant} --steps {n} ... {time.time() - t:.1f} s", file=sys.stderr)
        path = os.path.join(work, variant + ".safetensors")
        meta = check_ad_mlp_file(path) if variant == "ad_mlp" else check_planner_file(path, variant)
        check_training_meta(path, meta, variant, n)
        check_log(os.path.join(work, variant + ".log.csv"), n)

    # Interrupted at step k: the run stops right after its first checkpoint is written (torch.save
    # raises once it has saved), as a killed job would, then a fresh process resumes from the file.
    ckpt = os.path.join(work, "interrupted.ckpt")
    saved = torch.save

    class Interrupt(Exception):
        pass

    def save_then_stop(obj, f, *a, **kw):
        saved(obj, f, *a, **kw)
        raise Interrupt()

    torch.save = save_then_stop
    try:
        train_planner.main(args("default", steps, "interrupted", "--checkpoint", ckpt, "--checkpoint-every", str(k)))
        check(False, "the interrupted run was not interrupted")
    except Interrupt:
        pass
    finally:
        torch.save = saved
    check(torch.load(ckpt)["step"] == k, f"the checkpoint is not at step {k}")
    check(not os.path.exists(os.path.join(work, "interrupted.safetensors")), "the interrupted run wrote weights")
    run([sys.executable, trainer] + args("default", steps, "interrupted", "--checkpoint", ckpt,
                                         "--checkpoint-every", str(k), "--resume"))
    diff = weights_equal(os.path.join(work, "default.safetensors"), os.path.join(work, "interrupted.safetensors"))
    check(not diff, f"resumed weights differ from the uninterrupted run's: {diff[:4]}")
    a = read_log(os.path.join(work, "default.log.csv"))[1]
    b = read_log(os.path.join(work, "interrupted.log.csv"))[1]
    cols = ("step", "lr", "loss", "mse", "cumsum_mse", "val_loss", "val_l2_avg")
    check([[r.get(c) for c in cols] for r in a] == [[r.get(c) for c in cols] for r in b],
          "the resumed run's logged losses differ from the uninterrupted run's")
    print(f"smoke: {time.time() - t0:.1f} s", file=sys.stderr)


# ---- header-fresh ----------------------------------------------------------------------------------

def header_fresh(embed, repo, work):
    fresh_dir(work)
    committed = need(os.path.join(repo, "models", "sim_planner_weights.hpp"))
    need(os.path.join(repo, "models", "sim_planner.safetensors"))
    out = os.path.join(work, "sim_planner_weights.hpp")
    # The same relative path reproduce_results.sh passes: it is part of the header's first line.
    run([embed, "--namespace", "vdt::models::sim_planner_weights", "models/sim_planner.safetensors", "-o", out],
        cwd=repo)
    with open(committed, "rb") as f:
        old = f.read()
    with open(out, "rb") as f:
        new = f.read()
    if old != new:
        a, b = old.split(b"\n"), new.split(b"\n")
        line = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        check(False, f"models/sim_planner_weights.hpp is not what vdt_embed_weights writes today from "
                     f"models/sim_planner.safetensors (first difference at line {line + 1}; regenerate it with "
                     f"tools/reproduce_results.sh's step 5)")


# ---- shipped-metrics -------------------------------------------------------------------------------

def compare_ci(got, want):
    """got, want: the shipped planner's method record (vdt_evaluate_planner --json) on CI's subset.

    The same deterministic program on the same data (vdt_synth's shards are byte-identical across
    compilers, ctest sim.cross_compiler): the planner's arithmetic differs between builds only by
    float32 rounding (FMA contraction, the order of a SIMD reduction, -O levels, another compiler's
    code for the same expression). That moves a waypoint by ~1e-5 m, so:
      - samples counted and GT collision steps masked are data properties: equal;
      - L2 per horizon: |delta| <= 0.005 m, 500 times the rounding effect and far below the ~0.02 m
        held-out standard error, so a retrained or changed model cannot hide inside it;
      - collision (raster and exact) per horizon: within one sample, i.e. 100 / samples_counted
        percentage points (a rounding change can move one waypoint across a cell edge, flipping one
        sample at some steps; the horizon mean over steps moves by at most one sample's worth).
    """
    check(got["samples_counted"] == want["samples_counted"],
          f"samples_counted {got['samples_counted']}, card {want['samples_counted']}")
    if "gt_collision_steps_masked" in want:
        check(got.get("gt_collision_steps_masked") == want["gt_collision_steps_masked"],
              f"gt_collision_steps_masked {got.get('gt_collision_steps_masked')}, card {want['gt_collision_steps_masked']}")
    one = 100.0 / max(want["samples_counted"], 1)
    for h in ("1s", "2s", "3s", "avg"):
        d = abs(got["l2_m"][h] - want["l2_m"][h])
        check(d <= 0.005, f"L2 {h}: {got['l2_m'][h]:.5f} m, card {want['l2_m'][h]:.5f} m (|delta| {d:.5f} > 0.005)")
        for key in ("collision_pct", "collision_exact_pct"):
            if key in want:
                if not check(isinstance(got.get(key, {}).get(h), (int, float)), f"{key} {h}: not in the program's JSON"):
                    continue
                d = abs(got[key][h] - want[key][h])
                check(d <= one + 1e-9, f"{key} {h}: {got[key][h]:.4f} %, card {want[key][h]:.4f} % "
                                       f"(|delta| {d:.4f} > one sample, {one:.4f})")


def shipped_metrics(synth, evaluate, repo, work, count):
    import hashlib
    fresh_dir(work)
    card = json.load(open(need(os.path.join(repo, "models", "sim_planner.json"))))
    weights = need(os.path.join(repo, "models", "sim_planner.safetensors"))
    with open(weights, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
    check(card.get("sha256") == sha, "models/sim_planner.json describes another models/sim_planner.safetensors "
                                     "(sha256 differs): rerun tools/reproduce_results.sh to rewrite it")
    ci = card["ci"]
    want = ci["metrics"]
    n = ci["count"]
    if count != "all":
        # Each sample depends on its seed alone (docs/sim_shards.md), so the first N seeds generated
        # alone are the first N of the card's set.
        if count not in ci.get("first", {}):
            sys.exit(f"training_checks.py: models/sim_planner.json has no CI numbers for the first {count} seeds "
                     f"(ci.first has {sorted(ci.get('first', {}))})")
        want, n = ci["first"][count], int(count)
    data = os.path.join(work, "ci")
    run([synth, "--grid", "coarse", "--quiet", "--seed-begin", str(ci["seed_begin"]), "--count", str(n),
         "--out", data])
    out = run([evaluate, "--data", data, "--convention", ci["convention"], "--json", "--quiet", "--weights", weights,
               "--name", "VDT planner", "--no-baselines"])
    got = json.loads(out)
    planners = [m for m in got["methods"] if m["kind"] == "planner"]
    if check(len(planners) == 1, f"vdt_evaluate_planner printed {len(planners)} planner methods, want 1"):
        compare_ci(planners[0], want)
        m = planners[0]
        print(f"shipped model on {n} CI seeds ({ci['convention']}): avg L2 {m['l2_m']['avg']:.4f} m "
              f"(card {want['l2_m']['avg']:.4f}), avg collision {m['collision_pct']['avg']:.3f} % "
              f"(card {want['collision_pct']['avg']:.3f})", file=sys.stderr)


def main(argv):
    if len(argv) == 4 and argv[0] == "smoke":
        smoke(*argv[1:])
    elif len(argv) == 4 and argv[0] == "header-fresh":
        header_fresh(*argv[1:])
    elif len(argv) == 6 and argv[0] == "shipped-metrics" and (argv[5] == "all" or argv[5].isdigit()):
        shipped_metrics(*argv[1:])
    else:
        sys.exit(__doc__)
    if FAILURES:
        sys.exit(f"training_checks.py {argv[0]}: {len(FAILURES)} failure(s), first: {FAILURES[0]}")
    print(f"training_checks.py {argv[0]}: ok", file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1:])
