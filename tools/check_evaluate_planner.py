"""ctest examples.evaluate_planner: vdt_evaluate_planner checked independently in numpy and torch.

    check_evaluate_planner.py EVALUATE_PLANNER SYNTH KS_REPORT WORKDIR [SEEDS]

Builds a tiny data set with vdt_synth (coarse grid, SEEDS held-out seeds, default 32; ctest gives
4 in a Debug build, the asan preset's -O0 examples, where a plan takes ~100 times as long), random planner weights of
models/sim_planner.hpp's SimPlannerConfig and of its no_cap ablation in the trainer's file layout
(tensors policy.* and options.sigma_start, metadata vdt.planner.config and vdt.training), a random
AD-MLP file (ad_mlp.*), and a sigma_VLM file by vdt_ks_report from seeded residual paths; runs
the program with --json --dump-paths under stp3 and uniad, and checks:
  - the JSON has exactly the documented keys, methods and names;
  - constant velocity and the VLM proposal: the dumped paths are the shard's proposal (or constant
    velocity for a broken answer) and x = v t, bit for bit; their L2 per horizon recomputed in
    numpy under each convention's definition (stp3: the mean over steps 1..T of fully valid
    samples; uniad: the step-T L2 of every sample) equals the program's;
  - AD-MLP: the torch forward of the same file gives the dumped paths; L2 likewise;
  - the planners: Policy.plan of the torch mirror (float32) on the first samples gives the dumped
    paths; every method's L2 and l2_avg_stderr_m recomputed from the dumped paths;
  - the K-sample plan (--samples 4, --dump-samples): on every scene one of its K samples, of least
    occupancy cost recomputed in numpy from docs/planner.md's definition;
  - bad inputs: a missing directory, a weights file of an unknown config, K > 16, a truncated
    shard, an AD-MLP file without its normalisation: exit 1 or 2 and a message naming the cause.
"""
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import sim_shards  # noqa: E402
import vdt_io  # noqa: E402
from vdt_torch import export, planner  # noqa: E402

# models/sim_planner.hpp's SimPlannerConfig (the fields that differ from DefaultConfig).
SIM_CONFIG = dict(hidden=64, heads=4, depth=4, mlp_hidden=256, frequency_embedding_size=256, bev_channels=8,
                  bev_nx=50, bev_ny=50, bev_token_h=10, bev_token_w=10, max_bev_tokens_without_bfc=2500,
                  context_tokens=8, steps=10)
SIGMA_START = 0.4
T = 6
KEYS = {"program", "data", "samples", "convention", "convention_text", "methods"}
METHOD_KEYS = {"name", "kind", "file", "variant", "samples_counted", "gt_collision_steps_masked", "l2_m",
               "collision_pct", "collision_exact_pct", "l2_avg_stderr_m", "ms_per_scene"}
HORIZON_KEYS = {"1s", "2s", "3s", "avg"}
failures = []


def check(cond, what):
    if not cond:
        failures.append(what)
        print("FAIL:", what)


def write_policy(path, config, seed, variant):
    cfg = planner.PlannerConfig(**config)
    policy = planner.random_policy(cfg, seed=seed)
    tensors = {"policy." + k: v for k, v in export.to_numpy(policy.state_dict()).items()}
    tensors["options.sigma_start"] = np.array([SIGMA_START], dtype=np.float64)
    training = {"variant": variant, "noise": "sigma_vlm", "steps": 0, "seed": seed, "train_seconds": 0}
    vdt_io.save_file(path, tensors, {"vdt.planner.config": cfg.to_json(), "vdt.training": json.dumps(training),
                                     **export.layout_metadata(None)})
    return policy


def write_mlp(path, seed):
    g = torch.Generator().manual_seed(seed)
    fc1, fc2 = torch.nn.Linear(15, 256), torch.nn.Linear(256, 12)
    with torch.no_grad():
        for p in list(fc1.parameters()) + list(fc2.parameters()):
            p.copy_(torch.randn(p.shape, generator=g) * 0.1)
    norm = {"in_mean": torch.randn(15, generator=g), "in_std": 0.5 + torch.rand(15, generator=g),
            "out_mean": torch.tensor([1.0, 0.0] * 6) + 0.1 * torch.randn(12, generator=g),
            "out_std": 0.5 + torch.rand(12, generator=g)}
    tensors = {"ad_mlp.fc1.weight": fc1.weight, "ad_mlp.fc1.bias": fc1.bias, "ad_mlp.fc2.weight": fc2.weight,
               "ad_mlp.fc2.bias": fc2.bias, **{"ad_mlp." + k: v for k, v in norm.items()}}
    vdt_io.save_file(path, {k: v.detach().numpy().astype(np.float32) for k, v in tensors.items()},
                     {"vdt.training": json.dumps({"variant": "ad_mlp"})})

    def forward(x):  # x [N, 15] float32 -> waypoints [N, 6, 2]
        with torch.no_grad():
            u = (torch.from_numpy(x) - norm["in_mean"]) / norm["in_std"]
            v = fc2(torch.nn.functional.gelu(fc1(u)))
            r = norm["out_mean"] + norm["out_std"] * v
            return torch.cumsum(r.reshape(-1, 6, 2), dim=1).numpy()
    return forward


def run(cmd, expect=0):
    p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if p.returncode != expect:
        print(" ".join(cmd), "\n", p.stderr)
    check(p.returncode == expect, f"exit {p.returncode} (expected {expect}): {' '.join(cmd[:4])} ...")
    return p


def l2_table(pred, gt, valid, convention):
    """{"1s", "2s", "3s", "avg"} and the per-scene Avg values under the convention (docs/eval.md)."""
    d = np.hypot(pred[..., 0].astype(np.float64) - gt[..., 0], pred[..., 1].astype(np.float64) - gt[..., 1])
    d = np.where(valid != 0, d, 0.0)
    if convention == "stp3":  # fully valid samples; the mean over steps 1..T
        keep = valid.all(axis=1)
        d = d[keep]
        per = [d[:, :h].mean(axis=1) for h in (2, 4, 6)]
    else:  # uniad: every sample; the L2 at step T
        per = [d[:, h - 1] for h in (2, 4, 6)]
    vals = [float(p.mean()) for p in per]
    scene = (per[0] + per[1] + per[2]) / 3
    return dict(zip(("1s", "2s", "3s"), vals), avg=sum(vals) / 3), scene, len(d)


def occupancy_cost(path, field, lower, step, length=4.084, width=1.85, offset=1.485793, sample_step=0.25):
    """docs/planner.md's cost of one path [6, 2] on the weighted field [X, Y] (LSS layout, cells of
    `step` from `lower` on both axes): per waypoint, the mean of the field at the midpoints of
    ceil(L / 0.25) x ceil(W / 0.25) sub-rectangles of the ego box (centre `offset` ahead along the
    heading of the segment from the previous waypoint), summed; 0 off the grid."""
    nl, nw = int(np.ceil(length / sample_step)), int(np.ceil(width / sample_step))
    u = offset - length / 2 + (np.arange(nl) + 0.5) * (length / nl)
    v = -width / 2 + (np.arange(nw) + 0.5) * (width / nw)
    total, heading, px, py = 0.0, 0.0, 0.0, 0.0
    for x, y in path.astype(np.float64):
        if np.hypot(x - px, y - py) >= 1e-3:
            heading = np.arctan2(y - py, x - px)
        c, s = np.cos(heading), np.sin(heading)
        qx = x + u[:, None] * c - v[None, :] * s
        qy = y + u[:, None] * s + v[None, :] * c
        i, k = np.floor((qx - lower) / step), np.floor((qy - lower) / step)
        inside = (i >= 0) & (i < field.shape[0]) & (k >= 0) & (k < field.shape[1])
        vals = np.where(inside, field[np.clip(i, 0, field.shape[0] - 1).astype(int),
                                      np.clip(k, 0, field.shape[1] - 1).astype(int)], 0.0)
        total += vals.sum() / vals.size
        px, py = x, y
    return total


def main(argv):
    program, synth, ks_report, work = argv[1:5]
    seeds = int(argv[5]) if len(argv) > 5 else 32
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(work)
    data = os.path.join(work, "data")
    subprocess.run([synth, "--seed-begin", "1000000", "--count", str(seeds), "--out", data, "--grid", "coarse",
                    "--shard-size", "16", "--quiet"], check=True, stdout=subprocess.DEVNULL)
    _, shards = sim_shards.load_dataset(data)
    s = sim_shards.concatenate(shards)
    n = s["seed"].shape[0]
    gt, valid = s["gt_path"].astype(np.float64), s["gt_valid"]
    ok = s["answer_ok"] != 0
    channels = json.loads(shards[0][2]["channels"])
    check(json.loads(shards[0][2]["grid"])["bev"]["xbound"] == [-50, 50, 2], "the coarse grid's xbound")

    # A sigma_VLM file (vdt_ks_report's) from 600 seeded Gaussian residual paths (the set's own ~SEEDS
    # residuals are too few for a 12 x 12 covariance in the Debug run). Not a random walk: for one,
    # planner::residual_to_state's deltas transform (c_ij - c_i-2,j - c_i,j-2 + c_i-2,j-2, subtracted
    # in an order not symmetric in i, j) cancels to values whose rounding FittedGaussianNoise's
    # 1e-12 symmetry check refuses.
    rng = np.random.default_rng(18)
    gt_paths = np.zeros((600, T, 2))
    gt_paths[:, :, 0] = 2.0 * np.arange(1, T + 1)
    vlm_paths = gt_paths + rng.normal(0.0, 0.3, (600, T, 2)) * np.linspace(0.5, 1.5, T)[None, :, None]
    np.save(os.path.join(work, "vlm.npy"), vlm_paths)
    np.save(os.path.join(work, "gt.npy"), gt_paths)
    sigma, residuals = os.path.join(work, "sigma.safetensors"), os.path.join(work, "residuals.safetensors")
    subprocess.run([ks_report, "--vlm", os.path.join(work, "vlm.npy"), "--gt", os.path.join(work, "gt.npy"),
                    "--sigma-out", sigma, "--residuals-out", residuals], check=True, stdout=subprocess.DEVNULL)

    default_file, nocap_file = os.path.join(work, "planner.safetensors"), os.path.join(work, "nocap.safetensors")
    policy = write_policy(default_file, SIM_CONFIG, 1, "default")
    nocap = write_policy(nocap_file, dict(SIM_CONFIG, cap=False), 2, "no_cap")
    mlp_file = os.path.join(work, "mlp.safetensors")
    mlp = write_mlp(mlp_file, 3)

    # Independent paths.
    cv = np.zeros((n, T, 2), dtype=np.float32)
    cv[:, :, 0] = (s["ego_status"][:, 0].astype(np.float64)[:, None] * 0.5 * np.arange(1, T + 1)).astype(np.float32)
    vlm = np.where(ok[:, None, None], s["proposal"], cv)
    past = np.where(s["past_valid"][:, :, None] != 0, s["past_path"], 0).reshape(n, 12)
    mlp_paths = mlp(np.concatenate([s["ego_status"], past], axis=1).astype(np.float32))

    k = 4
    for convention in ("stp3", "uniad"):
        dump = os.path.join(work, f"paths_{convention}.npy")
        p = run([program, "--data", data, "--convention", convention, "--json", "--quiet", "--weights", default_file,
                 "--name", "P", "--weights", nocap_file, "--mlp", mlp_file, "--samples", str(k), "--sigma-vlm", sigma,
                 "--residuals", residuals, "--dump-paths", dump, "--dump-samples", dump + ".k.npy"])
        if p.returncode != 0:
            continue
        js = json.loads(p.stdout)
        check(set(js) == KEYS, f"{convention}: top-level keys {sorted(js)}")
        check(js["program"] == "vdt_evaluate_planner" and js["data"] == data and js["samples"] == n and
              js["convention"] == convention and "path_origin: rear_axle" in js["convention_text"],
              f"{convention}: program, data, samples, convention")
        names = [m["name"] for m in js["methods"]]
        check(names == ["VLM proposal", "Constant velocity", "AD-MLP", "P", "nocap", f"P K={k} (occupancy cost)"],
              f"{convention}: method names {names}")
        kinds = [m["kind"] for m in js["methods"]]
        check(kinds == ["vlm", "constant_velocity", "ad_mlp", "planner", "planner", "planner_k"], f"kinds {kinds}")
        check([m["variant"] for m in js["methods"]] == [None, None, "ad_mlp", "default", "no_cap", "default"],
              "variants")
        check([m["file"] for m in js["methods"]] == [None, None, mlp_file, default_file, nocap_file, default_file],
              "files")
        for m in js["methods"]:
            check(set(m) == METHOD_KEYS, f"{m['name']}: keys {sorted(m)}")
            for key in ("l2_m", "collision_pct", "collision_exact_pct"):
                check(set(m[key]) == HORIZON_KEYS, f"{m['name']}: {key} keys")
            check(m["ms_per_scene"] is not None and m["ms_per_scene"] >= 0, f"{m['name']}: ms_per_scene")
        paths = np.load(dump)
        check(paths.shape == (6, n, T, 2) and paths.dtype == np.float32, f"dump shape {paths.shape}")
        # Exact: the proposal and constant velocity are copies of float32 values.
        check(np.array_equal(paths[0], vlm), f"{convention}: VLM proposal paths")
        check(np.array_equal(paths[1], cv), f"{convention}: constant-velocity paths")
        # AD-MLP: float32 dot products of 15 and 256 terms in another order: ~1e-6 relative of
        # |waypoint| <= ~40 m, so 1e-4 m.
        err = float(np.abs(paths[2] - mlp_paths).max())
        check(err < 1e-4, f"{convention}: AD-MLP paths differ from torch by {err:.3g} m")
        # The planners against the mirror: float32 through 10 steps x 4 blocks; the planner's float
        # parity bound is 1e-4 m for 4 steps x 2 blocks (tests/planner/policy_reference.hpp), so
        # 5e-4 m for five times the depth x steps.
        worst = 0.0
        for index, pol in ((3, policy), (4, nocap)):
            for i in range(2):
                if ok[i]:
                    context = sim_shards.answer(s, i)
                else:
                    context = {"detections": [], "advice": {"speed": "keep", "direction": "straight"}}
                out = pol.plan(proposal=torch.from_numpy(vlm[i]), bev_grid=torch.from_numpy(s["bev"][i].astype(np.float32)),
                               context=context, options=planner.PolicyOptions(sigma_start=SIGMA_START))
                err = float(np.abs(out["waypoints"].numpy() - paths[index, i]).max())
                worst = max(worst, err)
                check(err < 5e-4, f"{convention}: {names[index]} sample {i}: the mirror's plan differs by {err:.3g} m")
        print(f"{convention}: AD-MLP vs torch {float(np.abs(paths[2] - mlp_paths).max()):.3g} m, planners vs the "
              f"mirror {worst:.3g} m (max abs)")
        # Every method's L2 from its dumped paths, as the convention defines it.
        for index, m in enumerate(js["methods"]):
            want, scene, counted = l2_table(paths[index], gt, valid, convention)
            check(m["samples_counted"] == counted, f"{m['name']}: samples_counted {m['samples_counted']} != {counted}")
            for key in HORIZON_KEYS:  # sums of n doubles in another order
                check(abs(m["l2_m"][key] - want[key]) <= 1e-9 * max(1.0, want[key]),
                      f"{convention}: {m['name']} L2 {key}: {m['l2_m'][key]} != {want[key]}")
            se = float(np.std(scene, ddof=1) / np.sqrt(len(scene)))
            check(abs(m["l2_avg_stderr_m"] - se) <= 1e-9, f"{convention}: {m['name']} stderr {m['l2_avg_stderr_m']} != {se}")
        # The K-sample plan: the sample of least occupancy cost (recomputed in numpy) among the K.
        ksamples = np.load(dump + ".k.npy")
        check(ksamples.shape == (n, k, T, 2), f"K samples shape {ksamples.shape}")
        weights = np.array([c in ("off_road", "vehicle", "pedestrian", "other_object") for c in channels], dtype=np.float64)
        decided = 0
        for i in range(n):
            field = np.tensordot(weights, s["bev"][i].astype(np.float64), axes=1)
            costs = np.array([occupancy_cost(ksamples[i, j], field, -50.0, 2.0) for j in range(k)])
            chosen = [j for j in range(k) if np.array_equal(ksamples[i, j], paths[5, i])]
            check(len(chosen) >= 1, f"sample {i}: the K-sample plan is none of its K samples")
            # float32 costs in the program (OccupancyCost<float>), double here: 1e-6 relative.
            if chosen:
                check(costs[chosen[0]] <= costs.min() * (1 + 1e-6) + 1e-9,
                      f"sample {i}: chose cost {costs[chosen[0]]:.6g}, the least is {costs.min():.6g}")
            check(len({ksamples[i, j].tobytes() for j in range(k)}) == k, f"sample {i}: K samples not distinct")
            decided += costs.max() > costs.min() * (1 + 1e-3)
        # Not vacuous: on enough scenes the K costs differ (near the ego the cameras see little, so
        # about half the scenes cost 0 for every sample and keep sample 0).
        check(decided >= n // 8, f"the K costs differ on {decided} of {n} scenes only")
        print(f"{convention}: the K = {k} costs differ on {decided} of {n} scenes")

    # Tables (no --json): one table per collision method with every method, the convention once.
    p = run([program, "--data", data, "--quiet", "--weights", default_file, "--limit", "2"])
    check("| Constant velocity |" in p.stdout and p.stdout.count("```text") == 1 and "| planner |" in p.stdout,
          "the markdown tables")

    # Bad inputs: exit status and the cause named.
    def bad(args, expect, text):
        p = run([program] + args, expect)
        check(text in p.stderr, f"{args}: stderr {p.stderr.strip()!r} does not name {text!r}")
    bad(["--data", os.path.join(work, "missing")], 1, "dataset.json")
    other = os.path.join(work, "other.safetensors")
    write_policy(other, dict(SIM_CONFIG, hidden=32, heads=2), 4, "default")
    bad(["--data", data, "--weights", other], 1, "is none of the five compiled configs: it has heads 2, the compiled SimPlannerConfig has 4")
    bad(["--data", data, "--weights", default_file, "--samples", "17", "--sigma-vlm", sigma], 2,
        "--samples takes an integer from 1 to 16")
    bad(["--data", data, "--samples", "2", "--sigma-vlm", sigma], 2, "--samples plans with the first --weights")
    broken = os.path.join(work, "broken")
    shutil.copytree(data, broken)
    last = shards[-1][0]  # the last shard: the samples before it are evaluated first
    shard = os.path.join(broken, last)
    with open(shard, "r+b") as f:
        f.truncate(os.path.getsize(shard) // 2)
    bad(["--data", broken, "--quiet"], 1, f"shard '{last}': safetensors: ")
    check("truncated" in run([program, "--data", broken, "--quiet"], 1).stderr, "the truncated shard is called truncated")
    nonorm = os.path.join(work, "nonorm.safetensors")
    t, _ = vdt_io.load_file(mlp_file)
    vdt_io.save_file(nonorm, {k: v for k, v in t.items() if k != "ad_mlp.out_std"})
    bad(["--data", data, "--mlp", nonorm], 1, "ad_mlp.out_std")

    print("check_evaluate_planner:", "FAILED" if failures else "ok", f"({len(failures)} failures)")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
